//! An MCAP episode as an RLBench / PerAct2 episode folder (`ropa convert --in FILE.mcap --out DIR
//! --config TASK.toml`), the reverse of [`crate::dataset::rlbench::episode_layout`]:
//!
//! - `low_dim_obs.pkl`: a `rlbench.demo.Demo` of `BimanualObservation`s written by
//!   [`crate::dataset::pickler`] (Python unpickles it into PerAct2's classes). Per arm and step: the
//!   recorded joint positions, velocities and efforts (`joint_forces`; zeros where not recorded), the
//!   gripper as the Franka hand's units — `gripper_joint_positions` both fingers at `fraction × 0.04 m`
//!   of the recorded opening, `gripper_open` the commanded fraction (continuous, 1 open) — so that
//!   reading it back with `[rig.*] gripper = { recorded_open = 0.04, recorded_closed = 0 }` gives the
//!   same model gripper; `gripper_pose` / `gripper_matrix` the TCP by forward kinematics at the
//!   episode's bases; `misc` with each camera's PyRep calibration (extrinsics = world_from_camera ·
//!   diag(−1, −1, 1), negative focal lengths, near/far) and the executed joint-position action (the
//!   recorded command);
//! - `variation_descriptions.pkl` (the goal) and `variation_number.pkl` (0);
//! - for a twin episode, ropa's own truth beside it: `ropa_scene.json` (its `ropa.scene` record) and
//!   `ropa_truth.json` (its contact truth), which the conversion back carries into the MCAP episode;
//! - per camera `<cam>_rgb/rgb_0000.png`, `<cam>_depth/depth_0000.png` (RLBench's 24-bit code between
//!   the camera's near and far, or 0.01 m and 0.01 + (2²⁴ − 1) µm when it has none: micrometre steps;
//!   invalid depth as the far code) and `<cam>_mask/mask_0000.png` (zeros: ropa has no masks).
//!
//! The folder is built under a temporary name and renamed into place; an existing folder is replaced
//! only with `--force`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use nalgebra::{Matrix3, Matrix4};

use crate::dataset::pickle::{NdArray, Object, Value};
use crate::dataset::pickler::dump;
use crate::dataset::rlbench;
use crate::episode::{EpisodeReader, Step};
use crate::pose::to_isometry;
use crate::robot::rig::Side;
use crate::robot::{quat_xyzw, RobotData};
use crate::task::atomic;
use crate::task::{Task, UsageError};

/// Near and far of a camera without a clip range: micrometre depth steps.
const NEAR_M: f64 = 0.01;
const RANGE_M: f64 = rlbench::DEPTH_SCALE * 1e-6;

/// What was written.
#[derive(Debug, Clone)]
pub struct FolderReport {
    pub dir: PathBuf,
    pub steps: usize,
    pub cameras: Vec<String>,
}

fn f8(shape: Vec<usize>, values: &[f64]) -> Value {
    Value::Array(NdArray::f8(shape, values))
}

fn vector(values: &[f64]) -> Value {
    f8(vec![values.len()], values)
}

fn matrix4(m: &Matrix4<f64>) -> Value {
    let rows: Vec<f64> = (0..16).map(|k| m[(k / 4, k % 4)]).collect();
    f8(vec![4, 4], &rows)
}

fn key(k: &str) -> Value {
    Value::Str(k.to_string())
}

fn object(class: &str, fields: Vec<(&str, Value)>) -> Value {
    Value::Object(Object {
        class: class.to_string(),
        args: Vec::new(),
        state: Some(Box::new(Value::Dict(
            fields.into_iter().map(|(k, v)| (key(k), v)).collect(),
        ))),
    })
}

/// Writes the episode `mcap` as the RLBench episode folder `out`.
pub fn mcap_to_rlbench(
    task: &Task,
    mcap: &Path,
    out: &Path,
    force: bool,
) -> anyhow::Result<FolderReport> {
    if out.exists() && !force {
        return Err(UsageError(format!(
            "--out {} exists: pass --force to replace it, or choose another --out",
            out.display()
        ))
        .into());
    }
    let reader = EpisodeReader::open(mcap, &task.file.episode)
        .with_context(|| format!("reading {}", mcap.display()))?;
    let meta = reader.meta().clone();
    let rig = task.rig_for(&meta)?;
    for cam in &meta.cameras {
        if cam.distortion.iter().any(|d| *d != 0.0) {
            return Err(UsageError(format!(
                "{}: camera {} has lens distortion {:?}: RLBench cameras are pinhole (undistort the images first)",
                mcap.display(),
                cam.name,
                cam.distortion
            ))
            .into());
        }
    }
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = atomic::temporary_folder(out)?;
    let written = (|| -> anyhow::Result<usize> {
        for cam in &meta.cameras {
            for kind in ["rgb", "depth", "mask"] {
                let d = tmp.join(format!("{}_{kind}", cam.name));
                std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
            }
        }
        let mut data = [
            RobotData::new(&rig.left.model),
            RobotData::new(&rig.right.model),
        ];
        let mut observations = Vec::new();
        for (t, step) in reader.steps()?.enumerate() {
            let step = step?;
            observations.push(observation(task, &rig, &mut data, &meta.cameras, &step)?);
            write_frames(&tmp, &meta.cameras, &step, t)?;
        }
        let steps = observations.len();
        let demo = object(
            "rlbench.demo.Demo",
            vec![
                ("_observations", Value::List(observations)),
                ("random_seed", Value::None),
                ("variation_number", Value::Int(0)),
            ],
        );
        let goal = meta.language_goal.clone().unwrap_or_default();
        // ropa's own truth of a twin episode travels with the folder (ropa_scene.json,
        // ropa_truth.json), so `ropa eval` works on an augmented RLBench run of it
        if let Some(scene) = crate::episode::read_metadata(mcap, crate::demo::scene::SCENE_RECORD)?
        {
            atomic::write(
                &tmp.join(rlbench::SCENE_FILE),
                serde_json::to_string(&scene)?.as_bytes(),
            )?;
        }
        let truth = mcap.with_extension("truth.json");
        if truth.is_file() {
            atomic::copy(&truth, &tmp.join(rlbench::TRUTH_FILE))?;
        }
        for (file, value) in [
            ("low_dim_obs.pkl", demo),
            (
                "variation_descriptions.pkl",
                Value::List(vec![Value::Str(goal)]),
            ),
            ("variation_number.pkl", Value::Int(0)),
        ] {
            atomic::write(&tmp.join(file), &dump(&value)?)?;
        }
        Ok(steps)
    })();
    let steps = match written {
        Ok(n) => n,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if out.exists() {
        std::fs::remove_dir_all(out).with_context(|| format!("replacing {}", out.display()))?;
    }
    std::fs::rename(&tmp, out)
        .with_context(|| format!("moving {} to {}", tmp.display(), out.display()))?;
    atomic::sync_dir(parent)?;
    Ok(FolderReport {
        dir: out.to_path_buf(),
        steps,
        cameras: meta.cameras.iter().map(|c| c.name.clone()).collect(),
    })
}

fn clip(cam: &crate::camera::Camera) -> (f64, f64) {
    if cam.near_m.is_finite() && cam.far_m.is_finite() && 0.0 < cam.near_m && cam.near_m < cam.far_m
    {
        (cam.near_m, cam.far_m)
    } else {
        (NEAR_M, NEAR_M + RANGE_M)
    }
}

fn observation(
    task: &Task,
    rig: &crate::robot::rig::Rig,
    data: &mut [RobotData; 2],
    cameras: &[crate::camera::Camera],
    step: &Step,
) -> anyhow::Result<Value> {
    let mut misc = vec![(key("variation_index"), Value::Int(0))];
    let qs = task.joints.state_qs(step)?;
    for cam in cameras {
        // a mounted camera (a wrist camera, as RLBench's own) where its arm's TCP puts it
        let cam = match &cam.mount {
            Some(m) => {
                let (i, side) = if m.arm == "left" {
                    (0, Side::Left)
                } else {
                    (1, Side::Right)
                };
                cam.placed(&to_isometry(
                    &rig.arm(side).world_from_tcp(&mut data[i], &qs[i])?,
                ))
            }
            None => cam.clone(),
        };
        let flip = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, -1.0, 1.0, 1.0));
        let extrinsics = cam.world_from_camera.to_homogeneous() * flip;
        let k = Matrix3::new(-cam.fx, 0.0, cam.cx, 0.0, -cam.fy, cam.cy, 0.0, 0.0, 1.0);
        let rows: Vec<f64> = (0..9).map(|i| k[(i / 3, i % 3)]).collect();
        let (near, far) = clip(&cam);
        misc.push((
            key(&format!("{}_camera_extrinsics", cam.name)),
            matrix4(&extrinsics),
        ));
        misc.push((
            key(&format!("{}_camera_intrinsics", cam.name)),
            f8(vec![3, 3], &rows),
        ));
        misc.push((
            key(&format!("{}_camera_near", cam.name)),
            Value::Float(near),
        ));
        misc.push((key(&format!("{}_camera_far", cam.name)), Value::Float(far)));
    }
    let mut arms = Vec::with_capacity(2);
    for (i, side) in Side::BOTH.into_iter().enumerate() {
        let state = match side {
            Side::Left => &step.left,
            Side::Right => &step.right,
        };
        let n = state.positions.len();
        let or_zeros = |v: &[f64]| {
            if v.len() == n {
                v.to_vec()
            } else {
                vec![0.0; n]
            }
        };
        let arm = rig.arm(side);
        let tcp = arm.world_from_tcp(&mut data[i], &qs[i])?;
        let q = quat_xyzw(&tcp);
        let t = tcp.translation.vector;
        let fraction = |recorded: f64| task.joints.gripper_fraction(side, recorded).unwrap_or(1.0);
        let finger = fraction(state.gripper_position) * rlbench::FINGER_OPEN_M;
        misc.push((
            key(&format!(
                "{}_executed_demo_joint_position_action",
                side.name()
            )),
            vector(&state.action.joint_positions),
        ));
        arms.push(object(
            "rlbench.backend.observation.UnimanualObservationData",
            vec![
                ("joint_velocities", vector(&or_zeros(&state.velocities))),
                ("joint_positions", vector(&state.positions)),
                ("joint_forces", vector(&or_zeros(&state.efforts))),
                ("gripper_open", Value::Float(fraction(state.action.gripper))),
                (
                    "gripper_pose",
                    vector(&[t.x, t.y, t.z, q[0], q[1], q[2], q[3]]),
                ),
                ("gripper_matrix", matrix4(&tcp.to_homogeneous())),
                ("gripper_joint_positions", vector(&[finger, finger])),
                ("gripper_touch_forces", vector(&[0.0; 6])),
                ("ignore_collisions", f8(vec![], &[1.0])),
            ],
        ));
    }
    let right = arms.pop().unwrap_or(Value::None);
    let left = arms.pop().unwrap_or(Value::None);
    Ok(object(
        "rlbench.backend.observation.BimanualObservation",
        vec![
            ("perception_data", Value::Dict(Vec::new())),
            ("task_low_dim_state", vector(&[])),
            ("misc", Value::Dict(misc)),
            ("right", right),
            ("left", left),
        ],
    ))
}

fn write_frames(
    dir: &Path,
    cameras: &[crate::camera::Camera],
    step: &Step,
    t: usize,
) -> anyhow::Result<()> {
    for (cam, frame) in cameras.iter().zip(&step.cameras) {
        let (near, far) = clip(cam);
        let depth = &frame.depth;
        let pngs = [
            ("rgb", rlbench::rgb_png(&frame.rgb)),
            (
                "depth",
                rlbench::depth_png(depth.width, depth.height, &depth.metres, near, far),
            ),
            (
                "mask",
                rlbench::mask_png(frame.rgb.width(), frame.rgb.height()),
            ),
        ];
        for (kind, bytes) in pngs {
            let path = dir
                .join(format!("{}_{kind}", cam.name))
                .join(format!("{kind}_{t:04}.png"));
            let bytes = bytes.map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            atomic::write(&path, &bytes)?;
        }
    }
    Ok(())
}

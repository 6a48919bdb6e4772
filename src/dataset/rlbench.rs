//! RLBench / PerAct2 episode folders, read without running pickle code.
//!
//! An episode is a folder `episode<N>/` (under `<task>/all_variations/episodes/` or
//! `<task>/variation<k>/episodes/`) holding
//! - `low_dim_obs.pkl`: a pickled `rlbench.demo.Demo` whose `_observations` are
//!   `rlbench.backend.observation.BimanualObservation`s, each with `right` and `left`
//!   (`UnimanualObservationData`: joint positions, velocities, forces, `gripper_open`,
//!   `gripper_pose` = position + quaternion `[x, y, z, w]`, `gripper_matrix`, finger joint
//!   positions, touch forces) and `misc`: per camera `<cam>_camera_extrinsics` (4 × 4, the camera's
//!   pose in the world), `<cam>_camera_intrinsics` (3 × 3), `<cam>_camera_near` / `_far`, and per
//!   arm `<side>_executed_demo_joint_position_action`;
//! - `variation_descriptions.pkl` (the language goals) and `variation_number.pkl`;
//! - `<cam>_rgb/`, `<cam>_depth/`, `<cam>_mask/` PNGs, one per step (`rgb_0007.png`, or `7.png` in
//!   RLBench's unimanual layout).
//!
//! Cameras: the intrinsics are PyRep's, with negative focal lengths (a CoppeliaSim vision sensor
//! looks along +z with the image x and y running along −x and −y of its frame). ropa's cameras use
//! the OpenCV axes, so the pose becomes `extrinsics · diag(−1, −1, 1)` and the focal lengths
//! positive: the same pixel for every world point. Wrist cameras move: every step has its own pose.
//!
//! Depth PNGs hold RLBench's 24-bit packing of the depth normalised between near and far:
//! `v = round(d01 · (2²⁴ − 1))`, `R = v >> 16`, `G = (v >> 8) & 255`, `B = v & 255` (its
//! `float_array_to_rgb_image`; the byte split is exact, so a round trip loses only the rounding,
//! at most half a step of `(far − near) / (2²⁴ − 1)`), and metres = `near + d01 · (far − near)`.
//! The far code (`0xFFFFFF`: the ray met nothing within the clip range) is ropa's invalid depth
//! (NaN, as a depth camera's missing return), both ways.
//!
//! [`episode_layout`] and [`episode_step`] give the episode as ropa's [`crate::episode`] model
//! (`ropa convert`): Panda joint names, efforts from `joint_forces`, the gripper as one finger's
//! travel, the fixed cameras.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};

use crate::camera::Camera;
use crate::episode::{
    ArmAction, ArmInfo, ArmState, CameraConfig, CameraFrame, DepthImage, EpisodeConfig,
    EpisodeMeta, Step,
};

use super::pickle::{self, NdArray, Value};

/// The classes an RLBench low-dimensional record may hold.
pub const CLASSES: &[&str] = &[
    "rlbench.demo.Demo",
    "rlbench.backend.observation.BimanualObservation",
    "rlbench.backend.observation.UnimanualObservationData",
    "rlbench.backend.observation.UnimanualObservation",
    "rlbench.backend.observation.Observation",
];

/// The largest pickle read (a PerAct2 record is a few MB).
const MAX_PICKLE_BYTES: u64 = 1 << 30;
/// The most steps an episode may hold.
const MAX_STEPS: usize = 1_000_000;
/// The largest image side read from a PNG.
const MAX_IMAGE_SIDE: u32 = 16_384;
/// The 24-bit depth code's full scale.
pub const DEPTH_SCALE: f64 = 16_777_215.0;

/// What is wrong, in which file, and (for a record) which field of which step.
#[derive(Debug, thiserror::Error)]
#[error("{}: {what}", path.display())]
pub struct RlbenchError {
    pub path: PathBuf,
    pub what: String,
}

fn fail<T>(path: &Path, what: impl Into<String>) -> Result<T, RlbenchError> {
    Err(RlbenchError {
        path: path.to_path_buf(),
        what: what.into(),
    })
}

/// One arm at one step, as recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmRecord {
    pub joint_positions: Vec<f64>,
    pub joint_velocities: Option<Vec<f64>>,
    pub joint_forces: Option<Vec<f64>>,
    /// 1 = open, 0 = closed (RLBench's discrete gripper state).
    pub gripper_open: f64,
    /// Position and quaternion `[x, y, z, w]` of the gripper in the world.
    pub gripper_pose: [f64; 7],
    /// The finger joints' positions (the Franka hand: two prismatic fingers, metres).
    pub gripper_joint_positions: Option<Vec<f64>>,
    /// The executed joint-position action of this step.
    pub action: Option<Vec<f64>>,
}

/// One camera at one step, as recorded (RLBench's conventions).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRecord {
    pub extrinsics: Matrix4<f64>,
    pub intrinsics: Matrix3<f64>,
    pub near: f64,
    pub far: f64,
}

/// One step of the record.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    pub left: ArmRecord,
    pub right: ArmRecord,
    /// In the order of [`Record::cameras`].
    pub cameras: Vec<CameraRecord>,
}

/// An episode's low-dimensional record and goals.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub dir: PathBuf,
    /// The cameras that `misc` calibrates, sorted by name.
    pub cameras: Vec<String>,
    pub steps: Vec<StepRecord>,
    /// `variation_descriptions.pkl` (empty when the file is absent).
    pub descriptions: Vec<String>,
    /// `variation_number.pkl`, else the Demo's `variation_number`.
    pub variation: Option<i64>,
}

/// Whether `dir` is an RLBench episode folder (it holds `low_dim_obs.pkl`).
pub fn is_episode_dir(dir: &Path) -> bool {
    dir.join("low_dim_obs.pkl").is_file()
}

/// A twin episode's `ropa.scene` record, as JSON, in a folder `ropa convert` wrote from MCAP.
pub const SCENE_FILE: &str = "ropa_scene.json";
/// A twin episode's contact truth in a folder `ropa convert` wrote from MCAP.
pub const TRUTH_FILE: &str = "ropa_truth.json";

/// The most episode folders one dataset path may hold.
pub const MAX_EPISODES: usize = 1_000_000;

/// The episode folders under a dataset path, in order: the path itself when it is an episode
/// folder; else the `episode<N>` folders of `path/episodes/`, `path/all_variations/episodes/`,
/// `path/variation<k>/episodes/` and of `path` itself, sorted by folder then by `N`.
pub fn episode_dirs(path: &Path) -> Result<Vec<PathBuf>, RlbenchError> {
    if is_episode_dir(path) {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut folders = vec![
        path.to_path_buf(),
        path.join("episodes"),
        path.join("all_variations").join("episodes"),
    ];
    let mut variations: Vec<(u64, PathBuf)> = std::fs::read_dir(path)
        .or_else(|e| fail(path, format!("cannot be read: {e}")))?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let k = name.strip_prefix("variation")?.parse::<u64>().ok()?;
            Some((k, e.path().join("episodes")))
        })
        .collect();
    variations.sort();
    folders.extend(variations.into_iter().map(|(_, p)| p));
    let mut dirs = Vec::new();
    for folder in folders {
        let Ok(entries) = std::fs::read_dir(&folder) else {
            continue;
        };
        let mut numbered: Vec<(u64, PathBuf)> = entries
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let n = name.strip_prefix("episode")?.parse::<u64>().ok()?;
                is_episode_dir(&e.path()).then(|| (n, e.path()))
            })
            .collect();
        numbered.sort();
        dirs.extend(numbered.into_iter().map(|(_, p)| p));
        if dirs.len() > MAX_EPISODES {
            return fail(path, format!("more than {MAX_EPISODES} episode folders"));
        }
    }
    if dirs.is_empty() {
        return fail(
            path,
            "no RLBench episode folder (episode<N>/ holding low_dim_obs.pkl) here or under \
             episodes/, all_variations/episodes/ or variation<k>/episodes/",
        );
    }
    Ok(dirs)
}

/// Where an episode folder sits in PerAct2's layout: `(task, variation folder, N)` for
/// `<task>/<all_variations | variation<k>>/episodes/episode<N>`; `None` elsewhere.
pub fn layout_of(dir: &Path) -> Option<(String, String, u64)> {
    let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
    let n = name(dir)?.strip_prefix("episode")?.parse::<u64>().ok()?;
    let episodes = dir.parent()?;
    if name(episodes)? != "episodes" {
        return None;
    }
    let variation = episodes.parent()?;
    let v = name(variation)?;
    if !(v == "all_variations"
        || v.strip_prefix("variation")
            .is_some_and(|k| k.parse::<u64>().is_ok()))
    {
        return None;
    }
    Some((name(variation.parent()?)?, v, n))
}

/// RLBench's `gripper_pose` (position, quaternion `[x, y, z, w]`) as a pose in the world.
pub fn gripper_pose(p: &[f64; 7]) -> nalgebra::IsometryMatrix3<f64> {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(p[6], p[3], p[4], p[5]));
    nalgebra::IsometryMatrix3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        q.to_rotation_matrix(),
    )
}

/// A PNG of an RGB image (what replaces a step's `<cam>_rgb/` frame).
pub fn rgb_png(image: &image::RgbImage) -> Result<Vec<u8>, String> {
    let mut out = std::io::Cursor::new(Vec::new());
    image
        .write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| format!("cannot encode PNG: {e}"))?;
    Ok(out.into_inner())
}

/// A PNG of an all-zero 8-bit mask (ropa writes no object masks).
pub fn mask_png(width: u32, height: u32) -> Result<Vec<u8>, String> {
    let image = image::GrayImage::new(width, height);
    let mut out = std::io::Cursor::new(Vec::new());
    image
        .write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| format!("cannot encode PNG: {e}"))?;
    Ok(out.into_inner())
}

/// A PNG of depth in metres in RLBench's 24-bit code between `near` and `far` (a `<cam>_depth/` frame).
pub fn depth_png(
    width: u32,
    height: u32,
    metres: &[f32],
    near: f64,
    far: f64,
) -> Result<Vec<u8>, String> {
    let image = image::RgbImage::from_raw(width, height, encode_depth(metres, near, far))
        .ok_or_else(|| format!("{} depth values for {width}×{height}", metres.len()))?;
    rgb_png(&image)
}

fn load_pickle(path: &Path) -> Result<Value, RlbenchError> {
    let len = match std::fs::metadata(path) {
        Ok(m) => m.len(),
        Err(e) => return fail(path, format!("cannot be read: {e}")),
    };
    if len > MAX_PICKLE_BYTES {
        return fail(
            path,
            format!("{len} bytes, more than the {MAX_PICKLE_BYTES} read"),
        );
    }
    let bytes = std::fs::read(path).or_else(|e| fail(path, format!("cannot be read: {e}")))?;
    pickle::load(&bytes, CLASSES).or_else(|e| fail(path, e.to_string()))
}

/// Reads `low_dim_obs.pkl`, `variation_descriptions.pkl` and `variation_number.pkl` of an episode.
pub fn read_record(dir: &Path) -> Result<Record, RlbenchError> {
    let path = dir.join("low_dim_obs.pkl");
    let demo = load_pickle(&path)?;
    if demo.class() != Some("rlbench.demo.Demo") {
        return fail(
            &path,
            format!("holds a {}, not an rlbench.demo.Demo", demo.kind()),
        );
    }
    let Some(observations) = demo.get("_observations").and_then(Value::as_seq) else {
        return fail(&path, "Demo._observations: not a list");
    };
    if observations.len() > MAX_STEPS {
        return fail(
            &path,
            format!("{} steps, more than {MAX_STEPS}", observations.len()),
        );
    }
    if observations.is_empty() {
        return fail(&path, "Demo._observations: the episode has no steps");
    }
    let cameras = camera_names(&observations[0]);
    let mut steps = Vec::with_capacity(observations.len());
    for (t, obs) in observations.iter().enumerate() {
        let step =
            read_step(obs, &cameras).or_else(|what| fail(&path, format!("step {t}: {what}")))?;
        steps.push(step);
    }
    let descriptions = match dir.join("variation_descriptions.pkl") {
        p if p.is_file() => {
            let v = load_pickle(&p)?;
            let items: Option<Option<Vec<&str>>> =
                v.as_seq().map(|s| s.iter().map(Value::as_str).collect());
            match items {
                Some(Some(list)) => list
                    .into_iter()
                    .map(str::to_string)
                    .collect::<Vec<String>>(),
                _ => return fail(&p, format!("holds a {}, not a list of strings", v.kind())),
            }
        }
        _ => Vec::new(),
    };
    let variation = match dir.join("variation_number.pkl") {
        p if p.is_file() => match load_pickle(&p)? {
            Value::Int(n) => Some(n),
            v => return fail(&p, format!("holds a {}, not an integer", v.kind())),
        },
        _ => match demo.get("variation_number") {
            Some(Value::Int(n)) => Some(*n),
            _ => None,
        },
    };
    Ok(Record {
        dir: dir.to_path_buf(),
        cameras,
        steps,
        descriptions,
        variation,
    })
}

/// The cameras named by `<cam>_camera_extrinsics` keys of an observation's `misc`, sorted.
fn camera_names(obs: &Value) -> Vec<String> {
    let mut names: Vec<String> = match obs.get("misc") {
        Some(Value::Dict(items)) => items
            .iter()
            .filter_map(|(k, _)| k.as_str()?.strip_suffix("_camera_extrinsics"))
            .map(str::to_string)
            .collect(),
        _ => Vec::new(),
    };
    names.sort();
    names.dedup();
    names
}

fn numbers(v: Option<&Value>, field: &str, len: Option<usize>) -> Result<Vec<f64>, String> {
    let values = match v {
        Some(Value::Array(a)) => a.to_f64(),
        Some(Value::List(items)) | Some(Value::Tuple(items)) => items
            .iter()
            .map(Value::as_f64)
            .collect::<Option<Vec<f64>>>()
            .ok_or_else(|| format!("{field}: a list with a non-number in it"))?,
        Some(other) => return Err(format!("{field}: a {}, not numbers", other.kind())),
        None => return Err(format!("{field}: missing")),
    };
    if let Some(n) = len {
        if values.len() != n {
            return Err(format!("{field}: {} values, {n} expected", values.len()));
        }
    }
    if let Some(bad) = values.iter().position(|x| !x.is_finite()) {
        return Err(format!("{field}: value {bad} is not finite"));
    }
    Ok(values)
}

fn optional(v: Option<&Value>, field: &str) -> Result<Option<Vec<f64>>, String> {
    match v {
        None | Some(Value::None) => Ok(None),
        some => numbers(some, field, None).map(Some),
    }
}

fn read_arm(obs: &Value, side: &str) -> Result<ArmRecord, String> {
    let arm = match obs.get(side) {
        Some(a @ Value::Object(_)) => a,
        Some(Value::None) | None => {
            return Err(format!(
                "{side}: missing (a single-arm RLBench episode? ropa reads PerAct2's bimanual ones)"
            ))
        }
        Some(other) => return Err(format!("{side}: a {}, not arm data", other.kind())),
    };
    let f = |name: &str| format!("{side}.{name}");
    let pose = numbers(arm.get("gripper_pose"), &f("gripper_pose"), Some(7))?;
    let gripper_open = arm
        .get("gripper_open")
        .and_then(Value::as_f64)
        .filter(|x| x.is_finite())
        .ok_or_else(|| format!("{}: not a number", f("gripper_open")))?;
    let misc = obs.get("misc");
    let action_key = format!("{side}_executed_demo_joint_position_action");
    Ok(ArmRecord {
        joint_positions: numbers(arm.get("joint_positions"), &f("joint_positions"), None)?,
        joint_velocities: optional(arm.get("joint_velocities"), &f("joint_velocities"))?,
        joint_forces: optional(arm.get("joint_forces"), &f("joint_forces"))?,
        gripper_open,
        gripper_pose: [
            pose[0], pose[1], pose[2], pose[3], pose[4], pose[5], pose[6],
        ],
        gripper_joint_positions: optional(
            arm.get("gripper_joint_positions"),
            &f("gripper_joint_positions"),
        )?,
        action: optional(
            misc.and_then(|m| m.get(&action_key)),
            &format!("misc.{action_key}"),
        )?,
    })
}

fn read_step(obs: &Value, cameras: &[String]) -> Result<StepRecord, String> {
    match obs.class() {
        Some("rlbench.backend.observation.BimanualObservation") => {}
        Some("rlbench.backend.observation.UnimanualObservation") => {
            return Err(
                "a single-arm UnimanualObservation: ropa augments PerAct2's bimanual episodes"
                    .into(),
            )
        }
        _ => return Err(format!("a {}, not a BimanualObservation", obs.kind())),
    }
    let Some(misc) = obs.get("misc") else {
        return Err("misc: missing".into());
    };
    let mut records = Vec::with_capacity(cameras.len());
    for cam in cameras {
        let key = |what: &str| format!("{cam}_camera_{what}");
        let e = numbers(
            misc.get(&key("extrinsics")),
            &format!("misc.{}", key("extrinsics")),
            Some(16),
        )?;
        let k = numbers(
            misc.get(&key("intrinsics")),
            &format!("misc.{}", key("intrinsics")),
            Some(9),
        )?;
        let scalar = |what: &str| {
            misc.get(&key(what))
                .and_then(Value::as_f64)
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("misc.{}: not a number", key(what)))
        };
        let (near, far) = (scalar("near")?, scalar("far")?);
        if !(near > 0.0 && far > near) {
            return Err(format!(
                "misc.{}/{}: near {near} and far {far} (0 < near < far expected)",
                key("near"),
                key("far")
            ));
        }
        records.push(CameraRecord {
            extrinsics: Matrix4::from_row_slice(&e),
            intrinsics: Matrix3::from_row_slice(&k),
            near,
            far,
        });
    }
    Ok(StepRecord {
        left: read_arm(obs, "left")?,
        right: read_arm(obs, "right")?,
        cameras: records,
    })
}

impl CameraRecord {
    /// The camera with OpenCV axes and positive focal lengths (see the module doc), for images of
    /// `width × height`.
    pub fn camera(&self, name: &str, width: u32, height: u32) -> Result<Camera, String> {
        let k = &self.intrinsics;
        let (fx, fy) = (k[(0, 0)], k[(1, 1)]);
        if fx == 0.0 || fy == 0.0 || k[(0, 1)] != 0.0 {
            return Err(format!("{name}: intrinsics {k} are not a pinhole matrix"));
        }
        let flip =
            Matrix4::from_diagonal(&nalgebra::Vector4::new(fx.signum(), fy.signum(), 1.0, 1.0));
        let m = self.extrinsics * flip;
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        // a recorded rotation is orthonormal to float precision (checked); the quaternion is taken
        // directly (an iterative closest-rotation search can stall at half turns)
        if (r.transpose() * r - Matrix3::identity()).abs().max() > 1e-4 || r.determinant() < 0.0 {
            return Err(format!("{name}: extrinsics are not a rigid transform"));
        }
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        let t = Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        let mut cam = Camera::pinhole(
            width,
            height,
            [fx.abs(), fy.abs(), k[(0, 2)], k[(1, 2)]],
            Isometry3::from_parts(t, rotation),
        );
        cam.name = name.to_string();
        cam.near_m = self.near;
        cam.far_m = self.far;
        cam.validate().map_err(|e| e.to_string())?;
        Ok(cam)
    }
}

/// A numeric field of one arm at one step, as a replaced state changes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmField {
    JointPositions,
    JointVelocities,
    JointForces,
    GripperPose,
    GripperMatrix,
    GripperJointPositions,
    /// `misc["<side>_executed_demo_joint_position_action"]`.
    Action,
}

impl ArmField {
    fn key(self) -> &'static str {
        match self {
            ArmField::JointPositions => "joint_positions",
            ArmField::JointVelocities => "joint_velocities",
            ArmField::JointForces => "joint_forces",
            ArmField::GripperPose => "gripper_pose",
            ArmField::GripperMatrix => "gripper_matrix",
            ArmField::GripperJointPositions => "gripper_joint_positions",
            ArmField::Action => "executed_demo_joint_position_action",
        }
    }
}

/// `low_dim_obs.pkl` held for editing: the file's bytes and their reading. [`RecordFile::set`]
/// writes new values over one array's bytes, in its own dtype, so the written file is the input
/// byte for byte except those values (it unpickles into PerAct2's own classes as before).
#[derive(Debug)]
pub struct RecordFile {
    pub path: PathBuf,
    bytes: Vec<u8>,
    value: Value,
}

impl RecordFile {
    /// Reads the record of an episode folder (see [`read_record`] for the checks of its fields).
    pub fn open(dir: &Path) -> Result<Self, RlbenchError> {
        read_record(dir)?;
        let path = dir.join("low_dim_obs.pkl");
        let bytes =
            std::fs::read(&path).or_else(|e| fail(&path, format!("cannot be read: {e}")))?;
        let value = pickle::load(&bytes, CLASSES).or_else(|e| fail(&path, e.to_string()))?;
        Ok(Self { path, bytes, value })
    }

    /// The file as it stands.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Gives `field` of arm `side` ("left" or "right") at step `t` new values.
    pub fn set(
        &mut self,
        t: usize,
        side: &str,
        field: ArmField,
        values: &[f64],
    ) -> Result<(), RlbenchError> {
        let name = match field {
            ArmField::Action => format!("step {t}: misc.{side}_{}", field.key()),
            _ => format!("step {t}: {side}.{}", field.key()),
        };
        let target = self.array(t, side, field).cloned();
        let fresh = self.patch(&name, target, values)?;
        if let Some(Value::Array(a)) = self.slot(t, side, field) {
            a.data = fresh;
        }
        Ok(())
    }

    /// Writes `values` over the bytes of the array `target` (named `name` in errors); returns its
    /// new data. An array that two fields share would change both: it is refused.
    fn patch(
        &mut self,
        name: &str,
        target: Option<NdArray>,
        values: &[f64],
    ) -> Result<Vec<u8>, RlbenchError> {
        let target = target.ok_or_else(|| RlbenchError {
            path: self.path.clone(),
            what: format!("{name}: not an array in this record"),
        })?;
        let shared = target.source.as_ref().is_some_and(|r| {
            self.value
                .arrays()
                .iter()
                .filter(|a| a.source.as_ref() == Some(r))
                .count()
                > 1
        });
        if shared {
            return fail(
                &self.path,
                format!("{name}: the array is shared with another field"),
            );
        }
        pickle::patch(&mut self.bytes, &target, values)
            .or_else(|e| fail(&self.path, format!("{name}: {e}")))?;
        Ok(match &target.source {
            Some(r) => self.bytes[r.clone()].to_vec(),
            None => target.data.clone(),
        })
    }

    /// Gives the array `misc[key]` of step `t` new values (a wrist camera's
    /// `<cam>_camera_extrinsics`), in its own dtype over its own bytes, like [`RecordFile::set`].
    pub fn set_misc(&mut self, t: usize, key: &str, values: &[f64]) -> Result<(), RlbenchError> {
        let name = format!("step {t}: misc.{key}");
        let target = self
            .value
            .get("_observations")
            .and_then(|o| o.as_seq()?.get(t)?.get("misc")?.get(key)?.as_array())
            .cloned();
        let fresh = self.patch(&name, target, values)?;
        let slot = match self.value.get_mut("_observations") {
            Some(Value::List(items) | Value::Tuple(items)) => items
                .get_mut(t)
                .and_then(|o| o.get_mut("misc"))
                .and_then(|m| m.get_mut(key)),
            _ => None,
        };
        if let Some(Value::Array(a)) = slot {
            a.data = fresh;
        }
        Ok(())
    }

    /// Whether the record holds `field` of arm `side` at step `t` as an array (optional fields:
    /// velocities, forces, the gripper matrix, finger positions, the action).
    pub fn has(&self, t: usize, side: &str, field: ArmField) -> bool {
        self.array(t, side, field).is_some()
    }

    fn array(&self, t: usize, side: &str, field: ArmField) -> Option<&NdArray> {
        let obs = self.value.get("_observations")?.as_seq()?.get(t)?;
        match field {
            ArmField::Action => obs.get("misc")?.get(&format!("{side}_{}", field.key())),
            _ => obs.get(side)?.get(field.key()),
        }?
        .as_array()
    }

    fn slot(&mut self, t: usize, side: &str, field: ArmField) -> Option<&mut Value> {
        let obs = match self.value.get_mut("_observations")? {
            Value::List(items) | Value::Tuple(items) => items.get_mut(t)?,
            _ => return None,
        };
        match field {
            ArmField::Action => obs
                .get_mut("misc")?
                .get_mut(&format!("{side}_{}", field.key())),
            _ => obs.get_mut(side)?.get_mut(field.key()),
        }
    }
}

/// The image kinds of a camera's folders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageKind {
    Rgb,
    Depth,
    Mask,
}

impl ImageKind {
    fn word(self) -> &'static str {
        match self {
            ImageKind::Rgb => "rgb",
            ImageKind::Depth => "depth",
            ImageKind::Mask => "mask",
        }
    }
}

/// The PNG of camera `cam` at step `t`: PerAct2's `<cam>_<kind>/<kind>_0007.png`, or RLBench's
/// `<cam>_<kind>/7.png`; `None` when neither exists.
pub fn image_path(dir: &Path, cam: &str, kind: ImageKind, t: usize) -> Option<PathBuf> {
    let folder = dir.join(format!("{cam}_{}", kind.word()));
    [
        folder.join(format!("{}_{t:04}.png", kind.word())),
        folder.join(format!("{t}.png")),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

fn read_png(path: &Path) -> Result<image::DynamicImage, RlbenchError> {
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .or_else(|e| fail(path, format!("cannot be read: {e}")))?;
    let mut reader = reader;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    reader.limits(limits);
    reader
        .decode()
        .or_else(|e| fail(path, format!("not a readable PNG: {e}")))
}

/// An RGB frame.
pub fn read_rgb(path: &Path) -> Result<image::RgbImage, RlbenchError> {
    Ok(read_png(path)?.to_rgb8())
}

/// A depth frame in metres from RLBench's 24-bit PNG.
pub fn read_depth(path: &Path, near: f64, far: f64) -> Result<(u32, u32, Vec<f32>), RlbenchError> {
    let img = read_png(path)?;
    if img.color() != image::ColorType::Rgb8 {
        return fail(
            path,
            format!("a {:?} PNG, RLBench depth is 8-bit RGB", img.color()),
        );
    }
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    Ok((w, h, decode_depth(rgb.as_raw(), near, far)))
}

/// The 24-bit code of the far clip plane: the ray met nothing within the clip range. It is ropa's
/// invalid depth (NaN), both ways: [`decode_depth`] reads it as NaN, [`encode_depth`] writes NaN as it.
pub const FAR_CODE: u32 = 0xFF_FF_FF;

/// RLBench's 24-bit code to metres; the far code ([`FAR_CODE`]) is NaN (nothing within the clip
/// range, as a depth sensor's missing return).
pub fn decode_depth(rgb: &[u8], near: f64, far: f64) -> Vec<f32> {
    rgb.chunks_exact(3)
        .map(|p| {
            let v = (u32::from(p[0]) << 16) | (u32::from(p[1]) << 8) | u32::from(p[2]);
            if v == FAR_CODE {
                f32::NAN
            } else {
                (near + f64::from(v) / DEPTH_SCALE * (far - near)) as f32
            }
        })
        .collect()
}

/// Metres to RLBench's 24-bit code, exactly as its `float_array_to_rgb_image` does it
/// (`floor(x · scale + 0.5)` clipped to 24 bits); invalid depth (NaN) is written as the far code.
pub fn encode_depth(metres: &[f32], near: f64, far: f64) -> Vec<u8> {
    let mut out = Vec::with_capacity(metres.len() * 3);
    for &d in metres {
        let d = if d.is_finite() { f64::from(d) } else { far };
        let x = (d - near) / (far - near);
        let v = (x * DEPTH_SCALE + 0.5).floor().clamp(0.0, DEPTH_SCALE) as u32;
        out.extend_from_slice(&[(v >> 16) as u8, (v >> 8) as u8, v as u8]);
    }
    out
}

/// What `ropa inspect` says of an episode folder.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Inspection {
    pub dir: PathBuf,
    pub steps: usize,
    pub descriptions: Vec<String>,
    pub variation: Option<i64>,
    pub arms: Vec<ArmSummary>,
    pub cameras: Vec<CameraSummary>,
    /// Everything that would stop ropa reading the episode (missing or unreadable frames, sizes
    /// that change, frame counts that disagree with the record); empty when it reads.
    pub problems: Vec<String>,
}

/// One arm over the episode.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ArmSummary {
    pub side: String,
    pub joints: usize,
    pub velocities: bool,
    pub forces: bool,
    pub actions: bool,
    pub open_steps: usize,
    pub closed_steps: usize,
}

/// One camera over the episode.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CameraSummary {
    pub name: String,
    /// Width and height of its frames.
    pub size: [u32; 2],
    /// `[fx, fy, cx, cy]` at step 0, OpenCV convention (positive focal lengths).
    pub k: [f64; 4],
    /// Near and far at step 0.
    pub clip_m: [f64; 2],
    /// Its pose changes during the episode (a wrist camera).
    pub moving: bool,
    pub rgb_frames: usize,
    pub depth_frames: usize,
    pub mask_frames: usize,
    /// Smallest and largest decoded depth, metres.
    pub depth_range_m: Option<(f32, f32)>,
}

fn frame_files(dir: &Path, cam: &str, kind: ImageKind) -> usize {
    std::fs::read_dir(dir.join(format!("{cam}_{}", kind.word())))
        .map(|it| {
            it.flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
                .count()
        })
        .unwrap_or(0)
}

/// Reads the record and every frame; the record's own errors are errors, frame problems are listed.
pub fn inspect(dir: &Path) -> Result<Inspection, RlbenchError> {
    let record = read_record(dir)?;
    let n = record.steps.len();
    let mut problems = Vec::new();
    let arms = [("left", 0), ("right", 1)]
        .into_iter()
        .map(|(side, i)| {
            let arm = |s: &StepRecord| {
                if i == 0 {
                    s.left.clone()
                } else {
                    s.right.clone()
                }
            };
            let first = arm(&record.steps[0]);
            let open = record
                .steps
                .iter()
                .filter(|s| arm(s).gripper_open > 0.5)
                .count();
            ArmSummary {
                side: side.into(),
                joints: first.joint_positions.len(),
                velocities: first.joint_velocities.is_some(),
                forces: first.joint_forces.is_some(),
                actions: first.action.is_some(),
                open_steps: open,
                closed_steps: n - open,
            }
        })
        .collect();
    let mut cameras = Vec::new();
    for (c, name) in record.cameras.iter().enumerate() {
        let mut size: Option<(u32, u32)> = None;
        let mut range: Option<(f32, f32)> = None;
        for kind in [ImageKind::Rgb, ImageKind::Depth, ImageKind::Mask] {
            let files = frame_files(dir, name, kind);
            if files == 0 {
                continue;
            }
            // fewer frames: the first missing one is named below; more: the extra ones here
            if files > n {
                problems.push(format!(
                    "{}: {files} frames, the record has {n} steps",
                    dir.join(format!("{name}_{}", kind.word())).display()
                ));
            }
            for t in 0..n {
                let Some(path) = image_path(dir, name, kind, t) else {
                    problems.push(format!(
                        "{}: missing",
                        dir.join(format!("{name}_{}", kind.word()))
                            .join(format!("{}_{t:04}.png", kind.word()))
                            .display()
                    ));
                    break;
                };
                let cam = &record.steps[t].cameras[c];
                let read = match kind {
                    ImageKind::Depth => read_depth(&path, cam.near, cam.far).map(|(w, h, d)| {
                        for &x in d.iter().filter(|x| x.is_finite()) {
                            range = Some(range.map_or((x, x), |(a, b)| (a.min(x), b.max(x))));
                        }
                        (w, h)
                    }),
                    _ => read_png(&path).map(|i| (i.width(), i.height())),
                };
                match read {
                    Ok(wh) if size.is_none_or(|s| s == wh) => size = Some(wh),
                    Ok((w, h)) => {
                        let (sw, sh) = size.unwrap_or_default();
                        problems.push(format!(
                            "{}: {w}×{h}, the camera's other frames are {sw}×{sh}",
                            path.display()
                        ));
                        break;
                    }
                    Err(e) => {
                        problems.push(e.to_string());
                        break;
                    }
                }
            }
        }
        let (width, height) = size.unwrap_or((0, 0));
        let first = &record.steps[0].cameras[c];
        let moving = record
            .steps
            .iter()
            .any(|s| (s.cameras[c].extrinsics - first.extrinsics).abs().max() > 1e-9);
        let k = &first.intrinsics;
        match first.camera(name, width.max(1), height.max(1)) {
            Ok(_) => {}
            Err(e) => problems.push(format!(
                "{}: step 0: {e}",
                dir.join("low_dim_obs.pkl").display()
            )),
        }
        cameras.push(CameraSummary {
            name: name.clone(),
            size: [width, height],
            k: [k[(0, 0)].abs(), k[(1, 1)].abs(), k[(0, 2)], k[(1, 2)]],
            clip_m: [first.near, first.far],
            moving,
            rgb_frames: frame_files(dir, name, ImageKind::Rgb),
            depth_frames: frame_files(dir, name, ImageKind::Depth),
            mask_frames: frame_files(dir, name, ImageKind::Mask),
            depth_range_m: range,
        });
    }
    Ok(Inspection {
        dir: dir.to_path_buf(),
        steps: n,
        descriptions: record.descriptions,
        variation: record.variation,
        arms,
        cameras,
        problems,
    })
}

/// How an RLBench episode becomes ropa's episode model (`ropa convert`).
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// Steps per second (RLBench's demos step the simulation at 20 Hz).
    pub fps: f64,
    /// The cameras to take, in this order; `None`: every camera that does not move.
    pub cameras: Option<Vec<String>>,
    /// The `[episode]` table of a task: the episode takes its joint names, topics and cameras
    /// (in its order, `cameras` is then ignored). `None`: Panda names, `/<cam>/rgb` topics.
    pub layout: Option<EpisodeConfig>,
    /// Cameras that move (wrist cameras) with the mount on their arm's TCP that explains their
    /// recorded poses (fitted by `ropa augment`, which knows the arms): such a camera can be taken,
    /// as a camera mounted on that arm. A moving camera without one is refused.
    pub mounts: BTreeMap<String, crate::camera::Mount>,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self {
            fps: 20.0,
            cameras: None,
            layout: None,
            mounts: BTreeMap::new(),
        }
    }
}

/// The recorded gripper value written for each arm: the travel of one Franka finger
/// (`gripper_joint_positions[0]`, metres, 0.04 open), i.e. `[rig.*] gripper = { driver =
/// "franka_finger_m" }`; the command is `gripper_open × 0.04` in the same units.
pub const FINGER_OPEN_M: f64 = 0.04;

fn panda_joints(side: &str) -> Vec<String> {
    (1..=7).map(|i| format!("{side}_panda_joint{i}")).collect()
}

/// An RLBench episode as ropa's episode: the metadata, the `[episode]` table that names its topics
/// (Panda joint names `left_panda_joint1…7`, grippers `left_panda_finger_joint1`, per camera
/// `/<cam>/rgb`, `/<cam>/depth`, `/<cam>/camera_info` and the optical frame `<cam>_optical`), and
/// the indices into [`Record::cameras`] of the cameras taken.
pub fn episode_layout(
    record: &Record,
    options: &EpisodeOptions,
) -> Result<(EpisodeMeta, EpisodeConfig, Vec<usize>), RlbenchError> {
    let pkl = record.dir.join("low_dim_obs.pkl");
    if !(options.fps.is_finite() && options.fps > 0.0 && options.fps <= 10_000.0) {
        return fail(
            &record.dir,
            format!("fps {} (0 < fps ≤ 10000 expected)", options.fps),
        );
    }
    let moves = |c: usize| {
        let first = record.steps[0].cameras[c].extrinsics;
        record
            .steps
            .iter()
            .any(|s| (s.cameras[c].extrinsics - first).abs().max() > 1e-9)
    };
    let wanted: Option<Vec<String>> = match &options.layout {
        Some(l) => Some(l.cameras.iter().map(|c| c.name.clone()).collect()),
        None => options.cameras.clone(),
    };
    let chosen: Vec<usize> = match &wanted {
        None => (0..record.cameras.len()).filter(|&c| !moves(c)).collect(),
        Some(names) => {
            let mut v = Vec::with_capacity(names.len());
            for name in names {
                let Some(c) = record.cameras.iter().position(|n| n == name) else {
                    return fail(
                        &pkl,
                        format!(
                            "no camera `{name}` (the record has {})",
                            record.cameras.join(", ")
                        ),
                    );
                };
                if moves(c) && !options.mounts.contains_key(name) {
                    return fail(
                        &pkl,
                        format!(
                            "camera `{name}` moves with the arm: `ropa augment` takes it as mounted \
                             on its arm's TCP (fitted from the record), a conversion takes fixed \
                             cameras only (leave it out)"
                        ),
                    );
                }
                v.push(c);
            }
            v
        }
    };
    if chosen.is_empty() {
        return fail(&pkl, "no fixed camera to take");
    }
    let mut cameras = Vec::with_capacity(chosen.len());
    let mut configs = Vec::with_capacity(chosen.len());
    for &c in &chosen {
        let name = &record.cameras[c];
        let Some(first) = image_path(&record.dir, name, ImageKind::Rgb, 0) else {
            return fail(
                &record.dir.join(format!("{name}_rgb")),
                "no frame for step 0",
            );
        };
        let img = read_png(&first)?;
        let mut cam = record.steps[0].cameras[c]
            .camera(name, img.width(), img.height())
            .or_else(|e| fail(&pkl, e))?;
        let camera_config = match &options.layout {
            Some(l) => l.cameras.iter().find(|k| &k.name == name).cloned(),
            None => None,
        }
        .unwrap_or_else(|| CameraConfig {
            name: name.clone(),
            image: format!("/{name}/rgb"),
            depth: format!("/{name}/depth"),
            camera_info: format!("/{name}/camera_info"),
            optical_frame: format!("{name}_optical"),
        });
        cam.frame_id = camera_config.optical_frame.clone();
        cam.mount = options.mounts.get(name).cloned();
        configs.push(camera_config);
        cameras.push(cam);
    }
    let config = match &options.layout {
        Some(l) => {
            for (side, names, arm) in [
                ("left", &l.left_joints, &record.steps[0].left),
                ("right", &l.right_joints, &record.steps[0].right),
            ] {
                if names.len() != arm.joint_positions.len() {
                    return fail(
                        &pkl,
                        format!(
                            "step 0: {side}.joint_positions: {} values, the task's episode.{side}_joints names {}",
                            arm.joint_positions.len(),
                            names.len()
                        ),
                    );
                }
            }
            EpisodeConfig {
                cameras: configs,
                ..l.clone()
            }
        }
        None if record.steps[0].left.joint_positions.len() != 7
            || record.steps[0].right.joint_positions.len() != 7 =>
        {
            return fail(
                &pkl,
                format!(
                    "step 0: {} and {} joint positions: Panda names need 7 per arm (name them with a task config: --config TASK.toml)",
                    record.steps[0].left.joint_positions.len(),
                    record.steps[0].right.joint_positions.len()
                ),
            )
        }
        None => EpisodeConfig {
            reference_topic: configs[0].image.clone(),
            left_joints: panda_joints("left"),
            left_gripper_joint: "left_panda_finger_joint1".into(),
            right_joints: panda_joints("right"),
            right_gripper_joint: "right_panda_finger_joint1".into(),
            cameras: configs,
            ..EpisodeConfig::default()
        },
    };
    let arm = |config: &EpisodeConfig, left: bool| ArmInfo {
        joints: if left {
            config.left_joints.clone()
        } else {
            config.right_joints.clone()
        },
        gripper_joint: if left {
            config.left_gripper_joint.clone()
        } else {
            config.right_gripper_joint.clone()
        },
    };
    let mut provenance = BTreeMap::new();
    provenance.insert("source_format".into(), "rlbench".into());
    provenance.insert("source".into(), record.dir.display().to_string());
    provenance.insert("fps".into(), options.fps.to_string());
    if let Some(v) = record.variation {
        provenance.insert("variation".into(), v.to_string());
    }
    provenance.insert(
        "gripper".into(),
        "gripper_joint_positions[0] (the Franka hand: one finger's travel, 0.04 m open; [rig.*] gripper = { driver = \"franka_finger_m\" }); command = gripper_open × 0.04 m"
            .into(),
    );
    let meta = EpisodeMeta {
        format_version: crate::episode::EPISODE_FORMAT_VERSION,
        language_goal: record.descriptions.first().cloned(),
        arms: [arm(&config, true), arm(&config, false)],
        cameras,
        provenance,
        source: Some(record.dir.clone()),
        tf_static: BTreeMap::new(),
    };
    Ok((meta, config, chosen))
}

fn arm_state(arm: &ArmRecord) -> ArmState {
    let finger = arm
        .gripper_joint_positions
        .as_ref()
        .and_then(|g| g.first().copied())
        .unwrap_or(arm.gripper_open * FINGER_OPEN_M);
    ArmState {
        positions: arm.joint_positions.clone(),
        velocities: arm.joint_velocities.clone().unwrap_or_default(),
        efforts: arm.joint_forces.clone().unwrap_or_default(),
        gripper_position: finger,
        action: ArmAction {
            joint_positions: arm
                .action
                .clone()
                .unwrap_or_else(|| arm.joint_positions.clone()),
            gripper: arm.gripper_open * FINGER_OPEN_M,
        },
    }
}

/// Step `t` of the episode with the frames of the cameras `chosen` (from [`episode_layout`]), each
/// checked against its camera's size.
pub fn episode_step(
    record: &Record,
    meta: &EpisodeMeta,
    chosen: &[usize],
    t: usize,
    fps: f64,
) -> Result<Step, RlbenchError> {
    let step = &record.steps[t];
    let mut frames = Vec::with_capacity(chosen.len());
    for (cam, &c) in meta.cameras.iter().zip(chosen) {
        let path = |kind: ImageKind| {
            image_path(&record.dir, &cam.name, kind, t).ok_or_else(|| RlbenchError {
                path: record.dir.join(format!("{}_{}", cam.name, kind.word())),
                what: format!("no frame for step {t}"),
            })
        };
        let rgb_path = path(ImageKind::Rgb)?;
        let rgb = read_rgb(&rgb_path)?;
        let depth_path = path(ImageKind::Depth)?;
        let rec = &step.cameras[c];
        let (w, h, metres) = read_depth(&depth_path, rec.near, rec.far)?;
        for (p, size) in [(&rgb_path, rgb.dimensions()), (&depth_path, (w, h))] {
            if size != (cam.width, cam.height) {
                return fail(
                    p,
                    format!(
                        "{}×{}, the camera's frames are {}×{}",
                        size.0, size.1, cam.width, cam.height
                    ),
                );
            }
        }
        frames.push(CameraFrame {
            rgb,
            depth: DepthImage {
                width: w,
                height: h,
                metres,
            },
        });
    }
    Ok(Step {
        time_ns: (t as f64 * 1e9 / fps).round() as u64,
        left: arm_state(&step.left),
        right: arm_state(&step.right),
        cameras: frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_codes_round_trip_within_half_a_step() {
        let (near, far) = (0.01, 4.51);
        let step = (far - near) / DEPTH_SCALE;
        let d: Vec<f32> = (0..1000).map(|i| 0.01 + i as f32 * 0.0045).collect();
        let back = decode_depth(&encode_depth(&d, near, far), near, far);
        for (a, b) in d.iter().zip(&back) {
            // f32 output: its own rounding (≤ 2.4e-7 m at 4.5 m) on top of half a code step
            assert!(f64::from((a - b).abs()) <= 0.5 * step + 5e-7, "{a} {b}");
        }
        // known answers: the bytes of far, near and one step above near
        assert_eq!(encode_depth(&[4.51], near, far), vec![255, 255, 255]);
        assert_eq!(encode_depth(&[0.01], near, far), vec![0, 0, 0]);
        assert_eq!(
            decode_depth(&[0, 1, 0], near, far)[0],
            (near + 256.0 * step) as f32
        );
    }

    #[test]
    fn pyrep_intrinsics_become_opencv_cameras_with_the_same_pixels() {
        // camera at (0, 0, 2) looking down (+z of its frame = world −z), PyRep's negative focals
        let mut e = Matrix4::identity();
        e[(1, 1)] = -1.0;
        e[(2, 2)] = -1.0;
        e[(2, 3)] = 2.0;
        let k = Matrix3::new(-100.0, 0.0, 64.0, 0.0, -100.0, 64.0, 0.0, 0.0, 1.0);
        let rec = CameraRecord {
            extrinsics: e,
            intrinsics: k,
            near: 0.01,
            far: 5.0,
        };
        let cam = rec.camera("front", 128, 128).unwrap();
        let p = nalgebra::Point3::new(0.2, 0.1, 0.5);
        // PyRep: u·d = K · camera_from_world · p
        let pc = e.try_inverse().unwrap() * p.to_homogeneous();
        let uvw = k * pc.xyz();
        let (u, v) = (uvw.x / uvw.z, uvw.y / uvw.z);
        let (cu, cv, z) = cam.project(&p).unwrap();
        assert!(
            (cu - u).abs() < 1e-9 && (cv - v).abs() < 1e-9,
            "{cu} {cv} vs {u} {v}"
        );
        assert!((z - 1.5).abs() < 1e-12);
    }
}

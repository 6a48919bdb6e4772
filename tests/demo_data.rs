//! `ropa demo-data` (issue 6): generated episodes checked against independent recomputations of
//! their own truth: efforts vs RNEA + friction (+ Jᵀ·wrench in contact), contact detection F1,
//! grasp closure on the truth poses, clearances, files (topics, sizes, counts, task.toml),
//! table depth vs the analytic plane, determinism, and render-truth at the recorded joints.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use nalgebra::{DVector, Point3, Vector3};
use ropa::contact::{detect_arm, ArmSignals, ContactConfig};
use ropa::demo::motion::{
    clearances, EFFORT_NOISE, FRICTION_COULOMB, FRICTION_EPSILON, FRICTION_VISCOUS,
};
use ropa::demo::scene::ObjectShape;
use ropa::demo::{demo_rig, generate_episode, DemoEpisode, DemoOptions};
use ropa::robot::rig::{Rig, Side};
use ropa::robot::{frame_jacobian, rnea, RobotData};

/// Efforts minus RNEA and friction (six arm joints) per step.
fn residuals(rig: &Rig, ep: &DemoEpisode, a: usize) -> Vec<Vec<f64>> {
    let arm = rig.arm(Side::BOTH[a]);
    let mut data = RobotData::new(&arm.model);
    let t = &ep.motion.arms[a];
    let g = arm.world_from_base.rotation.inverse() * Vector3::new(0.0, 0.0, -9.81);
    let mut tau = vec![0.0; 7];
    (0..t.q.len())
        .map(|k| {
            rnea(
                &arm.model,
                &mut data,
                &t.q[k],
                &t.v[k],
                &t.a[k],
                [g.x, g.y, g.z],
                &mut tau,
            )
            .unwrap();
            (0..6)
                .map(|i| {
                    let v = t.v[k][i];
                    let friction = FRICTION_VISCOUS[i] * v
                        + FRICTION_COULOMB[i] * (v / FRICTION_EPSILON).tanh();
                    t.effort[k][i] - tau[i] - friction
                })
                .collect()
        })
        .collect()
}

#[test]
fn efforts_without_object_are_rnea_friction_and_noise() {
    let rig = demo_rig().unwrap();
    let options = DemoOptions {
        with_object: false,
        ..DemoOptions::default()
    };
    for a in 0..2 {
        let mut all: Vec<Vec<f64>> = Vec::new();
        for i in 0..4 {
            let ep = generate_episode(&rig, &options, i).unwrap();
            assert!(ep.motion.arms[a].contact.iter().all(|c| !c));
            all.extend(residuals(&rig, &ep, a));
        }
        for j in 0..6 {
            let x: Vec<f64> = all.iter().map(|r| r[j]).collect();
            let n = x.len() as f64;
            let mean = x.iter().sum::<f64>() / n;
            let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            eprintln!(
                "arm {a} joint {j}: residual mean {mean:+.4}, sd {sd:.4} (σ {})",
                EFFORT_NOISE[j]
            );
            // 480 samples: the sd is within ±15 % of σ, the mean within 4 σ/√n
            assert!(
                (sd / EFFORT_NOISE[j] - 1.0).abs() < 0.15,
                "joint {j}: sd {sd}"
            );
            assert!(
                mean.abs() < 4.0 * EFFORT_NOISE[j] / n.sqrt(),
                "joint {j}: mean {mean}"
            );
        }
    }
}

#[test]
fn efforts_in_contact_differ_by_jacobian_transpose_wrench() {
    let rig = demo_rig().unwrap();
    let options = DemoOptions {
        noise: false,
        ..DemoOptions::default()
    };
    for i in 0..2 {
        let ep = generate_episode(&rig, &options, i).unwrap();
        for a in 0..2 {
            let arm = rig.arm(Side::BOTH[a]);
            let mut data = RobotData::new(&arm.model);
            let res = residuals(&rig, &ep, a);
            let t = &ep.motion.arms[a];
            let mut contact_steps = 0;
            for (k, res_k) in res.iter().enumerate() {
                let w = t.wrench_in_world[k];
                let r = arm.world_from_base.rotation.inverse();
                let f = r * Vector3::new(w[0], w[1], w[2]);
                let m = r * Vector3::new(w[3], w[4], w[5]);
                let jac = frame_jacobian(&arm.model, &mut data, &t.q[k], arm.tcp).unwrap();
                let ext =
                    -(jac.transpose() * DVector::from_vec(vec![f.x, f.y, f.z, m.x, m.y, m.z]));
                for j in 0..6 {
                    assert!(
                        (res_k[j] - ext[j]).abs() < 1e-6,
                        "ep {i} arm {a} step {k} joint {j}: {} vs {}",
                        res_k[j],
                        ext[j]
                    );
                }
                if t.contact[k] {
                    contact_steps += 1;
                    // the weight and the squeeze show at the joints
                    assert!(ext.norm() > 1.0, "step {k}: |Jᵀw| = {}", ext.norm());
                } else {
                    assert!(ext.norm() == 0.0);
                }
            }
            assert!(contact_steps > 40, "{contact_steps} contact steps");
        }
    }
}

#[test]
fn contact_detector_finds_the_true_contacts() {
    let rig = demo_rig().unwrap();
    let options = DemoOptions::default();
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    for i in 0..4 {
        let ep = generate_episode(&rig, &options, i).unwrap();
        for a in 0..2 {
            let arm = rig.arm(Side::BOTH[a]);
            let mut data = RobotData::new(&arm.model);
            let t = &ep.motion.arms[a];
            let time: Vec<f64> = (0..t.q.len()).map(|k| k as f64 / options.hz).collect();
            let effort: Vec<Vec<f64>> = t
                .effort
                .iter()
                .map(|e| e.iter().copied().chain([0.0]).collect())
                .collect();
            let signals = ArmSignals {
                arm: Side::BOTH[a].name(),
                time_s: &time,
                position: &t.q,
                velocity: Some(&t.velocity),
                effort: &effort,
                gripper: None,
            };
            let g = arm.world_from_base.rotation.inverse() * Vector3::new(0.0, 0.0, -9.81);
            let flags = detect_arm(
                &arm.model,
                &mut data,
                [g.x, g.y, g.z],
                arm.model.chain_joints(),
                &signals,
                &ContactConfig::default(),
            )
            .unwrap()
            .flags;
            for (f, c) in flags.iter().zip(&t.contact) {
                match (f, c) {
                    (true, true) => tp += 1,
                    (true, false) => fp += 1,
                    (false, true) => fn_ += 1,
                    _ => {}
                }
            }
        }
    }
    let precision = tp as f64 / (tp + fp).max(1) as f64;
    let recall = tp as f64 / (tp + fn_).max(1) as f64;
    let f1 = 2.0 * precision * recall / (precision + recall).max(1e-12);
    eprintln!("contact F1 {f1:.4} (precision {precision:.4}, recall {recall:.4}) over 4 episodes x 2 arms");
    assert!(f1 >= 0.9, "F1 {f1}");
}

#[test]
fn grippers_close_on_the_object_and_arms_keep_clear() {
    let rig = demo_rig().unwrap();
    let options = DemoOptions::default();
    let mut kinds = Vec::new();
    for i in 0..4 {
        let ep = generate_episode(&rig, &options, i).unwrap();
        let m = &ep.motion;
        kinds.push(matches!(ep.scene.object.shape, ObjectShape::Ball { .. }));
        for k in 0..m.phase.len() {
            let (arm_arm, self_clear, tcp) =
                clearances(&rig, &m.arms[0].q[k], &m.arms[1].q[k]).unwrap();
            assert!(
                arm_arm > 0.0 && self_clear > 0.0 && tcp > 0.05,
                "ep {i} step {k}: {arm_arm} {self_clear} {tcp}"
            );
            for a in 0..2 {
                let arm = rig.arm(Side::BOTH[a]);
                arm.model.check_limits("q", &m.arms[a].q[k], 0.0).unwrap();
                for (j, lim) in arm.model.limits().iter().enumerate() {
                    assert!(m.arms[a].v[k][j].abs() <= lim.velocity);
                }
                if k > 0 {
                    // continuous joints: no branch jumps between steps
                    for j in 0..6 {
                        assert!((m.arms[a].q[k][j] - m.arms[a].q[k - 1][j]).abs() < 0.2);
                    }
                }
                if !m.arms[a].contact[k] {
                    continue;
                }
                // the two pad centres lie on the object's surface
                let tcp = m.arms[a].world_from_tcp[k];
                let opening = m.arms[a].q[k][6];
                let object_from_world = m.world_from_object[k].inverse();
                for s in [0.5, -0.5] {
                    let pad = tcp * Point3::new(0.0, s * opening, 0.0);
                    let p = object_from_world * pad;
                    let gap = match &ep.scene.object.shape {
                        ObjectShape::Ball { radius_m, .. } => p.coords.norm() - radius_m,
                        ObjectShape::Tray {
                            size_m, handle_m, ..
                        } => {
                            let centre_z = 0.5 * (size_m[2] - handle_m[2]);
                            (p.z - centre_z).abs() - 0.5 * handle_m[2]
                        }
                    };
                    assert!(
                        gap.abs() < 1e-6,
                        "ep {i} step {k} arm {a}: pad {gap} m off the surface"
                    );
                }
            }
        }
    }
    assert!(
        kinds.contains(&true) && kinds.contains(&false),
        "both object kinds"
    );
}

/// Every file below `dir` (the meshed model's `meshes/` included), by its path relative to `dir`.
fn read_all(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        let mut paths: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        paths.sort();
        for p in paths {
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let name = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((name, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out
}

#[test]
fn files_depth_determinism_and_render_truth() {
    let root = std::env::temp_dir().join(format!("ropa-demo-{}", std::process::id()));
    let (dir_a, dir_b) = (root.join("a"), root.join("b"));
    let options = DemoOptions {
        episodes: 1,
        steps: 60,
        cameras: 4,
        size: 48,
        ..DemoOptions::default()
    };
    let t0 = std::time::Instant::now();
    ropa::demo::write_dataset(&dir_a, &options).unwrap();
    eprintln!(
        "1 x 60 steps x 4 cameras at 48 px: {:.2} s (debug build)",
        t0.elapsed().as_secs_f64()
    );
    ropa::demo::write_dataset(&dir_b, &options).unwrap();
    let (a, b) = (read_all(&dir_a), read_all(&dir_b));
    // the episode, its truth, task.toml, and the meshed model (URDF, meshes, licences, sources)
    let names: Vec<&str> = a.iter().map(|f| f.0.as_str()).collect();
    for want in [
        "episode_0000.mcap",
        "episode_0000.truth.json",
        "task.toml",
        "ur5_meshes.urdf",
    ] {
        assert!(names.contains(&want), "{want} missing: {names:?}");
    }
    assert_eq!(a.len(), 4 + ropa::demo::DEMO_MODEL.len() - 1, "{names:?}");
    assert!(
        names.iter().any(|n| n.ends_with("ur5/LICENSE")),
        "{names:?}"
    );
    for (fa, fb) in a.iter().zip(&b) {
        assert_eq!(fa.0, fb.0);
        assert!(
            fa.1 == fb.1,
            "{} differs between two runs with the same seed",
            fa.0
        );
    }

    // the task config loads and reads the episode: topics, sizes, counts
    let task = ropa::task::Task::load(&dir_a.join("task.toml")).unwrap();
    let files = task.episode_files().unwrap();
    assert_eq!(files, vec![dir_a.join("episode_0000.mcap")]);
    let episode = ropa::episode::read_episode(&files[0], &task.file.episode).unwrap();
    assert_eq!(episode.steps.len(), 60);
    assert_eq!(episode.meta.cameras.len(), 4);
    assert_eq!(episode.meta.arms[0].joints.len(), 6);
    for step in &episode.steps {
        for frame in &step.cameras {
            assert_eq!(frame.rgb.dimensions(), (48, 48));
            assert_eq!(frame.depth.metres.len(), 48 * 48);
        }
    }
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir_a.join("episode_0000.truth.json")).unwrap())
            .unwrap();
    assert_eq!(truth["contact"]["left"].as_array().unwrap().len(), 60);
    assert_eq!(truth["phase"].as_array().unwrap().len(), 60);
    assert_eq!(truth["object_poses"][0].as_array().unwrap().len(), 7);

    // a pixel on the table has the table's analytic depth (front camera, a table point in front of
    // the workspace)
    let cam = &episode.meta.cameras[0];
    let p = cam.world_from_camera.inverse() * Point3::new(0.65, 0.1, 0.0);
    let (u, v) = (
        (cam.fx * p.x / p.z + cam.cx).round(),
        (cam.fy * p.y / p.z + cam.cy).round(),
    );
    // the ray through that pixel centre meets the plane z = 0 at depth …
    let dir_cam = Vector3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
    let dir_world = cam.world_from_camera.rotation * dir_cam;
    let origin = cam.world_from_camera.translation.vector;
    let expected = -origin.z / dir_world.z;
    let mut worst: f64 = 0.0;
    for step in &episode.steps {
        let d = f64::from(step.cameras[0].depth.metres[(v as usize) * 48 + u as usize]);
        worst = worst.max((d - expected).abs());
    }
    eprintln!(
        "table pixel ({u}, {v}): analytic depth {expected:.4} m, worst error {:.5} m",
        worst
    );
    assert!(worst <= 1e-3, "table depth error {worst} m");

    // render-truth at the recorded joints reproduces the recorded images
    let mut ctx = ropa::render::RenderContext::new().unwrap();
    for k in [0usize, 30] {
        let step = &episode.steps[k];
        let q = |s: &ropa::episode::ArmState| {
            s.positions
                .iter()
                .copied()
                .chain([s.gripper_position])
                .collect::<Vec<_>>()
        };
        let frames =
            ropa::demo::render_truth(&mut ctx, &files[0], k, &q(&step.left), &q(&step.right))
                .unwrap();
        for (c, f) in frames.iter().enumerate() {
            let diff = f
                .rgb
                .as_raw()
                .iter()
                .zip(step.cameras[c].rgb.as_raw())
                .filter(|(x, y)| x.abs_diff(**y) > 2)
                .count();
            assert!(diff <= 5, "step {k} camera {c}: {diff} pixels differ");
        }
        // moved joints change the image
        let mut ql = q(&step.left);
        ql[0] += 0.3;
        let moved = ropa::demo::render_truth(&mut ctx, &files[0], k, &ql, &q(&step.right)).unwrap();
        assert!(moved[0].rgb != frames[0].rgb);
    }
    std::fs::remove_dir_all(&root).ok();
}

#[test]
fn options_are_validated() {
    let bad = DemoOptions {
        cameras: 2,
        ..DemoOptions::default()
    };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("cameras"), "{err}");
}

#[test]
fn demo_config_matches_the_writer() {
    let task =
        ropa::task::Task::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml"))
            .unwrap();
    assert_eq!(task.file.episode, ropa::demo::episode_config(1));
    assert_eq!(task.file.perturb.table_height_m, ropa::demo::TABLE_HEIGHT_M);
}

//! `ropa augment` on RLBench / PerAct2 episode folders (`[dataset] format = "rlbench"`), end to end.
//!
//! A twin episode (`ropa demo-data`) is written as a PerAct2 episode folder by Python's own tools
//! (`tests/python/twin_as_peract2.py`: the `mcap_ros2` reader, PerAct2's classes pickled by Python,
//! Pillow PNGs, `gripper_pose` from Pinocchio's forward kinematics). The same episode is augmented
//! twice with the same config: from the MCAP file, and from the folder. Checked:
//! - the two runs augment alike: the same states replaced with the same perturbations and seeds,
//!   the same joint states and actions, the same images (the folder's depth is RLBench's 24-bit
//!   code of the twin's millimetres, so depth agrees within the code's step);
//! - `DIR/rlbench/<task>/all_variations/episodes/episode0` is the input folder byte for byte;
//!   `episode1` too, except exactly `low_dim_obs.pkl`, the replaced steps' RGB and depth PNGs and
//!   `ropa_provenance.json`;
//! - the written record unpickles in Python into PerAct2's classes; it differs from the input only at
//!   the replaced steps and only in joint positions, velocities, forces, the gripper pose and matrix
//!   and the executed action, which equal the augmented MCAP's values; its gripper poses agree with
//!   Pinocchio's forward kinematics of the written joints (every step);
//! - the replaced PNGs decode to the augmented MCAP's pixels (RGB exactly, depth within half a code
//!   step; missing returns as the far code).
//!
//! Needs the project venv (`ROPA_VENV`, exported by `make test`), unless `ROPA_SKIP_PYTHON_TESTS=1`.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use ropa::dataset::rlbench;
use ropa::episode::read_episode;
use ropa::pipeline::augment::EpisodeProvenance;
use ropa::task::Task;

const NAME: &str = "lift_ball-all_variations-episode0";

fn python() -> Option<PathBuf> {
    match std::env::var_os("ROPA_VENV") {
        Some(v) if Path::new(&v).join("bin/python").exists() => {
            Some(Path::new(&v).join("bin/python"))
        }
        _ if std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1") => None,
        _ => panic!("ROPA_VENV is not set or has no bin/python: run `make test`, or set ROPA_SKIP_PYTHON_TESTS=1"),
    }
}

fn run(c: &mut Command) -> String {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{c:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn ropa() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ropa"));
    c.env("ROPA_LOG", "warn").env("OMP_NUM_THREADS", "1");
    c
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

/// Every file under `dir`, relative.
fn files(dir: &Path) -> BTreeSet<PathBuf> {
    fn walk(root: &Path, dir: &Path, acc: &mut BTreeSet<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            if e.path().is_dir() {
                walk(root, &e.path(), acc);
            } else {
                acc.insert(e.path().strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    let mut acc = BTreeSet::new();
    walk(dir, dir, &mut acc);
    acc
}

/// `field` of an arm or of `misc` in a `--dump` of a record, at step `t`.
fn field<'a>(dump: &'a Value, t: usize, path: &[&str]) -> &'a Value {
    let mut v = &dump["_observations"][t];
    for p in path {
        v = &v[*p];
    }
    v
}

fn values(v: &Value) -> Vec<f64> {
    v["values"]
        .as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// The same JSON tree, numbers within `tol` of each other.
fn close(a: &Value, b: &Value, tol: f64) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            (x.as_f64().unwrap() - y.as_f64().unwrap()).abs() <= tol
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| close(p, q, tol))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| close(v, w, tol)))
        }
        _ => a == b,
    }
}

/// The twin's task config for its RLBench folder at `path`: no bases (they are fitted from the
/// record), the gripper as the Franka hand's finger travel (0.04 m open) mapped onto the 2F-85
/// opening of the twin's model.
fn folder_config(twin_task: &str, path: &str) -> String {
    twin_task
        .lines()
        .filter(|l| !l.starts_with("world_from_base"))
        .collect::<Vec<_>>()
        .join("\n")
        .replace(
            "path = \".\"",
            &format!("path = \"{path}\"\nformat = \"rlbench\"\nfps = 10"),
        )
        .replace(
            "gripper_joint = \"robotiq_opening_joint\"",
            "gripper_joint = \"robotiq_opening_joint\"\ngripper = { recorded_open = 0.04, recorded_closed = 0.0 }",
        )
}

/// `ropa augment --config CONFIG --out OUT` in `dir`, which must succeed.
fn augment_in(dir: &Path, config: &str, out: &str) {
    run(ropa().current_dir(dir).args([
        "augment",
        "--config",
        config,
        "--no-progress",
        "--out",
        out,
    ]));
}

/// `ropa demo-data`: one 60-step twin episode in `dir` (`episode_0000.mcap`, `task.toml`).
fn make_twin(dir: &Path, size: u32, seed: u64) {
    run(ropa()
        .args(["demo-data", "--out"])
        .arg(dir)
        .args(["--episodes", "1", "--steps", "60"])
        .args(["--size", &size.to_string(), "--seed", &seed.to_string()]));
}

#[test]
fn peract2_folders_are_augmented_and_written_back_in_their_own_layout() {
    let Some(py) = python() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("ropa-rlbench-augment-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    make_twin(&dir.join("twin"), 48, 5);
    // the MCAP dataset under the name the folder converts to (the perturbation seeds follow the name)
    std::fs::create_dir_all(dir.join("mcap")).unwrap();
    std::fs::copy(
        dir.join("twin/episode_0000.mcap"),
        dir.join(format!("mcap/{NAME}.mcap")),
    )
    .unwrap();
    let input = dir.join("peract2/lift_ball/all_variations/episodes/episode0");
    run(Command::new(&py)
        .arg(script("twin_as_peract2.py"))
        .arg(dir.join("twin/episode_0000.mcap"))
        .arg(dir.join("twin/task.toml"))
        .arg(&input)
        .arg("--wrist-camera"));
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
    let twin_task = std::fs::read_to_string(dir.join("twin/task.toml"))
        .unwrap()
        .replace(
            "urdf = \"ur5_meshes.urdf\"",
            "urdf = \"twin/ur5_meshes.urdf\"",
        );
    let tail = format!(
        "\n[augment]\nsynth_batch = 3\nframes_in_flight = 20\n\n[synth]\nrgb_model = \"{m}/demo-rgb\"\ndepth_model = \"{m}/demo-depth\"\nsteps = 3\ndepth_steps = 3\n",
        m = models.display()
    );
    let mcap_task = twin_task.replace("path = \".\"", "path = \"mcap\"") + &tail;
    // the folder records the Franka hand's finger travel (0.04 m open); the twin's model joint is
    // the 2F-85 opening
    // and the folder's config gives no bases: they are fitted from the recorded gripper poses
    let folder_task = folder_config(&twin_task, "peract2/lift_ball") + &tail;
    std::fs::write(dir.join("mcap.toml"), &mcap_task).unwrap();
    std::fs::write(dir.join("folder.toml"), &folder_task).unwrap();
    for (config, out) in [("mcap.toml", "out-mcap"), ("folder.toml", "out-folder")] {
        augment_in(&dir, config, out);
    }

    // the bases fitted from the record are the twin's
    let converted = dir.join(format!("out-folder/converted/{NAME}.mcap"));
    let meta = ropa::episode::EpisodeReader::open_joints(
        &converted,
        &Task::load(&dir.join("folder.toml")).unwrap().file.episode,
    )
    .unwrap()
    .meta()
    .clone();
    for (side, y) in [("left", 0.45), ("right", -0.45)] {
        let fit = &meta.provenance[&format!("{side}_base_fit")];
        assert!(fit.contains("within 0.000 mm / 0.000 mrad"), "{fit}");
        let base = meta
            .world_from("world", &format!("{side}_base_link"))
            .unwrap();
        assert!(
            (base.translation.vector - nalgebra::Vector3::new(0.0, y, 0.0)).norm() < 1e-9,
            "{base}"
        );
    }

    // the wrist camera agrees with forward kinematics of the recorded joints on its arm's TCP
    let mount = &meta.provenance["camera_wrist_left_mount"];
    assert!(
        mount.contains("on the left arm's TCP at [0.0000, 0.0500, -0.0800] m, 0.3000 rad")
            && mount.contains("within 0.000 mm / 0.000 mrad over 60 steps"),
        "{mount}"
    );

    // training pairs straight from the folders (converted once, then kept)
    for expected in [
        "1 view(s) written (60 frames), 0 up to date",
        "0 view(s) written (0 frames), 1 up to date",
    ] {
        let said = run(ropa().current_dir(&dir).args([
            "export-pairs",
            "--config",
            "folder.toml",
            "--out",
            "pairs",
        ]));
        assert!(said.contains(expected), "{said}");
    }
    for f in ["rgb.npy", "skeleton.npy", "depth.npy", "goal.txt"] {
        assert!(
            dir.join(format!("pairs/{NAME}__front")).join(f).is_file(),
            "{f}"
        );
    }

    // the two runs augment alike
    let prov = |out: &str| {
        EpisodeProvenance::read(&dir.join(out).join(format!("provenance/{NAME}.json"))).unwrap()
    };
    let (pm, pf) = (prov("out-mcap"), prov("out-folder"));
    let replaced: Vec<usize> = pf.replaced().map(|s| s.step).collect();
    assert!(replaced.len() >= 5, "{replaced:?}");
    assert_eq!(replaced, pm.replaced().map(|s| s.step).collect::<Vec<_>>());
    for (a, b) in pm.states.iter().zip(&pf.states) {
        assert_eq!(a.contact, b.contact, "step {}", a.step);
        assert_eq!(a.synthesis_seeds, b.synthesis_seeds, "step {}", a.step);
        // the gripper goes through the finger-travel units and back: 1 ulp
        let (x, y) = (
            serde_json::to_value(&a.perturbation).unwrap(),
            serde_json::to_value(&b.perturbation).unwrap(),
        );
        assert!(close(&x, &y, 1e-12), "step {}: {x} vs {y}", a.step);
    }
    let task = Task::load(&dir.join("folder.toml")).unwrap();
    let config = &task.file.episode;
    let em = read_episode(&dir.join(format!("out-mcap/augmented/{NAME}.mcap")), config).unwrap();
    let ef = read_episode(
        &dir.join(format!("out-folder/augmented/{NAME}.mcap")),
        config,
    )
    .unwrap();
    assert_eq!(em.steps.len(), ef.steps.len());
    let code_step = 1e-6_f32; // the folder's far - near is 2^24 - 1 µm
    for (t, (a, b)) in em.steps.iter().zip(&ef.steps).enumerate() {
        // the fitted bases are the configured ones within 1e-15 m: so are the IK solutions
        let near = |x: &[f64], y: &[f64]| {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() < 1e-9)
        };
        for (x, y) in [
            (&a.left.positions, &b.left.positions),
            (&a.right.positions, &b.right.positions),
            (&a.left.velocities, &b.left.velocities),
            (&a.right.efforts, &b.right.efforts),
            (
                &a.left.action.joint_positions,
                &b.left.action.joint_positions,
            ),
            (
                &a.right.action.joint_positions,
                &b.right.action.joint_positions,
            ),
        ] {
            assert!(near(x, y), "step {t}: {x:?} vs {y:?}");
        }
        let differing = a.cameras[0]
            .rgb
            .as_raw()
            .iter()
            .zip(b.cameras[0].rgb.as_raw())
            .filter(|(p, q)| p != q)
            .count();
        assert_eq!(differing, 0, "step {t}: RGB");
        // a replaced state's depth is written in the input's encoding: 16UC1 millimetres from the
        // MCAP file, 32FC1 metres in the converted folder
        let tol = if replaced.contains(&t) {
            0.5e-3 + code_step
        } else {
            code_step
        };
        for (x, y) in a.cameras[0]
            .depth
            .metres
            .iter()
            .zip(&b.cameras[0].depth.metres)
        {
            assert!(
                (x.is_nan() && y.is_nan()) || (x - y).abs() <= tol,
                "step {t}: depth {x} vs {y}"
            );
        }
    }

    // the folders written back: the original byte for byte, the copy except exactly what changed
    let episodes = dir.join("out-folder/rlbench/lift_ball/all_variations/episodes");
    let (copy0, copy1) = (episodes.join("episode0"), episodes.join("episode1"));
    let inputs = files(&input);
    assert_eq!(files(&copy0), inputs);
    for f in &inputs {
        assert_eq!(
            std::fs::read(input.join(f)).unwrap(),
            std::fs::read(copy0.join(f)).unwrap(),
            "{}",
            f.display()
        );
    }
    let mut expected_changed: BTreeSet<PathBuf> = BTreeSet::new();
    expected_changed.insert("low_dim_obs.pkl".into());
    for &t in &replaced {
        expected_changed.insert(format!("front_rgb/rgb_{t:04}.png").into());
        expected_changed.insert(format!("front_depth/depth_{t:04}.png").into());
    }
    let mut with_provenance = inputs.clone();
    with_provenance.insert("ropa_provenance.json".into());
    assert_eq!(files(&copy1), with_provenance);
    for f in &inputs {
        let same = std::fs::read(input.join(f)).unwrap() == std::fs::read(copy1.join(f)).unwrap();
        assert_eq!(!same, expected_changed.contains(f), "{}", f.display());
    }
    let folder_prov: Value =
        serde_json::from_str(&std::fs::read_to_string(copy1.join("ropa_provenance.json")).unwrap())
            .unwrap();
    assert_eq!(
        folder_prov["replaced_steps"],
        serde_json::to_value(&replaced).unwrap()
    );

    // the record, unpickled by Python into PerAct2's classes
    let dump = |d: &Path| -> Value {
        let text = run(Command::new(&py)
            .arg(script("make_peract2_episodes.py"))
            .arg("--dump")
            .arg(d.join("low_dim_obs.pkl")));
        serde_json::from_str(&text).unwrap()
    };
    let (before, after) = (dump(&input), dump(&copy1));
    assert_eq!(
        std::fs::metadata(input.join("low_dim_obs.pkl"))
            .unwrap()
            .len(),
        std::fs::metadata(copy1.join("low_dim_obs.pkl"))
            .unwrap()
            .len()
    );
    let arm_fields = [
        "joint_positions",
        "joint_velocities",
        "joint_forces",
        "gripper_pose",
        "gripper_matrix",
    ];
    for t in 0..ef.steps.len() {
        let mut b = before["_observations"][t].clone();
        let mut a = after["_observations"][t].clone();
        if replaced.contains(&t) {
            let step = &ef.steps[t];
            for (side, arm) in [("left", &step.left), ("right", &step.right)] {
                assert_eq!(
                    values(field(&after, t, &[side, "joint_positions"])),
                    arm.positions
                );
                assert_eq!(
                    values(field(&after, t, &[side, "joint_velocities"])),
                    arm.velocities
                );
                assert_eq!(
                    values(field(&after, t, &[side, "joint_forces"])),
                    arm.efforts
                );
                let key = format!("{side}_executed_demo_joint_position_action");
                assert_eq!(
                    values(field(&after, t, &["misc", &key])),
                    arm.action.joint_positions
                );
                assert_ne!(
                    field(&after, t, &[side, "gripper_pose"]),
                    field(&before, t, &[side, "gripper_pose"]),
                    "step {t} {side}: the gripper pose moves with the arm"
                );
                for f in arm_fields {
                    a[side][f] = Value::Null;
                    b[side][f] = Value::Null;
                }
                a["misc"][&key] = Value::Null;
                b["misc"][&key] = Value::Null;
            }
        }
        assert_eq!(a, b, "step {t}: fields that should be as recorded");
    }
    let (mut a, mut b) = (after.clone(), before.clone());
    a["_observations"] = Value::Null;
    b["_observations"] = Value::Null;
    assert_eq!(a, b, "the Demo outside its observations");
    let poses: Value = serde_json::from_str(&run(Command::new(&py)
        .arg(script("twin_as_peract2.py"))
        .arg("--check-poses")
        .arg(&copy1)
        .arg(dir.join("twin/task.toml"))))
    .unwrap();
    assert!(poses["position_m"].as_f64().unwrap() < 1e-9, "{poses}");
    assert!(poses["matrix"].as_f64().unwrap() < 1e-9, "{poses}");
    assert!(poses["rotation_rad"].as_f64().unwrap() < 1e-9, "{poses}");

    // the replaced frames are the augmented MCAP's pixels
    let record = rlbench::read_record(&copy1).unwrap();
    for &t in &replaced {
        let frame = &ef.steps[t].cameras[0];
        let rgb = rlbench::read_rgb(&copy1.join(format!("front_rgb/rgb_{t:04}.png"))).unwrap();
        assert_eq!(rgb, frame.rgb, "step {t}");
        let cam = &record.steps[t].cameras[0];
        let (_, _, depth) = rlbench::read_depth(
            &copy1.join(format!("front_depth/depth_{t:04}.png")),
            cam.near,
            cam.far,
        )
        .unwrap();
        let half = ((cam.far - cam.near) / rlbench::DEPTH_SCALE * 0.5) as f32 + 1e-6;
        for (x, y) in depth.iter().zip(&frame.depth.metres) {
            assert!(
                (x.is_nan() && y.is_nan()) || (x - y).abs() <= half,
                "step {t}: {x} vs {y}"
            );
        }
    }

    // a resumed run (nothing left to do) writes the same folders again
    let before_resume: Vec<(PathBuf, Vec<u8>)> = files(&episodes)
        .into_iter()
        .map(|f| (f.clone(), std::fs::read(episodes.join(&f)).unwrap()))
        .collect();
    run(ropa().current_dir(&dir).args([
        "augment",
        "--config",
        "folder.toml",
        "--no-progress",
        "--out",
        "out-folder",
        "--resume",
    ]));
    for (f, bytes) in &before_resume {
        assert_eq!(
            &std::fs::read(episodes.join(f)).unwrap(),
            bytes,
            "{}",
            f.display()
        );
    }
    assert_eq!(files(&episodes).len(), before_resume.len());

    // a task that takes the wrist camera too: it is mounted on the left arm's TCP where the record
    // puts it, its frames are synthesised at the replaced steps only, and its extrinsics move with
    // the arm (Pinocchio's forward kinematics of the written joints agree at every step)
    let wrist_camera = "[[episode.cameras]]\nname = \"wrist_left\"\nimage = \"/wrist_left/rgb\"\ndepth = \"/wrist_left/depth\"\ncamera_info = \"/wrist_left/camera_info\"\noptical_frame = \"wrist_left_optical\"\n\n[perturb]";
    std::fs::write(
        dir.join("wrist.toml"),
        folder_task.replace("[perturb]", wrist_camera),
    )
    .unwrap();
    augment_in(&dir, "wrist.toml", "out-wrist");
    let wrist_task = Task::load(&dir.join("wrist.toml")).unwrap();
    let converted = dir.join(format!("out-wrist/converted/{NAME}.mcap"));
    let meta = ropa::episode::EpisodeReader::open_joints(&converted, &wrist_task.file.episode)
        .unwrap()
        .meta()
        .clone();
    let mount = meta.cameras[1]
        .mount
        .as_ref()
        .expect("wrist_left is mounted");
    assert_eq!(
        (meta.cameras[1].name.as_str(), mount.arm.as_str()),
        ("wrist_left", "left")
    );
    // the script's mount in RLBench's axes, times the flip of its negative focal lengths (OpenCV)
    let (c, s) = (0.3_f64.cos(), 0.3_f64.sin());
    #[rustfmt::skip]
    let want = nalgebra::Matrix4::new(
        1.0, 0.0, 0.0, 0.0,
        0.0, c, -s, 0.05,
        0.0, s, c, -0.08,
        0.0, 0.0, 0.0, 1.0,
    ) * nalgebra::Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, -1.0, 1.0, 1.0));
    let got = mount.tcp_from_camera.to_homogeneous();
    assert!((got - want).abs().max() < 1e-9, "{got} vs {want}");
    let wrist_prov =
        EpisodeProvenance::read(&dir.join(format!("out-wrist/provenance/{NAME}.json"))).unwrap();
    let wrist_replaced: Vec<usize> = wrist_prov.replaced().map(|s| s.step).collect();
    assert!(wrist_replaced.len() >= 5, "{wrist_replaced:?}");
    let copy = dir.join("out-wrist/rlbench/lift_ball/all_variations/episodes/episode1");
    let mut changed: BTreeSet<PathBuf> = BTreeSet::from(["low_dim_obs.pkl".into()]);
    for &t in &wrist_replaced {
        for cam in ["front", "wrist_left"] {
            changed.insert(format!("{cam}_rgb/rgb_{t:04}.png").into());
            changed.insert(format!("{cam}_depth/depth_{t:04}.png").into());
        }
    }
    for f in &inputs {
        let same = std::fs::read(input.join(f)).unwrap() == std::fs::read(copy.join(f)).unwrap();
        assert_eq!(!same, changed.contains(f), "{}", f.display());
    }
    let augmented = read_episode(
        &dir.join(format!("out-wrist/augmented/{NAME}.mcap")),
        &wrist_task.file.episode,
    )
    .unwrap();
    for &t in &wrist_replaced {
        let rgb = rlbench::read_rgb(&copy.join(format!("wrist_left_rgb/rgb_{t:04}.png"))).unwrap();
        assert_eq!(
            rgb, augmented.steps[t].cameras[1].rgb,
            "step {t}: the wrist frame"
        );
    }
    let after = dump(&copy);
    let key = "wrist_left_camera_extrinsics";
    for t in 0..augmented.steps.len() {
        let (a, b) = (&after["_observations"][t], &before["_observations"][t]);
        if wrist_replaced.contains(&t) {
            assert_ne!(
                a["misc"][key], b["misc"][key],
                "step {t}: the wrist camera moves"
            );
        } else {
            assert_eq!(a, b, "step {t}");
        }
    }
    let poses: Value = serde_json::from_str(&run(Command::new(&py)
        .arg(script("twin_as_peract2.py"))
        .arg("--check-poses")
        .arg(&copy)
        .arg(dir.join("twin/task.toml"))))
    .unwrap();
    assert!(poses["wrist_matrix"].as_f64().unwrap() < 1e-9, "{poses}");
    assert!(poses["position_m"].as_f64().unwrap() < 1e-9, "{poses}");
    let folder_prov: Value =
        serde_json::from_str(&std::fs::read_to_string(copy.join("ropa_provenance.json")).unwrap())
            .unwrap();
    assert!(
        folder_prov["written"]
            .to_string()
            .contains("wrist_left_camera_extrinsics: moved with the left arm's TCP"),
        "{folder_prov}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn status_of(c: &mut Command) -> (Option<i32>, String) {
    let out = c.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Bad datasets: each a clear error naming the folder and field, the inputs untouched.
#[test]
fn bad_rlbench_datasets_are_refused_by_name() {
    let Some(py) = python() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("ropa-rlbench-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // PerAct2-like episodes: 7 joints per arm, six cameras
    run(Command::new(&py)
        .arg(script("make_peract2_episodes.py"))
        .arg(dir.join("data"))
        .args(["--episodes", "2", "--steps", "3", "--size", "16"]));
    make_twin(&dir.join("twin"), 16, 0);
    let twin = std::fs::read_to_string(dir.join("twin/task.toml"))
        .unwrap()
        .replace(
            "urdf = \"ur5_meshes.urdf\"",
            "urdf = \"twin/ur5_meshes.urdf\"",
        );
    let config = |name: &str, dataset: &str| {
        let text = twin.replace("path = \".\"", dataset);
        std::fs::write(dir.join(name), text).unwrap();
        name.to_string()
    };
    let snapshot = |d: &Path| -> Vec<(PathBuf, Vec<u8>)> {
        files(d)
            .into_iter()
            .map(|f| (f.clone(), std::fs::read(d.join(&f)).unwrap()))
            .collect()
    };
    let before = snapshot(&dir.join("data"));
    let augment = |config: &str, extra: &[&str]| {
        status_of(
            ropa()
                .current_dir(&dir)
                .args(["augment", "--config", config, "--no-progress", "--out"])
                .args(extra),
        )
    };

    // no episode folder under the path
    std::fs::create_dir_all(dir.join("empty")).unwrap();
    let c = config("empty.toml", "path = \"empty\"\nformat = \"rlbench\"");
    let (code, err) = augment(&c, &["out"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("empty") && err.contains("episode<N>"), "{err}");

    // the task's joints do not fit the record (6 named, 7 recorded): each episode skipped by name
    let c = config("joints.toml", "path = \"data/bimanual_lift_tray\"");
    let (code, err) = augment(&c, &["out"]);
    assert_eq!(code, Some(1), "{err}");
    for n in 0..2 {
        assert!(err.contains(&format!("episode{n}")), "{err}");
    }
    assert!(
        err.contains("left.joint_positions: 7 values")
            && err.contains("episode.left_joints names 6"),
        "{err}"
    );
    assert!(!dir.join("out/rlbench/bimanual_lift_tray").exists());

    // an --out holding a folder of the user's named like ropa's: refused, untouched
    std::fs::create_dir_all(dir.join("users/rlbench/mine")).unwrap();
    std::fs::write(dir.join("users/rlbench/mine/notes.txt"), b"mine").unwrap();
    let (code, err) = augment(&c, &["users"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("refusing to write into it"), "{err}");
    assert_eq!(
        files(&dir.join("users")),
        BTreeSet::from([PathBuf::from("rlbench/mine/notes.txt")])
    );

    // shards are not for RLBench datasets yet
    let (code, err) = augment(&c, &["out", "--shard", "0/2"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--shard") && err.contains("rlbench"), "{err}");

    // dataset.fps only for RLBench
    let c = config("fps.toml", "path = \"twin\"\nfps = 20");
    let (code, err) = augment(&c, &["out"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("dataset.fps"), "{err}");

    // gripper poses recorded 5 cm beyond the TCP, and a gripper that turns about one axis: the base
    // fitted with the tip at the TCP is 5 cm off, and the configured base says so
    run(Command::new(&py)
        .arg(script("twin_as_peract2.py"))
        .arg(dir.join("twin/episode_0000.mcap"))
        .arg(dir.join("twin/task.toml"))
        .arg(dir.join("offset/lift/all_variations/episodes/episode0"))
        .args(["--tip-offset", "0,0,0.05"]));
    let c = config(
        "offset.toml",
        "path = \"offset/lift\"\nformat = \"rlbench\"\nfps = 10",
    );
    let text = std::fs::read_to_string(dir.join(&c)).unwrap().replace(
        "gripper_joint = \"robotiq_opening_joint\"",
        "gripper_joint = \"robotiq_opening_joint\"\ngripper = { recorded_open = 0.04, recorded_closed = 0.0 }",
    ) + &format!(
        "\n[synth]\nrgb_model = \"{}/assets/models/demo-rgb\"\n",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::write(dir.join(&c), text).unwrap();
    let (code, err) = augment(&c, &["out-offset"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("disagrees")
            && err.contains("50.0 mm")
            && err.contains("fitted from the recorded gripper poses")
            && err.contains("tip taken as the model's TCP"),
        "{err}"
    );

    assert_eq!(
        snapshot(&dir.join("data")),
        before,
        "the input dataset changed"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `ropa convert` from MCAP writes the twin as the independent Python writer does: Python unpickles
/// ropa's record into PerAct2's classes and finds the same values; and converted back, the folder is
/// the twin again.
#[test]
fn the_twin_converted_by_ropa_is_what_pythons_writer_makes() {
    let Some(py) = python() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("ropa-rlbench-convert-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    make_twin(&dir.join("twin"), 32, 3);
    let (twin, task) = (
        dir.join("twin/episode_0000.mcap"),
        dir.join("twin/task.toml"),
    );
    let (ours, theirs) = (dir.join("ropa/episode0"), dir.join("python/episode0"));
    let said = run(ropa()
        .args(["convert", "--in"])
        .arg(&twin)
        .arg("--out")
        .arg(&ours)
        .arg("--config")
        .arg(&task));
    assert!(said.contains("60 steps, cameras front"), "{said}");
    run(Command::new(&py)
        .arg(script("twin_as_peract2.py"))
        .arg(&twin)
        .arg(&task)
        .arg(&theirs));
    let dump = |d: &Path| -> Value {
        serde_json::from_str(&run(Command::new(&py)
            .arg(script("make_peract2_episodes.py"))
            .arg("--dump")
            .arg(d.join("low_dim_obs.pkl"))))
        .unwrap()
    };
    let (mut a, mut b) = (dump(&ours), dump(&theirs));
    // the clip range: ropa writes the camera's own (0.01-20 m), the script a micrometre range; q and
    // -q are the same rotation (the sign is the one of the largest component in both)
    for d in [&mut a, &mut b] {
        for o in d["_observations"].as_array_mut().unwrap() {
            o["misc"]["front_camera_far"] = Value::Null;
            for side in ["left", "right"] {
                let q = &mut o[side]["gripper_pose"]["values"];
                let v: Vec<f64> = q
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let big =
                    v[3..]
                        .iter()
                        .copied()
                        .fold(0.0_f64, |m, x| if x.abs() > m.abs() { x } else { m });
                let s = big.signum();
                let w: Vec<f64> = v
                    .iter()
                    .enumerate()
                    .map(|(i, x)| if i >= 3 { x * s } else { *x })
                    .collect();
                *q = serde_json::to_value(w).unwrap();
            }
        }
    }
    assert!(close(&a, &b, 1e-12), "the records differ");
    for kind in ["rgb", "mask"] {
        assert_eq!(
            files(&ours.join(format!("front_{kind}"))),
            files(&theirs.join(format!("front_{kind}")))
        );
    }
    let (ra, rb) = (
        rlbench::read_record(&ours).unwrap(),
        rlbench::read_record(&theirs).unwrap(),
    );
    for t in 0..60 {
        let png = |d: &Path, k: &str| d.join(format!("front_{k}/{k}_{t:04}.png"));
        assert_eq!(
            rlbench::read_rgb(&png(&ours, "rgb")).unwrap(),
            rlbench::read_rgb(&png(&theirs, "rgb")).unwrap()
        );
        let (ca, cb) = (&ra.steps[t].cameras[0], &rb.steps[t].cameras[0]);
        let (_, _, da) = rlbench::read_depth(&png(&ours, "depth"), ca.near, ca.far).unwrap();
        let (_, _, db) = rlbench::read_depth(&png(&theirs, "depth"), cb.near, cb.far).unwrap();
        for (x, y) in da.iter().zip(&db) {
            assert!(
                (x.is_nan() && y.is_nan()) || (x - y).abs() < 2e-6,
                "{x} {y}"
            );
        }
    }
    // and back: ropa's folder read by ropa is the twin
    let back = dir.join("back.mcap");
    let (code, err) = status_of(
        ropa()
            .args(["convert", "--in"])
            .arg(&ours)
            .arg("--out")
            .arg(&back),
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("Panda names need 7") && err.contains("--config"),
        "{err}"
    );
    run(ropa()
        .args(["convert", "--fps", "10", "--in"])
        .arg(&ours)
        .arg("--out")
        .arg(&back)
        .arg("--config")
        .arg(&task));
    let config = Task::load(&task).unwrap().file.episode;
    let original = read_episode(&twin, &config).unwrap();
    let again = read_episode(&back, &config).unwrap();
    for (x, y) in original.steps.iter().zip(&again.steps) {
        assert_eq!(x.left.positions, y.left.positions);
        assert_eq!(x.right.efforts, y.right.efforts);
        assert_eq!(x.left.velocities, y.left.velocities);
        assert_eq!(
            x.right.action.joint_positions,
            y.right.action.joint_positions
        );
        assert_eq!(x.cameras[0].rgb, y.cameras[0].rgb);
    }
    // augmented from the folder ropa wrote and from the MCAP file, the eval figures agree
    std::fs::create_dir_all(dir.join("mcap")).unwrap();
    std::fs::copy(&twin, dir.join("mcap/episode0.mcap")).unwrap();
    std::fs::copy(
        dir.join("twin/episode_0000.truth.json"),
        dir.join("mcap/episode0.truth.json"),
    )
    .unwrap();
    let twin_task = std::fs::read_to_string(&task).unwrap().replace(
        "urdf = \"ur5_meshes.urdf\"",
        "urdf = \"twin/ur5_meshes.urdf\"",
    );
    let tail = format!(
        "\n[synth]\nrgb_model = \"{m}/demo-rgb\"\ndepth_model = \"{m}/demo-depth\"\nsteps = 2\ndepth_steps = 2\n",
        m = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models").display()
    );
    let folder_task = folder_config(&twin_task, "ropa/episode0") + &tail;
    std::fs::write(
        dir.join("mcap.toml"),
        twin_task.replace("path = \".\"", "path = \"mcap\"") + &tail,
    )
    .unwrap();
    std::fs::write(dir.join("folder.toml"), folder_task).unwrap();
    let mut figures = Vec::new();
    for (config, out) in [("mcap.toml", "out-mcap"), ("folder.toml", "out-folder")] {
        augment_in(&dir, config, out);
        let report: Value = serde_json::from_str(&run(ropa().current_dir(&dir).args([
            "eval",
            "--config",
            config,
            "--augmented",
            out,
            "--json",
        ])))
        .unwrap();
        figures.push(report);
    }
    eprintln!(
        "eval from MCAP: {}\neval from the folder: {}",
        figures[0], figures[1]
    );
    // a replaced state's depth is 16UC1 millimetres from MCAP, 32FC1 from the folder: 0.5 mm
    assert!(
        close(&figures[0], &figures[1], 5e-4),
        "the eval figures differ"
    );
    // the truth travelled with the folder: contact F1 and the image figures are computed
    assert!(
        figures[1]["contact_f1"].as_f64().is_some_and(|f| f > 0.9),
        "{}",
        figures[1]
    );
    assert_eq!(figures[1]["images"], 7, "{}", figures[1]);

    // an existing folder is not replaced without --force
    let (code, err) = status_of(
        ropa()
            .args(["convert", "--in"])
            .arg(&twin)
            .arg("--out")
            .arg(&ours)
            .arg("--config")
            .arg(&task),
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--force"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

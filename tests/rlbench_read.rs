//! PerAct2 / RLBench episodes written by the fixture script (`tests/python/make_peract2_episodes.py`:
//! PerAct2's module and class names and fields, pickled by Python's own pickler at protocols 2–5,
//! with numpy 2's `numpy._core` and numpy 1's `numpy.core` paths) are read by ropa's pickle reader
//! field for field against the script's own JSON dump of what it pickled; hostile and damaged
//! records are refused with the file named.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ropa::dataset::pickle::{self, Value};
use ropa::dataset::rlbench;

fn python() -> Option<PathBuf> {
    match std::env::var_os("ROPA_VENV") {
        Some(v) => Some(Path::new(&v).join("bin/python")),
        None => {
            eprintln!("ROPA_VENV is not set (make test sets it): skipping the PerAct2 fixtures");
            None
        }
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the fixture script with `args`; its stdout.
fn script(py: &Path, args: &[&std::ffi::OsStr]) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/make_peract2_episodes.py");
    let run = Command::new(py).arg(path).args(args).output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    run.stdout
}

fn make(py: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let expected = out.join("expected.json");
    let mut args = vec![out.as_os_str(), "--expected".as_ref(), expected.as_os_str()];
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    script(py, &args);
    serde_json::from_slice(&std::fs::read(expected).unwrap()).unwrap()
}

/// A fresh scratch folder `name` with the fixture episodes in it, and what the script pickled.
fn made(py: &Path, name: &str, args: &[&str]) -> (PathBuf, serde_json::Value) {
    let out = scratch(name);
    let expected = make(py, &out, args);
    (out, expected)
}

/// One episode of two steps at 8 × 8: the scratch folder and the episode folder.
fn small_episode(py: &Path, name: &str) -> (PathBuf, PathBuf) {
    let (out, _) = made(
        py,
        name,
        &["--episodes", "1", "--steps", "2", "--size", "8"],
    );
    let dir = episode(&out, 0);
    (out, dir)
}

fn episode(out: &Path, n: usize) -> PathBuf {
    out.join(format!(
        "bimanual_lift_tray/all_variations/episodes/episode{n}"
    ))
}

/// `value` (ropa's reading) equals `json` (Python's dump of the object it pickled): objects by class
/// and every attribute, arrays by dtype, shape and every value, numbers exactly.
fn same(value: &Value, json: &serde_json::Value, at: &str) {
    use serde_json::Value as J;
    match (value, json) {
        (Value::Object(o), J::Object(map)) => {
            assert_eq!(
                Some(&J::String(o.class.clone())),
                map.get("__class__"),
                "{at}: class"
            );
            let state = o
                .state
                .as_deref()
                .unwrap_or_else(|| panic!("{at}: no state"));
            let Value::Dict(items) = state else {
                panic!("{at}: state is a {}", state.kind())
            };
            assert_eq!(items.len(), map.len() - 1, "{at}: attribute count");
            for (k, v) in items {
                let k = k.as_str().unwrap();
                same(v, &map[k], &format!("{at}.{k}"));
            }
        }
        (Value::Array(a), J::Object(map)) => {
            assert_eq!(map["dtype"], J::String(a.dtype.name()), "{at}: dtype");
            let shape: Vec<usize> = map["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap() as usize)
                .collect();
            assert_eq!(a.shape, shape, "{at}: shape");
            let values: Vec<f64> = map["values"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert_eq!(a.to_f64(), values, "{at}: values");
        }
        (Value::Dict(items), J::Object(map)) => {
            assert_eq!(items.len(), map.len(), "{at}: keys");
            for (k, v) in items {
                let k = k.as_str().unwrap();
                same(v, &map[k], &format!("{at}[{k}]"));
            }
        }
        (Value::List(items) | Value::Tuple(items), J::Array(list)) => {
            assert_eq!(items.len(), list.len(), "{at}: length");
            for (i, (v, j)) in items.iter().zip(list).enumerate() {
                same(v, j, &format!("{at}[{i}]"));
            }
        }
        (Value::Str(s), J::String(j)) => assert_eq!(s, j, "{at}"),
        (Value::Bool(b), J::Bool(j)) => assert_eq!(b, j, "{at}"),
        (Value::Int(i), J::Number(n)) => assert_eq!(Some(*i), n.as_i64(), "{at}"),
        (Value::Float(f), J::Number(n)) => assert_eq!(Some(*f), n.as_f64(), "{at}"),
        (Value::None, J::Null) => {}
        (v, j) => panic!("{at}: ropa read a {}, Python wrote {j}", v.kind()),
    }
}

#[test]
fn every_field_of_a_peract2_record_is_read_at_every_protocol_and_numpy_path() {
    let Some(py) = python() else { return };
    for (protocol, legacy) in [
        ("2", true),
        ("3", false),
        ("4", true),
        ("4", false),
        ("5", false),
    ] {
        let name = format!("peract2-p{protocol}{}", if legacy { "-legacy" } else { "" });
        let out = scratch(&name);
        let mut args = vec!["--protocol", protocol, "--steps", "4", "--size", "16"];
        if legacy {
            args.push("--legacy-numpy");
        }
        let expected = make(&py, &out, &args);
        for n in 0..2 {
            let dir = episode(&out, n);
            let bytes = std::fs::read(dir.join("low_dim_obs.pkl")).unwrap();
            let value = pickle::load(&bytes, rlbench::CLASSES).unwrap();
            let want = &expected[format!("episode{n}")];
            same(&value, &want["demo"], &format!("{name}/episode{n}"));

            // the typed record says the same
            let record = rlbench::read_record(&dir).unwrap();
            assert_eq!(record.steps.len(), 4);
            assert_eq!(record.variation, Some(0));
            let goals: Vec<&str> = want["descriptions"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| s.as_str().unwrap())
                .collect();
            assert_eq!(record.descriptions, goals);
            assert_eq!(record.cameras.len(), 6);
            for (t, step) in record.steps.iter().enumerate() {
                let obs = &want["demo"]["_observations"][t];
                for (arm, side) in [(&step.left, "left"), (&step.right, "right")] {
                    assert_eq!(arm.joint_positions, values(&obs[side]["joint_positions"]));
                    assert_eq!(
                        arm.joint_forces.as_ref().unwrap(),
                        &values(&obs[side]["joint_forces"])
                    );
                    assert_eq!(
                        arm.gripper_pose.to_vec(),
                        values(&obs[side]["gripper_pose"])
                    );
                    assert_eq!(
                        arm.gripper_open,
                        obs[side]["gripper_open"].as_f64().unwrap()
                    );
                    let action = format!("{side}_executed_demo_joint_position_action");
                    assert_eq!(arm.action.as_ref().unwrap(), &values(&obs["misc"][&action]));
                }
                for (c, cam) in record.cameras.iter().enumerate() {
                    let key = format!("{cam}_camera_extrinsics");
                    let e = values(&obs["misc"][&key]);
                    assert_eq!(
                        step.cameras[c].extrinsics.transpose().as_slice(),
                        &e[..],
                        "{key}"
                    );
                    assert_eq!(
                        step.cameras[c].far,
                        obs["misc"][format!("{cam}_camera_far")].as_f64().unwrap()
                    );
                }
            }
        }
    }
}

#[test]
fn depth_pngs_decode_within_half_a_code_step_and_inspect_reads_the_episode() {
    let Some(py) = python() else { return };
    let (out, expected) = made(&py, "peract2-depth", &["--steps", "3", "--size", "24"]);
    let dir = episode(&out, 0);
    let record = rlbench::read_record(&dir).unwrap();
    let truth = &expected["episode0"]["depth"];
    for (c, cam) in record.cameras.iter().enumerate() {
        let want: Vec<f64> = truth[cam]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let rec = &record.steps[0].cameras[c];
        let path = rlbench::image_path(&dir, cam, rlbench::ImageKind::Depth, 0).unwrap();
        let (w, h, got) = rlbench::read_depth(&path, rec.near, rec.far).unwrap();
        assert_eq!((w, h), (24, 24));
        let step = (rec.far - rec.near) / rlbench::DEPTH_SCALE;
        let worst = got
            .iter()
            .zip(&want)
            .map(|(g, w)| (f64::from(*g) - w).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 0.5 * step + 5e-7,
            "{cam}: {worst} m, half a step is {} m",
            0.5 * step
        );
        // and ropa's encoder writes the PNG's own bytes back from the decoded metres
        let png = rlbench::read_rgb(&path).unwrap();
        assert_eq!(
            rlbench::encode_depth(&got, rec.near, rec.far),
            png.into_raw(),
            "{cam}"
        );
    }
    let report = rlbench::inspect(&dir).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.steps, 3);
    let moving: Vec<&str> = report
        .cameras
        .iter()
        .filter(|c| c.moving)
        .map(|c| c.name.as_str())
        .collect();
    assert_eq!(moving, ["wrist_left", "wrist_right"]);
    assert!(report
        .cameras
        .iter()
        .all(|c| (c.size, c.rgb_frames, c.depth_frames) == ([24, 24], 3, 3)));
    assert_eq!(report.arms[0].joints, 7);
    assert_eq!(
        (report.arms[0].open_steps, report.arms[0].closed_steps),
        (3, 0)
    );

    // a missing frame is a problem that names the file
    std::fs::remove_file(dir.join("front_rgb/rgb_0001.png")).unwrap();
    let report = rlbench::inspect(&dir).unwrap();
    assert!(
        report
            .problems
            .iter()
            .any(|p| p.contains("front_rgb") && p.contains("rgb_0001.png")),
        "{:?}",
        report.problems
    );
}

#[test]
fn hostile_and_damaged_records_are_refused_naming_the_file() {
    let Some(py) = python() else { return };
    let (_, dir) = small_episode(&py, "peract2-hostile");
    let pkl = dir.join("low_dim_obs.pkl");
    let good = std::fs::read(&pkl).unwrap();

    // a pickle that would run a shell command when loaded by Python
    let evil = Command::new(&py)
        .args([
            "-c",
            "import pickle, os, sys\n\
             class P:\n    def __reduce__(self):\n        return (os.system, ('touch /tmp/ropa-pwned',))\n\
             sys.stdout.buffer.write(pickle.dumps(P()))",
        ])
        .output()
        .unwrap();
    assert!(evil.status.success());
    std::fs::write(&pkl, &evil.stdout).unwrap();
    let e = rlbench::read_record(&dir).unwrap_err().to_string();
    assert!(
        e.contains("low_dim_obs.pkl") && e.contains("posix.system"),
        "{e}"
    );

    // a class from another module
    let other = Command::new(&py)
        .args(["-c", "import pickle, sys, collections\nsys.stdout.buffer.write(pickle.dumps(collections.Counter('ab')))"])
        .output()
        .unwrap();
    std::fs::write(&pkl, &other.stdout).unwrap();
    let e = rlbench::read_record(&dir).unwrap_err().to_string();
    assert!(
        e.contains("collections.Counter") && e.contains("refused"),
        "{e}"
    );

    // truncated at every 97th byte: an error naming the file, never a panic
    for cut in (0..good.len()).step_by(97) {
        std::fs::write(&pkl, &good[..cut]).unwrap();
        let e = rlbench::read_record(&dir).unwrap_err().to_string();
        assert!(e.contains("low_dim_obs.pkl"), "cut at {cut}: {e}");
    }

    // an array whose bytes disagree with its shape: 23 bytes for three float64
    let arr = Command::new(&py)
        .args(["-c", "import pickle, sys, numpy as np\nsys.stdout.buffer.write(pickle.dumps(np.arange(3.0), protocol=4))"])
        .output()
        .unwrap()
        .stdout;
    let read = pickle::load(&arr, &[]).unwrap();
    assert_eq!(read.as_array().unwrap().to_f64(), [0.0, 1.0, 2.0]);
    let at = arr.windows(2).position(|w| w == [b'C', 24]).unwrap();
    let mut short = arr[..at].to_vec();
    short.extend_from_slice(&[b'C', 23]);
    short.extend_from_slice(&arr[at + 2..at + 2 + 23]);
    short.extend_from_slice(&arr[at + 2 + 24..]);
    let e = pickle::load(&short, &[]).unwrap_err();
    assert!(e.message.contains("needs 24 bytes"), "{e}");

    std::fs::write(&pkl, &good).unwrap();
    assert!(rlbench::read_record(&dir).is_ok());
    let e = rlbench::read_record(&dir.join("no-such-episode"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no-such-episode/low_dim_obs.pkl"), "{e}");
}

/// `ropa inspect EPISODE_DIR`: exit 0 and the record's figures on a good folder; exit 1 naming the
/// missing frame's file on a damaged one; a folder that is no episode is refused.
#[test]
fn ropa_inspect_reads_an_episode_folder() {
    let Some(py) = python() else { return };
    let (out, dir) = small_episode(&py, "peract2-inspect");
    let ropa = |args: &[&std::ffi::OsStr]| {
        Command::new(env!("CARGO_BIN_EXE_ropa"))
            .args(args)
            .output()
            .unwrap()
    };
    let good = ropa(&["inspect".as_ref(), dir.as_os_str(), "--json".as_ref()]);
    assert!(
        good.status.success(),
        "{}",
        String::from_utf8_lossy(&good.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&good.stdout).unwrap();
    assert_eq!(report["steps"], 2);
    assert_eq!(report["cameras"].as_array().unwrap().len(), 6);
    assert_eq!(report["descriptions"][0], "lift the tray");
    let text = ropa(&["inspect".as_ref(), dir.as_os_str()]);
    assert!(String::from_utf8_lossy(&text.stdout).contains("wrist_left"));

    std::fs::remove_file(dir.join("overhead_depth/depth_0001.png")).unwrap();
    let bad = ropa(&["inspect".as_ref(), dir.as_os_str()]);
    assert_eq!(bad.status.code(), Some(1));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("overhead_depth") && err.contains("depth_0001.png"),
        "{err}"
    );

    let none = ropa(&["inspect".as_ref(), out.as_os_str()]);
    assert_ne!(none.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&none.stderr).contains("without low_dim_obs.pkl"));
}

/// The `values` of an array as the script dumps it.
fn values(j: &serde_json::Value) -> Vec<f64> {
    let list = j["values"].as_array().unwrap();
    list.iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Every path at which two JSON values differ.
fn differences(a: &serde_json::Value, b: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    use serde_json::Value as J;
    match (a, b) {
        (J::Object(x), J::Object(y)) if x.len() == y.len() => {
            for (k, v) in x {
                match y.get(k) {
                    Some(w) => differences(v, w, &format!("{at}.{k}"), out),
                    None => out.push(format!("{at}.{k}")),
                }
            }
        }
        (J::Array(x), J::Array(y)) if x.len() == y.len() => {
            for (i, (v, w)) in x.iter().zip(y).enumerate() {
                differences(v, w, &format!("{at}[{i}]"), out);
            }
        }
        _ if a != b => out.push(at.to_string()),
        _ => {}
    }
}

fn dump(py: &Path, pkl: &Path) -> serde_json::Value {
    serde_json::from_slice(&script(py, &["--dump".as_ref(), pkl.as_os_str()])).unwrap()
}

/// A record given new values for three arrays unpickles (Python's own pickle, PerAct2's classes) to
/// exactly the old record but those three arrays, which hold exactly the new values; the file differs
/// from the input only inside those arrays' bytes. Protocol-2 records (arrays stored as text) are
/// refused by name.
#[test]
fn a_patched_record_changes_only_the_patched_fields() {
    use rlbench::ArmField;
    let Some(py) = python() else { return };
    for protocol in ["3", "4", "5"] {
        let (out, _) = made(
            &py,
            &format!("peract2-patch-p{protocol}"),
            &[
                "--episodes",
                "1",
                "--steps",
                "3",
                "--size",
                "8",
                "--protocol",
                protocol,
            ],
        );
        let dir = episode(&out, 0);
        let before = dump(&py, &dir.join("low_dim_obs.pkl"));
        let original = std::fs::read(dir.join("low_dim_obs.pkl")).unwrap();
        let mut file = rlbench::RecordFile::open(&dir).unwrap();
        let q: Vec<f64> = (0..7).map(|i| 0.1 * i as f64 - 0.3).collect();
        let pose = [
            0.5,
            -0.25,
            1.125,
            0.0,
            0.0,
            0.38268343236508984,
            0.9238795325112867,
        ];
        let action: Vec<f64> = q.iter().map(|x| x + 0.015625).collect();
        file.set(1, "left", ArmField::JointPositions, &q).unwrap();
        file.set(1, "right", ArmField::GripperPose, &pose).unwrap();
        file.set(1, "left", ArmField::Action, &action).unwrap();
        // a second change of the same field goes through too
        file.set(1, "left", ArmField::JointPositions, &q).unwrap();
        let e = file
            .set(2, "left", ArmField::JointPositions, &q[..6])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("step 2: left.joint_positions") && e.contains("6 values"),
            "{e}"
        );

        let patched = out.join("patched.pkl");
        std::fs::write(&patched, file.bytes()).unwrap();
        let after = dump(&py, &patched);
        let mut diff = Vec::new();
        differences(&before, &after, "demo", &mut diff);
        let obs = &after["_observations"][1];
        assert_eq!(values(&obs["left"]["joint_positions"]), q);
        assert_eq!(values(&obs["right"]["gripper_pose"]), pose);
        assert_eq!(
            values(&obs["misc"]["left_executed_demo_joint_position_action"]),
            action
        );
        assert!(
            diff.iter().all(|d| {
                d.starts_with("demo._observations[1].left.joint_positions.values")
                    || d.starts_with("demo._observations[1].right.gripper_pose.values")
                    || d.starts_with("demo._observations[1].misc.left_executed_demo_joint_position_action.values")
            }),
            "protocol {protocol}: {diff:?}"
        );
        assert!(diff.len() >= 7 + 7, "{diff:?}");
        let changed = original
            .iter()
            .zip(file.bytes())
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(original.len(), file.bytes().len());
        assert!(
            changed > 0 && changed <= 8 * (7 + 7 + 7),
            "{changed} bytes changed"
        );
    }
    let (out, _) = made(
        &py,
        "peract2-patch-p2",
        &[
            "--episodes",
            "1",
            "--steps",
            "2",
            "--size",
            "8",
            "--protocol",
            "2",
        ],
    );
    let mut file = rlbench::RecordFile::open(&episode(&out, 0)).unwrap();
    let e = file
        .set(0, "left", ArmField::JointPositions, &[0.0; 7])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("step 0: left.joint_positions") && e.contains("not stored as they are"),
        "{e}"
    );
}

/// `ropa convert`: an RLBench episode becomes an MCAP episode that ropa's reader gives back value
/// for value (joints, velocities, efforts, finger travel, actions exactly; RGB pixel for pixel; depth
/// as the decoded metres; cameras projecting like PyRep's); the fixed cameras are taken, a moving
/// one asked for is refused by name, and an existing output is never replaced without `--force`.
#[test]
fn ropa_convert_writes_an_mcap_episode_ropa_reads_back() {
    let Some(py) = python() else { return };
    let (out, _) = made(
        &py,
        "peract2-convert",
        &["--episodes", "1", "--steps", "3", "--size", "16"],
    );
    let dir = episode(&out, 0);
    let mcap = out.join("episode0.mcap");
    let convert = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_ropa"))
            .args(["convert", "--in"])
            .arg(&dir)
            .arg("--out")
            .arg(&mcap)
            .args(extra)
            .output()
            .unwrap()
    };
    let run = convert(&[]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let record = rlbench::read_record(&dir).unwrap();
    let (_, config, chosen) =
        rlbench::episode_layout(&record, &rlbench::EpisodeOptions::default()).unwrap();
    let names: Vec<&str> = chosen.iter().map(|&c| record.cameras[c].as_str()).collect();
    assert_eq!(
        names,
        [
            "front",
            "over_shoulder_left",
            "over_shoulder_right",
            "overhead"
        ]
    );
    let episode = ropa::episode::read_episode(&mcap, &config).unwrap();
    assert_eq!(episode.steps.len(), 3);
    assert_eq!(episode.meta.language_goal.as_deref(), Some("lift the tray"));
    for (t, (step, rec)) in episode.steps.iter().zip(&record.steps).enumerate() {
        for (state, arm) in [(&step.left, &rec.left), (&step.right, &rec.right)] {
            assert_eq!(state.positions, arm.joint_positions, "step {t}");
            assert_eq!(&state.velocities, arm.joint_velocities.as_ref().unwrap());
            assert_eq!(&state.efforts, arm.joint_forces.as_ref().unwrap());
            assert_eq!(
                state.gripper_position,
                arm.gripper_joint_positions.as_ref().unwrap()[0]
            );
            assert_eq!(&state.action.joint_positions, arm.action.as_ref().unwrap());
            assert_eq!(
                state.action.gripper,
                arm.gripper_open * rlbench::FINGER_OPEN_M
            );
        }
        for (frame, (cam, &c)) in step
            .cameras
            .iter()
            .zip(episode.meta.cameras.iter().zip(&chosen))
        {
            let name = &record.cameras[c];
            let png = rlbench::image_path(&dir, name, rlbench::ImageKind::Rgb, t).unwrap();
            assert_eq!(
                frame.rgb,
                rlbench::read_rgb(&png).unwrap(),
                "{name} step {t}"
            );
            let rc = &rec.cameras[c];
            let depth = rlbench::image_path(&dir, name, rlbench::ImageKind::Depth, t).unwrap();
            let (_, _, metres) = rlbench::read_depth(&depth, rc.near, rc.far).unwrap();
            assert_eq!(frame.depth.metres, metres, "{name} step {t}");
            // the written camera projects a world point where PyRep's matrices do
            let p = nalgebra::Point3::new(0.3, 0.05, 0.8);
            let pc = rc.extrinsics.try_inverse().unwrap() * p.to_homogeneous();
            let uvw = rc.intrinsics * pc.xyz();
            let (u, v, _) = cam.project(&p).unwrap();
            assert!(
                (u - uvw.x / uvw.z).abs() < 1e-6 && (v - uvw.y / uvw.z).abs() < 1e-6,
                "{name}"
            );
        }
    }

    // never replaced without --force; a moving camera is refused by name
    let before = std::fs::read(&mcap).unwrap();
    let again = convert(&[]);
    assert_eq!(
        again.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    assert_eq!(std::fs::read(&mcap).unwrap(), before);
    let wrist = convert(&["--force", "--cameras", "front,wrist_left"]);
    assert!(!wrist.status.success());
    let err = String::from_utf8_lossy(&wrist.stderr);
    assert!(err.contains("wrist_left") && err.contains("moves"), "{err}");
    assert_eq!(std::fs::read(&mcap).unwrap(), before);
    let forced = convert(&["--force", "--cameras", "front"]);
    assert!(
        forced.status.success(),
        "{}",
        String::from_utf8_lossy(&forced.stderr)
    );
}

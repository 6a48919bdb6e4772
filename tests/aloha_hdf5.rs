//! ACT / ALOHA HDF5 episodes (`[dataset] format = "aloha-hdf5"`), against files h5py and OpenCV wrote.
//!
//! A twin episode (`ropa demo-data`) is written as an ACT/ALOHA HDF5 file by Python's own tools
//! (`tests/python/twin_as_aloha.py`: the `mcap_ros2` reader, h5py, `cv2.imencode` for JPEG rows), and
//! what ropa writes is read back by h5py and `cv2.imdecode` (`--dump`). Checked:
//! - raw frames, float64 arrays, efforts and uint16 depth: augmenting the HDF5 file and the MCAP file
//!   with the same config gives the same replaced states, perturbations, joint states, actions and
//!   images; `DIR/aloha/episode_0.hdf5` is the input byte for byte; `episode_1.hdf5` differs from it
//!   only at the replaced rows of qpos, qvel, effort, action, the frames and depth, which hold the
//!   augmented MCAP's values, and in `/ropa/replaced` and the `ropa_provenance` attribute;
//! - JPEG rows (cv2's channel order), float32 arrays and no efforts (ACT's simulated episodes): ropa
//!   decodes every frame as `cv2.imdecode` does (PSNR ≥ 40 dB); contact comes from the gripper and the
//!   tracking error, and the provenance says so; the augmented file's replaced rows decode with cv2,
//!   its other rows are the input's bytes;
//! - round trips MCAP → HDF5 → MCAP, HDF5 → MCAP → HDF5 and HDF5 → LeRobot → HDF5 keep every value;
//! - bad files (no `/action`, an array of another length, a truncated file, not HDF5, a camera
//!   without calibration) are refused naming file and dataset (or camera), and the input is never
//!   written.
//!
//! Needs the project venv (`ROPA_VENV`, exported by `make test`), unless `ROPA_SKIP_PYTHON_TESTS=1`.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ropa::episode::{read_episode, EpisodeReader};
use ropa::pipeline::augment::EpisodeProvenance;
use ropa::task::Task;

fn python() -> Option<PathBuf> {
    match std::env::var_os("ROPA_VENV") {
        Some(v) if Path::new(&v).join("bin/python").exists() => {
            Some(Path::new(&v).join("bin/python"))
        }
        _ if std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1") => None,
        _ => panic!("ROPA_VENV is not set or has no bin/python: run `make test`, or set ROPA_SKIP_PYTHON_TESTS=1"),
    }
}

fn output(c: &mut Command) -> std::process::Output {
    c.output().unwrap()
}

fn run(c: &mut Command) -> String {
    let out = output(c);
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

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/twin_as_aloha.py")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ropa-aloha-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `ropa demo-data`: one 60-step twin episode in `dir` (`episode_0000.mcap`, `task.toml`).
fn make_twin(dir: &Path, size: u32, seed: u64) {
    run(ropa()
        .args(["demo-data", "--out"])
        .arg(dir)
        .args(["--episodes", "1", "--steps", "60"])
        .args(["--size", &size.to_string(), "--seed", &seed.to_string()]));
}

/// The twin's task config (its URDF under `twin/`) and the synthesis tail.
fn twin_task(dir: &Path) -> (String, String) {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
    let task = std::fs::read_to_string(dir.join("twin/task.toml"))
        .unwrap()
        .replace(
            "urdf = \"ur5_meshes.urdf\"",
            "urdf = \"twin/ur5_meshes.urdf\"",
        );
    let tail = format!(
        "\n[augment]\nsynth_batch = 3\nframes_in_flight = 20\n\n[synth]\nrgb_model = \"{m}/demo-rgb\"\ndepth_model = \"{m}/demo-depth\"\nsteps = 3\ndepth_steps = 3\n",
        m = models.display()
    );
    (task, tail)
}

/// The twin's config for its HDF5 episodes at `path`: format, rate and the cameras' calibration
/// (the twin's own, as `ropa convert` prints it).
fn hdf5_config(dir: &Path, task: &str, path: &str) -> String {
    let twin = Task::load(&dir.join("twin/task.toml")).unwrap();
    let meta = EpisodeReader::open_joints(&dir.join("twin/episode_0000.mcap"), &twin.file.episode)
        .unwrap()
        .meta()
        .clone();
    let calibration = ropa::pipeline::to_aloha::calibration_toml(&meta.cameras);
    task.replace(
        "path = \".\"",
        &format!(
            "path = \"{path}\"\nformat = \"aloha-hdf5\"\nfps = 10\ngoal = {:?}",
            meta.language_goal.clone().unwrap_or_default()
        ),
    ) + "\n"
        + &calibration
}

fn twin_as_hdf5(py: &Path, dir: &Path, out: &Path, flags: &[&str]) {
    run(Command::new(py)
        .arg(script())
        .arg(dir.join("twin/episode_0000.mcap"))
        .arg(dir.join("twin/task.toml"))
        .arg(out)
        .args(flags));
}

/// What h5py and cv2 read from `file` (`--dump`): the summary and a loader of its arrays.
struct Dump {
    dir: PathBuf,
    summary: serde_json::Value,
}

impl Dump {
    fn of(py: &Path, file: &Path, dir: &Path) -> Dump {
        run(Command::new(py)
            .arg(script())
            .arg("--dump")
            .arg(file)
            .arg(dir));
        let summary =
            serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap())
                .unwrap();
        Dump {
            dir: dir.to_path_buf(),
            summary,
        }
    }

    /// An array as (shape, values as f64).
    fn array(&self, name: &str) -> (Vec<usize>, Vec<f64>) {
        npy(&self.dir.join(format!("{name}.npy")))
    }
}

/// A little-endian .npy file of float32/float64/uint8/uint16 as (shape, f64 values).
fn npy(path: &Path) -> (Vec<usize>, Vec<f64>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + header_len]).unwrap();
    let descr = header
        .split("'descr': '")
        .nth(1)
        .unwrap()
        .split('\'')
        .next()
        .unwrap();
    let shape_text = header
        .split("'shape': (")
        .nth(1)
        .unwrap()
        .split(')')
        .next()
        .unwrap();
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    let data = &bytes[10 + header_len..];
    let values: Vec<f64> = match descr {
        "<f8" => data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect(),
        "<f4" => data
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(c.try_into().unwrap())))
            .collect(),
        "|u1" => data.iter().map(|&b| f64::from(b)).collect(),
        "<u2" => data
            .chunks_exact(2)
            .map(|c| f64::from(u16::from_le_bytes(c.try_into().unwrap())))
            .collect(),
        other => panic!("{}: dtype {other}", path.display()),
    };
    (shape, values)
}

fn psnr(a: &[f64], b: &[f64]) -> f64 {
    let mse = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0_f64.powi(2) / mse).log10()
    }
}

/// Row `t` of a (T, …) array.
fn row(a: &(Vec<usize>, Vec<f64>), t: usize) -> &[f64] {
    let n: usize = a.0[1..].iter().product();
    &a.1[t * n..(t + 1) * n]
}

/// The model values of one arm at one step, in ALOHA's order: joints then gripper.
fn arm_row(arm: &ropa::episode::ArmState) -> Vec<f64> {
    let mut v = arm.positions.clone();
    v.push(arm.gripper_position);
    v
}

fn action_row(arm: &ropa::episode::ArmState) -> Vec<f64> {
    let mut v = arm.action.joint_positions.clone();
    v.push(arm.action.gripper);
    v
}

#[test]
fn aloha_episodes_are_augmented_and_written_back_in_their_own_layout() {
    let Some(py) = python() else {
        return;
    };
    let dir = scratch("augment");
    make_twin(&dir.join("twin"), 48, 5);
    std::fs::create_dir_all(dir.join("mcap")).unwrap();
    std::fs::copy(
        dir.join("twin/episode_0000.mcap"),
        dir.join("mcap/episode_0.mcap"),
    )
    .unwrap();
    let input = dir.join("aloha/episode_0.hdf5");
    twin_as_hdf5(&py, &dir, &input, &["--depth"]);
    let input_bytes = std::fs::read(&input).unwrap();
    let (task, tail) = twin_task(&dir);
    std::fs::write(
        dir.join("mcap.toml"),
        task.replace("path = \".\"", "path = \"mcap\"") + &tail,
    )
    .unwrap();
    std::fs::write(
        dir.join("hdf5.toml"),
        hdf5_config(&dir, &(task.clone() + &tail), "aloha"),
    )
    .unwrap();

    // ropa inspect reads what h5py wrote
    let said = run(ropa().arg("inspect").arg(&input));
    assert!(
        said.contains("steps:    60; 14 values per step; sim true"),
        "{said}"
    );
    assert!(said.contains("qpos, qvel, effort, action"), "{said}");
    assert!(
        said.contains("48x48 raw, depth observations/depth/front"),
        "{said}"
    );

    for (config, out) in [("mcap.toml", "out-mcap"), ("hdf5.toml", "out-hdf5")] {
        run(ropa().current_dir(&dir).args([
            "augment",
            "--config",
            config,
            "--no-progress",
            "--out",
            out,
        ]));
    }
    // the input was not written
    assert_eq!(std::fs::read(&input).unwrap(), input_bytes);

    // the two runs augment alike
    let prov = |out: &str| {
        EpisodeProvenance::read(&dir.join(out).join("provenance/episode_0.json")).unwrap()
    };
    let (pm, ph) = (prov("out-mcap"), prov("out-hdf5"));
    let replaced: Vec<usize> = ph.replaced().map(|s| s.step).collect();
    assert!(replaced.len() >= 5, "{replaced:?}");
    assert_eq!(replaced, pm.replaced().map(|s| s.step).collect::<Vec<_>>());
    for (a, b) in pm.states.iter().zip(&ph.states) {
        assert_eq!(a.contact, b.contact, "step {}", a.step);
        assert_eq!(a.synthesis_seeds, b.synthesis_seeds, "step {}", a.step);
        assert_eq!(
            serde_json::to_value(&a.perturbation).unwrap(),
            serde_json::to_value(&b.perturbation).unwrap(),
            "step {}",
            a.step
        );
    }
    assert!(
        ph.contact_method["left"].starts_with("torque residuals"),
        "{:?}",
        ph.contact_method
    );
    let hdf5_task = Task::load(&dir.join("hdf5.toml")).unwrap();
    let em = read_episode(
        &dir.join("out-mcap/augmented/episode_0.mcap"),
        &hdf5_task.file.episode,
    )
    .unwrap();
    let eh = read_episode(
        &dir.join("out-hdf5/augmented/episode_0.mcap"),
        &hdf5_task.file.episode,
    )
    .unwrap();
    assert_eq!(em.steps.len(), 60);
    for (t, (a, b)) in em.steps.iter().zip(&eh.steps).enumerate() {
        assert_eq!(arm_row(&a.left), arm_row(&b.left), "step {t}");
        assert_eq!(action_row(&a.right), action_row(&b.right), "step {t}");
        assert_eq!(a.left.efforts, b.left.efforts, "step {t}");
        assert_eq!(a.cameras[0].rgb, b.cameras[0].rgb, "step {t}: RGB");
        // millimetres both ways (16UC1 in the MCAP, uint16 in the HDF5 file), but a replaced state's
        // depth is written in the input's encoding: 16UC1 from the MCAP file, 32FC1 metres in the
        // episode converted from HDF5
        let tol = if replaced.contains(&t) {
            0.5e-3 + 1e-6
        } else {
            1e-6
        };
        for (x, y) in a.cameras[0]
            .depth
            .metres
            .iter()
            .zip(&b.cameras[0].depth.metres)
        {
            assert!(
                (x.is_nan() && y.is_nan()) || (x - y).abs() <= tol,
                "step {t}: {x} vs {y}"
            );
        }
    }

    // written back: the input byte for byte, and its augmented copy
    let back = dir.join("out-hdf5/aloha");
    assert_eq!(
        std::fs::read(back.join("episode_0.hdf5")).unwrap(),
        input_bytes
    );
    let before = Dump::of(&py, &input, &dir.join("dump-in"));
    let after = Dump::of(&py, &back.join("episode_1.hdf5"), &dir.join("dump-out"));
    let provenance: serde_json::Value =
        serde_json::from_str(after.summary["attrs"]["ropa_provenance"].as_str().unwrap()).unwrap();
    assert_eq!(
        provenance["replaced_steps"],
        serde_json::to_value(&replaced).unwrap()
    );
    assert!(provenance["contact_method"]["right"]
        .as_str()
        .unwrap()
        .starts_with("torque residuals"));
    let flags = after.array("ropa_replaced");
    assert_eq!(flags.0, vec![60]);
    for t in 0..60 {
        assert_eq!(flags.1[t] == 1.0, replaced.contains(&t), "step {t}");
    }
    // every dataset of the input, same shape and dtype
    for (name, info) in before.summary["datasets"].as_object().unwrap() {
        assert_eq!(&after.summary["datasets"][name], info, "{name}");
    }
    for name in [
        "observations_qpos",
        "observations_qvel",
        "observations_effort",
        "action",
        "front",
        "depth_front",
    ] {
        let (a, b) = (before.array(name), after.array(name));
        assert_eq!(a.0, b.0, "{name}");
        for t in 0..60 {
            let same = row(&a, t) == row(&b, t);
            if !replaced.contains(&t) {
                assert!(same, "{name} step {t} changed but was not replaced");
            }
        }
    }
    let (qpos, action, effort, front, depth) = (
        after.array("observations_qpos"),
        after.array("action"),
        after.array("observations_effort"),
        after.array("front"),
        after.array("depth_front"),
    );
    for &t in &replaced {
        let s = &eh.steps[t];
        let want: Vec<f64> = arm_row(&s.left)
            .into_iter()
            .chain(arm_row(&s.right))
            .collect();
        assert_eq!(row(&qpos, t), want.as_slice(), "qpos step {t}");
        let want: Vec<f64> = action_row(&s.left)
            .into_iter()
            .chain(action_row(&s.right))
            .collect();
        assert_eq!(row(&action, t), want.as_slice(), "action step {t}");
        // the joints' efforts from the augmented state; the grippers' as recorded
        assert_eq!(
            &row(&effort, t)[..6],
            s.left.efforts.as_slice(),
            "effort step {t}"
        );
        assert_eq!(
            row(&effort, t)[6],
            row(&before.array("observations_effort"), t)[6]
        );
        let rgb: Vec<f64> = s.cameras[0]
            .rgb
            .as_raw()
            .iter()
            .map(|&b| f64::from(b))
            .collect();
        assert_eq!(row(&front, t), rgb.as_slice(), "frame step {t}");
        for (x, y) in row(&depth, t).iter().zip(&s.cameras[0].depth.metres) {
            let want = if y.is_nan() {
                0.0
            } else {
                (f64::from(*y) / 1e-3).round().clamp(1.0, 65535.0)
            };
            assert_eq!(*x, want, "depth step {t}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn jpeg_rows_without_efforts_are_read_as_opencv_reads_them() {
    let Some(py) = python() else {
        return;
    };
    let dir = scratch("jpeg");
    make_twin(&dir.join("twin"), 64, 3);
    let input = dir.join("aloha/episode_0.hdf5");
    twin_as_hdf5(&py, &dir, &input, &["--jpeg", "--no-effort", "--float32"]);
    let input_bytes = std::fs::read(&input).unwrap();
    let (task, tail) = twin_task(&dir);
    std::fs::write(
        dir.join("hdf5.toml"),
        hdf5_config(&dir, &(task + &tail), "aloha"),
    )
    .unwrap();
    let said = run(ropa().arg("inspect").arg(&input));
    assert!(said.contains("recorded: qpos, qvel, action"), "{said}");
    assert!(said.contains("64x64 jpeg"), "{said}");

    // every frame as cv2.imdecode gives it
    run(ropa().current_dir(&dir).args([
        "convert",
        "--config",
        "hdf5.toml",
        "--in",
        "aloha/episode_0.hdf5",
        "--out",
        "converted.mcap",
    ]));
    let source = Dump::of(&py, &input, &dir.join("dump-in"));
    let task = Task::load(&dir.join("hdf5.toml")).unwrap();
    let converted = read_episode(&dir.join("converted.mcap"), &task.file.episode).unwrap();
    let cv = source.array("front");
    let qpos = source.array("observations_qpos");
    let mut worst = f64::INFINITY;
    for (t, s) in converted.steps.iter().enumerate() {
        let ours: Vec<f64> = s.cameras[0]
            .rgb
            .as_raw()
            .iter()
            .map(|&b| f64::from(b))
            .collect();
        worst = worst.min(psnr(&ours, row(&cv, t)));
        // float32 values read exactly
        let want: Vec<f64> = row(&qpos, t).to_vec();
        let got: Vec<f64> = arm_row(&s.left)
            .into_iter()
            .chain(arm_row(&s.right))
            .collect();
        assert_eq!(got, want, "step {t}");
        assert!(s.left.efforts.is_empty());
    }
    assert!(
        worst >= 40.0,
        "ropa's JPEG decoding vs cv2.imdecode: {worst:.1} dB"
    );

    run(ropa().current_dir(&dir).args([
        "augment",
        "--config",
        "hdf5.toml",
        "--no-progress",
        "--out",
        "out",
    ]));
    assert_eq!(std::fs::read(&input).unwrap(), input_bytes);
    let prov = EpisodeProvenance::read(&dir.join("out/provenance/episode_0.json")).unwrap();
    assert!(
        prov.contact_method["left"].starts_with("no efforts"),
        "{:?}",
        prov.contact_method
    );
    let replaced: Vec<usize> = prov.replaced().map(|s| s.step).collect();
    assert!(!replaced.is_empty());
    let after = Dump::of(
        &py,
        &dir.join("out/aloha/episode_1.hdf5"),
        &dir.join("dump-out"),
    );
    let provenance: serde_json::Value =
        serde_json::from_str(after.summary["attrs"]["ropa_provenance"].as_str().unwrap()).unwrap();
    assert!(provenance["contact_method"]["left"]
        .as_str()
        .unwrap()
        .starts_with("no efforts"));
    assert!(after.summary["datasets"]
        .get("observations/effort")
        .is_none());
    let augmented = read_episode(
        &dir.join("out/augmented/episode_0.mcap"),
        &task.file.episode,
    )
    .unwrap();
    let (cv_before, cv_after) = (source.array("front"), after.array("front"));
    let (lens_before, lens_after) = (source.array("compress_len"), after.array("compress_len"));
    for t in 0..converted.steps.len() {
        if replaced.contains(&t) {
            // the synthesised frame, re-encoded at ALOHA's quality 50 and decoded by cv2
            let ours: Vec<f64> = augmented.steps[t].cameras[0]
                .rgb
                .as_raw()
                .iter()
                .map(|&b| f64::from(b))
                .collect();
            let p = psnr(&ours, row(&cv_after, t));
            assert!(p >= 25.0, "step {t}: {p:.1} dB");
        } else {
            assert_eq!(row(&cv_before, t), row(&cv_after, t), "step {t} changed");
            assert_eq!(lens_before.1[t], lens_after.1[t], "compress_len step {t}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn round_trips_keep_every_value_and_bad_files_are_refused() {
    let Some(py) = python() else {
        return;
    };
    let dir = scratch("roundtrip");
    make_twin(&dir.join("twin"), 32, 7);
    let (task, tail) = twin_task(&dir);
    std::fs::write(
        dir.join("hdf5.toml"),
        hdf5_config(&dir, &(task + &tail), "aloha"),
    )
    .unwrap();
    let config = Task::load(&dir.join("hdf5.toml")).unwrap().file.episode;

    // MCAP -> HDF5 -> MCAP
    let said = run(ropa().current_dir(&dir).args([
        "convert",
        "--config",
        "hdf5.toml",
        "--in",
        "twin/episode_0000.mcap",
        "--out",
        "a.hdf5",
    ]));
    assert!(
        said.contains("60 steps, cameras front (ACT/ALOHA HDF5)"),
        "{said}"
    );
    assert!(said.contains("[dataset.cameras.front]"), "{said}");
    run(ropa().current_dir(&dir).args([
        "convert",
        "--config",
        "hdf5.toml",
        "--in",
        "a.hdf5",
        "--out",
        "a.mcap",
    ]));
    let original = read_episode(&dir.join("twin/episode_0000.mcap"), &config).unwrap();
    let back = read_episode(&dir.join("a.mcap"), &config).unwrap();
    assert_eq!(original.steps.len(), back.steps.len());
    assert_eq!(original.meta.language_goal, back.meta.language_goal);
    for (o, b) in original.meta.cameras.iter().zip(&back.meta.cameras) {
        assert_eq!(
            (o.fx, o.fy, o.cx, o.cy, o.width, o.height),
            (b.fx, b.fy, b.cx, b.cy, b.width, b.height)
        );
        let d = o.world_from_camera.inverse() * b.world_from_camera;
        assert!(
            d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-12,
            "{d}"
        );
    }
    for (t, (o, b)) in original.steps.iter().zip(&back.steps).enumerate() {
        for (x, y) in [(&o.left, &b.left), (&o.right, &b.right)] {
            assert_eq!(x.positions, y.positions, "step {t}");
            assert_eq!(x.velocities, y.velocities, "step {t}");
            assert_eq!(x.efforts, y.efforts, "step {t}");
            assert_eq!(x.gripper_position, y.gripper_position, "step {t}");
            assert_eq!(x.action, y.action, "step {t}");
        }
        assert_eq!(o.cameras[0].rgb, b.cameras[0].rgb, "step {t}");
        for (x, y) in o.cameras[0]
            .depth
            .metres
            .iter()
            .zip(&b.cameras[0].depth.metres)
        {
            assert!((x.is_nan() && y.is_nan()) || x == y, "step {t}: {x} vs {y}");
        }
    }

    // HDF5 (h5py, JPEG rows) -> MCAP -> HDF5 (ropa, raw): every value as h5py and cv2 read it
    let jpeg = dir.join("j.hdf5");
    twin_as_hdf5(&py, &dir, &jpeg, &["--jpeg", "--float32"]);
    for (from, to) in [("j.hdf5", "j.mcap"), ("j.mcap", "j2.hdf5")] {
        run(ropa().current_dir(&dir).args([
            "convert",
            "--config",
            "hdf5.toml",
            "--in",
            from,
            "--out",
            to,
        ]));
    }
    let (a, b) = (
        Dump::of(&py, &jpeg, &dir.join("dj")),
        Dump::of(&py, &dir.join("j2.hdf5"), &dir.join("dj2")),
    );
    for name in ["observations_qpos", "observations_effort", "action"] {
        assert_eq!(a.array(name), b.array(name), "{name}");
    }
    // the grippers' velocities are not in ropa's model: written as 0
    let (va, vb) = (a.array("observations_qvel"), b.array("observations_qvel"));
    for t in 0..60 {
        for k in (0..14).filter(|k| k % 7 != 6) {
            assert_eq!(row(&va, t)[k], row(&vb, t)[k]);
        }
    }
    assert_eq!(a.array("front").1.len(), b.array("front").1.len());
    assert!(psnr(&a.array("front").1, &b.array("front").1) >= 40.0);

    // HDF5 -> LeRobot (image mode: these frames are below the AV1 encoder's 64 px) -> HDF5
    run(ropa().current_dir(&dir).args([
        "convert",
        "--config",
        "hdf5.toml",
        "--in",
        "j.hdf5",
        "--out",
        "j-lerobot",
        "--to",
        "lerobot",
        "--image-mode",
    ]));
    run(ropa().current_dir(&dir).args([
        "convert",
        "--config",
        "hdf5.toml",
        "--in",
        "j-lerobot",
        "--episode",
        "0",
        "--out",
        "j3.hdf5",
    ]));
    let c = Dump::of(&py, &dir.join("j3.hdf5"), &dir.join("dj3"));
    for name in ["observations_qpos", "action", "observations_effort"] {
        assert_eq!(a.array(name), c.array(name), "{name} through LeRobot");
    }
    assert!(psnr(&a.array("front").1, &c.array("front").1) >= 40.0);

    // bad files: one clear error naming file and dataset; the input untouched
    let bad = dir.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let edit = |name: &str, code: &str| {
        let path = bad.join(name);
        std::fs::copy(&jpeg, &path).unwrap();
        run(Command::new(&py).args([
            "-c",
            &format!(
                "import h5py, numpy as np\nwith h5py.File({:?}, 'a') as f:\n    {code}\n",
                path.display().to_string()
            ),
        ]));
        path
    };
    let cases: Vec<(PathBuf, &str)> = vec![
        (
            edit("no_action.hdf5", "del f['action']"),
            "/action: missing",
        ),
        (
            edit(
                "short_qvel.hdf5",
                "del f['observations/qvel']; f['observations/qvel'] = np.zeros((59, 14))",
            ),
            "observations/qvel: 59 steps, /observations/qpos has 60",
        ),
        (
            edit("nan.hdf5", "f['observations/qpos'][3, 2] = np.nan"),
            "observations/qpos: step 3 value 2 is NaN",
        ),
    ];
    let truncated = bad.join("truncated.hdf5");
    let bytes = std::fs::read(&jpeg).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let not_hdf5 = bad.join("text.hdf5");
    std::fs::write(&not_hdf5, b"not an episode").unwrap();
    let mut all = cases;
    all.push((truncated, "truncated.hdf5"));
    all.push((not_hdf5, "not an HDF5 file"));
    for (file, expected) in &all {
        let before = std::fs::read(file).unwrap();
        let out = output(
            ropa()
                .current_dir(&dir)
                .args(["convert", "--config", "hdf5.toml", "--in"])
                .arg(file)
                .args(["--out", "x.mcap", "--force"]),
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{}: accepted", file.display());
        assert!(err.contains(expected), "{}: {err}", file.display());
        assert!(
            err.contains(&file.file_name().unwrap().to_string_lossy().into_owned()),
            "{err}"
        );
        assert_eq!(std::fs::read(file).unwrap(), before);
        assert!(!dir.join("x.mcap").exists());
    }
    // a camera without calibration: exit 2 naming it
    let text = std::fs::read_to_string(dir.join("hdf5.toml")).unwrap();
    let cut = text.find("[dataset.cameras.front]").unwrap();
    std::fs::write(dir.join("uncalibrated.toml"), &text[..cut]).unwrap();
    let out = output(ropa().current_dir(&dir).args([
        "augment",
        "--config",
        "uncalibrated.toml",
        "--out",
        "never",
    ]));
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("camera `front` has no calibration")
            && err.contains("[dataset.cameras.front]"),
        "{err}"
    );
    assert!(!dir.join("never").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

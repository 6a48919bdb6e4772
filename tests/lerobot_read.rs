//! LeRobot v3.0 datasets (`[dataset] format = "lerobot"`), written by LeRobot's own library.
//!
//! A twin episode (`ropa demo-data`) is turned into a LeRobot dataset by `lerobot` 0.4.4 itself
//! (`tests/python/make_lerobot_dataset.py`, in LeRobot's environment `LEROBOT_VENV`, `make
//! lerobot-venv`: `LeRobotDataset.create`, `add_frame`, `save_episode`, `finalize`), in video mode (AV1,
//! LeRobot's defaults) and image mode, with the right arm's values first so that only the features'
//! names can tell the arms apart. What LeRobot's own loader (`LeRobotDataset(root=…)[i]`) gives is the
//! reference. Checked:
//! - `ropa convert` reads every frame field for field: joint states, actions and efforts exactly,
//!   time stamps, frames within 40 dB PSNR of LeRobot's decoding (video) and exactly (image mode);
//! - `ropa inspect` reads the metadata, every frame row and counts the video's frames;
//! - `ropa augment` writes the dataset back (`DIR/lerobot`: the episode exactly, then its augmented
//!   copy, `ropa.replaced` per frame), which LeRobot's loader reads and its ACT training trains on (two
//!   steps on CPU); `[output] format = "mcap"` writes the MCAP outputs only;
//! - bad datasets (no `meta/info.json`, a feature that disagrees with its parquet column, a truncated
//!   MP4, a frame total that disagrees, an older codebase version) give one error naming file and
//!   field, and the dataset is never written.
//!
//! Needs the project venv and LeRobot's (`ROPA_VENV`, `LEROBOT_VENV`, exported by `make test`),
//! unless `ROPA_SKIP_PYTHON_TESTS=1`.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

mod datasets;

use datasets::{npy, psnr, ropa, row, run, script, snapshot};
use ropa::episode::{read_episode, EpisodeReader};
use ropa::pipeline::augment::EpisodeProvenance;
use ropa::task::Task;

/// The project venv's and LeRobot's python.
fn pythons() -> Option<(PathBuf, PathBuf)> {
    let get = |var: &str| {
        std::env::var_os(var)
            .map(|v| Path::new(&v).join("bin/python"))
            .filter(|p| p.exists())
    };
    match (get("ROPA_VENV"), get("LEROBOT_VENV")) {
        (Some(a), Some(b)) => Some((a, b)),
        _ if std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1") => None,
        _ => panic!("ROPA_VENV or LEROBOT_VENV is not set or has no bin/python: run `make test`, or set ROPA_SKIP_PYTHON_TESTS=1"),
    }
}

struct Fixture {
    dir: PathBuf,
    lerobot: PathBuf,
}

impl Fixture {
    /// The twin (60 steps at 10 Hz, 64 px: Debian's AV1 encoder takes nothing smaller) as `ep.npz`,
    /// and its task config.
    fn new(name: &str) -> Option<Fixture> {
        let (py, lerobot) = pythons()?;
        let dir = std::env::temp_dir().join(format!("ropa-lerobot-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        run(ropa()
            .args(["demo-data", "--out"])
            .arg(dir.join("twin"))
            .args([
                "--episodes",
                "1",
                "--steps",
                "60",
                "--size",
                "64",
                "--seed",
                "5",
            ]));
        run(Command::new(&py)
            .arg(script("twin_as_aloha.py"))
            .arg(dir.join("twin/episode_0000.mcap"))
            .arg(dir.join("twin/task.toml"))
            .arg(dir.join("ep.npz"))
            .arg("--float32"));
        Some(Fixture { dir, lerobot })
    }

    fn twin_task(&self) -> Task {
        Task::load(&self.dir.join("twin/task.toml")).unwrap()
    }

    /// A LeRobot dataset at `root` made by LeRobot from the twin.
    fn dataset(&self, root: &str, flags: &[&str]) -> PathBuf {
        let e = &self.twin_task().file.episode;
        let mut names: Vec<String> = e.left_joints.clone();
        names.push(e.left_gripper_joint.clone());
        names.extend(e.right_joints.iter().cloned());
        names.push(e.right_gripper_joint.clone());
        let path = self.dir.join(root);
        run(Command::new(&self.lerobot)
            .arg(script("make_lerobot_dataset.py"))
            .arg("write")
            .arg(&path)
            .arg(self.dir.join("ep.npz"))
            .args(["--joint-names", &names.join(","), "--fps", "10", "--effort"])
            .args(flags));
        path
    }

    /// The twin's config for the dataset `root`, with its cameras' calibration.
    fn config(&self, root: &str, name: &str, output_mcap: bool) -> PathBuf {
        let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
        let meta = EpisodeReader::open_joints(
            &self.dir.join("twin/episode_0000.mcap"),
            &self.twin_task().file.episode,
        )
        .unwrap()
        .meta()
        .clone();
        let text = std::fs::read_to_string(self.dir.join("twin/task.toml"))
            .unwrap()
            .replace("urdf = \"ur5_meshes.urdf\"", "urdf = \"twin/ur5_meshes.urdf\"")
            .replace(
                "path = \".\"",
                &format!("path = \"{root}\"\nformat = \"lerobot\""),
            )
            + &format!(
                "\n[augment]\nsynth_batch = 3\nframes_in_flight = 20\n\n[synth]\nrgb_model = \"{m}/demo-rgb\"\ndepth_model = \"{m}/demo-depth\"\nsteps = 3\ndepth_steps = 3\n",
                m = models.display()
            )
            + if output_mcap {
                "\n[output]\nformat = \"mcap\"\n"
            } else {
                ""
            }
            + "\n"
            + &ropa::pipeline::to_aloha::calibration_toml(&meta.cameras);
        let path = self.dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    fn dump(&self, root: &Path, out: &str) -> PathBuf {
        let d = self.dir.join(out);
        run(Command::new(&self.lerobot)
            .arg(script("make_lerobot_dataset.py"))
            .arg("dump")
            .arg(root)
            .arg(&d));
        d
    }
}

/// The twin's values as LeRobot gives them (right arm first) in ropa's order: left joints, left
/// gripper, right joints, right gripper.
fn left_first(v: &[f64]) -> Vec<f64> {
    v[7..].iter().chain(&v[..7]).copied().collect()
}

fn model_row(arm: &ropa::episode::ArmState, action: bool) -> Vec<f64> {
    let mut v = if action {
        arm.action.joint_positions.clone()
    } else {
        arm.positions.clone()
    };
    v.push(if action {
        arm.action.gripper
    } else {
        arm.gripper_position
    });
    v
}

#[test]
fn lerobot_datasets_are_read_as_lerobots_own_loader_reads_them() {
    let Some(f) = Fixture::new("read") else {
        return;
    };
    let twin = read_episode(
        &f.dir.join("twin/episode_0000.mcap"),
        &f.twin_task().file.episode,
    )
    .unwrap();
    for (root, flags) in [
        ("lr-video", vec!["--right-first"]),
        ("lr-image", vec!["--right-first", "--image-mode"]),
    ] {
        let path = f.dataset(root, &flags);
        let before = snapshot(&path);
        let config = f.config(root, &format!("{root}.toml"), true);
        let said = run(ropa().arg("inspect").arg(&path));
        assert!(said.contains("episodes: 1; frames 60; fps 10"), "{said}");
        assert!(said.contains("LeRobot v3.0, robot ropa_twin"), "{said}");
        run(ropa()
            .current_dir(&f.dir)
            .args(["convert", "--config"])
            .arg(&config)
            .args(["--in", root, "--out"])
            .arg(format!("{root}-mcap")));
        let task = Task::load(&config).unwrap();
        let ours = read_episode(
            &f.dir.join(format!("{root}-mcap/episode_000000.mcap")),
            &task.file.episode,
        )
        .unwrap();
        let dump = f.dump(&path, &format!("{root}-dump"));
        let (state, action, ts) = (
            npy(&dump.join("state.npy")),
            npy(&dump.join("action.npy")),
            npy(&dump.join("timestamp.npy")),
        );
        let frames = npy(&dump.join("front.npy"));
        assert_eq!(ours.steps.len(), 60);
        assert_eq!(ours.meta.language_goal.as_deref(), Some("lift the ball"));
        let mut worst = f64::INFINITY;
        for (t, s) in ours.steps.iter().enumerate() {
            let want = left_first(row(&state, t));
            let got: Vec<f64> = model_row(&s.left, false)
                .into_iter()
                .chain(model_row(&s.right, false))
                .collect();
            assert_eq!(got, want, "{root} step {t}: state");
            let want = left_first(row(&action, t));
            let got: Vec<f64> = model_row(&s.left, true)
                .into_iter()
                .chain(model_row(&s.right, true))
                .collect();
            assert_eq!(got, want, "{root} step {t}: action");
            // the twin's efforts as float32, the grippers' not in ropa's model
            let e: Vec<f64> = twin.steps[t]
                .left
                .efforts
                .iter()
                .map(|&x| f64::from(x as f32))
                .collect();
            assert_eq!(s.left.efforts, e, "{root} step {t}: efforts");
            assert_eq!(
                s.time_ns,
                (ts.1[t] * 1e9).round() as u64,
                "{root} step {t}: time"
            );
            let rgb: Vec<f64> = s.cameras[0]
                .rgb
                .as_raw()
                .iter()
                .map(|&b| f64::from(b))
                .collect();
            worst = worst.min(psnr(&rgb, row(&frames, t)));
            if root == "lr-image" {
                assert_eq!(
                    s.cameras[0].rgb, twin.steps[t].cameras[0].rgb,
                    "step {t}: PNG frames are lossless"
                );
            }
        }
        assert!(
            worst >= 40.0,
            "{root}: frames vs LeRobot's own decoding: {worst:.1} dB"
        );
        assert_eq!(snapshot(&path), before, "{root}: the dataset was written");
    }
}

#[test]
fn augment_takes_a_lerobot_dataset_and_bad_datasets_are_refused() {
    let Some(f) = Fixture::new("augment") else {
        return;
    };
    let path = f.dataset("lr", &[]);
    let before = snapshot(&path);
    // with [output] format = "mcap": the MCAP outputs only
    let config = f.config("lr", "lr-mcap.toml", true);
    run(ropa()
        .current_dir(&f.dir)
        .args(["augment", "--no-progress", "--out", "out-mcap", "--config"])
        .arg(&config));
    assert!(f
        .dir
        .join("out-mcap/augmented/episode_000000.mcap")
        .is_file());
    assert!(!f.dir.join("out-mcap/lerobot").exists());
    // by default the dataset is written back as a LeRobot dataset
    let config = f.config("lr", "lr.toml", false);
    run(ropa()
        .current_dir(&f.dir)
        .args(["augment", "--no-progress", "--out", "out", "--config"])
        .arg(&config));
    let prov = EpisodeProvenance::read(&f.dir.join("out/provenance/episode_000000.json")).unwrap();
    let replaced: Vec<usize> = prov.replaced().map(|r| r.step).collect();
    assert!(replaced.len() >= 5);
    assert!(prov.contact_method["left"].starts_with("torque residuals"));
    let task = Task::load(&config).unwrap();
    let aug = read_episode(
        &f.dir.join("out/augmented/episode_000000.mcap"),
        &task.file.episode,
    )
    .unwrap();
    assert_eq!(aug.steps.len(), 60);
    // LeRobot's loader reads ropa's dataset: the episode exactly as recorded, then its augmented copy
    let input = f.dump(&path, "dump-in");
    let written = f.dump(&f.dir.join("out/lerobot"), "dump-out");
    let (si, so) = (
        npy(&input.join("state.npy")),
        npy(&written.join("state.npy")),
    );
    let (ai, ao) = (
        npy(&input.join("action.npy")),
        npy(&written.join("action.npy")),
    );
    let (episodes, flags) = (
        npy(&written.join("episode_index.npy")),
        npy(&written.join("replaced.npy")),
    );
    assert_eq!(so.0, vec![120, 14]);
    for t in 0..60 {
        assert_eq!(row(&so, t), row(&si, t), "original step {t}: state");
        assert_eq!(row(&ao, t), row(&ai, t), "original step {t}: action");
        assert_eq!((episodes.1[t], flags.1[t]), (0.0, 0.0));
        let k = 60 + t;
        assert_eq!(episodes.1[k], 1.0);
        assert_eq!(
            flags.1[k] == 1.0,
            replaced.contains(&t),
            "step {t}: ropa.replaced"
        );
        let s = &aug.steps[t];
        let want: Vec<f64> = model_row(&s.left, false)
            .into_iter()
            .chain(model_row(&s.right, false))
            .map(|x| f64::from(x as f32))
            .collect();
        assert_eq!(row(&so, k), want.as_slice(), "augmented step {t}: state");
        let same = row(&so, k) == row(&si, t);
        assert_eq!(
            !same,
            replaced.contains(&t),
            "step {t}: only the replaced states change"
        );
    }
    let frames = (
        npy(&input.join("front.npy")),
        npy(&written.join("front.npy")),
    );
    // the originals' frames are LeRobot's own, bit for bit (their videos are copied, not encoded
    // again); the copy's are encoded anew, so its unreplaced frames are within the codec's loss
    let mut worst = f64::INFINITY;
    for t in 0..60 {
        assert_eq!(row(&frames.0, t), row(&frames.1, t), "original frame {t}");
        if !replaced.contains(&t) {
            worst = worst.min(psnr(row(&frames.0, t), row(&frames.1, 60 + t)));
        }
    }
    eprintln!("the copy's unreplaced frames vs LeRobot's own: worst {worst:.1} dB");
    assert!(worst >= 30.0, "{worst:.1} dB");
    // every file of the input but the data parquet and meta/*.json is in the output byte for byte
    let out_root = f.dir.join("out/lerobot");
    let written_files = snapshot(&out_root);
    for (p, bytes) in &before {
        let rel = p.strip_prefix(&path).unwrap();
        let rewritten = rel.starts_with("data")
            || rel == Path::new("meta/info.json")
            || rel == Path::new("meta/stats.json");
        if !rewritten {
            assert!(
                written_files.get(&out_root.join(rel)) == Some(bytes),
                "{} is not the input's",
                rel.display()
            );
        }
    }
    for new in [
        "data/chunk-000/file-001.parquet",
        "videos/observation.images.front/chunk-000/file-001.mp4",
        "meta/episodes/chunk-000/file-001.parquet",
    ] {
        assert!(out_root.join(new).is_file(), "{new}");
    }
    // stats.json: the input's aggregated with the copy's, as LeRobot aggregates episodes (a known
    // answer: the count and mean of all 120 rows)
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_root.join("meta/stats.json")).unwrap())
            .unwrap();
    assert_eq!(st["observation.state"]["count"], serde_json::json!([120]));
    for k in 0..14 {
        let mean = (0..120).map(|t| row(&so, t)[k]).sum::<f64>() / 120.0;
        let got = st["observation.state"]["mean"][k].as_f64().unwrap();
        assert!(
            (got - mean).abs() <= 1e-6 * (1.0 + mean.abs()),
            "state mean {k}: {got} vs {mean}"
        );
    }
    assert_eq!(
        st["observation.images.front"]["count"],
        serde_json::json!([120])
    );
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(f.dir.join("out/lerobot/meta/ropa_provenance.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        meta["augmented"][0]["replaced_frames"],
        serde_json::json!(replaced)
    );
    // LeRobot's own ACT training runs on it
    let said = run(Command::new(&f.lerobot)
        .arg(script("make_lerobot_dataset.py"))
        .arg("act")
        .arg(f.dir.join("out/lerobot"))
        .arg(f.dir.join("act")));
    assert!(said.contains("End of training"), "{said}");
    assert_eq!(snapshot(&path), before, "the dataset was written");

    // bad datasets: one error naming file and field
    let copy = |name: &str| {
        let d = f.dir.join(name);
        for (p, bytes) in &before {
            let rel = p.strip_prefix(&path).unwrap();
            std::fs::create_dir_all(d.join(rel).parent().unwrap()).unwrap();
            std::fs::write(d.join(rel), bytes).unwrap();
        }
        d
    };
    let edit_info = |d: &Path, from: &str, to: &str| {
        let p = d.join("meta/info.json");
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains(from), "{from}");
        std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
    };
    let no_info = copy("no-info");
    std::fs::remove_file(no_info.join("meta/info.json")).unwrap();
    let narrow = copy("narrow");
    edit_info(
        &narrow,
        "\"shape\": [\n                14\n            ]",
        "\"shape\": [\n                12\n            ]",
    );
    let old = copy("old");
    edit_info(&old, "\"v3.0\"", "\"v2.1\"");
    let truncated = copy("truncated");
    let mp4 = truncated.join("videos/observation.images.front/chunk-000/file-000.mp4");
    let bytes = std::fs::read(&mp4).unwrap();
    std::fs::write(&mp4, &bytes[..bytes.len() / 3]).unwrap();
    let total = copy("total");
    edit_info(&total, "\"total_frames\": 60", "\"total_frames\": 61");
    let cases: Vec<(&Path, Vec<&str>)> = vec![
        (&no_info, vec!["meta/info.json", "missing"]),
        (
            &narrow,
            vec!["observation.state", "14 values, meta/info.json gives 12"],
        ),
        (&old, vec!["codebase_version", "v2.1"]),
        (&truncated, vec!["file-000.mp4", "observation.images.front"]),
    ];
    for (d, expected) in &cases {
        let out = ropa()
            .current_dir(&f.dir)
            .args(["convert", "--config"])
            .arg(&config)
            .arg("--in")
            .arg(d)
            .args(["--episode", "0", "--out", "x.mcap", "--force"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{}: accepted", d.display());
        for e in expected {
            assert!(err.contains(e), "{}: {err}", d.display());
        }
        assert!(!f.dir.join("x.mcap").exists());
    }
    // inspect counts the frames: the truncated video and the wrong total are listed (exit 1)
    for (d, expected) in [
        (&truncated, "file-000.mp4"),
        (&total, "total_frames 61, the episodes hold 60"),
    ] {
        let out = ropa().arg("inspect").arg(d).output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{}", d.display());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("PROBLEM") && text.contains(expected),
            "{text}"
        );
    }
    let _ = std::fs::remove_dir_all(&f.dir);
}

#[test]
fn mcap_episodes_written_as_lerobot_load_in_lerobot_and_read_back() {
    let Some(f) = Fixture::new("write") else {
        return;
    };
    let twin_task = f.twin_task();
    let twin = read_episode(
        &f.dir.join("twin/episode_0000.mcap"),
        &twin_task.file.episode,
    )
    .unwrap();
    // LeRobot's defaults (AV1, yuv420p), image mode, and H.264 with full chroma (yuv444p), which keeps
    // every frame ≥ 40 dB from the source where 4:2:0 cannot (beside the twin's task: its paths)
    std::fs::write(
        f.dir.join("twin/h264.toml"),
        std::fs::read_to_string(f.dir.join("twin/task.toml")).unwrap()
            + "\n[output]\nvideo_codec = \"h264\"\nvideo_pix_fmt = \"yuv444p\"\nvideo_crf = 12\n",
    )
    .unwrap();
    for (root, config, flags) in [
        ("rt-video", "twin/task.toml", vec![]),
        ("rt-image", "twin/task.toml", vec!["--image-mode"]),
        ("rt-h264", "twin/h264.toml", vec![]),
    ] {
        let said = run(ropa()
            .current_dir(&f.dir)
            .args([
                "convert", "--config", config, "--in", "twin", "--to", "lerobot", "--out", root,
            ])
            .args(&flags));
        assert!(
            said.contains("1 episodes, 60 frames (LeRobot v3.0"),
            "{said}"
        );
        let dump = f.dump(&f.dir.join(root), &format!("{root}-dump"));
        let info: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dump.join("info.json")).unwrap())
                .unwrap();
        assert_eq!(info["total_frames"], 60);
        let (state, action, frames) = (
            npy(&dump.join("state.npy")),
            npy(&dump.join("action.npy")),
            npy(&dump.join("front.npy")),
        );
        // and back through ropa's reader
        let config = f.config(root, &format!("{root}.toml"), true);
        run(ropa()
            .current_dir(&f.dir)
            .args(["convert", "--config"])
            .arg(&config)
            .args(["--in", root, "--episode", "0", "--out"])
            .arg(format!("{root}.mcap")));
        let task = Task::load(&config).unwrap();
        let back = read_episode(&f.dir.join(format!("{root}.mcap")), &task.file.episode).unwrap();
        let (mut vs_lerobot, mut vs_source) = (f64::INFINITY, f64::INFINITY);
        for (t, (o, b)) in twin.steps.iter().zip(&back.steps).enumerate() {
            // float32 in a LeRobot dataset: the twin's values rounded to float32, exactly
            let f32s = |a: &ropa::episode::ArmState, action: bool| -> Vec<f64> {
                model_row(a, action)
                    .iter()
                    .map(|&x| f64::from(x as f32))
                    .collect()
            };
            let want: Vec<f64> = f32s(&o.left, false)
                .into_iter()
                .chain(f32s(&o.right, false))
                .collect();
            assert_eq!(
                row(&state, t),
                want.as_slice(),
                "{root} step {t}: LeRobot's state"
            );
            let got: Vec<f64> = model_row(&b.left, false)
                .into_iter()
                .chain(model_row(&b.right, false))
                .collect();
            assert_eq!(got, want, "{root} step {t}: read back");
            let want: Vec<f64> = f32s(&o.left, true)
                .into_iter()
                .chain(f32s(&o.right, true))
                .collect();
            assert_eq!(
                row(&action, t),
                want.as_slice(),
                "{root} step {t}: LeRobot's action"
            );
            let e: Vec<f64> = o
                .right
                .efforts
                .iter()
                .map(|&x| f64::from(x as f32))
                .collect();
            assert_eq!(b.right.efforts, e, "{root} step {t}: efforts");
            assert_eq!(
                b.time_ns,
                (f64::from((t as f64 / 10.0) as f32) * 1e9).round() as u64
            );
            let ours: Vec<f64> = b.cameras[0]
                .rgb
                .as_raw()
                .iter()
                .map(|&x| f64::from(x))
                .collect();
            let source: Vec<f64> = o.cameras[0]
                .rgb
                .as_raw()
                .iter()
                .map(|&x| f64::from(x))
                .collect();
            vs_lerobot = vs_lerobot.min(psnr(&ours, row(&frames, t)));
            vs_source = vs_source.min(psnr(&source, row(&frames, t)));
        }
        eprintln!("{root}: frames read by ropa vs LeRobot {vs_lerobot:.1} dB; LeRobot's vs the source {vs_source:.1} dB");
        assert!(vs_lerobot >= 40.0, "{root}: {vs_lerobot:.1} dB");
        if root == "rt-image" {
            assert!(vs_source.is_infinite(), "PNG frames are the source's");
        }
        if root == "rt-h264" {
            let video = &info["features"]["observation.images.front"]["info"];
            assert_eq!(
                (&video["video.codec"], &video["video.pix_fmt"]),
                (&serde_json::json!("h264"), &serde_json::json!("yuv444p"))
            );
            assert!(
                vs_source >= 40.0,
                "{root}: {vs_source:.1} dB from the source"
            );
        }
    }
    // the stats LeRobot computes: LeRobot writes the same twin, and every stat of its meta/episodes
    // and meta/stats.json is ropa's (LeRobot's float32 sums aside; its quantiles are histogram
    // estimates, not numpy's), but the standard deviations, which are the values' own (two-pass),
    // where lerobot 0.4.4 loses digits (E[x²] − E[x]² in float32) and overflows on frames (uint8
    // squares: its image std is 0)
    let theirs = f.dataset("lr-stats", &[]);
    let read_stats = |root: &Path| -> serde_json::Value {
        serde_json::from_str(&run(Command::new(&f.lerobot)
            .arg(script("make_lerobot_dataset.py"))
            .arg("stats")
            .arg(root)))
        .unwrap()
    };
    let (lerobot, ours) = (read_stats(&theirs), read_stats(&f.dir.join("rt-video")));
    let values = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
            .unwrap_or_default()
    };
    let two_pass_std = |cols: Vec<Vec<f64>>| -> Vec<f64> {
        cols.iter()
            .map(|c| {
                let m = c.iter().sum::<f64>() / c.len() as f64;
                (c.iter().map(|x| (x - m).powi(2)).sum::<f64>() / c.len() as f64).sqrt()
            })
            .collect()
    };
    let f32_col = |k: usize, get: &dyn Fn(&ropa::episode::Step) -> Vec<f64>| -> Vec<f64> {
        twin.steps
            .iter()
            .map(|s| f64::from(get(s)[k] as f32))
            .collect()
    };
    let state_of = |s: &ropa::episode::Step| -> Vec<f64> {
        model_row(&s.left, false)
            .into_iter()
            .chain(model_row(&s.right, false))
            .collect()
    };
    let true_std: std::collections::BTreeMap<&str, Vec<f64>> = [
        (
            "observation.state",
            two_pass_std((0..14).map(|k| f32_col(k, &state_of)).collect()),
        ),
        (
            "observation.images.front",
            two_pass_std(
                (0..3)
                    .map(|c| {
                        twin.steps
                            .iter()
                            .flat_map(|s| {
                                s.cameras[0]
                                    .rgb
                                    .pixels()
                                    .map(move |p| f64::from(p.0[c]) / 255.0)
                            })
                            .collect()
                    })
                    .collect(),
            ),
        ),
    ]
    .into();
    let mut compared = 0;
    for (what, theirs, ours) in [
        (
            "meta/episodes",
            &lerobot["episodes"][0],
            &ours["episodes"][0],
        ),
        ("stats.json", &lerobot["stats"], &ours["stats"]),
    ] {
        let flat = |v: &serde_json::Value| -> Vec<(String, Vec<f64>)> {
            match v.as_object() {
                Some(m) if what == "meta/episodes" => {
                    m.iter().map(|(k, x)| (k.clone(), values(x))).collect()
                }
                Some(m) => m
                    .iter()
                    .flat_map(|(feature, st)| {
                        st.as_object()
                            .into_iter()
                            .flatten()
                            .map(move |(s, x)| (format!("stats/{feature}/{s}"), values(x)))
                    })
                    .collect(),
                None => Vec::new(),
            }
        };
        let ours: std::collections::BTreeMap<String, Vec<f64>> = flat(ours).into_iter().collect();
        for (key, want) in flat(theirs) {
            let got = ours.get(&key).unwrap_or_else(|| panic!("{what}: no {key}"));
            assert_eq!(got.len(), want.len(), "{what} {key}");
            let feature = key.split('/').nth(1).unwrap_or_default();
            let image = feature.starts_with("observation.images");
            if key.ends_with("/std") {
                if let Some(exact) = true_std.get(feature) {
                    for (k, (g, e)) in got.iter().zip(exact).enumerate() {
                        assert!(
                            (g - e).abs() <= 1e-9 * (1.0 + e),
                            "{what} {key}[{k}]: {g} vs {e}"
                        );
                    }
                }
                if !image {
                    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                        assert!(
                            (g - w).abs() <= 1e-4 * (1.0 + w),
                            "{what} {key}[{k}]: {g} vs lerobot's {w}"
                        );
                    }
                }
            } else {
                // frames: LeRobot's stats of the same uint8 values, exactly; vectors: its float32 sums
                let tol = if image { 1e-9 } else { 1e-5 };
                for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g - w).abs() <= tol * (1.0 + w.abs()),
                        "{what} {key}[{k}]: {g} vs lerobot's {w}"
                    );
                }
            }
            compared += 1;
        }
    }
    assert!(compared >= 2 * 9 * 10, "{compared} stats compared");
    // augmenting the H.264 dataset: the copies' videos take the input's own encoding (the task names
    // none), so that the feature does not mix codecs across its files
    let config = f.config("rt-h264", "rt-h264-aug.toml", false);
    run(ropa()
        .current_dir(&f.dir)
        .args(["augment", "--no-progress", "--out", "aug-h264", "--config"])
        .arg(&config));
    let probe = |file: &str| {
        run(Command::new("ffprobe")
            .args(["-v", "error", "-select_streams", "v:0"])
            .args([
                "-show_entries",
                "stream=codec_name,pix_fmt",
                "-of",
                "csv=p=0",
            ])
            .arg(f.dir.join(file)))
    };
    let video = "videos/observation.images.front/chunk-000";
    assert_eq!(
        probe(&format!("rt-h264/{video}/file-000.mp4")).trim(),
        "h264,yuv444p"
    );
    assert_eq!(
        probe(&format!("aug-h264/lerobot/{video}/file-001.mp4")).trim(),
        "h264,yuv444p",
        "the copies' video"
    );
    // LeRobot's file size limits: at a limit below one episode every episode opens new files, and
    // LeRobot's loader reads them as one dataset
    std::fs::create_dir_all(f.dir.join("two")).unwrap();
    for k in 0..2 {
        std::fs::copy(
            f.dir.join("twin/episode_0000.mcap"),
            f.dir.join(format!("two/episode_000{k}.mcap")),
        )
        .unwrap();
    }
    let text = std::fs::read_to_string(f.dir.join("twin/task.toml")).unwrap()
        + "\n[output]\ndata_files_size_in_mb = 0.001\nvideo_files_size_in_mb = 0.001\n";
    // beside the twin's task: its paths are relative to it
    std::fs::write(f.dir.join("twin/split.toml"), text).unwrap();
    run(ropa().current_dir(&f.dir).args([
        "convert",
        "--config",
        "twin/split.toml",
        "--in",
        "two",
        "--to",
        "lerobot",
        "--out",
        "rt-split",
    ]));
    for file in [
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
        "videos/observation.images.front/chunk-000/file-000.mp4",
        "videos/observation.images.front/chunk-000/file-001.mp4",
    ] {
        assert!(f.dir.join("rt-split").join(file).is_file(), "{file}");
    }
    let dump = f.dump(&f.dir.join("rt-split"), "rt-split-dump");
    let (state, frames, episodes) = (
        npy(&dump.join("state.npy")),
        npy(&dump.join("front.npy")),
        npy(&dump.join("episode_index.npy")),
    );
    assert_eq!(state.0, vec![120, 14]);
    for t in 0..60 {
        assert_eq!(row(&state, t), row(&state, 60 + t), "step {t}");
        assert_eq!(
            row(&frames, t),
            row(&frames, 60 + t),
            "frame {t}: the same frames, the same encoding"
        );
        assert_eq!((episodes.1[t], episodes.1[60 + t]), (0.0, 1.0));
    }
    let st: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(f.dir.join("rt-split/meta/stats.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        st["observation.images.front"]["count"],
        serde_json::json!([120])
    );
    // at LeRobot's limits both episodes share one file per feature: the second episode's packets
    // appended to the first's (ffmpeg's concat, no second encoding), read back identically
    run(ropa().current_dir(&f.dir).args([
        "convert",
        "--config",
        "twin/task.toml",
        "--in",
        "two",
        "--to",
        "lerobot",
        "--out",
        "rt-two",
    ]));
    assert!(!f
        .dir
        .join("rt-two/videos/observation.images.front/chunk-000/file-001.mp4")
        .exists());
    let dump = f.dump(&f.dir.join("rt-two"), "rt-two-dump");
    let joined = npy(&dump.join("front.npy"));
    assert_eq!(joined.0[0], 120);
    for t in 0..60 {
        assert_eq!(
            row(&joined, t),
            row(&joined, 60 + t),
            "frame {t} of the second episode"
        );
        assert_eq!(
            row(&joined, t),
            row(&frames, t),
            "frame {t}: as in its own file"
        );
    }
}

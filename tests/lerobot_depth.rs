//! Depth in LeRobot datasets, as LeRobot ≥ 0.6 stores it (`observation.images.<cam>_depth`, 12-bit
//! log-quantised HEVC, or TIFF frames in image mode).
//!
//! The registry's newest lerobot (0.4.4) has no depth, so the reference datasets were written by
//! lerobot 0.6.2 itself, built from its git source (`scripts/lerobot06-venv.sh`), with
//! `tests/python/make_lerobot_depth_dataset.py write`, and are kept in `tests/fixtures/lerobot06/`
//! (`video/`, `image/`) with what its own loader returned for five frames
//! (`*-expected/`, `make_lerobot_depth_dataset.py dump --frames 0,7,19,20,39`). Checked:
//! - ropa reads both as LeRobot's loader does: depth within 1e-5 m of LeRobot's dequantised video
//!   frames and exactly its TIFF frames, the joints exactly, colour within 40 dB (video) / exactly;
//! - ropa writes depth (`[output] lerobot_depth = true`) that reads back to the same values (the
//!   quantiser's codes survive: HEVC lossless), with LeRobot's `info.json` entry and depth stats;
//! - `ropa augment` on the video dataset writes its depth back: the originals' depth video byte for
//!   byte, the copies' maps equal to the originals' at every unreplaced step;
//! - with `LEROBOT06_VENV` naming that environment, lerobot 0.6.2 itself loads what ropa writes.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod datasets;

use std::path::{Path, PathBuf};
use std::process::Command;

use datasets::{npy, psnr, row, run};
use ropa::dataset::lerobot_depth::Quantiser;
use ropa::episode::{read_episode, Episode};
use ropa::task::Task;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/lerobot06")
        .join(name)
}

fn work(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ropa-lerobot-depth-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `configs/aloha-sim.toml` for the dataset `root` (its `top` camera, ALOHA's names), plus `extra`.
fn config(dir: &Path, root: &Path, extra: &str) -> PathBuf {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(repo.join("configs/aloha-sim.toml"))
        .unwrap()
        .replace(
            "path = \"/data/lerobot/aloha_sim_transfer_cube_human\"",
            &format!("path = {:?}", root.display().to_string()),
        )
        .replace(
            "\"../assets/robots/viperx300/vx300s.urdf\"",
            &format!(
                "{:?}",
                repo.join("assets/robots/viperx300/vx300s.urdf")
                    .display()
                    .to_string()
            ),
        )
        + extra;
    let path = dir.join("task.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Episode `episode` of a LeRobot dataset through `ropa convert`, read back.
fn convert(dir: &Path, config: &Path, root: &Path, episode: usize) -> Episode {
    let out = dir.join(format!("episode-{episode}.mcap"));
    run(datasets::ropa()
        .args(["convert", "--config"])
        .arg(config)
        .arg("--in")
        .arg(root)
        .args(["--episode", &episode.to_string(), "--force", "--out"])
        .arg(&out));
    let task = Task::load(config).unwrap();
    read_episode(&out, &task.file.episode).unwrap()
}

/// The five frames the expected dumps hold: (dataset index, episode, step).
const FRAMES: [(usize, usize, usize); 5] =
    [(0, 0, 0), (1, 0, 7), (2, 0, 19), (3, 1, 0), (4, 1, 19)];

#[test]
fn depth_datasets_written_by_lerobot_are_read_as_its_loader_reads_them() {
    for mode in ["video", "image"] {
        let dir = work(mode);
        let root = fixture(mode);
        let expected = fixture(&format!("{mode}-expected"));
        let cfg = config(&dir, &root, "");
        let episodes = [convert(&dir, &cfg, &root, 0), convert(&dir, &cfg, &root, 1)];
        let (depth, state, rgb) = (
            npy(&expected.join("top_depth.npy")),
            npy(&expected.join("state.npy")),
            npy(&expected.join("top.npy")),
        );
        let (mut worst_m, mut worst_db) = (0.0_f64, f64::INFINITY);
        for (i, e, t) in FRAMES {
            let step = &episodes[e].steps[t];
            let ours: Vec<f64> = step.cameras[0]
                .depth
                .metres
                .iter()
                .map(|&d| f64::from(d))
                .collect();
            let theirs = row(&depth, i);
            assert_eq!(ours.len(), theirs.len());
            let err = ours
                .iter()
                .zip(theirs)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            worst_m = worst_m.max(err);
            let joints: Vec<f64> = step
                .left
                .positions
                .iter()
                .chain(&step.right.positions)
                .copied()
                .collect();
            let want: Vec<f64> = row(&state, i)[..6]
                .iter()
                .chain(&row(&state, i)[7..13])
                .copied()
                .collect();
            assert_eq!(joints, want, "{mode} frame {i}: joints");
            let px: Vec<f64> = step.cameras[0]
                .rgb
                .as_raw()
                .iter()
                .map(|&x| f64::from(x))
                .collect();
            worst_db = worst_db.min(psnr(&px, row(&rgb, i)));
        }
        eprintln!("{mode}: depth vs lerobot 0.6.2's loader: worst {worst_m:.2e} m; colour {worst_db:.1} dB");
        if mode == "video" {
            assert!(worst_m <= 1e-5, "{mode}: {worst_m} m");
            assert!(worst_db >= 40.0, "{mode}: {worst_db:.1} dB");
        } else {
            assert_eq!(worst_m, 0.0, "TIFF frames are exact");
            assert!(worst_db.is_infinite(), "PNG frames are exact");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// `Episode`'s depth of camera 0 at every step.
fn depths(e: &Episode) -> Vec<Vec<f32>> {
    e.steps
        .iter()
        .map(|s| s.cameras[0].depth.metres.clone())
        .collect()
}

#[test]
fn depth_written_by_ropa_reads_back_and_loads_in_lerobot_06() {
    let lerobot06 = std::env::var_os("LEROBOT06_VENV")
        .map(|v| Path::new(&v).join("bin/python"))
        .filter(|p| p.exists());
    let dir = work("write");
    let root = fixture("video");
    let source = convert(&dir, &config(&dir, &root, ""), &root, 0);
    let q = Quantiser::default();
    for (mode, flag) in [("video", &[][..]), ("image", &["--image-mode"][..])] {
        let sub = dir.join(mode);
        std::fs::create_dir_all(&sub).unwrap();
        let written = sub.join("lr");
        let cfg = config(&sub, &written, "\n[output]\nlerobot_depth = true\n");
        run(datasets::ropa()
            .args(["convert", "--config"])
            .arg(&cfg)
            .arg("--in")
            .arg(dir.join("episode-0.mcap"))
            .args(["--to", "lerobot", "--out"])
            .arg(&written)
            .args(flag));
        let info: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(written.join("meta/info.json")).unwrap())
                .unwrap();
        let f = &info["features"]["observation.images.top_depth"];
        assert_eq!(f["shape"], serde_json::json!([64, 64, 1]));
        assert_eq!(f["info"]["is_depth_map"], true);
        if mode == "video" {
            assert_eq!(f["info"]["video.codec"], "hevc");
            assert_eq!(f["info"]["video.pix_fmt"], "gray12le");
        }
        // the same values back: the quantiser's codes survive a second quantisation (video), and
        // TIFF frames are exact
        let back = convert(&sub, &cfg, &written, 0);
        for (t, (a, b)) in depths(&source).iter().zip(depths(&back)).enumerate() {
            let err = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0_f32, f32::max);
            assert_eq!(err, 0.0, "{mode} step {t}: depth changed by {err} m");
        }
        // LeRobot's depth stats: one channel, in metres, over the ramp 0.3 .. 2.0 m
        let st: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(written.join("meta/stats.json")).unwrap(),
        )
        .unwrap();
        let d = &st["observation.images.top_depth"];
        assert_eq!(d["count"], serde_json::json!([20]));
        let (lo, hi) = (
            d["min"][0][0][0].as_f64().unwrap(),
            d["max"][0][0][0].as_f64().unwrap(),
        );
        assert!(
            (lo - 0.3).abs() <= q.half_step_m() && (hi - 2.0).abs() <= q.half_step_m(),
            "{lo} .. {hi}"
        );
        // lerobot 0.6.2 itself
        let Some(py) = &lerobot06 else {
            eprintln!("LEROBOT06_VENV not set: lerobot 0.6.2 not run on ropa's {mode} depth dataset (scripts/lerobot06-venv.sh builds it)");
            continue;
        };
        let dump = sub.join("dump");
        run(Command::new(py)
            .arg(datasets::script("make_lerobot_depth_dataset.py"))
            .arg("dump")
            .arg(&written)
            .arg(&dump));
        let theirs = npy(&dump.join("top_depth.npy"));
        let mut worst = 0.0_f64;
        for (t, ours) in depths(&source).iter().enumerate() {
            for (a, b) in ours.iter().zip(row(&theirs, t)) {
                worst = worst.max((f64::from(*a) - b).abs());
            }
        }
        eprintln!("{mode}: ropa's depth as lerobot 0.6.2 loads it: worst {worst:.2e} m");
        assert!(worst <= 1e-5, "{mode}: {worst} m");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn augment_writes_depth_back_and_keeps_the_originals_codes() {
    // synthesis runs in the project venv
    if std::env::var_os("ROPA_VENV").is_none()
        && std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1")
    {
        return;
    }
    let dir = work("augment");
    let root = fixture("video");
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
    let cfg = config(
        &dir,
        &root,
        &format!(
            "\n[augment]\nsynth_batch = 3\nframes_in_flight = 20\n\n[synth]\nrgb_model = \"{m}/demo-rgb\"\ndepth_model = \"{m}/demo-depth\"\nsteps = 3\ndepth_steps = 3\n",
            m = models.display()
        ),
    );
    let before = datasets::snapshot(&root);
    run(datasets::ropa()
        .args(["augment", "--no-progress", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("out")));
    assert_eq!(datasets::snapshot(&root), before, "the input was written");
    let written = dir.join("out/lerobot");
    // the originals' depth video is the input's, byte for byte; the copies' is a new file
    let key = "videos/observation.images.top_depth/chunk-000";
    assert_eq!(
        std::fs::read(written.join(key).join("file-000.mp4")).unwrap(),
        std::fs::read(root.join(key).join("file-000.mp4")).unwrap()
    );
    assert!(written.join(key).join("file-001.mp4").is_file());
    let prov: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(written.join("meta/ropa_provenance.json")).unwrap(),
    )
    .unwrap();
    for e in 0..2 {
        let replaced: Vec<usize> = prov["augmented"][e]["replaced_frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert!(!replaced.is_empty());
        let original = depths(&convert(&dir, &cfg, &root, e));
        let copy = depths(&convert(&dir, &config(&dir, &written, ""), &written, 2 + e));
        for (t, (a, b)) in original.iter().zip(&copy).enumerate() {
            // a dequantised code quantises to itself: the copy keeps every unreplaced map exactly
            assert_eq!(a == b, !replaced.contains(&t), "episode {e} step {t}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

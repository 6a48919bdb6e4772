//! `ropa train-controlnet` on `ropa demo-data` output (`[data] task`): the episodes are exported as
//! training pairs (recorded images, skeletons rendered from the recorded joints) and 50 steps of
//! either model kind lower the loss (fixed seed). Needs the project venv (`ROPA_VENV`), unless
//! `ROPA_SKIP_PYTHON_TESTS=1`.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn venv_present() -> bool {
    match std::env::var_os("ROPA_VENV") {
        Some(v) if Path::new(&v).join("bin/python").exists() => true,
        _ if std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1") => false,
        _ => panic!("ROPA_VENV is not set: run `make test`, or set ROPA_SKIP_PYTHON_TESTS=1"),
    }
}

fn ropa() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ropa"))
}

fn data() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ropa-train-demo-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let out = ropa()
            .args([
                "demo-data",
                "--episodes",
                "2",
                "--steps",
                "60",
                "--size",
                "32",
                "--seed",
                "2",
                "--out",
            ])
            .arg(dir.join("data"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
}

fn losses(out: &Path) -> Vec<f64> {
    std::fs::read_to_string(out.join("loss.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect()
}

fn train(kind: &str) {
    if !venv_present() {
        return;
    }
    let dir = data();
    let cfg = dir.join(format!("train-{kind}.toml"));
    std::fs::write(
        &cfg,
        format!(
            r#"
[model]
kind = "{kind}"
[model.tiny]
block_out_channels = [16, 32]
attention_from_level = 1
text_layers = 1
[data]
task = "data/task.toml"
resolution = 32
max_gap = 8
[train]
lr = 1e-3
batch_size = 8
validate_every = 0
robot_weight = 4.0
seed = 0
device = "cpu"
"#
        ),
    )
    .unwrap();
    let out = dir.join(format!("run-{kind}"));
    let res = ropa()
        .env("OMP_NUM_THREADS", "1")
        .args(["train-controlnet", "--max-steps", "50", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    // the export: one directory per episode and camera, with the recorded images and skeletons
    for e in ["episode_0000__front", "episode_0001__front"] {
        for f in [
            "rgb.npy",
            "skeleton.npy",
            "depth.npy",
            "goal.txt",
            "source.json",
        ] {
            assert!(out.join("data").join(e).join(f).is_file(), "{e}/{f}");
        }
        let rgb = std::fs::metadata(out.join("data").join(e).join("rgb.npy"))
            .unwrap()
            .len();
        assert_eq!(
            rgb,
            128 + 60 * 32 * 32 * 3,
            "rgb.npy holds 60 frames of 32x32x3"
        );
    }
    let loss = losses(&out);
    assert_eq!(loss.len(), 50);
    let first: f64 = loss[..10].iter().sum::<f64>() / 10.0;
    let last: f64 = loss[40..].iter().sum::<f64>() / 10.0;
    eprintln!("{kind}: mean loss steps 1-10 {first:.4}, 41-50 {last:.4}");
    assert!(last < 0.9 * first, "{kind}: loss {first} -> {last}");
    assert!(out.join("ropa_model.json").is_file());
}

#[test]
fn fifty_steps_on_demo_data_lower_the_loss_concat() {
    train("concat");
}

#[test]
fn fifty_steps_on_demo_data_lower_the_loss_controlnet() {
    train("controlnet");
}

//! Fuzz the readers of what users hand ropa — MCAP episodes (container, chunks, CDR messages, images),
//! URDF files, task configs and RLBench / PerAct2 low-dimensional records (the pickle reader; the seed
//! `tests/fixtures/peract2_low_dim_obs.pkl` is `tests/python/make_peract2_episodes.py OUT --episodes 1
//! --steps 2 --size 8 --protocol 4`, byte-reproducible) — with mutations of real inputs (bit flips, byte runs, truncations,
//! spliced and duplicated ranges, out-of-range integers): each must give `Ok` or a clean `Err`, never
//! a panic (in any thread) or an abort. Deterministic (ChaCha8, fixed seeds). Every case that ever
//! failed is kept in `tests/fixtures/fuzz/` and replayed first.
//!
//! `cargo test --test fuzz_inputs` runs a few thousand inputs per target (part of `make test`);
//! `make fuzz` sets `ROPA_FUZZ_ITERS` (default there: 1,000,000 per target) and reports the counts.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

static PANICS: AtomicUsize = AtomicUsize::new(0);

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn iterations(default: usize) -> usize {
    std::env::var("ROPA_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Count panics of any thread (decoding workers included) instead of printing them.
fn count_panics() {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            PANICS.fetch_add(1, Ordering::SeqCst);
            eprintln!("panic: {info}");
        }));
    });
}

/// One mutation of `seed`.
fn mutate(seed: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        if v.is_empty() {
            v.push(rng.random());
            continue;
        }
        let at = rng.random_range(0..v.len());
        match rng.random_range(0..7) {
            0 => v[at] ^= 1 << rng.random_range(0..8),
            1 => v[at] = rng.random(),
            2 => {
                // an out-of-range little-endian integer (a length, a size, an offset)
                let word: [u8; 4] = *[
                    [0xff, 0xff, 0xff, 0xff],
                    [0x00, 0x00, 0x00, 0x80],
                    [0xff, 0xff, 0xff, 0x7f],
                    [0x00, 0x00, 0x10, 0x00],
                ]
                .get(rng.random_range(0..4))
                .unwrap();
                let end = (at + 4).min(v.len());
                v[at..end].copy_from_slice(&word[..end - at]);
            }
            3 => v.truncate(at),
            4 => {
                let n = rng.random_range(1..64).min(v.len() - at);
                let run: Vec<u8> = v[at..at + n].to_vec();
                let to = rng.random_range(0..v.len());
                v.splice(to..to, run);
            }
            5 => {
                let n = rng.random_range(1..256).min(v.len() - at);
                v.drain(at..at + n);
            }
            _ => {
                let n = rng.random_range(1..16);
                for k in 0..n {
                    if let Some(b) = v.get_mut(at + k) {
                        *b = 0;
                    }
                }
            }
        }
    }
    v
}

fn regression_cases(prefix: &str) -> Vec<PathBuf> {
    let dir = root().join("tests/fixtures/fuzz");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ropa-fuzz-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run `target` on every regression case and on `n` mutations of `seed`; report and fail on a panic.
fn fuzz(name: &str, seed: &[u8], n: usize, mut target: impl FnMut(&[u8])) {
    count_panics();
    let before = PANICS.load(Ordering::SeqCst);
    for case in regression_cases(name) {
        target(&std::fs::read(&case).unwrap());
        assert_eq!(
            PANICS.load(Ordering::SeqCst),
            before,
            "regression case {} panics",
            case.display()
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0xF0_22 ^ name.len() as u64);
    for i in 0..n {
        let input = mutate(seed, &mut rng);
        let ok = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target(&input))).is_ok();
        if !ok || PANICS.load(Ordering::SeqCst) != before {
            let keep = scratch("crash").join(format!("{name}-{i}.bin"));
            std::fs::write(&keep, &input).unwrap();
            panic!(
                "{name}: input {i} panics (kept in {}; copy it to tests/fixtures/fuzz/)",
                keep.display()
            );
        }
    }
    eprintln!(
        "{name}: {n} mutated inputs (+ {} kept cases), no panic",
        regression_cases(name).len()
    );
}

#[test]
fn mcap_episodes() {
    let seed = std::fs::read(root().join("tests/fixtures/ros2_episode.mcap")).unwrap();
    let dir = scratch("mcap");
    let path = dir.join("episode.mcap");
    let config = ropa::episode::EpisodeConfig::default();
    fuzz("mcap", &seed, iterations(1500), |bytes| {
        std::fs::write(&path, bytes).unwrap();
        let _ = ropa::episode::inspect_file(&path);
        let _ = ropa::episode::read_episode(&path, &config);
        let _ = ropa::episode::read_metadata(&path, "episode");
    });
}

#[test]
fn urdf_models() {
    let seed = std::fs::read(root().join("assets/robots/ur5/ur5.urdf")).unwrap();
    fuzz("urdf", &seed, iterations(3000), |bytes| {
        if let Ok(text) = std::str::from_utf8(bytes) {
            let _ =
                ropa::robot::RobotModel::from_urdf_str(text, Path::new("fuzz.urdf"), None, "tcp");
        }
    });
}

#[test]
fn task_configs() {
    let text = std::fs::read_to_string(root().join("configs/demo.toml"))
        .unwrap()
        .replace("../assets", &root().join("assets").to_string_lossy());
    let dir = scratch("config");
    let path = dir.join("task.toml");
    fuzz("config", text.as_bytes(), iterations(1500), |bytes| {
        std::fs::write(&path, bytes).unwrap();
        let _ = ropa::task::Task::load(&path);
    });
}

#[test]
fn rlbench_records() {
    let seed = std::fs::read(root().join("tests/fixtures/peract2_low_dim_obs.pkl")).unwrap();
    let dir = scratch("rlbench");
    let path = dir.join("low_dim_obs.pkl");
    fuzz("pickle", &seed, iterations(3000), |bytes| {
        let _ = ropa::dataset::pickle::load(bytes, ropa::dataset::rlbench::CLASSES);
        std::fs::write(&path, bytes).unwrap();
        let _ = ropa::dataset::rlbench::read_record(&dir);
    });
}

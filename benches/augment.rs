//! End-to-end `ropa augment` on demo data with the shipped demo models (assets/models/): frames per
//! second and the time per stage, and the share of time the synthesis stage waits for the CPU stages
//! (reading, contact detection, perturbation + IK, skeleton rendering). One episode of 120 steps at
//! 128 x 128 (15 replaced states) per iteration. Needs the project venv (`make bench` sets ROPA_VENV).

// Bench crate: a failed unwrap is a failed bench.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use ropa::demo::{write_dataset, DemoOptions};
use ropa::pipeline::augment::{run, AugmentOptions, Summary};
use ropa::task::Task;

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("ropa-bench-augment-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let options = DemoOptions {
        episodes: 1,
        ..DemoOptions::default()
    };
    write_dataset(&dir.join("data"), &options).unwrap();
    let text = std::fs::read_to_string(root.join("configs/demo.toml"))
        .unwrap()
        .replace("../out/demo", &dir.join("data").to_string_lossy())
        .replace("../assets", &root.join("assets").to_string_lossy());
    let config = dir.join("task.toml");
    std::fs::write(&config, text).unwrap();
    let task = Task::load(&config).unwrap();
    let mut last: Option<Summary> = None;
    let mut n = 0;
    let mut group = c.benchmark_group("augment");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(60));
    group.bench_function("demo_episode_120_steps", |b| {
        b.iter(|| {
            n += 1;
            let out = dir.join(format!("out-{n}"));
            let (s, _) = run(
                &task,
                &AugmentOptions {
                    out: out.clone(),
                    resume: false,
                    progress: false,
                    shard: None,
                },
            )
            .unwrap();
            let _ = std::fs::remove_dir_all(&out);
            last = Some(s);
        })
    });
    group.finish();
    if let Some(s) = last {
        let synth: f64 = ["synth_rgb", "synth_depth"]
            .iter()
            .filter_map(|k| s.stages_s.get(*k))
            .sum();
        eprintln!(
            "augment: {} steps ({} replaced, {} frames synthesised) in {:.2} s wall: {:.1} steps/s, {:.2} replaced states/s",
            s.steps,
            s.replaced,
            s.frames_synthesised,
            s.wall_s,
            s.steps as f64 / s.wall_s,
            s.replaced as f64 / s.wall_s
        );
        for (k, v) in &s.stages_s {
            eprintln!("  {k:12} {v:8.3} s");
        }
        eprintln!(
            "  synthesis waited {:.3} s for the CPU stages: {:.1} % of the synthesis time",
            s.synth_wait_s,
            100.0 * s.synth_wait_s / synth.max(1e-9)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! Episode decode throughput vs raw zstd decompression of the same chunks, and peak memory.
//!
//! Generates (once) `target/bench-data/episode-<MB>.mcap`: four 640×480 RGB-D cameras (rgb8 +
//! 16UC1) at 30 Hz with realistic compressibility (smooth gradients + low-amplitude noise), written
//! by ropa's writer (zstd chunks). Size: `ROPA_BENCH_MB` (default 1024). Then measures
//! * `ropa_decode`: `EpisodeReader` over all steps on all cores (MB/s of file, steps/s);
//! * `raw_zstd`: positioned reads + zstd decompression of the same chunks on the same threads;
//! * peak RSS (VmHWM, reset through /proc/self/clear_refs) reading a small and the large file.
//! * the Python reader (`benches/mcap_python_baseline.py FILE`, mcap-ros2-support) on the same file
//!   in the same run, when `ROPA_VENV` names the project venv (`make bench` sets it).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{Read, Seek};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use ropa::episode::{
    ArmAction, ArmInfo, ArmState, Camera, CameraConfig, CameraFrame, DepthImage, EpisodeConfig,
    EpisodeMeta, EpisodeReader, RgbImage, Step, WriteOptions,
};

const W: u32 = 640;
const H: u32 = 480;

fn config() -> EpisodeConfig {
    EpisodeConfig {
        cameras: ["front", "top", "left_wrist", "right_wrist"]
            .iter()
            .map(|n| CameraConfig {
                name: (*n).into(),
                image: format!("/{n}/color/image_raw"),
                depth: format!("/{n}/aligned_depth_to_color/image_raw"),
                camera_info: format!("/{n}/color/camera_info"),
                optical_frame: format!("{n}_color_optical_frame"),
            })
            .collect(),
        ..Default::default()
    }
}

fn generate(path: &Path, megabytes: u64) {
    if path.exists() {
        return;
    }
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let config = config();
    let cameras = config
        .cameras
        .iter()
        .map(|c| Camera {
            name: c.name.clone(),
            width: W,
            height: H,
            fx: 600.0,
            fy: 600.0,
            cx: 320.0,
            cy: 240.0,
            distortion_model: "plumb_bob".into(),
            distortion: vec![0.0; 5],
            frame_id: c.optical_frame.clone(),
            world_from_camera: Isometry3::identity(),
            mount: None,
            near_m: Camera::DEFAULT_NEAR_M,
            far_m: Camera::DEFAULT_FAR_M,
        })
        .collect();
    let arm = |c: &EpisodeConfig, left: bool| ArmInfo {
        joints: if left {
            c.left_joints.clone()
        } else {
            c.right_joints.clone()
        },
        gripper_joint: if left {
            c.left_gripper_joint.clone()
        } else {
            c.right_gripper_joint.clone()
        },
    };
    let meta = EpisodeMeta {
        format_version: ropa::episode::EPISODE_FORMAT_VERSION,
        language_goal: Some("bench".into()),
        arms: [arm(&config, true), arm(&config, false)],
        cameras,
        provenance: Default::default(),
        source: None,
        tf_static: Default::default(),
    };
    let mut w = ropa::task::atomic::create_episode(
        path,
        &config,
        &meta,
        &WriteOptions::default(),
        &ropa::task::atomic::Policy::overwrite(),
    )
    .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let t0 = 1_700_000_000_000_000_000u64;
    let mut k = 0u64;
    let arm_state = |k: u64| ArmState {
        positions: (0..6).map(|i| (k as f64 * 0.01 + i as f64).sin()).collect(),
        velocities: vec![0.1; 6],
        efforts: vec![1.0; 6],
        gripper_position: 0.01,
        action: ArmAction {
            joint_positions: vec![0.2; 6],
            gripper: 0.0,
        },
    };
    let path_tmp = path.to_owned();
    loop {
        let cameras = (0..4u64)
            .map(|c| {
                let mut rgb = vec![0u8; (W * H * 3) as usize];
                for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
                    let (x, y) = ((i as u32 % W) as u64, (i as u32 / W) as u64);
                    let noise: u8 = rng.random_range(0..8);
                    px[0] = ((x / 3 + k + c * 40) as u8).wrapping_add(noise);
                    px[1] = ((y / 2 + k / 2) as u8).wrapping_add(noise);
                    px[2] = (((x + y) / 5 + c * 17) as u8).wrapping_add(noise);
                }
                let metres = (0..(W * H) as u64)
                    .map(|i| {
                        let (x, y) = (i % W as u64, i / W as u64);
                        let noise: f32 = rng.random_range(-0.003..0.003);
                        0.8 + x as f32 * 0.0005 + y as f32 * 0.001 + (k % 30) as f32 * 0.001 + noise
                    })
                    .collect();
                CameraFrame {
                    rgb: RgbImage::from_raw(W, H, rgb).unwrap(),
                    depth: DepthImage {
                        width: W,
                        height: H,
                        metres,
                    },
                }
            })
            .collect();
        let step = Step {
            time_ns: t0 + k * 33_333_333,
            left: arm_state(k),
            right: arm_state(k + 7),
            cameras,
        };
        w.write_step(&step).unwrap();
        k += 1;
        if k.is_multiple_of(30) {
            let written: u64 = std::fs::read_dir(path_tmp.parent().unwrap())
                .unwrap()
                .filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
                .map(|e| e.metadata().map(|m| m.len()).unwrap_or(0))
                .sum();
            if written >= megabytes << 20 {
                break;
            }
        }
    }
    let r = ropa::task::atomic::finish_episode(w).unwrap();
    eprintln!(
        "generated {} ({} steps, {} MB)",
        r.path.display(),
        r.steps,
        r.bytes >> 20
    );
}

fn chunk_ranges(path: &Path) -> Vec<(u64, u64, u64)> {
    let mut file = std::fs::File::open(path).unwrap();
    let len = file.metadata().unwrap().len();
    let mut reader = mcap::sans_io::SummaryReader::new_with_options(
        mcap::sans_io::SummaryReaderOptions::default().with_file_size(len),
    );
    while let Some(event) = reader.next_event() {
        match event.unwrap() {
            mcap::sans_io::SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n)).unwrap();
                reader.notify_read(read);
            }
            mcap::sans_io::SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).unwrap();
                reader.notify_seeked(pos);
            }
        }
    }
    let summary = reader.finish().unwrap();
    summary
        .chunk_indexes
        .iter()
        .map(|c| {
            (
                c.compressed_data_offset().unwrap(),
                c.compressed_size,
                c.uncompressed_size,
            )
        })
        .collect()
}

/// Read and decompress every chunk on `threads` threads (strided like the reader).
fn raw_zstd(path: &Path, ranges: &[(u64, u64, u64)], threads: usize) -> u64 {
    let file = std::fs::File::open(path).unwrap();
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|w| {
                let file = &file;
                s.spawn(move || {
                    let (mut raw, mut out) = (Vec::new(), Vec::new());
                    let mut total = 0u64;
                    for &(offset, len, size) in ranges.iter().skip(w).step_by(threads) {
                        raw.resize(len as usize, 0);
                        file.read_exact_at(&mut raw, offset).unwrap();
                        out.clear();
                        out.reserve(size as usize);
                        zstd::zstd_safe::decompress(&mut out, &raw).unwrap();
                        total += out.len() as u64;
                    }
                    total
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).sum()
    })
}

fn decode_all(path: &Path, threads: usize) -> usize {
    let reader = EpisodeReader::open(path, &config())
        .unwrap()
        .with_threads(threads);
    let mut n = 0;
    for step in reader.steps().unwrap() {
        let step = step.unwrap();
        n += step.cameras.len();
    }
    n / 4
}

/// Reset the peak-RSS counter (Linux: writing 5 to clear_refs).
fn reset_hwm() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

fn read_hwm() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// CPU seconds (user + system) this process has used so far, all threads (from /proc/self/stat, in
/// clock ticks of 10 ms).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // fields after the parenthesised command name; utime and stime are fields 14 and 15
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<f64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    f.iter().sum::<f64>() / 100.0
}

/// The Python reader (`benches/mcap_python_baseline.py`, mcap-ros2-support) on the same file in the
/// same run, when the project venv is known (`ROPA_VENV`, as `make bench` sets it).
fn python_baseline(file: &Path, ropa_mb_s: f64) {
    let Some(venv) = std::env::var_os("ROPA_VENV") else {
        eprintln!("  python baseline skipped: ROPA_VENV is not set (run `make bench`)");
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/mcap_python_baseline.py");
    let out = std::process::Command::new(Path::new(&venv).join("bin/python"))
        .arg(script)
        .arg(file)
        .output()
        .unwrap();
    let line = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python baseline failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let python_mb_s: f64 = line
        .split_whitespace()
        .find_map(|w| w.parse().ok())
        .unwrap();
    eprintln!(
        "  {}  ropa / python = {:.1}x",
        line.trim(),
        ropa_mb_s / python_mb_s
    );
}

fn bench(c: &mut Criterion) {
    let mb: u64 = std::env::var("ROPA_BENCH_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1024);
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    let big = dir.join(format!("episode-{mb}.mcap"));
    let small = dir.join("episode-64.mcap");
    generate(&small, 64);
    generate(&big, mb);
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2);
    let len = std::fs::metadata(&big).unwrap().len();
    let ranges = chunk_ranges(&big);

    // peak memory: small then large file, HWM reset before each
    reset_hwm();
    let t = Instant::now();
    let steps_small = decode_all(&small, threads);
    let hwm_small = read_hwm();
    let small_s = t.elapsed().as_secs_f64();
    reset_hwm();
    let (t, cpu) = (Instant::now(), cpu_seconds());
    let steps = decode_all(&big, threads);
    let dt = t.elapsed().as_secs_f64();
    let decode_cpu = cpu_seconds() - cpu;
    let hwm_big = read_hwm();
    reset_hwm();
    let (t, cpu) = (Instant::now(), cpu_seconds());
    let raw = raw_zstd(&big, &ranges, threads);
    let zt = t.elapsed().as_secs_f64();
    let raw_cpu = cpu_seconds() - cpu;
    let t = Instant::now();
    raw_zstd(&big, &ranges, 1);
    let zt1 = t.elapsed().as_secs_f64();
    eprintln!(
        "episode bench: {} MB file, {steps} steps, {threads} threads\n  ropa decode  {:.0} MB/s of file, {:.1} steps/s ({dt:.2} s, {decode_cpu:.2} CPU s)\n  raw zstd     {:.0} MB/s of file on {threads} threads ({:.0} MB/s decompressed; {zt:.2} s, {raw_cpu:.2} CPU s), {:.0} MB/s on 1 thread\n  ratio ropa / raw zstd = {:.2}\n  peak RSS (VmHWM): {} MB reading {} MB ({steps_small} steps, {small_s:.2} s), {} MB reading {} MB",
        len >> 20,
        len as f64 / 1e6 / dt,
        steps as f64 / dt,
        len as f64 / 1e6 / zt,
        raw as f64 / 1e6 / zt,
        len as f64 / 1e6 / zt1,
        zt / dt,
        hwm_small >> 10,
        std::fs::metadata(&small).unwrap().len() >> 20,
        hwm_big >> 10,
        len >> 20,
    );

    python_baseline(&big, len as f64 / 1e6 / dt);

    let mut g = c.benchmark_group("episode");
    g.sample_size(10);
    g.throughput(Throughput::Bytes(len));
    g.bench_function("ropa_decode", |b| b.iter(|| decode_all(&big, threads)));
    g.bench_function("raw_zstd", |b| b.iter(|| raw_zstd(&big, &ranges, threads)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

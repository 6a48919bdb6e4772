//! Skeleton render throughput including readback (frames per second = elements/s in criterion's
//! report): a two-arm UR5 skeleton (2 × (6 joint spheres + gripper sphere + 6 links + 3 boxes) ≈ 30
//! primitives) at one camera 128×128 and 512×512, and four cameras tiled 2×(256×256). Frames are
//! rendered in batches of 8 with up to three in flight.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // bench code

#[path = "../tests/common/mod.rs"]
mod common;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ropa::render::{RenderContext, SkeletonFrame, SkeletonOptions, SkeletonView, TileOrder};

const BATCH: usize = 8;

fn bench_render(c: &mut Criterion) {
    let mut ctx = RenderContext::new().expect("render context");
    eprintln!(
        "adapter: {} ({:?}, {:?})",
        ctx.adapter_info().name,
        ctx.adapter_info().backend,
        ctx.adapter_info().device_type
    );
    let options = SkeletonOptions::default();
    let poses: Vec<_> = (0..BATCH).map(common::bimanual).collect();
    let mut group = c.benchmark_group("skeleton");
    group.throughput(Throughput::Elements(BATCH as u64));
    group.sample_size(20);
    for size in [128u32, 512] {
        let cam = common::front_camera(size, size);
        let frames: Vec<_> = poses
            .iter()
            .map(|arms| SkeletonFrame {
                view: SkeletonView::Single(&cam),
                arms,
            })
            .collect();
        group.bench_function(format!("single_{size}x{size}"), |b| {
            b.iter(|| ctx.render_skeleton_batch(&frames, &options).unwrap())
        });
    }
    let cams = common::four_cameras(256, 256);
    let frames: Vec<_> = poses
        .iter()
        .map(|arms| SkeletonFrame {
            view: SkeletonView::Tiled(&cams, TileOrder::default()),
            arms,
        })
        .collect();
    group.bench_function("tiled_4x256x256", |b| {
        b.iter(|| ctx.render_skeleton_batch(&frames, &options).unwrap())
    });
    // one frame at a time (no frames in flight), for comparison
    let cam = common::front_camera(128, 128);
    group.throughput(Throughput::Elements(1));
    group.bench_function("single_128x128_one_in_flight", |b| {
        b.iter(|| ctx.render_skeleton(&cam, &poses[0], &options).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);

//! Writes preview PNGs to /tmp/render-preview/ when ROPA_RENDER_PREVIEW=1 (for looking at by eye).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: failing loudly is the point
mod common;

use ropa::render::{RenderContext, SkeletonOptions, SkeletonStyle, TileOrder};

#[test]
fn write_previews() {
    if std::env::var("ROPA_RENDER_PREVIEW").ok().as_deref() != Some("1") {
        return;
    }
    let dir = std::path::Path::new("/tmp/render-preview");
    std::fs::create_dir_all(dir).unwrap();
    let mut ctx = RenderContext::new().unwrap();
    eprintln!("adapter: {:?}", ctx.adapter_info());
    for pose in 0..3 {
        let arms = common::bimanual(pose);
        for style in [
            SkeletonStyle::Ropa,
            SkeletonStyle::OpenPose,
            SkeletonStyle::White,
        ] {
            let options = SkeletonOptions {
                style,
                ..Default::default()
            };
            let img = ctx
                .render_skeleton(&common::front_camera(512, 512), &arms, &options)
                .unwrap();
            img.save(dir.join(format!("pose{pose}_{style}_512.png")))
                .unwrap();
        }
        let img = ctx
            .render_skeleton(
                &common::front_camera(128, 128),
                &arms,
                &SkeletonOptions::default(),
            )
            .unwrap();
        img.save(dir.join(format!("pose{pose}_ropa_128.png")))
            .unwrap();
        let tiled = ctx
            .render_skeleton_tiled(
                &common::four_cameras(256, 256),
                &arms,
                &SkeletonOptions::default(),
                TileOrder::default(),
            )
            .unwrap();
        tiled
            .save(dir.join(format!("pose{pose}_tiled.png")))
            .unwrap();
    }
}

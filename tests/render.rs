//! Renderer tests, headless on whatever adapter wgpu picks (lavapipe in CI). Each test creates its own
//! context (one device per test); every GPU wait is bounded by the context's timeout.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: failing loudly is the point
mod common;

use std::time::Duration;

use image::{RgbImage, RgbaImage};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ropa::render::{
    tile_2x2, untile_2x2, ArmSide, Camera, Light, Primitive, RenderContext, Scene, Shape,
    SkeletonOptions, SkeletonPart, SkeletonStyle, TileOrder,
};

fn ctx() -> RenderContext {
    RenderContext::new()
        .expect("renderer context")
        .with_timeout(Duration::from_secs(60))
}

// ---------------------------------------------------------------- shaders

#[test]
fn every_wgsl_file_parses_and_validates_with_naga() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/render/shaders");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "wgsl"))
        .collect();
    files.sort();
    assert!(files.len() >= 2, "shaders missing in {}", dir.display());
    for path in &files {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let source = std::fs::read_to_string(path).unwrap();
        let module = naga::front::wgsl::parse_str(&source)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&source)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&source)));
        // the embedded copy is the file on disk
        assert!(
            ropa::render::SHADERS
                .iter()
                .any(|(n, s)| *n == name && *s == source),
            "{name} is not embedded in render::SHADERS"
        );
    }
}

// ---------------------------------------------------------------- alignment

/// Centre of the ellipse that a sphere (centre `c` in camera frame, radius `r`) projects to: the
/// pinhole projection of the centre scaled by z²/(z² − r²) in normalised image coordinates
/// (solve ∇[(c·p)² − (|c|² − r²)|p|²] = 0 for p = (x, y, 1)).
fn sphere_image_centre(cam: &Camera, c: &Vector3<f64>, r: f64) -> (f64, f64) {
    let k = c.z * c.z / (c.z * c.z - r * r);
    (
        cam.fx * k * c.x / c.z + cam.cx,
        cam.fy * k * c.y / c.z + cam.cy,
    )
}

fn coverage_centroid(img: &RgbaImage) -> (f64, f64, f64) {
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    for (x, y, p) in img.enumerate_pixels() {
        let a = f64::from(p[3]) / 255.0;
        sw += a;
        su += a * f64::from(x);
        sv += a * f64::from(y);
    }
    (su / sw, sv / sw, sw)
}

fn random_camera(rng: &mut ChaCha8Rng, size: u32) -> Camera {
    let s = f64::from(size);
    let f = rng.random_range(0.8..1.6) * s;
    let k = [
        f * rng.random_range(0.95..1.05),
        f * rng.random_range(0.95..1.05),
        0.5 * s + rng.random_range(-0.06..0.06) * s,
        0.5 * s + rng.random_range(-0.06..0.06) * s,
    ];
    let eye = Point3::new(
        rng.random_range(-2.0..2.0),
        rng.random_range(-2.0..2.0),
        rng.random_range(0.2..2.0),
    );
    let target = Point3::new(
        rng.random_range(-0.3..0.3),
        rng.random_range(-0.3..0.3),
        rng.random_range(0.0..0.5),
    );
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-3.0..3.0));
    let world_from_camera = common::look_at(eye, target, Vector3::z()) * roll;
    Camera::pinhole(size, size, k, world_from_camera)
}

/// Renders single white spheres at random cameras and poses; the coverage centroid must land on the
/// projected sphere centre. Returns the worst error in pixels (vs the exact ellipse centre) and the
/// worst distance between the ellipse centre and the plain pinhole projection of the centre.
fn alignment_errors(size: u32, trials: usize, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ctx = ctx();
    let (mut worst, mut worst_pinhole_bias) = (0.0f64, 0.0f64);
    let mut done = 0;
    while done < trials {
        let cam = random_camera(&mut rng, size);
        let s = f64::from(size);
        // a point inside the central 70 % of the image, 0.5..2.5 m deep
        let (u, v) = (
            rng.random_range(0.15..0.85) * s,
            rng.random_range(0.15..0.85) * s,
        );
        let z = rng.random_range(0.5..2.5);
        let c_cam = Vector3::new((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z);
        let radius = rng.random_range(0.02..0.06) * z;
        let centre_world = cam.world_from_camera * Point3::from(c_cam);
        let (eu, ev) = sphere_image_centre(&cam, &c_cam, radius);
        let (pu, pv, _) = cam.project(&centre_world).unwrap();
        // keep the whole sphere inside the image
        let r_px = cam.fx * radius / (z - radius);
        if eu - 1.5 * r_px < 0.0
            || ev - 1.5 * r_px < 0.0
            || eu + 1.5 * r_px > s
            || ev + 1.5 * r_px > s
        {
            continue;
        }
        let rotation = UnitQuaternion::from_euler_angles(
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
            rng.random_range(-3.0..3.0),
        );
        let part = SkeletonPart {
            primitive: Primitive {
                shape: Shape::Sphere { radius_m: radius },
                world_from_shape: Isometry3::from_parts(
                    Translation3::from(centre_world.coords),
                    rotation,
                ),
                colour: [255, 255, 255],
            },
            textured: false,
        };
        let img = ctx.render_parts(&cam, &[part], [0, 0, 0]).unwrap();
        assert_eq!(img.dimensions(), (size, size));
        let (cu, cv, area) = coverage_centroid(&img);
        assert!(area > 3.0, "sphere vanished (area {area})");
        let err = ((cu - eu).powi(2) + (cv - ev).powi(2)).sqrt();
        worst = worst.max(err);
        worst_pinhole_bias = worst_pinhole_bias.max(((pu - eu).powi(2) + (pv - ev).powi(2)).sqrt());
        done += 1;
    }
    (worst, worst_pinhole_bias)
}

#[test]
fn sphere_centroids_align_with_the_pinhole_projection_at_512() {
    let (worst, bias) = alignment_errors(512, 24, 7);
    eprintln!("512x512: worst centroid error {worst:.4} px (ellipse vs pinhole centre up to {bias:.3} px)");
    assert!(worst < 0.5, "worst centroid error {worst} px");
}

#[test]
fn sphere_centroids_align_with_the_pinhole_projection_at_128() {
    let (worst, bias) = alignment_errors(128, 24, 11);
    eprintln!("128x128: worst centroid error {worst:.4} px (ellipse vs pinhole centre up to {bias:.3} px)");
    assert!(worst < 1.0, "worst centroid error {worst} px");
}

/// Off-by-half-pixel or flipped axes would show here: a tiny sphere on the optical axis lights the
/// principal-point pixel, and one to the right/below lands right/below.
#[test]
fn pixel_centre_convention_and_axis_directions() {
    let mut ctx = ctx();
    let cam = Camera::pinhole(64, 48, [100.0, 100.0, 20.0, 30.0], Isometry3::identity());
    let sphere = |x: f64, y: f64| SkeletonPart {
        primitive: Primitive {
            shape: Shape::Sphere { radius_m: 0.01 },
            world_from_shape: Isometry3::translation(x, y, 1.0),
            colour: [255, 255, 255],
        },
        textured: false,
    };
    for (x, y, u, v) in [(0.0, 0.0, 20, 30), (0.1, 0.0, 30, 30), (0.0, 0.1, 20, 40)] {
        let img = ctx.render_parts(&cam, &[sphere(x, y)], [0, 0, 0]).unwrap();
        let (cu, cv, _) = coverage_centroid(&img);
        assert!(
            (cu - f64::from(u)).abs() < 0.25 && (cv - f64::from(v)).abs() < 0.25,
            "({cu}, {cv}) vs ({u}, {v})"
        );
        assert!(img.get_pixel(u, v)[3] > 128);
    }
}

// ---------------------------------------------------------------- stripes, styles, golden images

fn stripe_transitions(values: impl Iterator<Item = u8>) -> usize {
    let on: Vec<bool> = values.map(|v| v > 128).collect();
    on.windows(2).filter(|w| w[0] != w[1]).count()
}

/// The stripe texture follows the joint frame: looking down the joint axis, stripes cross the
/// image's rows; after a 90° turn about the axis they cross its columns.
#[test]
fn stripes_turn_with_rotation_about_the_joint_axis() {
    let mut ctx = ctx();
    let cam = Camera::pinhole(
        256,
        256,
        [300.0, 300.0, 127.5, 127.5],
        Isometry3::identity(),
    );
    for (angle, along_rows) in [(0.0, true), (std::f64::consts::FRAC_PI_2, false)] {
        let part = SkeletonPart {
            primitive: Primitive {
                shape: Shape::Sphere { radius_m: 0.3 },
                world_from_shape: Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, 1.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle),
                ),
                colour: [255, 0, 0],
            },
            textured: true,
        };
        let img = ctx.render_parts(&cam, &[part], [0, 0, 0]).unwrap();
        let row = stripe_transitions((40..216).map(|x| img.get_pixel(x, 127)[0]));
        let col = stripe_transitions((40..216).map(|y| img.get_pixel(127, y)[0]));
        let (crossing, along) = if along_rows { (row, col) } else { (col, row) };
        assert!(
            crossing >= 6,
            "angle {angle}: {crossing} transitions across stripes"
        );
        assert!(
            along <= 2,
            "angle {angle}: {along} transitions along stripes"
        );
    }
}

fn golden_path(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

/// Golden comparison. Tolerance: mean absolute difference ≤ 1.0 level per channel and at most 1 % of
/// channel values differing by more than 24 levels (edge pixels may resolve differently on other
/// rasterisers). `ROPA_UPDATE_GOLDEN=1` rewrites the files instead.
fn check_golden(name: &str, img: &RgbImage) {
    let path = golden_path(name);
    if std::env::var("ROPA_UPDATE_GOLDEN").ok().as_deref() == Some("1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        img.save(&path).unwrap();
        return;
    }
    let golden = image::open(&path)
        .unwrap_or_else(|e| {
            panic!(
                "{}: {e} (run with ROPA_UPDATE_GOLDEN=1 to create)",
                path.display()
            )
        })
        .to_rgb8();
    assert_eq!(golden.dimensions(), img.dimensions(), "{name}: size");
    let diffs: Vec<u8> = golden
        .as_raw()
        .iter()
        .zip(img.as_raw())
        .map(|(a, b)| a.abs_diff(*b))
        .collect();
    let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len() as f64;
    let big = diffs.iter().filter(|&&d| d > 24).count() as f64 / diffs.len() as f64;
    eprintln!(
        "{name}: mean abs diff {mean:.4}, share > 24 levels {:.4} %",
        100.0 * big
    );
    assert!(
        mean <= 1.0 && big <= 0.01,
        "{name}: mean {mean}, share > 24: {big}"
    );
}

fn has_colour(img: &RgbImage, c: [u8; 3], tol: u8) -> bool {
    img.pixels()
        .any(|p| (0..3).all(|i| p[i].abs_diff(c[i]) <= tol))
}

#[test]
fn golden_skeletons_in_all_three_styles() {
    let mut ctx = ctx();
    // 160 px wide: rows of 640 bytes exercise the 256-byte padding too
    let cam = common::front_camera(160, 120);
    for pose in 0..2 {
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
            let img = ctx.render_skeleton(&cam, &arms, &options).unwrap();
            assert_eq!(img.dimensions(), (160, 120));
            check_golden(&format!("pose{pose}_{style}.png"), &img);
            match style {
                SkeletonStyle::White => assert!(img.pixels().all(|p| p[0] == p[1] && p[1] == p[2])),
                SkeletonStyle::Ropa => {
                    let palette = &options.palette;
                    for c in palette.links {
                        assert!(has_colour(&img, c, 6), "ropa image lacks link colour {c:?}");
                    }
                    let joints = palette
                        .joints
                        .iter()
                        .filter(|&&c| has_colour(&img, c, 6))
                        .count();
                    assert!(joints >= 4, "only {joints} joint colours visible");
                }
                SkeletonStyle::OpenPose => {
                    let limbs = ropa::render::skeleton::OPENPOSE_LIMB_COLOURS
                        .iter()
                        .filter(|&&c| has_colour(&img, c, 6))
                        .count();
                    assert!(limbs >= 8, "only {limbs} OpenPose limb colours visible");
                }
            }
        }
    }
}

#[test]
fn gripper_sphere_colour_follows_open_and_closed() {
    let mut ctx = ctx();
    let cam = common::front_camera(256, 256);
    let options = SkeletonOptions::default();
    let mut arms = common::bimanual(0);
    arms.truncate(1);
    arms[0].gripper_closed = false;
    let open = ctx.render_skeleton(&cam, &arms, &options).unwrap();
    arms[0].gripper_closed = true;
    let closed = ctx.render_skeleton(&cam, &arms, &options).unwrap();
    assert!(has_colour(&open, options.palette.gripper_open, 4));
    assert!(!has_colour(&closed, options.palette.gripper_open, 4));
    assert!(has_colour(&closed, options.palette.gripper_closed, 4));
}

#[test]
fn background_colour_is_configurable() {
    let mut ctx = ctx();
    let options = SkeletonOptions {
        background: [10, 20, 30],
        ..Default::default()
    };
    let img = ctx
        .render_skeleton(
            &common::front_camera(96, 64),
            &common::bimanual(0),
            &options,
        )
        .unwrap();
    assert_eq!(img.get_pixel(0, 0).0, [10, 20, 30]);
    assert_eq!(img.get_pixel(95, 63).0, [10, 20, 30]);
}

// ---------------------------------------------------------------- readback, tiling, overlay

/// Widths that are not multiples of 64 pixels (256 bytes): the common columns of two renders with
/// the same intrinsics must agree, and the image must have exactly the camera's size.
#[test]
fn readback_padding_with_widths_not_multiple_of_64() {
    let mut ctx = ctx();
    let arms = common::bimanual(1);
    let base = common::front_camera(128, 96);
    let wide = ctx
        .render_skeleton(&base, &arms, &SkeletonOptions::default())
        .unwrap();
    assert!(wide.pixels().any(|p| p.0 != [0, 0, 0]));
    for w in [100u32, 37, 65] {
        let cam = Camera {
            width: w,
            ..base.clone()
        };
        let img = ctx
            .render_skeleton(&cam, &arms, &SkeletonOptions::default())
            .unwrap();
        assert_eq!(img.dimensions(), (w, 96));
        let mut worst = 0u8;
        for y in 0..96 {
            for x in 0..w {
                for c in 0..3 {
                    worst = worst.max(img.get_pixel(x, y)[c].abs_diff(wide.get_pixel(x, y)[c]));
                }
            }
        }
        assert!(
            worst <= 8,
            "width {w}: differs from the 128-wide render by {worst} levels"
        );
    }
}

#[test]
fn tile_untile_round_trip_is_exact() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let views: Vec<RgbImage> = (0..4)
        .map(|_| {
            RgbImage::from_fn(37, 21, |_, _| {
                image::Rgb([rng.random(), rng.random(), rng.random()])
            })
        })
        .collect();
    for order in [TileOrder::default(), TileOrder([2, 0, 3, 1])] {
        let tiled = tile_2x2(&views, order).unwrap();
        assert_eq!(tiled.dimensions(), (74, 42));
        assert_eq!(untile_2x2(&tiled, order).unwrap(), views);
        // quadrant 1 (top-right) shows view order.0[1]
        assert_eq!(tiled.get_pixel(37, 0), views[order.0[1]].get_pixel(0, 0));
    }
    assert!(tile_2x2(&views[..3], TileOrder::default()).is_err());
    assert!(untile_2x2(&RgbImage::new(5, 4), TileOrder::default()).is_err());
}

/// The one-pass tiled render equals the CPU tiling of four separate renders.
#[test]
fn gpu_tiled_render_matches_cpu_tiling() {
    let mut ctx = ctx();
    let cams = common::four_cameras(96, 80);
    let arms = common::bimanual(2);
    let options = SkeletonOptions::default();
    let order = TileOrder([3, 1, 0, 2]);
    let tiled = ctx
        .render_skeleton_tiled(&cams, &arms, &options, order)
        .unwrap();
    let views: Vec<RgbImage> = cams
        .iter()
        .map(|c| ctx.render_skeleton(c, &arms, &options).unwrap())
        .collect();
    let cpu = tile_2x2(&views, order).unwrap();
    // The viewport offset changes float rounding in the rasteriser, which may flip single MSAA samples
    // on edges (64 levels of 255); tolerance: ≤ 0.5 % of channel values differ by more than 2 levels,
    // none by more than one sample's worth (≤ 72 levels).
    let diffs: Vec<u8> = tiled
        .as_raw()
        .iter()
        .zip(cpu.as_raw())
        .map(|(a, b)| a.abs_diff(*b))
        .collect();
    let worst = diffs.iter().copied().max().unwrap_or(0);
    let share = diffs.iter().filter(|&&d| d > 2).count() as f64 / diffs.len() as f64;
    eprintln!(
        "gpu vs cpu tiling: worst difference {worst} levels, {:.3} % of values differ by > 2",
        100.0 * share
    );
    assert!(
        worst <= 72 && share <= 0.005,
        "worst {worst}, share {share}"
    );
    let back = untile_2x2(&tiled, order).unwrap();
    assert_eq!(back.len(), 4);
}

#[test]
fn batch_render_matches_single_renders() {
    let mut ctx = ctx();
    let cam = common::front_camera(100, 60);
    let poses: Vec<_> = (0..5).map(common::bimanual).collect();
    let frames: Vec<_> = poses
        .iter()
        .map(|arms| ropa::render::SkeletonFrame {
            view: ropa::render::SkeletonView::Single(&cam),
            arms,
        })
        .collect();
    let batch = ctx
        .render_skeleton_batch(&frames, &SkeletonOptions::default())
        .unwrap();
    for (arms, img) in poses.iter().zip(&batch) {
        assert_eq!(
            &ctx.render_skeleton(&cam, arms, &SkeletonOptions::default())
                .unwrap(),
            img
        );
    }
}

#[test]
fn overlay_blends_only_where_the_skeleton_is() {
    let mut ctx = ctx();
    let cam = common::front_camera(128, 96);
    let arms = common::bimanual(0);
    let source = RgbImage::from_pixel(128, 96, image::Rgb([40, 80, 120]));
    let options = SkeletonOptions::default();
    let out = ctx
        .render_skeleton_overlay(&cam, &arms, &options, &source, 0.7)
        .unwrap();
    let mask = ctx.render_skeleton_rgba(&cam, &arms, &options).unwrap();
    let mut covered = 0;
    for (x, y, p) in mask.enumerate_pixels() {
        if p[3] == 0 {
            assert_eq!(out.get_pixel(x, y).0, [40, 80, 120]);
        } else if p[3] == 255 {
            covered += 1;
            assert_ne!(
                out.get_pixel(x, y).0,
                [40, 80, 120].map(|v: u8| v).map(|v| v),
                "covered pixel unchanged at {x},{y}"
            );
        }
    }
    assert!(covered > 50);
    assert!(ctx
        .render_skeleton_overlay(&cam, &arms, &options, &RgbImage::new(3, 3), 0.5)
        .is_err());
}

// ---------------------------------------------------------------- shaded mode and depth

fn ray(cam: &Camera, u: f64, v: f64) -> Vector3<f64> {
    Vector3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0)
}

#[test]
fn shaded_depth_of_a_plane_is_exact_to_a_millimetre() {
    let mut ctx = ctx();
    let cam = Camera {
        near_m: 0.05,
        far_m: 8.0,
        ..Camera::pinhole(
            200,
            150,
            [180.0, 180.0, 99.5, 74.5],
            common::look_at(
                Point3::new(1.5, 0.4, 1.2),
                Point3::new(0.0, 0.0, 0.0),
                Vector3::z(),
            ),
        )
    };
    let (lights, ambient) = Scene::default_lights();
    let scene = Scene {
        primitives: vec![Primitive {
            shape: Shape::Plane {
                size_m: [30.0, 30.0],
            },
            world_from_shape: Isometry3::identity(),
            colour: [200, 180, 150],
        }],
        lights,
        ambient,
        background: [0, 0, 0],
    };
    let frame = ctx.render_scene(&cam, &scene).unwrap();
    assert_eq!(frame.depth.dimensions(), (200, 150));
    let camera_from_world = cam.world_from_camera.inverse();
    let n_cam = camera_from_world.rotation * Vector3::z();
    let p_cam = camera_from_world * Point3::origin();
    let (mut worst, mut hits, mut misses) = (0.0f64, 0, 0);
    for v in 0..150 {
        for u in 0..200 {
            let d = ray(&cam, f64::from(u), f64::from(v));
            let denom = n_cam.dot(&d);
            let t = n_cam.dot(&p_cam.coords) / denom; // camera z of the hit (d.z = 1)
            let rendered = f64::from(frame.depth.get_pixel(u, v)[0]);
            if denom.abs() > 1e-9 && t > cam.near_m && t < cam.far_m {
                hits += 1;
                worst = worst.max((rendered - t).abs());
            } else {
                misses += 1;
                assert_eq!(
                    rendered, 0.0,
                    "background pixel ({u},{v}) has depth {rendered}"
                );
            }
        }
    }
    eprintln!(
        "plane depth: worst error {:.4} mm over {hits} pixels ({misses} background)",
        worst * 1e3
    );
    assert!(hits > 10_000);
    assert!(worst < 1e-3, "worst plane depth error {worst} m");
    // lit, and the background stays black
    assert!(frame.rgb.pixels().any(|p| p[0] > 100));
}

#[test]
fn shaded_depth_of_a_sphere_is_exact_to_a_millimetre() {
    let mut ctx = ctx();
    let cam = Camera::pinhole(
        256,
        192,
        [260.0, 260.0, 131.0, 90.0],
        common::look_at(
            Point3::new(0.8, -0.6, 0.7),
            Point3::new(0.0, 0.0, 0.1),
            Vector3::z(),
        ),
    );
    let centre = Point3::new(0.05, 0.02, 0.12);
    let radius = 0.1;
    let scene = Scene {
        primitives: vec![Primitive {
            shape: Shape::Sphere { radius_m: radius },
            world_from_shape: Isometry3::from_parts(
                Translation3::from(centre.coords),
                UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
            ),
            colour: [90, 160, 255],
        }],
        lights: vec![Light::Point {
            position_in_world: Vector3::new(1.0, -1.0, 2.0),
            intensity: [0.8; 3],
        }],
        ambient: [0.1; 3],
        background: [0, 0, 0],
    };
    let frame = ctx.render_scene(&cam, &scene).unwrap();
    let c = cam.world_from_camera.inverse() * centre;
    let (mut worst, mut compared) = (0.0f64, 0);
    for v in 0..192 {
        for u in 0..256 {
            let d = ray(&cam, f64::from(u), f64::from(v));
            // |t d − c|² = r²
            let (a, b, cc) = (
                d.dot(&d),
                -2.0 * d.dot(&c.coords),
                c.coords.dot(&c.coords) - radius * radius,
            );
            let disc = b * b - 4.0 * a * cc;
            let rendered = f64::from(frame.depth.get_pixel(u, v)[0]);
            if disc < 0.0 {
                continue;
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let hit = d * t;
            let normal = (hit - c.coords) / radius;
            // skip grazing pixels at the silhouette (tessellation, not depth, decides there)
            if normal.dot(&(-d.normalize())) < 0.3 {
                continue;
            }
            assert!(rendered > 0.0, "pixel ({u},{v}) on the sphere has no depth");
            worst = worst.max((rendered - t).abs());
            compared += 1;
        }
    }
    eprintln!(
        "sphere depth: worst error {:.4} mm over {compared} pixels",
        worst * 1e3
    );
    assert!(compared > 1_000);
    assert!(worst < 1e-3, "worst sphere depth error {worst} m");
}

#[test]
fn shaded_scene_with_table_tray_and_robot_renders() {
    let mut ctx = ctx();
    let cam = common::front_camera(160, 120);
    let (lights, ambient) = Scene::default_lights();
    let mut primitives = vec![
        Primitive {
            shape: Shape::Box {
                size_m: Vector3::new(1.2, 1.6, 0.04),
            },
            world_from_shape: Isometry3::translation(0.6, 0.0, -0.02),
            colour: [150, 110, 70],
        },
        Primitive {
            shape: Shape::Tray {
                size_m: Vector3::new(0.3, 0.2, 0.05),
                wall_m: 0.01,
            },
            world_from_shape: Isometry3::translation(0.6, 0.0, 0.025),
            colour: [60, 160, 60],
        },
    ];
    primitives.extend(
        ropa::render::skeleton_primitives(&common::bimanual(0), &SkeletonOptions::default())
            .unwrap(),
    );
    let scene = Scene {
        primitives,
        lights,
        ambient,
        background: [30, 30, 30],
    };
    let frame = ctx.render_scene(&cam, &scene).unwrap();
    assert_eq!(frame.rgb.dimensions(), (160, 120));
    assert!(frame.depth.pixels().any(|p| p[0] > 0.0));
    assert!(frame
        .depth
        .pixels()
        .all(|p| p[0] == 0.0 || (p[0] > 0.0 && p[0] < 20.0)));
    let bad = Scene {
        lights: vec![scene.lights[0].clone(); 5],
        ..scene
    };
    assert!(ctx.render_scene(&cam, &bad).is_err());
}

// ---------------------------------------------------------------- input errors

#[test]
fn invalid_cameras_are_rejected_with_the_field_named() {
    let mut ctx = ctx();
    let arms = common::bimanual(0);
    let mut cam = common::front_camera(64, 64);
    cam.width = 0;
    let err = ctx
        .render_skeleton(&cam, &arms, &SkeletonOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("0x64"), "{err}");
    let mut cam = common::front_camera(64, 64);
    cam.near_m = -1.0;
    let err = ctx
        .render_skeleton(&cam, &arms, &SkeletonOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("near_m"), "{err}");
}

/// A camera mounted on an arm's TCP (a wrist camera) renders from where that TCP is: exactly the image
/// of a fixed camera put at `world_from_tcp · tcp_from_camera`, for each arm pose; and the mount moves
/// it with the arm (another pose, another image).
#[test]
fn a_mounted_camera_renders_from_its_arms_tcp() {
    let mut ctx = ctx();
    let options = SkeletonOptions::default();
    // 30 cm behind the left TCP along its approach axis, looking along it
    let tcp_from_camera = Isometry3::from_parts(
        nalgebra::Translation3::new(0.0, 0.0, -0.3),
        nalgebra::UnitQuaternion::identity(),
    );
    let mut mounted = common::front_camera(96, 72);
    mounted.mount = Some(ropa::camera::Mount {
        arm: "left".into(),
        tcp_from_camera,
    });
    let mut images = Vec::new();
    for pose in [0, 1] {
        let arms = common::bimanual(pose);
        let left = arms.iter().find(|a| a.side == ArmSide::Left).unwrap();
        let mut fixed = common::front_camera(96, 72);
        fixed.world_from_camera = left.tcp * tcp_from_camera;
        let a = ctx.render_skeleton(&mounted, &arms, &options).unwrap();
        let b = ctx.render_skeleton(&fixed, &arms, &options).unwrap();
        assert_eq!(
            a, b,
            "pose {pose}: the mounted camera is the fixed one at the TCP's pose"
        );
        let placed = ropa::render::place(&mounted, &arms).unwrap();
        assert!(
            (placed.world_from_camera.translation.vector
                - fixed.world_from_camera.translation.vector)
                .norm()
                < 1e-12
        );
        images.push(a);
    }
    assert_ne!(images[0], images[1], "the camera moved with the arm");
    // a camera mounted on an arm the frame does not hold is an error naming it
    let one_arm: Vec<_> = common::bimanual(0)
        .into_iter()
        .filter(|a| a.side == ArmSide::Right)
        .collect();
    let err = ctx
        .render_skeleton(&mounted, &one_arm, &options)
        .unwrap_err()
        .to_string();
    assert!(err.contains("left arm"), "{err}");
}

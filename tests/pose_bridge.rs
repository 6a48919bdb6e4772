//! The rig → skeleton bridge (`ropa::pose`): joint frames equal FK of the child links (and the
//! independent closed-form UR5 chain of tests/common), z is the joint axis, coincident joints merge,
//! the gripper opening and closed flag follow the gripper joint, and the rendered spheres of the bridge
//! output land where FK projects them (128×128, within 1 px).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod common;

use std::path::Path;
use std::time::Duration;

use image::RgbaImage;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ropa::cli::robot::load_rig;
use ropa::pose::{arm_skeleton, to_isometry, BridgeOptions, PoseError};
use ropa::render::{skeleton_parts, Camera, RenderContext, Shape, SkeletonOptions, SkeletonStyle};
use ropa::robot::rig::{Rig, Side};
use ropa::robot::{frame_pose, RobotData};

fn rig() -> Rig {
    load_rig(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")).unwrap()
}

fn random_q(rng: &mut ChaCha8Rng) -> Vec<f64> {
    let home = [0.0, -1.3, 1.7, -1.95, -std::f64::consts::FRAC_PI_2, 0.0];
    let mut q: Vec<f64> = home
        .iter()
        .map(|h| h + rng.random_range(-0.6..0.6))
        .collect();
    q.push(rng.random_range(0.0..0.085));
    q
}

/// The links each UR5 joint moves; shoulder pan and lift share an origin, so the first sphere is the
/// lift's frame (upper_arm_link).
const SPHERE_LINKS: [&str; 5] = [
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
];

#[test]
fn joint_frames_match_fk_and_the_closed_form_chain() {
    let rig = rig();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..50 {
        for side in Side::BOTH {
            let arm = rig.arm(side);
            let mut data = RobotData::new(&arm.model);
            let q = random_q(&mut rng);
            let sk = arm_skeleton(arm, &mut data, &q, &BridgeOptions::default()).unwrap();
            assert_eq!(sk.joints.len(), 5);
            for (frame, link) in sk.joints.iter().zip(SPHERE_LINKS) {
                let index = arm.model.frame_index(link).unwrap();
                let want = to_isometry(
                    &(arm.world_from_base * frame_pose(&arm.model, &mut data, &q, index).unwrap()),
                );
                let d = (frame.to_homogeneous() - want.to_homogeneous()).norm();
                assert!(d < 1e-9, "{link}: {d}");
            }
            // the independent closed-form chain (NOTES.md joint origins, z = axis after the rotation)
            let q6: [f64; 6] = q[..6].try_into().unwrap();
            let world_from_base = to_isometry(&arm.world_from_base);
            let (closed, _) = common::ur5_fk(&world_from_base, &q6);
            for (frame, want) in sk.joints.iter().zip(&closed[1..]) {
                let d = (frame.to_homogeneous() - want.to_homogeneous()).norm();
                assert!(d < 1e-9, "closed form: {d}");
            }
            // the shoulder sphere sits on the pan joint's origin too
            assert!((sk.joints[0].translation.vector - closed[0].translation.vector).norm() < 1e-9);
            let tcp = to_isometry(&arm.world_from_tcp(&mut data, &q).unwrap());
            assert!((sk.tcp.to_homogeneous() - tcp.to_homogeneous()).norm() < 1e-9);
            assert!((sk.gripper_opening_m - q[6]).abs() < 1e-12);
            assert_eq!(sk.gripper_closed, q[6] < 0.01);
        }
    }
}

#[test]
fn merging_can_be_turned_off_and_gripper_range_is_checked() {
    let rig = rig();
    let arm = rig.arm(Side::Left);
    let mut data = RobotData::new(&arm.model);
    let mut q = vec![0.1, -1.2, 1.5, -1.9, -1.5, 0.3, 0.005];
    let options = BridgeOptions {
        merge_within_m: 0.0,
        ..BridgeOptions::default()
    };
    let sk = arm_skeleton(arm, &mut data, &q, &options).unwrap();
    assert_eq!(sk.joints.len(), 6);
    assert!(sk.gripper_closed);
    q[6] = 0.3;
    let err = arm_skeleton(arm, &mut data, &q, &BridgeOptions::default()).unwrap_err();
    assert!(matches!(err, PoseError::GripperOpening { .. }));
    let text = err.to_string();
    assert!(
        text.contains("robotiq_opening_joint") && text.contains("0.3"),
        "{text}"
    );
    let clamp = BridgeOptions {
        clamp_gripper: true,
        ..BridgeOptions::default()
    };
    let sk = arm_skeleton(arm, &mut data, &q, &clamp).unwrap();
    assert_eq!(sk.gripper_opening_m, 0.085);
    let err = arm_skeleton(arm, &mut data, &q[..6], &clamp).unwrap_err();
    assert!(err.to_string().contains("left arm"), "{err}");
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

/// Each joint sphere of the bridge output, rendered alone, has its coverage centroid where the FK
/// position of its link projects (exact ellipse centre of a projected sphere, as tests/render.rs).
#[test]
fn rendered_sphere_centroids_land_on_fk_projections_at_128() {
    let rig = rig();
    let mut ctx = RenderContext::new()
        .unwrap()
        .with_timeout(Duration::from_secs(60));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let size = 128u32;
    let options = SkeletonOptions {
        style: SkeletonStyle::White,
        ..SkeletonOptions::default()
    };
    let (mut worst, mut spheres) = (0.0f64, 0usize);
    for trial in 0..6 {
        let side = Side::BOTH[trial % 2];
        let arm = rig.arm(side);
        let mut data = RobotData::new(&arm.model);
        let q = random_q(&mut rng);
        let sk = arm_skeleton(arm, &mut data, &q, &BridgeOptions::default()).unwrap();
        let base = arm.world_from_base.translation.vector;
        let target = Point3::new(base.x * 0.5, base.y * 0.5, 0.35);
        let eye = target
            + Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                0.0,
            )
            .normalize()
                * 2.2
            + Vector3::new(0.0, 0.0, rng.random_range(0.4..1.2));
        let cam = Camera::pinhole(
            size,
            size,
            [100.0, 101.0, 63.2, 64.7],
            common::look_at(eye, target, Vector3::z()),
        );
        let parts = skeleton_parts(std::slice::from_ref(&sk), &options).unwrap();
        for (j, link) in SPHERE_LINKS.iter().enumerate() {
            let part = &parts[j];
            let Shape::Sphere { radius_m } = part.primitive.shape else {
                panic!("part {j} is not a sphere");
            };
            let index = arm.model.frame_index(link).unwrap();
            let p_world = arm.world_from_base
                * Point3::from(
                    frame_pose(&arm.model, &mut data, &q, index)
                        .unwrap()
                        .translation
                        .vector,
                );
            let c = cam.world_from_camera.inverse_transform_point(&p_world);
            let k = c.z * c.z / (c.z * c.z - radius_m * radius_m);
            let (eu, ev) = (
                cam.fx * k * c.x / c.z + cam.cx,
                cam.fy * k * c.y / c.z + cam.cy,
            );
            let r_px = cam.fx * radius_m / (c.z - radius_m);
            let s = f64::from(size);
            if eu - 1.5 * r_px < 0.0
                || ev - 1.5 * r_px < 0.0
                || eu + 1.5 * r_px > s
                || ev + 1.5 * r_px > s
            {
                continue;
            }
            let img = ctx
                .render_parts(&cam, std::slice::from_ref(part), [0, 0, 0])
                .unwrap();
            let (cu, cv, area) = coverage_centroid(&img);
            assert!(area > 3.0, "sphere {link} vanished");
            let err = ((cu - eu).powi(2) + (cv - ev).powi(2)).sqrt();
            worst = worst.max(err);
            spheres += 1;
        }
    }
    eprintln!(
        "bridge spheres at 128x128: worst centroid error {worst:.4} px over {spheres} spheres"
    );
    assert!(spheres >= 20, "only {spheres} spheres inside the image");
    assert!(worst < 1.0, "worst centroid error {worst} px");
}

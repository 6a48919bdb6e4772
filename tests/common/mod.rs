//! Test and bench fixtures: a small UR5 forward kinematics (joint origins of the ros-industrial
//! `ur_description`, NOTES.md) producing the renderer's geometry-level input, and fixed cameras.
#![allow(dead_code)]

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use ropa::render::{ArmSide, ArmSkeleton, Camera};

/// UR5 joint origins (xyz, rpy) relative to the previous joint frame; all joints turn about z.
const UR5_ORIGINS: [([f64; 3], [f64; 3]); 6] = [
    ([0.0, 0.0, 0.089159], [0.0, 0.0, 0.0]),
    ([0.0, 0.0, 0.0], [FRAC_PI_2, 0.0, 0.0]),
    ([-0.425, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ([-0.39225, 0.0, 0.10915], [0.0, 0.0, 0.0]),
    ([0.0, -0.09465, 0.0], [FRAC_PI_2, 0.0, 0.0]),
    ([0.0, 0.0823, 0.0], [FRAC_PI_2, PI, PI]),
];

/// Distance from tool0 to the finger-pad centre of a Robotiq 2F-85 (NOTES.md: 0.141..0.155 m).
pub const TCP_OFFSET_M: f64 = 0.15;

fn origin(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// Joint frames (z = axis, after the joint rotation) and tool0 of a UR5 at `q`, base at `world_from_base`.
pub fn ur5_fk(
    world_from_base: &Isometry3<f64>,
    q: &[f64; 6],
) -> (Vec<Isometry3<f64>>, Isometry3<f64>) {
    // base_link -> base_link_inertia is Rz(pi); the chain starts there
    let mut frame = world_from_base * origin([0.0; 3], [0.0, 0.0, PI]);
    let mut joints = Vec::with_capacity(6);
    for (i, (xyz, rpy)) in UR5_ORIGINS.iter().enumerate() {
        frame =
            frame * origin(*xyz, *rpy) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]);
        joints.push(frame);
    }
    (joints, frame)
}

/// A UR5 + 2F-85 arm at `q` with the given gripper opening.
pub fn ur5_arm(
    side: ArmSide,
    world_from_base: &Isometry3<f64>,
    q: &[f64; 6],
    opening_m: f64,
) -> ArmSkeleton {
    let (joints, tool0) = ur5_fk(world_from_base, q);
    ArmSkeleton {
        side,
        joints,
        tcp: tool0 * Translation3::new(0.0, 0.0, TCP_OFFSET_M),
        gripper_opening_m: opening_m,
        gripper_closed: opening_m < 0.01,
    }
}

/// Two UR5 arms facing each other across a table (bases 0.9 m apart along y), in three fixed poses.
pub fn bimanual(pose: usize) -> Vec<ArmSkeleton> {
    let qs: [([f64; 6], [f64; 6], f64, f64); 3] = [
        (
            [0.3, -1.2, 1.5, -1.9, -1.57, 0.0],
            [-0.3, -1.9, -1.5, -1.2, 1.57, 0.0],
            0.08,
            0.0,
        ),
        (
            [0.8, -1.0, 1.2, -1.6, -1.2, 0.7],
            [-0.6, -2.0, -1.3, -1.0, 1.3, -0.4],
            0.03,
            0.06,
        ),
        (
            [0.0, -1.57, 1.57, -1.57, -1.57, 1.2],
            [0.1, -1.6, -1.6, -1.5, 1.57, -1.2],
            0.0,
            0.085,
        ),
    ];
    let (ql, qr, ol, or) = qs[pose % 3];
    let left_base = Isometry3::from_parts(
        Translation3::new(0.0, 0.45, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_2),
    );
    let right_base = Isometry3::from_parts(
        Translation3::new(0.0, -0.45, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
    );
    vec![
        ur5_arm(ArmSide::Left, &left_base, &ql, ol),
        ur5_arm(ArmSide::Right, &right_base, &qr, or),
    ]
}

/// A camera at `eye` looking at `target` (OpenCV axes), with image `up` hint.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize(); // right = forward × up... for y down: x = z × (−down)
    let y = z.cross(&x);
    let rot = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Front camera of the fixture scene, `w`×`h` with a 60° horizontal field of view.
pub fn front_camera(w: u32, h: u32) -> Camera {
    let f = 0.5 * f64::from(w) / (30f64.to_radians()).tan();
    Camera::pinhole(
        w,
        h,
        [f, f, 0.5 * f64::from(w) - 0.5, 0.5 * f64::from(h) - 0.5],
        look_at(
            Point3::new(2.0, 0.0, 1.3),
            Point3::new(0.0, 0.0, 0.45),
            Vector3::z(),
        ),
    )
}

/// Four cameras around the fixture scene (front, left, right, top-ish), each `w`×`h`.
pub fn four_cameras(w: u32, h: u32) -> Vec<Camera> {
    let f = 0.5 * f64::from(w) / (30f64.to_radians()).tan();
    let k = [f, f, 0.5 * f64::from(w) - 0.5, 0.5 * f64::from(h) - 0.5];
    let target = Point3::new(0.0, 0.0, 0.45);
    [
        Point3::new(2.0, 0.0, 1.3),
        Point3::new(1.2, 1.7, 1.1),
        Point3::new(1.2, -1.7, 1.1),
        Point3::new(1.0, 0.05, 2.3),
    ]
    .into_iter()
    .map(|eye| Camera::pinhole(w, h, k, look_at(eye, target, Vector3::z())))
    .collect()
}

//! Robot model: URDF → immutable [`RobotModel`], per-thread scratch [`RobotData`], forward kinematics of
//! every link frame, geometric Jacobians, inverse dynamics (RNEA), inverse kinematics, the bimanual
//! [`rig::Rig`], and what the links look like ([`visual`]: URDF visuals, mesh URIs, mesh files).
//!
//! Design (Pinocchio's Model/Data split): the model is built once from a URDF and never changes;
//! algorithms take `(&model, &mut data, …)` and allocate nothing in their hot loops.
//!
//! Conventions, written once here:
//! - All poses computed by this module are in the model's **base frame** (the base link given when the
//!   model is built, by default the URDF root): `base_from_frame`. The rig adds `world_from_base`.
//! - A pose is an [`Pose`] (`nalgebra::IsometryMatrix3<f64>`: rotation matrix + translation, metres).
//! - Quaternions are written `[x, y, z, w]`. URDF `rpy` is fixed-axis roll-pitch-yaw: `R = Rz(y) Ry(p) Rx(r)`.
//! - The joint vector `q` holds the **independent** movable joints of the subtree below the base link,
//!   in depth-first URDF order ([`RobotModel::joint_names`]); mimic joints follow
//!   `q_mimic = multiplier · q_source + offset` and are not in `q`.
//! - Geometric Jacobians are `6 × nq`, rows `[linear; angular]`: the linear velocity of the frame origin
//!   and the angular velocity, both in base-frame axes (Pinocchio's `LOCAL_WORLD_ALIGNED`).
//! - RNEA returns the joint torques/forces `τ = M(q) q̈ + C(q, q̇) q̇ + g(q)` for the independent joints;
//!   gravity is a base-frame vector (default `[0, 0, -9.81]` m/s²).
//!
//! Must not depend on: `render`, `synth`, `episode`.

mod dynamics;
mod error;
mod ik;
mod kinematics;
mod model;
pub mod mount;
pub mod rig;
pub mod visual;

pub use dynamics::rnea;
pub use error::RobotError;
pub use ik::{log3, solve_ik, IkOptions, IkSolution};
pub use kinematics::{forward_kinematics, frame_jacobian, frame_pose};
pub use model::{JointKind, JointLimits, RobotData, RobotModel};

/// A rigid transform (rotation matrix + translation, metres).
pub type Pose = nalgebra::IsometryMatrix3<f64>;

/// Standard gravity in the base frame, m/s².
pub const DEFAULT_GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

/// Pose from a position and a unit quaternion given as `[x, y, z, w]` (normalised here; a zero or
/// non-finite quaternion is an error naming `what`).
pub fn pose_from_xyz_quat(
    what: &str,
    xyz: [f64; 3],
    quat_xyzw: [f64; 4],
) -> Result<Pose, RobotError> {
    let q = nalgebra::Quaternion::new(quat_xyzw[3], quat_xyzw[0], quat_xyzw[1], quat_xyzw[2]);
    let norm = q.norm();
    if !xyz.iter().chain(quat_xyzw.iter()).all(|v| v.is_finite()) || norm < 1e-9 {
        return Err(RobotError::InvalidPose {
            what: what.to_string(),
            reason: format!("position {xyz:?} / quaternion {quat_xyzw:?} must be finite with a non-zero quaternion"),
        });
    }
    let rotation = nalgebra::UnitQuaternion::from_quaternion(q).to_rotation_matrix();
    Ok(Pose::from_parts(
        nalgebra::Translation3::from(nalgebra::Vector3::from(xyz)),
        rotation,
    ))
}

/// Pose from a position and URDF-style roll-pitch-yaw (`R = Rz(yaw) Ry(pitch) Rx(roll)`).
pub fn pose_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
    Pose::from_parts(
        nalgebra::Translation3::from(nalgebra::Vector3::from(xyz)),
        nalgebra::Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// Angle of a rotation (rad), accurate near 0 and π (from the SO(3) log, not `acos`).
pub fn log3_angle(rotation: &nalgebra::Rotation3<f64>) -> f64 {
    ik::log3(rotation.matrix()).norm()
}

/// The unit quaternion of a pose as `[x, y, z, w]` with `w ≥ 0`.
pub fn quat_xyzw(pose: &Pose) -> [f64; 4] {
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&pose.rotation);
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.i, s * q.j, s * q.k, s * q.w]
}

//! The bridge from a rig arm and a joint state to the renderer's geometry-level input
//! ([`ArmSkeleton`]), and the `[skeleton]` table of a task config ([`SkeletonConfig`]).
//!
//! # What the bridge computes
//! - **Joint frames**: for every movable joint on the chain from the arm's base to its TCP (base to
//!   tip), the world pose of the body frame that joint moves, *after* its motion, re-oriented so that
//!   **its z axis is the joint axis**: `world_from_joint = world_from_base · base_from_body · R_align`,
//!   where `R_align` is the identity when the URDF axis is `+z` (every UR5 joint) and otherwise the
//!   shortest rotation taking `z` onto the axis (a rotation of π about x for `−z`). The rotation about
//!   the axis is then the joint's own, so the renderer's stripes turn with the joint value.
//! - **Coincident joints** (the z-fighting fix): the UR5's `shoulder_pan` and `shoulder_lift` joints
//!   share an origin, so two equal spheres at one centre z-fight (their stripes interleave at random).
//!   Consecutive chain joints whose origins lie within [`BridgeOptions::merge_within_m`] are merged
//!   into one sphere posed by the **later** frame (its stripes show the later joint's rotation; the
//!   earlier joint's rotation still shows in the links). A UR5 therefore yields five spheres:
//!   shoulder (lift frame), elbow, wrist 1, wrist 2, wrist 3. Chosen over offsetting the spheres so that
//!   every sphere stays centred on a true joint origin (the alignment test depends on it).
//! - **TCP**: `world_from_base · base_from_tcp` (the rig's TCP frame: z approach, y opening).
//! - **Gripper**: the opening in metres is the gripper joint's value through the arm's
//!   [`crate::robot::rig::GripperMap`] (ropa's 2F-85 model: the joint is the opening, 0..0.085);
//!   `gripper_closed` when it is below [`BridgeOptions::closed_below_m`]. A value outside
//!   `0..=stroke` (1 mm tolerance) is an error naming the joint, unless
//!   [`BridgeOptions::clamp_gripper`] is set (data in other units, fixtures). An arm without a gripper
//!   joint is drawn closed (opening 0).
//!
//! # Conventions
//! Robot poses are `IsometryMatrix3` (rotation matrix); the renderer takes `Isometry3` (unit
//! quaternion); the conversion is exact up to rounding. Metres, radians, world frame of the rig.
//!
//! [`geometry`] poses the rig's URDF visuals (meshes and primitives) as labelled render parts.
//!
//! This module may import `robot`, `render` and `camera`; it must not import `episode` or `synth`. It reads the
//! model's joint axes and body poses through crate-internal fields of [`crate::robot`] (the body frame
//! of a joint is not part of the robot module's public API).

pub mod geometry;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::render::{ArmSide, ArmSkeleton, SkeletonStyle};
use crate::robot::rig::{Arm, Side};
use crate::robot::{forward_kinematics, Pose, RobotData, RobotError};

/// Errors of the bridge and of the `[skeleton]` table; each names the arm, joint or field at fault.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    /// The joint state does not fit the arm's model (length, non-finite value).
    #[error("{arm} arm: {source}")]
    Robot {
        /// `left` or `right`.
        arm: &'static str,
        /// The robot module's error.
        #[source]
        source: RobotError,
    },
    /// The gripper joint's value is outside the gripper's stroke.
    #[error("{arm} arm: gripper joint {joint:?} = {value} is an opening of {opening} m, outside 0..={stroke} m (check rig.{arm}.gripper; skeleton.clamp_gripper = true clamps)")]
    GripperOpening {
        /// `left` or `right`.
        arm: &'static str,
        /// The gripper joint's model name.
        joint: String,
        /// The value received (model joint units).
        value: f64,
        /// The opening it maps to, metres.
        opening: f64,
        /// The stroke.
        stroke: f64,
    },
    /// The arm's chain has no movable joint (nothing to draw).
    #[error("{arm} arm: no movable joint between the base and the TCP")]
    EmptyChain {
        /// `left` or `right`.
        arm: &'static str,
    },
    /// An arm whose URDF has no `<visual>` (ropa draws its masks and depth from them).
    #[error("{arm} arm: {urdf} has no <visual> elements: ropa needs the robot's shape for its masks and depth (use a URDF with visuals, e.g. the robot's description package with its meshes)")]
    NoVisuals {
        /// `left` or `right`.
        arm: &'static str,
        /// The URDF.
        urdf: std::path::PathBuf,
    },
    /// A camera mounted on an arm the rig does not have.
    #[error("camera {camera:?} is mounted on arm {arm:?}: \"left\" or \"right\" expected")]
    Mount {
        /// The camera.
        camera: String,
        /// The arm it names.
        arm: String,
    },
    /// The renderer refused a mesh.
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
    /// An invalid `[skeleton]` field.
    #[error("skeleton.{field} = {value}: {reason}")]
    Config {
        /// The field below `[skeleton]`.
        field: &'static str,
        /// The value received.
        value: String,
        /// What was expected.
        reason: String,
    },
}

/// Settings of [`arm_skeleton`].
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeOptions {
    /// `gripper_closed` when the opening is below this, metres.
    pub closed_below_m: f64,
    /// Clamp an out-of-stroke gripper value instead of failing.
    pub clamp_gripper: bool,
    /// Consecutive joint origins closer than this are drawn as one sphere (the later frame), metres.
    pub merge_within_m: f64,
}

impl Default for BridgeOptions {
    fn default() -> Self {
        Self {
            closed_below_m: 0.01,
            clamp_gripper: false,
            merge_within_m: 1e-3,
        }
    }
}

/// The renderer's side of a rig side.
pub fn arm_side(side: Side) -> ArmSide {
    match side {
        Side::Left => ArmSide::Left,
        Side::Right => ArmSide::Right,
    }
}

/// A robot pose (rotation matrix) as the renderer's isometry (unit quaternion).
pub fn to_isometry(pose: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector),
        UnitQuaternion::from_rotation_matrix(&pose.rotation),
    )
}

/// The skeleton of `arm` at joint state `q` (the arm model's full `q`, gripper included), in the
/// world frame of the rig. See the module doc for the frames, the merging of coincident joints and
/// the gripper.
///
/// ```
/// # use std::path::Path;
/// use ropa::robot::{rig::Side, RobotData};
/// let rig = ropa::cli::robot::load_rig(Path::new("configs/demo.toml")).unwrap();
/// let arm = rig.arm(Side::Left);
/// let mut data = RobotData::new(&arm.model);
/// let q = [0.0, -1.3, 1.7, -1.9, -1.57, 0.0, 0.04];
/// let sk = ropa::pose::arm_skeleton(arm, &mut data, &q, &Default::default()).unwrap();
/// assert_eq!(sk.joints.len(), 5); // shoulder pan and lift share an origin: one sphere
/// assert!(!sk.gripper_closed && (sk.gripper_opening_m - 0.04).abs() < 1e-12);
/// ```
pub fn arm_skeleton(
    arm: &Arm,
    data: &mut RobotData,
    q: &[f64],
    options: &BridgeOptions,
) -> Result<ArmSkeleton, PoseError> {
    let name = arm.side.name();
    let model = &arm.model;
    forward_kinematics(model, data, q).map_err(|source| PoseError::Robot { arm: name, source })?;
    // the chain: movable joints that are ancestors of the TCP's body, base to tip
    let tcp_body = model.frames.get(arm.tcp).and_then(|f| f.body);
    let chain: &[usize] = match tcp_body {
        Some(body) => &model.ancestors[body],
        None => &[],
    };
    if chain.is_empty() {
        return Err(PoseError::EmptyChain { arm: name });
    }
    let mut joints: Vec<Isometry3<f64>> = Vec::with_capacity(chain.len());
    for &j in chain {
        let axis = model.joints[j].axis.vector();
        let align = if (axis - Vector3::z()).norm() < 1e-12 {
            UnitQuaternion::identity()
        } else {
            UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            })
        };
        let world_from_body = to_isometry(&(arm.world_from_base * data.base_from_body[j]));
        let frame = world_from_body * align;
        if let Some(last) = joints.last_mut() {
            if (last.translation.vector - frame.translation.vector).norm() < options.merge_within_m
            {
                *last = frame;
                continue;
            }
        }
        joints.push(frame);
    }
    let tcp = data
        .base_from_frame(arm.tcp)
        .map(|p| to_isometry(&(arm.world_from_base * p)))
        .ok_or(PoseError::EmptyChain { arm: name })?;
    let opening = match (arm.gripper_joint, &arm.gripper) {
        (Some(g), Some(map)) => {
            let value = q[g];
            let opening = map.opening_m(value);
            let stroke = map.stroke_m;
            if !(-1e-3..=stroke + 1e-3).contains(&opening) && !options.clamp_gripper {
                return Err(PoseError::GripperOpening {
                    arm: name,
                    joint: model.joint_names()[g].clone(),
                    value,
                    opening,
                    stroke,
                });
            }
            opening.clamp(0.0, stroke)
        }
        _ => 0.0,
    };
    Ok(ArmSkeleton {
        side: arm_side(arm.side),
        joints,
        tcp,
        gripper_opening_m: opening,
        gripper_closed: opening < options.closed_below_m,
    })
}

/// Background colour of the skeleton image, as written in the config.
fn default_background() -> [u8; 3] {
    [0, 0, 0]
}

/// The `[skeleton]` table of a task config.
///
/// ```toml
/// [skeleton]
/// style = "ropa"                      # ropa | openpose | white (the paper's ablations)
/// tiled = false                       # default view: 2×2 tiling of four cameras
/// tile_order = ["front", "left", "right", "top"]   # camera names, row-major quadrants
/// closed_below_m = 0.01               # gripper drawn closed below this opening
/// background = [0, 0, 0]              # sRGB
/// overlay_alpha = 0.7                 # opacity of the skeleton over the recorded RGB
/// merge_joints_within_m = 0.001       # coincident joints drawn as one sphere
/// clamp_gripper = false               # clamp out-of-stroke gripper values instead of failing
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkeletonConfig {
    /// Ablation style.
    pub style: SkeletonStyle,
    /// Tile four cameras 2×2 by default.
    pub tiled: bool,
    /// Camera names, one per quadrant (row-major); empty: the episode's first four cameras in order.
    pub tile_order: Vec<String>,
    /// The gripper is drawn closed below this opening, metres.
    pub closed_below_m: f64,
    /// Background colour.
    #[serde(default = "default_background")]
    pub background: [u8; 3],
    /// Opacity of the skeleton in overlays, 0..=1.
    pub overlay_alpha: f64,
    /// Coincident consecutive joints (closer than this, metres) are drawn as one sphere.
    pub merge_joints_within_m: f64,
    /// Clamp gripper values outside the stroke instead of failing.
    pub clamp_gripper: bool,
}

impl Default for SkeletonConfig {
    fn default() -> Self {
        let bridge = BridgeOptions::default();
        Self {
            style: SkeletonStyle::Ropa,
            tiled: false,
            tile_order: Vec::new(),
            closed_below_m: bridge.closed_below_m,
            background: default_background(),
            overlay_alpha: 0.7,
            merge_joints_within_m: bridge.merge_within_m,
            clamp_gripper: false,
        }
    }
}

impl SkeletonConfig {
    /// Check every field; errors name the field and the value.
    pub fn validate(&self) -> Result<(), PoseError> {
        if !(self.closed_below_m.is_finite() && (0.0..=1.0).contains(&self.closed_below_m)) {
            return Err(PoseError::Config {
                field: "closed_below_m",
                value: self.closed_below_m.to_string(),
                reason: "must be an opening within 0..=1 m".into(),
            });
        }
        if !(self.overlay_alpha.is_finite() && (0.0..=1.0).contains(&self.overlay_alpha)) {
            return Err(PoseError::Config {
                field: "overlay_alpha",
                value: self.overlay_alpha.to_string(),
                reason: "must be within 0..=1".into(),
            });
        }
        if !(self.merge_joints_within_m.is_finite()
            && (0.0..=0.05).contains(&self.merge_joints_within_m))
        {
            return Err(PoseError::Config {
                field: "merge_joints_within_m",
                value: self.merge_joints_within_m.to_string(),
                reason: "must be within 0..=0.05 m".into(),
            });
        }
        if !self.tile_order.is_empty() {
            let value = format!("{:?}", self.tile_order);
            if self.tile_order.len() != 4 {
                return Err(PoseError::Config {
                    field: "tile_order",
                    value,
                    reason: format!(
                        "needs exactly 4 camera names (one per quadrant), got {}",
                        self.tile_order.len()
                    ),
                });
            }
            for (i, name) in self.tile_order.iter().enumerate() {
                if self.tile_order[..i].contains(name) {
                    return Err(PoseError::Config {
                        field: "tile_order",
                        value,
                        reason: format!("camera {name:?} appears twice"),
                    });
                }
            }
        }
        Ok(())
    }

    /// The bridge settings of this table.
    pub fn bridge(&self) -> BridgeOptions {
        BridgeOptions {
            closed_below_m: self.closed_below_m,
            clamp_gripper: self.clamp_gripper,
            merge_within_m: self.merge_joints_within_m,
        }
    }
}

//! The bimanual rig: two arms (`left`, `right`), each a [`RobotModel`] placed in the world by
//! `world_from_base`, with its TCP frame, gripper joint and the joint names used in the data.
//!
//! TOML (the `[rig]` table of a task config; paths relative to the config file):
//!
//! ```toml
//! [rig.left]
//! urdf = "../assets/robots/ur5/ur5.urdf"
//! base_link = "base_link"            # optional: the URDF root
//! tcp = "tcp"
//! world_from_base = { xyz = [0.0, 0.35, 0.0], rpy = [0.0, 0.0, 0.0] }   # or quat_xyzw = [x, y, z, w];
//!                                    # optional when the bag's /tf_static holds the base frame
//! base_frame = "left_base_link"      # optional: the base's tf frame (default: prefix + base link)
//! base_from = "bag"                  # optional: which base to trust when config and bag disagree
//! joint_prefix = "left_"             # data joint name = prefix + URDF joint name …
//! # joint_names = ["…", …]           # … or the data names, one per model joint, in model order
//! gripper_joint = "robotiq_opening_joint"   # optional: the model's gripper joint
//! gripper = { driver = "robotiq_2f85_finger_joint" }  # optional: what the recorded gripper value is
//! # or gripper = { recorded_open = 0.0, recorded_closed = 0.8, stroke_m = 0.085 }
//! package_dirs = ["../ros_ws/src"]   # optional: where package:// mesh URIs are found (then ROS_PACKAGE_PATH)
//! ```
//!
//! # Grippers
//! The recorded gripper value and the model's gripper joint may be in different units and directions
//! (a Robotiq `finger_joint` recorded in radians, 0 = open; ropa's 2F-85 model's opening in metres).
//! [`GripperMap`] is the one conversion: recorded value → opening fraction (1 = open, 0 = closed) →
//! model joint value and opening in metres (for drawing). The recorded side comes from a named driver
//! or from the recorded values at open and closed; the model side from `model_open` / `model_closed`,
//! by default the joint's limits (a prismatic gripper joint opens towards its upper limit, a revolute
//! one — Robotiq's `finger_joint` — towards its lower). Without `gripper`, the recorded value is the
//! model joint's own value.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{
    frame_pose, pose_from_xyz_quat, pose_from_xyz_rpy, solve_ik, IkOptions, IkSolution, Pose,
    RobotData, RobotError, RobotModel,
};

/// Which arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// Both sides, left first.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];
    /// `"left"` or `"right"`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// A pose as written in a config: position plus exactly one of `rpy` (URDF convention) or
/// `quat_xyzw`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub xyz: [f64; 3],
    pub rpy: Option<[f64; 3]>,
    pub quat_xyzw: Option<[f64; 4]>,
}

impl PoseConfig {
    /// The pose; `field` names the config field in errors.
    pub fn to_pose(&self, path: &Path, field: &str) -> Result<Pose, RobotError> {
        let rig_err = |reason: String| RobotError::Rig {
            path: path.to_path_buf(),
            field: field.to_string(),
            reason,
        };
        match (self.rpy, self.quat_xyzw) {
            (Some(rpy), None) => {
                if !self.xyz.iter().chain(rpy.iter()).all(|v| v.is_finite()) {
                    return Err(rig_err(format!(
                        "xyz {:?} / rpy {rpy:?} must be finite",
                        self.xyz
                    )));
                }
                Ok(pose_from_xyz_rpy(self.xyz, rpy))
            }
            (None, Some(quat)) => {
                pose_from_xyz_quat(field, self.xyz, quat).map_err(|e| rig_err(e.to_string()))
            }
            (None, None) => Ok(pose_from_xyz_rpy(self.xyz, [0.0; 3])).and_then(|p| {
                if self.xyz.iter().all(|v| v.is_finite()) {
                    Ok(p)
                } else {
                    Err(rig_err(format!("xyz {:?} must be finite", self.xyz)))
                }
            }),
            (Some(_), Some(_)) => Err(rig_err(
                "give either rpy or quat_xyzw, not both".to_string(),
            )),
        }
    }
}

/// Named recorded gripper conventions (see [`GripperDriver::recorded`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperDriver {
    /// Robotiq 2F-85 pad opening, metres: 0.085 open, 0 closed.
    #[serde(rename = "robotiq_2f85_opening_m")]
    Robotiq2f85OpeningM,
    /// Robotiq 2F-85 `finger_joint`, radians: 0 open, 0.8 closed (the driver's range; the opening is
    /// taken as linear in the angle, which the four-bar linkage makes only approximately true).
    #[serde(rename = "robotiq_2f85_finger_joint")]
    Robotiq2f85FingerJoint,
    /// Franka Hand finger width (both fingers), metres: 0.08 open, 0 closed.
    FrankaHandWidthM,
    /// Franka Hand one finger's travel (`panda_finger_joint1`), metres: 0.04 open, 0 closed.
    FrankaFingerM,
    /// ALOHA normalised gripper position (LeRobot `aloha_*` datasets): 1 open, 0 closed.
    AlohaNormalised,
    /// ViperX 300 / ALOHA puppet finger position, metres: 0.0580 open, 0.01844 closed (the ALOHA
    /// constants `PUPPET_GRIPPER_POSITION_OPEN` / `_CLOSE`).
    ViperxFingerM,
}

impl GripperDriver {
    /// Recorded values at fully open and fully closed, and the full opening between the pads, m.
    pub fn recorded(self) -> (f64, f64, f64) {
        match self {
            GripperDriver::Robotiq2f85OpeningM => (0.085, 0.0, 0.085),
            GripperDriver::Robotiq2f85FingerJoint => (0.0, 0.8, 0.085),
            GripperDriver::FrankaHandWidthM => (0.08, 0.0, 0.08),
            GripperDriver::FrankaFingerM => (0.04, 0.0, 0.08),
            GripperDriver::AlohaNormalised => (1.0, 0.0, 0.0792),
            GripperDriver::ViperxFingerM => (0.0580, 0.01844, 0.0792),
        }
    }
}

/// `[rig.*] gripper`: what the recorded gripper value is (a driver, or the values at open and
/// closed), and optionally the model joint's values at open and closed.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    pub driver: Option<GripperDriver>,
    pub recorded_open: Option<f64>,
    pub recorded_closed: Option<f64>,
    /// Full opening between the pads, metres (drawing).
    pub stroke_m: Option<f64>,
    pub model_open: Option<f64>,
    pub model_closed: Option<f64>,
}

/// The one conversion between a recorded gripper value and the model's gripper joint (see the module
/// doc).
#[derive(Debug, Clone, PartialEq)]
pub struct GripperMap {
    /// Recorded value at fully open.
    pub recorded_open: f64,
    /// Recorded value at fully closed.
    pub recorded_closed: f64,
    /// Model joint value at fully open.
    pub model_open: f64,
    /// Model joint value at fully closed.
    pub model_closed: f64,
    /// Full opening between the pads, metres.
    pub stroke_m: f64,
}

impl GripperMap {
    /// Opening fraction of a recorded value: 1 open, 0 closed (not clamped).
    pub fn fraction(&self, recorded: f64) -> f64 {
        (recorded - self.recorded_closed) / (self.recorded_open - self.recorded_closed)
    }

    /// The recorded value is the model joint's own value (no conversion).
    pub fn is_identity(&self) -> bool {
        self.recorded_open == self.model_open && self.recorded_closed == self.model_closed
    }

    /// The model joint value of a recorded value (exactly the recorded value for an identity map).
    pub fn to_model(&self, recorded: f64) -> f64 {
        if self.is_identity() {
            return recorded;
        }
        self.model_closed + self.fraction(recorded) * (self.model_open - self.model_closed)
    }

    /// Opening fraction of a model joint value.
    pub fn model_fraction(&self, model: f64) -> f64 {
        (model - self.model_closed) / (self.model_open - self.model_closed)
    }

    /// The pad opening, metres, of a model joint value (exactly the value when the model joint is
    /// the opening in metres).
    pub fn opening_m(&self, model: f64) -> f64 {
        (model - self.model_closed) * (self.stroke_m / (self.model_open - self.model_closed))
    }
}

/// Which base pose wins when the config and the bag's `/tf_static` disagree.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BaseFrom {
    Config,
    Bag,
}

/// One arm as written in the config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    pub urdf: PathBuf,
    pub base_link: Option<String>,
    pub tcp: String,
    pub world_from_base: Option<PoseConfig>,
    pub base_frame: Option<String>,
    pub base_from: Option<BaseFrom>,
    #[serde(default)]
    pub joint_prefix: String,
    pub joint_names: Option<Vec<String>>,
    pub gripper_joint: Option<String>,
    pub gripper: Option<GripperConfig>,
    /// Directories searched for `package://` mesh URIs before `ROS_PACKAGE_PATH` (relative to the
    /// config file): a package itself or a directory holding packages.
    #[serde(default)]
    pub package_dirs: Vec<PathBuf>,
}

/// The `[rig]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    pub left: ArmConfig,
    pub right: ArmConfig,
}

/// One arm of the rig, ready to use.
#[derive(Debug, Clone)]
pub struct Arm {
    pub side: Side,
    pub model: RobotModel,
    /// The base pose (identity until placed when the config gives none: see `base_configured`).
    pub world_from_base: Pose,
    /// `world_from_base` came from the config.
    pub base_configured: bool,
    /// The base's frame in a bag's `/tf_static`.
    pub base_frame: String,
    /// Which base wins when the config and the bag disagree (`None`: a disagreement is an error).
    pub base_from: Option<BaseFrom>,
    /// TCP frame index in `model`.
    pub tcp: usize,
    /// The name of each model joint (in `q` order) as it appears in the data.
    pub data_joint_names: Vec<String>,
    /// Index in `q` of the gripper joint, if any.
    pub gripper_joint: Option<usize>,
    /// Recorded gripper value ↔ the gripper joint (with a gripper joint).
    pub gripper: Option<GripperMap>,
    /// Where `package://` mesh URIs of the URDF are looked for first (absolute, or relative to the
    /// working directory).
    pub package_dirs: Vec<PathBuf>,
}

impl Arm {
    /// World pose of the TCP at `q`.
    pub fn world_from_tcp(&self, data: &mut RobotData, q: &[f64]) -> Result<Pose, RobotError> {
        Ok(self.world_from_base * frame_pose(&self.model, data, q, self.tcp)?)
    }

    /// IK of the TCP to a world-frame target, seeded at `seed` (full `q`; the gripper keeps its value).
    pub fn solve_tcp(
        &self,
        data: &mut RobotData,
        world_from_target: &Pose,
        seed: Option<&[f64]>,
        options: &IkOptions,
    ) -> Result<IkSolution, RobotError> {
        let base_from_target = self.world_from_base.inverse() * world_from_target;
        solve_ik(
            &self.model,
            data,
            self.tcp,
            &base_from_target,
            seed,
            options,
        )
    }
}

/// Two arms.
#[derive(Debug, Clone)]
pub struct Rig {
    pub left: Arm,
    pub right: Arm,
}

impl Rig {
    /// Build the rig from its config; relative URDF paths are resolved against `config_dir`;
    /// `config_path` names the config file in errors.
    pub fn from_config(config: &RigConfig, config_path: &Path) -> Result<Rig, RobotError> {
        let dir = config_path.parent().unwrap_or(Path::new("."));
        Ok(Rig {
            left: build_arm(Side::Left, &config.left, config_path, dir)?,
            right: build_arm(Side::Right, &config.right, config_path, dir)?,
        })
    }

    /// The arm on `side`.
    pub fn arm(&self, side: Side) -> &Arm {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }
}

fn build_arm(
    side: Side,
    config: &ArmConfig,
    config_path: &Path,
    dir: &Path,
) -> Result<Arm, RobotError> {
    let urdf = if config.urdf.is_absolute() {
        config.urdf.clone()
    } else {
        dir.join(&config.urdf)
    };
    let model = RobotModel::from_urdf_file(&urdf, config.base_link.as_deref(), &config.tcp)?;
    Arm::from_model(side, model, config, config_path)
}

impl Arm {
    /// The arm of `model` (already built from `config.urdf`) as `config` places and names it;
    /// `config_path` names the config file in errors.
    pub fn from_model(
        side: Side,
        model: RobotModel,
        config: &ArmConfig,
        config_path: &Path,
    ) -> Result<Arm, RobotError> {
        let field = |name: &str| format!("rig.{}.{name}", side.name());
        let urdf = model.path().to_path_buf();
        let world_from_base = match &config.world_from_base {
            Some(p) => p.to_pose(config_path, &field("world_from_base"))?,
            None => Pose::identity(),
        };
        let base_frame = config.base_frame.clone().unwrap_or_else(|| {
            format!(
                "{}{}",
                config.joint_prefix,
                config.base_link.as_deref().unwrap_or(model.base_link())
            )
        });
        let data_joint_names = match &config.joint_names {
            Some(names) => {
                if names.len() != model.nq() {
                    return Err(RobotError::Rig {
                        path: config_path.to_path_buf(),
                        field: field("joint_names"),
                        reason: format!(
                            "{} names given, the model {} has {} joints ({})",
                            names.len(),
                            urdf.display(),
                            model.nq(),
                            model.joint_names().join(", ")
                        ),
                    });
                }
                names.clone()
            }
            None => model
                .joint_names()
                .iter()
                .map(|n| format!("{}{n}", config.joint_prefix))
                .collect(),
        };
        let gripper_joint = match &config.gripper_joint {
            Some(name) => Some(model.joint_index(name).map_err(|e| RobotError::Rig {
                path: config_path.to_path_buf(),
                field: field("gripper_joint"),
                reason: e.to_string(),
            })?),
            None => None,
        };
        let gripper = match gripper_joint {
            Some(g) => Some(gripper_map(
                &model,
                g,
                config.gripper.as_ref(),
                config_path,
                &field("gripper"),
            )?),
            None if config.gripper.is_some() => {
                return Err(RobotError::Rig {
                    path: config_path.to_path_buf(),
                    field: field("gripper"),
                    reason: "is set but the arm has no gripper_joint".into(),
                })
            }
            None => None,
        };
        let tcp = model.tip_frame();
        let config_dir = config_path.parent().unwrap_or(Path::new("."));
        let package_dirs = config
            .package_dirs
            .iter()
            .map(|d| {
                if d.is_absolute() {
                    d.clone()
                } else {
                    config_dir.join(d)
                }
            })
            .collect();
        Ok(Arm {
            side,
            model,
            world_from_base,
            base_configured: config.world_from_base.is_some(),
            base_frame,
            base_from: config.base_from,
            tcp,
            data_joint_names,
            gripper_joint,
            gripper,
            package_dirs,
        })
    }

    /// The resolver of this arm's mesh URIs ([`super::visual::MeshResolver`]).
    pub fn mesh_resolver(&self) -> super::visual::MeshResolver {
        super::visual::MeshResolver::new(self.model.path(), &self.package_dirs)
    }
}

/// The gripper map of joint `g` of `model` under `config` (see the module doc); `field` names the
/// config table in errors.
fn gripper_map(
    model: &RobotModel,
    g: usize,
    config: Option<&GripperConfig>,
    config_path: &Path,
    field: &str,
) -> Result<GripperMap, RobotError> {
    let bad = |reason: String| RobotError::Rig {
        path: config_path.to_path_buf(),
        field: field.to_string(),
        reason,
    };
    let limits = &model.limits()[g];
    let (lo, hi) = (limits.lower, limits.upper);
    let revolute = !matches!(model.joint_kinds()[g], super::model::JointKind::Prismatic);
    let (default_open, default_closed) = if revolute { (lo, hi) } else { (hi, lo) };
    let c = config.cloned().unwrap_or_default();
    let model_open = c.model_open.unwrap_or(default_open);
    let model_closed = c.model_closed.unwrap_or(default_closed);
    let (rec_open, rec_closed, stroke) = match (c.driver, c.recorded_open, c.recorded_closed) {
        (Some(d), None, None) => d.recorded(),
        (Some(_), _, _) => {
            return Err(bad(
                "give either driver or recorded_open / recorded_closed, not both".into(),
            ))
        }
        (None, Some(o), Some(cl)) => (o, cl, 0.085),
        (None, None, None) => (model_open, model_closed, 0.085),
        (None, _, _) => return Err(bad("recorded_open and recorded_closed go together".into())),
    };
    let map = GripperMap {
        recorded_open: rec_open,
        recorded_closed: rec_closed,
        model_open,
        model_closed,
        stroke_m: c.stroke_m.unwrap_or(stroke),
    };
    let values = [
        map.recorded_open,
        map.recorded_closed,
        map.model_open,
        map.model_closed,
        map.stroke_m,
    ];
    if values.iter().any(|v| !v.is_finite()) {
        return Err(bad(format!(
            "open/closed values {values:?} must be finite (joint limits of {}: {lo} .. {hi})",
            model.joint_names()[g]
        )));
    }
    if map.recorded_open == map.recorded_closed || map.model_open == map.model_closed {
        return Err(bad(format!(
            "open and closed must differ (recorded {} / {}, model {} / {})",
            map.recorded_open, map.recorded_closed, map.model_open, map.model_closed
        )));
    }
    if map.stroke_m <= 0.0 {
        return Err(bad(format!("stroke_m = {}: must be > 0", map.stroke_m)));
    }
    Ok(map)
}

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
//! world_from_base = { xyz = [0.0, 0.35, 0.0], rpy = [0.0, 0.0, 0.0] }   # or quat_xyzw = [x, y, z, w]
//! joint_prefix = "left_"             # data joint name = prefix + URDF joint name …
//! # joint_names = ["…", …]           # … or the data names, one per model joint, in model order
//! gripper_joint = "robotiq_opening_joint"   # optional
//! ```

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

/// One arm as written in the config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    pub urdf: PathBuf,
    pub base_link: Option<String>,
    pub tcp: String,
    pub world_from_base: PoseConfig,
    #[serde(default)]
    pub joint_prefix: String,
    pub joint_names: Option<Vec<String>>,
    pub gripper_joint: Option<String>,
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
    pub world_from_base: Pose,
    /// TCP frame index in `model`.
    pub tcp: usize,
    /// The name of each model joint (in `q` order) as it appears in the data.
    pub data_joint_names: Vec<String>,
    /// Index in `q` of the gripper joint, if any.
    pub gripper_joint: Option<usize>,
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
    let field = |name: &str| format!("rig.{}.{name}", side.name());
    let urdf = if config.urdf.is_absolute() {
        config.urdf.clone()
    } else {
        dir.join(&config.urdf)
    };
    let model = RobotModel::from_urdf_file(&urdf, config.base_link.as_deref(), &config.tcp)?;
    let world_from_base = config
        .world_from_base
        .to_pose(config_path, &field("world_from_base"))?;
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
    let tcp = model.tip_frame();
    Ok(Arm {
        side,
        model,
        world_from_base,
        tcp,
        data_joint_names,
        gripper_joint,
    })
}

//! The task config (`configs/*.toml`): one TOML file with a table per stage, parsed into raw serde
//! structs ([`TaskFile`]) and validated into a [`Task`] whose errors name the file, the field and the
//! value. Relative paths are resolved against the config file's directory.
//!
//! ```toml
//! [dataset]
//! path = "../out/demo"        # a directory of episode_*.mcap files, or one .mcap file
//!
//! [rig.left] …                # see robot::rig
//! [rig.right] …
//! [episode] …                 # topics, joint names, cameras: see episode::config
//! [contact] …                 # detector settings: see contact::ContactConfig
//! [perturb] …                 # perturbation settings: see perturb::PerturbConfig
//! [skeleton] …                # skeleton image settings: see pose::SkeletonConfig
//! [augment] …                 # the augment job: see pipeline::config::AugmentConfig
//! [synth] …                   # models and sampling: see pipeline::config::SynthConfig
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::UsageError;
use crate::contact::ContactConfig;
use crate::episode::EpisodeConfig;
use crate::perturb::PerturbConfig;
use crate::pipeline::config::{AugmentConfig, SynthConfig};
use crate::pose::SkeletonConfig;
use crate::robot::rig::{Rig, RigConfig, Side};

/// `[dataset]`: where the episodes are.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// A directory of `*.mcap` episodes, or one `.mcap` file.
    pub path: PathBuf,
}

/// The whole file, as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskFile {
    pub dataset: Option<DatasetConfig>,
    pub rig: RigConfig,
    #[serde(default)]
    pub episode: EpisodeConfig,
    #[serde(default)]
    pub contact: ContactConfig,
    #[serde(default)]
    pub perturb: PerturbConfig,
    #[serde(default)]
    pub skeleton: SkeletonConfig,
    #[serde(default)]
    pub augment: AugmentConfig,
    #[serde(default)]
    pub synth: SynthConfig,
}

/// A validated task.
#[derive(Debug, Clone)]
pub struct Task {
    /// The config file.
    pub path: PathBuf,
    /// The file as parsed (for provenance).
    pub file: TaskFile,
    /// The config text (for provenance).
    pub text: String,
    pub rig: Rig,
    /// The dataset path, resolved against the config's directory.
    pub dataset: Option<PathBuf>,
    /// For each arm, the episode's joint order mapped to model `q` indices: `episode_to_q[i]` is the
    /// `q` index of the arm's i-th episode joint (the gripper last).
    pub episode_to_q: [Vec<usize>; 2],
}

impl Task {
    /// Read and validate a task config.
    pub fn load(path: &Path) -> anyhow::Result<Task> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| UsageError(format!("cannot read config {}: {e}", path.display())))?;
        let file: TaskFile = toml::from_str(&text)
            .map_err(|e| UsageError(format!("config {}: {e}", path.display())))?;
        let bad = |what: String| UsageError(format!("config {}: {what}", path.display()));
        file.episode.validate().map_err(|e| bad(e.to_string()))?;
        file.contact.validate().map_err(|e| bad(e.to_string()))?;
        file.perturb.validate().map_err(|e| bad(e.to_string()))?;
        file.skeleton.validate().map_err(|e| bad(e.to_string()))?;
        file.augment.validate().map_err(bad)?;
        file.synth.validate().map_err(bad)?;
        if let Some(name) = file
            .skeleton
            .tile_order
            .iter()
            .find(|n| !file.episode.cameras.iter().any(|c| &c.name == *n))
        {
            return Err(bad(format!(
                "skeleton.tile_order = {:?}: camera {name:?} is not in [[episode.cameras]] (known: {})",
                file.skeleton.tile_order,
                file.episode
                    .cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
            .into());
        }
        let rig = Rig::from_config(&file.rig, path).map_err(|e| UsageError(e.to_string()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let dataset = file.dataset.as_ref().map(|d| {
            if d.path.is_absolute() {
                d.path.clone()
            } else {
                dir.join(&d.path)
            }
        });
        let mut episode_to_q = [Vec::new(), Vec::new()];
        for (i, side) in Side::BOTH.into_iter().enumerate() {
            let arm = rig.arm(side);
            let (joints, gripper) = match side {
                Side::Left => (&file.episode.left_joints, &file.episode.left_gripper_joint),
                Side::Right => (
                    &file.episode.right_joints,
                    &file.episode.right_gripper_joint,
                ),
            };
            let names: Vec<&String> = joints.iter().chain(std::iter::once(gripper)).collect();
            if names.len() != arm.model.nq() {
                return Err(bad(format!(
                    "episode.{s}_joints + {s}_gripper_joint name {} joints, the {s} arm model ({}) has {}: {}",
                    names.len(),
                    arm.model.path().display(),
                    arm.model.nq(),
                    arm.data_joint_names.join(", "),
                    s = side.name()
                ))
                .into());
            }
            for name in names {
                let q = arm.data_joint_names.iter().position(|n| n == name).ok_or_else(|| {
                    bad(format!(
                        "episode joint {name:?} is not a joint of the {s} arm (rig.{s}: data joint names {})",
                        arm.data_joint_names.join(", "),
                        s = side.name()
                    ))
                })?;
                episode_to_q[i].push(q);
            }
        }
        Ok(Task {
            path: path.to_path_buf(),
            file,
            text,
            rig,
            dataset,
            episode_to_q,
        })
    }

    /// The episode files of the dataset, sorted by name.
    pub fn episode_files(&self) -> anyhow::Result<Vec<PathBuf>> {
        let Some(path) = &self.dataset else {
            return Err(UsageError(format!(
                "config {}: missing [dataset] path",
                self.path.display()
            ))
            .into());
        };
        if path.is_file() {
            return Ok(vec![path.clone()]);
        }
        let entries = std::fs::read_dir(path).map_err(|e| {
            UsageError(format!(
                "config {}: dataset.path {}: {e}",
                self.path.display(),
                path.display()
            ))
        })?;
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(UsageError(format!(
                "config {}: dataset.path {} holds no .mcap files",
                self.path.display(),
                path.display()
            ))
            .into());
        }
        Ok(files)
    }
}

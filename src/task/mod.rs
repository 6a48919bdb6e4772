//! The task layer, under the jobs and the CLI: the validated task config ([`Task`], from one TOML
//! file with a table per stage), the one [`JointMap`] between episodes and arm models, the usage /
//! config error type ([`UsageError`]), atomic file output ([`atomic`]) and seed derivation
//! ([`seed`]). Relative paths in a config are resolved against the config file's directory.
//!
//! ```toml
//! [dataset]
//! path = "../out/demo"        # a directory of episode_*.mcap files, or one .mcap file
//! # format = "rlbench"        # RLBench / PerAct2 episode folders (detected); fps = 20
//! # format = "aloha-hdf5"     # ACT / ALOHA episode_<N>.hdf5 files (detected); fps = 50, and
//! # [dataset.cameras.<name>]  # each camera's calibration (see dataset::aloha::CameraCalibration)
//! # format = "lerobot"        # a LeRobot v3.0 dataset (detected: meta/info.json), with cameras too
//!
//! [output]
//! # format = "mcap"           # write the augmented dataset as MCAP only (default: the input's format);
//! #                           # "lerobot" / "aloha-hdf5" / "rlbench": the MCAP outputs converted
//!
//! [rig.left] …                # see robot::rig
//! [rig.right] …
//! [episode] …                 # topics, joint names, cameras: see episode::config
//! [contact] …                 # detector settings: see contact::ContactConfig
//! [perturb] …                 # perturbation settings: see perturb::PerturbConfig
//! [skeleton] …                # skeleton image settings: see pose::SkeletonConfig
//! [augment] …                 # the augment job: see task::jobs::AugmentConfig
//! [synth] …                   # models and sampling: see task::jobs::SynthConfig
//! ```
//!
//! This module imports the episode and robot modules and the stages' own config tables (contact,
//! perturb, pose), never the jobs (`pipeline`) or the CLI; the stages do not import it.

pub mod atomic;
pub mod jobs;
pub mod joints;
pub mod seed;

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::contact::ContactConfig;
use crate::episode::EpisodeConfig;
use crate::episode::EpisodeMeta;
use crate::perturb::PerturbConfig;
use crate::pose::SkeletonConfig;
use crate::robot::rig::{BaseFrom, Rig, RigConfig, Side};
use jobs::{AugmentConfig, SynthConfig};
pub use joints::{ArmJoints, JointMap, JointMapError};

/// An error caused by the user's flags or configuration (exit code 2), as opposed to a failure of the
/// job itself (exit code 1).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// The error and its causes on one line, separated by `: `. A cause whose text its parent already
/// ends with (errors that print their source) is not repeated.
pub fn error_chain(err: &anyhow::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if parts.last().is_some_and(|p| p.ends_with(&text)) {
            continue;
        }
        parts.push(text);
    }
    parts.join(": ")
}

/// `[dataset]`: where the episodes are.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// A directory of `*.mcap` episodes or one `.mcap` file; for `rlbench`, an RLBench / PerAct2
    /// task folder (`<task>/all_variations/episodes/episode<N>/`, `variation<k>/episodes/`), an
    /// `episodes/` folder or one episode folder.
    pub path: PathBuf,
    /// `mcap` or `rlbench`; detected from the path when not given (a path holding RLBench episode
    /// folders and no `.mcap` file is `rlbench`).
    pub format: Option<DatasetFormat>,
    /// Steps per second of an `rlbench` dataset (RLBench's demos: 20) or an `aloha-hdf5` one (ACT's
    /// and ALOHA's: 50).
    pub fps: Option<f64>,
    /// `aloha-hdf5`: the order of the arms in the state and action vectors (`"left-right"`, ACT's and
    /// ALOHA's, or `"right-left"`).
    #[serde(default)]
    pub arm_order: crate::dataset::aloha::ArmOrder,
    /// `aloha-hdf5`: the channel order of JPEG rows (`"bgr"`: written by `cv2.imencode` from RGB
    /// arrays, as ALOHA's recorder does; `"rgb"`).
    #[serde(default)]
    pub jpeg_channels: crate::dataset::aloha::JpegChannels,
    /// `aloha-hdf5`: metres per unit of uint16 depth (default 0.001: millimetres).
    pub depth_scale_m: Option<f64>,
    /// `aloha-hdf5`: the language goal of every episode (the format holds none).
    pub goal: Option<String>,
    /// `aloha-hdf5`, `lerobot`: each camera's calibration (the formats hold none), by camera name.
    #[serde(default)]
    pub cameras: std::collections::BTreeMap<String, crate::dataset::aloha::CameraCalibration>,
    /// `lerobot`: the joint-state feature (default `observation.state`).
    pub state_feature: Option<String>,
    /// `lerobot`: the action feature (default `action`).
    pub action_feature: Option<String>,
}

/// `[output]`: how the augmented dataset is written.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// The format of the written dataset (default: the input's). `mcap`: the MCAP outputs only
    /// (`DIR/original`, `DIR/augmented`), nothing written back in the input's format.
    pub format: Option<DatasetFormat>,
    /// LeRobot output: the encoder's constant rate factor, 0..=63 for AV1 (default 30, LeRobot's),
    /// 0..=51 for H.264 / HEVC (default 23); lower keeps more of the frames and makes larger videos.
    pub video_crf: Option<u8>,
    /// LeRobot output: the colour videos' codec, `"av1"` (default, LeRobot's), `"h264"` or `"hevc"`.
    pub video_codec: Option<String>,
    /// LeRobot output: `"yuv420p"` (default, LeRobot's) or `"yuv444p"` (full chroma: H.264 / HEVC
    /// only; frames keep ≥ 40 dB where 4:2:0 cannot).
    pub video_pix_fmt: Option<String>,
    /// LeRobot output: a data file is closed at this size and the next episode starts a new one
    /// (MB; default 100, LeRobot's `data_files_size_in_mb`).
    pub data_files_size_in_mb: Option<f64>,
    /// LeRobot output: the same for video files (MB; default 200, `video_files_size_in_mb`).
    pub video_files_size_in_mb: Option<f64>,
    /// LeRobot output from MCAP (`ropa convert --to lerobot`): write each camera's depth as
    /// `observation.images.<cam>_depth`, as LeRobot ≥ 0.6 stores it (default false: LeRobot 0.4, the
    /// registry's newest, cannot load depth features). A LeRobot input's depth is always written back.
    pub lerobot_depth: Option<bool>,
}

impl OutputConfig {
    /// The LeRobot colour videos' encoding (`video_codec`, `video_pix_fmt`, `video_crf`).
    pub fn video_codec(&self) -> anyhow::Result<crate::dataset::lerobot_writer::VideoCodec> {
        crate::dataset::lerobot_writer::VideoCodec::from_config(
            self.video_codec.as_deref(),
            self.video_pix_fmt.as_deref(),
            self.video_crf,
        )
        .map_err(|e| anyhow::anyhow!(e))
    }

    /// LeRobot's data file limit (MB).
    pub fn data_file_mb(&self) -> f64 {
        self.data_files_size_in_mb.unwrap_or(100.0)
    }

    /// LeRobot's video file limit (MB).
    pub fn video_file_mb(&self) -> f64 {
        self.video_files_size_in_mb.unwrap_or(200.0)
    }
}

/// The formats `[dataset] format` names.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetFormat {
    /// ROS 2 MCAP episodes.
    Mcap,
    /// RLBench / PerAct2 episode folders (`ropa augment` converts them, augments, and writes them back).
    Rlbench,
    /// ACT / ALOHA HDF5 episodes (converted, augmented, written back the same way).
    AlohaHdf5,
    /// A LeRobot v3.0 dataset (converted, augmented, written back as a LeRobot dataset).
    Lerobot,
}

impl DatasetFormat {
    /// The name `[dataset] format` gives it.
    pub fn name(self) -> &'static str {
        match self {
            DatasetFormat::Mcap => "mcap",
            DatasetFormat::Rlbench => "rlbench",
            DatasetFormat::AlohaHdf5 => "aloha-hdf5",
            DatasetFormat::Lerobot => "lerobot",
        }
    }
}

/// The whole file, as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskFile {
    pub dataset: Option<DatasetConfig>,
    #[serde(default)]
    pub output: OutputConfig,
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
    #[serde(default)]
    pub scene: crate::scene::SceneConfig,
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
    /// The dataset's format (given or detected; `mcap` without a dataset).
    pub format: DatasetFormat,
    /// Recorded joint values ↔ arm model `q`.
    pub joints: JointMap,
}

impl Task {
    /// Read and validate a task config.
    pub fn load(path: &Path) -> anyhow::Result<Task> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| UsageError(format!("cannot read config {}: {e}", path.display())))?;
        let file: TaskFile = toml::from_str(&text).map_err(|e| {
            UsageError(format!(
                "config {}{}",
                path.display(),
                toml_error(&text, &e)
            ))
        })?;
        let bad = |what: String| UsageError(format!("config {}: {what}", path.display()));
        file.episode.validate().map_err(|e| bad(e.to_string()))?;
        file.contact.validate().map_err(|e| bad(e.to_string()))?;
        file.perturb.validate().map_err(|e| bad(e.to_string()))?;
        file.skeleton.validate().map_err(|e| bad(e.to_string()))?;
        file.augment.validate().map_err(bad)?;
        file.synth.validate().map_err(bad)?;
        file.scene.validate().map_err(bad)?;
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
        let format = match (&file.dataset, &dataset) {
            (
                Some(DatasetConfig {
                    format: Some(f), ..
                }),
                _,
            ) => *f,
            (_, Some(p)) if crate::dataset::lerobot::is_dataset(p) => DatasetFormat::Lerobot,
            (_, Some(p)) if p.is_file() && crate::dataset::aloha::is_hdf5(p) => {
                DatasetFormat::AlohaHdf5
            }
            (_, Some(p))
                if p.is_dir()
                    && !has_extension(p, "mcap")
                    && (has_extension(p, "hdf5") || has_extension(p, "h5")) =>
            {
                DatasetFormat::AlohaHdf5
            }
            (_, Some(p)) if !p.is_file() && crate::dataset::rlbench::episode_dirs(p).is_ok() => {
                let has_mcap = std::fs::read_dir(p).is_ok_and(|it| {
                    it.flatten()
                        .any(|e| e.path().extension().is_some_and(|x| x == "mcap"))
                });
                if has_mcap {
                    DatasetFormat::Mcap
                } else {
                    DatasetFormat::Rlbench
                }
            }
            _ => DatasetFormat::Mcap,
        };
        if let Some(fps) = file.dataset.as_ref().and_then(|d| d.fps) {
            if format == DatasetFormat::Mcap || format == DatasetFormat::Lerobot {
                return Err(bad(
                    "dataset.fps is for format = \"rlbench\" or \"aloha-hdf5\" (MCAP episodes and LeRobot datasets carry their own times)"
                        .into(),
                )
                .into());
            }
            if !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0) {
                return Err(bad(format!("dataset.fps = {fps}: 0 < fps ≤ 10000 expected")).into());
            }
        }
        file.output.video_codec().map_err(|e| bad(e.to_string()))?;
        for (name, v) in [
            ("data_files_size_in_mb", file.output.data_files_size_in_mb),
            ("video_files_size_in_mb", file.output.video_files_size_in_mb),
        ] {
            if let Some(mb) = v {
                if !(mb.is_finite() && mb > 0.0 && mb <= 1e6) {
                    return Err(bad(format!("output.{name} = {mb}: 0 < MB ≤ 1e6 expected")).into());
                }
            }
        }
        if let Some(d) = &file.dataset {
            let uncalibrated =
                format == DatasetFormat::AlohaHdf5 || format == DatasetFormat::Lerobot;
            let either =
                d.arm_order != Default::default() || d.goal.is_some() || !d.cameras.is_empty();
            if either && !uncalibrated {
                return Err(bad(format!(
                    "dataset.arm_order, goal and cameras are for format = \"aloha-hdf5\" or \"lerobot\" (this dataset is {})",
                    format.name()
                ))
                .into());
            }
            if (d.jpeg_channels != Default::default() || d.depth_scale_m.is_some())
                && format != DatasetFormat::AlohaHdf5
            {
                return Err(bad(format!(
                    "dataset.jpeg_channels and depth_scale_m are for format = \"aloha-hdf5\" (this dataset is {})",
                    format.name()
                ))
                .into());
            }
            if (d.state_feature.is_some() || d.action_feature.is_some())
                && format != DatasetFormat::Lerobot
            {
                return Err(bad(format!(
                    "dataset.state_feature and action_feature are for format = \"lerobot\" (this dataset is {})",
                    format.name()
                ))
                .into());
            }
            if let Some(s) = d.depth_scale_m {
                if !(s.is_finite() && s > 0.0) {
                    return Err(bad(format!("dataset.depth_scale_m = {s}: must be > 0")).into());
                }
            }
            if uncalibrated {
                // the format holds no calibration: every camera taken needs one
                for cam in &file.episode.cameras {
                    let Some(cal) = d.cameras.get(&cam.name) else {
                        return Err(bad(format!(
                            "camera `{}` has no calibration: {} datasets hold none, so each camera of [[episode.cameras]] needs a [dataset.cameras.{}] table (fx, fy or fovy_deg; position; look_at or quaternion_xyzw)",
                            cam.name, format.name(), cam.name
                        ))
                        .into());
                    };
                    // the intrinsics and pose, checked at a nominal size (the frames give the real one)
                    cal.camera(&cam.name, 640, 480)
                        .map_err(|e| bad(format!("dataset.cameras.{}: {e}", cam.name)))?;
                }
                if let Some(extra) = d
                    .cameras
                    .keys()
                    .find(|k| !file.episode.cameras.iter().any(|c| &c.name == *k))
                {
                    return Err(bad(format!(
                        "dataset.cameras.{extra}: no such camera in [[episode.cameras]] (known: {})",
                        file.episode
                            .cameras
                            .iter()
                            .map(|c| c.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ))
                    .into());
                }
            }
        }
        let e = &file.episode;
        for (side, joints) in [(Side::Left, &e.left_joints), (Side::Right, &e.right_joints)] {
            let arm = rig.arm(side);
            if joints.len() + 1 != arm.model.nq() {
                return Err(bad(format!(
                    "episode.{s}_joints + {s}_gripper_joint name {} joints, the {s} arm model ({}) has {}: {}",
                    joints.len() + 1,
                    arm.model.path().display(),
                    arm.model.nq(),
                    arm.data_joint_names.join(", "),
                    s = side.name()
                ))
                .into());
            }
        }
        let joints = JointMap::from_names(
            &rig,
            [
                (&e.left_joints, &e.left_gripper_joint),
                (&e.right_joints, &e.right_gripper_joint),
            ],
        )
        .map_err(bad)?;
        Ok(Task {
            path: path.to_path_buf(),
            file,
            text,
            rig,
            dataset,
            format,
            joints,
        })
    }

    /// The rig placed for an episode: each arm's base is the episode's `/tf_static` pose of the arm's
    /// `base_frame` when the bag has it, else the config's `world_from_base`. When both exist and
    /// differ by more than 1 mm or 1 mrad, `base_from` decides, and without it the episode is refused
    /// (the error names both values). An arm with neither is refused too.
    pub fn rig_for(&self, meta: &EpisodeMeta) -> Result<Rig, UsageError> {
        let mut rig = self.rig.clone();
        let world = &self.file.episode.world_frame;
        let file = meta
            .source
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "the episode".into());
        for side in Side::BOTH {
            let arm = match side {
                Side::Left => &mut rig.left,
                Side::Right => &mut rig.right,
            };
            let from_bag = meta.world_from(world, &arm.base_frame).ok().map(|iso| {
                crate::robot::Pose::from_parts(iso.translation, iso.rotation.to_rotation_matrix())
            });
            let s = side.name();
            match (from_bag, arm.base_configured) {
                (None, false) => {
                    return Err(UsageError(format!(
                        "config {}: rig.{s}.world_from_base is not set and {file} has no /tf_static transform {world} -> {} (set rig.{s}.world_from_base, or rig.{s}.base_frame to the base's frame in the bag){}",
                        self.path.display(),
                        arm.base_frame,
                        meta.provenance
                            .get(&format!("{s}_base_fit"))
                            .map(|why| format!("; the base from the recorded gripper poses: {why}"))
                            .unwrap_or_default()
                    )))
                }
                (None, true) => {}
                (Some(bag), false) => arm.world_from_base = bag,
                (Some(bag), true) => {
                    let config = arm.world_from_base;
                    let dp = (bag.translation.vector - config.translation.vector).norm();
                    let dr = crate::robot::log3_angle(&(bag.rotation.inverse() * config.rotation));
                    if dp > 1e-3 || dr > 1e-3 {
                        match arm.base_from {
                            Some(BaseFrom::Bag) => arm.world_from_base = bag,
                            Some(BaseFrom::Config) => {}
                            None => {
                                return Err(UsageError(format!(
                                    "config {}: rig.{s}.world_from_base {} disagrees with {file}'s /tf_static {world} -> {} {} ({:.1} mm, {:.1} mrad apart): set rig.{s}.base_from = \"config\" or \"bag\"{}",
                                    self.path.display(),
                                    describe_pose(&config),
                                    arm.base_frame,
                                    describe_pose(&bag),
                                    dp * 1e3,
                                    dr * 1e3,
                                    meta.provenance
                                        .get(&format!("{s}_base_fit"))
                                        .map(|fit| format!(" (the bag's base is fitted from the recorded gripper poses: {fit})"))
                                        .unwrap_or_default()
                                )))
                            }
                        }
                    } else {
                        arm.world_from_base = bag;
                    }
                }
            }
        }
        Ok(rig)
    }

    /// A path of the config (a model directory, …) resolved against the config's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() {
            path.to_path_buf()
        } else {
            self.path.parent().unwrap_or(Path::new(".")).join(path)
        }
    }

    /// The dataset's path; a config without one is a usage error naming the config.
    pub fn dataset_path(&self) -> Result<&Path, UsageError> {
        self.dataset.as_deref().ok_or_else(|| {
            UsageError(format!(
                "config {}: missing [dataset] path",
                self.path.display()
            ))
        })
    }

    /// Steps per second of an `rlbench` dataset (`[dataset] fps`, default 20).
    pub fn rlbench_fps(&self) -> f64 {
        self.file
            .dataset
            .as_ref()
            .and_then(|d| d.fps)
            .unwrap_or(20.0)
    }

    /// How the episodes of an `aloha-hdf5` dataset become ropa's episodes.
    pub fn aloha_options(&self) -> crate::dataset::aloha::EpisodeOptions {
        let d = self.file.dataset.as_ref();
        crate::dataset::aloha::EpisodeOptions {
            fps: d.and_then(|d| d.fps).unwrap_or(50.0),
            arm_order: d.map(|d| d.arm_order).unwrap_or_default(),
            jpeg_channels: d.map(|d| d.jpeg_channels).unwrap_or_default(),
            depth_scale_m: d.and_then(|d| d.depth_scale_m).unwrap_or(1e-3),
            layout: self.file.episode.clone(),
            calibration: d.map(|d| d.cameras.clone()).unwrap_or_default(),
            language_goal: d.and_then(|d| d.goal.clone()),
        }
    }

    /// How the episodes of a `lerobot` dataset become ropa's episodes.
    pub fn lerobot_options(&self) -> crate::dataset::lerobot::EpisodeOptions {
        let d = self.file.dataset.as_ref();
        crate::dataset::lerobot::EpisodeOptions {
            state_key: d
                .and_then(|d| d.state_feature.clone())
                .unwrap_or_else(|| "observation.state".into()),
            action_key: d
                .and_then(|d| d.action_feature.clone())
                .unwrap_or_else(|| "action".into()),
            arm_order: d.map(|d| d.arm_order).unwrap_or_default(),
            layout: self.file.episode.clone(),
            calibration: d.map(|d| d.cameras.clone()).unwrap_or_default(),
            language_goal: d.and_then(|d| d.goal.clone()),
        }
    }

    /// The episode files of an `aloha-hdf5` dataset, in order.
    pub fn hdf5_files(&self) -> anyhow::Result<Vec<PathBuf>> {
        let path = self.dataset_path()?;
        crate::dataset::aloha::episode_files(path).map_err(|e| {
            UsageError(format!("config {}: dataset.path: {e}", self.path.display())).into()
        })
    }

    /// The episode folders of an `rlbench` dataset, in order.
    pub fn episode_dirs(&self) -> anyhow::Result<Vec<PathBuf>> {
        let path = self.dataset_path()?;
        crate::dataset::rlbench::episode_dirs(path).map_err(|e| {
            UsageError(format!("config {}: dataset.path: {e}", self.path.display())).into()
        })
    }

    /// The episode files of an MCAP dataset, sorted by name (an `rlbench` dataset is refused: the
    /// jobs that take one convert it themselves; `ropa convert` makes MCAP episodes of it).
    pub fn episode_files(&self) -> anyhow::Result<Vec<PathBuf>> {
        let path = self.dataset_path()?;
        if self.format == DatasetFormat::Lerobot {
            return Err(UsageError(format!(
                "config {}: dataset {} is a LeRobot dataset: `ropa augment` takes it; for this command convert its episodes first (`ropa convert --config TASK.toml --in DATASET_DIR --episode N --out FILE.mcap`)",
                self.path.display(),
                path.display()
            ))
            .into());
        }
        if self.format == DatasetFormat::AlohaHdf5 {
            return Err(UsageError(format!(
                "config {}: dataset {} is ACT/ALOHA HDF5 episodes: `ropa augment`, `export-pairs` and `train-controlnet` take them; for this command convert them first (`ropa convert --config TASK.toml --in FILE.hdf5 --out FILE.mcap`)",
                self.path.display(),
                path.display()
            ))
            .into());
        }
        if self.format == DatasetFormat::Rlbench {
            return Err(UsageError(format!(
                "config {}: dataset {} is RLBench episode folders: `ropa augment`, `export-pairs` and `train-controlnet` take them; for this command convert them first (`ropa convert --in EPISODE_DIR --out FILE.mcap`)",
                self.path.display(),
                path.display()
            ))
            .into());
        }
        if path.is_file() {
            return Ok(vec![path.to_path_buf()]);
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

/// Does the folder `dir` hold a file with this extension?
fn has_extension(dir: &Path, ext: &str) -> bool {
    std::fs::read_dir(dir).is_ok_and(|it| {
        it.flatten()
            .any(|e| e.path().extension().is_some_and(|x| x == ext))
    })
}

/// A pose as `xyz [..] rpy [..]` (metres, radians) for messages.
fn describe_pose(p: &crate::robot::Pose) -> String {
    let (r, pi, y) = p.rotation.euler_angles();
    let t = p.translation.vector;
    format!(
        "xyz [{:.4}, {:.4}, {:.4}] rpy [{:.4}, {:.4}, {:.4}]",
        t.x, t.y, t.z, r, pi, y
    )
}

/// A TOML error on one line: `, line L column C: message` (the library's own text spans several
/// lines with a snippet of the file).
pub fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
            format!(", line {line} column {column}: {message}")
        }
        None => format!(": {message}"),
    }
}

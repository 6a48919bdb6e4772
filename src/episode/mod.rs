//! Episodes in and out: a typed [`Episode`] independent of the file format, and its ROS 2 MCAP
//! reader ([`EpisodeReader`]) and writer ([`EpisodeWriter`]).
//!
//! # Conventions
//! - Times are MCAP log times in nanoseconds (rosbag2: receive time). A step's time is the log time
//!   of its reference-topic message ([`EpisodeConfig::reference_topic`]).
//! - `world_from_camera` maps points in the camera's optical frame to the world frame
//!   (`p_in_world = world_from_camera * p_in_camera`); camera axes are OpenCV's (x right, y down,
//!   z forward). It is composed from `/tf_static`, where each `TransformStamped` is
//!   `parent_from_child` (`header.frame_id` = parent) with quaternion order `[x, y, z, w]`.
//! - RGB images are row-major `H × W × 3` u8. Depth is row-major `H × W` f32 metres, and **NaN is
//!   the only invalid value**: 16UC1 zeros and 32FC1 zeros / non-finite values read as NaN; the
//!   writer stores NaN as 0 in 16UC1.
//! - Joint positions in rad (or m), velocities in rad/s, efforts in N m, in the order of the
//!   config's `left_joints` / `right_joints`; `velocity` / `effort` are empty when the bag has none.
//!   Joint names live once in [`EpisodeMeta::arms`], not in every step.
//!
//! # Memory
//! Reading is two passes: [`EpisodeReader::open`] reads the summary and the message indexes (a few
//! bytes per message) and plans every step; [`EpisodeReader::steps`] then decodes chunks on worker
//! threads, in file order, a bounded number ahead, so peak memory does not grow with file size.
//! Files are read with positioned reads rather than a memory map: the crate forbids `unsafe`, and a
//! map of a file truncated underneath us would crash the process instead of returning an error.
//!
//! This module must not import `render` or `synth`.

pub mod cdr;
pub mod config;
mod container;
mod inspect;
pub mod msgs;
mod reader;
pub mod rewrite;
mod writer;

use std::collections::BTreeMap;
use std::path::PathBuf;

pub use config::{CameraConfig, ConfigError, EpisodeConfig, OnMissing, TopicsConfig};
pub use inspect::{inspect_file, CameraSummary, Damage, Inspection, TopicSummary};
pub use reader::read_metadata;
pub use reader::{read_episode, EpisodeReader, ReadReport, StepMessage, Steps, StreamRole};
pub use writer::{write_episode, DepthEncoding, EpisodeWriter, WriteOptions, WriteReport};

/// Version of the [`Episode`] model and of the metadata ropa writes (`ropa.episode` record).
pub const EPISODE_FORMAT_VERSION: u32 = 1;

/// Camera model and pose, constant over an episode (the one camera type, [`crate::camera`]).
pub use crate::camera::{Camera, Mount};

/// Joint names of one arm.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArmInfo {
    /// Arm joints, base to tip.
    pub joints: Vec<String>,
    /// The gripper joint.
    pub gripper_joint: String,
}

/// Everything about an episode but its steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// Format version ([`EPISODE_FORMAT_VERSION`] for files ropa did not write).
    pub format_version: u32,
    /// Language goal, if the file has one.
    pub language_goal: Option<String>,
    /// Left and right arm.
    pub arms: [ArmInfo; 2],
    /// Cameras, in config order.
    pub cameras: Vec<Camera>,
    /// Free-form provenance (`ropa.provenance` metadata; values may hold JSON).
    pub provenance: BTreeMap<String, String>,
    /// Where the episode came from.
    pub source: Option<PathBuf>,
    /// The static transforms of the file (`/tf_static`): child frame → (parent frame,
    /// `parent_from_child`). Empty for episodes that were not read from a file.
    pub tf_static: BTreeMap<String, (String, nalgebra::Isometry3<f64>)>,
}

impl EpisodeMeta {
    /// `world_from_frame` composed from [`EpisodeMeta::tf_static`] (`world` is the config's world
    /// frame); the error says where the chain breaks.
    pub fn world_from(&self, world: &str, frame: &str) -> Result<nalgebra::Isometry3<f64>, String> {
        reader::compose_tf(&self.tf_static, world, frame)
    }
}

/// The commanded target of one arm.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArmAction {
    /// Target joint positions, in arm joint order.
    pub joint_positions: Vec<f64>,
    /// Gripper command.
    pub gripper: f64,
}

/// The state of one arm at a step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArmState {
    /// Joint positions.
    pub positions: Vec<f64>,
    /// Joint velocities (empty when not recorded).
    pub velocities: Vec<f64>,
    /// Joint efforts (empty when not recorded).
    pub efforts: Vec<f64>,
    /// Gripper joint position.
    pub gripper_position: f64,
    /// The action at this step.
    pub action: ArmAction,
}

/// Row-major `height × width × 3` RGB: the one colour image type of ropa (the `image` crate's, so
/// decoding, rendering, synthesis and PNG output share it without conversions).
pub type RgbImage = image::RgbImage;

/// Row-major `height × width` depth in metres, NaN where invalid.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DepthImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width * height` values.
    pub metres: Vec<f32>,
}

/// One camera's images at a step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraFrame {
    /// Colour.
    pub rgb: RgbImage,
    /// Depth registered to the colour image.
    pub depth: DepthImage,
}

/// One time step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Step {
    /// Log time of the reference message (ns).
    pub time_ns: u64,
    /// Left arm.
    pub left: ArmState,
    /// Right arm.
    pub right: ArmState,
    /// One frame per camera, in [`EpisodeMeta::cameras`] order.
    pub cameras: Vec<CameraFrame>,
}

/// A whole episode in memory (small episodes, tests); use [`EpisodeReader::steps`] to stream.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Metadata.
    pub meta: EpisodeMeta,
    /// Steps in time order.
    pub steps: Vec<Step>,
}

/// Errors of the episode module; each names the file and, where it applies, the topic, the log
/// time and the field.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// I/O on a file.
    #[error("{file}: {what}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// What was being done.
        what: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP container is damaged or not MCAP.
    #[error("{file}: {what}")]
    Mcap {
        /// The file.
        file: PathBuf,
        /// What is wrong and where (byte offset, record).
        what: String,
    },
    /// The invalid configuration.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// A topic the config names is not in the file.
    #[error("{file}: topic {topic} ({role}) is not in the file")]
    MissingTopic {
        /// The file.
        file: PathBuf,
        /// The topic.
        topic: String,
        /// Which config field names it.
        role: String,
    },
    /// A topic has a schema ropa cannot read.
    #[error("{file}: topic {topic}: {what}")]
    Schema {
        /// The file.
        file: PathBuf,
        /// The topic.
        topic: String,
        /// What is unsupported.
        what: String,
    },
    /// A message that cannot be decoded.
    #[error("{file}: topic {topic}, log time {log_time_ns} ns: {source}")]
    Cdr {
        /// The file.
        file: PathBuf,
        /// The topic.
        topic: String,
        /// Log time of the message.
        log_time_ns: u64,
        /// The cause.
        source: cdr::CdrError,
    },
    /// A message that decodes but holds invalid data (NaN, wrong size, missing joint).
    #[error("{file}: topic {topic}, log time {log_time_ns} ns, field {field}: {what}")]
    BadMessage {
        /// The file.
        file: PathBuf,
        /// The topic.
        topic: String,
        /// Log time of the message.
        log_time_ns: u64,
        /// The field at fault.
        field: String,
        /// What is wrong.
        what: String,
    },
    /// No message within the tolerance for a step.
    #[error("{file}: topic {topic} has no message within {tolerance_ms} ms of step time {time_ns} ns (nearest: {nearest})")]
    MissingMatch {
        /// The file.
        file: PathBuf,
        /// The topic.
        topic: String,
        /// Step time.
        time_ns: u64,
        /// The tolerance.
        tolerance_ms: f64,
        /// Description of the nearest message, if any.
        nearest: String,
    },
    /// Camera pose not found in tf_static.
    #[error("{file}: {topic}: no transform chain from {world} to camera frame {frame}: {what}")]
    Transform {
        /// The file.
        file: PathBuf,
        /// The tf topic.
        topic: String,
        /// World frame.
        world: String,
        /// Camera frame.
        frame: String,
        /// Where the chain breaks.
        what: String,
    },
    /// The writer refuses the target path.
    #[error("{file}: {what}")]
    Refused {
        /// The target.
        file: PathBuf,
        /// Why.
        what: String,
    },
    /// The data handed to the writer is inconsistent.
    #[error("{file}: step {step}: {what}")]
    BadStep {
        /// The target.
        file: PathBuf,
        /// Index of the step.
        step: usize,
        /// What is inconsistent.
        what: String,
    },
}

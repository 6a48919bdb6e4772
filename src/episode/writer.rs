//! The MCAP writer: ROS 2 messages with rosbag2's schema texts, zstd chunks, message indexes and a
//! summary, metadata records for the goal and the provenance, into any seekable sink (files are
//! written atomically by `crate::task::atomic`).

use std::collections::{BTreeMap, HashMap};
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use super::msgs::{self, names, CameraInfoMsg, Header, JointStateMsg, TfMessage, Time};
use super::reader::{META_EPISODE, META_PROVENANCE};
use super::{
    ArmState, Episode, EpisodeConfig, EpisodeError, EpisodeMeta, Step, EPISODE_FORMAT_VERSION,
};

/// How depth is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DepthEncoding {
    /// `16UC1` millimetres, rounded; NaN (invalid) as 0; above 65.535 m is an error.
    #[default]
    Millimetres16,
    /// `32FC1` metres, NaN kept.
    Metres32,
}

impl DepthEncoding {
    /// The value a reader gets back for `metres` written in this encoding (the writer refuses values
    /// that do not fit; for those this is only the clamped value).
    pub fn stored(self, metres: f32) -> f32 {
        match self {
            DepthEncoding::Millimetres16 => super::reader::millimetres(to_millimetres(metres)),
            DepthEncoding::Metres32 => super::reader::float_metre(metres),
        }
    }
}

/// 16UC1 millimetres of a depth in metres (NaN: 0, no reading).
fn to_millimetres(metres: f32) -> u16 {
    if metres.is_nan() {
        0
    } else {
        (metres * 1000.0).round() as u16
    }
}

/// Writer options.
#[derive(Debug, Clone)]
pub struct WriteOptions {
    /// Target uncompressed chunk size in bytes.
    pub chunk_size: u64,
    /// zstd level (0: the library default, 3).
    pub compression_level: u32,
    /// Depth encoding.
    pub depth: DepthEncoding,
    /// Also write the metadata's static transforms that are not cameras' ([`EpisodeMeta::tf_static`]:
    /// arm bases, say) into `/tf_static`; by default only each camera's pose is written.
    pub static_transforms: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            chunk_size: 8 << 20,
            compression_level: 0,
            depth: DepthEncoding::Millimetres16,
            static_transforms: false,
        }
    }
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteReport {
    /// The final path.
    pub path: PathBuf,
    /// Steps written.
    pub steps: usize,
    /// Messages written.
    pub messages: u64,
    /// File size in bytes.
    pub bytes: u64,
}

struct Channels {
    joints: [u16; 2],
    joints_shared: bool,
    action: [u16; 2],
    action_shared: bool,
    image: Vec<u16>,
    depth: Vec<u16>,
    info: Vec<u16>,
    tf: u16,
    goal: u16,
}

/// Writes one episode into a sink (a file being written atomically, a buffer); `path` names it in
/// errors. Where the bytes end up, and when the file becomes final, is the caller's business
/// (`crate::task::atomic`).
pub struct EpisodeWriter<W: Write + Seek> {
    path: PathBuf,
    writer: Option<mcap::Writer<W>>,
    config: EpisodeConfig,
    meta: EpisodeMeta,
    options: WriteOptions,
    channels: Channels,
    sequence: HashMap<u16, u32>,
    steps: usize,
    messages: u64,
    buf: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for EpisodeWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("path", &self.path)
            .field("steps", &self.steps)
            .finish()
    }
}

/// Write a whole episode into `sink`; returns the sink (for the caller to commit) and the counts.
pub fn write_episode<W: Write + Seek>(
    sink: W,
    path: &Path,
    config: &EpisodeConfig,
    episode: &Episode,
    options: &WriteOptions,
) -> Result<(W, WriteReport), EpisodeError> {
    let mut w = EpisodeWriter::new(sink, path, config, &episode.meta, options)?;
    for step in &episode.steps {
        w.write_step(step)?;
    }
    w.finish()
}

impl<W: Write + Seek> EpisodeWriter<W> {
    /// Start writing into `sink` (`path` names it in errors). Topics come from `config`; `meta` gives
    /// the cameras, arms, goal and provenance.
    pub fn new(
        sink: W,
        path: &Path,
        config: &EpisodeConfig,
        meta: &EpisodeMeta,
        options: &WriteOptions,
    ) -> Result<Self, EpisodeError> {
        config.validate()?;
        if meta.cameras.len() != config.cameras.len() {
            return Err(EpisodeError::Refused {
                file: path.to_owned(),
                what: format!(
                    "episode has {} cameras, the config {}",
                    meta.cameras.len(),
                    config.cameras.len()
                ),
            });
        }
        let mut this = Self {
            path: path.to_owned(),
            writer: None,
            config: config.clone(),
            meta: meta.clone(),
            options: options.clone(),
            channels: Channels {
                joints: [0; 2],
                joints_shared: false,
                action: [0; 2],
                action_shared: false,
                image: Vec::new(),
                depth: Vec::new(),
                info: Vec::new(),
                tf: 0,
                goal: 0,
            },
            sequence: HashMap::new(),
            steps: 0,
            messages: 0,
            buf: Vec::new(),
        };
        let opts = mcap::WriteOptions::new()
            .profile("ros2")
            .library(format!("ropa {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.compression_level)
            .chunk_size(Some(options.chunk_size));
        let writer = opts.create(sink).map_err(|e| this.mcap_error(e))?;
        this.writer = Some(writer);
        this.setup()?;
        Ok(this)
    }

    fn mcap_error(&self, e: mcap::McapError) -> EpisodeError {
        EpisodeError::Mcap {
            file: self.path.clone(),
            what: format!("writing: {}", super::container::mcap_text(&e)),
        }
    }

    fn setup(&mut self) -> Result<(), EpisodeError> {
        let mut schema_ids = HashMap::new();
        let mut channel = |this: &mut Self, topic: &str, ty: &str| -> Result<u16, EpisodeError> {
            let w = this.writer.as_mut().ok_or_else(|| EpisodeError::Refused {
                file: this.path.clone(),
                what: "writer already finished".into(),
            })?;
            let schema = match schema_ids.get(ty) {
                Some(&id) => id,
                None => {
                    let text = msgs::schema_text(ty).unwrap_or_default();
                    let id = w.add_schema(ty, "ros2msg", text.as_bytes()).map_err(|e| {
                        EpisodeError::Mcap {
                            file: this.path.clone(),
                            what: format!("writing: {}", super::container::mcap_text(&e)),
                        }
                    })?;
                    schema_ids.insert(ty.to_owned(), id);
                    id
                }
            };
            w.add_channel(schema, topic, "cdr", &BTreeMap::new())
                .map_err(|e| EpisodeError::Mcap {
                    file: this.path.clone(),
                    what: format!("writing: {}", super::container::mcap_text(&e)),
                })
        };
        let t = self.config.topics.clone();
        let js = channel(self, &t.left_joint_states, names::JOINT_STATE)?;
        self.channels.joints_shared = t.left_joint_states == t.right_joint_states;
        self.channels.joints = [
            js,
            if self.channels.joints_shared {
                js
            } else {
                channel(self, &t.right_joint_states, names::JOINT_STATE)?
            },
        ];
        let act = channel(self, &t.left_action, names::JOINT_STATE)?;
        self.channels.action_shared = t.left_action == t.right_action;
        self.channels.action = [
            act,
            if self.channels.action_shared {
                act
            } else {
                channel(self, &t.right_action, names::JOINT_STATE)?
            },
        ];
        for cam in self.config.cameras.clone() {
            let id = channel(self, &cam.image, names::IMAGE)?;
            self.channels.image.push(id);
            let id = channel(self, &cam.depth, names::IMAGE)?;
            self.channels.depth.push(id);
            let id = channel(self, &cam.camera_info, names::CAMERA_INFO)?;
            self.channels.info.push(id);
        }
        self.channels.tf = channel(self, &t.tf_static, names::TF_MESSAGE)?;
        self.channels.goal = channel(self, &t.goal, names::STRING)?;

        let mut episode = BTreeMap::new();
        episode.insert(
            "format_version".to_owned(),
            EPISODE_FORMAT_VERSION.to_string(),
        );
        if let Some(goal) = &self.meta.language_goal {
            episode.insert("language_goal".to_owned(), goal.clone());
        }
        episode.insert(
            "writer".to_owned(),
            format!("ropa {}", env!("CARGO_PKG_VERSION")),
        );
        let mut provenance = self.meta.provenance.clone();
        provenance
            .entry("ropa_version".to_owned())
            .or_insert_with(|| env!("CARGO_PKG_VERSION").to_owned());
        for (name, metadata) in [(META_EPISODE, episode), (META_PROVENANCE, provenance)] {
            let record = Metadata {
                name: name.to_owned(),
                metadata,
            };
            let result = self
                .writer
                .as_mut()
                .map(|w| w.write_metadata(&record))
                .transpose();
            result.map_err(|e| self.mcap_error(e))?;
        }
        Ok(())
    }

    fn write(&mut self, channel: u16, time: u64, data: &[u8]) -> Result<(), EpisodeError> {
        let seq = self.sequence.entry(channel).or_insert(0);
        *seq = seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: time,
            publish_time: time,
        };
        let result = match self.writer.as_mut() {
            Some(w) => w.write_to_known_channel(&header, data),
            None => Ok(()),
        };
        result.map_err(|e| self.mcap_error(e))?;
        self.messages += 1;
        Ok(())
    }

    fn bad_step(&self, what: String) -> EpisodeError {
        EpisodeError::BadStep {
            file: self.path.clone(),
            step: self.steps,
            what,
        }
    }

    fn check_arm(&self, arm: &ArmState, a: usize) -> Result<(), EpisodeError> {
        let n = self.meta.arms[a].joints.len();
        let side = if a == 0 { "left" } else { "right" };
        let ok = arm.positions.len() == n
            && arm.action.joint_positions.len() == n
            && (arm.velocities.is_empty() || arm.velocities.len() == n)
            && (arm.efforts.is_empty() || arm.efforts.len() == n);
        if !ok {
            return Err(self.bad_step(format!(
                "{side} arm: {n} joints but {} positions, {} velocities, {} efforts, {} action targets",
                arm.positions.len(),
                arm.velocities.len(),
                arm.efforts.len(),
                arm.action.joint_positions.len()
            )));
        }
        Ok(())
    }

    fn joint_msg(&self, time: u64, arms: &[usize]) -> JointStateMsg {
        let mut m = JointStateMsg {
            header: Header {
                stamp: Time::from_ns(time),
                frame_id: String::new(),
            },
            ..Default::default()
        };
        let _ = time;
        for &a in arms {
            let info = &self.meta.arms[a];
            m.name.extend(info.joints.iter().cloned());
            if !info.gripper_joint.is_empty() {
                m.name.push(info.gripper_joint.clone());
            }
        }
        m
    }

    /// Write an extra MCAP Metadata record (e.g. a scene description) into the file; `name` must
    /// differ from ropa's own records (`ropa.episode`, `ropa.provenance`).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), EpisodeError> {
        if name == META_EPISODE || name == META_PROVENANCE {
            return Err(EpisodeError::Refused {
                file: self.path.clone(),
                what: format!("metadata record name {name:?} is reserved"),
            });
        }
        let record = Metadata {
            name: name.to_owned(),
            metadata,
        };
        let result = self
            .writer
            .as_mut()
            .map(|w| w.write_metadata(&record))
            .transpose();
        result.map_err(|e| self.mcap_error(e))?;
        Ok(())
    }

    /// Append one step (its time must not go backwards).
    pub fn write_step(&mut self, step: &Step) -> Result<(), EpisodeError> {
        self.check_arm(&step.left, 0)?;
        self.check_arm(&step.right, 1)?;
        if step.cameras.len() != self.meta.cameras.len() {
            return Err(self.bad_step(format!(
                "{} camera frames for {} cameras",
                step.cameras.len(),
                self.meta.cameras.len()
            )));
        }
        let t = step.time_ns;
        if self.steps == 0 {
            self.write_static(t)?;
        }
        let arms = [&step.left, &step.right];
        // joint states
        let groups: Vec<Vec<usize>> = if self.channels.joints_shared {
            vec![vec![0, 1]]
        } else {
            vec![vec![0], vec![1]]
        };
        for g in &groups {
            let mut m = self.joint_msg(t, g);
            let all_vel = g.iter().all(|&a| !arms[a].velocities.is_empty());
            let all_eff = g.iter().all(|&a| !arms[a].efforts.is_empty());
            for &a in g {
                let arm = arms[a];
                let gripper = !self.meta.arms[a].gripper_joint.is_empty();
                m.position.extend_from_slice(&arm.positions);
                if gripper {
                    m.position.push(arm.gripper_position);
                }
                if all_vel {
                    m.velocity.extend_from_slice(&arm.velocities);
                    if gripper {
                        m.velocity.push(0.0);
                    }
                }
                if all_eff {
                    m.effort.extend_from_slice(&arm.efforts);
                    if gripper {
                        m.effort.push(0.0);
                    }
                }
            }
            let data = m.encode();
            self.write(self.channels.joints[g[0]], t, &data)?;
        }
        let groups: Vec<Vec<usize>> = if self.channels.action_shared {
            vec![vec![0, 1]]
        } else {
            vec![vec![0], vec![1]]
        };
        for g in &groups {
            let mut m = self.joint_msg(t, g);
            for &a in g {
                m.position
                    .extend_from_slice(&arms[a].action.joint_positions);
                if !self.meta.arms[a].gripper_joint.is_empty() {
                    m.position.push(arms[a].action.gripper);
                }
            }
            let data = m.encode();
            self.write(self.channels.action[g[0]], t, &data)?;
        }
        for c in 0..step.cameras.len() {
            self.write_camera(step, c)?;
        }
        self.steps += 1;
        Ok(())
    }

    fn write_static(&mut self, t: u64) -> Result<(), EpisodeError> {
        let world = &self.config.world_frame;
        // each camera's pose, then the other static transforms of the metadata (arm bases)
        // a mounted camera (a wrist camera) hangs from its arm's TCP frame
        let mounts: Vec<String> = self
            .meta
            .cameras
            .iter()
            .map(|c| c.mount.as_ref().map(|m| m.frame()).unwrap_or_default())
            .collect();
        let cameras = self
            .meta
            .cameras
            .iter()
            .zip(&mounts)
            .map(|(c, frame)| match &c.mount {
                Some(m) => (frame, &c.frame_id, &m.tcp_from_camera),
                None => (world, &c.frame_id, &c.world_from_camera),
            });
        let others = self
            .meta
            .tf_static
            .iter()
            .filter(|_| self.options.static_transforms)
            .filter(|(child, _)| !self.meta.cameras.iter().any(|c| &c.frame_id == *child))
            .map(|(child, (parent, iso))| (parent, child, iso));
        let tf = TfMessage {
            transforms: cameras
                .chain(others)
                .map(|(parent, child, iso)| {
                    let p = iso.translation.vector;
                    let q = iso.rotation.coords; // [x, y, z, w]
                    msgs::TransformStampedMsg {
                        header: Header {
                            stamp: Time::from_ns(t),
                            frame_id: parent.clone(),
                        },
                        child_frame_id: child.clone(),
                        translation: [p.x, p.y, p.z],
                        rotation: [q.x, q.y, q.z, q.w],
                    }
                })
                .collect(),
        };
        let data = tf.encode();
        self.write(self.channels.tf, t, &data)?;
        if let Some(goal) = self.meta.language_goal.clone() {
            let data = msgs::encode_string(&goal);
            self.write(self.channels.goal, t, &data)?;
        }
        Ok(())
    }

    fn write_camera(&mut self, step: &Step, c: usize) -> Result<(), EpisodeError> {
        let t = step.time_ns;
        let cam = self.meta.cameras[c].clone();
        let frame = &step.cameras[c];
        let (w, h) = (cam.width, cam.height);
        let n = w as usize * h as usize;
        if frame.rgb.dimensions() != (w, h) {
            return Err(self.bad_step(format!(
                "camera {}: rgb is {}x{}, camera is {w}x{h}",
                cam.name,
                frame.rgb.width(),
                frame.rgb.height()
            )));
        }
        if (frame.depth.width, frame.depth.height) != (w, h) || frame.depth.metres.len() != n {
            return Err(self.bad_step(format!(
                "camera {}: depth is {}x{} with {} values, camera is {w}x{h}",
                cam.name,
                frame.depth.width,
                frame.depth.height,
                frame.depth.metres.len()
            )));
        }
        let header = Header {
            stamp: Time::from_ns(t),
            frame_id: cam.frame_id.clone(),
        };
        let info = CameraInfoMsg {
            header: header.clone(),
            height: h,
            width: w,
            distortion_model: cam.distortion_model.clone(),
            d: cam.distortion.clone(),
            k: [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            ..Default::default()
        };
        let (image_ch, depth_ch, info_ch) = (
            self.channels.image[c],
            self.channels.depth[c],
            self.channels.info[c],
        );
        let buf = std::mem::take(&mut self.buf);
        let data = msgs::encode_image(buf, &header, h, w, "rgb8", w * 3, |d| {
            d.copy_from_slice(frame.rgb.as_raw())
        });
        self.write(image_ch, t, &data)?;
        let data = match self.options.depth {
            DepthEncoding::Millimetres16 => {
                if let Some(v) = frame
                    .depth
                    .metres
                    .iter()
                    .find(|v| !v.is_nan() && !(0.0..=65.535).contains(*v))
                {
                    return Err(self.bad_step(format!(
                        "camera {}: depth {v} m does not fit 16UC1 millimetres",
                        cam.name
                    )));
                }
                msgs::encode_image(data, &header, h, w, "16UC1", w * 2, |d| {
                    for (o, &m) in d.chunks_exact_mut(2).zip(&frame.depth.metres) {
                        o.copy_from_slice(&to_millimetres(m).to_le_bytes());
                    }
                })
            }
            DepthEncoding::Metres32 => {
                msgs::encode_image(data, &header, h, w, "32FC1", w * 4, |d| {
                    for (o, m) in d.chunks_exact_mut(4).zip(&frame.depth.metres) {
                        o.copy_from_slice(&m.to_le_bytes());
                    }
                })
            }
        };
        self.write(depth_ch, t, &data)?;
        self.buf = data;
        let data = info.encode();
        self.write(info_ch, t, &data)
    }

    /// Finish the file (summary section); returns the sink and the counts.
    pub fn finish(mut self) -> Result<(W, WriteReport), EpisodeError> {
        let Some(mut writer) = self.writer.take() else {
            return Err(EpisodeError::Refused {
                file: self.path.clone(),
                what: "writer already finished".into(),
            });
        };
        writer.finish().map_err(|e| self.mcap_error(e))?;
        let mut sink = writer.into_inner();
        let bytes = sink
            .seek(std::io::SeekFrom::End(0))
            .map_err(|source| EpisodeError::Io {
                file: self.path.clone(),
                what: "cannot find the end of the output".into(),
                source,
            })?;
        Ok((
            sink,
            WriteReport {
                path: self.path.clone(),
                steps: self.steps,
                messages: self.messages,
                bytes,
            },
        ))
    }
}

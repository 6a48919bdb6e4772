//! The MCAP reader: plan steps from the message indexes, then decode chunks on worker threads.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;

use mcap::records::{op, ChunkIndex, Record};

use super::container::{decompress_chunk, message_at, parse_chunk, walk_records, McapFile};
use super::msgs::{self, names, CameraInfoMsg, CompressedImageMsg, ImageMsg, JointStateMsg};
use super::{
    ArmAction, ArmInfo, ArmState, Camera, CameraFrame, DepthImage, EpisodeConfig, EpisodeError,
    EpisodeMeta, Mount, OnMissing, RgbImage, Step, EPISODE_FORMAT_VERSION,
};
use super::{Episode, TopicsConfig};

/// Metadata record name ropa writes the episode fields under.
pub(crate) const META_EPISODE: &str = "ropa.episode";
/// Metadata record name of the provenance map.
pub(crate) const META_PROVENANCE: &str = "ropa.provenance";

/// Read the MCAP Metadata record `name` of a file through its summary's metadata index (`None` when
/// the file has no such record): positioned reads of the summary and of that record only, whatever
/// the file's size.
pub fn read_metadata(
    path: &Path,
    name: &str,
) -> Result<Option<BTreeMap<String, String>>, EpisodeError> {
    let file = McapFile::open(path)?;
    let summary = file
        .summary()?
        .ok_or_else(|| file.mcap_error("the file has no summary"))?;
    let mut buf = Vec::new();
    for index in &summary.metadata_indexes {
        if index.name == name {
            return metadata_record(&file, index, &mut buf).map(|(_, m)| Some(m));
        }
    }
    Ok(None)
}

/// The Metadata record a summary index entry points at.
fn metadata_record(
    file: &McapFile,
    index: &mcap::records::MetadataIndex,
    buf: &mut Vec<u8>,
) -> Result<(String, BTreeMap<String, String>), EpisodeError> {
    file.read_into(index.offset, index.length, buf)?;
    match buf
        .get(9..)
        .map(|body| mcap::parse_record(op::METADATA, body))
    {
        Some(Ok(Record::Metadata(m))) => Ok((m.name, m.metadata)),
        _ => Err(file.mcap_error(format!(
            "metadata record {:?} at byte {} is damaged",
            index.name, index.offset
        ))),
    }
}

/// Counts from planning the steps.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ReadReport {
    /// Messages on the reference topic.
    pub reference_messages: usize,
    /// Steps that will be produced.
    pub steps: usize,
    /// Steps dropped for a missing match (`on_missing = "drop"`).
    pub dropped_steps: usize,
    /// The first few drops: `(step time ns, topic)`.
    pub dropped_examples: Vec<(u64, String)>,
}

/// What a stream of an episode holds: an arm's joint states or actions (arm 0 = left, 1 = right), a
/// camera's colour or depth images (index into the cameras).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StreamRole {
    Joints(usize),
    Action(usize),
    Rgb(usize),
    Depth(usize),
}

use StreamRole as Kind;

/// One message a step was made of.
#[derive(Debug, Clone, PartialEq)]
pub struct StepMessage {
    /// Which stream.
    pub role: StreamRole,
    /// Its topic.
    pub topic: String,
    /// The message in the file.
    pub message: crate::episode::rewrite::MessageRef,
    /// Its log time, ns.
    pub log_time_ns: u64,
    /// Some other step was made of this message too (on the same stream).
    pub shared: bool,
}

/// Which streams a reader decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Decode {
    All,
    JointsOnly,
}

impl Decode {
    fn wants(self, kind: Kind) -> bool {
        self == Decode::All || matches!(kind, Kind::Joints(_) | Kind::Action(_))
    }
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    time: u64,
    chunk: u32,
    offset: u64,
}

#[derive(Debug)]
struct Stream {
    kind: Kind,
    topic: String,
    compressed: bool,
    entries: Vec<Entry>,
}

#[derive(Debug)]
struct StepPlan {
    time: u64,
    msgs: Vec<u32>,
    last_task: usize,
}

#[derive(Debug)]
struct Item {
    offset: u64,
    stream: u16,
    entry: u32,
}

#[derive(Debug)]
struct Task {
    chunk: u32,
    items: Vec<Item>,
}

#[derive(Debug)]
struct Shared {
    file: McapFile,
    chunks: Vec<ChunkIndex>,
    streams: Vec<Stream>,
    tasks: Vec<Task>,
    plan: Vec<StepPlan>,
    refcounts: HashMap<(u16, u32), u32>,
    /// Steps made of each (stream, entry).
    uses: HashMap<(u16, u32), u32>,
    decode: Decode,
    arms: [ArmInfo; 2],
    sizes: Vec<(u32, u32)>,
}

#[derive(Debug)]
enum Decoded {
    Joints {
        positions: Vec<f64>,
        velocities: Vec<f64>,
        efforts: Vec<f64>,
        gripper: f64,
    },
    Action(ArmAction),
    Rgb(RgbImage),
    Depth(DepthImage),
}

impl Decoded {
    fn duplicate(&self) -> Self {
        match self {
            Decoded::Joints {
                positions,
                velocities,
                efforts,
                gripper,
            } => Decoded::Joints {
                positions: positions.clone(),
                velocities: velocities.clone(),
                efforts: efforts.clone(),
                gripper: *gripper,
            },
            Decoded::Action(a) => Decoded::Action(a.clone()),
            Decoded::Rgb(i) => Decoded::Rgb(i.clone()),
            Decoded::Depth(d) => Decoded::Depth(d.clone()),
        }
    }
}

/// An MCAP episode opened and planned; [`EpisodeReader::steps`] streams its steps.
#[derive(Debug)]
pub struct EpisodeReader {
    shared: Arc<Shared>,
    meta: EpisodeMeta,
    report: ReadReport,
    threads: usize,
}

/// Read a whole episode into memory (small episodes, tests).
pub fn read_episode(path: &Path, config: &EpisodeConfig) -> Result<Episode, EpisodeError> {
    let reader = EpisodeReader::open(path, config)?;
    let steps = reader.steps()?.collect::<Result<Vec<_>, _>>()?;
    Ok(Episode {
        meta: reader.meta().clone(),
        steps,
    })
}

fn schema_ok(
    file: &McapFile,
    channel: &mcap::Channel<'_>,
    allowed: &[&str],
) -> Result<String, EpisodeError> {
    let err = |what: String| EpisodeError::Schema {
        file: file.path.clone(),
        topic: channel.topic.clone(),
        what,
    };
    if channel.message_encoding != "cdr" {
        return Err(err(format!(
            "message encoding {:?} is not supported (expected \"cdr\")",
            channel.message_encoding
        )));
    }
    let Some(schema) = &channel.schema else {
        return Err(err("channel has no schema".into()));
    };
    if schema.encoding != "ros2msg" {
        return Err(err(format!(
            "schema encoding {:?} is not supported (expected \"ros2msg\")",
            schema.encoding
        )));
    }
    let name = msgs::normalise_type(&schema.name);
    if !allowed.contains(&name.as_str()) {
        return Err(err(format!(
            "schema {:?} is not supported here (expected {})",
            schema.name,
            allowed.join(" or ")
        )));
    }
    Ok(name)
}

impl EpisodeReader {
    /// Open `path`, read its summary and message indexes, match every stream to the reference
    /// topic and read the episode metadata (camera intrinsics and poses, goal, provenance).
    pub fn open(path: &Path, config: &EpisodeConfig) -> Result<Self, EpisodeError> {
        Self::open_with(path, config, Decode::All)
    }

    /// [`EpisodeReader::open`] for the joint states and actions only: steps are planned exactly as
    /// with every stream (the same steps, the same drops), but no image message is decoded and the
    /// steps' camera frames stay empty.
    pub fn open_joints(path: &Path, config: &EpisodeConfig) -> Result<Self, EpisodeError> {
        Self::open_with(path, config, Decode::JointsOnly)
    }

    fn open_with(
        path: &Path,
        config: &EpisodeConfig,
        decode: Decode,
    ) -> Result<Self, EpisodeError> {
        config.validate()?;
        let file = McapFile::open(path)?;
        let summary = file.summary()?.ok_or_else(|| {
            file.mcap_error(
                "no summary section (the writer did not finish): run `ropa inspect` to see what is readable",
            )
        })?;
        let mut chunks = summary.chunk_indexes.clone();
        if chunks.is_empty() && summary.stats.as_ref().is_some_and(|s| s.message_count > 0) {
            return Err(file.mcap_error(
                "messages are not in indexed chunks; ropa needs a chunked MCAP with a summary",
            ));
        }
        chunks.sort_by_key(|c| c.chunk_start_offset);

        let by_topic = |topic: &str| -> Vec<u16> {
            let mut ids: Vec<u16> = summary
                .channels
                .values()
                .filter(|c| c.topic == topic)
                .map(|c| c.id)
                .collect();
            ids.sort_unstable();
            ids
        };
        let require = |topic: &str, role: &str| -> Result<Vec<u16>, EpisodeError> {
            let ids = by_topic(topic);
            if ids.is_empty() {
                return Err(EpisodeError::MissingTopic {
                    file: file.path.clone(),
                    topic: topic.to_owned(),
                    role: role.to_owned(),
                });
            }
            Ok(ids)
        };

        // streams read at every step
        let t: &TopicsConfig = &config.topics;
        let mut specs: Vec<(Kind, String, &str, Vec<u16>)> = vec![
            (
                Kind::Joints(0),
                t.left_joint_states.clone(),
                "topics.left_joint_states",
                Vec::new(),
            ),
            (
                Kind::Joints(1),
                t.right_joint_states.clone(),
                "topics.right_joint_states",
                Vec::new(),
            ),
            (
                Kind::Action(0),
                t.left_action.clone(),
                "topics.left_action",
                Vec::new(),
            ),
            (
                Kind::Action(1),
                t.right_action.clone(),
                "topics.right_action",
                Vec::new(),
            ),
        ];
        for (i, cam) in config.cameras.iter().enumerate() {
            specs.push((Kind::Rgb(i), cam.image.clone(), "cameras.image", Vec::new()));
            specs.push((
                Kind::Depth(i),
                cam.depth.clone(),
                "cameras.depth",
                Vec::new(),
            ));
        }
        let mut streams = Vec::new();
        for (kind, topic, role, _) in specs.iter_mut() {
            let ids = require(topic, role)?;
            let mut compressed = false;
            for id in &ids {
                let Some(ch) = summary.channels.get(id) else {
                    continue;
                };
                let allowed: &[&str] = match kind {
                    Kind::Joints(_) | Kind::Action(_) => &[names::JOINT_STATE],
                    Kind::Rgb(_) => &[names::IMAGE, names::COMPRESSED_IMAGE],
                    Kind::Depth(_) => &[names::IMAGE],
                };
                compressed = schema_ok(&file, ch, allowed)? == names::COMPRESSED_IMAGE;
            }
            streams.push((*kind, topic.clone(), compressed, ids));
        }
        let reference_ids = require(&config.reference_topic, "reference_topic")?;
        let info_ids: Vec<Vec<u16>> = config
            .cameras
            .iter()
            .map(|c| require(&c.camera_info, "cameras.camera_info"))
            .collect::<Result<_, _>>()?;
        for ids in &info_ids {
            for id in ids {
                if let Some(ch) = summary.channels.get(id) {
                    schema_ok(&file, ch, &[names::CAMERA_INFO])?;
                }
            }
        }
        let tf_ids = if config.cameras.is_empty() {
            Vec::new()
        } else {
            require(&t.tf_static, "topics.tf_static")?
        };
        for id in &tf_ids {
            if let Some(ch) = summary.channels.get(id) {
                schema_ok(&file, ch, &[names::TF_MESSAGE])?;
            }
        }
        let goal_ids = by_topic(&t.goal);
        for id in &goal_ids {
            if let Some(ch) = summary.channels.get(id) {
                schema_ok(&file, ch, &[names::STRING])?;
            }
        }

        // pass 1: message indexes
        let mut wanted: HashMap<u16, Vec<Entry>> = HashMap::new();
        for ids in streams
            .iter()
            .map(|s| &s.3)
            .chain(std::iter::once(&reference_ids))
            .chain(info_ids.iter())
            .chain([&tf_ids, &goal_ids])
        {
            for id in ids {
                wanted.insert(*id, Vec::new());
            }
        }
        let mut buf = Vec::new();
        let mut chunk_buf = Vec::new();
        let mut out = Vec::new();
        for (ci, chunk) in chunks.iter().enumerate() {
            let ci = u32::try_from(ci).map_err(|_| file.mcap_error("too many chunks"))?;
            if chunk.message_index_offsets.is_empty() {
                // no message index: decompress the chunk and scan it
                scan_chunk(
                    &file,
                    chunk,
                    &mut chunk_buf,
                    &mut out,
                    |channel, time, offset| {
                        if let Some(v) = wanted.get_mut(&channel) {
                            v.push(Entry {
                                time,
                                chunk: ci,
                                offset,
                            });
                        }
                    },
                )?;
                continue;
            }
            let start = chunk.chunk_start_offset + chunk.chunk_length;
            file.read_into(start, chunk.message_index_length, &mut buf)?;
            let mut bad = None;
            let walked = walk_records(&buf, |rec| {
                if rec.opcode != op::MESSAGE_INDEX {
                    return Ok(true);
                }
                match mcap::parse_record(rec.opcode, rec.body) {
                    Ok(Record::MessageIndex(index)) => {
                        if let Some(v) = wanted.get_mut(&index.channel_id) {
                            v.extend(index.records.iter().map(|e| Entry {
                                time: e.log_time,
                                chunk: ci,
                                offset: e.offset,
                            }));
                        }
                    }
                    Ok(_) | Err(_) => bad = Some(rec.offset),
                }
                Ok(true)
            });
            if walked.is_err() || bad.is_some() {
                return Err(file.mcap_error(format!(
                    "message index of the chunk at byte {} is damaged (at byte {})",
                    chunk.chunk_start_offset,
                    start + bad.unwrap_or_default() as u64
                )));
            }
        }
        for v in wanted.values_mut() {
            v.sort_by_key(|e| (e.time, e.chunk, e.offset));
        }
        let entries_of = |ids: &[u16]| -> Vec<Entry> {
            let mut v: Vec<Entry> = ids
                .iter()
                .filter_map(|id| wanted.get(id))
                .flatten()
                .copied()
                .collect();
            v.sort_by_key(|e| (e.time, e.chunk, e.offset));
            v
        };
        let streams: Vec<Stream> = streams
            .into_iter()
            .map(|(kind, topic, compressed, ids)| Stream {
                kind,
                topic,
                compressed,
                entries: entries_of(&ids),
            })
            .collect();
        let reference = entries_of(&reference_ids);

        // metadata records
        let mut episode_meta = BTreeMap::new();
        let mut provenance = BTreeMap::new();
        for index in &summary.metadata_indexes {
            if index.name != META_EPISODE
                && index.name != META_PROVENANCE
                && index.name != "episode"
            {
                continue;
            }
            let (name, record) = metadata_record(&file, index, &mut buf)?;
            if name == META_PROVENANCE {
                provenance = record;
            } else {
                episode_meta.extend(record);
            }
        }
        let format_version = match episode_meta.get("format_version") {
            Some(v) => v.parse::<u32>().map_err(|_| {
                file.mcap_error(format!(
                    "metadata {META_EPISODE}: format_version {v:?} is not a number"
                ))
            })?,
            None => EPISODE_FORMAT_VERSION,
        };
        if format_version > EPISODE_FORMAT_VERSION {
            return Err(file.mcap_error(format!(
                "episode format version {format_version} is newer than this ropa reads ({EPISODE_FORMAT_VERSION})"
            )));
        }

        let mut single = SingleReader {
            file: &file,
            chunks: &chunks,
            cached: None,
            raw: Vec::new(),
            out: Vec::new(),
        };
        let mut language_goal = episode_meta
            .get("language_goal")
            .or_else(|| episode_meta.get("goal"))
            .cloned();
        if language_goal.is_none() {
            if let Some(e) = entries_of(&goal_ids).first() {
                let data = single.message(e, &t.goal)?;
                language_goal =
                    Some(
                        msgs::decode_string(data).map_err(|source| EpisodeError::Cdr {
                            file: file.path.clone(),
                            topic: t.goal.clone(),
                            log_time_ns: e.time,
                            source,
                        })?,
                    );
            }
        }
        // tf_static: parent_from_child per child frame
        let mut tf: BTreeMap<String, (String, nalgebra::Isometry3<f64>)> = BTreeMap::new();
        for e in entries_of(&tf_ids) {
            let data = single.message(&e, &t.tf_static)?;
            let msg = msgs::TfMessage::decode(data).map_err(|source| EpisodeError::Cdr {
                file: file.path.clone(),
                topic: t.tf_static.clone(),
                log_time_ns: e.time,
                source,
            })?;
            for tr in msg.transforms {
                let [x, y, z, w] = tr.rotation;
                let values = tr.translation.iter().chain(tr.rotation.iter());
                if values.clone().any(|v| !v.is_finite()) || (x * x + y * y + z * z + w * w) < 1e-12
                {
                    return Err(EpisodeError::BadMessage {
                        file: file.path.clone(),
                        topic: t.tf_static.clone(),
                        log_time_ns: e.time,
                        field: format!(
                            "transforms ({} -> {})",
                            tr.header.frame_id, tr.child_frame_id
                        ),
                        what: "translation/rotation not finite or zero quaternion".into(),
                    });
                }
                let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    w, x, y, z,
                ));
                let iso = nalgebra::Isometry3::from_parts(
                    nalgebra::Translation3::new(
                        tr.translation[0],
                        tr.translation[1],
                        tr.translation[2],
                    ),
                    q,
                );
                tf.insert(tr.child_frame_id, (tr.header.frame_id, iso));
            }
        }
        let mut cameras = Vec::new();
        for (i, cam) in config.cameras.iter().enumerate() {
            let entries = entries_of(&info_ids[i]);
            let Some(e) = entries.first() else {
                return Err(EpisodeError::MissingTopic {
                    file: file.path.clone(),
                    topic: cam.camera_info.clone(),
                    role: "cameras.camera_info (no messages)".into(),
                });
            };
            let data = single.message(e, &cam.camera_info)?;
            let info = CameraInfoMsg::decode(data).map_err(|source| EpisodeError::Cdr {
                file: file.path.clone(),
                topic: cam.camera_info.clone(),
                log_time_ns: e.time,
                source,
            })?;
            let bad_info = |field: &str, what: String| EpisodeError::BadMessage {
                file: file.path.clone(),
                topic: cam.camera_info.clone(),
                log_time_ns: e.time,
                field: field.into(),
                what,
            };
            if info.width == 0 || info.height == 0 {
                return Err(bad_info(
                    "width/height",
                    format!("{}x{} is empty", info.width, info.height),
                ));
            }
            if info.k.iter().any(|v| !v.is_finite()) || info.k[0] <= 0.0 || info.k[4] <= 0.0 {
                return Err(bad_info(
                    "k",
                    format!("{:?}: not a calibrated camera", info.k),
                ));
            }
            // a camera whose frame hangs from an arm's TCP (`left_tcp` / `right_tcp`) is mounted on
            // that arm (a wrist camera); every other one is placed in the world
            let (world_from_camera, mount) =
                match compose_tf(&tf, &config.world_frame, &cam.optical_frame) {
                    Ok(pose) => (pose, None),
                    Err(what) => {
                        let on_arm = ["left_tcp", "right_tcp"].into_iter().find_map(|f| {
                            let arm = Mount::arm_of_frame(f)?;
                            compose_tf(&tf, f, &cam.optical_frame)
                                .ok()
                                .map(|p| (arm, p))
                        });
                        match on_arm {
                            Some((arm, tcp_from_camera)) => (
                                nalgebra::Isometry3::identity(),
                                Some(Mount {
                                    arm: arm.to_string(),
                                    tcp_from_camera,
                                }),
                            ),
                            None => {
                                return Err(EpisodeError::Transform {
                                    file: file.path.clone(),
                                    topic: t.tf_static.clone(),
                                    world: config.world_frame.clone(),
                                    frame: cam.optical_frame.clone(),
                                    what,
                                })
                            }
                        }
                    }
                };
            cameras.push(Camera {
                name: cam.name.clone(),
                width: info.width,
                height: info.height,
                fx: info.k[0],
                fy: info.k[4],
                cx: info.k[2],
                cy: info.k[5],
                distortion_model: info.distortion_model,
                distortion: info.d,
                frame_id: cam.optical_frame.clone(),
                world_from_camera,
                mount,
                near_m: Camera::DEFAULT_NEAR_M,
                far_m: Camera::DEFAULT_FAR_M,
            });
        }
        drop(single);

        // plan the steps
        let tol = config.tolerance_ns();
        let mut report = ReadReport {
            reference_messages: reference.len(),
            ..Default::default()
        };
        let mut plan = Vec::new();
        'steps: for r in &reference {
            let mut msgs_of_step = Vec::with_capacity(streams.len());
            for s in &streams {
                match nearest(&s.entries, r.time, tol) {
                    Ok(k) => msgs_of_step.push(k),
                    Err(nearest) => match config.on_missing {
                        OnMissing::Error => {
                            return Err(EpisodeError::MissingMatch {
                                file: file.path.clone(),
                                topic: s.topic.clone(),
                                time_ns: r.time,
                                tolerance_ms: config.match_tolerance_ms,
                                nearest,
                            })
                        }
                        OnMissing::Drop => {
                            report.dropped_steps += 1;
                            if report.dropped_examples.len() < 8 {
                                report.dropped_examples.push((r.time, s.topic.clone()));
                            }
                            continue 'steps;
                        }
                    },
                }
            }
            plan.push(StepPlan {
                time: r.time,
                msgs: msgs_of_step,
                last_task: 0,
            });
        }
        report.steps = plan.len();

        // group needed messages by chunk, in file order
        let mut uses: HashMap<(u16, u32), u32> = HashMap::new();
        for step in &plan {
            for (s, &k) in step.msgs.iter().enumerate() {
                *uses.entry((s as u16, k)).or_insert(0) += 1;
            }
        }
        let mut refcounts: HashMap<(u16, u32), u32> = HashMap::new();
        for step in &plan {
            for (s, &k) in step.msgs.iter().enumerate() {
                if decode.wants(streams[s].kind) {
                    *refcounts.entry((s as u16, k)).or_insert(0) += 1;
                }
            }
        }
        let mut by_chunk: BTreeMap<u32, Vec<Item>> = BTreeMap::new();
        for &(s, k) in refcounts.keys() {
            let e = streams[s as usize].entries[k as usize];
            by_chunk.entry(e.chunk).or_default().push(Item {
                offset: e.offset,
                stream: s,
                entry: k,
            });
        }
        let mut task_of_chunk = HashMap::new();
        let tasks: Vec<Task> = by_chunk
            .into_iter()
            .enumerate()
            .map(|(ti, (chunk, mut items))| {
                items.sort_by_key(|i| i.offset);
                task_of_chunk.insert(chunk, ti);
                Task { chunk, items }
            })
            .collect();
        for step in &mut plan {
            step.last_task = step
                .msgs
                .iter()
                .enumerate()
                .filter(|&(s, _)| decode.wants(streams[s].kind))
                .filter_map(|(s, &k)| task_of_chunk.get(&streams[s].entries[k as usize].chunk))
                .copied()
                .max()
                .unwrap_or(0);
        }

        let sizes = cameras.iter().map(|c| (c.width, c.height)).collect();
        let meta = EpisodeMeta {
            format_version,
            language_goal,
            arms: config.arm_infos(),
            cameras,
            provenance,
            source: Some(path.to_owned()),
            tf_static: tf,
        };
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(2);
        Ok(Self {
            shared: Arc::new(Shared {
                file,
                chunks,
                streams,
                tasks,
                plan,
                refcounts,
                uses,
                decode,
                arms: meta.arms.clone(),
                sizes,
            }),
            meta,
            report,
            threads,
        })
    }

    /// The episode metadata.
    pub fn meta(&self) -> &EpisodeMeta {
        &self.meta
    }

    /// Step counts from planning (dropped steps included).
    pub fn report(&self) -> &ReadReport {
        &self.report
    }

    /// The messages step `t` is made of, one per stream (`None` past the last step).
    pub fn step_messages(&self, t: usize) -> Option<Vec<StepMessage>> {
        let sh = &self.shared;
        let plan = sh.plan.get(t)?;
        Some(
            plan.msgs
                .iter()
                .enumerate()
                .map(|(s, &k)| {
                    let stream = &sh.streams[s];
                    let e = stream.entries[k as usize];
                    StepMessage {
                        role: stream.kind,
                        topic: stream.topic.clone(),
                        message: crate::episode::rewrite::MessageRef {
                            chunk: e.chunk,
                            offset: e.offset,
                        },
                        log_time_ns: e.time,
                        shared: sh.uses.get(&(s as u16, k)).copied().unwrap_or(0) > 1,
                    }
                })
                .collect(),
        )
    }

    /// Decode chunks on `threads` worker threads (default: the available parallelism).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    /// Stream the steps in time order. At most `2 × threads` decoded chunks are held ahead.
    pub fn steps(&self) -> Result<Steps, EpisodeError> {
        let n = self.threads.max(1);
        let mut receivers = Vec::with_capacity(n);
        let mut handles = Vec::with_capacity(n);
        for w in 0..n {
            let (tx, rx) = sync_channel(1);
            let shared = Arc::clone(&self.shared);
            let handle = std::thread::Builder::new()
                .name(format!("ropa-episode-{w}"))
                .spawn(move || worker(&shared, w, n, &tx))
                .map_err(|source| EpisodeError::Io {
                    file: self.shared.file.path.clone(),
                    what: "cannot start a decoding thread".into(),
                    source,
                })?;
            receivers.push(rx);
            handles.push(handle);
        }
        Ok(Steps {
            shared: Arc::clone(&self.shared),
            receivers,
            handles,
            next_task: 0,
            next_step: 0,
            pending: HashMap::new(),
            failed: false,
        })
    }
}

/// Iterator over the steps of an episode (see [`EpisodeReader::steps`]).
#[derive(Debug)]
pub struct Steps {
    shared: Arc<Shared>,
    receivers: Vec<Receiver<TaskResult>>,
    handles: Vec<JoinHandle<()>>,
    next_task: usize,
    next_step: usize,
    pending: HashMap<(u16, u32), (u32, Decoded)>,
    failed: bool,
}

type TaskResult = Result<Vec<(u16, u32, Decoded)>, EpisodeError>;

impl Drop for Steps {
    fn drop(&mut self) {
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

impl Steps {
    fn receive(&mut self) -> Result<(), EpisodeError> {
        let n = self.receivers.len().max(1);
        let result = self
            .receivers
            .get(self.next_task % n)
            .and_then(|rx| rx.recv().ok())
            .ok_or_else(|| EpisodeError::Mcap {
                file: self.shared.file.path.clone(),
                what: "a decoding thread stopped".into(),
            })?;
        for (s, k, decoded) in result? {
            let count = self.shared.refcounts.get(&(s, k)).copied().unwrap_or(1);
            self.pending.insert((s, k), (count, decoded));
        }
        self.next_task += 1;
        Ok(())
    }

    fn take(&mut self, s: u16, k: u32) -> Option<Decoded> {
        let (count, _) = self.pending.get_mut(&(s, k))?;
        if *count > 1 {
            *count -= 1;
            return self.pending.get(&(s, k)).map(|(_, d)| d.duplicate());
        }
        self.pending.remove(&(s, k)).map(|(_, d)| d)
    }

    fn assemble(&mut self) -> Result<Step, EpisodeError> {
        let shared = Arc::clone(&self.shared);
        let plan = &shared.plan[self.next_step];
        while self.next_task <= plan.last_task && self.next_task < shared.tasks.len() {
            self.receive()?;
        }
        let mut step = Step {
            time_ns: plan.time,
            cameras: vec![CameraFrame::default(); shared.sizes.len()],
            ..Default::default()
        };
        for (s, &k) in plan.msgs.iter().enumerate() {
            if !shared.decode.wants(shared.streams[s].kind) {
                continue;
            }
            let decoded = self.take(s as u16, k).ok_or_else(|| EpisodeError::Mcap {
                file: shared.file.path.clone(),
                what: format!(
                    "message {k} of topic {} was not found in its chunk",
                    shared.streams[s].topic
                ),
            })?;
            match (shared.streams[s].kind, decoded) {
                (
                    Kind::Joints(arm),
                    Decoded::Joints {
                        positions,
                        velocities,
                        efforts,
                        gripper,
                    },
                ) => {
                    let a = if arm == 0 {
                        &mut step.left
                    } else {
                        &mut step.right
                    };
                    a.positions = positions;
                    a.velocities = velocities;
                    a.efforts = efforts;
                    a.gripper_position = gripper;
                }
                (Kind::Action(arm), Decoded::Action(action)) => {
                    let a: &mut ArmState = if arm == 0 {
                        &mut step.left
                    } else {
                        &mut step.right
                    };
                    a.action = action;
                }
                (Kind::Rgb(c), Decoded::Rgb(img)) => {
                    if let Some(f) = step.cameras.get_mut(c) {
                        f.rgb = img;
                    }
                }
                (Kind::Depth(c), Decoded::Depth(img)) => {
                    if let Some(f) = step.cameras.get_mut(c) {
                        f.depth = img;
                    }
                }
                _ => {
                    return Err(EpisodeError::Mcap {
                        file: shared.file.path.clone(),
                        what: "internal: decoded message of the wrong kind".into(),
                    })
                }
            }
        }
        self.next_step += 1;
        Ok(step)
    }
}

impl Iterator for Steps {
    type Item = Result<Step, EpisodeError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed || self.next_step >= self.shared.plan.len() {
            return None;
        }
        let step = self.assemble();
        if step.is_err() {
            self.failed = true;
        }
        Some(step)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.shared.plan.len() - self.next_step;
        (left, Some(left))
    }
}

fn worker(shared: &Shared, w: usize, n: usize, tx: &SyncSender<TaskResult>) {
    let mut raw = Vec::new();
    let mut out = Vec::new();
    let mut t = w;
    while t < shared.tasks.len() {
        let result = decode_task(shared, &shared.tasks[t], &mut raw, &mut out);
        let failed = result.is_err();
        if tx.send(result).is_err() || failed {
            return;
        }
        t += n;
    }
}

pub(crate) fn load_chunk(
    file: &McapFile,
    chunk: &ChunkIndex,
    raw: &mut Vec<u8>,
    out: &mut Vec<u8>,
) -> Result<(), EpisodeError> {
    file.read_into(chunk.chunk_start_offset, chunk.chunk_length, raw)?;
    let body = raw.get(9..).unwrap_or_default();
    let (header, data) =
        parse_chunk(body, chunk.chunk_start_offset).map_err(|what| file.mcap_error(what))?;
    decompress_chunk(&header, data, out, chunk.chunk_start_offset).map_err(|what| {
        file.mcap_error(format!(
            "{what} (messages {}..{} ns)",
            chunk.message_start_time, chunk.message_end_time
        ))
    })
}

fn scan_chunk(
    file: &McapFile,
    chunk: &ChunkIndex,
    raw: &mut Vec<u8>,
    out: &mut Vec<u8>,
    mut f: impl FnMut(u16, u64, u64),
) -> Result<(), EpisodeError> {
    load_chunk(file, chunk, raw, out)?;
    walk_records(out, |rec| {
        if rec.opcode == op::MESSAGE {
            if let Some((channel, time, _)) = message_at(out, rec.offset as u64) {
                f(channel, time, rec.offset as u64);
            }
        }
        Ok(true)
    })
    .map_err(|e| {
        file.mcap_error(format!(
            "chunk at byte {}: inner record at offset {}: {}",
            chunk.chunk_start_offset, e.offset, e.what
        ))
    })
}

struct SingleReader<'a> {
    file: &'a McapFile,
    chunks: &'a [ChunkIndex],
    cached: Option<u32>,
    raw: Vec<u8>,
    out: Vec<u8>,
}

impl SingleReader<'_> {
    fn message(&mut self, e: &Entry, topic: &str) -> Result<&[u8], EpisodeError> {
        if self.cached != Some(e.chunk) {
            self.cached = None;
            let chunk = &self.chunks[e.chunk as usize];
            load_chunk(self.file, chunk, &mut self.raw, &mut self.out)?;
            self.cached = Some(e.chunk);
        }
        message_at(&self.out, e.offset)
            .map(|(_, _, data)| data)
            .ok_or_else(|| {
                self.file.mcap_error(format!(
                    "topic {topic}, log time {} ns: message index points at no message (offset {} in the chunk at byte {})",
                    e.time, e.offset, self.chunks[e.chunk as usize].chunk_start_offset
                ))
            })
    }
}

/// Index of the entry nearest to `t` within `tol`; the error describes the nearest one.
fn nearest(entries: &[Entry], t: u64, tol: u64) -> Result<u32, String> {
    let i = entries.partition_point(|e| e.time < t);
    let mut best: Option<(u64, usize)> = None;
    for j in [i.wrapping_sub(1), i] {
        if let Some(e) = entries.get(j) {
            let d = e.time.abs_diff(t);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, j));
            }
        }
    }
    match best {
        Some((d, j)) if d <= tol => Ok(j as u32),
        Some((d, j)) => Err(format!(
            "log time {} ns, {:.3} ms away",
            entries[j].time,
            d as f64 / 1e6
        )),
        None => Err("the topic has no messages".into()),
    }
}

/// `world_from_frame` by walking tf parents from `frame` up to `world`.
pub(crate) fn compose_tf(
    tf: &BTreeMap<String, (String, nalgebra::Isometry3<f64>)>,
    world: &str,
    frame: &str,
) -> Result<nalgebra::Isometry3<f64>, String> {
    let mut world_from = nalgebra::Isometry3::identity();
    let mut current = frame.to_owned();
    let mut chain = vec![current.clone()];
    while current != world {
        let Some((parent, parent_from_current)) = tf.get(&current) else {
            return Err(format!(
                "frame {current:?} has no parent (chain {})",
                chain.join(" <- ")
            ));
        };
        world_from = parent_from_current * world_from;
        current = parent.clone();
        if chain.len() > 64 || chain.contains(&current) {
            return Err(format!("tf cycle through {current:?}"));
        }
        chain.push(current.clone());
    }
    Ok(world_from)
}

fn decode_task(shared: &Shared, task: &Task, raw: &mut Vec<u8>, out: &mut Vec<u8>) -> TaskResult {
    let file = &shared.file;
    let chunk = &shared.chunks[task.chunk as usize];
    load_chunk(file, chunk, raw, out)?;
    let mut result = Vec::with_capacity(task.items.len());
    for item in &task.items {
        let stream = &shared.streams[item.stream as usize];
        let e = stream.entries[item.entry as usize];
        let Some((_, time, data)) = message_at(out, item.offset) else {
            return Err(file.mcap_error(format!(
                "topic {}, log time {} ns: message index points at no message (offset {} in the chunk at byte {})",
                stream.topic, e.time, item.offset, chunk.chunk_start_offset
            )));
        };
        let decoded = decode_message(shared, stream, time, data)?;
        result.push((item.stream, item.entry, decoded));
    }
    Ok(result)
}

fn decode_message(
    shared: &Shared,
    stream: &Stream,
    time: u64,
    data: &[u8],
) -> Result<Decoded, EpisodeError> {
    let path = &shared.file.path;
    let cdr = |source| EpisodeError::Cdr {
        file: path.clone(),
        topic: stream.topic.clone(),
        log_time_ns: time,
        source,
    };
    let bad = |field: String, what: String| EpisodeError::BadMessage {
        file: path.clone(),
        topic: stream.topic.clone(),
        log_time_ns: time,
        field,
        what,
    };
    match stream.kind {
        Kind::Joints(arm) => {
            let msg = JointStateMsg::decode(data).map_err(cdr)?;
            select_joints(&msg, &shared.arms[arm]).map_err(|(f, w)| bad(f, w))
        }
        Kind::Action(arm) => {
            let msg = JointStateMsg::decode(data).map_err(cdr)?;
            select_action(&msg, &shared.arms[arm]).map_err(|(f, w)| bad(f, w))
        }
        Kind::Rgb(c) => {
            let img = if stream.compressed {
                let msg = CompressedImageMsg::decode(data).map_err(cdr)?;
                rgb_from_compressed(&msg, shared.sizes[c]).map_err(|(f, w)| bad(f, w))?
            } else {
                let msg = ImageMsg::decode(data).map_err(cdr)?;
                check_size(shared.sizes[c], msg.width, msg.height).map_err(|(f, w)| bad(f, w))?;
                rgb_from_image(&msg).map_err(|(f, w)| bad(f, w))?
            };
            check_size(shared.sizes[c], img.width(), img.height()).map_err(|(f, w)| bad(f, w))?;
            Ok(Decoded::Rgb(img))
        }
        Kind::Depth(c) => {
            let msg = ImageMsg::decode(data).map_err(cdr)?;
            check_size(shared.sizes[c], msg.width, msg.height).map_err(|(f, w)| bad(f, w))?;
            let img = depth_from_image(&msg).map_err(|(f, w)| bad(f, w))?;
            check_size(shared.sizes[c], img.width, img.height).map_err(|(f, w)| bad(f, w))?;
            Ok(Decoded::Depth(img))
        }
    }
}

type FieldError = (String, String);

fn check_size((w, h): (u32, u32), width: u32, height: u32) -> Result<(), FieldError> {
    if (width, height) != (w, h) {
        return Err((
            "width/height".into(),
            format!("image is {width}x{height}, camera_info says {w}x{h}"),
        ));
    }
    Ok(())
}

fn check_finite(values: &[f64], field: &str, names: &[String]) -> Result<(), FieldError> {
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err((
            format!(
                "{field}[{i}] ({})",
                names.get(i).map(String::as_str).unwrap_or("?")
            ),
            format!("{} is not finite", values[i]),
        ));
    }
    Ok(())
}

fn select_joints(msg: &JointStateMsg, arm: &ArmInfo) -> Result<Decoded, FieldError> {
    let n = msg.name.len();
    for (field, v) in [
        ("position", &msg.position),
        ("velocity", &msg.velocity),
        ("effort", &msg.effort),
    ] {
        if v.len() != n && !(field != "position" && v.is_empty()) {
            return Err((
                field.into(),
                format!("{} values for {n} joint names", v.len()),
            ));
        }
    }
    let index = |j: &String| -> Result<usize, FieldError> {
        msg.name
            .iter()
            .position(|x| x == j)
            .ok_or_else(|| ("name".into(), format!("joint {j:?} is not in the message")))
    };
    let idx: Vec<usize> = arm.joints.iter().map(index).collect::<Result<_, _>>()?;
    let g = if arm.gripper_joint.is_empty() {
        None
    } else {
        Some(index(&arm.gripper_joint)?)
    };
    let pick = |v: &[f64]| -> Vec<f64> {
        if v.is_empty() {
            Vec::new()
        } else {
            idx.iter().map(|&i| v[i]).collect()
        }
    };
    let positions = pick(&msg.position);
    let velocities = pick(&msg.velocity);
    let efforts = pick(&msg.effort);
    check_finite(&positions, "position", &arm.joints)?;
    check_finite(&velocities, "velocity", &arm.joints)?;
    check_finite(&efforts, "effort", &arm.joints)?;
    let gripper = match g {
        None => 0.0,
        Some(g) => {
            let v = msg.position[g];
            if !v.is_finite() {
                return Err((
                    format!("position[{g}] ({})", arm.gripper_joint),
                    format!("{v} is not finite"),
                ));
            }
            v
        }
    };
    Ok(Decoded::Joints {
        positions,
        velocities,
        efforts,
        gripper,
    })
}

fn select_action(msg: &JointStateMsg, arm: &ArmInfo) -> Result<Decoded, FieldError> {
    let n = arm.joints.len();
    let with_gripper = !arm.gripper_joint.is_empty();
    let (joint_positions, gripper) = if msg.name.is_empty() {
        if msg.position.len() != n + usize::from(with_gripper) {
            return Err((
                "position".into(),
                format!(
                    "{} values without names; expected {} arm joints{}",
                    msg.position.len(),
                    n,
                    if with_gripper {
                        " then the gripper"
                    } else {
                        ""
                    }
                ),
            ));
        }
        let g = if with_gripper { msg.position[n] } else { 0.0 };
        (msg.position[..n].to_vec(), g)
    } else {
        match select_joints(
            &JointStateMsg {
                velocity: Vec::new(),
                effort: Vec::new(),
                ..msg.clone()
            },
            arm,
        )? {
            Decoded::Joints {
                positions, gripper, ..
            } => (positions, gripper),
            _ => return Err(("position".into(), "internal".into())),
        }
    };
    let mut names = arm.joints.clone();
    names.push(arm.gripper_joint.clone());
    check_finite(&joint_positions, "position", &names)?;
    if !gripper.is_finite() {
        return Err((
            "position (gripper)".into(),
            format!("{gripper} is not finite"),
        ));
    }
    Ok(Decoded::Action(ArmAction {
        joint_positions,
        gripper,
    }))
}

/// Rows of `bpp`-byte pixels from an Image, checking `step` and the data size.
fn rows<'a>(msg: &ImageMsg<'a>, bpp: usize) -> Result<impl Iterator<Item = &'a [u8]>, FieldError> {
    let (w, h, step) = (msg.width as usize, msg.height as usize, msg.step as usize);
    // sizes come from the file: checked against the data before anything is allocated
    let row = w.saturating_mul(bpp);
    if step < row {
        return Err((
            "step".into(),
            format!("{step} bytes per row is less than width {w} x {bpp} bytes"),
        ));
    }
    if step.checked_mul(h) != Some(msg.data.len()) {
        return Err((
            "data".into(),
            format!(
                "{} bytes, expected step {step} x height {h} = {} ({}x{} {})",
                msg.data.len(),
                step as u128 * h as u128,
                w,
                h,
                msg.encoding
            ),
        ));
    }
    let data = msg.data;
    Ok((0..h).map(move |y| &data[y * step..y * step + row]))
}

fn rgb_from_image(msg: &ImageMsg<'_>) -> Result<RgbImage, FieldError> {
    let (w, h) = (msg.width, msg.height);
    // the layout is checked (rows) before this allocation; the capacity is at most the data's size × 3
    let bpp = match msg.encoding.as_str() {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        _ => 1,
    };
    drop(rows(msg, bpp)?);
    let mut data = Vec::with_capacity(w as usize * h as usize * 3);
    match msg.encoding.as_str() {
        "rgb8" => rows(msg, 3)?.for_each(|r| data.extend_from_slice(r)),
        "bgr8" => rows(msg, 3)?.for_each(|r| {
            r.chunks_exact(3)
                .for_each(|p| data.extend_from_slice(&[p[2], p[1], p[0]]))
        }),
        "rgba8" => rows(msg, 4)?.for_each(|r| {
            r.chunks_exact(4)
                .for_each(|p| data.extend_from_slice(&p[..3]))
        }),
        "bgra8" => rows(msg, 4)?.for_each(|r| {
            r.chunks_exact(4)
                .for_each(|p| data.extend_from_slice(&[p[2], p[1], p[0]]))
        }),
        "mono8" | "8UC1" => {
            rows(msg, 1)?.for_each(|r| r.iter().for_each(|&v| data.extend_from_slice(&[v, v, v])))
        }
        other => {
            return Err((
                "encoding".into(),
                format!(
                "{other:?} is not a supported colour encoding (rgb8, bgr8, rgba8, bgra8, mono8)"
            ),
            ))
        }
    }
    RgbImage::from_raw(w, h, data).ok_or_else(|| {
        (
            "data".to_string(),
            format!("{w}x{h} {} does not make a whole image", msg.encoding),
        )
    })
}

fn rgb_from_compressed(
    msg: &CompressedImageMsg<'_>,
    (width, height): (u32, u32),
) -> Result<RgbImage, FieldError> {
    let format = msg.format.to_ascii_lowercase();
    if format.contains("compresseddepth") {
        return Err((
            "format".into(),
            format!("{:?}: compressedDepth is not a colour image", msg.format),
        ));
    }
    let kind = if format.contains("png") {
        image::ImageFormat::Png
    } else if format.contains("jpeg") || format.contains("jpg") || format.is_empty() {
        image::ImageFormat::Jpeg
    } else {
        return Err((
            "format".into(),
            format!("{:?} is not png or jpeg", msg.format),
        ));
    };
    // the decoder may allocate no more than the camera's own image needs (a forged header cannot)
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    limits.max_alloc = Some(u64::from(width) * u64::from(height) * 8 + (1 << 20));
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(msg.data), kind);
    reader.limits(limits);
    Ok(reader
        .decode()
        .map_err(|e| ("data".to_string(), format!("cannot decode {kind:?}: {e}")))?
        .into_rgb8())
}

/// Metres from one 16UC1 pixel (millimetres; 0 = no reading → NaN).
pub(crate) fn millimetres(v: u16) -> f32 {
    let m = f32::from(v) / 1000.0;
    if v == 0 {
        f32::NAN
    } else {
        m
    }
}

/// Metres from one 32FC1 pixel (0, NaN and ±inf → NaN).
pub(crate) fn float_metre(v: f32) -> f32 {
    if v.is_finite() && v != 0.0 {
        v
    } else {
        f32::NAN
    }
}

/// Convert a row of `P`-byte pixels with `pixel`, 16 pixels at a time in registers: this loop vectorises,
/// where `extend` over a per-pixel `map` stayed scalar (one division per pixel, reloading a captured
/// byte-order flag: 10 % of the decode time of a four-camera RGB-D episode). `pixel` is chosen per byte
/// order by the caller, so no flag is read inside the loop.
fn convert_row<const P: usize>(row: &[u8], out: &mut Vec<f32>, pixel: impl Fn([u8; P]) -> f32) {
    let bytes = |p: &[u8]| -> [u8; P] { std::array::from_fn(|k| p[k]) };
    let mut blocks = row.chunks_exact(16 * P);
    for b in &mut blocks {
        let block: [f32; 16] = std::array::from_fn(|i| pixel(bytes(&b[i * P..(i + 1) * P])));
        out.extend_from_slice(&block);
    }
    out.extend(blocks.remainder().chunks_exact(P).map(|p| pixel(bytes(p))));
}

/// A row of 16UC1 pixels as metres.
fn millimetres_to_metres(row: &[u8], big: bool, out: &mut Vec<f32>) {
    if big {
        convert_row(row, out, |p| millimetres(u16::from_be_bytes(p)));
    } else {
        convert_row(row, out, |p| millimetres(u16::from_le_bytes(p)));
    }
}

/// A row of 32FC1 pixels as metres.
fn float_metres(row: &[u8], big: bool, out: &mut Vec<f32>) {
    if big {
        convert_row(row, out, |p| float_metre(f32::from_be_bytes(p)));
    } else {
        convert_row(row, out, |p| float_metre(f32::from_le_bytes(p)));
    }
}

fn depth_from_image(msg: &ImageMsg<'_>) -> Result<DepthImage, FieldError> {
    drop(rows(msg, if msg.encoding == "32FC1" { 4 } else { 2 })?);
    let mut metres = Vec::with_capacity(msg.width as usize * msg.height as usize);
    let big = msg.is_bigendian != 0;
    match msg.encoding.as_str() {
        "16UC1" | "mono16" => {
            rows(msg, 2)?.for_each(|r| millimetres_to_metres(r, big, &mut metres))
        }
        "32FC1" => rows(msg, 4)?.for_each(|r| float_metres(r, big, &mut metres)),
        other => {
            return Err((
                "encoding".into(),
                format!("{other:?} is not a supported depth encoding (16UC1 mm, 32FC1 m)"),
            ))
        }
    }
    Ok(DepthImage {
        width: msg.width,
        height: msg.height,
        metres,
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::{float_metres, millimetres_to_metres};

    type Convert = fn(&[u8], bool, &mut Vec<f32>);

    /// `convert` of `values` (encoded by `encode` in either byte order, in prefixes of every length in
    /// `lens`, appended after an existing value) equals `reference` pixel by pixel, bit for bit.
    fn check<T: Copy, const P: usize>(
        values: &[T],
        encode: fn(T, bool) -> [u8; P],
        convert: Convert,
        reference: fn(T) -> f32,
        lens: &[usize],
    ) {
        let want: Vec<u32> = values.iter().map(|&v| reference(v).to_bits()).collect();
        for big in [false, true] {
            let bytes: Vec<u8> = values.iter().flat_map(|&v| encode(v, big)).collect();
            for &len in lens {
                let mut out = vec![7.0];
                convert(&bytes[..P * len], big, &mut out);
                let got: Vec<u32> = out[1..].iter().map(|v| v.to_bits()).collect();
                assert_eq!(got, want[..len], "big-endian {big}, {len} pixels");
            }
        }
    }

    /// The block conversions give the per-pixel definition: both byte orders, rows whose length is not
    /// a multiple of the block, zeros and non-finite values.
    #[test]
    fn depth_rows_match_the_per_pixel_definition() {
        let mm: Vec<u16> = (0..157u16)
            .map(|i| if i % 11 == 0 { 0 } else { i * 397 })
            .chain([1, 65535, 0])
            .collect();
        check(
            &mm,
            |v, big| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            },
            millimetres_to_metres,
            |v| {
                if v == 0 {
                    f32::NAN
                } else {
                    f32::from(v) / 1000.0
                }
            },
            &[0, 1, 15, 16, 17, 33, mm.len()],
        );
        let m: Vec<f32> = (0..70)
            .map(|i| match i % 9 {
                0 => 0.0,
                1 => f32::INFINITY,
                2 => f32::NAN,
                3 => -f32::INFINITY,
                _ => i as f32 * 0.037,
            })
            .collect();
        check(
            &m,
            |v, big| {
                if big {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            },
            float_metres,
            |v| {
                if v.is_finite() && v != 0.0 {
                    v
                } else {
                    f32::NAN
                }
            },
            &[0, 5, 16, 31, m.len()],
        );
    }
}

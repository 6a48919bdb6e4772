//! LeRobot v3.0 datasets (`codebase_version = "v3.0"`), read as the `lerobot` package writes them:
//!
//! ```text
//! meta/info.json                                  fps, features (dtype, shape, names), path templates, totals
//! meta/tasks.parquet                              task_index per task (the task is the pandas index)
//! meta/episodes/chunk-XXX/file-XXX.parquet        per episode: length, tasks, data file, dataset_from/to_index,
//!                                                 per video key its file and from/to timestamps, stats
//! data/chunk-XXX/file-XXX.parquet                 one row per frame (one row group per episode): the
//!                                                 float32 vectors, timestamp, frame/episode/task index; image
//!                                                 features as {bytes, path} (PNG) in image mode
//! videos/<key>/chunk-XXX/file-XXX.mp4             the frames of consecutive episodes (AV1, yuv420p)
//! ```
//!
//! Parquet is read with the `parquet` crate's record reader; video is decoded by Debian's `ffmpeg`
//! (libdav1d for AV1), one episode's span at a time, into RGB frames streamed from its output.
//!
//! Which values are which arm is decided by the feature's `names` (datasets disagree on left-first and
//! right-first): the task's `[episode]` joint and gripper names are looked up in them. A feature
//! without names is taken in `[dataset] arm_order` (each arm's joints, then its gripper).
//!
//! Every count and size is bounded before anything is allocated; errors name the file and the
//! feature or column.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::{Field, Row};
use serde::Deserialize;

use crate::episode::{
    ArmAction, ArmInfo, ArmState, CameraFrame, DepthImage, EpisodeConfig, EpisodeMeta, RgbImage,
    Step,
};

use super::aloha::{ArmOrder, CameraCalibration};
use super::lerobot_depth::{is_depth_map, tiff_metres, Quantiser};

/// The most episodes a dataset may hold.
pub const MAX_EPISODES: usize = 1_000_000;
/// The most frames of one episode.
pub const MAX_FRAMES: usize = 1_000_000;
/// The largest parquet file read.
pub const MAX_PARQUET_BYTES: u64 = 4 << 30;
/// The widest vector feature.
pub const MAX_WIDTH: usize = 4096;
/// The largest image side.
pub const MAX_SIDE: usize = 16_384;
/// The largest `meta/info.json`.
const MAX_INFO_BYTES: u64 = 64 << 20;

/// What is wrong, in which file, and in which feature or column.
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {what}", path.display(), field.as_deref().map(|f| format!(": {f}")).unwrap_or_default())]
pub struct LerobotError {
    pub path: PathBuf,
    pub field: Option<String>,
    pub what: String,
}

fn fail<T>(path: &Path, field: &str, what: impl Into<String>) -> Result<T, LerobotError> {
    Err(LerobotError {
        path: path.to_path_buf(),
        field: (!field.is_empty()).then(|| field.to_string()),
        what: what.into(),
    })
}

/// One feature of `meta/info.json`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Option<serde_json::Value>,
    /// The video's or depth map's description (`video.codec`, `is_depth_map`, `video.depth_min`, …).
    #[serde(default)]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// The names of a vector feature's values: a list, or a dict's one list (`{"motors": [...]}`).
    pub fn value_names(&self) -> Option<Vec<String>> {
        let list = match self.names.as_ref()? {
            serde_json::Value::Array(a) => a.clone(),
            serde_json::Value::Object(o) if o.len() == 1 => o.values().next()?.as_array()?.clone(),
            _ => return None,
        };
        list.iter().map(|v| v.as_str().map(String::from)).collect()
    }

    /// Whether the feature is frames (video or image).
    pub fn is_visual(&self) -> bool {
        self.dtype == "video" || self.dtype == "image"
    }
}

/// `meta/info.json`, the fields ropa reads.
#[derive(Debug, Clone, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    #[serde(default)]
    pub robot_type: Option<String>,
    pub total_episodes: usize,
    pub total_frames: usize,
    pub fps: f64,
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
}

/// One video key's span of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSpan {
    pub chunk: i64,
    pub file: i64,
    pub from_s: f64,
    pub to_s: f64,
}

/// One row of `meta/episodes/*.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntry {
    pub index: i64,
    pub tasks: Vec<String>,
    pub length: usize,
    pub data_chunk: i64,
    pub data_file: i64,
    pub from_index: i64,
    pub to_index: i64,
    pub videos: BTreeMap<String, VideoSpan>,
}

/// An open dataset: its metadata read and checked.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub info: Info,
    pub episodes: Vec<EpisodeEntry>,
    /// task_index → task.
    pub tasks: BTreeMap<i64, String>,
}

/// Whether `dir` is (or looks like) a LeRobot dataset: it holds `meta/info.json`, or a `meta/` folder
/// beside `data/` (one whose `info.json` is missing, which [`Dataset::open`] then names).
pub fn is_dataset(dir: &Path) -> bool {
    dir.join("meta/info.json").is_file() || (dir.join("meta").is_dir() && dir.join("data").is_dir())
}

fn open_parquet(path: &Path) -> Result<SerializedFileReader<std::fs::File>, LerobotError> {
    let meta = std::fs::metadata(path).or_else(|e| fail(path, "", e.to_string()))?;
    if meta.len() > MAX_PARQUET_BYTES {
        return fail(
            path,
            "",
            format!("{} bytes (at most {MAX_PARQUET_BYTES})", meta.len()),
        );
    }
    let file = std::fs::File::open(path).or_else(|e| fail(path, "", e.to_string()))?;
    SerializedFileReader::new(file)
        .or_else(|e| fail(path, "", format!("not a readable parquet file: {e}")))
}

/// Every row of a parquet file (metadata files are small).
fn rows(path: &Path) -> Result<Vec<Row>, LerobotError> {
    let reader = open_parquet(path)?;
    let n = reader.metadata().file_metadata().num_rows();
    if n < 0 || n as usize > MAX_EPISODES.max(MAX_FRAMES) {
        return fail(path, "", format!("{n} rows"));
    }
    let iter = reader
        .get_row_iter(None)
        .or_else(|e| fail(path, "", e.to_string()))?;
    let mut out = Vec::with_capacity(n as usize);
    for r in iter {
        out.push(r.or_else(|e| fail(path, "", e.to_string()))?);
    }
    Ok(out)
}

fn column<'a>(row: &'a Row, name: &str) -> Option<&'a Field> {
    row.get_column_iter()
        .find(|(n, _)| n.as_str() == name)
        .map(|(_, f)| f)
}

fn as_i64(f: &Field) -> Option<i64> {
    match f {
        Field::Long(v) => Some(*v),
        Field::Int(v) => Some(i64::from(*v)),
        Field::Short(v) => Some(i64::from(*v)),
        Field::ULong(v) => i64::try_from(*v).ok(),
        Field::UInt(v) => Some(i64::from(*v)),
        _ => None,
    }
}

fn as_f64(f: &Field) -> Option<f64> {
    match f {
        Field::Double(v) => Some(*v),
        Field::Float(v) => Some(f64::from(*v)),
        _ => as_i64(f).map(|v| v as f64),
    }
}

fn as_vector(f: &Field) -> Option<Vec<f64>> {
    match f {
        Field::ListInternal(l) => l.elements().iter().map(as_f64).collect(),
        other => as_f64(other).map(|v| vec![v]),
    }
}

fn int(path: &Path, row: &Row, name: &str, what: &str) -> Result<i64, LerobotError> {
    column(row, name).and_then(as_i64).map_or_else(
        || fail(path, name, format!("{what}: missing or not an integer")),
        Ok,
    )
}

impl Dataset {
    /// Reads `meta/info.json`, `meta/tasks.parquet` and `meta/episodes/*`, checked against each other.
    pub fn open(root: &Path) -> Result<Self, LerobotError> {
        let info_path = root.join("meta/info.json");
        if !info_path.is_file() {
            return fail(
                &info_path,
                "",
                "missing (a LeRobot dataset holds meta/info.json)",
            );
        }
        let size = std::fs::metadata(&info_path).map(|m| m.len()).unwrap_or(0);
        if size > MAX_INFO_BYTES {
            return fail(&info_path, "", format!("{size} bytes"));
        }
        let text =
            std::fs::read_to_string(&info_path).or_else(|e| fail(&info_path, "", e.to_string()))?;
        let info: Info =
            serde_json::from_str(&text).or_else(|e| fail(&info_path, "", e.to_string()))?;
        if info.codebase_version != "v3.0" {
            return fail(
                &info_path,
                "codebase_version",
                format!("{:?}: ropa reads LeRobot v3.0 datasets (convert older ones with LeRobot's own convert_dataset_v21_to_v30)", info.codebase_version),
            );
        }
        if !(info.fps.is_finite() && info.fps > 0.0 && info.fps <= 10_000.0) {
            return fail(&info_path, "fps", format!("{}", info.fps));
        }
        if info.total_episodes > MAX_EPISODES {
            return fail(
                &info_path,
                "total_episodes",
                format!("{}", info.total_episodes),
            );
        }
        for (key, f) in &info.features {
            let count: usize = f.shape.iter().product();
            let ok = if f.is_visual() {
                f.shape.len() == 3 && f.shape.iter().all(|&s| s > 0 && s <= MAX_SIDE)
            } else {
                !f.shape.is_empty() && count > 0 && count <= MAX_WIDTH
            };
            if !ok {
                return fail(
                    &info_path,
                    &format!("features.{key}.shape"),
                    format!("{:?}", f.shape),
                );
            }
        }
        // tasks: task_index and the task (the pandas index column)
        let tasks_path = root.join("meta/tasks.parquet");
        let mut tasks = BTreeMap::new();
        if tasks_path.is_file() {
            for row in rows(&tasks_path)? {
                let index = int(&tasks_path, &row, "task_index", "task_index")?;
                let task = row
                    .get_column_iter()
                    .find_map(|(n, f)| match f {
                        Field::Str(s) if n != "task_index" => Some(s.clone()),
                        _ => None,
                    })
                    .map_or_else(|| fail(&tasks_path, "task", "no task string"), Ok)?;
                tasks.insert(index, task);
            }
        }
        let dir = root.join("meta/episodes");
        let mut files = Vec::new();
        for chunk in sorted_dir(&dir)? {
            for f in sorted_dir(&chunk)? {
                if f.extension().is_some_and(|x| x == "parquet") {
                    files.push(f);
                }
            }
        }
        if files.is_empty() {
            return fail(
                &dir,
                "",
                "no episode metadata (meta/episodes/chunk-XXX/file-XXX.parquet)",
            );
        }
        let mut episodes = Vec::new();
        let video_keys: Vec<&String> = info
            .features
            .iter()
            .filter(|(_, f)| f.dtype == "video")
            .map(|(k, _)| k)
            .collect();
        for file in &files {
            for row in rows(file)? {
                let length = int(file, &row, "length", "length")?;
                if length <= 0 || length as usize > MAX_FRAMES {
                    return fail(file, "length", format!("{length}"));
                }
                let mut videos = BTreeMap::new();
                for key in &video_keys {
                    let c = |s: &str| format!("videos/{key}/{s}");
                    let ts = |s: &str| {
                        column(&row, &c(s))
                            .and_then(as_f64)
                            .map_or_else(|| fail(file, &c(s), "missing"), Ok)
                    };
                    videos.insert(
                        (*key).clone(),
                        VideoSpan {
                            chunk: int(file, &row, &c("chunk_index"), "video chunk")?,
                            file: int(file, &row, &c("file_index"), "video file")?,
                            from_s: ts("from_timestamp")?,
                            to_s: ts("to_timestamp")?,
                        },
                    );
                }
                let tasks_of = match column(&row, "tasks") {
                    Some(Field::ListInternal(l)) => l
                        .elements()
                        .iter()
                        .filter_map(|f| match f {
                            Field::Str(s) => Some(s.clone()),
                            _ => None,
                        })
                        .collect(),
                    _ => Vec::new(),
                };
                episodes.push(EpisodeEntry {
                    index: int(file, &row, "episode_index", "episode_index")?,
                    tasks: tasks_of,
                    length: length as usize,
                    data_chunk: int(file, &row, "data/chunk_index", "data chunk")?,
                    data_file: int(file, &row, "data/file_index", "data file")?,
                    from_index: int(file, &row, "dataset_from_index", "dataset_from_index")?,
                    to_index: int(file, &row, "dataset_to_index", "dataset_to_index")?,
                    videos,
                });
                if episodes.len() > MAX_EPISODES {
                    return fail(file, "", format!("more than {MAX_EPISODES} episodes"));
                }
            }
        }
        episodes.sort_by_key(|e| e.index);
        if episodes.len() != info.total_episodes {
            return fail(
                &info_path,
                "total_episodes",
                format!(
                    "{}, meta/episodes lists {}",
                    info.total_episodes,
                    episodes.len()
                ),
            );
        }
        for e in &episodes {
            if e.to_index - e.from_index != e.length as i64 {
                return fail(
                    &dir,
                    "dataset_to_index",
                    format!(
                        "episode {}: dataset_from_index {} .. dataset_to_index {} is not its length {}",
                        e.index, e.from_index, e.to_index, e.length
                    ),
                );
            }
        }
        Ok(Dataset {
            root: root.to_path_buf(),
            info,
            episodes,
            tasks,
        })
    }

    pub fn template(&self, template: &str, chunk: i64, file: i64, key: Option<&str>) -> PathBuf {
        self.root.join(fill_template(template, chunk, file, key))
    }

    /// The data parquet file of episode `e`.
    pub fn data_file(&self, e: &EpisodeEntry) -> PathBuf {
        self.template(&self.info.data_path, e.data_chunk, e.data_file, None)
    }

    /// The video file of `key` for episode `e`.
    pub fn video_file(&self, e: &EpisodeEntry, key: &str) -> Option<PathBuf> {
        let span = e.videos.get(key)?;
        let t = self.info.video_path.as_deref()?;
        Some(self.template(t, span.chunk, span.file, Some(key)))
    }

    /// Episode `e`'s frames from its data file, in frame order: the checked row groups whose
    /// `episode_index` is `e.index`.
    pub fn frames(&self, e: &EpisodeEntry) -> Result<Vec<Row>, LerobotError> {
        let path = self.data_file(e);
        let reader = open_parquet(&path)?;
        let meta = reader.metadata();
        let schema = meta.file_metadata().schema_descr();
        let ep_col = (0..schema.num_columns())
            .find(|&i| schema.column(i).path().string() == "episode_index")
            .map_or_else(|| fail(&path, "episode_index", "no such column"), Ok)?;
        let mut out = Vec::with_capacity(e.length);
        for g in 0..reader.num_row_groups() {
            let rg = meta.row_group(g);
            // skip row groups whose episode_index range excludes the episode
            if let Some(parquet::file::statistics::Statistics::Int64(s)) =
                rg.column(ep_col).statistics()
            {
                if let (Some(lo), Some(hi)) = (s.min_opt(), s.max_opt()) {
                    if e.index < *lo || e.index > *hi {
                        continue;
                    }
                }
            }
            let group = reader
                .get_row_group(g)
                .or_else(|ee| fail(&path, "", ee.to_string()))?;
            for r in group
                .get_row_iter(None)
                .or_else(|ee| fail(&path, "", ee.to_string()))?
            {
                let r = r.or_else(|ee| fail(&path, "", ee.to_string()))?;
                if int(&path, &r, "episode_index", "episode_index")? == e.index {
                    if out.len() == e.length {
                        return fail(
                            &path,
                            "episode_index",
                            format!("episode {} has more than its {} frames", e.index, e.length),
                        );
                    }
                    out.push(r);
                }
            }
        }
        if out.len() != e.length {
            return fail(
                &path,
                "episode_index",
                format!(
                    "episode {}: {} frames, meta/episodes says {}",
                    e.index,
                    out.len(),
                    e.length
                ),
            );
        }
        Ok(out)
    }
}

pub fn sorted_dir(dir: &Path) -> Result<Vec<PathBuf>, LerobotError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .or_else(|e| fail(dir, "", e.to_string()))?
        .flatten()
        .map(|e| e.path())
        .collect();
    v.sort();
    Ok(v)
}

/// The vector feature `key` of a frame row.
pub fn vector(path: &Path, row: &Row, key: &str, width: usize) -> Result<Vec<f64>, LerobotError> {
    let v = column(row, key)
        .and_then(as_vector)
        .map_or_else(|| fail(path, key, "missing or not numeric"), Ok)?;
    if v.len() != width {
        return fail(
            path,
            key,
            format!("{} values, meta/info.json gives {width}", v.len()),
        );
    }
    if let Some((k, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return fail(path, key, format!("value {k} is {x}"));
    }
    Ok(v)
}

/// A scalar column of a frame row.
pub fn scalar(path: &Path, row: &Row, key: &str) -> Result<f64, LerobotError> {
    column(row, key)
        .and_then(as_f64)
        .map_or_else(|| fail(path, key, "missing or not numeric"), Ok)
}

/// An image-mode frame: the PNG (or JPEG) bytes of a `{bytes, path}` struct.
pub fn image_bytes<'a>(path: &Path, row: &'a Row, key: &str) -> Result<&'a [u8], LerobotError> {
    match column(row, key) {
        Some(Field::Group(g)) => match column(g, "bytes") {
            Some(Field::Bytes(b)) => Ok(b.data()),
            _ => fail(path, key, "an image without bytes"),
        },
        Some(Field::Bytes(b)) => Ok(b.data()),
        _ => fail(path, key, "missing or not an image"),
    }
}

/// A video's frames over one episode's span, decoded by ffmpeg and streamed as RGB.
pub struct VideoFrames {
    path: PathBuf,
    key: String,
    child: Child,
    width: usize,
    height: usize,
    /// Bytes per pixel of the decoded frames (3: rgb24; 2: gray12le).
    bytes: usize,
    left: usize,
    read: usize,
}

impl VideoFrames {
    /// Starts decoding `length` frames of `path` from `from_s` (half a frame early: the first frame's
    /// time stamp is `from_s` itself).
    pub fn open(
        path: &Path,
        key: &str,
        from_s: f64,
        length: usize,
        fps: f64,
        size: (usize, usize),
    ) -> Result<Self, LerobotError> {
        Self::open_as(path, key, from_s, length, fps, size, ("rgb24", 3))
    }

    /// [`VideoFrames::open`] decoding to another pixel format (`("gray12le", 2)`: a depth video's
    /// 12-bit codes, little-endian).
    pub fn open_as(
        path: &Path,
        key: &str,
        from_s: f64,
        length: usize,
        fps: f64,
        (height, width): (usize, usize),
        (pix_fmt, bytes): (&str, usize),
    ) -> Result<Self, LerobotError> {
        if !path.is_file() {
            return fail(path, key, "missing video file");
        }
        let start = (from_s - 0.5 / fps).max(0.0);
        let child = Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-nostdin",
                "-ss",
                &format!("{start:.6}"),
                "-i",
            ])
            .arg(path)
            .args([
                "-frames:v",
                &length.to_string(),
                "-f",
                "rawvideo",
                "-pix_fmt",
                pix_fmt,
                "-",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .or_else(|e| {
                fail(
                    path,
                    key,
                    format!("cannot run ffmpeg (Debian's ffmpeg package; `make` installs it): {e}"),
                )
            })?;
        Ok(VideoFrames {
            path: path.to_path_buf(),
            key: key.to_string(),
            child,
            width,
            height,
            bytes,
            left: length,
            read: 0,
        })
    }

    /// The next frame; an error when the video ends early or is not of the feature's size.
    pub fn next_frame(&mut self) -> Result<RgbImage, LerobotError> {
        let buf = self.next_raw()?;
        RgbImage::from_raw(self.width as u32, self.height as u32, buf)
            .map_or_else(|| fail(&self.path, &self.key, "frame size"), Ok)
    }

    /// The next depth frame in metres, from its 12-bit codes.
    pub fn next_depth(&mut self, q: &Quantiser) -> Result<Vec<f32>, LerobotError> {
        let buf = self.next_raw()?;
        Ok(buf
            .chunks_exact(2)
            .map(|b| q.metres(u16::from_le_bytes([b[0], b[1]])))
            .collect())
    }

    /// The next frame's bytes.
    fn next_raw(&mut self) -> Result<Vec<u8>, LerobotError> {
        if self.left == 0 {
            return fail(&self.path, &self.key, "read past the episode's frames");
        }
        let mut buf = vec![0u8; self.width * self.height * self.bytes];
        let out = self
            .child
            .stdout
            .as_mut()
            .map_or_else(|| fail(&self.path, &self.key, "no ffmpeg output"), Ok)?;
        if let Err(e) = out.read_exact(&mut buf) {
            let mut err = String::new();
            if let Some(s) = self.child.stderr.as_mut() {
                let _ = s.take(4096).read_to_string(&mut err);
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
            return fail(
                &self.path,
                &self.key,
                format!(
                    "the video ends after {} of the episode's {} frames ({e}){}",
                    self.read,
                    self.read + self.left,
                    if err.trim().is_empty() {
                        String::new()
                    } else {
                        format!(": ffmpeg: {}", err.trim())
                    }
                ),
            );
        }
        self.left -= 1;
        self.read += 1;
        if self.left == 0 {
            let _ = self.child.wait();
        }
        Ok(buf)
    }
}

impl Drop for VideoFrames {
    fn drop(&mut self) {
        if self.left > 0 {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// How a LeRobot episode becomes ropa's episode model.
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// The joint-state feature (default `observation.state`).
    pub state_key: String,
    /// The action feature (default `action`).
    pub action_key: String,
    pub arm_order: ArmOrder,
    pub layout: EpisodeConfig,
    pub calibration: BTreeMap<String, CameraCalibration>,
    /// Used when the episode names no task.
    pub language_goal: Option<String>,
}

/// The camera name of a visual feature key (`observation.images.top` → `top`).
pub fn camera_name(key: &str) -> &str {
    key.rsplit('.').next().unwrap_or(key)
}

/// Where each model value sits in a feature's vector: per arm its joints then its gripper.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueMap {
    /// `[left, right]`: indices of the joints, then of the gripper.
    pub arms: [(Vec<usize>, usize); 2],
}

/// The indices of the task's joint and gripper names in a feature's names (or, without names, in arm
/// order).
pub fn value_map(
    path: &Path,
    key: &str,
    feature: &Feature,
    options: &EpisodeOptions,
) -> Result<ValueMap, LerobotError> {
    let l = &options.layout;
    let width: usize = feature.shape.iter().product();
    let per_arm = [l.left_joints.len() + 1, l.right_joints.len() + 1];
    match feature.value_names() {
        Some(names) => {
            let find = |n: &str| {
                names.iter().position(|m| m == n).map_or_else(
                    || {
                        fail(
                            path,
                            &format!("features.{key}.names"),
                            format!(
                                "no `{n}` (the task's [episode] names it; the feature names {})",
                                names.join(", ")
                            ),
                        )
                    },
                    Ok,
                )
            };
            let arm =
                |joints: &[String], gripper: &str| -> Result<(Vec<usize>, usize), LerobotError> {
                    Ok((
                        joints.iter().map(|j| find(j)).collect::<Result<_, _>>()?,
                        find(gripper)?,
                    ))
                };
            Ok(ValueMap {
                arms: [
                    arm(&l.left_joints, &l.left_gripper_joint)?,
                    arm(&l.right_joints, &l.right_gripper_joint)?,
                ],
            })
        }
        None => {
            if width != per_arm[0] + per_arm[1] {
                return fail(
                    path,
                    &format!("features.{key}"),
                    format!("{width} values without names; the task's arms have {} and {} (joints + gripper)", per_arm[0], per_arm[1]),
                );
            }
            let (nl, nr) = (per_arm[0], per_arm[1]);
            let (left_start, right_start) = match options.arm_order {
                ArmOrder::LeftRight => (0, nl),
                ArmOrder::RightLeft => (nr, 0),
            };
            let block = |start: usize, n: usize| ((start..start + n - 1).collect(), start + n - 1);
            let (block_l, block_r) = (block(left_start, nl), block(right_start, nr));
            Ok(ValueMap {
                arms: [block_l, block_r],
            })
        }
    }
}

/// Episode `e` as ropa's metadata, with the converted file's `[episode]` table and the visual
/// feature key of each camera taken. A camera without calibration is refused, naming it.
pub fn episode_layout(
    ds: &Dataset,
    e: &EpisodeEntry,
    options: &EpisodeOptions,
) -> Result<(EpisodeMeta, EpisodeConfig, Vec<String>), LerobotError> {
    let info_path = ds.root.join("meta/info.json");
    for key in [&options.state_key, &options.action_key] {
        if !ds.info.features.contains_key(key.as_str()) {
            return fail(&info_path, &format!("features.{key}"), "missing");
        }
    }
    let l = &options.layout;
    let mut keys = Vec::new();
    let mut cameras = Vec::new();
    for c in &l.cameras {
        let Some((key, f)) = ds
            .info
            .features
            .iter()
            .find(|(k, f)| f.is_visual() && camera_name(k) == c.name)
        else {
            return fail(
                &info_path,
                "features",
                format!(
                    "no camera `{}` (the dataset's frames: {})",
                    c.name,
                    ds.info
                        .features
                        .iter()
                        .filter(|(_, f)| f.is_visual())
                        .map(|(k, _)| k.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            );
        };
        let Some(cal) = options.calibration.get(&c.name) else {
            return fail(
                &info_path,
                &format!("features.{key}"),
                format!("camera `{}` has no calibration: LeRobot datasets hold none; give it as [dataset.cameras.{}] in the task config", c.name, c.name),
            );
        };
        // the feature's shape is (height, width, channels)
        let (h, w) = (f.shape[0] as u32, f.shape[1] as u32);
        let mut cam = cal
            .camera(&c.name, w, h)
            .or_else(|err| fail(&info_path, "", format!("dataset.cameras.{}: {err}", c.name)))?;
        cam.frame_id = c.optical_frame.clone();
        cameras.push(cam);
        keys.push(key.clone());
    }
    let goal = e
        .tasks
        .first()
        .cloned()
        .or_else(|| options.language_goal.clone());
    let arm = |left: bool| ArmInfo {
        joints: if left {
            l.left_joints.clone()
        } else {
            l.right_joints.clone()
        },
        gripper_joint: if left {
            l.left_gripper_joint.clone()
        } else {
            l.right_gripper_joint.clone()
        },
    };
    let mut provenance = BTreeMap::new();
    provenance.insert("source_format".into(), "lerobot".into());
    provenance.insert("source".into(), ds.root.display().to_string());
    provenance.insert("episode_index".into(), e.index.to_string());
    provenance.insert("fps".into(), ds.info.fps.to_string());
    if let Some(r) = &ds.info.robot_type {
        provenance.insert("robot_type".into(), r.clone());
    }
    let config = EpisodeConfig {
        reference_topic: l
            .cameras
            .first()
            .map(|c| c.image.clone())
            .unwrap_or_else(|| l.reference_topic.clone()),
        ..l.clone()
    };
    let meta = EpisodeMeta {
        format_version: crate::episode::EPISODE_FORMAT_VERSION,
        language_goal: goal,
        arms: [arm(true), arm(false)],
        cameras,
        provenance,
        source: Some(ds.root.clone()),
        tf_static: BTreeMap::new(),
    };
    Ok((meta, config, keys))
}

/// The values of one arm from a vector, by the map.
fn pick(v: &[f64], map: &(Vec<usize>, usize)) -> (Vec<f64>, f64) {
    (map.0.iter().map(|&i| v[i]).collect(), v[map.1])
}

/// A path template of `meta/info.json` (`data_path`, `video_path`) filled in: relative to the root.
pub fn fill_template(template: &str, chunk: i64, file: i64, key: Option<&str>) -> String {
    let mut s = template
        .replace("{chunk_index:03d}", &format!("{chunk:03}"))
        .replace("{file_index:03d}", &format!("{file:03}"));
    if let Some(k) = key {
        s = s.replace("{video_key}", k);
    }
    s
}

/// The depth feature of camera feature `key` (LeRobot's convention: `<key>_depth`, flagged
/// `is_depth_map`).
pub fn depth_key(ds: &Dataset, key: &str) -> Option<String> {
    let k = format!("{key}_depth");
    ds.info
        .features
        .get(&k)
        .filter(|f| f.is_visual() && is_depth_map(f.info.as_ref()))
        .map(|_| k)
}

/// Where a camera's depth comes from.
enum DepthSource {
    Video(VideoFrames, Quantiser),
    /// TIFF frames in the rows, in the feature's `depth_unit`.
    Image(String, Option<String>),
}

/// Reads episode `e` step by step as ropa's steps (see [`episode_layout`]).
pub struct EpisodeSteps<'a> {
    ds: &'a Dataset,
    rows: Vec<Row>,
    data_path: PathBuf,
    state: (String, usize, ValueMap),
    action: (String, usize, ValueMap),
    effort: Option<(String, usize, ValueMap)>,
    velocity: Option<(String, usize, ValueMap)>,
    videos: Vec<Option<VideoFrames>>,
    depths: Vec<Option<DepthSource>>,
    keys: Vec<String>,
    t: usize,
}

impl<'a> EpisodeSteps<'a> {
    pub fn open(
        ds: &'a Dataset,
        e: &EpisodeEntry,
        keys: &[String],
        options: &EpisodeOptions,
    ) -> Result<Self, LerobotError> {
        let data_path = ds.data_file(e);
        let rows = ds.frames(e)?;
        let feature = |key: &str| -> Result<Option<(String, usize, ValueMap)>, LerobotError> {
            let Some(f) = ds.info.features.get(key) else {
                return Ok(None);
            };
            let width = f.shape.iter().product();
            let map = value_map(&ds.root.join("meta/info.json"), key, f, options)?;
            Ok(Some((key.to_string(), width, map)))
        };
        let state = feature(&options.state_key)?
            .map_or_else(|| fail(&data_path, &options.state_key, "missing"), Ok)?;
        let action = feature(&options.action_key)?
            .map_or_else(|| fail(&data_path, &options.action_key, "missing"), Ok)?;
        let mut videos = Vec::with_capacity(keys.len());
        for key in keys {
            let f = &ds.info.features[key];
            if f.dtype == "video" {
                let path = ds.video_file(e, key).map_or_else(
                    || fail(&ds.root.join("meta/episodes"), key, "no video span"),
                    Ok,
                )?;
                let span = &e.videos[key];
                videos.push(Some(VideoFrames::open(
                    &path,
                    key,
                    span.from_s,
                    e.length,
                    ds.info.fps,
                    (f.shape[0], f.shape[1]),
                )?));
            } else {
                videos.push(None);
            }
        }
        let info_path = ds.root.join("meta/info.json");
        let mut depths = Vec::with_capacity(keys.len());
        for key in keys {
            let Some(dk) = depth_key(ds, key) else {
                depths.push(None);
                continue;
            };
            let f = &ds.info.features[&dk];
            if f.shape.get(2) != Some(&1) {
                return fail(
                    &info_path,
                    &format!("features.{dk}.shape"),
                    format!("{:?}: a depth map is (height, width, 1)", f.shape),
                );
            }
            if f.dtype == "video" {
                let q = Quantiser::from_info(f.info.as_ref());
                q.check()
                    .or_else(|e| fail(&info_path, &format!("features.{dk}.info"), e))?;
                let path = ds.video_file(e, &dk).map_or_else(
                    || fail(&ds.root.join("meta/episodes"), &dk, "no video span"),
                    Ok,
                )?;
                let span = &e.videos[&dk];
                let frames = VideoFrames::open_as(
                    &path,
                    &dk,
                    span.from_s,
                    e.length,
                    ds.info.fps,
                    (f.shape[0], f.shape[1]),
                    ("gray12le", 2),
                )?;
                depths.push(Some(DepthSource::Video(frames, q)));
            } else {
                let unit = f
                    .info
                    .as_ref()
                    .and_then(|i| i.get("depth_unit"))
                    .and_then(|u| u.as_str())
                    .map(str::to_string);
                depths.push(Some(DepthSource::Image(dk, unit)));
            }
        }
        Ok(EpisodeSteps {
            ds,
            rows,
            data_path,
            state,
            action,
            effort: feature("observation.effort")?,
            velocity: feature("observation.velocity")?,
            videos,
            depths,
            keys: keys.to_vec(),
            t: 0,
        })
    }

    /// The number of steps.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether the episode has no steps.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The next step.
    pub fn next_step(&mut self, meta: &EpisodeMeta) -> Result<Step, LerobotError> {
        let t = self.t;
        let row = &self.rows[t];
        let p = &self.data_path;
        let get = |f: &(String, usize, ValueMap)| vector(p, row, &f.0, f.1);
        let state = get(&self.state)?;
        let action = get(&self.action)?;
        let effort = self.effort.as_ref().map(get).transpose()?;
        let velocity = self.velocity.as_ref().map(get).transpose()?;
        let ts = scalar(p, row, "timestamp")?;
        let arm = |i: usize| {
            let (q, g) = pick(&state, &self.state.2.arms[i]);
            let (a, ag) = pick(&action, &self.action.2.arms[i]);
            ArmState {
                positions: q,
                velocities: velocity
                    .as_ref()
                    .zip(self.velocity.as_ref())
                    .map(|(v, f)| pick(v, &f.2.arms[i]).0)
                    .unwrap_or_default(),
                efforts: effort
                    .as_ref()
                    .zip(self.effort.as_ref())
                    .map(|(v, f)| pick(v, &f.2.arms[i]).0)
                    .unwrap_or_default(),
                gripper_position: g,
                action: ArmAction {
                    joint_positions: a,
                    gripper: ag,
                },
            }
        };
        let (left, right) = (arm(0), arm(1));
        let mut frames = Vec::with_capacity(self.keys.len());
        for (c, key) in self.keys.iter().enumerate() {
            let cam = &meta.cameras[c];
            let rgb = match &mut self.videos[c] {
                Some(v) => v.next_frame()?,
                None => {
                    let bytes = image_bytes(p, row, key)?;
                    image::load_from_memory(bytes)
                        .or_else(|e| fail(p, key, format!("frame {t}: {e}")))?
                        .to_rgb8()
                }
            };
            if rgb.dimensions() != (cam.width, cam.height) {
                return fail(
                    p,
                    key,
                    format!(
                        "frame {t}: {}×{}, the feature's shape says {}×{}",
                        rgb.width(),
                        rgb.height(),
                        cam.width,
                        cam.height
                    ),
                );
            }
            let metres = match &mut self.depths[c] {
                None => vec![f32::NAN; (cam.width * cam.height) as usize],
                Some(DepthSource::Video(v, q)) => v.next_depth(q)?,
                Some(DepthSource::Image(dk, unit)) => {
                    let bytes = image_bytes(p, row, dk)?;
                    tiff_metres(p, dk, bytes, unit.as_deref(), (cam.width, cam.height))?
                }
            };
            if metres.len() != (cam.width * cam.height) as usize {
                return fail(
                    p,
                    key,
                    format!(
                        "frame {t}: the depth map is not {}×{}",
                        cam.width, cam.height
                    ),
                );
            }
            frames.push(CameraFrame {
                depth: DepthImage {
                    width: cam.width,
                    height: cam.height,
                    metres,
                },
                rgb,
            });
        }
        self.t += 1;
        if !(ts.is_finite() && ts >= 0.0) {
            return fail(p, "timestamp", format!("frame {t}: {ts}"));
        }
        let _ = self.ds;
        Ok(Step {
            time_ns: (ts * 1e9).round() as u64,
            left,
            right,
            cameras: frames,
        })
    }
}

/// What a dataset holds (`ropa inspect DATASET_DIR`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Inspection {
    pub root: PathBuf,
    pub codebase_version: String,
    pub robot_type: Option<String>,
    pub fps: f64,
    pub episodes: usize,
    pub frames: usize,
    pub tasks: Vec<String>,
    /// `key: dtype shape [names]`, sorted by key.
    pub features: Vec<String>,
    /// Every disagreement found (the command exits 1 when there is any).
    pub problems: Vec<String>,
}

/// The frames of a video file by counting its packets (`ffprobe`).
fn video_frame_count(path: &Path) -> Result<usize, String> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-count_packets", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=nb_read_packets", "-of", "csv=p=0"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("cannot run ffprobe (Debian's ffmpeg package): {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(format!(
            "not a readable video: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    text.trim()
        .trim_end_matches(',')
        .parse()
        .map_err(|_| format!("not a readable video (ffprobe: {:?})", text.trim()))
}

/// Reads the metadata, every episode's frame rows and vector values, and counts each video's
/// frames against the episodes it holds.
pub fn inspect(root: &Path) -> Result<Inspection, LerobotError> {
    let ds = Dataset::open(root)?;
    let mut problems = Vec::new();
    let vectors: Vec<(&String, usize)> = ds
        .info
        .features
        .iter()
        .filter(|(_, f)| f.dtype.starts_with("float"))
        .map(|(k, f)| (k, f.shape.iter().product()))
        .collect();
    let mut frames = 0;
    for e in &ds.episodes {
        match ds.frames(e) {
            Ok(rows) => {
                frames += rows.len();
                let path = ds.data_file(e);
                'rows: for row in &rows {
                    for (k, w) in &vectors {
                        if let Err(err) = vector(&path, row, k, *w) {
                            problems.push(format!("episode {}: {err}", e.index));
                            break 'rows;
                        }
                    }
                }
            }
            Err(err) => problems.push(err.to_string()),
        }
    }
    if frames != ds.info.total_frames && problems.is_empty() {
        problems.push(format!(
            "{}: total_frames {}, the episodes hold {frames}",
            root.join("meta/info.json").display(),
            ds.info.total_frames
        ));
    }
    // each video file: its frames against the episodes whose spans it holds
    let mut files: BTreeMap<PathBuf, (String, usize, f64)> = BTreeMap::new();
    for e in &ds.episodes {
        for (key, span) in &e.videos {
            if let Some(p) = ds.video_file(e, key) {
                let entry = files.entry(p).or_insert((key.clone(), 0, 0.0));
                entry.1 += e.length;
                entry.2 = entry.2.max(span.to_s);
            }
        }
    }
    for (path, (key, expected, _)) in &files {
        match video_frame_count(path) {
            Ok(n) if n == *expected => {}
            Ok(n) => problems.push(format!(
                "{}: {key}: {n} frames, its episodes hold {expected}",
                path.display()
            )),
            Err(err) => problems.push(format!("{}: {key}: {err}", path.display())),
        }
    }
    let features = ds
        .info
        .features
        .iter()
        .map(|(k, f)| {
            format!(
                "{k}: {} {:?}{}",
                f.dtype,
                f.shape,
                f.value_names()
                    .map(|n| format!(" [{}]", n.join(", ")))
                    .unwrap_or_default()
            )
        })
        .collect();
    Ok(Inspection {
        root: root.to_path_buf(),
        codebase_version: ds.info.codebase_version.clone(),
        robot_type: ds.info.robot_type.clone(),
        fps: ds.info.fps,
        episodes: ds.episodes.len(),
        frames,
        tasks: ds.tasks.values().cloned().collect(),
        features,
        problems,
    })
}

//! LeRobot v3.0 datasets written (`ropa convert --to lerobot`), in the layout `lerobot` 0.4 writes:
//! data parquet files (`data/chunk-000/file-000.parquet`, one row group per episode, snappy; the
//! vectors as float32 lists, `timestamp` float32, `frame_index` / `episode_index` / `index` /
//! `task_index` int64), per camera one AV1 video of all the episodes in order
//! (`videos/observation.images.<cam>/chunk-000/file-000.mp4`: Debian's ffmpeg with libsvtav1 at
//! LeRobot's defaults, `yuv420p`, a keyframe every 2 frames, crf 30 unless told, preset 12), or the frames as
//! PNG in the parquet rows in image mode, `meta/episodes/chunk-000/file-000.parquet` (lengths, data and
//! video indices, from/to timestamps, the vectors' per-episode stats), `meta/tasks.parquet` (the task
//! as the pandas index, with the `pandas` metadata LeRobot's loader reads it by), `meta/stats.json`
//! (min, max, mean, std, count, q01…q99 per feature; the frames per channel in [0, 1]) and
//! `meta/info.json`. A data or video file that has reached LeRobot's size limit (100 MB / 200 MB,
//! or `[output] data_files_size_in_mb` / `video_files_size_in_mb`) is closed after its episode and
//! the next episode starts `file-001`, …; after `file-999` the next chunk, as LeRobot does. The
//! frames' stats are LeRobot's: per episode on its sampled frames, per channel, aggregated.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;

use parquet::basic::{Compression, ConvertedType, LogicalType, Repetition, Type as PhysicalType};
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, FloatType, Int64Type};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::{Type, TypePtr};

use super::lerobot::LerobotError;
use super::lerobot_depth::{tiff_bytes, Quantiser};
use crate::episode::{CameraFrame, RgbImage};

fn fail<T>(path: &Path, field: &str, what: impl Into<String>) -> Result<T, LerobotError> {
    Err(LerobotError {
        path: path.to_path_buf(),
        field: (!field.is_empty()).then(|| field.to_string()),
        what: what.into(),
    })
}

fn pq<T>(path: &Path, r: parquet::errors::Result<T>) -> Result<T, LerobotError> {
    r.or_else(|e| fail(path, "", e.to_string()))
}

type Built = parquet::errors::Result<TypePtr>;

fn list_of(name: &str, element: PhysicalType, logical: Option<LogicalType>) -> Built {
    let el = Type::primitive_type_builder("element", element)
        .with_repetition(Repetition::REQUIRED)
        .with_logical_type(logical)
        .build()?;
    let list = Type::group_type_builder("list")
        .with_repetition(Repetition::REPEATED)
        .with_fields(vec![Arc::new(el)])
        .build()?;
    Ok(Arc::new(
        Type::group_type_builder(name)
            .with_repetition(Repetition::REQUIRED)
            .with_logical_type(Some(LogicalType::List))
            .with_converted_type(ConvertedType::LIST)
            .with_fields(vec![Arc::new(list)])
            .build()?,
    ))
}

/// A required LIST of `element`.
fn wrap_list(name: &str, element: TypePtr) -> Built {
    let list = Type::group_type_builder("list")
        .with_repetition(Repetition::REPEATED)
        .with_fields(vec![element])
        .build()?;
    Ok(Arc::new(
        Type::group_type_builder(name)
            .with_repetition(Repetition::REQUIRED)
            .with_logical_type(Some(LogicalType::List))
            .with_converted_type(ConvertedType::LIST)
            .with_fields(vec![Arc::new(list)])
            .build()?,
    ))
}

fn scalar(name: &str, t: PhysicalType, logical: Option<LogicalType>) -> Built {
    Ok(Arc::new(
        Type::primitive_type_builder(name, t)
            .with_repetition(Repetition::REQUIRED)
            .with_logical_type(logical)
            .build()?,
    ))
}

/// Values of one column for one row group.
enum Values {
    /// Per row a vector (all rows the same width).
    Floats(Vec<Vec<f32>>),
    Doubles(Vec<Vec<f64>>),
    Longs(Vec<Vec<i64>>),
    Strings(Vec<Vec<String>>),
    Float(Vec<f32>),
    Double(Vec<f64>),
    Long(Vec<i64>),
    Str(Vec<String>),
    Image(Vec<Vec<u8>>),
    /// Per row per-channel values as LeRobot's (C, 1, 1) image stats: a list of lists of lists.
    Channels(Vec<Vec<f64>>),
}

fn schema_of(columns: &[(String, &Values)]) -> Built {
    let fields = columns
        .iter()
        .map(|(name, v)| match v {
            Values::Floats(_) => list_of(name, PhysicalType::FLOAT, None),
            Values::Doubles(_) => list_of(name, PhysicalType::DOUBLE, None),
            Values::Longs(_) => list_of(name, PhysicalType::INT64, None),
            Values::Strings(_) => {
                list_of(name, PhysicalType::BYTE_ARRAY, Some(LogicalType::String))
            }
            Values::Channels(_) => {
                let inner = list_of("element", PhysicalType::DOUBLE, None)?;
                let middle = wrap_list("element", inner)?;
                wrap_list(name, middle)
            }
            Values::Float(_) => scalar(name, PhysicalType::FLOAT, None),
            Values::Double(_) => scalar(name, PhysicalType::DOUBLE, None),
            Values::Long(_) => scalar(name, PhysicalType::INT64, None),
            Values::Str(_) => scalar(name, PhysicalType::BYTE_ARRAY, Some(LogicalType::String)),
            Values::Image(_) => Ok(Arc::new(
                Type::group_type_builder(name)
                    .with_repetition(Repetition::REQUIRED)
                    .with_fields(vec![
                        scalar("bytes", PhysicalType::BYTE_ARRAY, None)?,
                        scalar("path", PhysicalType::BYTE_ARRAY, Some(LogicalType::String))?,
                    ])
                    .build()?,
            )),
        })
        .collect::<parquet::errors::Result<Vec<_>>>()?;
    Ok(Arc::new(
        Type::group_type_builder("schema")
            .with_fields(fields)
            .build()?,
    ))
}

fn levels<T>(rows: &[Vec<T>]) -> (Vec<i16>, Vec<i16>) {
    let mut def = Vec::new();
    let mut rep = Vec::new();
    for r in rows {
        for (k, _) in r.iter().enumerate() {
            def.push(1);
            rep.push(i16::from(k > 0));
        }
    }
    (def, rep)
}

/// A parquet file of row groups with the same columns.
struct Table {
    path: PathBuf,
    writer: Option<SerializedFileWriter<std::fs::File>>,
}

impl Table {
    fn create(
        path: &Path,
        columns: &[(String, &Values)],
        metadata: Vec<KeyValue>,
    ) -> Result<Table, LerobotError> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).or_else(|e| fail(parent, "", e.to_string()))?;
        }
        let file = std::fs::File::create(path).or_else(|e| fail(path, "", e.to_string()))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata((!metadata.is_empty()).then_some(metadata))
            .build();
        let schema = pq(path, schema_of(columns))?;
        let writer = pq(
            path,
            SerializedFileWriter::new(file, schema, Arc::new(props)),
        )?;
        Ok(Table {
            path: path.to_path_buf(),
            writer: Some(writer),
        })
    }

    fn row_group(&mut self, columns: &[(String, &Values)]) -> Result<(), LerobotError> {
        let path = self.path.clone();
        let Some(writer) = self.writer.as_mut() else {
            return fail(&path, "", "closed");
        };
        let mut rg = pq(&path, writer.next_row_group())?;
        for (name, values) in columns {
            // an image column is two leaves: bytes, then path
            let leaves = if matches!(values, Values::Image(_)) {
                2
            } else {
                1
            };
            for leaf in 0..leaves {
                let Some(mut col) = pq(&path, rg.next_column())? else {
                    return fail(&path, name, "fewer columns than the schema");
                };
                let r = match values {
                    Values::Floats(rows) => {
                        let (d, r) = levels(rows);
                        let flat: Vec<f32> = rows.iter().flatten().copied().collect();
                        col.typed::<FloatType>()
                            .write_batch(&flat, Some(&d), Some(&r))
                            .map(|_| ())
                    }
                    Values::Doubles(rows) => {
                        let (d, r) = levels(rows);
                        let flat: Vec<f64> = rows.iter().flatten().copied().collect();
                        col.typed::<DoubleType>()
                            .write_batch(&flat, Some(&d), Some(&r))
                            .map(|_| ())
                    }
                    Values::Longs(rows) => {
                        let (d, r) = levels(rows);
                        let flat: Vec<i64> = rows.iter().flatten().copied().collect();
                        col.typed::<Int64Type>()
                            .write_batch(&flat, Some(&d), Some(&r))
                            .map(|_| ())
                    }
                    Values::Strings(rows) => {
                        let (d, r) = levels(rows);
                        let flat: Vec<ByteArray> = rows
                            .iter()
                            .flatten()
                            .map(|s| ByteArray::from(s.as_str()))
                            .collect();
                        col.typed::<ByteArrayType>()
                            .write_batch(&flat, Some(&d), Some(&r))
                            .map(|_| ())
                    }
                    Values::Channels(rows) => {
                        // (C, 1, 1): a new outer element per channel
                        let (mut d, mut r) = (Vec::new(), Vec::new());
                        for row in rows {
                            for k in 0..row.len() {
                                d.push(3);
                                r.push(i16::from(k > 0));
                            }
                        }
                        let flat: Vec<f64> = rows.iter().flatten().copied().collect();
                        col.typed::<DoubleType>()
                            .write_batch(&flat, Some(&d), Some(&r))
                            .map(|_| ())
                    }
                    Values::Float(v) => col
                        .typed::<FloatType>()
                        .write_batch(v, None, None)
                        .map(|_| ()),
                    Values::Double(v) => col
                        .typed::<DoubleType>()
                        .write_batch(v, None, None)
                        .map(|_| ()),
                    Values::Long(v) => col
                        .typed::<Int64Type>()
                        .write_batch(v, None, None)
                        .map(|_| ()),
                    Values::Str(v) => {
                        let flat: Vec<ByteArray> =
                            v.iter().map(|s| ByteArray::from(s.as_str())).collect();
                        col.typed::<ByteArrayType>()
                            .write_batch(&flat, None, None)
                            .map(|_| ())
                    }
                    Values::Image(v) => {
                        let flat: Vec<ByteArray> = if leaf == 0 {
                            v.iter().map(|b| ByteArray::from(b.clone())).collect()
                        } else {
                            v.iter().map(|_| ByteArray::from("")).collect()
                        };
                        col.typed::<ByteArrayType>()
                            .write_batch(&flat, None, None)
                            .map(|_| ())
                    }
                };
                pq(&path, r)?;
                pq(&path, col.close())?;
            }
        }
        pq(&path, rg.close())?;
        Ok(())
    }

    fn close(mut self) -> Result<(), LerobotError> {
        if let Some(w) = self.writer.take() {
            pq(&self.path, w.close())?;
        }
        Ok(())
    }
}

/// min, max, mean, std, count, q01, q10, q50, q90, q99 of each of the values' columns.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Stats {
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: Vec<u64>,
    pub q01: Vec<f64>,
    pub q10: Vec<f64>,
    pub q50: Vec<f64>,
    pub q90: Vec<f64>,
    pub q99: Vec<f64>,
}

/// The number of equal bins of LeRobot's quantile histograms (`RunningQuantileStats`).
const QUANTILE_BINS: usize = 5000;

/// A column's quantiles as LeRobot estimates them (`RunningQuantileStats` over one batch): a
/// histogram of [`QUANTILE_BINS`] equal bins from `min − 1e-10` to `max + 1e-10` (numpy's
/// `linspace` edges and `histogram` bins: half-open, the last closed), and the `q`-quantile the
/// point where the cumulative count reaches `q · n`, interpolated within its bin (the lower edge
/// when that is the first bin). This is not numpy's `quantile`: LeRobot's q01 of [1, 2, 4] is the
/// minimum, numpy's 1.02.
struct QuantileHistogram {
    edges: Vec<f64>,
    cumulative: Vec<f64>,
}

impl QuantileHistogram {
    fn of(col: &[f64], min: f64, max: f64) -> Self {
        let n = QUANTILE_BINS;
        let (lo, hi) = (min - 1e-10, max + 1e-10);
        let step = (hi - lo) / n as f64;
        let mut edges: Vec<f64> = (0..=n).map(|i| i as f64 * step + lo).collect();
        edges[n] = hi;
        let mut counts = vec![0u64; n];
        for &x in col {
            if !(lo..=hi).contains(&x) {
                continue;
            }
            // the bin by arithmetic, then moved to where the edges' comparisons put it
            let mut i = (((x - lo) / step) as usize).min(n - 1);
            while i > 0 && x < edges[i] {
                i -= 1;
            }
            while i + 1 < n && x >= edges[i + 1] {
                i += 1;
            }
            counts[i] += 1;
        }
        let mut sum = 0.0;
        let cumulative = counts
            .iter()
            .map(|&c| {
                sum += c as f64;
                sum
            })
            .collect();
        QuantileHistogram { edges, cumulative }
    }

    fn quantile(&self, q: f64, count: f64) -> f64 {
        let target = q * count;
        // numpy's searchsorted (left): the first bin whose cumulative count reaches the target
        let idx = self.cumulative.partition_point(|&c| c < target);
        if idx == 0 {
            return self.edges[0];
        }
        if idx >= self.cumulative.len() {
            return self.edges[self.edges.len() - 1];
        }
        let before = self.cumulative[idx - 1];
        let in_bin = self.cumulative[idx] - before;
        if in_bin == 0.0 {
            return self.edges[idx];
        }
        self.edges[idx] + (target - before) / in_bin * (self.edges[idx + 1] - self.edges[idx])
    }
}

/// Stats of rows (each of the same width), per column, as LeRobot's `get_feature_stats` computes
/// an episode's: min, max, mean, the population standard deviation (two-pass in f64, where LeRobot
/// takes `E[x²] − E[x]²` in the data's float32), the count, and the quantiles of
/// [`QuantileHistogram`] (of fewer than two rows: the mean, as LeRobot's `_compute_basic_stats`).
pub fn stats(rows: &[Vec<f64>]) -> Stats {
    let width = rows.first().map_or(0, Vec::len);
    let mut s = Stats::default();
    for k in 0..width {
        let col: Vec<f64> = rows
            .iter()
            .map(|r| r.get(k).copied().unwrap_or(f64::NAN))
            .collect();
        s.push_column(&col, 1.0);
    }
    s.count = vec![rows.len() as u64];
    s
}

impl Stats {
    /// Appends the stats of one column (see [`stats`]), each divided by `scale`.
    fn push_column(&mut self, col: &[f64], scale: f64) {
        let s = self;
        let n = col.len() as f64;
        let mean = col.iter().sum::<f64>() / n;
        let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let min = col.iter().copied().fold(f64::INFINITY, f64::min);
        let max = col.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        s.min.push(min / scale);
        s.max.push(max / scale);
        s.mean.push(mean / scale);
        s.std.push(var.sqrt() / scale);
        let qs = [0.01, 0.10, 0.50, 0.90, 0.99];
        let values: Vec<f64> = if col.len() < 2 {
            vec![mean; qs.len()]
        } else {
            let h = QuantileHistogram::of(col, min, max);
            qs.iter().map(|&q| h.quantile(q, n)).collect()
        };
        for (dst, v) in [&mut s.q01, &mut s.q10, &mut s.q50, &mut s.q90, &mut s.q99]
            .into_iter()
            .zip(values)
        {
            dst.push(v / scale);
        }
    }
}

/// The names of the stats, in LeRobot's order.
pub const STAT_NAMES: [&str; 10] = [
    "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
];

impl Stats {
    /// Stat `name`'s values (`count` as numbers).
    pub fn get(&self, name: &str) -> Option<Vec<f64>> {
        Some(match name {
            "min" => self.min.clone(),
            "max" => self.max.clone(),
            "mean" => self.mean.clone(),
            "std" => self.std.clone(),
            "count" => self.count.iter().map(|&c| c as f64).collect(),
            "q01" => self.q01.clone(),
            "q10" => self.q10.clone(),
            "q50" => self.q50.clone(),
            "q90" => self.q90.clone(),
            "q99" => self.q99.clone(),
            _ => return None,
        })
    }

    /// Sets stat `name` (`count` from numbers).
    pub fn set(&mut self, name: &str, v: Vec<f64>) {
        match name {
            "min" => self.min = v,
            "max" => self.max = v,
            "mean" => self.mean = v,
            "std" => self.std = v,
            "count" => self.count = v.iter().map(|&c| c.max(0.0).round() as u64).collect(),
            "q01" => self.q01 = v,
            "q10" => self.q10 = v,
            "q50" => self.q50 = v,
            "q90" => self.q90 = v,
            "q99" => self.q99 = v,
            _ => {}
        }
    }
}

/// Stats of several parts combined as LeRobot's `aggregate_feature_stats` combines episodes: min of
/// the minima, max of the maxima, the count-weighted mean, the pooled variance (each part's variance
/// plus its mean's squared distance from the total mean, weighted by count), the count-weighted
/// mean of each quantile. `None` without parts or with parts of different widths.
pub fn aggregate(parts: &[&Stats]) -> Option<Stats> {
    let first = parts.first()?;
    let width = first.mean.len();
    if parts
        .iter()
        .any(|p| p.mean.len() != width || p.count.is_empty())
    {
        return None;
    }
    let counts: Vec<f64> = parts.iter().map(|p| p.count[0] as f64).collect();
    let total: f64 = counts.iter().sum();
    if total <= 0.0 {
        return None;
    }
    let weighted = |f: &dyn Fn(&Stats) -> &Vec<f64>| -> Option<Vec<f64>> {
        (0..width)
            .map(|k| {
                parts
                    .iter()
                    .zip(&counts)
                    .map(|(p, c)| f(p).get(k).map(|x| x * c))
                    .sum::<Option<f64>>()
                    .map(|s| s / total)
            })
            .collect()
    };
    let mean = weighted(&|p| &p.mean)?;
    let var: Vec<f64> = (0..width)
        .map(|k| {
            parts
                .iter()
                .zip(&counts)
                .map(|(p, c)| (p.std[k].powi(2) + (p.mean[k] - mean[k]).powi(2)) * c)
                .sum::<f64>()
                / total
        })
        .collect();
    let fold = |f: &dyn Fn(&Stats) -> &Vec<f64>, pick: fn(f64, f64) -> f64| -> Option<Vec<f64>> {
        (0..width)
            .map(|k| {
                parts
                    .iter()
                    .map(|p| f(p).get(k).copied())
                    .try_fold(f64::NAN, |acc, x| {
                        x.map(|x| if acc.is_nan() { x } else { pick(acc, x) })
                    })
            })
            .collect()
    };
    Some(Stats {
        min: fold(&|p| &p.min, f64::min)?,
        max: fold(&|p| &p.max, f64::max)?,
        mean,
        std: var.iter().map(|v| v.max(0.0).sqrt()).collect(),
        count: vec![total.round() as u64],
        q01: weighted(&|p| &p.q01)?,
        q10: weighted(&|p| &p.q10)?,
        q50: weighted(&|p| &p.q50)?,
        q90: weighted(&|p| &p.q90)?,
        q99: weighted(&|p| &p.q99)?,
    })
}

/// The frames of an episode of `n` frames that LeRobot's image stats use
/// (`compute_stats.sample_indices`: `n^0.75` of them, at least 100 (all of a shorter episode), at
/// most 10 000, evenly spread, rounded half to even like numpy).
pub fn sample_indices(n: usize) -> Vec<usize> {
    if n == 0 {
        return Vec::new();
    }
    let min = 100.min(n);
    let num = min.max(((n as f64).powf(0.75) as usize).min(10_000));
    if num == 1 {
        return vec![0];
    }
    (0..num)
        .map(|i| (i as f64 * (n - 1) as f64 / (num - 1) as f64).round_ties_even() as usize)
        .collect()
}

/// Per-channel stats in [0, 1] of sampled frames, each downsampled as LeRobot's
/// `auto_downsample_height_width` does (a frame of 300 px or more on its longer side is strided by
/// `longer / 150`); `count` is the number of frames, as LeRobot counts it. Like LeRobot, the stats
/// are taken of the stored values (0–255 colour, metres of depth) and then divided by 255 (colour),
/// so the quantile histogram's bins fall where LeRobot's do.
#[derive(Debug, Clone, Default)]
pub struct ImageStatsBuilder {
    values: Vec<Vec<f32>>,
    frames: u64,
    /// 255 for colour, 1 for depth.
    scale: f64,
}

/// LeRobot's stride for a frame's stats (`auto_downsample_height_width`).
fn stats_stride(w: u32, h: u32) -> usize {
    let s = if w.max(h) < 300 {
        1
    } else if w > h {
        (w / 150).max(1)
    } else {
        (h / 150).max(1)
    };
    s as usize
}

impl ImageStatsBuilder {
    pub fn add(&mut self, img: &RgbImage) {
        let (w, h) = img.dimensions();
        let step = stats_stride(w, h);
        self.values.resize(3, Vec::new());
        self.scale = 255.0;
        for y in (0..h).step_by(step) {
            for x in (0..w).step_by(step) {
                let p = img.get_pixel(x, y).0;
                for (v, x) in self.values.iter_mut().zip(p) {
                    v.push(f32::from(x));
                }
            }
        }
        self.frames += 1;
    }

    /// A depth map (one channel, in metres: LeRobot does not scale depth).
    pub fn add_depth(&mut self, metres: &[f32], (w, h): (u32, u32)) {
        let step = stats_stride(w, h);
        self.values.resize(1, Vec::new());
        self.scale = 1.0;
        for y in (0..h as usize).step_by(step) {
            for x in (0..w as usize).step_by(step) {
                if let Some(&d) = metres.get(y * w as usize + x) {
                    self.values[0].push(d);
                }
            }
        }
        self.frames += 1;
    }

    /// The stats (`None` before any frame).
    pub fn finish(self) -> Option<Stats> {
        if self.frames == 0 {
            return None;
        }
        let mut out = Stats::default();
        for ch in self.values {
            let col: Vec<f64> = ch.into_iter().map(f64::from).collect();
            out.push_column(&col, self.scale);
        }
        out.count = vec![self.frames];
        Some(out)
    }
}

/// How the dataset is laid out.
#[derive(Debug, Clone)]
pub struct WriteOptions {
    pub fps: f64,
    pub robot_type: Option<String>,
    /// Frames as AV1 video (LeRobot's default), else PNG in the rows (image mode).
    pub video: bool,
    /// The names of the state and action values, in the order written.
    pub names: Vec<String>,
    /// Write `observation.effort` (when every step has efforts).
    pub effort: bool,
    /// Add the per-frame column `ropa.replaced` (0/1).
    pub provenance_column: bool,
    /// Write each camera's depth as `observation.images.<cam>_depth`, as LeRobot ≥ 0.6 does (12-bit
    /// log-quantised HEVC, or TIFF in image mode). LeRobot 0.4 cannot load such a dataset.
    pub depth: bool,
    /// The colour videos' encoding (LeRobot's default: AV1, yuv420p, crf 30).
    pub codec: VideoCodec,
    /// A data file is closed once it holds this many MB (LeRobot's default: 100).
    pub data_file_mb: f64,
    /// A video file is closed once it holds this many MB (LeRobot's default: 200).
    pub video_file_mb: f64,
}

/// LeRobot's `chunks_size`: files per chunk folder.
pub const CHUNKS_SIZE: i64 = 1000;

/// The (chunk, file) after `(c, f)`.
pub fn next_file((c, f): (i64, i64)) -> (i64, i64) {
    if f + 1 >= CHUNKS_SIZE {
        (c + 1, 0)
    } else {
        (c, f + 1)
    }
}

/// `chunk-XXX/file-XXX` with the extension.
pub fn chunk_file((c, f): (i64, i64), ext: &str) -> String {
    format!("chunk-{c:03}/file-{f:03}.{ext}")
}

/// A colour video's codec, chroma and rate factor: LeRobot's default ([`VideoCodec::LEROBOT`]) is
/// AV1 (libsvtav1, which encodes 4:2:0 only, preset 12) at crf 30; LeRobot also writes H.264
/// (libx264) and HEVC (libx265), which can keep full chroma (`yuv444p`). Always a keyframe every 2
/// frames, as LeRobot's `g = 2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoCodec {
    pub codec: Codec,
    /// `yuv444p` (full chroma) instead of `yuv420p`.
    pub yuv444: bool,
    pub crf: u8,
}

/// The codecs LeRobot writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    Av1,
    H264,
    Hevc,
}

impl VideoCodec {
    /// LeRobot's defaults.
    pub const LEROBOT: VideoCodec = VideoCodec {
        codec: Codec::Av1,
        yuv444: false,
        crf: 30,
    };

    /// From `[output] video_codec` / `video_pix_fmt` / `video_crf` (`None`: LeRobot's); `Err` says
    /// what is wrong with which.
    pub fn from_config(
        codec: Option<&str>,
        pix_fmt: Option<&str>,
        crf: Option<u8>,
    ) -> Result<Self, String> {
        let c = match codec.unwrap_or("av1") {
            "av1" => Codec::Av1,
            "h264" => Codec::H264,
            "hevc" => Codec::Hevc,
            other => {
                return Err(format!(
                    "output.video_codec = {other:?}: \"av1\", \"h264\" or \"hevc\" expected"
                ))
            }
        };
        let yuv444 = match pix_fmt.unwrap_or("yuv420p") {
            "yuv420p" => false,
            "yuv444p" if c != Codec::Av1 => true,
            "yuv444p" => return Err("output.video_pix_fmt = \"yuv444p\": the AV1 encoder (libsvtav1) encodes yuv420p only; set video_codec = \"h264\" or \"hevc\"".into()),
            other => {
                return Err(format!(
                    "output.video_pix_fmt = {other:?}: \"yuv420p\" or \"yuv444p\" expected"
                ))
            }
        };
        let max = if c == Codec::Av1 { 63 } else { 51 };
        let crf = crf.unwrap_or(if c == Codec::Av1 { 30 } else { 23 });
        if crf > max {
            return Err(format!(
                "output.video_crf = {crf}: 0..={max} expected for this codec"
            ));
        }
        Ok(VideoCodec {
            codec: c,
            yuv444,
            crf,
        })
    }

    /// `video.codec` in LeRobot's `info.json`.
    pub fn name(&self) -> &'static str {
        match self.codec {
            Codec::Av1 => "av1",
            Codec::H264 => "h264",
            Codec::Hevc => "hevc",
        }
    }

    /// `video.pix_fmt`.
    pub fn pix_fmt(&self) -> &'static str {
        if self.yuv444 {
            "yuv444p"
        } else {
            "yuv420p"
        }
    }

    /// Why frames of `w × h` cannot be encoded, if they cannot.
    pub fn refuses(&self, (w, h): (u32, u32)) -> Option<String> {
        match self.codec {
            Codec::Av1 if w < 64 || h < 64 => Some(format!(
                "{w}x{h} frames: the AV1 encoder (libsvtav1) needs at least 64x64 (write image mode, or another video_codec)"
            )),
            _ if !self.yuv444 && (w % 2 == 1 || h % 2 == 1) => Some(format!(
                "{w}x{h} frames: yuv420p needs an even width and height"
            )),
            _ => None,
        }
    }

    /// ffmpeg's encoder arguments.
    fn args(&self) -> Vec<String> {
        let mut a: Vec<String> = match self.codec {
            Codec::Av1 => vec!["-c:v".into(), "libsvtav1".into()],
            Codec::H264 => vec!["-c:v".into(), "libx264".into()],
            Codec::Hevc => vec![
                "-c:v".into(),
                "libx265".into(),
                "-x265-params".into(),
                "log-level=error".into(),
            ],
        };
        a.extend(["-pix_fmt", self.pix_fmt(), "-g", "2", "-crf"].map(String::from));
        a.push(self.crf.to_string());
        if self.codec == Codec::Av1 {
            a.extend(["-preset", "12"].map(String::from));
        }
        a
    }
}

/// One video file being encoded: raw RGB frames into ffmpeg's stdin, in the given
/// [`VideoCodec`] (LeRobot's defaults: libsvtav1, yuv420p, a keyframe every 2 frames, preset 12). The
/// encoder's log is a file beside the video (never a pipe that could block it), removed once the
/// video is finished.
pub struct VideoEncoder {
    key: String,
    path: PathBuf,
    log: PathBuf,
    child: Child,
}

impl VideoEncoder {
    pub fn spawn(
        path: &Path,
        key: &str,
        size: (u32, u32),
        fps: f64,
        codec: VideoCodec,
    ) -> Result<Self, LerobotError> {
        Self::spawn_as(path, key, size, fps, codec, false)
    }

    /// A depth video: 12-bit `gray12le` codes (see [`super::lerobot_depth`]), libx265 lossless.
    pub fn spawn_depth(
        path: &Path,
        key: &str,
        size: (u32, u32),
        fps: f64,
    ) -> Result<Self, LerobotError> {
        Self::spawn_as(path, key, size, fps, VideoCodec::LEROBOT, true)
    }

    fn spawn_as(
        path: &Path,
        key: &str,
        (w, h): (u32, u32),
        fps: f64,
        video: VideoCodec,
        depth: bool,
    ) -> Result<Self, LerobotError> {
        if let Some(why) = video.refuses((w, h)).filter(|_| !depth) {
            return fail(path, key, why);
        }
        if let Some(p) = path.parent() {
            std::fs::create_dir_all(p).or_else(|e| fail(p, "", e.to_string()))?;
        }
        let log = path.with_file_name(format!(
            ".{}.ffmpeg.log",
            path.file_name().unwrap_or_default().to_string_lossy()
        ));
        let (input, codec): (&str, Vec<String>) = if depth {
            // LeRobot ≥ 0.6's depth streams: 12-bit codes, HEVC lossless on them
            (
                "gray12le",
                [
                    "-c:v",
                    "libx265",
                    "-pix_fmt",
                    "gray12le",
                    "-g",
                    "2",
                    "-x265-params",
                    "lossless=1:log-level=error",
                ]
                .map(String::from)
                .to_vec(),
            )
        } else {
            ("rgb24", video.args())
        };
        let child = Command::new("ffmpeg")
            .args([
                "-v", "error", "-nostdin", "-y", "-f", "rawvideo", "-pix_fmt", input,
            ])
            .args([
                "-s",
                &format!("{w}x{h}"),
                "-r",
                &format!("{fps}"),
                "-i",
                "-",
            ])
            .args(&codec)
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(
                std::fs::File::create(&log)
                    .map(Stdio::from)
                    .or_else(|e| fail(&log, "", e.to_string()))?,
            )
            .spawn()
            .or_else(|e| {
                fail(
                    path,
                    key,
                    format!("cannot run ffmpeg (Debian's ffmpeg package): {e}"),
                )
            })?;
        Ok(VideoEncoder {
            key: key.to_string(),
            path: path.to_path_buf(),
            log,
            child,
        })
    }

    /// The encoder's last error lines.
    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let errors: Vec<&str> = text
            .lines()
            .filter(|l| !l.starts_with("Svt[info]") && !l.starts_with("x265 [info]"))
            .collect();
        errors[errors.len().saturating_sub(4)..].join("; ")
    }

    pub fn push(&mut self, img: &RgbImage) -> Result<(), LerobotError> {
        self.push_bytes(img.as_raw())
    }

    /// A depth frame in metres, quantised.
    pub fn push_depth(&mut self, metres: &[f32], q: &Quantiser) -> Result<(), LerobotError> {
        let bytes: Vec<u8> = metres
            .iter()
            .flat_map(|&d| q.code(d).to_le_bytes())
            .collect();
        self.push_bytes(&bytes)
    }

    fn push_bytes(&mut self, bytes: &[u8]) -> Result<(), LerobotError> {
        let Some(stdin) = self.child.stdin.as_mut() else {
            return fail(&self.path, &self.key, "ffmpeg closed its input");
        };
        if let Err(err) = stdin.write_all(bytes) {
            let _ = self.child.wait();
            return fail(
                &self.path,
                &self.key,
                format!("ffmpeg: {err}: {}", self.log_tail()),
            );
        }
        Ok(())
    }

    /// The bytes written to the file so far.
    pub fn size(&self) -> u64 {
        std::fs::metadata(&self.path).map_or(0, |m| m.len())
    }

    pub fn finish(mut self) -> Result<(), LerobotError> {
        drop(self.child.stdin.take());
        let status = self
            .child
            .wait()
            .or_else(|err| fail(&self.path, &self.key, err.to_string()))?;
        if !status.success() {
            return fail(
                &self.path,
                &self.key,
                format!("ffmpeg: {}", self.log_tail()),
            );
        }
        let _ = std::fs::remove_file(&self.log);
        Ok(())
    }
}

/// One feature's video files, filled episode by episode as LeRobot's writer fills them: each
/// episode is encoded on its own, then appended to the current file by ffmpeg's concat demuxer
/// (packets copied, not encoded again), or it starts the next file when the current one and the
/// episode together would reach the size limit.
pub struct VideoFiles {
    key: String,
    /// A depth stream (12-bit codes), else RGB.
    depth: bool,
    size: (u32, u32),
    fps: f64,
    codec: VideoCodec,
    limit_bytes: f64,
    path_of: Box<dyn Fn((i64, i64)) -> PathBuf>,
    file: (i64, i64),
    /// Seconds in the current file (`None` before the first episode).
    current_s: Option<f64>,
    episode: Option<(VideoEncoder, PathBuf)>,
}

impl VideoFiles {
    /// Files from `first` on, at the paths `path_of` gives; RGB (`depth` false) or depth.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        key: &str,
        depth: bool,
        size: (u32, u32),
        fps: f64,
        codec: VideoCodec,
        limit_mb: f64,
        first: (i64, i64),
        path_of: Box<dyn Fn((i64, i64)) -> PathBuf>,
    ) -> Self {
        VideoFiles {
            key: key.to_string(),
            depth,
            size,
            fps,
            codec,
            limit_bytes: limit_mb * 1e6,
            path_of,
            file: first,
            current_s: None,
            episode: None,
        }
    }

    /// Starts an episode.
    pub fn begin(&mut self) -> Result<(), LerobotError> {
        let target = (self.path_of)(self.file);
        let tmp = target.with_file_name(format!(".episode-{}.mp4", std::process::id()));
        let e = if self.depth {
            VideoEncoder::spawn_depth(&tmp, &self.key, self.size, self.fps)?
        } else {
            VideoEncoder::spawn(&tmp, &self.key, self.size, self.fps, self.codec)?
        };
        self.episode = Some((e, tmp));
        Ok(())
    }

    pub fn push(&mut self, img: &RgbImage) -> Result<(), LerobotError> {
        match self.episode.as_mut() {
            Some((e, _)) => e.push(img),
            None => fail(&(self.path_of)(self.file), &self.key, "no episode begun"),
        }
    }

    pub fn push_depth(&mut self, metres: &[f32], q: &Quantiser) -> Result<(), LerobotError> {
        match self.episode.as_mut() {
            Some((e, _)) => e.push_depth(metres, q),
            None => fail(&(self.path_of)(self.file), &self.key, "no episode begun"),
        }
    }

    /// Ends the episode of `frames` frames: its file and its first second in it.
    pub fn end(&mut self, frames: usize) -> Result<((i64, i64), f64), LerobotError> {
        let Some((e, tmp)) = self.episode.take() else {
            return fail(&(self.path_of)(self.file), &self.key, "no episode begun");
        };
        e.finish()?;
        let size = |p: &Path| std::fs::metadata(p).map_or(0, |m| m.len()) as f64;
        let from = match self.current_s {
            Some(s) if size(&(self.path_of)(self.file)) + size(&tmp) < self.limit_bytes => {
                concat(&(self.path_of)(self.file), &tmp, &self.key)?;
                s
            }
            current => {
                if current.is_some() {
                    self.file = next_file(self.file);
                }
                let target = (self.path_of)(self.file);
                if let Some(p) = target.parent() {
                    std::fs::create_dir_all(p).or_else(|e| fail(p, "", e.to_string()))?;
                }
                std::fs::rename(&tmp, &target)
                    .or_else(|e| fail(&target, &self.key, e.to_string()))?;
                0.0
            }
        };
        self.current_s = Some(from + frames as f64 / self.fps);
        Ok((self.file, from))
    }
}

/// Appends the video `episode` to `target` (ffmpeg's concat demuxer, packets copied), and removes
/// `episode`; both lie in the same folder.
fn concat(target: &Path, episode: &Path, key: &str) -> Result<(), LerobotError> {
    let list = target.with_file_name(format!(".concat-{}.txt", std::process::id()));
    let joined = target.with_file_name(format!(".concat-{}.mp4", std::process::id()));
    let quote = |p: &Path| {
        format!(
            "file '{}'\n",
            // names, not paths: the list's entries are relative to the list, which lies beside them
            p.file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .replace('\'', "'\\''")
        )
    };
    std::fs::write(&list, quote(target) + &quote(episode))
        .or_else(|e| fail(&list, "", e.to_string()))?;
    let out = Command::new("ffmpeg")
        .args([
            "-v", "error", "-nostdin", "-y", "-f", "concat", "-safe", "0", "-i",
        ])
        .arg(&list)
        .args(["-c", "copy", "-movflags", "+faststart"])
        .arg(&joined)
        .stdin(Stdio::null())
        .output()
        .or_else(|e| fail(target, key, format!("cannot run ffmpeg: {e}")))?;
    let _ = std::fs::remove_file(&list);
    if !out.status.success() {
        let _ = std::fs::remove_file(&joined);
        return fail(
            target,
            key,
            format!(
                "ffmpeg concat: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        );
    }
    std::fs::rename(&joined, target).or_else(|e| fail(target, key, e.to_string()))?;
    let _ = std::fs::remove_file(episode);
    Ok(())
}

/// Streams episodes into a new dataset at `root` (which must not exist).
pub struct DatasetWriter {
    root: PathBuf,
    options: WriteOptions,
    cameras: Vec<(String, u32, u32)>,
    data: Option<Table>,
    data_file: (i64, i64),
    videos: Vec<VideoFiles>,
    frames: i64,
    episodes: Vec<EpisodeRow>,
    tasks: BTreeMap<String, i64>,
}

struct EpisodeRow {
    index: i64,
    task: String,
    length: i64,
    from: i64,
    data_file: (i64, i64),
    /// Per camera: its file and the episode's first second in it.
    videos: Vec<((i64, i64), f64)>,
    /// The stats of every feature that is not a frame, in the data's column order.
    vectors: Vec<(String, Stats)>,
    images: Vec<Stats>,
    depths: Vec<Stats>,
}

impl DatasetWriter {
    /// `cameras`: (name, width, height) of each camera's frames.
    pub fn create(
        root: &Path,
        cameras: Vec<(String, u32, u32)>,
        options: WriteOptions,
    ) -> Result<Self, LerobotError> {
        if root.exists() {
            return fail(root, "", "exists (refusing to write into it)");
        }
        std::fs::create_dir_all(root.join("meta")).or_else(|e| fail(root, "", e.to_string()))?;
        let mut videos = Vec::new();
        if options.video {
            for (name, w, h) in &cameras {
                let key = format!("observation.images.{name}");
                if let Some(why) = options.codec.refuses((*w, *h)) {
                    return fail(root, &key, why);
                }
                let dir = root.join("videos").join(&key);
                videos.push(VideoFiles::new(
                    &key,
                    false,
                    (*w, *h),
                    options.fps,
                    options.codec,
                    options.video_file_mb,
                    (0, 0),
                    Box::new(move |f| dir.join(chunk_file(f, "mp4"))),
                ));
            }
            if options.depth {
                for (name, w, h) in &cameras {
                    let key = format!("observation.images.{name}_depth");
                    let dir = root.join("videos").join(&key);
                    videos.push(VideoFiles::new(
                        &key,
                        true,
                        (*w, *h),
                        options.fps,
                        VideoCodec::LEROBOT,
                        options.video_file_mb,
                        (0, 0),
                        Box::new(move |f| dir.join(chunk_file(f, "mp4"))),
                    ));
                }
            }
        }
        Ok(DatasetWriter {
            root: root.to_path_buf(),
            cameras,
            options,
            data: None,
            data_file: (0, 0),
            videos,
            frames: 0,
            episodes: Vec::new(),
            tasks: BTreeMap::new(),
        })
    }

    /// Appends an episode: per step its state and action rows (in `names` order), efforts if written,
    /// its frames (in camera order) and whether it was replaced.
    pub fn write_episode(
        &mut self,
        task: &str,
        rows: &[(Vec<f64>, Vec<f64>, Vec<f64>)],
        frames: &mut dyn FnMut(usize) -> Result<Vec<CameraFrame>, String>,
        replaced: &[bool],
    ) -> Result<(), LerobotError> {
        let n = rows.len();
        let index = self.episodes.len() as i64;
        let next = self.tasks.len() as i64;
        let task_index = *self.tasks.entry(task.to_string()).or_insert(next);
        let mut images: Vec<Vec<Vec<u8>>> = vec![Vec::new(); self.cameras.len()];
        let sampled = sample_indices(n);
        let mut image_stats = vec![ImageStatsBuilder::default(); self.cameras.len()];
        let mut depth_stats = vec![ImageStatsBuilder::default(); self.cameras.len()];
        let mut depth_images: Vec<Vec<Vec<u8>>> = vec![Vec::new(); self.cameras.len()];
        let quantiser = Quantiser::default();
        let fps = self.options.fps;
        for v in &mut self.videos {
            v.begin()?;
        }
        for t in 0..n {
            let f = frames(t)
                .or_else(|e| fail(&self.root, "", format!("episode {index} frame {t}: {e}")))?;
            if f.len() != self.cameras.len() {
                return fail(
                    &self.root,
                    "",
                    format!(
                        "episode {index} frame {t}: {} frames, {} cameras",
                        f.len(),
                        self.cameras.len()
                    ),
                );
            }
            let sample = sampled.binary_search(&t).is_ok();
            let ncam = self.cameras.len();
            for (c, frame) in f.iter().enumerate() {
                let img = &frame.rgb;
                let (_, w, h) = &self.cameras[c];
                if img.dimensions() != (*w, *h) {
                    return fail(
                        &self.root,
                        &self.cameras[c].0,
                        format!("frame {t}: {}x{}, not {w}x{h}", img.width(), img.height()),
                    );
                }
                if sample {
                    image_stats[c].add(img);
                }
                if let Some(v) = self.videos.get_mut(c) {
                    v.push(img)?;
                } else {
                    let mut png = Vec::new();
                    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                        .or_else(|err| fail(&self.root, &self.cameras[c].0, err.to_string()))?;
                    images[c].push(png);
                }
                if self.options.depth {
                    let d = &frame.depth.metres;
                    let name = &self.cameras[c].0;
                    if d.len() != (*w * *h) as usize || !d.iter().any(|x| x.is_finite()) {
                        return fail(
                            &self.root,
                            &format!("observation.images.{name}_depth"),
                            format!("episode {index} frame {t}: camera {name} has no depth map of {w}x{h} (write without depth)"),
                        );
                    }
                    if sample {
                        depth_stats[c].add_depth(d, (*w, *h));
                    }
                    if let Some(e) = self.videos.get_mut(ncam + c).filter(|v| v.depth) {
                        e.push_depth(d, &quantiser)?;
                    } else {
                        let tiff =
                            tiff_bytes(d, (*w, *h)).or_else(|err| fail(&self.root, name, err))?;
                        depth_images[c].push(tiff);
                    }
                }
            }
        }
        // each video's episode into its file, or the next file at the size limit
        let spans = self
            .videos
            .iter_mut()
            .map(|v| v.end(n))
            .collect::<Result<Vec<_>, _>>()?;
        let f32s = |v: &Vec<f64>| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let state: Vec<Vec<f32>> = rows.iter().map(|r| f32s(&r.0)).collect();
        let action: Vec<Vec<f32>> = rows.iter().map(|r| f32s(&r.1)).collect();
        let effort: Vec<Vec<f32>> = rows.iter().map(|r| f32s(&r.2)).collect();
        let back = |v: &[Vec<f32>]| {
            v.iter()
                .map(|r| r.iter().map(|&x| f64::from(x)).collect())
                .collect::<Vec<Vec<f64>>>()
        };
        let mut columns: Vec<(String, Values)> = vec![
            ("observation.state".into(), Values::Floats(state.clone())),
            ("action".into(), Values::Floats(action.clone())),
        ];
        if self.options.effort {
            columns.push(("observation.effort".into(), Values::Floats(effort.clone())));
        }
        if !self.options.video {
            for (c, (name, _, _)) in self.cameras.iter().enumerate() {
                columns.push((
                    format!("observation.images.{name}"),
                    Values::Image(std::mem::take(&mut images[c])),
                ));
                if self.options.depth {
                    columns.push((
                        format!("observation.images.{name}_depth"),
                        Values::Image(std::mem::take(&mut depth_images[c])),
                    ));
                }
            }
        }
        columns.push((
            "timestamp".into(),
            Values::Float((0..n).map(|t| (t as f64 / fps) as f32).collect()),
        ));
        columns.push(("frame_index".into(), Values::Long((0..n as i64).collect())));
        columns.push(("episode_index".into(), Values::Long(vec![index; n])));
        columns.push((
            "index".into(),
            Values::Long((self.frames..self.frames + n as i64).collect()),
        ));
        columns.push(("task_index".into(), Values::Long(vec![task_index; n])));
        if self.options.provenance_column {
            columns.push((
                "ropa.replaced".into(),
                Values::Long(replaced.iter().map(|&r| i64::from(r)).collect()),
            ));
        }
        let refs: Vec<(String, &Values)> = columns.iter().map(|(k, v)| (k.clone(), v)).collect();
        if self.data.is_none() {
            let path = self
                .root
                .join(format!("data/{}", chunk_file(self.data_file, "parquet")));
            self.data = Some(Table::create(&path, &refs, Vec::new())?);
        }
        let data_file = self.data_file;
        if let Some(d) = self.data.as_mut() {
            d.row_group(&refs)?;
            // a data file that has reached its size limit is closed; the next episode starts another
            let written = d.writer.as_ref().map_or(0, |w| w.bytes_written());
            if written as f64 >= self.options.data_file_mb * 1e6 {
                if let Some(d) = self.data.take() {
                    d.close()?;
                }
                self.data_file = next_file(self.data_file);
            }
        }
        // every feature's stats, as LeRobot computes an episode's (frames sampled below)
        let scalars = |v: Vec<f64>| stats(&v.into_iter().map(|x| vec![x]).collect::<Vec<_>>());
        let mut vectors = vec![
            ("observation.state".to_string(), stats(&back(&state))),
            ("action".to_string(), stats(&back(&action))),
        ];
        if self.options.effort {
            vectors.push(("observation.effort".into(), stats(&back(&effort))));
        }
        vectors.push((
            "timestamp".into(),
            scalars((0..n).map(|t| f64::from((t as f64 / fps) as f32)).collect()),
        ));
        vectors.push((
            "frame_index".into(),
            scalars((0..n).map(|t| t as f64).collect()),
        ));
        vectors.push(("episode_index".into(), scalars(vec![index as f64; n])));
        vectors.push((
            "index".into(),
            scalars((0..n).map(|t| (self.frames + t as i64) as f64).collect()),
        ));
        vectors.push(("task_index".into(), scalars(vec![task_index as f64; n])));
        if self.options.provenance_column {
            vectors.push((
                "ropa.replaced".into(),
                scalars(replaced.iter().map(|&r| f64::from(u8::from(r))).collect()),
            ));
        }
        self.episodes.push(EpisodeRow {
            index,
            task: task.to_string(),
            length: n as i64,
            from: self.frames,
            data_file,
            videos: spans,
            vectors,
            images: image_stats
                .into_iter()
                .map(|b| b.finish().unwrap_or_default())
                .collect(),
            depths: depth_stats
                .into_iter()
                .map(|b| b.finish().unwrap_or_default())
                .collect(),
        });
        self.frames += n as i64;
        Ok(())
    }

    /// Closes the data file and the videos, and writes `meta/`.
    pub fn finish(mut self) -> Result<PathBuf, LerobotError> {
        if let Some(d) = self.data.take() {
            d.close()?;
        }
        let fps = self.options.fps;
        // meta/episodes
        let ep = &self.episodes;
        let stat_cols = |prefix: &str,
                         nested: bool,
                         f: &dyn Fn(&EpisodeRow) -> &Stats|
         -> Vec<(String, Values)> {
            STAT_NAMES
                .iter()
                .map(|&s| {
                    let name = format!("stats/{prefix}/{s}");
                    let v = if s == "count" {
                        Values::Longs(
                            ep.iter()
                                .map(|e| f(e).count.iter().map(|&c| c as i64).collect())
                                .collect(),
                        )
                    } else {
                        let rows = ep.iter().map(|e| f(e).get(s).unwrap_or_default()).collect();
                        if nested {
                            Values::Channels(rows)
                        } else {
                            Values::Doubles(rows)
                        }
                    };
                    (name, v)
                })
                .collect()
        };
        let mut cols: Vec<(String, Values)> = vec![
            (
                "episode_index".into(),
                Values::Long(ep.iter().map(|e| e.index).collect()),
            ),
            (
                "tasks".into(),
                Values::Strings(ep.iter().map(|e| vec![e.task.clone()]).collect()),
            ),
            (
                "length".into(),
                Values::Long(ep.iter().map(|e| e.length).collect()),
            ),
            (
                "data/chunk_index".into(),
                Values::Long(ep.iter().map(|e| e.data_file.0).collect()),
            ),
            (
                "data/file_index".into(),
                Values::Long(ep.iter().map(|e| e.data_file.1).collect()),
            ),
            (
                "dataset_from_index".into(),
                Values::Long(ep.iter().map(|e| e.from).collect()),
            ),
            (
                "dataset_to_index".into(),
                Values::Long(ep.iter().map(|e| e.from + e.length).collect()),
            ),
        ];
        for (c, v) in self.videos.iter().enumerate() {
            let k = format!("videos/{}", v.key);
            cols.push((
                format!("{k}/chunk_index"),
                Values::Long(ep.iter().map(|e| e.videos[c].0 .0).collect()),
            ));
            cols.push((
                format!("{k}/file_index"),
                Values::Long(ep.iter().map(|e| e.videos[c].0 .1).collect()),
            ));
            cols.push((
                format!("{k}/from_timestamp"),
                Values::Double(ep.iter().map(|e| e.videos[c].1).collect()),
            ));
            cols.push((
                format!("{k}/to_timestamp"),
                Values::Double(
                    ep.iter()
                        .map(|e| e.videos[c].1 + e.length as f64 / fps)
                        .collect(),
                ),
            ));
        }
        let vector_keys: Vec<String> = ep
            .first()
            .map(|e| e.vectors.iter().map(|(k, _)| k.clone()).collect())
            .unwrap_or_default();
        for (i, key) in vector_keys.iter().enumerate() {
            cols.extend(stat_cols(key, false, &|e| &e.vectors[i].1));
        }
        for (c, (name, _, _)) in self.cameras.iter().enumerate() {
            cols.extend(stat_cols(
                &format!("observation.images.{name}"),
                true,
                &|e| &e.images[c],
            ));
            if self.options.depth {
                cols.extend(stat_cols(
                    &format!("observation.images.{name}_depth"),
                    true,
                    &|e| &e.depths[c],
                ));
            }
        }
        cols.push((
            "meta/episodes/chunk_index".into(),
            Values::Long(vec![0; ep.len()]),
        ));
        cols.push((
            "meta/episodes/file_index".into(),
            Values::Long(vec![0; ep.len()]),
        ));
        let refs: Vec<(String, &Values)> = cols.iter().map(|(k, v)| (k.clone(), v)).collect();
        let path = self.root.join("meta/episodes/chunk-000/file-000.parquet");
        let mut t = Table::create(&path, &refs, Vec::new())?;
        t.row_group(&refs)?;
        t.close()?;
        // meta/tasks.parquet: the task is the pandas index
        let mut tasks: Vec<(&String, &i64)> = self.tasks.iter().collect();
        tasks.sort_by_key(|(_, i)| **i);
        let cols = [
            (
                "task_index".to_string(),
                Values::Long(tasks.iter().map(|(_, i)| **i).collect()),
            ),
            (
                "__index_level_0__".to_string(),
                Values::Str(tasks.iter().map(|(t, _)| (*t).clone()).collect()),
            ),
        ];
        let refs: Vec<(String, &Values)> = cols.iter().map(|(k, v)| (k.clone(), v)).collect();
        let pandas = serde_json::json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
            ],
            "creator": {"library": "ropa", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.2.0"
        });
        let path = self.root.join("meta/tasks.parquet");
        let mut t = Table::create(
            &path,
            &refs,
            vec![KeyValue::new("pandas".into(), pandas.to_string())],
        )?;
        t.row_group(&refs)?;
        t.close()?;
        // meta/stats.json: the episodes' stats aggregated, as LeRobot aggregates them
        let total = self.frames;
        let mut all = serde_json::Map::new();
        for (i, key) in vector_keys.iter().enumerate() {
            let parts: Vec<&Stats> = self.episodes.iter().map(|e| &e.vectors[i].1).collect();
            if let Some(s) = aggregate(&parts) {
                all.insert(key.clone(), serde_json::to_value(s).unwrap_or_default());
            }
        }
        for (c, (name, _, _)) in self.cameras.iter().enumerate() {
            // per channel, as LeRobot aggregates its episodes' image stats
            let parts: Vec<&Stats> = self.episodes.iter().map(|e| &e.images[c]).collect();
            if let Some(s) = aggregate(&parts) {
                all.insert(format!("observation.images.{name}"), channel_json(&s));
            }
            let parts: Vec<&Stats> = self.episodes.iter().map(|e| &e.depths[c]).collect();
            if let Some(s) = aggregate(&parts).filter(|_| self.options.depth) {
                all.insert(format!("observation.images.{name}_depth"), channel_json(&s));
            }
        }
        let write_json = |p: &Path, v: &serde_json::Value| -> Result<(), LerobotError> {
            let text = serde_json::to_string_pretty(v).unwrap_or_default();
            std::fs::write(p, text + "\n").or_else(|e| fail(p, "", e.to_string()))
        };
        write_json(
            &self.root.join("meta/stats.json"),
            &serde_json::Value::Object(all),
        )?;
        // meta/info.json
        let vector = |names: &[String]| serde_json::json!({"dtype": "float32", "shape": [names.len()], "names": names});
        let scalar = |dtype: &str| serde_json::json!({"dtype": dtype, "shape": [1], "names": null});
        let mut features = serde_json::Map::new();
        features.insert("observation.state".into(), vector(&self.options.names));
        features.insert("action".into(), vector(&self.options.names));
        if self.options.effort {
            features.insert("observation.effort".into(), vector(&self.options.names));
        }
        for (name, w, h) in &self.cameras {
            let mut f = serde_json::json!({
                "dtype": if self.options.video { "video" } else { "image" },
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
            });
            if self.options.video {
                f["info"] = serde_json::json!({
                    "video.height": h, "video.width": w, "video.codec": self.options.codec.name(), "video.pix_fmt": self.options.codec.pix_fmt(),
                    "video.is_depth_map": false, "video.fps": fps, "video.channels": 3, "has_audio": false
                });
            }
            features.insert(format!("observation.images.{name}"), f);
            if self.options.depth {
                features.insert(
                    format!("observation.images.{name}_depth"),
                    depth_feature(self.options.video, (*w, *h), fps, &Quantiser::default()),
                );
            }
        }
        features.insert("timestamp".into(), scalar("float32"));
        for k in ["frame_index", "episode_index", "index", "task_index"] {
            features.insert(k.into(), scalar("int64"));
        }
        if self.options.provenance_column {
            features.insert("ropa.replaced".into(), scalar("int64"));
        }
        let info = serde_json::json!({
            "codebase_version": "v3.0",
            "robot_type": self.options.robot_type,
            "total_episodes": self.episodes.len(),
            "total_frames": total,
            "total_tasks": self.tasks.len(),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": self.options.data_file_mb,
            "video_files_size_in_mb": self.options.video_file_mb,
            "fps": if fps.fract() == 0.0 { serde_json::json!(fps as i64) } else { serde_json::json!(fps) },
            "splits": {"train": format!("0:{}", self.episodes.len())},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": if self.options.video { serde_json::json!("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4") } else { serde_json::Value::Null },
            "features": features,
        });
        write_json(&self.root.join("meta/info.json"), &info)?;
        Ok(self.root.clone())
    }
}

/// Per-channel stats as LeRobot's stats.json holds them: each stat (3, 1, 1), the count (1,).
pub fn channel_json(s: &Stats) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    for name in STAT_NAMES {
        let v = s.get(name).unwrap_or_default();
        m.insert(
            name.into(),
            if name == "count" {
                serde_json::json!(s.count)
            } else {
                serde_json::Value::Array(v.iter().map(|x| serde_json::json!([[x]])).collect())
            },
        );
    }
    serde_json::Value::Object(m)
}

/// A depth feature's `info.json` entry, as LeRobot 0.6 writes it (metres, `depth_unit` "m").
pub fn depth_feature(
    video: bool,
    (w, h): (u32, u32),
    fps: f64,
    q: &Quantiser,
) -> serde_json::Value {
    let mut f = serde_json::json!({
        "dtype": if video { "video" } else { "image" },
        "shape": [h, w, 1],
        "names": ["height", "width", "channels"],
        "info": {"is_depth_map": true, "depth_unit": "m"},
    });
    if video {
        f["info"] = serde_json::json!({
            "is_depth_map": true, "depth_unit": "m",
            "video.height": h, "video.width": w, "video.codec": "hevc", "video.pix_fmt": "gray12le",
            "video.fps": fps, "video.channels": 1, "has_audio": false, "video.g": 2,
            "video.extra_options": {"x265-params": "lossless=1"},
            "video.depth_min": q.min_m, "video.depth_max": q.max_m, "video.shift": q.shift_m,
            "video.use_log": q.log
        });
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every value within `tol` of lerobot's (absolute, scaled by the value's size).
    fn close(got: &[f64], want: &[f64], tol: f64, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}");
        for (k, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= tol * (1.0 + w.abs()),
                "{what}[{k}]: {g} vs lerobot's {w}"
            );
        }
    }

    /// Known answers: what lerobot 0.4.4's `get_feature_stats(a, axis=0, keepdims=False)` and
    /// `aggregate_feature_stats` return for these arrays (its histogram quantiles, not numpy's).
    #[test]
    fn stats_and_their_aggregate_are_lerobots() {
        let a = stats(&[vec![1.0, 10.0], vec![2.0, 20.0], vec![4.0, 40.0]]);
        close(&a.min, &[1.0, 10.0], 0.0, "min");
        close(&a.max, &[4.0, 40.0], 0.0, "max");
        close(
            &a.mean,
            &[2.3333333333333335, 23.333333333333332],
            1e-15,
            "mean",
        );
        close(
            &a.std,
            &[1.2472191289246466, 12.472191289246476],
            1e-14,
            "std",
        );
        close(&a.q01, &[0.9999999999, 9.9999999999], 1e-12, "q01");
        close(&a.q10, &[0.9999999999, 9.9999999999], 1e-12, "q10");
        close(
            &a.q50,
            &[1.99989999996666, 19.998999999966664],
            1e-12,
            "q50",
        );
        close(
            &a.q90,
            &[3.9998200000999877, 39.99820000009999],
            1e-12,
            "q90",
        );
        close(&a.q99, &[3.999982000099999, 39.9998200001], 1e-12, "q99");
        assert_eq!(a.count, vec![3]);
        let b = stats(&[vec![8.0, -1.0], vec![16.0, -2.0]]);
        let s = aggregate(&[&a, &b]).unwrap();
        close(&s.min, &[1.0, -2.0], 0.0, "agg min");
        close(&s.max, &[16.0, 40.0], 0.0, "agg max");
        close(&s.mean, &[6.2, 13.4], 1e-15, "agg mean");
        close(
            &s.std,
            &[5.455272678794342, 15.538339679644027],
            1e-14,
            "agg std",
        );
        close(&s.q01, &[3.7999999999, 5.1999999999], 1e-12, "agg q01");
        close(
            &s.q50,
            &[4.399939999939996, 11.199399999939999],
            1e-12,
            "agg q50",
        );
        close(
            &s.q90,
            &[8.799764000099989, 23.598904000099992],
            1e-12,
            "agg q90",
        );
        close(
            &s.q99,
            &[8.799976400099998, 23.5998904001],
            1e-12,
            "agg q99",
        );
        assert_eq!(s.count, vec![5]);
        // 1000 rows: sin(i)·i and (i mod 7)/2 (values on the bins' edges)
        let rows: Vec<Vec<f64>> = (0..1000)
            .map(|i| {
                let x = f64::from(i);
                vec![x.sin() * x, f64::from(i % 7) * 0.5]
            })
            .collect();
        let s = stats(&rows);
        close(&s.mean, &[-0.9272543941497324, 1.4985], 1e-12, "mean");
        close(
            &s.std,
            &[407.6455105628772, 0.9993736788609154],
            1e-12,
            "std",
        );
        close(&s.q01, &[-895.1976226643874, -1e-10], 1e-12, "q01");
        close(&s.q10, &[-561.6793638754152, -1e-10], 1e-12, "q10");
        close(
            &s.q50,
            &[0.08389827503530492, 1.500297902097922],
            1e-12,
            "q50",
        );
        close(
            &s.q90,
            &[554.8988633673821, 2.999577464888704],
            1e-12,
            "q90",
        );
        close(
            &s.q99,
            &[898.0529680765546, 2.9999577465788705],
            1e-12,
            "q99",
        );
        // one row: the quantiles are the mean (lerobot's _compute_basic_stats)
        let one = stats(&[vec![3.5]]);
        assert_eq!((one.q01[0], one.q99[0], one.std[0]), (3.5, 3.5, 0.0));
    }

    #[test]
    fn video_codecs_are_checked_and_spelt_as_lerobot_spells_them() {
        let d = VideoCodec::from_config(None, None, None).unwrap();
        assert_eq!(d, VideoCodec::LEROBOT);
        assert_eq!((d.name(), d.pix_fmt()), ("av1", "yuv420p"));
        let h = VideoCodec::from_config(Some("h264"), Some("yuv444p"), None).unwrap();
        assert_eq!((h.name(), h.pix_fmt(), h.crf), ("h264", "yuv444p", 23));
        assert!(h.refuses((63, 48)).is_none(), "4:4:4 takes odd sizes");
        assert!(d.refuses((63, 64)).unwrap().contains("64x64"));
        for (codec, pix, crf, says) in [
            (Some("av1"), Some("yuv444p"), None, "yuv420p only"),
            (Some("vp9"), None, None, "video_codec"),
            (Some("hevc"), Some("rgb24"), None, "video_pix_fmt"),
            (Some("hevc"), None, Some(52), "0..=51"),
            (None, None, Some(64), "0..=63"),
        ] {
            let e = VideoCodec::from_config(codec, pix, crf).unwrap_err();
            assert!(e.contains(says), "{e}");
        }
    }

    /// Known answers: lerobot 0.4.4's `compute_stats.sample_indices(n)`.
    #[test]
    fn sampled_frames_are_lerobots() {
        assert_eq!(sample_indices(1), vec![0]);
        assert_eq!(sample_indices(7), (0..7).collect::<Vec<_>>());
        assert_eq!(sample_indices(100), (0..100).collect::<Vec<_>>());
        let s = sample_indices(101);
        assert_eq!((s.len(), &s[97..]), (100, &[98, 99, 100][..]));
        let s = sample_indices(1000);
        assert_eq!(s.len(), 177);
        assert_eq!(
            (&s[..6], &s[174..]),
            (&[0, 6, 11, 17, 23, 28][..], &[988, 993, 999][..])
        );
        let s = sample_indices(12345);
        assert_eq!(s.len(), 1171);
        assert_eq!(
            (&s[..6], &s[1168..]),
            (&[0, 11, 21, 32, 42, 53][..], &[12323, 12333, 12344][..])
        );
    }
}

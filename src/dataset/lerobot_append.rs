//! A LeRobot v3.0 dataset written back with augmented copies of its episodes appended, changing
//! nothing of the input that the copies do not need changed:
//! - every file of the input is copied byte for byte (the videos, `meta/tasks.parquet`,
//!   `meta/episodes/*`, anything else in the folder), except the data parquet files, the two JSON
//!   files of `meta/` and dot-folders at the top (`.cache`, `.git`);
//! - each data file is written again row group for row group, every leaf column value for value
//!   (whatever the columns: those ropa does not know travel unchanged), plus the per-frame column
//!   `ropa.replaced` (0 for the originals) when the input has none; the arrow and `datasets` schema
//!   metadata are left out (they would not name the added column);
//! - each augmented copy becomes a new episode after the last one, in new data files (the source
//!   episode's rows with the state, action, effort and velocity values ropa's episode model holds
//!   replaced at the replaced frames only, the frames of the task's cameras in image mode likewise,
//!   `episode_index`, `index` and `ropa.replaced` set) and, per camera of the task, new AV1 video
//!   files of the copy's frames; the cameras the task does not use keep pointing at the source
//!   episode's span of the original videos;
//! - `meta/episodes` gets a new file whose rows are the source episodes' rows with the copies'
//!   indices, files, spans and the stats of what changed; `meta/stats.json` is the input's
//!   aggregated with the copies' per-episode stats as LeRobot aggregates them; `meta/info.json` is
//!   the input's with the new totals, the train split and the `ropa.replaced` feature.
//!
//! Data and video files are closed at `data_files_size_in_mb` / `video_files_size_in_mb`, and the
//! file after `file-999` is in the next chunk, as LeRobot's writer does.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use parquet::file::reader::FileReader;

use super::lerobot::{
    depth_key, fill_template, value_map, Dataset, EpisodeOptions, LerobotError, ValueMap,
};
use super::lerobot_depth::{tiff_bytes, Quantiser};
use super::lerobot_writer::{
    aggregate, chunk_file, next_file, sample_indices, stats, ImageStatsBuilder, Stats, VideoFiles,
    STAT_NAMES,
};
use super::parquet_rows::{self as pr, Rows};
use crate::episode::{CameraFrame, Step};

fn fail<T>(path: &Path, field: &str, what: impl Into<String>) -> Result<T, LerobotError> {
    Err(LerobotError {
        path: path.to_path_buf(),
        field: (!field.is_empty()).then(|| field.to_string()),
        what: what.into(),
    })
}

/// The per-frame provenance column.
pub const REPLACED: &str = "ropa.replaced";
/// Folders deeper than this in the input are refused (a loop of links, a mistaken root).
const MAX_DEPTH: usize = 16;

/// One augmented copy to append.
pub struct Augmented<'a> {
    /// The source episode's `episode_index`.
    pub source: i64,
    /// Per frame: whether it was replaced.
    pub replaced: Vec<bool>,
    /// Per frame: the copy's step (its joints; frames come from `frames`).
    pub steps: Vec<Step>,
    /// Frame `t` of each camera of the task, in the order of `keys`.
    pub frames: Box<dyn FnMut(usize) -> Result<Vec<CameraFrame>, String> + 'a>,
}

/// How new files are written.
#[derive(Debug, Clone)]
pub struct AppendOptions {
    /// The new colour videos' encoding.
    pub codec: crate::dataset::lerobot_writer::VideoCodec,
    pub data_file_mb: f64,
    pub video_file_mb: f64,
}

/// What was written.
#[derive(Debug, Clone, Default)]
pub struct AppendReport {
    /// The new episodes' indices, in order.
    pub episodes: Vec<i64>,
    /// Files copied byte for byte, and files written (relative to the dataset's root).
    pub copied: Vec<PathBuf>,
    pub written: Vec<PathBuf>,
}

fn copy_tree(
    from: &Path,
    to: &Path,
    rel: &Path,
    skip: &dyn Fn(&Path) -> bool,
    report: &mut AppendReport,
) -> Result<(), LerobotError> {
    if rel.components().count() > MAX_DEPTH {
        return fail(
            &from.join(rel),
            "",
            format!("more than {MAX_DEPTH} folders deep"),
        );
    }
    for entry in super::lerobot::sorted_dir(&from.join(rel))? {
        let name = entry.file_name().unwrap_or_default();
        let r = rel.join(name);
        if rel.as_os_str().is_empty() && name.to_string_lossy().starts_with('.') {
            continue;
        }
        if entry.is_dir() {
            copy_tree(from, to, &r, skip, report)?;
        } else if entry.is_file() && !skip(&r) {
            let target = to.join(&r);
            if let Some(p) = target.parent() {
                std::fs::create_dir_all(p).or_else(|e| fail(p, "", e.to_string()))?;
            }
            std::fs::copy(&entry, &target)
                .or_else(|e| fail(&entry, "", format!("copying: {e}")))?;
            report.copied.push(r);
        }
    }
    Ok(())
}

/// Every parquet file under `dir`, sorted.
fn parquet_files(dir: &Path, depth: usize) -> Result<Vec<PathBuf>, LerobotError> {
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    if depth > MAX_DEPTH {
        return fail(dir, "", format!("more than {MAX_DEPTH} folders deep"));
    }
    for p in super::lerobot::sorted_dir(dir)? {
        if p.is_dir() {
            out.extend(parquet_files(&p, depth + 1)?);
        } else if p.extension().is_some_and(|x| x == "parquet") {
            out.push(p);
        }
    }
    Ok(out)
}

/// The key-value metadata of a rewritten file: the file's own, less the arrow and `datasets`
/// schemas (they would not name an added column).
fn kept_metadata(
    reader: &parquet::file::serialized_reader::SerializedFileReader<std::fs::File>,
) -> Vec<parquet::file::metadata::KeyValue> {
    reader
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .filter(|k| k.key != "ARROW:schema" && k.key != "huggingface")
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

/// The schema of data file `path` (open in `reader`) with a `ropa.replaced` column, and whether it
/// had one already.
fn schema_with_replaced(
    path: &Path,
    reader: &parquet::file::reader::SerializedFileReader<std::fs::File>,
) -> Result<(parquet::schema::types::TypePtr, bool), LerobotError> {
    let schema = reader.metadata().file_metadata().schema_descr_ptr();
    let has = schema
        .root_schema()
        .get_fields()
        .iter()
        .any(|f| f.name() == REPLACED);
    let added = if has {
        Vec::new()
    } else {
        vec![pr::int64_field(REPLACED).or_else(|e| fail(path, REPLACED, e.to_string()))?]
    };
    let schema = pr::schema_with(&schema, added).or_else(|e| fail(path, "", e.to_string()))?;
    Ok((schema, has))
}

/// Copies data file `from` to `to` row group for row group, adding `ropa.replaced` = 0 when it has
/// no such column.
fn rewrite_data_file(from: &Path, to: &Path) -> Result<(), LerobotError> {
    let reader = pr::open(from)?;
    let (new_schema, has) = schema_with_replaced(from, &reader)?;
    let mut w = pr::RowsWriter::create(to, new_schema, kept_metadata(&reader))?;
    for g in 0..reader.num_row_groups() {
        let mut rows = pr::read_row_group(from, &reader, g)?;
        if !has {
            let n = rows.len();
            rows.push_i64(REPLACED, vec![0; n]);
        }
        w.row_group(&rows)?;
    }
    w.close()
}

/// Episode `index`'s rows of its data file, every leaf.
fn source_rows(ds: &Dataset, index: i64) -> Result<(Rows, PathBuf), LerobotError> {
    let Some(e) = ds.episodes.iter().find(|e| e.index == index) else {
        return fail(
            &ds.root.join("meta/episodes"),
            "episode_index",
            format!("no episode {index}"),
        );
    };
    let path = ds.data_file(e);
    let reader = pr::open(&path)?;
    let mut out: Option<Rows> = None;
    for g in 0..reader.num_row_groups() {
        let rows = pr::read_row_group(&path, &reader, g)?;
        let Some(ep) = rows.leaf("episode_index") else {
            return fail(&path, "episode_index", "no such column");
        };
        let keep: Vec<usize> = (0..rows.len())
            .filter(|&r| {
                rows.leaves[ep]
                    .values
                    .numbers(rows.leaves[ep].row_values(r))
                    .is_some_and(|v| v.first() == Some(&(index as f64)))
            })
            .collect();
        if keep.is_empty() {
            continue;
        }
        let part = rows.select(&keep);
        match out.as_mut() {
            None => out = Some(part),
            Some(o) => {
                o.append(&part);
            }
        }
    }
    let rows = out.map_or_else(
        || {
            fail(
                &path,
                "episode_index",
                format!("no rows of episode {index}"),
            )
        },
        Ok,
    )?;
    if rows.len() != e.length {
        return fail(
            &path,
            "episode_index",
            format!(
                "episode {index}: {} rows, meta/episodes says {}",
                rows.len(),
                e.length
            ),
        );
    }
    Ok((rows, path))
}

/// The numbers of row `r` of column `name`.
fn row_numbers(rows: &Rows, name: &str, r: usize) -> Option<Vec<f64>> {
    let l = &rows.leaves[rows.leaf(name)?];
    l.values.numbers(l.row_values(r))
}

/// Sets every row of scalar column `name`.
fn set_column(
    rows: &mut Rows,
    path: &Path,
    name: &str,
    v: &dyn Fn(usize) -> f64,
) -> Result<(), LerobotError> {
    let Some(i) = rows.leaf(name) else {
        return fail(path, name, "no such column");
    };
    for r in 0..rows.len() {
        rows.leaves[i]
            .set_row(r, &[v(r)])
            .or_else(|e| fail(path, name, e))?;
    }
    Ok(())
}

/// Which model values a vector feature holds, and where.
struct VectorFeature {
    key: String,
    map: ValueMap,
    width: usize,
}

fn overrides(
    step: &Step,
    key: &str,
    state: &str,
    action: &str,
) -> [Option<(Vec<f64>, Option<f64>)>; 2] {
    [&step.left, &step.right].map(|a| {
        if key == state {
            Some((a.positions.clone(), Some(a.gripper_position)))
        } else if key == action {
            Some((a.action.joint_positions.clone(), Some(a.action.gripper)))
        } else if key == "observation.effort" && a.efforts.len() == a.positions.len() {
            Some((a.efforts.clone(), None))
        } else if key == "observation.velocity" && a.velocities.len() == a.positions.len() {
            Some((a.velocities.clone(), None))
        } else {
            None
        }
    })
}

/// The (chunk, file) of the last file under `dir` named `chunk-C/file-F.ext`, if any.
fn last_file(dir: &Path) -> Option<(i64, i64)> {
    let parse = |s: &str, p: &str| s.strip_prefix(p)?.split('.').next()?.parse::<i64>().ok();
    let mut best = None;
    for chunk in std::fs::read_dir(dir).ok()?.flatten() {
        let Some(c) = parse(&chunk.file_name().to_string_lossy(), "chunk-") else {
            continue;
        };
        for f in std::fs::read_dir(chunk.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            if let Some(f) = parse(&f.file_name().to_string_lossy(), "file-") {
                best = best.max(Some((c, f)));
            }
        }
    }
    best
}

/// The first new file after what `dir` holds.
fn first_new(dir: &Path) -> (i64, i64) {
    last_file(dir).map_or((0, 0), next_file)
}

/// A JSON number tree's leaves, depth first.
fn flatten(v: &serde_json::Value, out: &mut Vec<f64>) {
    match v {
        serde_json::Value::Array(a) => a.iter().for_each(|x| flatten(x, out)),
        serde_json::Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
        _ => {}
    }
}

/// `template`'s nesting filled with `values` in order (integers stay integers).
fn unflatten(
    template: &serde_json::Value,
    values: &mut dyn Iterator<Item = f64>,
) -> serde_json::Value {
    match template {
        serde_json::Value::Array(a) => {
            serde_json::Value::Array(a.iter().map(|x| unflatten(x, values)).collect())
        }
        serde_json::Value::Number(n) => {
            let x = values.next().unwrap_or(f64::NAN);
            if n.is_f64() {
                serde_json::json!(x)
            } else {
                serde_json::json!(x.round() as i64)
            }
        }
        other => other.clone(),
    }
}

/// Writes `ds` and the copies `episodes` as the dataset `out` (a new folder; see the module doc).
/// `keys` are the task's camera features, in frame order.
pub fn write_augmented(
    ds: &Dataset,
    out: &Path,
    options: &EpisodeOptions,
    keys: &[String],
    episodes: Vec<Augmented<'_>>,
    append: &AppendOptions,
) -> Result<AppendReport, LerobotError> {
    if out.exists() {
        return fail(out, "", "exists (refusing to write into it)");
    }
    let info_path = ds.root.join("meta/info.json");
    let mut report = AppendReport::default();
    let is_data = |r: &Path| r.starts_with("data") && r.extension().is_some_and(|x| x == "parquet");
    let skip = |r: &Path| {
        is_data(r) || r == Path::new("meta/info.json") || r == Path::new("meta/stats.json")
    };
    copy_tree(&ds.root, out, Path::new(""), &skip, &mut report)?;
    for f in parquet_files(&ds.root.join("data"), 0)? {
        let rel = f.strip_prefix(&ds.root).unwrap_or(&f).to_path_buf();
        rewrite_data_file(&f, &out.join(&rel))?;
        report.written.push(rel);
    }
    // the vector features ropa's model holds
    let mut vectors = Vec::new();
    for key in [
        options.state_key.as_str(),
        options.action_key.as_str(),
        "observation.effort",
        "observation.velocity",
    ] {
        let Some(f) = ds.info.features.get(key) else {
            continue;
        };
        match value_map(&info_path, key, f, options) {
            Ok(map) => vectors.push(VectorFeature {
                key: key.to_string(),
                map,
                width: f.shape.iter().product(),
            }),
            // efforts or velocities under other names stay as recorded
            Err(e) if key == options.state_key || key == options.action_key => return Err(e),
            Err(_) => {}
        }
    }
    // the frame features of the task's cameras: each camera's colour, then its depth if it has one
    let mut streams: Vec<(String, usize, bool)> = Vec::new();
    for (c, key) in keys.iter().enumerate() {
        streams.push((key.clone(), c, false));
        if let Some(dk) = depth_key(ds, key) {
            streams.push((dk, c, true));
        }
    }
    let video_keys: Vec<&String> = streams
        .iter()
        .filter(|s| ds.info.features[s.0.as_str()].dtype == "video")
        .map(|s| &s.0)
        .collect();
    let quantisers: Vec<Quantiser> = video_keys
        .iter()
        .map(|k| Quantiser::from_info(ds.info.features[k.as_str()].info.as_ref()))
        .collect();
    let rel = |p: PathBuf| p.strip_prefix(&ds.root).map(Path::to_path_buf).unwrap_or(p);
    let data_template = &ds.info.data_path;
    let video_template = ds.info.video_path.clone().unwrap_or_default();
    let mut data_file = first_new(&out.join("data"));
    let mut videos: Vec<VideoFiles> = Vec::with_capacity(video_keys.len());
    for key in &video_keys {
        let f = &ds.info.features[key.as_str()];
        let depth = streams.iter().any(|s| &s.0 == *key && s.2);
        let (template, out_root, k) = (video_template.clone(), out.to_path_buf(), key.to_string());
        let ds_path =
            move |(c, f): (i64, i64)| out_root.join(fill_template(&template, c, f, Some(&k)));
        videos.push(VideoFiles::new(
            key,
            depth,
            (f.shape[1] as u32, f.shape[0] as u32),
            ds.info.fps,
            append.codec,
            append.video_file_mb,
            first_new(&out.join("videos").join(key.as_str())),
            Box::new(ds_path),
        ));
    }
    let mut data_writer: Option<pr::RowsWriter> = None;
    let first_index = ds
        .episodes
        .iter()
        .map(|e| e.index)
        .max()
        .map_or(0, |m| m + 1);
    let mut global = ds
        .episodes
        .iter()
        .map(|e| e.to_index)
        .max()
        .unwrap_or(0)
        .max(ds.info.total_frames as i64);
    let fps = ds.info.fps;
    // per new episode: what its meta/episodes row needs
    struct NewRow {
        source: i64,
        index: i64,
        length: usize,
        from: i64,
        data_file: (i64, i64),
        videos: Vec<((i64, i64), f64)>,
        stats: BTreeMap<String, Stats>,
    }
    let mut new_rows = Vec::new();
    let data_schema = {
        let first = ds.episodes.first().map(|e| ds.data_file(e));
        let Some(p) = first else {
            return fail(&ds.root, "", "no episodes");
        };
        let reader = pr::open(&p)?;
        let (schema, has) = schema_with_replaced(&p, &reader)?;
        (schema, kept_metadata(&reader), has)
    };
    for (j, mut a) in episodes.into_iter().enumerate() {
        let index = first_index + j as i64;
        let (mut rows, path) = source_rows(ds, a.source)?;
        let n = rows.len();
        if a.steps.len() != n || a.replaced.len() != n {
            return fail(
                &path,
                "episode_index",
                format!(
                    "episode {}: {n} rows, its augmented copy has {} steps",
                    a.source,
                    a.steps.len()
                ),
            );
        }
        if !data_schema.2 {
            rows.push_i64(REPLACED, vec![0; n]);
        }
        // values at the replaced frames
        let mut stats_of = BTreeMap::new();
        for v in &vectors {
            let Some(leaf) = rows.leaf(&v.key) else {
                return fail(&path, &v.key, "no such column");
            };
            for (t, step) in a.steps.iter().enumerate() {
                if !a.replaced[t] {
                    continue;
                }
                let mut vals = rows.leaves[leaf]
                    .values
                    .numbers(rows.leaves[leaf].row_values(t))
                    .unwrap_or_default();
                if vals.len() != v.width {
                    return fail(
                        &path,
                        &v.key,
                        format!(
                            "frame {t}: {} values, the feature has {}",
                            vals.len(),
                            v.width
                        ),
                    );
                }
                for (arm, new) in overrides(step, &v.key, &options.state_key, &options.action_key)
                    .iter()
                    .enumerate()
                {
                    let Some((joints, gripper)) = new else {
                        continue;
                    };
                    let (idx, g) = &v.map.arms[arm];
                    for (k, &i) in idx.iter().enumerate() {
                        if let Some(x) = joints.get(k) {
                            vals[i] = *x;
                        }
                    }
                    if let Some(x) = gripper {
                        vals[*g] = *x;
                    }
                }
                rows.leaves[leaf]
                    .set_row(t, &vals)
                    .or_else(|e| fail(&path, &v.key, e))?;
            }
            let all: Vec<Vec<f64>> = (0..n)
                .filter_map(|t| row_numbers(&rows, &v.key, t))
                .collect();
            stats_of.insert(v.key.clone(), stats(&all));
        }
        set_column(&mut rows, &path, "episode_index", &|_| index as f64)?;
        set_column(&mut rows, &path, "index", &|r| (global + r as i64) as f64)?;
        set_column(&mut rows, &path, REPLACED, &|r| {
            f64::from(u8::from(a.replaced[r]))
        })?;
        stats_of.insert("episode_index".into(), stats(&vec![vec![index as f64]; n]));
        stats_of.insert(
            REPLACED.into(),
            stats(
                &a.replaced
                    .iter()
                    .map(|&r| vec![f64::from(u8::from(r))])
                    .collect::<Vec<_>>(),
            ),
        );
        stats_of.insert(
            "index".into(),
            stats(
                &(0..n)
                    .map(|r| vec![(global + r as i64) as f64])
                    .collect::<Vec<_>>(),
            ),
        );
        // frames: video keys encoded anew, image keys replaced at the replaced frames
        let sampled = sample_indices(n);
        let mut image_stats = vec![ImageStatsBuilder::default(); streams.len()];
        for v in &mut videos {
            v.begin()?;
        }
        for t in 0..n {
            let frames = (a.frames)(t)
                .or_else(|e| fail(&path, "", format!("episode {index} frame {t}: {e}")))?;
            if frames.len() != keys.len() {
                // one frame (colour and depth) per camera of the task
                return fail(
                    &path,
                    "",
                    format!(
                        "frame {t}: {} frames for {} cameras",
                        frames.len(),
                        keys.len()
                    ),
                );
            }
            let sample = sampled.binary_search(&t).is_ok();
            for (si, (key, c, depth)) in streams.iter().enumerate() {
                let frame = &frames[*c];
                let f = &ds.info.features[key.as_str()];
                let size = (f.shape[1] as u32, f.shape[0] as u32);
                let img = &frame.rgb;
                if img.dimensions() != size {
                    return fail(
                        &path,
                        key,
                        format!(
                            "frame {t}: {}x{}, the feature is {}x{}",
                            img.width(),
                            img.height(),
                            size.0,
                            size.1
                        ),
                    );
                }
                let d = &frame.depth.metres;
                if *depth && d.len() != (size.0 * size.1) as usize {
                    return fail(
                        &path,
                        key,
                        format!("frame {t}: no depth map of {}x{}", size.0, size.1),
                    );
                }
                if sample {
                    if *depth {
                        image_stats[si].add_depth(d, size);
                    } else {
                        image_stats[si].add(img);
                    }
                }
                if let Some(v) = video_keys.iter().position(|k| *k == key) {
                    if *depth {
                        videos[v].push_depth(d, &quantisers[v])?;
                    } else {
                        videos[v].push(img)?;
                    }
                } else if a.replaced[t] {
                    let Some(leaf) = rows.leaf(key) else {
                        return fail(&path, key, "no such column");
                    };
                    let bytes = if *depth {
                        tiff_bytes(d, size).or_else(|err| fail(&path, key, err))?
                    } else {
                        let mut png = Vec::new();
                        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                            .or_else(|err| fail(&path, key, err.to_string()))?;
                        png
                    };
                    rows.leaves[leaf]
                        .set_bytes(t, bytes)
                        .or_else(|e| fail(&path, key, e))?;
                }
            }
        }
        for ((key, _, _), b) in streams.iter().zip(image_stats) {
            if let Some(s) = b.finish() {
                stats_of.insert(key.clone(), s);
            }
        }
        let spans = videos
            .iter_mut()
            .map(|v| v.end(n))
            .collect::<Result<Vec<_>, _>>()?;
        // the data rows
        if data_writer.is_none() {
            let p = rel(ds.template(data_template, data_file.0, data_file.1, None));
            data_writer = Some(pr::RowsWriter::create(
                &out.join(&p),
                data_schema.0.clone(),
                data_schema.1.clone(),
            )?);
            report.written.push(p);
        }
        let this_data = data_file;
        if let Some(w) = data_writer.as_mut() {
            w.row_group(&rows)?;
            if w.bytes_written() as f64 >= append.data_file_mb * 1e6 {
                if let Some(w) = data_writer.take() {
                    w.close()?;
                }
                data_file = next_file(data_file);
            }
        }
        new_rows.push(NewRow {
            source: a.source,
            index,
            length: n,
            from: global,
            data_file: this_data,
            videos: spans,
            stats: stats_of,
        });
        report.episodes.push(index);
        global += n as i64;
    }
    if let Some(w) = data_writer.take() {
        w.close()?;
    }
    // meta/episodes: the source rows, as the input's files hold them
    let meta_dir = ds.root.join("meta/episodes");
    let mut sources: BTreeMap<i64, Rows> = BTreeMap::new();
    let mut schema = None;
    for f in parquet_files(&meta_dir, 0)? {
        let reader = pr::open(&f)?;
        if schema.is_none() {
            schema = Some((
                f.clone(),
                reader.metadata().file_metadata().schema_descr_ptr(),
                reader
                    .metadata()
                    .file_metadata()
                    .key_value_metadata()
                    .cloned()
                    .unwrap_or_default(),
            ));
        }
        for g in 0..reader.num_row_groups() {
            let rows = pr::read_row_group(&f, &reader, g)?;
            for r in 0..rows.len() {
                if let Some(i) =
                    row_numbers(&rows, "episode_index", r).and_then(|v| v.first().copied())
                {
                    if new_rows.iter().any(|n| n.source == i as i64) {
                        sources.insert(i as i64, rows.select(&[r]));
                    }
                }
            }
        }
    }
    let Some((schema_file, schema, kv)) = schema else {
        return fail(&meta_dir, "", "no episode metadata");
    };
    let meta_file = first_new(&out.join("meta/episodes"));
    let meta_rel = PathBuf::from(format!(
        "meta/episodes/{}",
        chunk_file(meta_file, "parquet")
    ));
    let mut meta_rows: Option<Rows> = None;
    for nr in &new_rows {
        let Some(src) = sources.get(&nr.source) else {
            return fail(
                &meta_dir,
                "episode_index",
                format!("no row of episode {}", nr.source),
            );
        };
        let mut row = src.clone();
        let mut set = |name: &str, v: &[f64]| -> Result<(), LerobotError> {
            match row.leaf(name) {
                Some(i) => row.leaves[i]
                    .set_row(0, v)
                    .or_else(|e| fail(&schema_file, name, e)),
                None => Ok(()),
            }
        };
        set("episode_index", &[nr.index as f64])?;
        set("data/chunk_index", &[nr.data_file.0 as f64])?;
        set("data/file_index", &[nr.data_file.1 as f64])?;
        set("dataset_from_index", &[nr.from as f64])?;
        set("dataset_to_index", &[(nr.from + nr.length as i64) as f64])?;
        set("meta/episodes/chunk_index", &[meta_file.0 as f64])?;
        set("meta/episodes/file_index", &[meta_file.1 as f64])?;
        for (c, key) in video_keys.iter().enumerate() {
            let ((chunk, file), from_s) = nr.videos[c];
            set(&format!("videos/{key}/chunk_index"), &[chunk as f64])?;
            set(&format!("videos/{key}/file_index"), &[file as f64])?;
            set(&format!("videos/{key}/from_timestamp"), &[from_s])?;
            set(
                &format!("videos/{key}/to_timestamp"),
                &[from_s + nr.length as f64 / fps],
            )?;
        }
        for (feature, s) in &nr.stats {
            for name in STAT_NAMES {
                if let Some(v) = s.get(name) {
                    set(&format!("stats/{feature}/{name}"), &v)?;
                }
            }
        }
        match meta_rows.as_mut() {
            None => meta_rows = Some(row),
            Some(m) => {
                if !m.append(&row) {
                    return fail(
                        &meta_dir,
                        "",
                        format!(
                            "episode {}'s row has other columns than {}'s",
                            nr.source,
                            schema_file.display()
                        ),
                    );
                }
            }
        }
    }
    if let Some(rows) = &meta_rows {
        let mut w = pr::RowsWriter::create(&out.join(&meta_rel), schema.root_schema_ptr(), kv)?;
        w.row_group(rows)?;
        w.close()?;
        report.written.push(meta_rel);
    }
    // meta/stats.json: the input's aggregated with the copies'
    let stats_path = ds.root.join("meta/stats.json");
    if stats_path.is_file() {
        let text = std::fs::read_to_string(&stats_path)
            .or_else(|e| fail(&stats_path, "", e.to_string()))?;
        let mut all: serde_json::Value =
            serde_json::from_str(&text).or_else(|e| fail(&stats_path, "", e.to_string()))?;
        if let Some(obj) = all.as_object_mut() {
            for (feature, entry) in obj.iter_mut() {
                let mut base = Stats::default();
                for name in STAT_NAMES {
                    let mut v = Vec::new();
                    if let Some(x) = entry.get(name) {
                        flatten(x, &mut v);
                    }
                    base.set(name, v);
                }
                // each copy's stats: what it changed, else its source's (the same values)
                let mut parts = vec![base.clone()];
                let mut complete = true;
                for (k, nr) in new_rows.iter().enumerate() {
                    if let Some(s) = nr.stats.get(feature) {
                        parts.push(s.clone());
                        continue;
                    }
                    let mut s = Stats::default();
                    let row = meta_rows.as_ref().map(|m| m.select(&[k]));
                    for name in STAT_NAMES {
                        match row
                            .as_ref()
                            .and_then(|r| row_numbers(r, &format!("stats/{feature}/{name}"), 0))
                        {
                            Some(v) => s.set(name, v),
                            None => complete = false,
                        }
                    }
                    parts.push(s);
                }
                if !complete {
                    continue;
                }
                let refs: Vec<&Stats> = parts.iter().collect();
                let Some(agg) = aggregate(&refs) else {
                    continue;
                };
                if let Some(e) = entry.as_object_mut() {
                    for name in STAT_NAMES {
                        if let (Some(t), Some(v)) = (e.get(name).cloned(), agg.get(name)) {
                            e.insert(name.into(), unflatten(&t, &mut v.into_iter()));
                        }
                    }
                }
            }
        }
        let p = out.join("meta/stats.json");
        std::fs::write(
            &p,
            serde_json::to_string_pretty(&all).unwrap_or_default() + "\n",
        )
        .or_else(|e| fail(&p, "", e.to_string()))?;
        report.written.push("meta/stats.json".into());
    }
    // meta/info.json
    let text =
        std::fs::read_to_string(&info_path).or_else(|e| fail(&info_path, "", e.to_string()))?;
    let mut info: serde_json::Value =
        serde_json::from_str(&text).or_else(|e| fail(&info_path, "", e.to_string()))?;
    let added_frames: usize = new_rows.iter().map(|r| r.length).sum();
    let total_episodes = ds.episodes.len() + new_rows.len();
    info["total_episodes"] = serde_json::json!(total_episodes);
    info["total_frames"] = serde_json::json!(ds.info.total_frames + added_frames);
    if info["splits"]["train"] == serde_json::json!(format!("0:{}", ds.episodes.len())) {
        info["splits"]["train"] = serde_json::json!(format!("0:{total_episodes}"));
    }
    if info["features"].get(REPLACED).is_none() {
        info["features"][REPLACED] =
            serde_json::json!({"dtype": "int64", "shape": [1], "names": null});
    }
    let p = out.join("meta/info.json");
    std::fs::write(
        &p,
        serde_json::to_string_pretty(&info).unwrap_or_default() + "\n",
    )
    .or_else(|e| fail(&p, "", e.to_string()))?;
    report.written.push("meta/info.json".into());
    Ok(report)
}

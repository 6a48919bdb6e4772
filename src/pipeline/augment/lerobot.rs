//! `[dataset] format = "lerobot"`: a LeRobot v3.0 dataset in; each of its episodes is converted into
//! ropa's episode model (`DIR/converted/episode_<index:06>.mcap`,
//! [`crate::dataset::lerobot::episode_layout`] with the task's `[episode]` names looked up in the
//! features' `names`, and `[dataset.cameras.*]` calibration), and those files are the run's inputs.
//! After the run the dataset is written back as `DIR/lerobot/`
//! ([`crate::dataset::lerobot_append`]): the input dataset with every file it holds copied byte
//! for byte (the videos included) but its data parquet files (the same rows value for value, plus
//! the per-frame column `ropa.replaced`) and `meta/info.json` / `meta/stats.json`; the augmented
//! copies appended as new episodes in new data and video files, and `meta/ropa_provenance.json`
//! (per new episode: its source episode, replaced frames, the augmented MCAP and its provenance;
//! which files were copied and which written). `[output] format = "mcap"` writes the MCAP outputs
//! only.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::output::Manifest;
use super::records::EpisodeProvenance;
use crate::dataset::lerobot::{self, Dataset, EpisodeSteps};
use crate::dataset::lerobot_append::{write_augmented, AppendOptions, Augmented};
use crate::episode::{DepthEncoding, EpisodeReader, WriteOptions};
use crate::task::atomic::{self, Policy};
use crate::task::{Task, UsageError};

/// The folder under DIR of the dataset written back.
pub const EXPORTED: &str = "lerobot";
/// The provenance file in its `meta/`.
pub const PROVENANCE: &str = "meta/ropa_provenance.json";

/// One episode of the dataset.
#[derive(Debug, Clone)]
pub struct Source {
    /// The dataset's root.
    pub root: PathBuf,
    /// Its `episode_index`.
    pub index: i64,
    /// Its converted file's name (`episode_<index:06>.mcap`).
    pub name: String,
}

impl Source {
    /// The path that names the episode in messages (`ROOT#episode_index`).
    pub fn path(&self) -> PathBuf {
        PathBuf::from(format!("{}#episode_{}", self.root.display(), self.index))
    }
}

/// The episodes of the task's dataset; the dataset may not lie inside `out`.
pub fn sources(task: &Task, out: &Path) -> anyhow::Result<Vec<Source>> {
    let root = task.dataset_path()?.to_path_buf();
    let root = root.canonicalize().unwrap_or(root);
    let out_canon = out.canonicalize().unwrap_or_else(|_| out.to_path_buf());
    if root.starts_with(&out_canon) || out_canon.starts_with(&root) {
        return Err(UsageError(format!(
            "the LeRobot dataset {} and --out {} overlap: refusing to write into the input",
            root.display(),
            out.display()
        ))
        .into());
    }
    let ds = Dataset::open(&root).map_err(|e| UsageError(e.to_string()))?;
    Ok(ds
        .episodes
        .iter()
        .map(|e| Source {
            root: root.clone(),
            index: e.index,
            name: format!("episode_{:06}.mcap", e.index),
        })
        .collect())
}

/// Converts every source into `dir/<name>` (atomically); with `reuse`, a converted file newer than
/// the dataset's `meta/info.json` is kept. Per source: the file, or why it cannot be converted.
pub fn convert_into(
    task: &Task,
    dir: &Path,
    sources: &[Source],
    reuse: bool,
) -> anyhow::Result<Vec<Result<PathBuf, String>>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    atomic::remove_stale_temporaries(dir);
    let Some(first) = sources.first() else {
        return Ok(Vec::new());
    };
    let ds = Dataset::open(&first.root).map_err(|e| UsageError(e.to_string()))?;
    let info = first.root.join("meta/info.json");
    Ok(sources
        .iter()
        .map(|s| {
            let target = dir.join(&s.name);
            let t = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
            if reuse && matches!((t(&target), t(&info)), (Some(a), Some(b)) if a > b) {
                return Ok(target);
            }
            convert_one(task, &ds, s.index, &target).map_err(|e| crate::task::error_chain(&e))
        })
        .collect())
}

/// Episode `index` of the open dataset `ds` as the MCAP episode `target` (atomically).
pub fn convert_one(
    task: &Task,
    ds: &Dataset,
    index: i64,
    target: &Path,
) -> anyhow::Result<PathBuf> {
    let options = task.lerobot_options();
    let Some(e) = ds.episodes.iter().find(|e| e.index == index) else {
        return Err(UsageError(format!(
            "{}: no episode {index} (the dataset has {} episodes, indices {}..={})",
            ds.root.display(),
            ds.episodes.len(),
            ds.episodes.first().map_or(0, |e| e.index),
            ds.episodes.last().map_or(0, |e| e.index)
        ))
        .into());
    };
    let (meta, config, keys) = lerobot::episode_layout(ds, e, &options)?;
    let mut steps = EpisodeSteps::open(ds, e, &keys, &options)?;
    let write_options = WriteOptions {
        depth: DepthEncoding::Metres32,
        static_transforms: true,
        ..WriteOptions::default()
    };
    let policy = Policy {
        overwrite: true,
        inputs: vec![ds.data_file(e)],
    };
    let mut writer = atomic::create_episode(target, &config, &meta, &write_options, &policy)?;
    for _ in 0..steps.len() {
        writer.write_step(&steps.next_step(&meta)?)?;
    }
    atomic::finish_episode(writer)?;
    Ok(target.to_path_buf())
}

/// Writes the dataset back as `DIR/lerobot/` (see the module doc): the finished episodes, originals
/// first. Returns the episodes that could not be written, with why.
pub fn export(
    task: &Task,
    out: &Path,
    sources: &[Source],
    manifest: &Manifest,
) -> anyhow::Result<Vec<(PathBuf, String)>> {
    let root = out.join(EXPORTED);
    let mut originals = Vec::new();
    let mut indices = Vec::new();
    let mut augmented = Vec::new();
    let mut marks = Vec::new();
    let mut provenance = Vec::new();
    for s in sources {
        let Some(entry) = manifest
            .episodes
            .iter()
            .find(|e| e.original == format!("original/{}", s.name))
        else {
            continue;
        };
        let prov = EpisodeProvenance::read(&out.join(&entry.provenance))?;
        let mut replaced = vec![false; prov.steps];
        for r in prov.replaced() {
            if let Some(m) = replaced.get_mut(r.step) {
                *m = true;
            }
        }
        provenance.push(serde_json::json!({
            "source_episode_index": s.index,
            "replaced_frames": prov.replaced().map(|r| r.step).collect::<Vec<_>>(),
            "augmented": entry.augmented,
            "provenance": entry.provenance,
            "contact_method": prov.contact_method,
        }));
        originals.push(out.join(&entry.original));
        indices.push(s.index);
        augmented.push(out.join(&entry.augmented));
        marks.push(replaced);
    }
    if originals.is_empty() {
        return Ok(Vec::new());
    }
    // an earlier run's dataset (ropa's: it holds ropa's provenance) is replaced
    if root.exists() {
        if !root.join(PROVENANCE).is_file() {
            anyhow::bail!(
                "{} exists and is not ropa's (no {PROVENANCE}): refusing to replace it",
                root.display()
            );
        }
        std::fs::remove_dir_all(&root).with_context(|| format!("replacing {}", root.display()))?;
    }
    let ds = Dataset::open(&sources[0].root).map_err(|e| UsageError(e.to_string()))?;
    let options = task.lerobot_options();
    let Some(first) = ds.episodes.first() else {
        return Ok(Vec::new());
    };
    let (_, _, keys) = lerobot::episode_layout(&ds, first, &options)?;
    let config = &task.file.episode;
    let mut copies = Vec::with_capacity(originals.len());
    for ((source, aug), replaced) in indices.into_iter().zip(&augmented).zip(marks) {
        let low = EpisodeReader::open_joints(aug, config)
            .with_context(|| format!("reading {}", aug.display()))?;
        let mut steps = Vec::new();
        for (t, st) in low.steps()?.enumerate() {
            steps.push(st.with_context(|| format!("reading step {t} of {}", aug.display()))?);
        }
        let reader = EpisodeReader::open(aug, config)
            .with_context(|| format!("reading {}", aug.display()))?;
        let mut it = reader.steps()?;
        let frames = move |t: usize| -> Result<Vec<crate::episode::CameraFrame>, String> {
            match it.next() {
                Some(Ok(s)) => Ok(s.cameras),
                Some(Err(e)) => Err(e.to_string()),
                None => Err(format!("no step {t}")),
            }
        };
        copies.push(Augmented {
            source,
            replaced,
            steps,
            frames: Box::new(frames),
        });
    }
    let tmp = atomic::temporary_folder(&root)?;
    let written = write_augmented(
        &ds,
        &tmp,
        &options,
        &keys,
        copies,
        &AppendOptions {
            codec: copies_codec(task, &ds, &keys)?,
            data_file_mb: task.file.output.data_file_mb(),
            video_file_mb: task.file.output.video_file_mb(),
        },
    );
    let report = match written {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e.into());
        }
    };
    let record = serde_json::json!({
        "source": sources[0].root,
        "original_episodes": format!("0..{}", ds.episodes.len()),
        "augmented_episodes": report.episodes,
        "copied_byte_for_byte": report.copied,
        "written": report.written,
        "originals": "every file copied byte for byte but the data parquet files (their rows value for value, plus ropa.replaced = 0) and meta/info.json, meta/stats.json",
        "per_frame": "ropa.replaced: 1 at a replaced state of an augmented episode",
        "augmented": provenance,
    });
    let prov = tmp.join(PROVENANCE);
    let done = std::fs::write(
        &prov,
        format!("{}\n", serde_json::to_string_pretty(&record)?).as_bytes(),
    )
    .with_context(|| format!("writing {}", prov.display()))
    .and_then(|_| {
        std::fs::rename(&tmp, &root)
            .with_context(|| format!("moving {} to {}", tmp.display(), root.display()))
    });
    if let Err(e) = done {
        let _ = std::fs::remove_dir_all(&tmp);
        return Err(e);
    }
    Ok(Vec::new())
}

/// The copies' colour videos: the task's `[output]` encoding when it names a codec or chroma, else
/// the input's own (`video.codec` / `video.pix_fmt` of the task cameras' video features, where ropa
/// writes that encoding), so that no feature mixes codecs across its files; else LeRobot's.
fn copies_codec(
    task: &Task,
    ds: &Dataset,
    keys: &[String],
) -> anyhow::Result<crate::dataset::lerobot_writer::VideoCodec> {
    let out = &task.file.output;
    if out.video_codec.is_some() || out.video_pix_fmt.is_some() {
        return out.video_codec();
    }
    let own = keys
        .iter()
        .filter_map(|k| ds.info.features.get(k.as_str())?.info.as_ref())
        .find_map(|i| {
            crate::dataset::lerobot_writer::VideoCodec::from_config(
                i.get("video.codec")?.as_str(),
                i.get("video.pix_fmt").and_then(|p| p.as_str()),
                out.video_crf,
            )
            .ok()
        });
    match own {
        Some(c) => Ok(c),
        None => out.video_codec(),
    }
}

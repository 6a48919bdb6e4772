//! `[output] format` other than the input's: after the run, its MCAP outputs (each finished episode,
//! then its augmented copy) written as a dataset of that format beside them:
//! - `lerobot`: `DIR/lerobot/`, a LeRobot v3.0 dataset ([`crate::pipeline::to_lerobot`]): the
//!   episodes, then their copies as new episodes, the per-frame column `ropa.replaced`, and
//!   `meta/ropa_provenance.json`;
//! - `aloha-hdf5`: `DIR/aloha/episode_<i>.hdf5` for the episodes and `episode_<n + i>.hdf5` for their
//!   copies ([`crate::pipeline::to_aloha`]), with `DIR/aloha/ropa_provenance.json`;
//! - `rlbench`: `DIR/rlbench/episodes/episode<i>` likewise ([`crate::pipeline::to_rlbench`]), with
//!   `DIR/rlbench/ropa_provenance.json`.
//!
//! These are conversions, not the input's files: values as the target format holds them (float32 in
//! LeRobot), frames encoded by its writer. A folder there that ropa did not write (no provenance
//! file) is never replaced.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::output::Manifest;
use super::records::EpisodeProvenance;
use crate::task::{DatasetFormat, Task};

/// The folder under DIR and its provenance file, per target format.
fn layout(format: DatasetFormat) -> Option<(&'static str, &'static str)> {
    match format {
        DatasetFormat::Lerobot => Some((super::lerobot::EXPORTED, super::lerobot::PROVENANCE)),
        DatasetFormat::AlohaHdf5 => Some((super::aloha::EXPORTED, "ropa_provenance.json")),
        DatasetFormat::Rlbench => Some((super::rlbench::EXPORTED, "ropa_provenance.json")),
        DatasetFormat::Mcap => None,
    }
}

/// Writes the finished episodes as `format` (see the module doc); returns the folder.
pub fn export(
    task: &Task,
    out: &Path,
    format: DatasetFormat,
    manifest: &Manifest,
) -> anyhow::Result<Option<PathBuf>> {
    let Some((folder, provenance_file)) = layout(format) else {
        return Ok(None);
    };
    let root = out.join(folder);
    if root.exists() {
        if !root.join(provenance_file).is_file() {
            anyhow::bail!(
                "{} exists and is not ropa's (no {provenance_file}): refusing to replace it",
                root.display()
            );
        }
        std::fs::remove_dir_all(&root).with_context(|| format!("replacing {}", root.display()))?;
    }
    let mut originals = Vec::new();
    let mut copies = Vec::new();
    let mut marks = Vec::new();
    let mut records = Vec::new();
    for e in &manifest.episodes {
        let prov = EpisodeProvenance::read(&out.join(&e.provenance))?;
        let mut replaced = vec![false; prov.steps];
        for r in prov.replaced() {
            if let Some(m) = replaced.get_mut(r.step) {
                *m = true;
            }
        }
        records.push(serde_json::json!({
            "source": e.source,
            "original": e.original,
            "augmented": e.augmented,
            "provenance": e.provenance,
            "replaced_frames": prov.replaced().map(|r| r.step).collect::<Vec<_>>(),
            "contact_method": prov.contact_method,
        }));
        originals.push(out.join(&e.original));
        copies.push(out.join(&e.augmented));
        marks.push(replaced);
    }
    if originals.is_empty() {
        return Ok(None);
    }
    let n = originals.len();
    match format {
        DatasetFormat::Lerobot => {
            let inputs: Vec<PathBuf> = originals.iter().chain(&copies).cloned().collect();
            let flags: Vec<Vec<bool>> = marks
                .iter()
                .map(|m| vec![false; m.len()])
                .chain(marks.iter().cloned())
                .collect();
            crate::pipeline::to_lerobot::mcaps_to_lerobot(
                task,
                &inputs,
                &root,
                true,
                Some(&flags),
            )?;
        }
        DatasetFormat::AlohaHdf5 => {
            std::fs::create_dir_all(&root)
                .with_context(|| format!("creating {}", root.display()))?;
            for (i, f) in originals.iter().chain(&copies).enumerate() {
                let target = root.join(format!("episode_{i}.hdf5"));
                crate::pipeline::to_aloha::mcap_to_aloha(task, f, &target, false, None)?;
            }
        }
        DatasetFormat::Rlbench => {
            std::fs::create_dir_all(root.join("episodes"))
                .with_context(|| format!("creating {}", root.display()))?;
            for (i, f) in originals.iter().chain(&copies).enumerate() {
                let target = root.join(format!("episodes/episode{i}"));
                crate::pipeline::to_rlbench::mcap_to_rlbench(task, f, &target, false)?;
            }
        }
        DatasetFormat::Mcap => {}
    }
    let record = serde_json::json!({
        "written_as": format.name(),
        "from": "the run's MCAP outputs (DIR/original, DIR/augmented), converted: not the input's files",
        "original_episodes": format!("0..{n}"),
        "augmented_episodes": format!("{n}..{}", 2 * n),
        "episodes": records,
    });
    crate::task::atomic::write(
        &root.join(provenance_file),
        format!("{}\n", serde_json::to_string_pretty(&record)?).as_bytes(),
    )?;
    Ok(Some(root))
}

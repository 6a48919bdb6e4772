//! `[dataset] format = "aloha-hdf5"`: ACT / ALOHA HDF5 episodes in, HDF5 episodes out.
//!
//! Before the stages run, each episode file is converted into ropa's episode model
//! (`DIR/converted/<stem>.mcap`, [`crate::dataset::aloha::episode_layout`] with the task's `[episode]`
//! table and `[dataset.cameras.*]` calibration), and those files are the run's inputs: contact,
//! perturbation, rendering, synthesis and the MCAP outputs are exactly those of an MCAP dataset.
//! After the run every finished episode is written back beside its copy:
//!
//! ```text
//! DIR/aloha/<name>.hdf5                the input file, byte for byte
//! DIR/aloha/episode_<N + M>.hdf5       its augmented copy (M = the dataset's largest N + 1; a file
//!                                      not named by a number: <stem>_augmented.hdf5)
//! ```
//!
//! The augmented file is the input file with, at each replaced step, its rows overwritten in place
//! (in the file's own dtypes): `qpos`, `action` and, where recorded, `qvel` and `effort` (each arm's
//! block: its joints from the augmented state, the gripper's value from the augmented episode, the
//! gripper's velocity and effort as recorded), and each task camera's frame (raw, or a JPEG row
//! re-encoded at ALOHA's quality 50 and its `/compress_len`) and depth. It also holds
//! `/ropa/replaced` (uint8 per step: 1 where the step was replaced) and the root attribute
//! `ropa_provenance` (JSON: the source, the replaced steps, what was written, what stays as recorded).
//! Nothing else of the file changes; the cameras the task does not use keep their recorded frames (a
//! wrist camera the task lists, with `mount = "left"` / `"right"` in its calibration, is synthesised
//! like any other).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use super::output::Manifest;
use super::records::EpisodeProvenance;
use crate::dataset::aloha::{self, Episode, StepUpdate};
use crate::episode::{DepthEncoding, EpisodeReader, WriteOptions};
use crate::task::atomic::{self, AtomicFile, Policy};
use crate::task::{Task, UsageError};

/// The folder under DIR of the episode files written back.
pub const EXPORTED: &str = "aloha";

/// One input episode file.
#[derive(Debug, Clone)]
pub struct Source {
    pub file: PathBuf,
    /// Its converted file's name (`<stem>.mcap`).
    pub name: String,
    /// `N` of `episode_<N>.hdf5`.
    pub number: Option<u64>,
}

/// The episode files of the task's dataset; none may lie inside `out`.
pub fn sources(task: &Task, out: &Path) -> anyhow::Result<Vec<Source>> {
    let out_canon = out.canonicalize().unwrap_or_else(|_| out.to_path_buf());
    let mut list = Vec::new();
    let mut names: BTreeMap<String, PathBuf> = BTreeMap::new();
    for file in task.hdf5_files()? {
        let file = file.canonicalize().unwrap_or(file);
        if file.starts_with(&out_canon) {
            return Err(UsageError(format!(
                "input episode {} lies inside --out {}: refusing to overwrite inputs",
                file.display(),
                out.display()
            ))
            .into());
        }
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let name = format!("{stem}.mcap");
        if let Some(other) = names.insert(name.clone(), file.clone()) {
            return Err(UsageError(format!(
                "episode files {} and {} would both be {name}",
                other.display(),
                file.display()
            ))
            .into());
        }
        list.push(Source {
            number: aloha::episode_number(&file),
            file,
            name,
        });
    }
    Ok(list)
}

/// Converts every source into `dir/<stem>.mcap` (atomically); with `reuse`, a converted file newer
/// than its episode file is kept. Per source: the file, or why it cannot be converted.
pub fn convert_into(
    task: &Task,
    dir: &Path,
    sources: &[Source],
    reuse: bool,
) -> anyhow::Result<Vec<Result<PathBuf, String>>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    atomic::remove_stale_temporaries(dir);
    Ok(sources
        .iter()
        .map(|s| {
            let target = dir.join(&s.name);
            if reuse && newer(&target, &s.file) {
                return Ok(target);
            }
            convert_one(task, &target, &s.file).map_err(|e| crate::task::error_chain(&e))
        })
        .collect())
}

fn newer(a: &Path, b: &Path) -> bool {
    let t = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    matches!((t(a), t(b)), (Some(x), Some(y)) if x > y)
}

/// One HDF5 episode as an MCAP episode at `target` (atomically).
pub fn convert_one(task: &Task, target: &Path, file: &Path) -> anyhow::Result<PathBuf> {
    let options = task.aloha_options();
    let ep = Episode::open(file)?;
    let (meta, config, chosen) = aloha::episode_layout(&ep, &options)?;
    let write_options = WriteOptions {
        depth: DepthEncoding::Metres32,
        static_transforms: true,
        ..WriteOptions::default()
    };
    let policy = Policy {
        overwrite: true,
        inputs: vec![file.to_path_buf()],
    };
    let mut writer = atomic::create_episode(target, &config, &meta, &write_options, &policy)?;
    for t in 0..ep.steps {
        writer.write_step(&aloha::episode_step(&ep, &meta, &chosen, t, &options)?)?;
    }
    atomic::finish_episode(writer)?;
    Ok(target.to_path_buf())
}

/// What the `ropa_provenance` attribute of an augmented file says.
#[derive(Debug, Serialize)]
struct FileProvenance {
    source: PathBuf,
    /// The augmented MCAP and the full per-state provenance, relative to DIR.
    augmented: String,
    provenance: String,
    replaced_steps: Vec<usize>,
    written: Vec<String>,
    as_recorded: Vec<String>,
    /// How contact was detected on each arm.
    contact_method: BTreeMap<String, String>,
}

/// An arm's new values for a row: its joints and, where it changes, its gripper value.
type ArmValues<'a> = dyn Fn(&crate::episode::ArmState) -> Option<(Vec<f64>, Option<f64>)> + 'a;

/// The name of the augmented copy of `s`.
fn augmented_name(s: &Source, offset: u64) -> String {
    match s.number {
        Some(n) => format!("episode_{}.hdf5", n + offset),
        None => format!(
            "{}_augmented.hdf5",
            s.file
                .file_stem()
                .map(|x| x.to_string_lossy().into_owned())
                .unwrap_or_default()
        ),
    }
}

/// Writes every finished episode back (see the module doc). Returns the episodes that could not be
/// written back, with why.
pub fn export(
    task: &Task,
    out: &Path,
    sources: &[Source],
    manifest: &Manifest,
) -> anyhow::Result<Vec<(PathBuf, String)>> {
    let root = out.join(EXPORTED);
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    atomic::remove_stale_temporaries(&root);
    let offset = sources.iter().filter_map(|s| s.number).max().unwrap_or(0) + 1;
    let originals: Vec<String> = sources
        .iter()
        .filter_map(|s| s.file.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    let mut failed = Vec::new();
    for s in sources {
        let Some(entry) = manifest
            .episodes
            .iter()
            .find(|e| e.original == format!("original/{}", s.name))
        else {
            continue;
        };
        let name = augmented_name(s, offset);
        if originals.contains(&name) {
            failed.push((
                s.file.clone(),
                format!("its augmented copy would be named {name}, the name of an input episode"),
            ));
            continue;
        }
        let file_name = s.file.file_name().map(PathBuf::from).unwrap_or_default();
        let target = root.join(&name);
        let written = atomic::copy(&s.file, &root.join(&file_name))
            .map_err(anyhow::Error::from)
            .and_then(|_| write_augmented(task, out, s, entry, &target))
            .with_context(|| format!("writing {} back as {}", s.name, target.display()));
        if let Err(e) = written {
            failed.push((s.file.clone(), crate::task::error_chain(&e)));
        }
    }
    Ok(failed)
}

fn write_augmented(
    task: &Task,
    out: &Path,
    s: &Source,
    entry: &super::ManifestEpisode,
    target: &Path,
) -> anyhow::Result<()> {
    let options = task.aloha_options();
    let provenance = EpisodeProvenance::read(&out.join(&entry.provenance))?;
    let replaced: BTreeMap<usize, &super::StateRecord> =
        provenance.replaced().map(|r| (r.step, r)).collect();
    let ep = Episode::open(&s.file)?;
    let augmented = out.join(&entry.augmented);
    let reader = EpisodeReader::open(&augmented, &task.file.episode)
        .with_context(|| format!("reading {}", augmented.display()))?;
    let meta = reader.meta().clone();
    let chosen: Vec<usize> = meta
        .cameras
        .iter()
        .map(|c| {
            ep.cameras
                .iter()
                .position(|k| k.name == c.name)
                .with_context(|| format!("{}: no camera {}", s.file.display(), c.name))
        })
        .collect::<anyhow::Result<_>>()?;
    let per_arm = ep.qpos.ncols() / 2;
    let n = per_arm - 1;
    let mut steps = Vec::new();
    for (t, step) in reader.steps()?.enumerate() {
        let step = step?;
        if replaced.contains_key(&t) {
            if t >= ep.steps {
                anyhow::bail!(
                    "{}: step {t} replaced, the episode has {} steps",
                    augmented.display(),
                    ep.steps
                );
            }
            steps.push((t, step));
        }
    }
    let row_of = |recorded: ndarray::ArrayView1<'_, f64>,
                  f: &ArmValues<'_>,
                  step: &crate::episode::Step|
     -> Option<Vec<f64>> {
        let mut row = recorded.to_vec();
        for (left, arm) in [(true, &step.left), (false, &step.right)] {
            let (joints, gripper) = f(arm)?;
            if joints.len() != n {
                return None;
            }
            let b = options.arm_order.block(left) * per_arm;
            row[b..b + n].copy_from_slice(&joints);
            if let Some(g) = gripper {
                row[b + n] = g;
            }
        }
        Some(row)
    };
    let mut updates = Vec::with_capacity(steps.len());
    for (t, step) in &steps {
        let t = *t;
        let bad = |what: &str| anyhow::anyhow!("{}: step {t}: {what}", augmented.display());
        let qpos = row_of(
            ep.qpos.row(t),
            &|a| Some((a.positions.clone(), Some(a.gripper_position))),
            step,
        )
        .ok_or_else(|| bad("joint positions"))?;
        let action = row_of(
            ep.action.row(t),
            &|a| Some((a.action.joint_positions.clone(), Some(a.action.gripper))),
            step,
        )
        .ok_or_else(|| bad("action"))?;
        let qvel = ep.qvel.as_ref().and_then(|m| {
            row_of(
                m.row(t),
                &|a| (!a.velocities.is_empty()).then(|| (a.velocities.clone(), None)),
                step,
            )
        });
        let effort = ep.effort.as_ref().and_then(|m| {
            row_of(
                m.row(t),
                &|a| (!a.efforts.is_empty()).then(|| (a.efforts.clone(), None)),
                step,
            )
        });
        updates.push(StepUpdate {
            t,
            qpos,
            qvel,
            effort,
            action,
            frames: chosen.iter().copied().zip(&step.cameras).collect(),
        });
    }
    let names: Vec<String> = meta.cameras.iter().map(|c| c.name.clone()).collect();
    let others: Vec<String> = ep
        .cameras
        .iter()
        .map(|c| c.name.clone())
        .filter(|c| !names.contains(c))
        .collect();
    let mut as_recorded = vec![
        "the grippers' qvel and effort values".to_string(),
        "every step not replaced".into(),
        "attributes and datasets ropa does not read".into(),
    ];
    if !others.is_empty() {
        as_recorded.push(format!(
            "the frames of the cameras the task does not use: {}",
            others.join(", ")
        ));
    }
    let contact_method = provenance.contact_method.clone();
    let prov = FileProvenance {
        source: s.file.clone(),
        augmented: entry.augmented.clone(),
        provenance: entry.provenance.clone(),
        replaced_steps: replaced.keys().copied().collect(),
        written: vec![
            "/observations/qpos, /action: each arm's joints and gripper from the augmented state and action label".into(),
            "/observations/qvel, /observations/effort (where recorded): each arm's joints from the augmented state".into(),
            format!("{} frames (and depth where recorded): synthesised", names.join(", ")),
            "/ropa/replaced: 1 at the replaced steps".into(),
        ],
        as_recorded,
        contact_method,
    };
    let json = |notes: &[String]| {
        let mut p = serde_json::to_value(&prov).unwrap_or_default();
        p["notes"] = serde_json::json!(notes);
        p.to_string()
    };
    // a byte copy of the input, written in place, then moved over the target
    let mut f = AtomicFile::create(target, &Policy::overwrite())?;
    let mut src =
        std::fs::File::open(&s.file).with_context(|| format!("opening {}", s.file.display()))?;
    std::io::copy(&mut src, &mut f).with_context(|| {
        format!(
            "copying {} to {}",
            s.file.display(),
            f.temporary().display()
        )
    })?;
    std::io::Write::flush(&mut f)?;
    let tmp = f.temporary().to_path_buf();
    aloha::update(
        &ep,
        &tmp,
        &updates,
        &options,
        aloha::ALOHA_JPEG_QUALITY,
        &json,
    )?;
    f.commit()?;
    Ok(())
}

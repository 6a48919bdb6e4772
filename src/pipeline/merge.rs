//! `ropa merge --out DIR SHARD_DIR…`: join the outputs of `ropa augment --shard I/N` runs into exactly
//! what one run over the whole dataset writes (the same files byte for byte, manifest and report
//! included).
//!
//! Refused, naming the shard at fault: a directory without a shard manifest; shards of another config,
//! ropa version or format; a dataset listing that differs; a missing or duplicated shard index; a
//! partial shard (an episode it owns not finished, or failed); an episode it does not own; a file whose
//! bytes no longer match the shard's manifest.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::augment::output::{self, sha256_file, Manifest};
use crate::task::{atomic, UsageError};

/// What a merge did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MergeReport {
    /// Shards joined.
    pub shards: usize,
    /// Episodes in the merged output.
    pub episodes: usize,
    /// Files copied.
    pub files: usize,
}

fn refuse(dir: &Path, why: String) -> anyhow::Error {
    UsageError(format!("shard {}: {why}", dir.display())).into()
}

/// Check the shards against each other; returns them in shard order.
fn checked(shards: &[PathBuf]) -> anyhow::Result<Vec<(PathBuf, Manifest)>> {
    if shards.is_empty() {
        return Err(UsageError("ropa merge: no shard directories given".into()).into());
    }
    let mut by_index: BTreeMap<usize, (PathBuf, Manifest)> = BTreeMap::new();
    let mut first: Option<(PathBuf, Manifest)> = None;
    for dir in shards {
        if !dir.join("manifest.json").is_file() {
            return Err(refuse(
                dir,
                "no manifest.json (not an output of ropa augment --shard)".into(),
            ));
        }
        let m = Manifest::read(dir)?;
        let Some(rec) = m.shard.clone() else {
            return Err(refuse(
                dir,
                "not a shard (its manifest names no --shard)".into(),
            ));
        };
        if let Some((fdir, f)) = &first {
            let frec = f.shard.clone().unwrap_or_else(|| rec.clone());
            let same = f.config_sha256 == m.config_sha256
                && f.ropa_version == m.ropa_version
                && f.format_version == m.format_version;
            if !same {
                return Err(refuse(
                    dir,
                    format!(
                        "from another run: config {} / ropa {} / format {}, while {} has config {} / ropa {} / format {}",
                        m.config.display(),
                        m.ropa_version,
                        m.format_version,
                        fdir.display(),
                        f.config.display(),
                        f.ropa_version,
                        f.format_version
                    ),
                ));
            }
            if frec.shard.count != rec.shard.count || frec.dataset != rec.dataset {
                return Err(refuse(
                    dir,
                    format!(
                        "is shard {}/{} of a dataset of {} episodes, {} is {}/{} of {}",
                        rec.shard.index,
                        rec.shard.count,
                        rec.dataset.len(),
                        fdir.display(),
                        frec.shard.index,
                        frec.shard.count,
                        frec.dataset.len()
                    ),
                ));
            }
        } else {
            first = Some((dir.clone(), m.clone()));
        }
        if let Some((other, _)) = by_index.get(&rec.shard.index) {
            return Err(refuse(
                dir,
                format!(
                    "is shard {} again (also {})",
                    rec.shard.index,
                    other.display()
                ),
            ));
        }
        by_index.insert(rec.shard.index, (dir.clone(), m));
    }
    let count = by_index
        .values()
        .next()
        .and_then(|(_, m)| m.shard.as_ref())
        .map(|r| r.shard.count)
        .unwrap_or(0);
    if let Some(missing) = (0..count).find(|i| !by_index.contains_key(i)) {
        return Err(UsageError(format!(
            "ropa merge: shard {missing}/{count} is missing (given: {})",
            by_index
                .keys()
                .map(|i| i.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ))
        .into());
    }
    Ok(by_index.into_values().collect())
}

/// Is a shard complete: every episode it owns finished (and nothing else), no failure, every file
/// still what its manifest says?
fn complete(dir: &Path, m: &Manifest) -> anyhow::Result<()> {
    let Some(rec) = &m.shard else {
        return Err(refuse(dir, "not a shard".into()));
    };
    if let Some((path, error)) = m.failed.first() {
        return Err(refuse(
            dir,
            format!(
                "is partial: {} failed ({error}); run it again with --resume",
                path.display()
            ),
        ));
    }
    let done: Vec<String> = m
        .episodes
        .iter()
        .map(|e| {
            e.source
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    let owned: Vec<&String> = rec.dataset.iter().filter(|n| rec.shard.owns(n)).collect();
    if let Some(n) = owned.iter().find(|n| !done.contains(n)) {
        return Err(refuse(
            dir,
            format!("is partial: episode {n} is not finished; run it again with --resume"),
        ));
    }
    if let Some(n) = done.iter().find(|n| !rec.shard.owns(n)) {
        return Err(refuse(
            dir,
            format!("holds episode {n}, which belongs to another shard"),
        ));
    }
    for f in &m.files {
        let (bytes, sha) = sha256_file(&dir.join(&f.path))?;
        if bytes != f.bytes || sha != f.sha256 {
            return Err(refuse(
                dir,
                format!(
                    "{} does not match its manifest (changed since it was written)",
                    f.path
                ),
            ));
        }
    }
    Ok(())
}

fn copy_tree(from: &Path, to: &Path, copied: &mut usize) -> anyhow::Result<()> {
    for e in std::fs::read_dir(from)
        .with_context(|| format!("reading {}", from.display()))?
        .flatten()
    {
        let name = e.file_name().to_string_lossy().into_owned();
        if atomic::is_ropa_temporary(&name) {
            continue;
        }
        let (src, dst) = (e.path(), to.join(&name));
        if src.is_dir() {
            std::fs::create_dir_all(&dst).with_context(|| format!("creating {}", dst.display()))?;
            copy_tree(&src, &dst, copied)?;
        } else {
            atomic::copy(&src, &dst)?;
            *copied += 1;
        }
    }
    Ok(())
}

/// `timing.json` of a merge: each shard's own `timing.json` (the one file that differs from a single
/// run, as it records wall times), in shard order.
fn write_timing(out: &Path, shards: &[(PathBuf, Manifest)]) -> anyhow::Result<()> {
    let mut list = Vec::new();
    for (dir, m) in shards {
        let path = dir.join("timing.json");
        let timing: serde_json::Value = match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text).unwrap_or(serde_json::Value::Null),
            Err(_) => serde_json::Value::Null,
        };
        let index = m.shard.as_ref().map(|r| r.shard.index).unwrap_or_default();
        list.push(serde_json::json!({ "shard": index, "dir": dir, "timing": timing }));
    }
    // CPU synthesis is bit-reproducible at one torch thread count only: say so when shards differ
    let threads: Vec<(usize, u64)> = list
        .iter()
        .filter_map(|v| {
            Some((
                v["shard"].as_u64()? as usize,
                v["timing"]["torch_threads"].as_u64()?,
            ))
        })
        .collect();
    if threads.windows(2).any(|w| w[0].1 != w[1].1) {
        eprintln!(
            "note: the shards synthesised with different torch CPU thread counts ({}): the merged output is complete, but on a CPU it matches a single run byte for byte only at one thread count",
            threads
                .iter()
                .map(|(i, t)| format!("shard {i}: {t}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let text = serde_json::to_string_pretty(&serde_json::json!({ "merged_shards": list }))?;
    atomic::write(&out.join("timing.json"), format!("{text}\n").as_bytes())?;
    Ok(())
}

/// Merge `shards` into `out` (see the module doc).
pub fn merge(out: &Path, shards: &[PathBuf]) -> anyhow::Result<MergeReport> {
    let shards = checked(shards)?;
    for (dir, m) in &shards {
        complete(dir, m)?;
    }
    output::check_out(out)?;
    if out.join("manifest.json").is_file() {
        return Err(UsageError(format!(
            "--out {} already holds a ropa augment output: merge into a new directory",
            out.display()
        ))
        .into());
    }
    let _lock = output::Lock::take(out)?;
    let mut merged: Option<Manifest> = None;
    let mut copied = 0;
    for (dir, m) in &shards {
        for sub in ["original", "augmented", "provenance"] {
            let d = out.join(sub);
            std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        }
        for f in &m.files {
            atomic::copy(&dir.join(&f.path), &out.join(&f.path))?;
            copied += 1;
        }
        for e in &m.episodes {
            let report = super::report::episode_dir(dir, &e.source);
            if report.is_dir() {
                let to = super::report::episode_dir(out, &e.source);
                std::fs::create_dir_all(&to)
                    .with_context(|| format!("creating {}", to.display()))?;
                copy_tree(&report, &to, &mut copied)?;
            }
        }
        let acc = merged.get_or_insert_with(|| Manifest {
            episodes: Vec::new(),
            files: Vec::new(),
            failed: Vec::new(),
            shard: None,
            ..m.clone()
        });
        acc.episodes.extend(m.episodes.iter().cloned());
        acc.files.extend(m.files.iter().cloned());
    }
    let mut manifest = merged.ok_or_else(|| anyhow::anyhow!("ropa merge: no shard"))?;
    manifest.episodes.sort_by_key(|e| e.index);
    manifest.files.sort_by(|a, b| a.path.cmp(&b.path));
    manifest.save(out)?;
    super::report::write_report(out, &manifest)?;
    write_timing(out, &shards)?;
    Ok(MergeReport {
        shards: shards.len(),
        episodes: manifest.episodes.len(),
        files: copied,
    })
}

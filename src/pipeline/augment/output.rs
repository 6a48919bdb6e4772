//! The output directory of `ropa augment`: `manifest.json` (every output file with its size and
//! SHA-256, the finished and the failed episodes), the run's lock, opening a new or resumed output,
//! and the file entries of a finished episode.
//!
//! Safety rules: ropa writes only into an empty directory or one that already holds its own output
//! (a manifest); it removes only temporary files carrying its marker, and only there; one run at a
//! time holds `DIR/.ropa-lock`. A resumed run matches finished episodes by their source file's name
//! and content hash, re-checks every finished file against its recorded hash (an episode whose files
//! changed is redone), rebuilds a damaged manifest from the provenance files, and refuses a dataset
//! whose finished episodes changed or disappeared.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::records::AUGMENT_FORMAT_VERSION;
use super::AugmentOptions;
use crate::task::{atomic, Task, UsageError};

/// The subdirectories ropa writes under `--out`.
pub const SUBDIRS: [&str; 4] = ["original", "augmented", "provenance", "report"];
/// The lock file of a run.
pub const LOCK: &str = ".ropa-lock";

/// One finished episode in the manifest.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestEpisode {
    /// Index in the dataset (sorted file names).
    pub index: usize,
    /// Input file.
    pub source: PathBuf,
    /// SHA-256 of the input file (what a resumed run matches it by, with its name).
    #[serde(default)]
    pub source_sha256: String,
    /// Outputs, relative to DIR.
    pub original: String,
    /// See `original`.
    pub augmented: String,
    /// See `original`.
    pub provenance: String,
    /// Steps.
    pub steps: usize,
    /// Replaced states.
    pub replaced: usize,
    /// Kept k-th states.
    pub kept: usize,
}

impl ManifestEpisode {
    /// The episode's output files, relative to DIR (the truth sidecar only if it exists).
    pub(super) fn files(&self, out: &Path) -> Vec<String> {
        let mut v = vec![
            self.original.clone(),
            self.augmented.clone(),
            self.provenance.clone(),
        ];
        let truth = truth_sidecar(&self.original);
        if out.join(&truth).is_file() {
            v.push(truth);
        }
        v
    }

    /// Are all its files there?
    pub(super) fn complete(&self, out: &Path) -> bool {
        [&self.original, &self.augmented, &self.provenance]
            .iter()
            .all(|p| out.join(p).is_file())
    }
}

/// A file in the manifest.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestFile {
    /// Relative to DIR.
    pub path: String,
    /// Bytes.
    pub bytes: u64,
    /// Hex SHA-256.
    pub sha256: String,
}

/// `DIR/manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct Manifest {
    /// [`AUGMENT_FORMAT_VERSION`].
    pub format_version: u32,
    /// ropa version.
    pub ropa_version: String,
    /// The task config (path) and the SHA-256 of its text.
    pub config: PathBuf,
    /// See `config`.
    pub config_sha256: String,
    /// Finished episodes, by index.
    pub episodes: Vec<ManifestEpisode>,
    /// Episodes that failed: path and error.
    pub failed: Vec<(PathBuf, String)>,
    /// Every output file but `manifest.json` and `timing.json`.
    pub files: Vec<ManifestFile>,
    /// A shard's output: which shard, and the file names of every episode of the dataset (a single
    /// run's manifest and a merged one have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
}

/// The shard a manifest belongs to (see [`Manifest::shard`]).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ShardRecord {
    pub shard: Shard,
    /// The dataset's episode file names, sorted.
    pub dataset: Vec<String>,
}

impl Manifest {
    /// Read `DIR/manifest.json`; errors name the file.
    pub fn read(out: &Path) -> anyhow::Result<Manifest> {
        let path = out.join("manifest.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// Write `DIR/manifest.json` atomically.
    pub fn save(&self, out: &Path) -> anyhow::Result<()> {
        atomic::write(
            &out.join("manifest.json"),
            format!("{}\n", serde_json::to_string_pretty(self)?).as_bytes(),
        )?;
        Ok(())
    }

    /// Is episode `index` finished (listed, with all its files present)?
    pub fn done(&self, out: &Path, index: usize) -> bool {
        self.episodes
            .iter()
            .any(|e| e.index == index && e.complete(out))
    }

    pub(super) fn prune_files(&mut self) {
        let keep: Vec<String> = self
            .episodes
            .iter()
            .flat_map(|e| {
                [
                    e.original.clone(),
                    e.augmented.clone(),
                    e.provenance.clone(),
                    truth_sidecar(&e.original),
                ]
            })
            .collect();
        self.files.retain(|f| keep.contains(&f.path));
    }

    /// List a finished episode (replacing an earlier entry of the same index) with its files,
    /// each hashed once.
    pub fn add_episode(&mut self, out: &Path, entry: ManifestEpisode) -> anyhow::Result<()> {
        for path in entry.files(out) {
            let (bytes, sha256) = sha256_file(&out.join(&path))?;
            self.files.retain(|f| f.path != path);
            self.files.push(ManifestFile {
                path,
                bytes,
                sha256,
            });
        }
        self.files.sort_by(|a, b| a.path.cmp(&b.path));
        self.episodes.retain(|e| e.index != entry.index);
        self.episodes.push(entry);
        self.episodes.sort_by_key(|e| e.index);
        Ok(())
    }

    /// Sort the episodes and drop file entries of unlisted ones (before the final save).
    pub fn finalise(&mut self) {
        self.episodes.sort_by_key(|e| e.index);
        self.prune_files();
    }
}

/// The truth sidecar's path beside an episode path (`x.mcap` → `x.truth.json`).
pub fn truth_sidecar(episode: &str) -> String {
    Path::new(episode)
        .with_extension("truth.json")
        .to_string_lossy()
        .into_owned()
}

/// Size and hex SHA-256 of a file.
pub fn sha256_file(path: &Path) -> anyhow::Result<(u64, String)> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f
            .read(&mut buf)
            .with_context(|| format!("reading {}", path.display()))?;
        if k == 0 {
            break;
        }
        n += k as u64;
        h.update(&buf[..k]);
    }
    Ok((n, format!("{:x}", h.finalize())))
}

/// `p` relative to `out`, as a string.
pub fn relative(out: &Path, p: &Path) -> String {
    p.strip_prefix(out)
        .unwrap_or(p)
        .to_string_lossy()
        .into_owned()
}

/// Does `dir` hold nothing but ropa's own entries (its subdirectories, lock, temporaries)? Without a
/// manifest, `converted/` counts as ropa's only while it holds nothing but `.mcap` files, their
/// truth sidecars and ropa's
/// temporaries (an interrupted conversion), and `rlbench/` never does (it is written after the
/// manifest): a folder of the user's by those names is not written into.
fn only_ours(dir: &Path) -> anyhow::Result<bool> {
    if !dir.exists() {
        return Ok(true);
    }
    let converted_only = |d: &Path| {
        std::fs::read_dir(d).is_ok_and(|it| {
            it.flatten().all(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                e.file_type().is_ok_and(|t| t.is_file())
                    && (n.ends_with(".mcap")
                        || n.ends_with(".truth.json")
                        || atomic::is_ropa_temporary(&n))
            })
        })
    };
    Ok(!std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .flatten()
        .any(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let ours = SUBDIRS.contains(&n.as_str())
                || (n == super::rlbench::CONVERTED && converted_only(&e.path()))
                || n == LOCK
                || atomic::is_ropa_temporary(&n);
            !ours
        }))
}

/// Who holds a lock: `pid`, then `host` and the Slurm job (`SLURM_JOB_ID`) when known, one per line.
#[derive(Debug, Clone, PartialEq, Eq)]
struct LockOwner {
    pid: Option<u32>,
    host: Option<String>,
    job: Option<String>,
}

impl LockOwner {
    fn me() -> LockOwner {
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty());
        LockOwner {
            pid: Some(std::process::id()),
            host,
            job: std::env::var("SLURM_JOB_ID").ok().filter(|j| !j.is_empty()),
        }
    }

    fn text(&self) -> String {
        let opt = |v: &Option<String>| v.clone().unwrap_or_default();
        format!(
            "{}\n{}\n{}\n",
            self.pid.map(|p| p.to_string()).unwrap_or_default(),
            opt(&self.host),
            opt(&self.job)
        )
    }

    fn parse(text: &str) -> LockOwner {
        let mut lines = text.lines().map(str::trim);
        let mut field = || lines.next().filter(|l| !l.is_empty()).map(str::to_string);
        let pid = field().and_then(|p| p.parse().ok());
        LockOwner {
            pid,
            host: field(),
            job: field(),
        }
    }

    fn describe(&self) -> String {
        let mut s = format!(
            "pid {}",
            self.pid
                .map(|p| p.to_string())
                .unwrap_or_else(|| "unknown".into())
        );
        if let Some(h) = &self.host {
            s.push_str(&format!(" on {h}"));
        }
        if let Some(j) = &self.job {
            s.push_str(&format!(", Slurm job {j}"));
        }
        s
    }

    /// `Some(description)` when the holder may still be running. A holder on this host is alive
    /// while its pid is; one on another host that was an earlier run of this same Slurm job (a
    /// requeued task: Slurm runs one instance of a job at a time) is not; any other holder on
    /// another host cannot be checked and counts as alive.
    fn alive(&self, me: &LockOwner) -> Option<String> {
        let here = self.host.is_none() || self.host == me.host;
        if here {
            let pid = self.pid?;
            return Path::new(&format!("/proc/{pid}"))
                .exists()
                .then(|| self.describe());
        }
        if self.job.is_some() && self.job == me.job {
            return None;
        }
        Some(format!(
            "{}; on another host, so ropa cannot tell whether it still runs: remove the lock file if it does not",
            self.describe()
        ))
    }
}

/// The exclusive lock of one run on an output directory (`DIR/.ropa-lock`, holding the pid); released
/// on drop. Directories the run created and left empty are removed then too (only empty ones).
#[derive(Debug)]
pub struct Lock {
    path: PathBuf,
    out: PathBuf,
    created_out: bool,
}

impl Lock {
    /// Take the lock of `out` (created if missing). A lock held by a running process is refused; a
    /// lock whose process is gone is reported and replaced.
    pub fn take(out: &Path) -> anyhow::Result<Lock> {
        if out.exists() && !out.is_dir() {
            return Err(UsageError(format!(
                "--out {}: exists and is not a directory",
                out.display()
            ))
            .into());
        }
        let created_out = !out.exists();
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let path = out.join(LOCK);
        for _ in 0..2 {
            match std::fs::File::options()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    use std::io::Write;
                    write!(f, "{}", LockOwner::me().text())
                        .with_context(|| format!("writing {}", path.display()))?;
                    return Ok(Lock {
                        path,
                        out: out.to_path_buf(),
                        created_out,
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    let owner = LockOwner::parse(&text);
                    let me = LockOwner::me();
                    if let Some(why) = owner.alive(&me) {
                        return Err(UsageError(format!(
                            "--out {}: another ropa run ({why}) is writing it ({} exists); wait for it or use another --out",
                            out.display(),
                            path.display()
                        ))
                        .into());
                    }
                    eprintln!(
                        "note: {} was left by a run ({}) that is no longer running: taking it over",
                        path.display(),
                        owner.describe()
                    );
                    std::fs::remove_file(&path)
                        .with_context(|| format!("removing the stale lock {}", path.display()))?;
                }
                Err(e) => {
                    return Err(
                        anyhow::Error::new(e).context(format!("creating {}", path.display()))
                    )
                }
            }
        }
        Err(anyhow::anyhow!("{}: cannot take the lock", path.display()))
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
        // remove_dir removes empty directories only: nothing with content is touched
        for sub in SUBDIRS {
            let _ = std::fs::remove_dir(self.out.join(sub));
        }
        if self.created_out {
            let _ = std::fs::remove_dir(&self.out);
        }
    }
}

/// Refuse an `--out` that is neither empty nor ropa's own, before anything is written into it.
pub fn check_out(out: &Path) -> anyhow::Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(UsageError(format!(
            "--out {}: exists and is not a directory",
            out.display()
        ))
        .into());
    }
    if !out.join("manifest.json").is_file() && !only_ours(out)? {
        return Err(UsageError(format!(
            "--out {} is not empty and holds no ropa augment output (manifest.json): refusing to write into it",
            out.display()
        ))
        .into());
    }
    Ok(())
}

/// One shard of a dataset: the episodes whose key ([`crate::task::seed::episode_key`] of the file
/// name) is `index` modulo `count`. Adding episodes to the dataset moves none of the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// `I/N` (0 ≤ I < N ≤ 100000), or `auto`: `SLURM_ARRAY_TASK_ID` / `SLURM_ARRAY_TASK_COUNT`, else
    /// `ROPA_SHARD` (`I/N`, set by a launcher such as `scripts/ray_augment.py`).
    pub fn parse(text: &str) -> Result<Shard, UsageError> {
        let bad = |why: String| UsageError(format!("--shard {text:?}: {why}"));
        let text = if text == "auto" {
            let env = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
            match (env("SLURM_ARRAY_TASK_ID"), env("SLURM_ARRAY_TASK_COUNT"), env("ROPA_SHARD")) {
                (Some(i), Some(n), _) => format!("{i}/{n}"),
                (_, _, Some(s)) => s,
                _ => {
                    return Err(bad(
                        "auto needs SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT (a Slurm job array) or ROPA_SHARD=I/N".into(),
                    ))
                }
            }
        } else {
            text.to_string()
        };
        let (i, n) = text
            .split_once('/')
            .ok_or_else(|| bad("expected I/N, e.g. 0/4".into()))?;
        let (index, count) = (
            i.trim()
                .parse::<usize>()
                .map_err(|_| bad(format!("{i:?} is not a number")))?,
            n.trim()
                .parse::<usize>()
                .map_err(|_| bad(format!("{n:?} is not a number")))?,
        );
        if count == 0 || count > 100_000 || index >= count {
            return Err(bad(format!(
                "expected 0 <= I < N <= 100000, got {index}/{count}"
            )));
        }
        Ok(Shard { index, count })
    }

    /// Is the episode file `name` in this shard?
    pub fn owns(&self, name: &str) -> bool {
        (crate::task::seed::episode_key(name) % self.count as u64) as usize == self.index
    }
}

/// An input episode: its path and file name.
#[derive(Debug, Clone)]
pub struct Input {
    pub path: PathBuf,
    pub name: String,
}

/// Open the output for a run over `inputs`: a new manifest, or (`--resume`) the existing one checked
/// against the dataset and the files. Returns the manifest and the inputs still to do, by index.
pub fn open(
    task: &Task,
    options: &AugmentOptions,
    inputs: &[Input],
) -> anyhow::Result<(Manifest, Vec<(usize, PathBuf)>)> {
    let out = &options.out;
    let config_sha = format!("{:x}", Sha256::digest(task.text.as_bytes()));
    let fresh = Manifest {
        format_version: AUGMENT_FORMAT_VERSION,
        ropa_version: env!("CARGO_PKG_VERSION").to_string(),
        config: task
            .path
            .canonicalize()
            .unwrap_or_else(|_| task.path.clone()),
        config_sha256: config_sha.clone(),
        shard: options.shard.map(|shard| ShardRecord {
            shard,
            dataset: inputs.iter().map(|i| i.name.clone()).collect(),
        }),
        ..Manifest::default()
    };
    let all: Vec<(usize, PathBuf)> = inputs.iter().map(|i| i.path.clone()).enumerate().collect();
    let path = out.join("manifest.json");
    if !path.is_file() {
        if !only_ours(out)? {
            return Err(UsageError(format!(
                "--out {} is not empty and holds no ropa augment output (manifest.json): refusing to write into it",
                out.display()
            ))
            .into());
        }
        return Ok((fresh, all));
    }
    if !options.resume {
        return Err(UsageError(format!(
            "--out {} already holds a ropa augment output (manifest.json): use --resume to continue it, or another --out",
            out.display()
        ))
        .into());
    }
    let mut manifest = match Manifest::read(out) {
        Ok(m) => m,
        Err(e) => {
            eprintln!(
                "note: {} is damaged ({}): rebuilding it from the provenance files",
                path.display(),
                crate::task::error_chain(&e)
            );
            rebuild(out, fresh.clone())?
        }
    };
    if manifest.shard.as_ref().map(|s| s.shard) != options.shard {
        return Err(UsageError(format!(
            "--resume: {} was written as shard {}, this run is {}; use the same --shard",
            out.display(),
            manifest
                .shard
                .as_ref()
                .map(|s| format!("{}/{}", s.shard.index, s.shard.count))
                .unwrap_or_else(|| "none".into()),
            options
                .shard
                .map(|s| format!("shard {}/{}", s.index, s.count))
                .unwrap_or_else(|| "not a shard".into())
        ))
        .into());
    }
    if let (Some(rec), true) = (&mut manifest.shard, options.shard.is_some()) {
        // the dataset may have grown: the shard now answers for today's episodes
        rec.dataset = inputs.iter().map(|i| i.name.clone()).collect();
    }
    if manifest.config_sha256 != config_sha {
        return Err(UsageError(format!(
            "--resume: the config {} changed since {} was started; use a new --out",
            task.path.display(),
            out.display()
        ))
        .into());
    }
    reconcile(out, &mut manifest, inputs)?;
    let todo = all
        .into_iter()
        .filter(|(i, _)| !manifest.done(out, *i))
        .collect();
    Ok((manifest, todo))
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Match the manifest's finished episodes to the dataset by file name and content; refuse what
/// resume cannot reconcile; drop (to redo) episodes whose output files no longer match their hashes;
/// renumber the rest by their place in today's dataset.
fn reconcile(out: &Path, manifest: &mut Manifest, inputs: &[Input]) -> anyhow::Result<()> {
    let mut keep = Vec::new();
    for mut e in std::mem::take(&mut manifest.episodes) {
        let name = file_name(&e.source);
        let Some((index, input)) = inputs.iter().enumerate().find(|(_, i)| i.name == name) else {
            return Err(UsageError(format!(
                "--resume: episode {name} of {} is no longer in the dataset; use a new --out (or put it back)",
                out.display()
            ))
            .into());
        };
        let (_, sha) = sha256_file(&input.path)?;
        if !e.source_sha256.is_empty() && e.source_sha256 != sha {
            return Err(UsageError(format!(
                "--resume: {} changed since it was augmented into {}; use a new --out",
                input.path.display(),
                out.display()
            ))
            .into());
        }
        let mut intact = e.complete(out);
        for f in e.files(out) {
            let recorded = manifest.files.iter().find(|m| m.path == f);
            let now = sha256_file(&out.join(&f)).ok();
            if recorded
                .zip(now)
                .is_none_or(|(r, (bytes, sha))| r.bytes != bytes || r.sha256 != sha)
            {
                intact = false;
            }
        }
        if !intact {
            eprintln!(
                "note: the outputs of {name} in {} are missing or changed since they were written: redoing it",
                out.display()
            );
            continue;
        }
        e.index = index;
        e.source = input.path.clone();
        e.source_sha256 = sha;
        keep.push(e);
    }
    manifest.episodes = keep;
    manifest.episodes.sort_by_key(|e| e.index);
    manifest.prune_files();
    manifest.failed.clear();
    Ok(())
}

/// A manifest rebuilt from `DIR/provenance/*.json` and the files beside them (the hashes are taken
/// from the files; `reconcile` then checks them against the dataset).
fn rebuild(out: &Path, mut manifest: Manifest) -> anyhow::Result<Manifest> {
    let dir = out.join("provenance");
    let mut provs: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    provs.sort();
    for p in provs {
        let Ok(prov) = super::records::EpisodeProvenance::read(&p) else {
            continue;
        };
        let name = file_name(&prov.source);
        let entry = ManifestEpisode {
            index: 0,
            source: prov.source.clone(),
            source_sha256: String::new(),
            original: format!("original/{name}"),
            augmented: format!("augmented/{name}"),
            provenance: relative(out, &p),
            steps: prov.steps,
            replaced: prov.replaced().count(),
            kept: prov.states.len() - prov.replaced().count(),
        };
        if entry.complete(out) {
            let (_, sha) = sha256_file(&out.join(&entry.original))?;
            let entry = ManifestEpisode {
                source_sha256: sha,
                ..entry
            };
            manifest.add_episode(out, entry)?;
        }
    }
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::{LockOwner, Shard};

    #[test]
    fn a_lock_is_stale_when_its_process_or_its_slurm_job_incarnation_is_gone() {
        let me = LockOwner {
            pid: Some(std::process::id()),
            host: Some("node1".into()),
            job: Some("77".into()),
        };
        assert_eq!(LockOwner::parse(&me.text()), me);
        // a pid-only lock (earlier ropa): this host; alive while the pid is
        let old = LockOwner::parse(&format!("{}\n", std::process::id()));
        assert!(old.alive(&me).is_some());
        assert!(LockOwner::parse("4000000000\n").alive(&me).is_none());
        // the same Slurm job before its requeue: stale, wherever it ran
        let before = LockOwner {
            pid: Some(1),
            host: Some("node2".into()),
            job: Some("77".into()),
        };
        assert!(before.alive(&me).is_none());
        // another job on another host: cannot be checked, refused naming host and pid
        let other = LockOwner {
            pid: Some(1),
            host: Some("node2".into()),
            job: Some("78".into()),
        };
        let why = other.alive(&me).unwrap();
        assert!(why.contains("pid 1 on node2, Slurm job 78"), "{why}");
    }

    #[test]
    fn shards_are_disjoint_balanced_and_cover_every_episode() {
        let names: Vec<String> = (0..500).map(|i| format!("episode_{i:04}.mcap")).collect();
        for count in [1, 2, 3, 4, 7, 16] {
            let shards: Vec<Shard> = (0..count).map(|index| Shard { index, count }).collect();
            let mut sizes = vec![0usize; count];
            for n in &names {
                let owners: Vec<usize> = shards
                    .iter()
                    .filter(|s| s.owns(n))
                    .map(|s| s.index)
                    .collect();
                assert_eq!(owners.len(), 1, "{n} in shards {owners:?} of {count}");
                sizes[owners[0]] += 1;
            }
            // balanced within a few binomial standard deviations
            let mean = names.len() as f64 / count as f64;
            for s in sizes {
                assert!(
                    (s as f64 - mean).abs() <= 4.0 * mean.sqrt() + 1.0,
                    "{s} vs {mean}"
                );
            }
        }
        // a known answer: episode_key("episode_0000.mcap") = 0x2a3c215a89627683, odd, 3 mod 4
        assert!(Shard { index: 3, count: 4 }.owns("episode_0000.mcap"));
        assert!(Shard { index: 1, count: 2 }.owns("episode_0000.mcap"));
    }

    #[test]
    fn shard_flags_parse_or_are_refused_naming_the_flag() {
        assert_eq!(Shard::parse("0/4").unwrap(), Shard { index: 0, count: 4 });
        assert_eq!(Shard::parse("3/4").unwrap(), Shard { index: 3, count: 4 });
        for bad in ["4/4", "1/0", "x/4", "1", "-1/4", "1/100001", ""] {
            let e = Shard::parse(bad).unwrap_err().0;
            assert!(e.starts_with("--shard"), "{bad}: {e}");
        }
    }
}

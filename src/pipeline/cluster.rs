//! Scale-out around `ropa augment --shard I/N` and `ropa merge`: where the shards of a run live, the
//! Slurm job-array scripts `ropa slurm` writes, and `ropa augment --devices` (one shard process per
//! GPU on one box, then a merge).
//!
//! Layout of a sharded run with merged output `OUT`: the shards write `OUT.shards/shard-I` (I = 0…N-1,
//! never inside `OUT`, which the merge creates), the Slurm scripts and logs live in `OUT.slurm/`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::task::{atomic, UsageError};

/// Where shard `index`'s output goes for merged output `out`: `OUT.shards/shard-INDEX`.
pub fn shard_dir(shards_root: &Path, index: usize) -> PathBuf {
    shards_root.join(format!("shard-{index}"))
}

/// `OUT` with a suffix appended to its last component (`/x/out` → `/x/out.shards`).
pub fn beside(out: &Path, suffix: &str) -> PathBuf {
    let mut name = out
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "out".into());
    name.push(suffix);
    out.with_file_name(name)
}

/// An absolute form of `p` (relative to the current directory) without resolving links of parts that
/// may not exist yet.
pub fn absolute(p: &Path) -> anyhow::Result<PathBuf> {
    if p.is_absolute() {
        return Ok(p.to_path_buf());
    }
    Ok(std::env::current_dir()
        .context("reading the current directory")?
        .join(p))
}

/// What `ropa slurm` writes scripts for.
#[derive(Debug, Clone)]
pub struct SlurmPlan {
    /// The ropa binary the tasks run.
    pub ropa: PathBuf,
    /// The task config (absolute).
    pub config: PathBuf,
    /// The merged output (absolute).
    pub out: PathBuf,
    /// Where the shards write (absolute).
    pub shards_root: PathBuf,
    /// Number of shards (array tasks).
    pub shards: usize,
    /// GPUs per array task (0: CPU only).
    pub gpus_per_task: usize,
    /// CPU cores per array task.
    pub cpus_per_task: usize,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (Slurm syntax, e.g. `04:00:00`).
    pub time: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// More `#SBATCH` lines, as given (e.g. `--mem=32G`, `--constraint=a100`).
    pub extra: Vec<String>,
}

/// Refuse a Slurm value that would break the script line it is written into.
fn plain(flag: &str, v: &str) -> Result<(), UsageError> {
    if v.is_empty()
        || v.chars()
            .any(|c| c.is_control() || c == '\'' || c == '"' || c == '`' || c == '$')
    {
        return Err(UsageError(format!(
            "{flag} {v:?}: empty or holds a quote, `$`, backquote or control character"
        )));
    }
    Ok(())
}

/// A path as a single-quoted shell word.
fn sh(p: &Path) -> String {
    format!("'{}'", p.to_string_lossy().replace('\'', "'\\''"))
}

impl SlurmPlan {
    /// Check the plan's numbers and strings (bounds named by flag).
    pub fn check(&self) -> Result<(), UsageError> {
        if self.shards == 0 || self.shards > 100_000 {
            return Err(UsageError(format!(
                "--shards {}: expected 1 to 100000",
                self.shards
            )));
        }
        if self.gpus_per_task > 64 {
            return Err(UsageError(format!(
                "--gpus-per-task {}: expected 0 to 64",
                self.gpus_per_task
            )));
        }
        if self.cpus_per_task == 0 || self.cpus_per_task > 1024 {
            return Err(UsageError(format!(
                "--cpus-per-task {}: expected 1 to 1024",
                self.cpus_per_task
            )));
        }
        for (flag, v) in [
            ("--partition", &self.partition),
            ("--time", &self.time),
            ("--account", &self.account),
        ] {
            if let Some(v) = v {
                plain(flag, v)?;
            }
        }
        for e in &self.extra {
            plain("--sbatch", e)?;
            if !e.starts_with("--") {
                return Err(UsageError(format!(
                    "--sbatch {e:?}: expected an sbatch option such as --mem=32G"
                )));
            }
        }
        Ok(())
    }

    fn header(&self, script_dir: &Path, name: &str, log: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "#!/bin/bash");
        let _ = writeln!(
            s,
            "# Written by `ropa slurm` (ropa {}); edit freely, then submit with submit.sh.",
            env!("CARGO_PKG_VERSION")
        );
        let _ = writeln!(s, "#SBATCH --job-name={name}");
        let _ = writeln!(s, "#SBATCH --ntasks=1");
        let _ = writeln!(s, "#SBATCH --output={}/logs/{log}", script_dir.display());
        for (flag, v) in [
            ("partition", &self.partition),
            ("time", &self.time),
            ("account", &self.account),
        ] {
            if let Some(v) = v {
                let _ = writeln!(s, "#SBATCH --{flag}={v}");
            }
        }
        s
    }

    /// The job-array script: task I augments shard I/N into `shard_dir(I)`, always with `--resume`
    /// (a fresh directory starts; a requeued task after preemption or `scancel --signal` continues).
    pub fn array_script(&self, script_dir: &Path) -> String {
        let mut s = self.header(script_dir, "ropa-augment", "augment-%A_%a.out");
        let _ = writeln!(s, "#SBATCH --array=0-{}", self.shards - 1);
        let _ = writeln!(s, "#SBATCH --cpus-per-task={}", self.cpus_per_task);
        if self.gpus_per_task > 0 {
            // Slurm binds the GPU(s) to the task and sets CUDA_VISIBLE_DEVICES
            let _ = writeln!(s, "#SBATCH --gres=gpu:{}", self.gpus_per_task);
        }
        let _ = writeln!(s, "#SBATCH --requeue");
        let _ = writeln!(s, "#SBATCH --open-mode=append");
        for e in &self.extra {
            let _ = writeln!(s, "#SBATCH {e}");
        }
        let _ = writeln!(s, "set -euo pipefail");
        let _ = writeln!(s, "ROPA={}", sh(&self.ropa));
        let _ = writeln!(s, "CONFIG={}", sh(&self.config));
        let _ = writeln!(s, "SHARDS={}", sh(&self.shards_root));
        let _ = writeln!(s, "N={}", self.shards);
        let _ = writeln!(
            s,
            "I=${{SLURM_ARRAY_TASK_ID:?run this as a Slurm array task}}"
        );
        let _ = writeln!(
            s,
            "# torch's threads: the cores Slurm gave this task (oversubscribed cores are ~10x slower)"
        );
        let _ = writeln!(
            s,
            "export OMP_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-{}}}\"",
            self.cpus_per_task
        );
        let _ = writeln!(s, "mkdir -p \"$SHARDS\"");
        let _ = writeln!(
            s,
            "echo \"ropa shard $I/$N on $(hostname), restart ${{SLURM_RESTART_COUNT:-0}}, CUDA_VISIBLE_DEVICES=${{CUDA_VISIBLE_DEVICES:-none}}\""
        );
        let _ = writeln!(
            s,
            "exec \"$ROPA\" augment --config \"$CONFIG\" --out \"$SHARDS/shard-$I\" --shard \"$I/$N\" --resume --no-progress"
        );
        s
    }

    /// The merge job (run after the array with `--dependency=afterok:ARRAY`).
    pub fn merge_script(&self, script_dir: &Path) -> String {
        let mut s = self.header(script_dir, "ropa-merge", "merge-%j.out");
        let _ = writeln!(s, "#SBATCH --cpus-per-task=1");
        let _ = writeln!(s, "set -euo pipefail");
        let _ = writeln!(s, "ROPA={}", sh(&self.ropa));
        let _ = writeln!(s, "SHARDS={}", sh(&self.shards_root));
        let _ = writeln!(s, "N={}", self.shards);
        let _ = writeln!(s, "dirs=()");
        let _ = writeln!(
            s,
            "for ((i = 0; i < N; i++)); do dirs+=(\"$SHARDS/shard-$i\"); done"
        );
        let _ = writeln!(
            s,
            "exec \"$ROPA\" merge --out {} \"${{dirs[@]}}\"",
            sh(&self.out)
        );
        s
    }

    /// `submit.sh`: submits the array, then the merge depending on it; prints both job ids.
    pub fn submit_script(&self, script_dir: &Path) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "#!/bin/bash");
        let _ = writeln!(
            s,
            "# Written by `ropa slurm`: submits augment.sbatch (one array task per shard), then merge.sbatch after it."
        );
        let _ = writeln!(s, "set -euo pipefail");
        let _ = writeln!(s, "cd {}", sh(script_dir));
        let _ = writeln!(s, "mkdir -p logs");
        let _ = writeln!(s, "array=$(sbatch --parsable augment.sbatch)");
        let _ = writeln!(s, "array=${{array%%;*}}");
        let _ = writeln!(
            s,
            "merge=$(sbatch --parsable --dependency=afterok:\"$array\" --kill-on-invalid-dep=yes merge.sbatch)"
        );
        let _ = writeln!(s, "merge=${{merge%%;*}}");
        let _ = writeln!(s, "echo \"array job $array, merge job $merge\"");
        s
    }
}

/// Write `augment.sbatch`, `merge.sbatch` and `submit.sh` into `script_dir` (created). Refuses to
/// replace scripts that exist (they may hold the user's edits) unless `force`.
pub fn write_slurm(
    plan: &SlurmPlan,
    script_dir: &Path,
    force: bool,
) -> anyhow::Result<Vec<PathBuf>> {
    plan.check()?;
    let files = [
        ("augment.sbatch", plan.array_script(script_dir)),
        ("merge.sbatch", plan.merge_script(script_dir)),
        ("submit.sh", plan.submit_script(script_dir)),
    ];
    if !force {
        if let Some((name, _)) = files.iter().find(|(n, _)| script_dir.join(n).exists()) {
            return Err(UsageError(format!(
                "{} exists (it may hold your edits): use --force to replace it, or another --script-dir",
                script_dir.join(name).display()
            ))
            .into());
        }
    }
    std::fs::create_dir_all(script_dir.join("logs"))
        .with_context(|| format!("creating {}", script_dir.join("logs").display()))?;
    let mut written = Vec::new();
    for (name, text) in files {
        let path = script_dir.join(name);
        atomic::write(&path, text.as_bytes())?;
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
            .with_context(|| format!("making {} executable", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

/// Parse `--devices 0,1,2,3` (GPU indices as CUDA numbers them; distinct, at most 64).
pub fn parse_devices(text: &str) -> Result<Vec<String>, UsageError> {
    let bad = |why: String| UsageError(format!("--devices {text:?}: {why}"));
    let mut out: Vec<String> = Vec::new();
    for d in text.split(',').map(str::trim) {
        if d.is_empty() || !d.chars().all(|c| c.is_ascii_digit()) || d.len() > 4 {
            return Err(bad(format!(
                "{d:?} is not a GPU index (expected e.g. 0,1,2,3)"
            )));
        }
        if out.iter().any(|o| o == d) {
            return Err(bad(format!("GPU {d} is named twice")));
        }
        out.push(d.to_string());
    }
    if out.len() > 64 {
        return Err(bad("at most 64 devices".into()));
    }
    Ok(out)
}

/// `ropa augment --devices D1,D2,…` on one box: one `ropa augment --shard I/N --resume` process
/// per GPU (`CUDA_VISIBLE_DEVICES=DI`, stdout and stderr in `OUT.shards/shard-I.log`), then the
/// merge into `out`. Chosen over several synthesis workers in one process: the shards' code path is
/// the one the clusters run and test, each process owns one CUDA context and its own embedded Python
/// (no shared GIL between the GPUs' workers), and the CPU stages that would feed them are 3–5 % of a
/// run. A failed shard is named with its log; running the same command again resumes every shard.
pub fn run_on_devices(
    ropa: &Path,
    config: &Path,
    out: &Path,
    devices: &[String],
) -> anyhow::Result<super::merge::MergeReport> {
    if out.join("manifest.json").is_file() {
        return Err(UsageError(format!(
            "--out {} already holds a merged ropa augment output: use another --out",
            out.display()
        ))
        .into());
    }
    let n = devices.len();
    let root = beside(out, ".shards");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let cores = std::thread::available_parallelism()
        .map(|c| c.get())
        .unwrap_or(1);
    let threads = std::env::var("OMP_NUM_THREADS")
        .ok()
        .unwrap_or_else(|| (cores / n).max(1).to_string());
    let mut children = Vec::new();
    for (i, d) in devices.iter().enumerate() {
        let log_path = root.join(format!("shard-{i}.log"));
        let log = std::fs::File::options()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("creating {}", log_path.display()))?;
        let child = std::process::Command::new(ropa)
            .arg("augment")
            .arg("--config")
            .arg(config)
            .arg("--out")
            .arg(shard_dir(&root, i))
            .arg("--shard")
            .arg(format!("{i}/{n}"))
            .args(["--resume", "--no-progress"])
            .env("CUDA_VISIBLE_DEVICES", d)
            .env("OMP_NUM_THREADS", &threads)
            .stdout(
                log.try_clone()
                    .with_context(|| format!("opening {}", log_path.display()))?,
            )
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {}", ropa.display()))?;
        eprintln!("shard {i}/{n} on GPU {d}: log {}", log_path.display());
        children.push((i, d, log_path, child));
    }
    let mut failed = Vec::new();
    for (i, d, log, mut child) in children {
        let status = child
            .wait()
            .with_context(|| format!("waiting for shard {i}"))?;
        if status.success() {
            eprintln!("shard {i}/{n} on GPU {d}: done");
        } else {
            failed.push(format!(
                "shard {i}/{n} on GPU {d} ({status}; see {})",
                log.display()
            ));
        }
    }
    if !failed.is_empty() {
        anyhow::bail!(
            "{} of {n} shard(s) failed: {}; run the same command again to resume them",
            failed.len(),
            failed.join("; ")
        );
    }
    let dirs: Vec<PathBuf> = (0..n).map(|i| shard_dir(&root, i)).collect();
    super::merge::merge(out, &dirs)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn plan() -> SlurmPlan {
        SlurmPlan {
            ropa: "/opt/ropa bin/ropa".into(),
            config: "/data/task.toml".into(),
            out: "/data/out".into(),
            shards_root: "/data/out.shards".into(),
            shards: 4,
            gpus_per_task: 1,
            cpus_per_task: 4,
            partition: Some("gpu".into()),
            time: Some("04:00:00".into()),
            account: None,
            extra: vec!["--mem=32G".into()],
        }
    }

    #[test]
    fn the_array_script_has_one_task_per_shard_a_gpu_each_and_requeues_with_resume() {
        let p = plan();
        let s = p.array_script(Path::new("/data/out.slurm"));
        for line in [
            "#SBATCH --array=0-3",
            "#SBATCH --gres=gpu:1",
            "#SBATCH --cpus-per-task=4",
            "#SBATCH --partition=gpu",
            "#SBATCH --time=04:00:00",
            "#SBATCH --requeue",
            "#SBATCH --mem=32G",
            "ROPA='/opt/ropa bin/ropa'",
            "N=4",
        ] {
            assert!(s.lines().any(|l| l == line), "{line:?} not in\n{s}");
        }
        assert!(s.contains("--shard \"$I/$N\" --resume"), "{s}");
        assert!(!s.contains("--account"));
        let cpu = SlurmPlan {
            gpus_per_task: 0,
            ..plan()
        };
        assert!(!cpu.array_script(Path::new("/x")).contains("--gres"));
        let m = p.merge_script(Path::new("/data/out.slurm"));
        assert!(m.contains("merge --out '/data/out' \"${dirs[@]}\""), "{m}");
        let sub = p.submit_script(Path::new("/data/out.slurm"));
        assert!(sub.contains("--dependency=afterok:\"$array\""), "{sub}");
    }

    #[test]
    fn bad_plans_and_devices_are_refused_naming_the_flag() {
        for (bad, flag) in [
            (
                SlurmPlan {
                    shards: 0,
                    ..plan()
                },
                "--shards",
            ),
            (
                SlurmPlan {
                    cpus_per_task: 0,
                    ..plan()
                },
                "--cpus-per-task",
            ),
            (
                SlurmPlan {
                    partition: Some("a'b".into()),
                    ..plan()
                },
                "--partition",
            ),
            (
                SlurmPlan {
                    time: Some("1:00\n#x".into()),
                    ..plan()
                },
                "--time",
            ),
            (
                SlurmPlan {
                    extra: vec!["mem=1G".into()],
                    ..plan()
                },
                "--sbatch",
            ),
        ] {
            let e = bad.check().unwrap_err().0;
            assert!(e.starts_with(flag), "{e}");
        }
        assert_eq!(parse_devices("0, 1,3").unwrap(), ["0", "1", "3"]);
        for bad in ["", "0,0", "a", "0,,1", "-1"] {
            assert!(parse_devices(bad).unwrap_err().0.starts_with("--devices"));
        }
        assert_eq!(
            beside(Path::new("/x/out"), ".shards"),
            Path::new("/x/out.shards")
        );
    }
}

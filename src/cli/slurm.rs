//! `ropa slurm --config TASK.toml --out DIR --shards N [--gpus-per-task 1] [--cpus-per-task 4]
//! [--partition P] [--time T] [--account A] [--sbatch OPT]… [--submit]`: write (and submit) the Slurm
//! job-array script of a sharded run and its merge job ([`crate::pipeline::cluster`]).

use std::path::PathBuf;

use anyhow::Context;

use crate::pipeline::cluster::{self, SlurmPlan};
use crate::task::Task;

/// Flags of `ropa slurm`.
#[derive(Debug, clap::Args)]
pub struct SlurmArgs {
    /// Task config (checked now, so a broken config fails here and not on the cluster).
    #[arg(long)]
    pub config: PathBuf,
    /// The merged output directory (the shards write OUT.shards/shard-I).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of shards: one array task each.
    #[arg(long)]
    pub shards: usize,
    /// GPUs per array task (`--gres=gpu:G`; 0 for CPU-only nodes).
    #[arg(long, default_value_t = 1)]
    pub gpus_per_task: usize,
    /// CPU cores per array task (torch uses as many threads).
    #[arg(long, default_value_t = 4)]
    pub cpus_per_task: usize,
    /// Slurm partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per array task (Slurm syntax, e.g. 04:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// Slurm account.
    #[arg(long)]
    pub account: Option<String>,
    /// Another `#SBATCH` line for the array script, e.g. `--sbatch=--mem=32G` (repeatable).
    #[arg(long = "sbatch", value_name = "OPTION")]
    pub extra: Vec<String>,
    /// Where the scripts and logs go (default OUT.slurm).
    #[arg(long)]
    pub script_dir: Option<PathBuf>,
    /// Replace scripts that exist.
    #[arg(long)]
    pub force: bool,
    /// Submit the array and the merge job now (runs submit.sh).
    #[arg(long)]
    pub submit: bool,
}

/// Run `ropa slurm`.
pub fn run(args: &SlurmArgs) -> anyhow::Result<()> {
    let task = Task::load(&args.config)?;
    task.dataset_path()?;
    let out = cluster::absolute(&args.out)?;
    let plan = SlurmPlan {
        ropa: std::env::current_exe().context("locating the ropa binary")?,
        config: args
            .config
            .canonicalize()
            .with_context(|| format!("resolving {}", args.config.display()))?,
        shards_root: cluster::beside(&out, ".shards"),
        out: out.clone(),
        shards: args.shards,
        gpus_per_task: args.gpus_per_task,
        cpus_per_task: args.cpus_per_task,
        partition: args.partition.clone(),
        time: args.time.clone(),
        account: args.account.clone(),
        extra: args.extra.clone(),
    };
    let script_dir = match &args.script_dir {
        Some(d) => cluster::absolute(d)?,
        None => cluster::beside(&out, ".slurm"),
    };
    let written = cluster::write_slurm(&plan, &script_dir, args.force)?;
    for w in &written {
        println!("wrote {}", w.display());
    }
    println!(
        "{} array task(s) write {}/shard-0 … shard-{}; the merge job writes {}",
        plan.shards,
        plan.shards_root.display(),
        plan.shards - 1,
        out.display()
    );
    if !args.submit {
        println!("submit with: {}", script_dir.join("submit.sh").display());
        return Ok(());
    }
    let status = std::process::Command::new("bash")
        .arg(script_dir.join("submit.sh"))
        .status()
        .context("running submit.sh (is sbatch on PATH?)")?;
    if !status.success() {
        anyhow::bail!(
            "{} failed ({status})",
            script_dir.join("submit.sh").display()
        );
    }
    Ok(())
}

//! `ropa augment --config TASK.toml --out DIR [--resume] [--no-progress] [--shard I/N|auto | --devices
//! 0,1,…]`: the main job ([`crate::pipeline::augment`]; `--devices`: [`crate::pipeline::cluster`]). Exit 0 when every episode was augmented, 1 when some episode was
//! bad (it is reported with its path and skipped; the others are written), 2 for bad flags or config.

use std::path::PathBuf;

use crate::pipeline::augment::{run as run_job, AugmentOptions};
use crate::task::Task;

/// Flags of `ropa augment`.
#[derive(Debug, clap::Args)]
pub struct AugmentArgs {
    /// Task config ([dataset], [rig], [episode], [contact], [perturb], [skeleton], [augment], [synth]).
    #[arg(long)]
    pub config: PathBuf,
    /// Output directory (original/, augmented/, provenance/, report/, manifest.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue an interrupted run in --out (finished episodes are kept).
    #[arg(long)]
    pub resume: bool,
    /// No progress bars.
    #[arg(long)]
    pub no_progress: bool,
    /// Augment only shard I of N (0-based): the episodes whose file-name hash is I modulo N. `auto`
    /// takes it from SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT or ROPA_SHARD. Join the shards'
    /// --out directories with `ropa merge`.
    #[arg(long, value_name = "I/N|auto", conflicts_with = "devices")]
    pub shard: Option<String>,
    /// Several GPUs on one box: one shard process per GPU (CUDA_VISIBLE_DEVICES set for each; shards
    /// in OUT.shards/, logs beside them), then merged into --out. Running it again resumes.
    #[arg(long, value_name = "0,1,…", conflicts_with = "resume")]
    pub devices: Option<String>,
}

/// Run `ropa augment`.
pub fn run(args: &AugmentArgs) -> anyhow::Result<()> {
    let task = Task::load(&args.config)?;
    task.dataset_path()?;
    if let Some(devices) = &args.devices {
        let devices = crate::pipeline::cluster::parse_devices(devices)?;
        let ropa = std::env::current_exe()
            .map_err(|e| anyhow::anyhow!("locating the ropa binary: {e}"))?;
        let config = crate::pipeline::cluster::absolute(&args.config)?;
        let r = crate::pipeline::cluster::run_on_devices(&ropa, &config, &args.out, &devices)?;
        println!(
            "augmented on {} device(s) and merged {} shard(s): {} episode(s) in {} (manifest: {}/manifest.json)",
            devices.len(),
            r.shards,
            r.episodes,
            args.out.display(),
            args.out.display()
        );
        return Ok(());
    }
    let shard = args
        .shard
        .as_deref()
        .map(crate::pipeline::augment::output::Shard::parse)
        .transpose()?;
    let options = AugmentOptions {
        out: args.out.clone(),
        resume: args.resume,
        progress: !args.no_progress,
        shard,
    };
    let (s, manifest) = run_job(&task, &options)?;
    if let Some(sh) = shard {
        println!(
            "shard {}/{}: {} of the dataset's episodes are this shard's",
            sh.index,
            sh.count,
            s.episodes_done + s.episodes_skipped + s.episodes_failed
        );
    }
    let kept: usize = s.kept.values().sum();
    println!(
        "augmented {} episode(s) ({} already done, {} failed): {} steps, {} k-th states replaced, {} kept{} ({} after an IK failure), {} in contact; {} frames synthesised",
        s.episodes_done,
        s.episodes_skipped,
        s.episodes_failed,
        s.steps,
        s.replaced,
        kept,
        if s.kept.is_empty() {
            String::new()
        } else {
            format!(
                " ({})",
                s.kept
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        },
        s.kept_ik_failed,
        s.contact_states,
        s.frames_synthesised
    );
    let stages: Vec<String> = s
        .stages_s
        .iter()
        .map(|(k, v)| format!("{k} {v:.1} s"))
        .collect();
    println!(
        "time: {:.1} s wall; {}; synthesis waited {:.1} s for the CPU stages{}",
        s.wall_s,
        stages.join(", "),
        s.synth_wait_s,
        s.torch_threads
            .map(|n| format!("; torch used {n} CPU thread(s)"))
            .unwrap_or_default()
    );
    let o = args.out.display();
    let written_as = task.file.output.format.unwrap_or(task.format);
    if written_as == crate::task::DatasetFormat::Lerobot {
        println!(
            "dataset: {o}/lerobot (LeRobot v3.0: the episodes, then their augmented copies; ropa.replaced per frame); MCAP: {o}/augmented and {o}/original; manifest: {o}/manifest.json; report: {o}/report/index.html"
        );
    } else if written_as == crate::task::DatasetFormat::Mcap {
        println!(
            "dataset: {o}/augmented (copies) and {o}/original; manifest: {o}/manifest.json; report: {o}/report/index.html"
        );
    } else if written_as != task.format {
        println!(
            "dataset: {o}/{} (converted from the MCAP outputs: the episodes, then their augmented copies, as {}); MCAP: {o}/augmented and {o}/original; manifest: {o}/manifest.json; report: {o}/report/index.html",
            match written_as {
                crate::task::DatasetFormat::AlohaHdf5 => "aloha",
                _ => "rlbench",
            },
            written_as.name()
        );
    } else if task.format == crate::task::DatasetFormat::AlohaHdf5 {
        println!(
            "dataset: {o}/aloha (the HDF5 episodes and their augmented copies, in the input's layout); MCAP: {o}/augmented and {o}/original; manifest: {o}/manifest.json; report: {o}/report/index.html"
        );
    } else if task.format == crate::task::DatasetFormat::Rlbench {
        println!(
            "dataset: {o}/rlbench (the episode folders and their augmented copies, in the input's layout); MCAP: {o}/augmented and {o}/original; manifest: {o}/manifest.json; report: {o}/report/index.html"
        );
    } else {
        println!(
            "dataset: {o}/augmented (copies) and {o}/original; manifest: {o}/manifest.json; report: {o}/report/index.html"
        );
    }
    if !manifest.failed.is_empty() {
        anyhow::bail!(
            "{} episode(s) failed and were skipped (each named above; listed in {}/manifest.json)",
            manifest.failed.len(),
            args.out.display()
        );
    }
    Ok(())
}

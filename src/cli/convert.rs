//! `ropa convert --in FILE.mcap --out EPISODE_DIR --config TASK.toml [--force]`: an MCAP episode as an
//! RLBench / PerAct2 episode folder ([`crate::pipeline::to_rlbench`]).
//!
//! `ropa convert --in EPISODE_DIR --out FILE.mcap [--fps 20] [--cameras a,b] [--force]`: an RLBench /
//! PerAct2 episode folder as a ROS 2 MCAP episode that every other command reads (`ropa augment`,
//! `contacts`, `render-skeleton`). Arms become `left_panda_joint1…7` / `right_…` with efforts from
//! `joint_forces`, the gripper the travel of `panda_finger_joint1` (`[rig.*] gripper = { driver =
//! "franka_finger_m" }`), each fixed camera `/<cam>/rgb` (rgb8), `/<cam>/depth` (32FC1 metres) and
//! `/<cam>/camera_info` with its pose in `/tf_static`; wrist cameras move and are left out. The
//! output is written atomically and never replaces a file without `--force`.

use std::path::PathBuf;

use crate::dataset::rlbench::{self, EpisodeOptions};
use crate::episode::{DepthEncoding, WriteOptions};
use crate::task::atomic::{self, Policy};

use super::UsageError;

/// Flags of `ropa convert`.
#[derive(Debug, clap::Args)]
pub struct ConvertArgs {
    /// The RLBench / PerAct2 episode folder (holding low_dim_obs.pkl), or an MCAP episode.
    #[arg(long = "in")]
    pub input: PathBuf,
    /// The MCAP file to write (from a folder), or the episode folder to write (from MCAP).
    #[arg(long)]
    pub out: PathBuf,
    /// The task config: from MCAP, the episode's topics, joints, cameras and rig (the gripper poses
    /// by forward kinematics); from a folder, the names to write (default: Panda names, /<cam>/rgb).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Steps per second of the record (RLBench demos: 20).
    #[arg(long, default_value_t = 20.0)]
    pub fps: f64,
    /// The cameras to take, comma-separated (default: every camera that does not move).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Option<Vec<String>>,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
}

/// Run `ropa convert`.
pub fn run(args: &ConvertArgs) -> anyhow::Result<()> {
    if args.input.is_file() {
        let Some(config) = &args.config else {
            return Err(UsageError(format!(
                "--in {}: converting an MCAP episode to an RLBench folder needs --config TASK.toml (its topics, joints, cameras and rig)",
                args.input.display()
            ))
            .into());
        };
        let task = crate::task::Task::load(config)?;
        let report = crate::pipeline::to_rlbench::mcap_to_rlbench(
            &task,
            &args.input,
            &args.out,
            args.force,
        )?;
        println!(
            "{}: {} steps, cameras {} (RLBench / PerAct2 episode folder)",
            report.dir.display(),
            report.steps,
            report.cameras.join(", ")
        );
        return Ok(());
    }
    if !rlbench::is_episode_dir(&args.input) {
        return Err(UsageError(format!(
            "--in {}: not an RLBench episode folder (no low_dim_obs.pkl)",
            args.input.display()
        ))
        .into());
    }
    if args.out.exists() && !args.force {
        return Err(UsageError(format!(
            "--out {} exists: pass --force to replace it, or choose another --out",
            args.out.display()
        ))
        .into());
    }
    // with a task config, its [episode] table names the joints, topics and cameras
    let layout = match &args.config {
        Some(config) => Some(crate::task::Task::load(config)?.file.episode),
        None => None,
    };
    let options = EpisodeOptions {
        fps: args.fps,
        cameras: args.cameras.clone(),
        layout,
    };
    let record = rlbench::read_record(&args.input)?;
    let (meta, config, chosen) = rlbench::episode_layout(&record, &options)?;
    let policy = Policy {
        overwrite: args.force,
        inputs: vec![args.input.join("low_dim_obs.pkl")],
    };
    // 32FC1 metres: the decoded depth exactly (16UC1 millimetres would round it)
    let write_options = WriteOptions {
        depth: DepthEncoding::Metres32,
        ..WriteOptions::default()
    };
    let mut writer = atomic::create_episode(&args.out, &config, &meta, &write_options, &policy)?;
    for t in 0..record.steps.len() {
        writer.write_step(&rlbench::episode_step(
            &record, &meta, &chosen, t, args.fps,
        )?)?;
    }
    let report = atomic::finish_episode(writer)?;
    let names: Vec<&str> = meta.cameras.iter().map(|c| c.name.as_str()).collect();
    println!(
        "{}: {} steps, cameras {}, {} bytes",
        report.path.display(),
        report.steps,
        names.join(", "),
        report.bytes
    );
    Ok(())
}

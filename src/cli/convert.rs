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
    /// The RLBench / PerAct2 episode folder (holding low_dim_obs.pkl).
    #[arg(long = "in")]
    pub input: PathBuf,
    /// The MCAP file to write.
    #[arg(long)]
    pub out: PathBuf,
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
    let options = EpisodeOptions {
        fps: args.fps,
        cameras: args.cameras.clone(),
        layout: None,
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

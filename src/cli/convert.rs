//! `ropa convert --in IN --out OUT [--to FORMAT] [--config TASK.toml] [--force]` converts one episode
//! between any two of ropa's formats without augmenting: `mcap` (a `.mcap` file), `rlbench` (an
//! RLBench / PerAct2 episode folder) and `aloha-hdf5` (an ACT / ALOHA `.hdf5` file). The input's
//! format is read off it; the output's is `--to`, else `--out`'s extension (`.mcap`, `.hdf5` / `.h5`,
//! anything else a folder). Between two formats that are not MCAP the episode goes through a
//! temporary MCAP file beside `--out`, removed afterwards.
//!
//! `ropa convert --in FILE.mcap --out EPISODE_DIR --config TASK.toml [--force]`: an MCAP episode as an
//! RLBench / PerAct2 episode folder ([`crate::pipeline::to_rlbench`]).
//!
//! `ropa convert --in FILE.mcap --out FILE.hdf5 --config TASK.toml [--jpeg-quality Q]`: an MCAP
//! episode as an ACT / ALOHA HDF5 episode ([`crate::pipeline::to_aloha`]); the calibration tables that
//! read it back are printed. `ropa convert --in FILE.hdf5 --out FILE.mcap --config TASK.toml`: the
//! reverse, with the task's `[dataset]` arm order, JPEG channels and `[dataset.cameras.*]`.
//!
//! `ropa convert --in EPISODE_DIR --out FILE.mcap [--fps 20] [--cameras a,b] [--force]`: an RLBench /
//! PerAct2 episode folder as a ROS 2 MCAP episode that every other command reads (`ropa augment`,
//! `contacts`, `render-skeleton`). Arms become `left_panda_joint1…7` / `right_…` with efforts from
//! `joint_forces`, the gripper the travel of `panda_finger_joint1` (`[rig.*] gripper = { driver =
//! "franka_finger_m" }`), each fixed camera `/<cam>/rgb` (rgb8), `/<cam>/depth` (32FC1 metres) and
//! `/<cam>/camera_info` with its pose in `/tf_static`; wrist cameras move and are left out. The
//! output is written atomically and never replaces a file without `--force`.

use std::path::{Path, PathBuf};

use crate::dataset::aloha;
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
    /// The output format: mcap, rlbench or aloha-hdf5 (default: from --out's extension).
    #[arg(long)]
    pub to: Option<String>,
    /// aloha-hdf5 output: the frames as JPEG rows of this quality (ALOHA's recorder: 50); default raw.
    #[arg(long)]
    pub jpeg_quality: Option<u8>,
    /// LeRobot input: the episode (its episode_index) to convert; without it every episode is
    /// written into the folder --out as episode_<index:06>.mcap.
    #[arg(long)]
    pub episode: Option<i64>,
    /// LeRobot output: the frames as PNG in the data files (LeRobot's image mode) instead of AV1 video.
    #[arg(long)]
    pub image_mode: bool,
}

/// The formats `ropa convert` reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Mcap,
    Rlbench,
    Aloha,
    Lerobot,
}

impl Format {
    fn name(self) -> &'static str {
        match self {
            Format::Mcap => "mcap",
            Format::Rlbench => "rlbench",
            Format::Aloha => "aloha-hdf5",
            Format::Lerobot => "lerobot",
        }
    }

    fn of_input(path: &Path) -> Format {
        if crate::dataset::lerobot::is_dataset(path) {
            Format::Lerobot
        } else if path.is_dir() {
            Format::Rlbench
        } else if aloha::is_hdf5(path) || path.extension().is_some_and(|x| x == "hdf5" || x == "h5")
        {
            // by its signature, or by its name (then its reader says what it is not)
            Format::Aloha
        } else {
            Format::Mcap
        }
    }

    fn of_output(args: &ConvertArgs) -> anyhow::Result<Format> {
        match args.to.as_deref() {
            Some("mcap") => Ok(Format::Mcap),
            Some("rlbench") => Ok(Format::Rlbench),
            Some("aloha-hdf5") => Ok(Format::Aloha),
            Some("lerobot") => Ok(Format::Lerobot),
            Some(other) => Err(UsageError(format!(
                "--to {other}: one of mcap, rlbench, aloha-hdf5, lerobot"
            ))
            .into()),
            None => Ok(match args.out.extension().and_then(|e| e.to_str()) {
                Some("mcap") => Format::Mcap,
                Some("hdf5" | "h5") => Format::Aloha,
                _ => Format::Rlbench,
            }),
        }
    }
}

fn task_of(args: &ConvertArgs, why: &str) -> anyhow::Result<crate::task::Task> {
    let Some(config) = &args.config else {
        return Err(UsageError(format!(
            "--in {}: {why} needs --config TASK.toml",
            args.input.display()
        ))
        .into());
    };
    crate::task::Task::load(config)
}

/// Run `ropa convert`.
pub fn run(args: &ConvertArgs) -> anyhow::Result<()> {
    if !args.input.exists() {
        return Err(UsageError(format!(
            "--in {}: no such file or folder",
            args.input.display()
        ))
        .into());
    }
    let mut from = Format::of_input(&args.input);
    if from == Format::Rlbench
        && args.to.as_deref() == Some("lerobot")
        && !rlbench::is_episode_dir(&args.input)
    {
        // a folder of MCAP episodes, written as one LeRobot dataset
        from = Format::Mcap;
    }
    // a LeRobot dataset's episodes go into a folder of MCAP files by default
    let to = if from == Format::Lerobot && args.to.is_none() && args.out.extension().is_none() {
        Format::Mcap
    } else {
        Format::of_output(args)?
    };
    if from == Format::Lerobot && to != Format::Mcap && args.episode.is_none() {
        return Err(UsageError(format!(
            "--in {}: converting a LeRobot episode to {} needs --episode N",
            args.input.display(),
            to.name()
        ))
        .into());
    }
    if from == to {
        return Err(UsageError(format!(
            "--in {} is already {}: nothing to convert (--to names the output format)",
            args.input.display(),
            from.name()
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
    if from != Format::Mcap && to != Format::Mcap {
        // through a temporary MCAP episode beside --out
        let parent = args
            .out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent)?;
        let tmp = crate::task::atomic::temporary_folder(&args.out.with_extension("via-mcap"))?;
        std::fs::create_dir_all(&tmp)?;
        let mid = tmp.join("episode.mcap");
        let first = ConvertArgs {
            input: args.input.clone(),
            out: mid.clone(),
            config: args.config.clone(),
            fps: args.fps,
            cameras: args.cameras.clone(),
            force: true,
            to: Some("mcap".into()),
            jpeg_quality: None,
            episode: args.episode,
            image_mode: false,
        };
        let second = ConvertArgs {
            input: mid,
            out: args.out.clone(),
            config: args.config.clone(),
            fps: args.fps,
            cameras: None,
            force: args.force,
            to: Some(to.name().into()),
            jpeg_quality: args.jpeg_quality,
            episode: None,
            image_mode: args.image_mode,
        };
        let result =
            run_one(&first, from, Format::Mcap).and_then(|()| run_one(&second, Format::Mcap, to));
        let _ = std::fs::remove_dir_all(&tmp);
        return result;
    }
    run_one(args, from, to)
}

fn run_one(args: &ConvertArgs, from: Format, to: Format) -> anyhow::Result<()> {
    match (from, to) {
        (Format::Mcap, Format::Aloha) => {
            let task = task_of(args, "converting an MCAP episode to ACT/ALOHA HDF5")?;
            let report = crate::pipeline::to_aloha::mcap_to_aloha(
                &task,
                &args.input,
                &args.out,
                args.force,
                args.jpeg_quality,
            )?;
            println!(
                "{}: {} steps, cameras {} (ACT/ALOHA HDF5); its calibration, for the task that reads it:\n\n{}",
                report.file.display(),
                report.steps,
                report.cameras.join(", "),
                report.calibration.trim_end()
            );
            Ok(())
        }
        (Format::Aloha, Format::Mcap) => {
            let task = task_of(
                args,
                "converting an ACT/ALOHA HDF5 episode (joint names, camera calibration)",
            )?;
            let parent = args
                .out
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            std::fs::create_dir_all(parent)?;
            let out = crate::pipeline::augment::aloha::convert_one(&task, &args.out, &args.input)?;
            println!("{}: converted from {}", out.display(), args.input.display());
            Ok(())
        }
        (Format::Lerobot, Format::Mcap) => run_from_lerobot(args),
        (Format::Mcap, Format::Lerobot) => {
            let task = task_of(args, "writing a LeRobot dataset (joint names, arm order)")?;
            let inputs = if args.input.is_dir() {
                let mut v: Vec<PathBuf> = std::fs::read_dir(&args.input)?
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                    .collect();
                v.sort();
                v
            } else {
                vec![args.input.clone()]
            };
            let report = crate::pipeline::to_lerobot::mcaps_to_lerobot(
                &task,
                &inputs,
                &args.out,
                !args.image_mode,
                None,
            )?;
            println!(
                "{}: {} episodes, {} frames (LeRobot v3.0{})",
                report.root.display(),
                report.episodes,
                report.frames,
                if args.image_mode { ", image mode" } else { "" }
            );
            Ok(())
        }
        (Format::Mcap, Format::Rlbench) => run_to_rlbench(args),
        (Format::Rlbench, Format::Mcap) => run_from_rlbench(args),
        (a, b) => Err(UsageError(format!(
            "converting {} to {} directly is not there (go through MCAP)",
            a.name(),
            b.name()
        ))
        .into()),
    }
}

fn run_from_lerobot(args: &ConvertArgs) -> anyhow::Result<()> {
    let task = task_of(
        args,
        "converting a LeRobot dataset (joint names, camera calibration)",
    )?;
    let ds = crate::dataset::lerobot::Dataset::open(&args.input)
        .map_err(|e| UsageError(e.to_string()))?;
    use crate::pipeline::augment::lerobot::convert_one;
    match args.episode {
        Some(index) => {
            let parent = args
                .out
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            std::fs::create_dir_all(parent)?;
            let out = convert_one(&task, &ds, index, &args.out)?;
            println!(
                "{}: episode {index} of {}",
                out.display(),
                args.input.display()
            );
        }
        None => {
            std::fs::create_dir_all(&args.out)?;
            for e in &ds.episodes {
                let target = args.out.join(format!("episode_{:06}.mcap", e.index));
                if target.exists() && !args.force {
                    return Err(UsageError(format!(
                        "{} exists: pass --force to replace it",
                        target.display()
                    ))
                    .into());
                }
                convert_one(&task, &ds, e.index, &target)?;
            }
            println!(
                "{}: {} episodes of {}",
                args.out.display(),
                ds.episodes.len(),
                args.input.display()
            );
        }
    }
    Ok(())
}

fn run_to_rlbench(args: &ConvertArgs) -> anyhow::Result<()> {
    {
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
        Ok(())
    }
}

fn run_from_rlbench(args: &ConvertArgs) -> anyhow::Result<()> {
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
        ..EpisodeOptions::default()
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

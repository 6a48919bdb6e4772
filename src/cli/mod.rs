//! Command-line interface: raw flags (clap) are kept apart from the validated run configuration;
//! each subcommand lives in its own file and returns `anyhow::Result`, and [`main`] maps the outcome
//! to the exit codes documented in README.md.
//!
//! Exit codes: 0 success; 1 the job failed (unreachable pose, I/O error, bad episode in a batch);
//! 2 bad usage or configuration (unknown flag, malformed list, invalid config field).

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub mod augment;
pub mod contacts;
pub mod convert;
pub mod copy;
pub mod demo;
pub mod eval;
pub mod inspect;
pub mod merge;
pub mod render_skeleton;
pub mod robot;
pub mod scene;
pub mod slurm;
pub mod train;

/// Exit code: the job failed.
pub const EXIT_FAILURE: u8 = 1;
/// Exit code: bad usage or configuration.
pub const EXIT_USAGE: u8 = 2;

pub use crate::task::{error_chain, UsageError};

#[derive(Debug, Parser)]
#[command(
    name = "ropa",
    version,
    about = "Synthetic robot pose generation for RGB-D bimanual data augmentation"
)]
struct Cli {
    /// Log filter (RUST_LOG syntax), e.g. `info` or `ropa=debug`.
    #[arg(long, global = true, default_value = "warn", env = "ROPA_LOG")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Augment a dataset: perturb every k-th state, render skeletons, synthesise RGB-D, write MCAP.
    Augment(augment::AugmentArgs),
    /// Write (and with --submit submit) a Slurm job array of `ropa augment --shard` tasks and their merge.
    Slurm(slurm::SlurmArgs),
    /// Join the outputs of `ropa augment --shard I/N` runs into what one run writes.
    Merge(merge::MergeArgs),
    /// Quality of an augmented demo dataset against the truth (pose IoU, PSNR, SSIM, depth, contact F1).
    Eval(eval::EvalArgs),
    /// Robot model checks: forward kinematics, inverse kinematics, inverse dynamics, rig check.
    #[command(subcommand)]
    Robot(robot::RobotCommand),
    /// Train the pose-conditioned ControlNet (or the concat UNet) from a TOML config.
    TrainControlnet(train::TrainArgs),
    /// Export a task's episodes as training pairs (images, skeletons, depth, goal) for ropa_synth.
    ExportPairs(train::ExportArgs),
    /// Describe an MCAP file (topics, counts, duration, cameras, joints, goal; damage) or an RLBench / PerAct2 episode folder.
    Inspect(inspect::InspectArgs),
    /// Render the skeleton of the recorded joint state at one step, at the episode's camera calibration.
    RenderSkeleton(render_skeleton::RenderSkeletonArgs),
    /// The scene geometry of an episode: the robot's mesh render (labels, depth, normals) and the robot-free plate.
    #[command(subcommand)]
    Scene(scene::SceneCommand),
    /// Per-step contact flags of each arm from joint-torque residuals.
    Contacts(contacts::ContactsArgs),
    /// Generate the synthetic demo dataset with ground truth (or `render-truth` at other joints).
    DemoData(demo::DemoArgs),
    /// Write an RLBench / PerAct2 episode folder as an MCAP episode.
    Convert(convert::ConvertArgs),
    /// Read an episode and write it back with ropa's writer (interop tests, debugging).
    #[command(hide = true)]
    EpisodeCopy(copy::CopyArgs),
}

/// Parse the process arguments, run the subcommand and return the exit code.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            // clap prints help/version on stdout (exit 0) and usage errors on stderr (exit 2)
            let code = err.exit_code();
            let _ = err.print();
            return ExitCode::from(u8::try_from(code).unwrap_or(EXIT_USAGE));
        }
    };
    if let Err(e) = init_logging(&cli.log) {
        eprintln!("error: {e}");
        return ExitCode::from(EXIT_USAGE);
    }
    private_runtime_dir();
    let result: anyhow::Result<()> = match cli.command {
        Command::Augment(args) => augment::run(&args),
        Command::Merge(args) => merge::run(&args),
        Command::Slurm(args) => slurm::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Robot(cmd) => robot::run(cmd),
        Command::TrainControlnet(args) => train::run(&args),
        Command::ExportPairs(args) => train::run_export(&args),
        Command::Inspect(args) => inspect::run(&args),
        Command::EpisodeCopy(args) => copy::run(&args),
        Command::Convert(args) => convert::run(&args),
        Command::RenderSkeleton(args) => render_skeleton::run(&args),
        Command::Contacts(args) => contacts::run(&args),
        Command::Scene(cmd) => scene::run(cmd),
        Command::DemoData(args) => demo::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", error_chain(&err));
            if err.chain().any(|cause| cause.is::<UsageError>()) {
                ExitCode::from(EXIT_USAGE)
            } else {
                ExitCode::from(EXIT_FAILURE)
            }
        }
    }
}

/// Mesa's Vulkan and EGL drivers print `error: XDG_RUNTIME_DIR is invalid or not set in the
/// environment.` on stderr when the variable does not name a directory — a line that reads like one
/// of ropa's errors although nothing failed. Before any thread starts, point it at a private directory
/// of ours (`$TMPDIR/ropa-runtime-<uid>`, mode 0700) when it is unset or not a directory.
fn private_runtime_dir() {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let usable = std::env::var_os("XDG_RUNTIME_DIR")
        .filter(|v| !v.is_empty())
        .is_some_and(|v| std::path::Path::new(&v).is_dir());
    if usable {
        return;
    }
    let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("ropa-runtime-{uid}"));
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    let ours = std::fs::symlink_metadata(&dir)
        .is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0);
    if ours {
        // edition 2021: safe; no other thread exists yet
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
}

fn init_logging(filter: &str) -> Result<(), UsageError> {
    let filter = tracing_subscriber::EnvFilter::try_new(filter).map_err(|e| {
        UsageError(format!(
            "--log {filter:?}: not a log filter ({e}); e.g. warn, info or ropa=debug"
        ))
    })?;
    // colours only on a terminal: a pipe or a log file gets plain text
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .try_init();
    Ok(())
}

/// Parse a comma-separated list of finite numbers (`--q=-0.3,1.2` or `--q -0.3,1.2`); `what` names
/// the flag in the error.
pub fn parse_list(what: &str, text: &str) -> Result<Vec<f64>, UsageError> {
    text.split(',')
        .map(|item| {
            let item = item.trim();
            match item.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                Ok(v) => Err(UsageError(format!(
                    "{what}: value {v} is not finite (in {text:?})"
                ))),
                Err(_) => Err(UsageError(format!(
                    "{what}: {item:?} is not a number (in {text:?})"
                ))),
            }
        })
        .collect()
}

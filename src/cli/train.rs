//! `ropa train-controlnet --config TRAIN.toml --out DIR [--max-steps N] [--resume]`: trains the
//! ControlNet (or the concat UNet) by running `ropa_synth.train` in the embedded interpreter
//! ([`crate::synth::train`]). Flags are checked here; the TOML is validated by the Python script
//! before any work starts, and its `ConfigError` maps to exit code 2.

use std::path::PathBuf;

use anyhow::Context;

use super::UsageError;
use crate::synth;

/// Raw flags of `train-controlnet`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Training configuration (TOML: [model], [data], [train]).
    #[arg(long)]
    pub config: PathBuf,
    /// Output directory (loss.csv, checkpoints/, validation/, the trained model).
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after this many optimizer steps in total.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Continue from the newest checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
}

/// Validate the flags and train.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    if !args.config.is_file() {
        return Err(
            UsageError(format!("--config: {} is not a file", args.config.display())).into(),
        );
    }
    if args.max_steps == Some(0) {
        return Err(UsageError("--max-steps: expected >= 1, got 0".to_string()).into());
    }
    if args.out.exists() && !args.out.is_dir() {
        return Err(UsageError(format!(
            "--out: {} exists and is not a directory",
            args.out.display()
        ))
        .into());
    }
    match synth::train(&args.config, &args.out, args.max_steps, args.resume) {
        Ok(out) => {
            println!("trained model written to {}", out.display());
            Ok(())
        }
        Err(err) if matches!(err.python_kind(), Some("ConfigError")) => {
            Err(anyhow::Error::new(UsageError(err.to_string())))
        }
        Err(err) => Err(err).context(format!(
            "train-controlnet --config {}",
            args.config.display()
        )),
    }
}

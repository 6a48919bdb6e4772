//! `ropa eval --config TASK.toml --augmented DIR [--json]`: quality of an augmented `ropa demo-data`
//! dataset against the truth ([`crate::pipeline::eval`]).

use std::path::PathBuf;

use super::config::Task;
use super::UsageError;
use crate::pipeline::eval::evaluate;

/// Flags of `ropa eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The task config the dataset was augmented with.
    #[arg(long)]
    pub config: PathBuf,
    /// The output directory of `ropa augment`.
    #[arg(long)]
    pub augmented: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Run `ropa eval`.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let task = Task::load(&args.config)?;
    if !args.augmented.join("manifest.json").is_file() {
        return Err(UsageError(format!(
            "--augmented {}: no manifest.json (not an output of ropa augment)",
            args.augmented.display()
        ))
        .into());
    }
    let r = evaluate(&task, &args.augmented)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!("{} replaced states, {} images", r.states, r.images);
    println!("                     synthesised  copied source  blurred source");
    println!(
        "pose IoU             {:>11.3}  {:>13.3}",
        r.synth_pose_iou, r.baseline_pose_iou
    );
    println!(
        "PSNR robot (dB)      {:>11.2}  {:>13.2}  {:>14.2}",
        r.synth_psnr_robot_db, r.baseline_psnr_robot_db, r.blur_psnr_robot_db
    );
    println!(
        "PSNR image (dB)      {:>11.2}  {:>13.2}  {:>14.2}",
        r.synth_psnr_db, r.baseline_psnr_db, r.blur_psnr_db
    );
    println!(
        "SSIM                 {:>11.3}  {:>13.3}",
        r.synth_ssim, r.baseline_ssim
    );
    match (r.depth_mae_m, r.baseline_depth_mae_m) {
        (Some(d), Some(b)) => println!("depth MAE (m)        {d:>11.4}  {b:>13.4}"),
        _ => println!("depth MAE (m)        not synthesised"),
    }
    match r.contact_f1 {
        Some(f) => println!("contact F1           {f:.3}"),
        None => println!("contact F1           no truth sidecars"),
    }
    println!(
        "constraints ok       {:.1} %",
        100.0 * r.constraints_ok_fraction
    );
    for f in &r.constraint_failures {
        println!("  constraint failure: {f}");
    }
    if r.constraints_ok_fraction < 1.0 {
        anyhow::bail!(
            "{} replaced state(s) fail their constraints",
            r.constraint_failures.len()
        );
    }
    Ok(())
}

//! `ropa demo-data --out DIR [--episodes N] [--steps T] [--cameras 1|4] [--size PX] [--seed S]`:
//! generate the synthetic demo dataset; `ropa demo-data render-truth --episode FILE.mcap --step N
//! --q-left … --q-right … --out OUT.png [--depth OUT.npy]`: render what the camera(s) would see at
//! other joints (several cameras are tiled side by side in the PNG, in scene order).

use std::path::PathBuf;

use anyhow::Context;

use super::{parse_list, UsageError};
use crate::demo::{self, DemoOptions};
use crate::render::RenderContext;

/// Flags of `ropa demo-data`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct DemoArgs {
    /// Output directory (created; a directory that already holds episodes is refused without --force).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Replace the episodes, truth files and task.toml an earlier run left in --out.
    #[arg(long)]
    pub force: bool,
    /// Episodes.
    #[arg(long, default_value_t = 4)]
    pub episodes: usize,
    /// Steps per episode (10 Hz).
    #[arg(long, default_value_t = 120)]
    pub steps: usize,
    /// Cameras: 1 (front) or 4 (front, left, right, top).
    #[arg(long, default_value_t = 1)]
    pub cameras: usize,
    /// Image width (and height, unless --height is given), px.
    #[arg(long, default_value_t = 128)]
    pub size: u32,
    /// Image height, px (default: --size, square images).
    #[arg(long)]
    pub height: Option<u32>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(subcommand)]
    pub command: Option<DemoCommand>,
}

/// Subcommands of `ropa demo-data`.
#[derive(Debug, clap::Subcommand)]
pub enum DemoCommand {
    /// Render the true image of a demo episode's step at other joint positions.
    RenderTruth(RenderTruthArgs),
}

/// Flags of `ropa demo-data render-truth`.
#[derive(Debug, clap::Args)]
pub struct RenderTruthArgs {
    /// The episode (made by `ropa demo-data`).
    #[arg(long)]
    pub episode: PathBuf,
    /// Step index.
    #[arg(long)]
    pub step: usize,
    /// Left joints, comma-separated (6, or 7 with the gripper opening in m).
    #[arg(long, allow_hyphen_values = true)]
    pub q_left: String,
    /// Right joints, comma-separated.
    #[arg(long, allow_hyphen_values = true)]
    pub q_right: String,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Optional depth output (`.npy`, float32 metres, NaN = background).
    #[arg(long)]
    pub depth: Option<PathBuf>,
}

/// Run `ropa demo-data`.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    if let Some(DemoCommand::RenderTruth(rt)) = &args.command {
        return render_truth(rt);
    }
    let out = args
        .out
        .as_ref()
        .ok_or_else(|| UsageError("demo-data: --out DIR is required".into()))?;
    let options = DemoOptions {
        episodes: args.episodes,
        steps: args.steps,
        cameras: args.cameras,
        size: args.size,
        height: args.height,
        seed: args.seed,
        ..DemoOptions::default()
    };
    options.validate().map_err(|e| UsageError(e.to_string()))?;
    if !args.force {
        if let Ok(entries) = std::fs::read_dir(out) {
            let taken: Vec<String> = entries
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| {
                    n.ends_with(".mcap")
                        || n.ends_with(".truth.json")
                        || n == "task.toml"
                        || n == "ur5.urdf"
                        || n == crate::demo::DEMO_URDF_NAME
                })
                .collect();
            if let Some(first) = taken.first() {
                return Err(UsageError(format!(
                    "--out {} already holds a dataset ({first}{}): pass --force to replace it, or choose another --out",
                    out.display(),
                    if taken.len() > 1 { format!(" and {} more", taken.len() - 1) } else { String::new() }
                ))
                .into());
            }
        }
    }
    let start = std::time::Instant::now();
    let report = demo::write_dataset(out, &options)
        .with_context(|| format!("generating the demo data in {}", out.display()))?;
    println!(
        "wrote {} episodes ({} bytes) and {} in {:.2} s",
        report.episodes.len(),
        report.bytes,
        report.task.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn render_truth(args: &RenderTruthArgs) -> anyhow::Result<()> {
    let q_left = parse_list("--q-left", &args.q_left)?;
    let q_right = parse_list("--q-right", &args.q_right)?;
    let mut ctx = RenderContext::new().context("starting the renderer")?;
    let frames = demo::render_truth(&mut ctx, &args.episode, args.step, &q_left, &q_right)
        .with_context(|| format!("render-truth of {}", args.episode.display()))?;
    // cameras side by side
    let (w, h) = frames
        .first()
        .map(|f| f.rgb.dimensions())
        .ok_or_else(|| anyhow::anyhow!("{}: the scene has no camera", args.episode.display()))?;
    let n = frames.len() as u32;
    let mut rgb = image::RgbImage::new(w * n, h);
    let mut depth = crate::episode::DepthImage {
        width: w * n,
        height: h,
        metres: vec![f32::NAN; (w * n * h) as usize],
    };
    for (c, f) in frames.iter().enumerate() {
        let c = c as u32;
        for y in 0..h {
            for x in 0..w {
                rgb.put_pixel(c * w + x, y, *f.rgb.get_pixel(x, y));
                depth.metres[(y * w * n + c * w + x) as usize] =
                    f.depth.metres[(y * w + x) as usize];
            }
        }
    }
    let mut png = Vec::new();
    rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .context("encoding the PNG")?;
    demo::write_atomic(&args.out, &png)?;
    if let Some(path) = &args.depth {
        demo::write_npy(path, &depth)?;
    }
    Ok(())
}

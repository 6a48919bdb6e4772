//! `ropa scene render|plate`: the scene-geometry stage's view of an episode as files
//! ([`crate::pipeline::scene_tools`]): the robot's mesh render (labels, depth, normals) at a step or
//! at given joints, and the robot-free plate of each fixed camera. Usage errors (exit 2): a step out
//! of range, joint vectors of the wrong length, an episode without a fixed camera.

use std::path::PathBuf;

use crate::task::{Task, UsageError};

/// `ropa scene …`.
#[derive(Debug, clap::Subcommand)]
pub enum SceneCommand {
    /// The robot's mesh render at the episode's calibration: per camera CAM_label.png (16-bit labels
    /// per arm and link), CAM_depth.npy (metres, NaN off the robot), CAM_normal.png.
    Render(RenderArgs),
    /// The robot-free plate of each fixed camera: CAM_plate.png, CAM_plate_depth.npy,
    /// CAM_plate_free.png (free frames per pixel), CAM_plate_agreement.npy.
    Plate(PlateArgs),
}

/// Flags of `ropa scene render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The task config (rig with URDF visuals, episode topics).
    #[arg(long)]
    pub config: PathBuf,
    /// The episode (MCAP).
    #[arg(long)]
    pub episode: PathBuf,
    /// Step index (0-based): its recorded joints, and where mounted cameras are.
    #[arg(long, default_value_t = 0)]
    pub step: usize,
    /// The left arm's model joints instead (comma-separated, the model's full q).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        requires = "q_right"
    )]
    pub q_left: Option<Vec<f64>>,
    /// The right arm's model joints instead.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        requires = "q_left"
    )]
    pub q_right: Option<Vec<f64>>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// Flags of `ropa scene plate`.
#[derive(Debug, clap::Args)]
pub struct PlateArgs {
    /// The task config (rig with URDF visuals, episode topics, [scene]).
    #[arg(long)]
    pub config: PathBuf,
    /// The episode (MCAP).
    #[arg(long)]
    pub episode: PathBuf,
    /// The plate as the scene is at this step (default: the median of every free frame).
    #[arg(long)]
    pub step: Option<usize>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// Run `ropa scene …`.
pub fn run(cmd: SceneCommand) -> anyhow::Result<()> {
    let written = match cmd {
        SceneCommand::Render(a) => {
            let task = Task::load(&a.config)?;
            let q = match (a.q_left, a.q_right) {
                (Some(l), Some(r)) => Some([l, r]),
                (None, None) => None,
                _ => return Err(UsageError("give both --q-left and --q-right".into()).into()),
            };
            crate::pipeline::scene_tools::render(&task, &a.episode, a.step, q, &a.out)?
        }
        SceneCommand::Plate(a) => {
            let task = Task::load(&a.config)?;
            crate::pipeline::scene_tools::plate(&task, &a.episode, a.step, &a.out)?
        }
    };
    for f in written {
        println!("wrote {}", f.display());
    }
    Ok(())
}

//! `ropa robot check --config TASK.toml --episode FILE`: the whole task against one episode, with the
//! checks every job makes before it starts — topics and schemas, camera calibration and poses, the
//! views (tiling), the arms' bases (bag or config), every recorded joint name of the first step, and the
//! gripper map (a recorded value far outside open..closed means the driver or the values are wrong).

use std::path::Path;

use anyhow::Context;
use serde::Serialize;

use crate::episode::EpisodeReader;
use crate::pipeline::views::Views;
use crate::robot::rig::{Rig, Side};
use crate::task::{Task, UsageError};

/// What the check found (printed as JSON).
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeCheck {
    pub episode: String,
    pub steps: usize,
    pub cameras: Vec<String>,
    pub views: Vec<String>,
    /// Per arm: `bag` (from /tf_static) or `config`.
    pub bases: [String; 2],
    /// Range (least, most) of each arm's recorded gripper as an opening fraction (1 open, 0 closed).
    pub gripper_fraction: [Option<(f64, f64)>; 2],
}

/// Check `task` against the episode `file` (errors name the field, topic or camera at fault); also
/// returns the rig as placed for the episode.
pub fn check_episode(task: &Task, file: &Path) -> anyhow::Result<(EpisodeCheck, Rig)> {
    let reader = EpisodeReader::open(file, &task.file.episode)
        .with_context(|| format!("reading {}", file.display()))?;
    let meta = reader.meta().clone();
    let views = Views::of(task, &meta, file)?;
    let world = &task.file.episode.world_frame;
    let bases = Side::BOTH.map(|side| {
        let arm = task.rig.arm(side);
        if meta.world_from(world, &arm.base_frame).is_ok() {
            "bag".to_string()
        } else {
            "config".to_string()
        }
    });
    // every step's joints (a joints-only read): names, and the gripper map over the whole episode
    let joints = EpisodeReader::open_joints(file, &task.file.episode)?;
    let mut fractions: [Option<(f64, f64)>; 2] = [None, None];
    for (t, step) in joints.steps()?.enumerate() {
        let step = step.with_context(|| format!("reading step {t} of {}", file.display()))?;
        for (i, side) in Side::BOTH.into_iter().enumerate() {
            task.joints.state_q(side, &step)?;
            task.joints.action_q(side, &step)?;
            let recorded = match side {
                Side::Left => step.left.gripper_position,
                Side::Right => step.right.gripper_position,
            };
            let Some(f) = task.joints.gripper_fraction(side, recorded) else {
                continue;
            };
            if !(-0.05..=1.05).contains(&f) {
                return Err(UsageError(format!(
                    "rig.{s}.gripper: at step {t} of {} the recorded gripper value {recorded} is an opening fraction of {f:.3}, far outside 0 (closed) .. 1 (open): check the driver or recorded_open / recorded_closed",
                    file.display(),
                    s = side.name()
                ))
                .into());
            }
            let r = fractions[i].get_or_insert((f, f));
            *r = (r.0.min(f), r.1.max(f));
        }
    }
    let check = EpisodeCheck {
        episode: file.display().to_string(),
        steps: reader.report().steps,
        cameras: meta.cameras.iter().map(|c| c.name.clone()).collect(),
        views: views.view_names(),
        bases,
        gripper_fraction: fractions,
    };
    Ok((check, views.rig))
}

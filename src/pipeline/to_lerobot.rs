//! MCAP episodes as a LeRobot v3.0 dataset (`ropa convert --in FILE.mcap|DIR --out DATASET_DIR --to
//! lerobot --config TASK.toml [--image-mode]`), through [`crate::dataset::lerobot_writer`]: per step the
//! state and action vectors named by the task's `[episode]` names (each arm's joints, then its
//! gripper, in `[dataset] arm_order`), `observation.effort` when every step records efforts (the
//! grippers' as 0), each camera as `observation.images.<cam>` (AV1 video, or PNG with `--image-mode`),
//! the episode's language goal as its task; with `[output] lerobot_depth = true` each camera's depth
//! as `observation.images.<cam>_depth` in LeRobot ≥ 0.6's format. The dataset is built in a temporary folder beside the
//! target and renamed into place; an existing folder is never replaced.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::dataset::aloha::ArmOrder;
use crate::dataset::lerobot_writer::{DatasetWriter, WriteOptions};
use crate::episode::{ArmState, EpisodeReader, Step};
use crate::task::{Task, UsageError};

/// What was written.
#[derive(Debug, Clone)]
pub struct DatasetReport {
    pub root: PathBuf,
    pub episodes: usize,
    pub frames: usize,
}

/// The names of the vector values, in the order written.
pub fn value_names(task: &Task, order: ArmOrder) -> Vec<String> {
    let e = &task.file.episode;
    let left: Vec<String> = e
        .left_joints
        .iter()
        .cloned()
        .chain([e.left_gripper_joint.clone()])
        .collect();
    let right: Vec<String> = e
        .right_joints
        .iter()
        .cloned()
        .chain([e.right_gripper_joint.clone()])
        .collect();
    match order {
        ArmOrder::LeftRight => left.into_iter().chain(right).collect(),
        ArmOrder::RightLeft => right.into_iter().chain(left).collect(),
    }
}

/// A step's state, action and effort rows in the written order.
pub fn rows_of(step: &Step, order: ArmOrder) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let arm = |a: &ArmState| {
        let mut q = a.positions.clone();
        q.push(a.gripper_position);
        let mut c = a.action.joint_positions.clone();
        c.push(a.action.gripper);
        let mut e = a.efforts.clone();
        e.push(0.0);
        (q, c, e)
    };
    let (l, r) = (arm(&step.left), arm(&step.right));
    let (first, second) = match order {
        ArmOrder::LeftRight => (l, r),
        ArmOrder::RightLeft => (r, l),
    };
    (
        first.0.into_iter().chain(second.0).collect(),
        first.1.into_iter().chain(second.1).collect(),
        first.2.into_iter().chain(second.2).collect(),
    )
}

/// Writes the MCAP episodes `inputs` (in order) as the dataset `out`; `replaced[i]` marks episode
/// `i`'s replaced steps when the provenance column is written.
pub fn mcaps_to_lerobot(
    task: &Task,
    inputs: &[PathBuf],
    out: &Path,
    video: bool,
    replaced: Option<&[Vec<bool>]>,
) -> anyhow::Result<DatasetReport> {
    if out.exists() {
        return Err(UsageError(format!(
            "--out {} exists: ropa writes a LeRobot dataset into a new folder only",
            out.display()
        ))
        .into());
    }
    let Some(first) = inputs.first() else {
        return Err(UsageError("no episodes to write".into()).into());
    };
    let config = &task.file.episode;
    let meta0 = EpisodeReader::open_joints(first, config)
        .with_context(|| format!("reading {}", first.display()))?
        .meta()
        .clone();
    let order = task
        .file
        .dataset
        .as_ref()
        .map(|d| d.arm_order)
        .unwrap_or_default();
    let cameras: Vec<(String, u32, u32)> = meta0
        .cameras
        .iter()
        .map(|c| (c.name.clone(), c.width, c.height))
        .collect();
    // efforts only when every step of every episode has them
    let mut lows = Vec::with_capacity(inputs.len());
    for input in inputs {
        let r = EpisodeReader::open_joints(input, config)
            .with_context(|| format!("reading {}", input.display()))?;
        let goal = r.meta().language_goal.clone().unwrap_or_default();
        let mut steps = Vec::new();
        for (t, s) in r.steps()?.enumerate() {
            steps.push(s.with_context(|| format!("reading step {t} of {}", input.display()))?);
        }
        lows.push((goal, steps));
    }
    let effort = lows.iter().all(|(_, s)| {
        s.iter().all(|st| {
            st.left.efforts.len() == st.left.positions.len()
                && st.right.efforts.len() == st.right.positions.len()
                && !st.left.efforts.is_empty()
        })
    });
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = crate::task::atomic::temporary_folder(out)?;
    let written = (|| -> anyhow::Result<usize> {
        let mut w = DatasetWriter::create(
            &tmp,
            cameras.clone(),
            WriteOptions {
                fps: episode_fps(&lows[0].1),
                robot_type: Some("ropa".into()),
                video,
                names: value_names(task, order),
                effort,
                provenance_column: replaced.is_some(),
                depth: task.file.output.lerobot_depth.unwrap_or(false),
                codec: task.file.output.video_codec()?,
                data_file_mb: task.file.output.data_file_mb(),
                video_file_mb: task.file.output.video_file_mb(),
            },
        )?;
        let mut frames = 0;
        for (i, (input, (goal, low))) in inputs.iter().zip(&lows).enumerate() {
            let reader = EpisodeReader::open(input, config)
                .with_context(|| format!("reading {}", input.display()))?;
            if reader.meta().cameras.len() != cameras.len() {
                anyhow::bail!(
                    "{}: {} cameras, the first episode has {}",
                    input.display(),
                    reader.meta().cameras.len(),
                    cameras.len()
                );
            }
            let mut it = reader.steps()?;
            let mut next = |t: usize| -> Result<Vec<crate::episode::CameraFrame>, String> {
                match it.next() {
                    Some(Ok(s)) => Ok(s.cameras),
                    Some(Err(e)) => Err(e.to_string()),
                    None => Err(format!("no step {t}")),
                }
            };
            let rows: Vec<_> = low.iter().map(|s| rows_of(s, order)).collect();
            let marks = replaced
                .and_then(|r| r.get(i).cloned())
                .unwrap_or_else(|| vec![false; rows.len()]);
            w.write_episode(goal, &rows, &mut next, &marks)?;
            frames += rows.len();
        }
        w.finish()?;
        Ok(frames)
    })();
    let frames = match written {
        Ok(f) => f,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    std::fs::rename(&tmp, out)
        .with_context(|| format!("moving {} to {}", tmp.display(), out.display()))?;
    Ok(DatasetReport {
        root: out.to_path_buf(),
        episodes: inputs.len(),
        frames,
    })
}

/// The episode's rate: its median step (a LeRobot dataset has one fps).
fn episode_fps(steps: &[Step]) -> f64 {
    let mut dt: Vec<f64> = steps
        .windows(2)
        .map(|w| (w[1].time_ns.saturating_sub(w[0].time_ns)) as f64 * 1e-9)
        .collect();
    dt.sort_by(|a, b| a.total_cmp(b));
    let d = dt.get(dt.len() / 2).copied().unwrap_or(0.1);
    let fps = 1.0 / d.max(1e-6);
    // the rates recorders use are whole numbers
    if (fps - fps.round()).abs() < 1e-3 {
        fps.round()
    } else {
        fps
    }
}

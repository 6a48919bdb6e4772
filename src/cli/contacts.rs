//! `ropa contacts --config TASK.toml --episode FILE.mcap [--json]`: per-step contact flags of each arm
//! from its joint-torque residuals ([`crate::contact::detect_arm`]).
//!
//! Each arm's episode joints are mapped onto its model's `q` with `task.episode_to_q`; gravity in the
//! arm's base frame is `world_from_base.rotation⁻¹ · (0, 0, −9.81)`; the monitored joints are the arm
//! chain without the gripper joint; the gripper position and command are passed as evidence when
//! `[contact] gripper_evidence` is not `off`. The gripper joint's velocity and effort are taken as 0
//! (the episode does not record them; the joint is not monitored).
//!
//! `--json` prints one object: `{"left":[0,1,…],"right":[…],"steps":N,"time_s":[…],
//! "segments":{"left":[{"first":i,"last":j,"onset_s":t,"end_s":t}],"right":[…]}}` (step indices
//! inclusive, times from the first step).

use std::path::PathBuf;

use anyhow::Context;
use nalgebra::Vector3;
use serde::Serialize;

use super::config::Task;
use super::UsageError;
use crate::contact::{detect_arm, ArmSignals, GripperEvidence};
use crate::episode::EpisodeReader;
use crate::robot::rig::Side;
use crate::robot::RobotData;

/// Flags of `ropa contacts`.
#[derive(Debug, clap::Args)]
pub struct ContactsArgs {
    /// The task config (rig, episode topics, [contact]).
    #[arg(long)]
    pub config: PathBuf,
    /// The episode (MCAP).
    #[arg(long)]
    pub episode: PathBuf,
    /// Print JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
}

/// One contact segment.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Segment {
    /// First step in contact.
    pub first: usize,
    /// Last step in contact (inclusive).
    pub last: usize,
    /// Time of the first step, s from the episode's first step.
    pub onset_s: f64,
    /// Time of the last step, s.
    pub end_s: f64,
}

/// Segments of both arms.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Segments {
    pub left: Vec<Segment>,
    pub right: Vec<Segment>,
}

/// What `ropa contacts --json` prints.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ContactsReport {
    /// Per-step flags of the left arm (0/1).
    pub left: Vec<u8>,
    /// Per-step flags of the right arm (0/1).
    pub right: Vec<u8>,
    /// Number of steps.
    pub steps: usize,
    /// Step times, s from the first step.
    pub time_s: Vec<f64>,
    /// Contact segments with onset times.
    pub segments: Segments,
}

/// Per-arm signal rows over the episode (model `q` width).
#[derive(Default)]
struct Rows {
    position: Vec<Vec<f64>>,
    velocity: Vec<Vec<f64>>,
    effort: Vec<Vec<f64>>,
    gripper: Vec<f64>,
    command: Vec<f64>,
    has_velocity: bool,
}

/// Run detection on the episode; the report is what `--json` prints.
pub fn detect(task: &Task, episode: &std::path::Path) -> anyhow::Result<ContactsReport> {
    let reader = EpisodeReader::open(episode, &task.file.episode)
        .with_context(|| format!("reading {}", episode.display()))?;
    let mut time_s = Vec::new();
    let mut rows = [Rows::default(), Rows::default()];
    for r in &mut rows {
        r.has_velocity = true;
    }
    let mut t0 = None;
    for (k, step) in reader
        .steps()
        .with_context(|| format!("reading {}", episode.display()))?
        .enumerate()
    {
        let step = step.with_context(|| format!("reading step {k} of {}", episode.display()))?;
        let t = *t0.get_or_insert(step.time_ns);
        time_s.push(step.time_ns.saturating_sub(t) as f64 * 1e-9);
        for (i, side) in Side::BOTH.into_iter().enumerate() {
            let arm = task.rig.arm(side);
            let map = &task.episode_to_q[i];
            let state = match side {
                Side::Left => &step.left,
                Side::Right => &step.right,
            };
            let n = state.positions.len();
            if n + 1 != map.len() {
                anyhow::bail!(
                    "{}: step {k}: {} arm has {n} joint positions + gripper, the config maps {}",
                    episode.display(),
                    side.name(),
                    map.len()
                );
            }
            if state.efforts.len() != n {
                return Err(UsageError(format!(
                    "{}: step {k}: the {} arm has no joint efforts ({} values for {n} joints); contact detection needs measured torques",
                    episode.display(),
                    side.name(),
                    state.efforts.len()
                ))
                .into());
            }
            let nq = arm.model.nq();
            let mut q = vec![0.0; nq];
            let mut v = vec![0.0; nq];
            let mut e = vec![0.0; nq];
            for j in 0..n {
                q[map[j]] = state.positions[j];
                e[map[j]] = state.efforts[j];
                if let Some(x) = state.velocities.get(j) {
                    v[map[j]] = *x;
                }
            }
            q[map[n]] = state.gripper_position;
            let r = &mut rows[i];
            r.has_velocity &= state.velocities.len() == n;
            r.position.push(q);
            r.velocity.push(v);
            r.effort.push(e);
            r.gripper.push(state.gripper_position);
            r.command.push(state.action.gripper);
        }
    }
    let config = &task.file.contact;
    let mut flags: [Vec<u8>; 2] = [Vec::new(), Vec::new()];
    let mut segments: [Vec<Segment>; 2] = [Vec::new(), Vec::new()];
    for (i, side) in Side::BOTH.into_iter().enumerate() {
        let arm = task.rig.arm(side);
        let r = &rows[i];
        let g = arm.world_from_base.rotation.inverse() * Vector3::new(0.0, 0.0, -9.81);
        let joints: Vec<usize> = arm
            .model
            .chain_joints()
            .iter()
            .copied()
            .filter(|j| Some(*j) != arm.gripper_joint)
            .collect();
        let signals = ArmSignals {
            arm: side.name(),
            time_s: &time_s,
            position: &r.position,
            velocity: r.has_velocity.then_some(r.velocity.as_slice()),
            effort: &r.effort,
            gripper: (config.gripper_evidence != GripperEvidence::Off)
                .then_some((r.gripper.as_slice(), r.command.as_slice())),
        };
        let mut data = RobotData::new(&arm.model);
        let result = detect_arm(
            &arm.model,
            &mut data,
            [g.x, g.y, g.z],
            &joints,
            &signals,
            config,
        )
        .with_context(|| format!("contact detection on {}", episode.display()))?;
        flags[i] = result.flags.iter().map(|&f| u8::from(f)).collect();
        segments[i] = result
            .segments
            .iter()
            .map(|&(first, last)| Segment {
                first,
                last,
                onset_s: time_s[first],
                end_s: time_s[last],
            })
            .collect();
    }
    let [left, right] = flags;
    let [seg_left, seg_right] = segments;
    Ok(ContactsReport {
        left,
        right,
        steps: time_s.len(),
        time_s,
        segments: Segments {
            left: seg_left,
            right: seg_right,
        },
    })
}

/// Run `ropa contacts`.
pub fn run(args: &ContactsArgs) -> anyhow::Result<()> {
    let task = Task::load(&args.config)?;
    let report = detect(&task, &args.episode)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).context("serialising the report")?
        );
    } else {
        print!("{}", summary(&args.episode, &report));
    }
    Ok(())
}

fn summary(episode: &std::path::Path, r: &ContactsReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let duration = r.time_s.last().copied().unwrap_or(0.0);
    let _ = writeln!(
        s,
        "{}: {} steps, {duration:.2} s",
        episode.display(),
        r.steps
    );
    for (name, flags, segs) in [
        ("left", &r.left, &r.segments.left),
        ("right", &r.right, &r.segments.right),
    ] {
        let n = flags.iter().filter(|&&f| f == 1).count();
        let _ = writeln!(
            s,
            "{name}: {} contact segment(s), {n} of {} steps in contact",
            segs.len(),
            r.steps
        );
        for seg in segs {
            let _ = writeln!(
                s,
                "  steps {}..={} (onset {:.3} s, {:.3} s long)",
                seg.first,
                seg.last,
                seg.onset_s,
                seg.end_s - seg.onset_s
            );
        }
    }
    s
}

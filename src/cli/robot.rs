//! `ropa robot …`: forward kinematics, inverse kinematics, inverse dynamics of one URDF, and a check of
//! a task config's bimanual rig. JSON on stdout, errors on stderr.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};
use serde_json::json;

use super::{parse_list, UsageError};
use crate::robot::rig::{Rig, RigConfig, Side};
use crate::robot::{
    frame_pose, pose_from_xyz_quat, quat_xyzw, rnea, solve_ik, IkOptions, Pose, RobotData,
    RobotModel,
};

/// Robot subcommands.
#[derive(Debug, Subcommand)]
pub enum RobotCommand {
    /// Pose of a frame in the URDF root frame at joint values q.
    Fk(FkArgs),
    /// Joint values that put a frame at a target pose.
    Ik(IkArgs),
    /// Joint torques by inverse dynamics (RNEA) at q, v, a.
    Rnea(RneaArgs),
    /// Load a task config's rig and check both arms (FK, IK round trip).
    Check(CheckArgs),
}

#[derive(Debug, Args)]
pub struct ModelArgs {
    /// URDF file.
    #[arg(long)]
    urdf: PathBuf,
    /// Base link (default: the URDF root).
    #[arg(long)]
    base: Option<String>,
}

#[derive(Debug, Args)]
pub struct FkArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Frame (link) whose pose is printed.
    #[arg(long)]
    tip: String,
    /// Joint values, comma-separated (all independent joints, or only those that move the tip).
    #[arg(long, allow_hyphen_values = true)]
    q: String,
}

#[derive(Debug, Args)]
pub struct IkArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Frame (link) to place.
    #[arg(long)]
    tip: String,
    /// Target pose in the base frame: x,y,z,qx,qy,qz,qw.
    #[arg(long, allow_hyphen_values = true)]
    target: String,
    /// Seed joint values (default: the neutral configuration).
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<String>,
}

#[derive(Debug, Args)]
pub struct RneaArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Joint positions.
    #[arg(long, allow_hyphen_values = true)]
    q: String,
    /// Joint velocities.
    #[arg(long, allow_hyphen_values = true)]
    v: String,
    /// Joint accelerations.
    #[arg(long, allow_hyphen_values = true)]
    a: String,
    /// Gravity vector in the base frame, m/s².
    #[arg(long, allow_hyphen_values = true, default_value = "0,0,-9.81")]
    gravity: String,
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// Task config (TOML): the whole task is validated (rig, episode mapping, grippers, cameras, …).
    #[arg(long)]
    config: PathBuf,
    /// Also check the task against this episode: topics, calibration, bases, joint names, grippers.
    #[arg(long)]
    episode: Option<PathBuf>,
}

/// Run a robot subcommand.
pub fn run(cmd: RobotCommand) -> anyhow::Result<()> {
    let out = match cmd {
        RobotCommand::Fk(args) => fk(&args)?,
        RobotCommand::Ik(args) => ik(&args)?,
        RobotCommand::Rnea(args) => rnea_cmd(&args)?,
        RobotCommand::Check(args) => check(&args)?,
    };
    println!("{out}");
    Ok(())
}

fn load(args: &ModelArgs, tip: &str) -> anyhow::Result<RobotModel> {
    RobotModel::from_urdf_file(&args.urdf, args.base.as_deref(), tip)
        .map_err(|e| UsageError(e.to_string()).into())
}

/// Expand a user joint vector: all `nq` values, or only the chain's (the others at their neutral).
fn full_q(model: &RobotModel, what: &str, values: Vec<f64>) -> anyhow::Result<Vec<f64>> {
    let chain = model.chain_joints();
    if values.len() == model.nq() {
        return Ok(values);
    }
    if values.len() == chain.len() {
        let mut q = model.neutral();
        for (&qi, v) in chain.iter().zip(values) {
            q[qi] = v;
        }
        return Ok(q);
    }
    let chain_names: Vec<&str> = chain
        .iter()
        .map(|&i| model.joint_names()[i].as_str())
        .collect();
    Err(UsageError(format!(
        "{what} has {} values: give {} (all joints: {}) or {} (the joints moving {}: {})",
        values.len(),
        model.nq(),
        model.joint_names().join(", "),
        chain.len(),
        model.frame_name(model.tip_frame()).unwrap_or("?"),
        chain_names.join(", ")
    ))
    .into())
}

fn pose_json(pose: &Pose) -> serde_json::Value {
    let m = pose.to_homogeneous();
    let rows: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect();
    let t = pose.translation.vector;
    json!({"position": [t.x, t.y, t.z], "quaternion_xyzw": quat_xyzw(pose), "matrix": rows})
}

fn fk(args: &FkArgs) -> anyhow::Result<serde_json::Value> {
    let model = load(&args.model, &args.tip)?;
    let q = full_q(&model, "--q", parse_list("--q", &args.q)?)?;
    let mut data = RobotData::new(&model);
    let pose = frame_pose(&model, &mut data, &q, model.tip_frame())
        .map_err(|e| UsageError(e.to_string()))?;
    Ok(pose_json(&pose))
}

fn ik(args: &IkArgs) -> anyhow::Result<serde_json::Value> {
    let model = load(&args.model, &args.tip)?;
    let target = parse_list("--target", &args.target)?;
    let [x, y, z, qx, qy, qz, qw] = target[..] else {
        return Err(UsageError(format!(
            "--target needs 7 values x,y,z,qx,qy,qz,qw, got {}",
            target.len()
        ))
        .into());
    };
    let target = pose_from_xyz_quat("--target", [x, y, z], [qx, qy, qz, qw])
        .map_err(|e| UsageError(e.to_string()))?;
    let seed = match &args.seed {
        Some(s) => Some(full_q(&model, "--seed", parse_list("--seed", s)?)?),
        None => None,
    };
    if let Some(seed) = &seed {
        model
            .check_limits("--seed", seed, 1e-9)
            .map_err(|e| UsageError(e.to_string()))?;
    }
    let mut data = RobotData::new(&model);
    let sol = solve_ik(
        &model,
        &mut data,
        model.tip_frame(),
        &target,
        seed.as_deref(),
        &IkOptions::default(),
    )?;
    Ok(json!({
        "q": sol.q,
        "position_error_m": sol.position_error_m,
        "rotation_error_rad": sol.rotation_error_rad,
        "iterations": sol.iterations,
        "attempts": sol.attempts,
    }))
}

fn rnea_cmd(args: &RneaArgs) -> anyhow::Result<serde_json::Value> {
    let root = root_link(&args.model.urdf)?;
    let model = load(&args.model, args.model.base.as_deref().unwrap_or(&root))?;
    let parse = |what: &str, text: &str| -> anyhow::Result<Vec<f64>> {
        let v = parse_list(what, text)?;
        model
            .check_q(what, &v)
            .map_err(|e| UsageError(e.to_string()))?;
        Ok(v)
    };
    let q = parse("--q", &args.q)?;
    let v = parse("--v", &args.v)?;
    let a = parse("--a", &args.a)?;
    let g = parse_list("--gravity", &args.gravity)?;
    let [gx, gy, gz] = g[..] else {
        return Err(UsageError(format!("--gravity needs 3 values, got {}", g.len())).into());
    };
    let mut data = RobotData::new(&model);
    let mut tau = vec![0.0; model.nq()];
    rnea(&model, &mut data, &q, &v, &a, [gx, gy, gz], &mut tau)
        .map_err(|e| UsageError(e.to_string()))?;
    Ok(json!({"tau": tau, "joint_names": model.joint_names()}))
}

/// The root link of a URDF (RNEA needs no tip; the root is always a valid frame).
fn root_link(path: &Path) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read URDF {}", path.display()))?;
    let robot = urdf_rs::read_from_string(&text)
        .map_err(|e| UsageError(format!("malformed URDF {}: {e}", path.display())))?;
    let children: std::collections::HashSet<&str> =
        robot.joints.iter().map(|j| j.child.link.as_str()).collect();
    robot
        .links
        .iter()
        .find(|l| !children.contains(l.name.as_str()))
        .map(|l| l.name.clone())
        .ok_or_else(|| UsageError(format!("invalid URDF {}: no root link", path.display())).into())
}

/// Load the `[rig]` table of a task config.
pub fn load_rig(config: &Path) -> anyhow::Result<Rig> {
    let text = std::fs::read_to_string(config)
        .map_err(|e| UsageError(format!("cannot read config {}: {e}", config.display())))?;
    let mut table: toml::Table = toml::from_str(&text)
        .map_err(|e| UsageError(format!("malformed config {}: {e}", config.display())))?;
    let rig = table
        .remove("rig")
        .ok_or_else(|| UsageError(format!("config {}: missing table [rig]", config.display())))?;
    let rig: RigConfig = rig
        .try_into()
        .map_err(|e| UsageError(format!("config {}: [rig]: {e}", config.display())))?;
    Rig::from_config(&rig, config).map_err(|e| UsageError(e.to_string()).into())
}

fn check(args: &CheckArgs) -> anyhow::Result<serde_json::Value> {
    let task = crate::task::Task::load(&args.config)?;
    let (episode, rig) = match &args.episode {
        Some(file) => {
            let (check, rig) = crate::pipeline::check::check_episode(&task, file)?;
            (Some(check), rig)
        }
        None => (None, task.rig.clone()),
    };
    let mut arms = serde_json::Map::new();
    for side in Side::BOTH {
        let arm = rig.arm(side);
        let mut data = RobotData::new(&arm.model);
        // a reachable configuration: neutral with the elbow bent
        let mut q = arm.model.neutral();
        for (qi, value) in arm
            .model
            .chain_joints()
            .iter()
            .zip([0.0, -1.2, 1.6, -1.9, -1.57, 0.0])
        {
            q[*qi] = value;
        }
        let world_from_tcp = arm.world_from_tcp(&mut data, &q)?;
        let seed: Vec<f64> = q.iter().map(|v| v + 0.1).collect();
        let seed: Vec<f64> = seed
            .iter()
            .zip(arm.model.limits())
            .map(|(v, l)| v.clamp(l.lower, l.upper))
            .collect();
        let sol = arm
            .solve_tcp(
                &mut data,
                &world_from_tcp,
                Some(&seed),
                &IkOptions::default(),
            )
            .with_context(|| format!("{} arm: IK round trip failed", side.name()))?;
        arms.insert(
            side.name().to_string(),
            json!({
                "urdf": arm.model.path().display().to_string(),
                "joints": arm.model.joint_names(),
                "data_joint_names": arm.data_joint_names,
                "tcp": arm.model.frame_name(arm.tcp),
                "mass_kg": arm.model.total_mass(),
                "q": q,
                "world_from_tcp": pose_json(&world_from_tcp),
                "ik_round_trip": {"position_error_m": sol.position_error_m, "rotation_error_rad": sol.rotation_error_rad, "iterations": sol.iterations},
            }),
        );
    }
    let mut d_left = RobotData::new(&rig.left.model);
    let mut d_right = RobotData::new(&rig.right.model);
    let l = rig
        .left
        .world_from_tcp(&mut d_left, &rig.left.model.neutral())?;
    let r = rig
        .right
        .world_from_tcp(&mut d_right, &rig.right.model.neutral())?;
    arms.insert(
        "tcp_distance_at_neutral_m".to_string(),
        json!((l.translation.vector - r.translation.vector).norm()),
    );
    if let Some(e) = episode {
        arms.insert("episode".to_string(), serde_json::to_value(e)?);
    }
    Ok(serde_json::Value::Object(arms))
}

//! `[dataset] format = "rlbench"`: RLBench / PerAct2 episode folders in, episode folders out.
//!
//! Before the stages run, each episode folder is converted into ropa's episode model
//! (`DIR/converted/<name>.mcap`, [`crate::dataset::rlbench::episode_layout`] with the task's own
//! `[episode]` table: its joint names, topics and cameras), and those files are the run's inputs:
//! contact, perturbation, rendering, synthesis and the MCAP outputs are exactly those of an MCAP
//! dataset. After the run every finished episode is written back in the input's layout:
//!
//! ```text
//! DIR/rlbench/<task>/<all_variations|variation<k>>/episodes/episode<N>/       the input folder, byte for byte
//! DIR/rlbench/<task>/<all_variations|variation<k>>/episodes/episode<N + M>/   its augmented copy (M = the
//!                                                                              folder's largest N + 1)
//! ```
//!
//! The augmented folder is the input folder byte for byte except, at each replaced state:
//! `low_dim_obs.pkl`'s joint positions, velocities, forces and executed joint-position action of each
//! arm (the values of the augmented MCAP's state, in the record's own dtype, written over the same
//! bytes: [`crate::dataset::rlbench::RecordFile`]), its `gripper_pose` and `gripper_matrix` moved by
//! the TCP's motion (`world_from_tip' = world_from_tcp(q') · world_from_tcp(q)⁻¹ · world_from_tip`,
//! so whatever tip frame the simulator reports keeps its offset), and each task camera's RGB and
//! depth PNG (depth in RLBench's 24-bit code at that step's near/far; invalid depth as the far code).
//! A task camera that moves (a wrist camera, `wrist_left`) is taken as mounted on the arm whose TCP
//! times one fixed mount explains its recorded poses (fitted from the record, within
//! [`MOUNT_TOLERANCE`]; else the episode is refused naming the camera): it is rendered and
//! synthesised from where the new joints put it, and its `misc` `<cam>_camera_extrinsics` moves
//! with its arm's TCP like the gripper pose. Masks, the cameras the task does not use, touch forces
//! and `task_low_dim_state` stay as recorded; `ropa_provenance.json` in the folder lists the
//! replaced steps, the fields written and what was left as recorded.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use super::output::Manifest;
use super::records::EpisodeProvenance;
use crate::dataset::rlbench::{self, ArmField, EpisodeOptions, ImageKind, RecordFile};
use crate::episode::{DepthEncoding, EpisodeReader, WriteOptions};
use crate::robot::mount::{fit_mount, fit_rigid_mount, rigid, TipFrom};
use crate::robot::rig::Side;
use crate::robot::{frame_pose, Pose, RobotData};
use crate::task::atomic::{self, Policy};
use crate::task::{Task, UsageError};

/// The folder under DIR of the converted episodes (ropa's inputs of the stages).
pub const CONVERTED: &str = "converted";
/// The folder under DIR of the episode folders written back.
pub const EXPORTED: &str = "rlbench";
/// The provenance file in each augmented episode folder.
pub const FOLDER_PROVENANCE: &str = "ropa_provenance.json";
/// Deepest folder nesting copied inside an episode folder.
const MAX_DEPTH: usize = 4;

/// One input episode folder.
#[derive(Debug, Clone)]
pub struct Source {
    /// The episode folder.
    pub dir: PathBuf,
    /// Its converted file's name (`<task>-<variation>-episode<N>.mcap`).
    pub name: String,
    /// Its folder under `DIR/rlbench/`.
    pub folder: PathBuf,
    /// `N` of `episode<N>`.
    pub number: u64,
}

/// The episode folders of the task's dataset, named; none may lie inside `out`.
pub fn sources(task: &Task, out: &Path) -> anyhow::Result<Vec<Source>> {
    let out_canon = out.canonicalize().unwrap_or_else(|_| out.to_path_buf());
    let mut list = Vec::new();
    let mut names: BTreeMap<String, PathBuf> = BTreeMap::new();
    for dir in task.episode_dirs()? {
        let dir = dir.canonicalize().unwrap_or(dir);
        if dir.starts_with(&out_canon) {
            return Err(UsageError(format!(
                "input episode {} lies inside --out {}: refusing to overwrite inputs",
                dir.display(),
                out.display()
            ))
            .into());
        }
        let (stem, folder, number) = match rlbench::layout_of(&dir) {
            Some((task_name, variation, n)) => (
                format!("{task_name}-{variation}-episode{n}"),
                PathBuf::from(task_name).join(variation).join("episodes"),
                n,
            ),
            None => {
                let file = dir.file_name().map(|n| n.to_string_lossy().into_owned());
                let Some(n) = file
                    .as_deref()
                    .and_then(|f| f.strip_prefix("episode"))
                    .and_then(|n| n.parse::<u64>().ok())
                else {
                    return Err(UsageError(format!(
                        "episode folder {}: RLBench episode folders are named episode<N>",
                        dir.display()
                    ))
                    .into());
                };
                (format!("episode{n}"), PathBuf::from("episodes"), n)
            }
        };
        let name = format!("{stem}.mcap");
        if let Some(other) = names.insert(name.clone(), dir.clone()) {
            return Err(UsageError(format!(
                "episode folders {} and {} would both be {name}",
                other.display(),
                dir.display()
            ))
            .into());
        }
        list.push(Source {
            dir,
            name,
            folder,
            number,
        });
    }
    Ok(list)
}

/// Converts every source into `DIR/converted/<name>.mcap` (atomically, replacing an earlier run's:
/// the conversion is deterministic). Per source, in order: the file, or why the folder cannot be
/// converted (a bad episode: the run reports and skips it). `Err` only when `DIR/converted` cannot
/// be made.
pub fn convert(
    task: &Task,
    out: &Path,
    sources: &[Source],
) -> anyhow::Result<Vec<Result<PathBuf, String>>> {
    convert_into(task, &out.join(CONVERTED), sources, false)
}

/// [`convert`] into the folder `dir`; with `reuse`, a converted file newer than every file of its
/// episode folder is kept.
pub fn convert_into(
    task: &Task,
    dir: &Path,
    sources: &[Source],
    reuse: bool,
) -> anyhow::Result<Vec<Result<PathBuf, String>>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    atomic::remove_stale_temporaries(dir);
    Ok(sources
        .iter()
        .map(|s| {
            let target = dir.join(&s.name);
            if reuse && newer_than_folder(&target, &s.dir) {
                return Ok(target);
            }
            convert_one(task, dir, s).map_err(|e| crate::task::error_chain(&e))
        })
        .collect())
}

/// Is `file` newer than every file in `folder` (and below it)?
fn newer_than_folder(file: &Path, folder: &Path) -> bool {
    fn newest(dir: &Path, depth: usize) -> Option<std::time::SystemTime> {
        let mut best = std::fs::metadata(dir).ok()?.modified().ok()?;
        for e in std::fs::read_dir(dir).ok()?.flatten() {
            let meta = std::fs::metadata(e.path()).ok()?;
            let t = if meta.is_dir() {
                if depth >= MAX_DEPTH {
                    return None;
                }
                newest(&e.path(), depth + 1)?
            } else {
                meta.modified().ok()?
            };
            best = best.max(t);
        }
        Some(best)
    }
    let Some(made) = std::fs::metadata(file).ok().and_then(|m| m.modified().ok()) else {
        return false;
    };
    newest(folder, 0).is_some_and(|t| made > t)
}

fn convert_one(task: &Task, dir: &Path, s: &Source) -> anyhow::Result<PathBuf> {
    let record = rlbench::read_record(&s.dir)?;
    let mut fits = Fits::default();
    fit_bases(task, &record, &mut fits);
    // a task camera that moves is taken as mounted on its arm where the record says so
    for cam in &task.file.episode.cameras {
        let key = format!("camera_{}_mount", cam.name);
        if let (Some(why), false) = (
            fits.provenance.get(&key),
            fits.mounts.contains_key(&cam.name),
        ) {
            anyhow::bail!(
                "{}: camera `{}` moves, and not as a camera mounted on an arm's TCP (within {} mm / {} mrad): {why}; leave it out of [[episode.cameras]]",
                s.dir.join("low_dim_obs.pkl").display(),
                cam.name,
                MOUNT_TOLERANCE.0 * 1e3,
                MOUNT_TOLERANCE.1 * 1e3
            );
        }
    }
    let options = EpisodeOptions {
        fps: task.rlbench_fps(),
        cameras: None,
        layout: Some(task.file.episode.clone()),
        mounts: fits.mounts.clone(),
    };
    // 32FC1 metres: the decoded depth exactly
    let write_options = WriteOptions {
        depth: DepthEncoding::Metres32,
        static_transforms: true,
        ..WriteOptions::default()
    };
    let (mut meta, config, chosen) = rlbench::episode_layout(&record, &options)?;
    meta.tf_static.extend(fits.tf_static);
    meta.provenance.extend(fits.provenance);
    let target = dir.join(&s.name);
    let policy = Policy {
        overwrite: true,
        inputs: vec![s.dir.join("low_dim_obs.pkl")],
    };
    let mut writer = atomic::create_episode(&target, &config, &meta, &write_options, &policy)?;
    for t in 0..record.steps.len() {
        writer.write_step(&rlbench::episode_step(
            &record,
            &meta,
            &chosen,
            t,
            options.fps,
        )?)?;
    }
    // a twin's own truth, when ropa wrote the folder from one: the scene record and the contact truth
    let scene = s.dir.join(rlbench::SCENE_FILE);
    if scene.is_file() {
        let text = std::fs::read_to_string(&scene)
            .with_context(|| format!("reading {}", scene.display()))?;
        let record: BTreeMap<String, String> = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a metadata record", scene.display()))?;
        writer.write_metadata(crate::demo::scene::SCENE_RECORD, record)?;
    }
    atomic::finish_episode(writer)?;
    let truth = s.dir.join(rlbench::TRUTH_FILE);
    if truth.is_file() {
        atomic::copy(&truth, &target.with_extension("truth.json"))?;
    }
    Ok(target)
}

/// The arms' bases fitted from the record's gripper poses ([`crate::robot::mount::fit_mount`]):
/// each fitted base becomes a `/tf_static` transform `world → <rig.*.base_frame>` of the converted
/// episode (so [`Task::rig_for`] takes it as a bag's base, checked against a configured one), and
/// the fit, or why there is none, goes into its provenance (`<side>_base_fit`).
fn fit_bases(task: &Task, record: &rlbench::Record, meta: &mut Fits) {
    let world = task.file.episode.world_frame.clone();
    // each arm's TCP in the world at every step, where its base is known (fitted or configured)
    let mut world_tcp: [Option<Vec<Pose>>; 2] = [None, None];
    for (i, side) in Side::BOTH.into_iter().enumerate() {
        let arm = task.rig.arm(side);
        let mut data = RobotData::new(&arm.model);
        let mut tcp = Vec::with_capacity(record.steps.len());
        let mut tip = Vec::with_capacity(record.steps.len());
        let mut problem = None;
        for (t, step) in record.steps.iter().enumerate() {
            let rec = match side {
                Side::Left => &step.left,
                Side::Right => &step.right,
            };
            let finger = rec
                .gripper_joint_positions
                .as_ref()
                .and_then(|g| g.first().copied())
                .unwrap_or(rec.gripper_open * rlbench::FINGER_OPEN_M);
            let pose = task
                .joints
                .to_q(side, &rec.joint_positions, finger, "joint_positions")
                .map_err(|e| e.to_string())
                .and_then(|q| {
                    frame_pose(&arm.model, &mut data, &q, arm.tcp).map_err(|e| e.to_string())
                });
            match pose {
                Ok(p) => {
                    tcp.push(p);
                    tip.push(rlbench::gripper_pose(&rec.gripper_pose));
                }
                Err(e) => {
                    problem = Some(format!("step {t}: {e}"));
                    break;
                }
            }
        }
        let s = side.name();
        let fitted = problem.map_or_else(|| fit_mount(&tcp, &tip), Err);
        let base = match &fitted {
            Ok(fit) => Some(fit.world_from_base),
            Err(_) => arm.base_configured.then_some(arm.world_from_base),
        };
        if tcp.len() == record.steps.len() {
            world_tcp[i] = base.map(|w| tcp.iter().map(|f| w * f).collect());
        }
        let text = match fitted {
            Ok(fit) => {
                if fit.tip == TipFrom::Assumed && !arm.base_configured {
                    eprintln!(
                        "note: {}: the {s} arm's base comes from the recorded gripper poses with their tip taken as the model's TCP (the gripper turns about fewer than two axes, so an offset tip would shift the base by that offset); set rig.{s}.world_from_base to check it",
                        record.dir.display()
                    );
                }
                let w = fit.world_from_base;
                let iso = nalgebra::Isometry3::from_parts(
                    w.translation,
                    nalgebra::UnitQuaternion::from_rotation_matrix(&w.rotation),
                );
                meta.tf_static
                    .insert(arm.base_frame.clone(), (world.clone(), iso));
                let t = fit.tcp_from_tip.translation.vector;
                format!(
                    "{} -> {} from {} recorded gripper poses: within {:.3} mm / {:.3} mrad at every step; tip {}",
                    world,
                    arm.base_frame,
                    tcp.len(),
                    fit.max_position_m * 1e3,
                    fit.max_rotation_rad * 1e3,
                    match fit.tip {
                        TipFrom::Fitted => format!(
                            "fitted: [{:.4}, {:.4}, {:.4}] m, {:.4} rad from the model's TCP",
                            t.x,
                            t.y,
                            t.z,
                            crate::robot::log3_angle(&fit.tcp_from_tip.rotation)
                        ),
                        TipFrom::Assumed => "taken as the model's TCP (the gripper turns about fewer than two axes, so a tip offset would look like a base shifted by it: check the base, or set rig.*.world_from_base)".to_string(),
                    }
                )
            }
            Err(why) => format!("none: {why}"),
        };
        meta.provenance.insert(format!("{s}_base_fit"), text);
    }
    check_wrist_cameras(record, &world_tcp, meta);
}

/// What [`fit_bases`] finds in a record, for its converted episode: the bases' `/tf_static`
/// transforms, provenance entries, and the mounts of the moving cameras that one fixed mount on an
/// arm's TCP explains (within [`MOUNT_TOLERANCE`]).
#[derive(Debug, Default)]
struct Fits {
    tf_static: BTreeMap<String, (String, nalgebra::Isometry3<f64>)>,
    provenance: BTreeMap<String, String>,
    mounts: BTreeMap<String, crate::camera::Mount>,
}

/// How far a moving camera's recorded poses may be from its arm's TCP times one fixed mount (metres,
/// radians) for it to be taken as mounted there.
const MOUNT_TOLERANCE: (f64, f64) = (2e-3, 5e-3);

/// Each moving camera (a wrist camera) against forward kinematics: its recorded pose at every step
/// should be its arm's TCP pose times one fixed mount. The arm is the one its name ends with
/// (`_left`, `_right`), else the one that explains it best. The mount and the worst disagreement go
/// into the provenance (`camera_<name>_mount`).
fn check_wrist_cameras(
    record: &rlbench::Record,
    world_tcp: &[Option<Vec<Pose>>; 2],
    meta: &mut Fits,
) {
    for (c, name) in record.cameras.iter().enumerate() {
        let first = record.steps[0].cameras[c].extrinsics;
        if record
            .steps
            .iter()
            .all(|s| (s.cameras[c].extrinsics - first).abs().max() <= 1e-9)
        {
            continue;
        }
        let recorded: Vec<Pose> = record
            .steps
            .iter()
            .map(|s| rigid(&s.cameras[c].extrinsics))
            .collect();
        let sides: Vec<(usize, Side)> = Side::BOTH
            .into_iter()
            .enumerate()
            .filter(|(_, side)| {
                let suffix = format!("_{}", side.name());
                !(name.ends_with("_left") || name.ends_with("_right")) || name.ends_with(&suffix)
            })
            .collect();
        let best = sides
            .iter()
            .filter_map(|&(i, side)| {
                let link = world_tcp[i].as_ref()?;
                fit_rigid_mount(link, &recorded).map(|fit| (side, fit))
            })
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        let text = match best {
            Some((side, (mount, dp, dr))) => {
                if dp <= MOUNT_TOLERANCE.0 && dr <= MOUNT_TOLERANCE.1 {
                    // ropa's camera has OpenCV axes: the record's pose times the intrinsics' flip
                    let k = &record.steps[0].cameras[c].intrinsics;
                    let flip = nalgebra::Matrix4::from_diagonal(&nalgebra::Vector4::new(
                        k[(0, 0)].signum(),
                        k[(1, 1)].signum(),
                        1.0,
                        1.0,
                    ));
                    let m = rigid(&(mount.to_homogeneous() * flip));
                    meta.mounts.insert(
                        name.clone(),
                        crate::camera::Mount {
                            arm: side.name().to_string(),
                            tcp_from_camera: nalgebra::Isometry3::from_parts(
                                m.translation,
                                nalgebra::UnitQuaternion::from_rotation_matrix(&m.rotation),
                            ),
                        },
                    );
                }
                // no "-0.0000" for a coordinate that rounds to zero
                let t = mount
                    .translation
                    .vector
                    .map(|x| if x.abs() < 5e-5 { 0.0 } else { x });
                format!(
                    "on the {} arm's TCP at [{:.4}, {:.4}, {:.4}] m, {:.4} rad: the recorded poses agree with forward kinematics of the recorded joints within {:.3} mm / {:.3} mrad over {} steps",
                    side.name(),
                    t.x,
                    t.y,
                    t.z,
                    crate::robot::log3_angle(&mount.rotation),
                    dp * 1e3,
                    dr * 1e3,
                    recorded.len()
                )
            }
            None => "moves, not checked: its arm's base is not known".into(),
        };
        meta.provenance.insert(format!("camera_{name}_mount"), text);
    }
}

/// What `ropa_provenance.json` says of an augmented episode folder.
#[derive(Debug, Serialize)]
struct FolderProvenance {
    /// The input episode folder.
    source: PathBuf,
    /// The augmented MCAP and the full per-state provenance, relative to DIR.
    augmented: String,
    provenance: String,
    /// The replaced steps.
    replaced_steps: Vec<usize>,
    /// What each replaced step's record and files hold now.
    written: Vec<String>,
    /// What stays as recorded at a replaced step.
    as_recorded: Vec<String>,
}

/// Writes every finished episode back as episode folders (see the module doc). Returns the
/// episodes that could not be written back, with why (the others are written).
pub fn export(
    task: &Task,
    out: &Path,
    sources: &[Source],
    manifest: &Manifest,
) -> anyhow::Result<Vec<(PathBuf, String)>> {
    let root = out.join(EXPORTED);
    // the largest N of each episodes folder: the augmented copies are numbered after it
    let mut last: BTreeMap<&Path, u64> = BTreeMap::new();
    for s in sources {
        let e = last.entry(s.folder.as_path()).or_insert(0);
        *e = (*e).max(s.number);
    }
    let mut failed = Vec::new();
    for s in sources {
        let Some(entry) = manifest
            .episodes
            .iter()
            .find(|e| e.original == format!("original/{}", s.name))
        else {
            continue; // failed or not this shard's: nothing to write back
        };
        let folder = root.join(&s.folder);
        std::fs::create_dir_all(&folder)
            .with_context(|| format!("creating {}", folder.display()))?;
        remove_stale_folders(&folder);
        let offset = last.get(s.folder.as_path()).copied().unwrap_or(0) + 1;
        let target = folder.join(format!("episode{}", s.number + offset));
        let written = write_folder(
            &s.dir,
            &folder.join(format!("episode{}", s.number)),
            &BTreeMap::new(),
        )
        .and_then(|()| augmented_files(task, out, s, entry))
        .and_then(|files| write_folder(&s.dir, &target, &files))
        .with_context(|| format!("writing {} back as {}", s.name, target.display()));
        if let Err(e) = written {
            failed.push((s.dir.clone(), crate::task::error_chain(&e)));
        }
    }
    Ok(failed)
}

/// The new bytes of an augmented folder's files, by path relative to the folder.
fn augmented_files(
    task: &Task,
    out: &Path,
    s: &Source,
    entry: &super::ManifestEpisode,
) -> anyhow::Result<BTreeMap<PathBuf, Vec<u8>>> {
    let provenance = EpisodeProvenance::read(&out.join(&entry.provenance))?;
    let replaced: BTreeMap<usize, &super::StateRecord> =
        provenance.replaced().map(|r| (r.step, r)).collect();
    let record = rlbench::read_record(&s.dir)?;
    let mut file = RecordFile::open(&s.dir)?;
    let augmented = out.join(&entry.augmented);
    let reader = EpisodeReader::open(&augmented, &task.file.episode)
        .with_context(|| format!("reading {}", augmented.display()))?;
    let rig = task.rig_for(reader.meta())?;
    let cams = reader.meta().cameras.clone();
    let mut files = BTreeMap::new();
    let mut data = [
        RobotData::new(&rig.left.model),
        RobotData::new(&rig.right.model),
    ];
    for (t, step) in reader.steps()?.enumerate() {
        let step = step?;
        let Some(state) = replaced.get(&t) else {
            continue;
        };
        if t >= record.steps.len() {
            anyhow::bail!(
                "{}: step {t} replaced, the record has {} steps",
                augmented.display(),
                record.steps.len()
            );
        }
        let new_q = task.joints.state_qs(&step)?;
        // each arm's TCP motion from the recorded state to the replaced one
        let mut motion = [Pose::identity(); 2];
        for (i, side) in Side::BOTH.into_iter().enumerate() {
            let name = side.name();
            let (arm, rec) = match side {
                Side::Left => (&step.left, &record.steps[t].left),
                Side::Right => (&step.right, &record.steps[t].right),
            };
            file.set(t, name, ArmField::JointPositions, &arm.positions)?;
            for (field, values) in [
                (ArmField::JointVelocities, &arm.velocities),
                (ArmField::JointForces, &arm.efforts),
                (ArmField::Action, &arm.action.joint_positions),
            ] {
                if file.has(t, name, field) && !values.is_empty() {
                    file.set(t, name, field, values)?;
                }
            }
            let model = rig.arm(side);
            let before = model.world_from_tcp(&mut data[i], &state.original_q[i])?;
            let after = model.world_from_tcp(&mut data[i], &new_q[i])?;
            let tip = rlbench::gripper_pose(&rec.gripper_pose);
            motion[i] = after * before.inverse();
            let moved = motion[i] * tip;
            file.set(
                t,
                name,
                ArmField::GripperPose,
                &pose_values(&moved, &rec.gripper_pose),
            )?;
            if file.has(t, name, ArmField::GripperMatrix) {
                let m = moved.to_homogeneous();
                let rows: Vec<f64> = (0..16).map(|k| m[(k / 4, k % 4)]).collect();
                file.set(t, name, ArmField::GripperMatrix, &rows)?;
            }
        }
        for (cam, frame) in cams.iter().zip(&step.cameras) {
            let c = record
                .cameras
                .iter()
                .position(|n| n == &cam.name)
                .with_context(|| format!("{}: no camera {}", s.dir.display(), cam.name))?;
            let clip = &record.steps[t].cameras[c];
            // a wrist camera moves with its arm's TCP, as the gripper pose does
            if let Some(m) = &cam.mount {
                let i = usize::from(m.arm == Side::Right.name());
                let e = motion[i].to_homogeneous() * clip.extrinsics;
                let rows: Vec<f64> = (0..16).map(|k| e[(k / 4, k % 4)]).collect();
                file.set_misc(t, &format!("{}_camera_extrinsics", cam.name), &rows)?;
            }
            for (kind, bytes) in [
                (ImageKind::Rgb, rlbench::rgb_png(&frame.rgb)),
                (
                    ImageKind::Depth,
                    rlbench::depth_png(
                        frame.depth.width,
                        frame.depth.height,
                        &frame.depth.metres,
                        clip.near,
                        clip.far,
                    ),
                ),
            ] {
                let path = rlbench::image_path(&s.dir, &cam.name, kind, t).with_context(|| {
                    format!("{}: no {kind:?} frame {t} of {}", s.dir.display(), cam.name)
                })?;
                let rel = path.strip_prefix(&s.dir).unwrap_or(&path).to_path_buf();
                files.insert(
                    rel,
                    bytes.map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
                );
            }
        }
    }
    files.insert(PathBuf::from("low_dim_obs.pkl"), file.bytes().to_vec());
    let names: Vec<String> = cams.iter().map(|c| c.name.clone()).collect();
    let others: Vec<&String> = record
        .cameras
        .iter()
        .filter(|c| !names.contains(c))
        .collect();
    let mut as_recorded = vec![
        "<cam>_mask/ frames".to_string(),
        "gripper_open, gripper_joint_positions, gripper_touch_forces, ignore_collisions".into(),
        "task_low_dim_state, misc camera intrinsics, near and far, the fixed cameras' extrinsics"
            .into(),
    ];
    if !others.is_empty() {
        as_recorded.push(format!(
            "the frames of the cameras the task does not use: {}",
            others
                .iter()
                .map(|c| c.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let mut written = vec![
        "left/right joint_positions, joint_velocities, joint_forces: the augmented state (see README, \"velocities and efforts of a replaced state\")".to_string(),
        "misc <side>_executed_demo_joint_position_action: the action label".into(),
        "left/right gripper_pose, gripper_matrix: moved with the TCP".into(),
        format!("{} rgb and depth frames: synthesised", names.join(", ")),
    ];
    for cam in cams.iter().filter(|c| c.mount.is_some()) {
        written.push(format!(
            "misc {}_camera_extrinsics: moved with the {} arm's TCP (a wrist camera)",
            cam.name,
            cam.mount.as_ref().map_or("", |m| m.arm.as_str())
        ));
    }
    let prov = FolderProvenance {
        source: s.dir.clone(),
        augmented: entry.augmented.clone(),
        provenance: entry.provenance.clone(),
        replaced_steps: replaced.keys().copied().collect(),
        written,
        as_recorded,
    };
    files.insert(
        PathBuf::from(FOLDER_PROVENANCE),
        format!("{}\n", serde_json::to_string_pretty(&prov)?).into_bytes(),
    );
    Ok(files)
}

/// A pose as RLBench's `gripper_pose`, the quaternion on the recorded one's side (`q` and `−q` are
/// the same rotation).
fn pose_values(p: &Pose, recorded: &[f64; 7]) -> Vec<f64> {
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&p.rotation);
    let mut v = [q.i, q.j, q.k, q.w];
    if v.iter()
        .zip(&recorded[3..])
        .map(|(a, b)| a * b)
        .sum::<f64>()
        < 0.0
    {
        v = v.map(|x| -x);
    }
    let t = p.translation.vector;
    vec![t.x, t.y, t.z, v[0], v[1], v[2], v[3]]
}

/// Removes ropa's temporary episode folders an interrupted run left in `folder`.
fn remove_stale_folders(folder: &Path) {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if atomic::is_ropa_temporary(&name) && e.file_type().is_ok_and(|t| t.is_dir()) {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// Writes `target` as a copy of the folder `src` in which the files `replaced` (relative paths)
/// hold new bytes and the others are copied byte for byte; built in a temporary folder beside
/// `target` and renamed into place (an earlier run's `target`, ropa's own output, is replaced).
fn write_folder(
    src: &Path,
    target: &Path,
    replaced: &BTreeMap<PathBuf, Vec<u8>>,
) -> anyhow::Result<()> {
    let parent = target.parent().unwrap_or(Path::new("."));
    let tmp = atomic::temporary_folder(target)?;
    let mut written = 0;
    copy_tree(src, &tmp, Path::new(""), replaced, 0, &mut written)?;
    let in_src = replaced.keys().filter(|k| src.join(k).is_file()).count();
    if written != in_src {
        anyhow::bail!(
            "{}: {written} of the {in_src} replaced files were written",
            src.display()
        );
    }
    for extra in replaced.keys().filter(|k| !src.join(k).exists()) {
        let path = tmp.join(extra);
        std::fs::write(&path, &replaced[extra])
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if target.exists() {
        std::fs::remove_dir_all(target)
            .with_context(|| format!("replacing {}", target.display()))?;
    }
    std::fs::rename(&tmp, target)
        .with_context(|| format!("moving {} to {}", tmp.display(), target.display()))?;
    atomic::sync_dir(parent)?;
    Ok(())
}

/// Copies the folder `src/rel` into `dst/rel`, files in `replaced` written with their new bytes
/// (counted in `written`; new files, absent from `src`, are left to the caller).
fn copy_tree(
    src: &Path,
    dst: &Path,
    rel: &Path,
    replaced: &BTreeMap<PathBuf, Vec<u8>>,
    depth: usize,
    written: &mut usize,
) -> anyhow::Result<()> {
    let from = src.join(rel);
    if depth > MAX_DEPTH {
        anyhow::bail!("{}: folders nested deeper than {MAX_DEPTH}", from.display());
    }
    let to = dst.join(rel);
    std::fs::create_dir_all(&to).with_context(|| format!("creating {}", to.display()))?;
    let mut entries: Vec<_> = std::fs::read_dir(&from)
        .with_context(|| format!("reading {}", from.display()))?
        .flatten()
        .collect();
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let r = rel.join(e.file_name());
        let meta = std::fs::metadata(e.path())
            .with_context(|| format!("reading {}", e.path().display()))?;
        if meta.is_dir() {
            copy_tree(src, dst, &r, replaced, depth + 1, written)?;
        } else if let Some(bytes) = replaced.get(&r) {
            let path = dst.join(&r);
            atomic::write(&path, bytes)?;
            *written += 1;
        } else if meta.is_file() {
            std::fs::copy(e.path(), dst.join(&r))
                .with_context(|| format!("copying {}", e.path().display()))?;
        }
    }
    Ok(())
}

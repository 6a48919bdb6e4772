//! ropa — synthetic robot pose generation for RGB-D bimanual data augmentation (ROPA, Chen, Liu,
//! Sukhatme, Seita 2025).
//!
//! Data flows one way, down this map and never back up:
//!
//! ```text
//! configs/*.toml ─► task ─► episode (MCAP in) ─► contact ─► perturb (+ robot IK) ─► render (skeleton;
//!     robot mask/depth from the URDF's meshes) ─► scene (robot-free plate, held object, composition)
//!     ─► synth (SD + ControlNet) ─► dataset writer (MCAP out, every k-th state replaced)
//! ```
//!
//! Module map (the last column is checked by `tests/module_map.rs` against every `crate::…` path in
//! each module; a module may always use itself):
//!
//! | module | owns | may import |
//! |---|---|---|
//! | [`cli`] | flags (clap) → calls; exit codes; nothing else | everything |
//! | [`pipeline`] | the jobs as one-way chains of stage files with typed records: contact stage, `ropa augment` (produce → synthesise → write, manifest, resume, shards), `ropa merge`, Slurm scripts and `--devices`, report, `ropa eval`, training-pair export, views of an episode | task, demo, dataset, contact, perturb, pose, render, scene, synth, episode, robot, camera |
//! | [`demo`] | `ropa demo-data`: synthetic bimanual episodes with known truth (motion, efforts, RGB-D, scene record), render-truth | task, pose, render, episode, robot, camera |
//! | [`task`] | the validated task config ([`task::Task`]), one [`task::JointMap`], the usage/config error type, atomic file output, seed derivation | contact, perturb, pose, scene, dataset, episode, robot |
//! | [`contact`] | torque residuals (RNEA + friction + AR) and the per-arm contact detector, its `[contact]` table | robot |
//! | [`perturb`] | seeded samplers, contact-state optimisation (clarabel projection, dual annealing), constraint checks, action labels, its `[perturb]` table | robot |
//! | [`pose`] | the bridge rig arm + joint state → [`render::ArmSkeleton`] (joint frames with z = axis, coincident joints merged, TCP, gripper), the `[skeleton]` table; the rig's link visuals (URDF meshes) uploaded and posed as labelled render parts ([`pose::geometry`]) | render, robot, camera |
//! | [`scene`] | the scene's geometry under the synthesis: robot-free plates, the held object moved, the composition of a replaced state's RGB-D by masks | render, episode, camera |
//! | [`synth`] | the only pyo3 user: embedded interpreter in the project venv, numpy batches, [`synth::SynthError`] | — |
//! | [`render`] | headless wgpu context, skeleton renderer (ropa/openpose/white), 2×2 tiling, overlay, shaded RGB + metric depth, triangle meshes, the geometry pass (labels, depth, normals), `shaders/*.wgsl` | camera |
//! | [`dataset`] | other people's formats: RLBench / PerAct2 episode folders (a pickle reader that runs no code, the typed record, in-place record edits, RLBench's 24-bit depth code, the inspection, the episode as ropa's model, the folders of a dataset) | episode, camera |
//! | [`episode`] | ROS 2 MCAP read/write, CDR messages, typed [`episode::Episode`] with a format version | camera |
//! | [`camera`] | the one camera type: pinhole intrinsics, distortion, pose (OpenCV axes), clip range | — |
//! | [`robot`] | URDF → immutable [`robot::RobotModel`]; [`robot::RobotData`] scratch; FK, Jacobians, IK, RNEA; bimanual rig; link visuals, mesh URIs and mesh files | — |
//!
//! The stages (contact, perturb, pose, render, synth) know nothing of tasks or files: the task layer
//! composes their config tables, and the jobs feed them.
//!
//! Frame conventions used everywhere: transforms are named `a_from_b` (maps coordinates in frame `b`
//! to frame `a`), points `p_in_frame`; lengths in metres, angles in radians, quaternions written
//! `[x, y, z, w]`; cameras use the OpenCV axes (x right, y down, z forward).

pub mod camera;
pub mod cli;
pub mod contact;
pub mod dataset;
pub mod demo;
pub mod episode;
pub mod perturb;
pub mod pipeline;
pub mod pose;
pub mod render;
pub mod robot;
pub mod scene;
pub mod synth;
pub mod task;

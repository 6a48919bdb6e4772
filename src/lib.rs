//! ropa — synthetic robot pose generation for RGB-D bimanual data augmentation (ROPA, Chen, Liu,
//! Sukhatme, Seita 2025).
//!
//! Data flows one way:
//!
//! ```text
//! configs/*.toml ─► cli ─► episode (MCAP in) ─► contact ─► perturb (+ robot IK) ─► render (skeleton)
//!                                                                                 ─► synth (SD + ControlNet)
//!                                                          ─► dataset writer (MCAP out, every k-th state replaced)
//! ```
//!
//! Module map (kept true as modules land):
//!
//! | module | owns | must not import |
//! |---|---|---|
//! | [`cli`] | flags (clap), validated run config, subcommands | — |
//! | [`episode`] | ROS 2 MCAP read/write, CDR messages, typed [`episode::Episode`] with a format version | render, synth |
//! | [`robot`] | URDF → immutable [`robot::RobotModel`]; [`robot::RobotData`] scratch; FK, Jacobians, IK, RNEA; bimanual rig | render, synth, episode |
//! | [`contact`] | torque residuals (RNEA + friction + AR) and the per-arm contact detector | render, synth |
//! | [`perturb`] | seeded samplers, contact-state optimisation (clarabel projection, dual annealing), constraint checks, action labels | render, synth |
//! | [`synth`] | the only pyo3 user: embedded interpreter in the project venv, numpy batches, [`synth::SynthError`] | render, episode |
//! | [`pose`] | the bridge rig arm + joint state → [`render::ArmSkeleton`] (joint frames with z = axis, coincident joints merged, TCP, gripper), the `[skeleton]` config table | episode, synth |
//! | [`demo`] | `ropa demo-data`: synthetic bimanual episodes with known truth (motion, efforts, RGB-D, scene record), render-truth | synth |
//! | [`pipeline`] | views of an episode (cameras or 2×2 tiling), training-pair export (`.npy`), `ropa augment` (producer thread → synthesis → MCAP copies, manifest, resume), report, `ropa eval` | — |
//! | [`render`] | headless wgpu context, skeleton renderer (ropa/openpose/white), 2×2 tiling, overlay, shaded RGB + metric depth, `shaders/*.wgsl` | synth, episode, robot |
//!
//! Frame conventions used everywhere: transforms are named `a_from_b` (maps coordinates in frame `b`
//! to frame `a`), points `p_in_frame`; lengths in metres, angles in radians, quaternions written
//! `[x, y, z, w]`; cameras use the OpenCV axes (x right, y down, z forward).

pub mod cli;
pub mod contact;
pub mod demo;
pub mod episode;
pub mod perturb;
pub mod pipeline;
pub mod pose;
pub mod render;
pub mod robot;
pub mod synth;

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
//!
//! Frame conventions used everywhere: transforms are named `a_from_b` (maps coordinates in frame `b`
//! to frame `a`), points `p_in_frame`; lengths in metres, angles in radians, quaternions written
//! `[x, y, z, w]`; cameras use the OpenCV axes (x right, y down, z forward).

pub mod cli;
pub mod episode;

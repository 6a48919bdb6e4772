//! Stages that join the others: views of an episode (cameras or a 2×2 tiling), training pairs
//! exported from episodes ([`export`]), the augmentation job and its scale-out ([`merge`] of shards,
//! [`cluster`]: Slurm scripts, one process per GPU), the rig check against an episode ([`check`]), and
//! the scene-geometry stage's view of an episode as files ([`scene_tools`]).

pub mod augment;
pub mod check;
pub mod cluster;
pub mod contact;
pub mod eval;
pub mod export;
pub mod merge;
pub mod npy;
pub mod report;
pub mod scene_tools;
pub mod to_aloha;
pub mod to_lerobot;
pub mod to_rlbench;
pub mod views;

pub use export::{export_pairs, ExportReport};
pub use views::Views;

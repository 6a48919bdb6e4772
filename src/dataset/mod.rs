//! Datasets in other people's formats.
//!
//! - [`rlbench`]: RLBench / PerAct2 episode folders (the paper's own benchmark data): the pickled
//!   low-dimensional record read by [`pickle`], which runs no pickle code, the per-camera PNGs and
//!   RLBench's 24-bit depth code, [`rlbench::inspect`] behind `ropa inspect EPISODE_DIR`, and the
//!   episode as ropa's model behind `ropa convert`; [`pickler`] writes pickles the reader reads (and
//!   Python unpickles into PerAct2's classes).

pub mod pickle;
pub mod pickler;
pub mod rlbench;

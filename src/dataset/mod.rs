//! Datasets in other people's formats.
//!
//! - [`rlbench`]: RLBench / PerAct2 episode folders (the paper's own benchmark data): the pickled
//!   low-dimensional record read by [`pickle`], which runs no pickle code, the per-camera PNGs and
//!   RLBench's 24-bit depth code, [`rlbench::inspect`] behind `ropa inspect EPISODE_DIR`, and the
//!   episode as ropa's model behind `ropa convert`; [`pickler`] writes pickles the reader reads (and
//!   Python unpickles into PerAct2's classes).
//! - [`aloha`]: ACT / ALOHA HDF5 episodes (`episode_<N>.hdf5`) through the HDF5 C library: read with
//!   every shape checked, the episode as ropa's model (calibration from the task config), written
//!   whole from ropa's model, and updated in place at the replaced steps of an augmented copy.
//! - [`lerobot`]: LeRobot v3.0 datasets, read: `meta/` (info, tasks, episodes), the data parquet files
//!   (record reader, no arrow) and the frames (AV1 video decoded by `ffmpeg`, or PNG in image mode);
//!   [`lerobot_writer`] writes them (parquet column writers, AV1 encoded by `ffmpeg`'s libsvtav1);
//!   [`lerobot_append`] writes an input dataset back with augmented copies appended (its files
//!   copied byte for byte, its rows value for value through [`parquet_rows`]); [`lerobot_depth`]:
//!   depth as LeRobot ≥ 0.6 stores it (12-bit log-quantised HEVC, TIFF frames).

pub mod aloha;
pub mod lerobot;
pub mod lerobot_append;
pub mod lerobot_depth;
pub mod lerobot_writer;
pub mod parquet_rows;
pub mod pickle;
pub mod pickler;
pub mod rlbench;

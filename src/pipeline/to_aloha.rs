//! An MCAP episode as an ACT / ALOHA HDF5 episode (`ropa convert --in FILE.mcap --out FILE.hdf5
//! --config TASK.toml`), the reverse of [`crate::dataset::aloha::episode_layout`]: per step both
//! arms' joints and gripper in `[dataset] arm_order` (`/observations/qpos`, `/action`, and `qvel` /
//! `effort` where the episode records them), each camera's frames raw (or JPEG rows with
//! `--jpeg-quality`) and its depth as float32 metres; written by
//! [`crate::dataset::aloha::write_episode`] into a temporary file that is renamed into place (an
//! existing file is replaced only with `--force`). The calibration, which the format cannot hold, is
//! printed as the `[dataset.cameras.*]` tables that read the file back.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::dataset::aloha::{self, JpegChannels, WriteLayout};
use crate::episode::{EpisodeReader, Step};
use crate::task::atomic::{AtomicFile, Policy};
use crate::task::{Task, UsageError};

/// What was written.
#[derive(Debug, Clone)]
pub struct FileReport {
    pub file: PathBuf,
    pub steps: usize,
    pub cameras: Vec<String>,
    /// The `[dataset.cameras.*]` tables of the episode's cameras (TOML).
    pub calibration: String,
}

/// Writes the episode `mcap` as the HDF5 episode `out`.
pub fn mcap_to_aloha(
    task: &Task,
    mcap: &Path,
    out: &Path,
    force: bool,
    jpeg_quality: Option<u8>,
) -> anyhow::Result<FileReport> {
    if out.exists() && !force {
        return Err(UsageError(format!(
            "--out {} exists: pass --force to replace it, or choose another --out",
            out.display()
        ))
        .into());
    }
    if let Some(q) = jpeg_quality {
        if !(1..=100).contains(&q) {
            return Err(UsageError(format!("--jpeg-quality {q}: 1..=100 expected")).into());
        }
    }
    let config = &task.file.episode;
    let joints = EpisodeReader::open_joints(mcap, config)
        .with_context(|| format!("reading {}", mcap.display()))?;
    let meta = joints.meta().clone();
    let mut low: Vec<Step> = Vec::new();
    for (t, s) in joints.steps()?.enumerate() {
        low.push(s.with_context(|| format!("reading step {t} of {}", mcap.display()))?);
    }
    let reader =
        EpisodeReader::open(mcap, config).with_context(|| format!("reading {}", mcap.display()))?;
    let mut steps = reader.steps()?;
    let mut frames = |t: usize| -> Result<Vec<crate::episode::CameraFrame>, String> {
        match steps.next() {
            Some(Ok(s)) => Ok(s.cameras),
            Some(Err(e)) => Err(format!("{}: {e}", mcap.display())),
            None => Err(format!("{}: no step {t}", mcap.display())),
        }
    };
    let layout = WriteLayout {
        arm_order: task.aloha_options().arm_order,
        sim: meta.provenance.get("sim").is_some_and(|s| s == "true"),
        jpeg_quality,
        jpeg_channels: JpegChannels::Bgr,
    };
    let policy = Policy {
        overwrite: force,
        inputs: vec![mcap.to_path_buf()],
    };
    let file = AtomicFile::create(out, &policy)?;
    let tmp = file.temporary().to_path_buf();
    aloha::write_episode(&tmp, &meta, &low, &mut frames, &layout)?;
    file.commit()?;
    Ok(FileReport {
        file: out.to_path_buf(),
        steps: low.len(),
        cameras: meta.cameras.iter().map(|c| c.name.clone()).collect(),
        calibration: calibration_toml(&meta.cameras),
    })
}

/// The `[dataset.cameras.<name>]` tables that give these cameras back.
pub fn calibration_toml(cameras: &[crate::camera::Camera]) -> String {
    let mut s = String::new();
    for c in cameras {
        // a mounted camera's pose is in its arm's TCP frame
        let (pose, mount) = match &c.mount {
            Some(m) => (&m.tcp_from_camera, format!("mount = {:?}\n", m.arm)),
            None => (&c.world_from_camera, String::new()),
        };
        let p = pose.translation.vector;
        let q = pose.rotation;
        s.push_str(&format!(
            "[dataset.cameras.{}]\n{mount}fx = {:?}\nfy = {:?}\ncx = {:?}\ncy = {:?}\nposition = [{:?}, {:?}, {:?}]\nquaternion_xyzw = [{:?}, {:?}, {:?}, {:?}]\nnear_m = {:?}\nfar_m = {:?}\n\n",
            c.name, c.fx, c.fy, c.cx, c.cy, p.x, p.y, p.z, q.i, q.j, q.k, q.w, c.near_m, c.far_m
        ));
    }
    s
}

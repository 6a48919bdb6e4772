//! ACT / ALOHA HDF5 episodes (`episode_<N>.hdf5`), as ACT's `record_sim_episodes.py` and ALOHA's
//! `record_episodes.py` write them, read and written through the HDF5 C library (`hdf5-metno`).
//!
//! ```text
//! /observations/qpos            (T, 2(n + 1)) float   per arm: n joints, then the gripper
//! /observations/qvel            (T, 2(n + 1)) float   optional
//! /observations/effort          (T, 2(n + 1)) float   optional (ACT's simulated episodes have none)
//! /observations/images/<cam>    (T, H, W, 3) uint8    raw RGB, or
//!                               (T, L) uint8          one JPEG per row, zero-padded to L bytes
//! /observations/depth/<cam>     (T, H, W) uint16 (mm, [dataset] depth_scale_m) or float (m); optional
//! /action                       (T, 2(n + 1)) float
//! /compress_len                 (cameras, T) float    the JPEG lengths (rows in the recorder's camera order)
//! attrs: sim (bool), compress (bool, ALOHA's recorder)
//! ```
//!
//! The arms come in `[dataset] arm_order` (ACT and ALOHA: left first); a gripper value is what the
//! recorder wrote (ACT: the normalised puppet gripper, 1 open, 0 closed; `[rig.*] gripper = { driver =
//! "aloha_normalised" }`). The format holds no camera calibration: each camera taken needs its
//! `[dataset.cameras.<name>]` table ([`CameraCalibration`]).
//!
//! JPEG rows are decoded as the ALOHA loaders decode them (`cv2.imdecode`): the recorder handed OpenCV
//! RGB arrays, which OpenCV encodes as BGR, so a row's JPEG holds the array's channels reversed
//! (`jpeg_channels = "bgr"`, the default); `"rgb"` for rows written by a standard encoder. A row's
//! length is where its JPEG ends (the last `FF D9` before the zero padding), checked against
//! `/compress_len` where a row of it matches.
//!
//! Every size is read from the file's dataspaces and bounded before anything is allocated; every error
//! names the file and the dataset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hdf5_metno as hdf5;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use ndarray::{Array2, Array3, Array4};
use serde::Deserialize;

use crate::camera::Camera;
use crate::episode::{
    ArmAction, ArmInfo, ArmState, CameraConfig, CameraFrame, DepthImage, EpisodeConfig,
    EpisodeMeta, RgbImage, Step,
};

/// The most steps an episode may hold.
pub const MAX_STEPS: usize = 1_000_000;
/// The widest state or action vector.
pub const MAX_WIDTH: usize = 256;
/// The largest image side.
pub const MAX_SIDE: usize = 16_384;
/// The longest JPEG row.
pub const MAX_JPEG_ROW: usize = 64 << 20;
/// The most cameras an episode may hold.
pub const MAX_CAMERAS: usize = 64;
/// The most episode files one dataset path may hold.
pub const MAX_EPISODES: usize = 1_000_000;
/// The JPEG quality of ALOHA's recorder (`cv2.IMWRITE_JPEG_QUALITY, 50`), used for rows ropa encodes.
pub const ALOHA_JPEG_QUALITY: u8 = 50;

/// What is wrong, in which file, and in which dataset (or attribute) of it.
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {what}", path.display(), field.as_deref().map(|f| format!(": {f}")).unwrap_or_default())]
pub struct AlohaError {
    pub path: PathBuf,
    pub field: Option<String>,
    pub what: String,
}

fn fail<T>(path: &Path, field: &str, what: impl Into<String>) -> Result<T, AlohaError> {
    Err(AlohaError {
        path: path.to_path_buf(),
        field: (!field.is_empty()).then(|| field.to_string()),
        what: what.into(),
    })
}

/// The order of the arms in the state and action vectors.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ArmOrder {
    /// Left arm first (ACT, ALOHA, LeRobot's `aloha_*`).
    #[default]
    LeftRight,
    /// Right arm first.
    RightLeft,
}

impl ArmOrder {
    /// The index (0 or 1) of the block that holds arm `left` (true) or right.
    pub fn block(self, left: bool) -> usize {
        match (self, left) {
            (ArmOrder::LeftRight, true) | (ArmOrder::RightLeft, false) => 0,
            _ => 1,
        }
    }
}

/// The channel order of the JPEG rows (see the module doc).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum JpegChannels {
    /// Written by `cv2.imencode` from RGB arrays: the JPEG holds B, G, R (ALOHA).
    #[default]
    Bgr,
    /// Written by a standard encoder from RGB.
    Rgb,
}

/// How a camera's frames are stored.
#[derive(Debug, Clone, PartialEq)]
pub enum ImageStore {
    /// `(T, H, W, 3)` uint8.
    Raw { height: usize, width: usize },
    /// `(T, L)` uint8, one zero-padded JPEG per row.
    Jpeg { padded: usize },
}

/// How a camera's depth is stored.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthStore {
    /// The dataset (`observations/depth/<cam>`).
    pub dataset: String,
    pub height: usize,
    pub width: usize,
    /// Stored as uint16 units (× `depth_scale_m`), else as float metres.
    pub integer: bool,
}

/// One camera of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraStore {
    pub name: String,
    pub store: ImageStore,
    pub depth: Option<DepthStore>,
    /// The row of `/compress_len` that matches this camera's JPEG lengths, if one does.
    pub compress_len_row: Option<usize>,
}

/// An open episode: its low-dimensional arrays in memory, its images read per step.
pub struct Episode {
    pub path: PathBuf,
    file: hdf5::File,
    pub steps: usize,
    pub qpos: Array2<f64>,
    pub qvel: Option<Array2<f64>>,
    pub effort: Option<Array2<f64>>,
    pub action: Array2<f64>,
    /// Sorted by name.
    pub cameras: Vec<CameraStore>,
    /// The `sim` attribute.
    pub sim: Option<bool>,
    /// `/compress_len`, when present.
    pub compress_len: Option<Array2<f64>>,
}

impl std::fmt::Debug for Episode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode")
            .field("path", &self.path)
            .field("steps", &self.steps)
            .field("cameras", &self.cameras)
            .finish()
    }
}

/// Is `path` an HDF5 file (by its signature)?
pub fn is_hdf5(path: &Path) -> bool {
    use std::io::Read;
    let mut sig = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut sig))
        .is_ok()
        && sig == *b"\x89HDF\r\n\x1a\n"
}

/// The episode files of a dataset path: the file itself, or the `*.hdf5` / `*.h5` files of the
/// folder sorted by the number in their name (`episode_2` before `episode_10`), then by name.
pub fn episode_files(path: &Path) -> Result<Vec<PathBuf>, AlohaError> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let entries = std::fs::read_dir(path).or_else(|e| fail(path, "", e.to_string()))?;
    let mut files: Vec<PathBuf> = Vec::new();
    for e in entries.flatten() {
        let p = e.path();
        if p.is_file() && p.extension().is_some_and(|x| x == "hdf5" || x == "h5") {
            if files.len() == MAX_EPISODES {
                return fail(path, "", format!("more than {MAX_EPISODES} episode files"));
            }
            files.push(p);
        }
    }
    if files.is_empty() {
        return fail(path, "", "no .hdf5 episode files");
    }
    files.sort_by_key(|p| (episode_number(p), p.clone()));
    Ok(files)
}

/// `N` of `episode_<N>.hdf5` (or of the last digits of the stem).
pub fn episode_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_string_lossy().into_owned();
    let digits: String = stem
        .chars()
        .rev()
        .take_while(|c| c.is_ascii_digit())
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .collect();
    digits.parse().ok()
}

fn h5<T>(path: &Path, field: &str, r: hdf5::Result<T>) -> Result<T, AlohaError> {
    r.or_else(|e| fail(path, field, e.to_string()))
}

/// A float matrix `(T, D)` read after its shape is checked.
fn read_matrix(
    path: &Path,
    file: &hdf5::File,
    field: &str,
    steps: Option<usize>,
) -> Result<Array2<f64>, AlohaError> {
    let ds = h5(path, field, file.dataset(field))?;
    let shape = ds.shape();
    if shape.len() != 2 {
        return fail(
            path,
            field,
            format!("shape {shape:?}: (steps, values) expected"),
        );
    }
    if shape[0] == 0 || shape[0] > MAX_STEPS || shape[1] == 0 || shape[1] > MAX_WIDTH {
        return fail(
            path,
            field,
            format!("shape {shape:?}: 1..={MAX_STEPS} steps of 1..={MAX_WIDTH} values expected"),
        );
    }
    if let Some(n) = steps {
        if shape[0] != n {
            return fail(
                path,
                field,
                format!("{} steps, /observations/qpos has {n}", shape[0]),
            );
        }
    }
    let dtype = h5(path, field, ds.dtype())?;
    if !dtype.is::<f32>() && !dtype.is::<f64>() {
        return fail(path, field, "not a float dataset");
    }
    let m = h5(path, field, ds.read_2d::<f64>())?;
    if let Some(((t, k), v)) = m.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return fail(path, field, format!("step {t} value {k} is {v}"));
    }
    Ok(m)
}

fn read_bool_attr(file: &hdf5::File, name: &str) -> Option<bool> {
    let a = file.attr(name).ok()?;
    a.read_scalar::<bool>()
        .ok()
        .or_else(|| a.read_scalar::<i64>().ok().map(|v| v != 0))
}

/// Where a zero-padded JPEG row ends: after its last `FF D9`.
pub fn jpeg_length(row: &[u8]) -> Option<usize> {
    let end = row.iter().rposition(|&b| b != 0)?;
    (end >= 1 && row[end - 1] == 0xFF && row[end] == 0xD9 && row.starts_with(&[0xFF, 0xD8]))
        .then_some(end + 1)
}

impl Episode {
    /// Opens and checks an episode file: every array's shape against `/observations/qpos`'s steps,
    /// every camera's store; reads the low-dimensional arrays.
    pub fn open(path: &Path) -> Result<Self, AlohaError> {
        if !path.is_file() {
            return fail(path, "", "no such file");
        }
        if !is_hdf5(path) {
            return fail(path, "", "not an HDF5 file (no HDF5 signature)");
        }
        let file = h5(path, "", hdf5::File::open(path))?;
        for required in ["observations/qpos", "action"] {
            if !file.link_exists(required) {
                return fail(
                    path,
                    &format!("/{required}"),
                    "missing (an ACT/ALOHA episode holds /observations/qpos and /action)",
                );
            }
        }
        let qpos = read_matrix(path, &file, "observations/qpos", None)?;
        let steps = qpos.nrows();
        let width = qpos.ncols();
        let optional = |name: &str| -> Result<Option<Array2<f64>>, AlohaError> {
            if !file.link_exists(name) {
                return Ok(None);
            }
            let m = read_matrix(path, &file, name, Some(steps))?;
            if m.ncols() != width {
                return fail(
                    path,
                    name,
                    format!(
                        "{} values per step, /observations/qpos has {width}",
                        m.ncols()
                    ),
                );
            }
            Ok(Some(m))
        };
        let qvel = optional("observations/qvel")?;
        let effort = optional("observations/effort")?;
        let action = read_matrix(path, &file, "action", Some(steps))?;
        if action.ncols() != width {
            return fail(
                path,
                "/action",
                format!(
                    "{} values per step, /observations/qpos has {width}",
                    action.ncols()
                ),
            );
        }
        let compress_len = if file.link_exists("compress_len") {
            let ds = h5(path, "/compress_len", file.dataset("compress_len"))?;
            let shape = ds.shape();
            if shape.len() != 2 || shape[0] > MAX_CAMERAS || shape[1] != steps {
                return fail(
                    path,
                    "/compress_len",
                    format!("shape {shape:?}: (cameras, {steps}) expected"),
                );
            }
            Some(h5(path, "/compress_len", ds.read_2d::<f64>())?)
        } else {
            None
        };
        let mut cameras = Vec::new();
        if file.link_exists("observations/images") {
            let group = h5(
                path,
                "/observations/images",
                file.group("observations/images"),
            )?;
            let mut names = h5(path, "/observations/images", group.member_names())?;
            names.sort();
            if names.len() > MAX_CAMERAS {
                return fail(
                    path,
                    "/observations/images",
                    format!("{} cameras (at most {MAX_CAMERAS})", names.len()),
                );
            }
            for name in names {
                let field = format!("observations/images/{name}");
                let ds = h5(path, &field, file.dataset(&field))?;
                let shape = ds.shape();
                let dtype = h5(path, &field, ds.dtype())?;
                if !dtype.is::<u8>() {
                    return fail(path, &field, "not a uint8 dataset");
                }
                let store = match shape.as_slice() {
                    [t, h, w, 3] if *t == steps && *h <= MAX_SIDE && *w <= MAX_SIDE && *h * *w > 0 => {
                        ImageStore::Raw {
                            height: *h,
                            width: *w,
                        }
                    }
                    [t, l] if *t == steps && *l <= MAX_JPEG_ROW && *l > 0 => {
                        ImageStore::Jpeg { padded: *l }
                    }
                    _ => {
                        return fail(
                            path,
                            &field,
                            format!(
                                "shape {shape:?}: ({steps}, H, W, 3) raw frames or ({steps}, L) JPEG rows expected"
                            ),
                        )
                    }
                };
                let depth = depth_store(path, &file, &name, steps)?;
                cameras.push(CameraStore {
                    name,
                    store,
                    depth,
                    compress_len_row: None,
                });
            }
        }
        let mut episode = Episode {
            path: path.to_path_buf(),
            file,
            steps,
            qpos,
            qvel,
            effort,
            action,
            cameras,
            sim: None,
            compress_len,
        };
        episode.sim = read_bool_attr(&episode.file, "sim");
        episode.match_compress_len()?;
        Ok(episode)
    }

    /// The arrays the episode records, of `qpos`, `qvel`, `effort`, `action`.
    pub fn recorded(&self) -> Vec<&'static str> {
        [
            Some("qpos"),
            self.qvel.as_ref().map(|_| "qvel"),
            self.effort.as_ref().map(|_| "effort"),
            Some("action"),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    /// Finds each JPEG camera's row of `/compress_len` (the row equal to its rows' JPEG lengths).
    fn match_compress_len(&mut self) -> Result<(), AlohaError> {
        let Some(lens) = self.compress_len.clone() else {
            return Ok(());
        };
        for c in 0..self.cameras.len() {
            if !matches!(self.cameras[c].store, ImageStore::Jpeg { .. }) {
                continue;
            }
            let mut own = Vec::with_capacity(self.steps);
            for t in 0..self.steps {
                let row = self.jpeg_row(c, t)?;
                own.push(row.len() as f64);
            }
            let rows: Vec<usize> = (0..lens.nrows())
                .filter(|&r| lens.row(r).iter().zip(&own).all(|(a, b)| a == b))
                .collect();
            if rows.len() == 1 {
                self.cameras[c].compress_len_row = Some(rows[0]);
            }
        }
        Ok(())
    }

    /// The JPEG bytes of camera `c` at step `t` (without the padding).
    pub fn jpeg_row(&self, c: usize, t: usize) -> Result<Vec<u8>, AlohaError> {
        let cam = &self.cameras[c];
        let field = format!("/observations/images/{}", cam.name);
        let ds = h5(&self.path, &field, self.file.dataset(&field))?;
        let row = h5(&self.path, &field, ds.read_slice_1d::<u8, _>((t, ..)))?;
        let row = row.to_vec();
        let Some(n) = jpeg_length(&row) else {
            return fail(
                &self.path,
                &field,
                format!("step {t}: the row holds no JPEG (no FF D8 … FF D9 before the padding)"),
            );
        };
        Ok(row[..n].to_vec())
    }

    /// Camera `c`'s RGB frame at step `t`, as the ALOHA loaders see it.
    pub fn rgb(&self, c: usize, t: usize, channels: JpegChannels) -> Result<RgbImage, AlohaError> {
        let cam = &self.cameras[c];
        let field = format!("/observations/images/{}", cam.name);
        match cam.store {
            ImageStore::Raw { height, width } => {
                let ds = h5(&self.path, &field, self.file.dataset(&field))?;
                let a: Array3<u8> = h5(
                    &self.path,
                    &field,
                    ds.read_slice::<u8, _, ndarray::Ix3>((t, .., .., ..)),
                )?;
                let bytes: Vec<u8> = a.iter().copied().collect();
                RgbImage::from_raw(width as u32, height as u32, bytes).map_or_else(
                    || fail(&self.path, &field, format!("step {t}: frame size")),
                    Ok,
                )
            }
            ImageStore::Jpeg { .. } => {
                let bytes = self.jpeg_row(c, t)?;
                let mut img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
                    .or_else(|e| fail(&self.path, &field, format!("step {t}: JPEG: {e}")))?
                    .to_rgb8();
                if channels == JpegChannels::Bgr {
                    for p in img.pixels_mut() {
                        p.0.swap(0, 2);
                    }
                }
                Ok(img)
            }
        }
    }

    /// The frame size of camera `c` (a JPEG camera's from its first frame).
    pub fn frame_size(&self, c: usize) -> Result<(u32, u32), AlohaError> {
        match self.cameras[c].store {
            ImageStore::Raw { height, width } => Ok((width as u32, height as u32)),
            ImageStore::Jpeg { .. } => {
                let img = self.rgb(c, 0, JpegChannels::Rgb)?;
                Ok(img.dimensions())
            }
        }
    }

    /// Camera `c`'s depth at step `t`, metres (NaN where 0 / not finite), if it has depth.
    pub fn depth(
        &self,
        c: usize,
        t: usize,
        scale_m: f64,
    ) -> Result<Option<DepthImage>, AlohaError> {
        let Some(d) = &self.cameras[c].depth else {
            return Ok(None);
        };
        let ds = h5(&self.path, &d.dataset, self.file.dataset(&d.dataset))?;
        let nd = ds.ndim();
        let metres: Vec<f32> = if d.integer {
            let a = h5(&self.path, &d.dataset, read_plane::<u16>(&ds, t, nd))?;
            a.iter()
                .map(|&v| {
                    if v == 0 {
                        f32::NAN
                    } else {
                        (f64::from(v) * scale_m) as f32
                    }
                })
                .collect()
        } else {
            let a = h5(&self.path, &d.dataset, read_plane::<f32>(&ds, t, nd))?;
            a.iter()
                .map(|&v| {
                    if v.is_finite() && v > 0.0 {
                        v
                    } else {
                        f32::NAN
                    }
                })
                .collect()
        };
        Ok(Some(DepthImage {
            width: d.width as u32,
            height: d.height as u32,
            metres,
        }))
    }
}

fn read_plane<T: hdf5::H5Type + Copy>(
    ds: &hdf5::Dataset,
    t: usize,
    nd: usize,
) -> hdf5::Result<Vec<T>> {
    Ok(if nd == 4 {
        ds.read_slice::<T, _, ndarray::Ix3>((t, .., .., ..))?
            .iter()
            .copied()
            .collect()
    } else {
        ds.read_slice::<T, _, ndarray::Ix2>((t, .., ..))?
            .iter()
            .copied()
            .collect()
    })
}

/// The depth groups ropa reads (the first that holds the camera).
pub const DEPTH_GROUPS: &[&str] = &["observations/depth", "observations/images_depth"];

fn depth_store(
    path: &Path,
    file: &hdf5::File,
    cam: &str,
    steps: usize,
) -> Result<Option<DepthStore>, AlohaError> {
    for g in DEPTH_GROUPS {
        let field = format!("{g}/{cam}");
        if !file.link_exists(g) || !file.link_exists(&field) {
            continue;
        }
        let ds = h5(path, &field, file.dataset(&field))?;
        let shape = ds.shape();
        let (h, w) = match shape.as_slice() {
            [t, h, w] | [t, h, w, 1] if *t == steps => (*h, *w),
            _ => {
                return fail(
                    path,
                    &field,
                    format!("shape {shape:?}: ({steps}, H, W) expected"),
                )
            }
        };
        if h == 0 || w == 0 || h > MAX_SIDE || w > MAX_SIDE {
            return fail(path, &field, format!("shape {shape:?}: frame size"));
        }
        let dtype = h5(path, &field, ds.dtype())?;
        let integer = if dtype.is::<u16>() {
            true
        } else if dtype.is::<f32>() || dtype.is::<f64>() {
            false
        } else {
            return fail(
                path,
                &field,
                "neither uint16 (depth units) nor float (metres)",
            );
        };
        return Ok(Some(DepthStore {
            dataset: field,
            height: h,
            width: w,
            integer,
        }));
    }
    Ok(None)
}

/// A camera's calibration, which the format does not hold (`[dataset.cameras.<name>]`).
///
/// ```toml
/// [dataset.cameras.top]
/// fovy_deg = 78.0                 # or fx, fy (and cx, cy; default: the image centre)
/// position = [0.0, -0.6, 1.0]     # the camera's centre in the world, metres
/// look_at = [0.0, 0.0, 0.0]       # and the point on its optical axis …
/// up = [0.0, 0.0, 1.0]            # … with the world's up at the top of the image (default +z)
/// # or quaternion_xyzw = [x, y, z, w]: world_from_camera's rotation, in `axes`
/// axes = "opencv"                 # "opengl" (MuJoCo, Blender: looks along −z, y up)
///
/// [dataset.cameras.cam_left_wrist]
/// mount = "left"                  # moves with the left arm: position and rotation are the
///                                 # camera's pose in that arm's TCP frame (the rig's `tcp` link)
/// ```
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    /// `"left"` / `"right"`: mounted on that arm's TCP (a wrist camera), the pose relative to it.
    pub mount: Option<String>,
    pub fx: Option<f64>,
    pub fy: Option<f64>,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    /// Vertical field of view, degrees (square pixels), instead of fx, fy.
    pub fovy_deg: Option<f64>,
    pub position: [f64; 3],
    pub look_at: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
    pub quaternion_xyzw: Option<[f64; 4]>,
    #[serde(default)]
    pub axes: Axes,
    /// Near / far clip distances, metres.
    pub near_m: Option<f64>,
    pub far_m: Option<f64>,
}

/// The axes a calibration's rotation is given in.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Axes {
    /// x right, y down, z forward.
    #[default]
    Opencv,
    /// x right, y up, looking along −z (MuJoCo, OpenGL, Blender).
    Opengl,
}

impl CameraCalibration {
    /// The camera for frames of `width × height` (OpenCV axes); the error names the field.
    pub fn camera(&self, name: &str, width: u32, height: u32) -> Result<Camera, String> {
        let (w, h) = (f64::from(width), f64::from(height));
        let (fx, fy) = match (self.fx, self.fy, self.fovy_deg) {
            (Some(fx), Some(fy), None) => (fx, fy),
            (None, None, Some(fovy)) => {
                if !(fovy.is_finite() && fovy > 0.0 && fovy < 180.0) {
                    return Err(format!("fovy_deg = {fovy}: 0 < fovy < 180 expected"));
                }
                let f = 0.5 * h / (0.5 * fovy.to_radians()).tan();
                (f, f)
            }
            _ => return Err("give either fx and fy or fovy_deg".into()),
        };
        // pixel centres at integers: the image centre is at (w − 1) / 2
        let cx = self.cx.unwrap_or(0.5 * (w - 1.0));
        let cy = self.cy.unwrap_or(0.5 * (h - 1.0));
        let p = Point3::from(self.position);
        if !p.coords.iter().all(|v| v.is_finite()) {
            return Err(format!("position = {:?}: not finite", self.position));
        }
        let rotation = match (self.look_at, self.quaternion_xyzw) {
            (Some(target), None) => {
                let forward = Point3::from(target) - p;
                let up = Vector3::from(self.up.unwrap_or([0.0, 0.0, 1.0]));
                if forward.norm().is_nan() || forward.norm() <= 1e-9 {
                    return Err("look_at: the same point as position".into());
                }
                let z = forward.normalize();
                let x = z.cross(&up);
                if x.norm().is_nan() || x.norm() <= 1e-9 {
                    return Err("up: parallel to the optical axis".into());
                }
                let x = x.normalize();
                let y = z.cross(&x);
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                    Matrix3::from_columns(&[x, y, z]),
                ))
            }
            (None, Some(q)) => {
                let quat = nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]);
                if !(quat.norm().is_finite() && (quat.norm() - 1.0).abs() < 1e-3) {
                    return Err(format!("quaternion_xyzw = {q:?}: not a unit quaternion"));
                }
                let r = UnitQuaternion::from_quaternion(quat);
                match self.axes {
                    Axes::Opencv => r,
                    // OpenGL camera axes (x, −y, −z) are OpenCV's (x, y, z)
                    Axes::Opengl => {
                        r * UnitQuaternion::from_axis_angle(
                            &Vector3::x_axis(),
                            std::f64::consts::PI,
                        )
                    }
                }
            }
            _ => return Err("give either look_at or quaternion_xyzw".into()),
        };
        let mut cam = Camera::pinhole(
            width,
            height,
            [fx, fy, cx, cy],
            Isometry3::from_parts(Translation3::from(p.coords), rotation),
        );
        cam.name = name.to_string();
        if let Some(arm) = &self.mount {
            if arm != "left" && arm != "right" {
                return Err(format!("mount = {arm:?}: \"left\" or \"right\" expected"));
            }
            cam.mount = Some(crate::camera::Mount {
                arm: arm.clone(),
                tcp_from_camera: cam.world_from_camera,
            });
            cam.world_from_camera = Isometry3::identity();
        }
        if let Some(n) = self.near_m {
            cam.near_m = n;
        }
        if let Some(f) = self.far_m {
            cam.far_m = f;
        }
        cam.validate().map_err(|e| e.to_string())?;
        Ok(cam)
    }
}

/// How an HDF5 episode becomes ropa's episode model.
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    /// Steps per second (ACT's and ALOHA's episodes: 50).
    pub fps: f64,
    pub arm_order: ArmOrder,
    pub jpeg_channels: JpegChannels,
    /// Metres per unit of uint16 depth.
    pub depth_scale_m: f64,
    /// The task's `[episode]` table: joint names, topics, the cameras taken (in its order).
    pub layout: EpisodeConfig,
    /// The calibration of each camera taken.
    pub calibration: BTreeMap<String, CameraCalibration>,
    pub language_goal: Option<String>,
}

/// The episode's metadata, the `[episode]` table of the converted file, and the indices into
/// [`Episode::cameras`] of the cameras taken. A camera without a calibration is refused, naming it.
pub fn episode_layout(
    ep: &Episode,
    options: &EpisodeOptions,
) -> Result<(EpisodeMeta, EpisodeConfig, Vec<usize>), AlohaError> {
    let path = &ep.path;
    if !(options.fps.is_finite() && options.fps > 0.0 && options.fps <= 10_000.0) {
        return fail(
            path,
            "",
            format!("fps {} (0 < fps ≤ 10000 expected)", options.fps),
        );
    }
    let l = &options.layout;
    let per_arm = l.left_joints.len() + 1;
    if l.right_joints.len() + 1 != per_arm || ep.qpos.ncols() != 2 * per_arm {
        return fail(
            path,
            "/observations/qpos",
            format!(
                "{} values per step; the task's episode.left_joints / right_joints name {} and {} joints, + 1 gripper each",
                ep.qpos.ncols(),
                l.left_joints.len(),
                l.right_joints.len()
            ),
        );
    }
    let mut chosen = Vec::with_capacity(l.cameras.len());
    let mut cameras = Vec::with_capacity(l.cameras.len());
    for config in &l.cameras {
        let Some(c) = ep.cameras.iter().position(|k| k.name == config.name) else {
            return fail(
                path,
                "/observations/images",
                format!(
                    "no camera `{}` (the episode has {})",
                    config.name,
                    ep.cameras
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            );
        };
        let Some(cal) = options.calibration.get(&config.name) else {
            return fail(
                path,
                &format!("/observations/images/{}", config.name),
                format!(
                    "camera `{}` has no calibration: ACT/ALOHA HDF5 holds none; give it as [dataset.cameras.{}] (intrinsics and pose) in the task config",
                    config.name, config.name
                ),
            );
        };
        let (w, h) = ep.frame_size(c)?;
        let mut cam = cal
            .camera(&config.name, w, h)
            .or_else(|e| fail(path, "", format!("dataset.cameras.{}: {e}", config.name)))?;
        cam.frame_id = config.optical_frame.clone();
        if let Some(d) = &ep.cameras[c].depth {
            if (d.width as u32, d.height as u32) != (w, h) {
                return fail(
                    path,
                    &d.dataset,
                    format!("{}×{}, the camera's frames are {w}×{h}", d.width, d.height),
                );
            }
        }
        chosen.push(c);
        cameras.push(cam);
    }
    let config = EpisodeConfig {
        reference_topic: l
            .cameras
            .first()
            .map(|c| c.image.clone())
            .unwrap_or_else(|| l.reference_topic.clone()),
        ..l.clone()
    };
    let arm = |left: bool| ArmInfo {
        joints: if left {
            l.left_joints.clone()
        } else {
            l.right_joints.clone()
        },
        gripper_joint: if left {
            l.left_gripper_joint.clone()
        } else {
            l.right_gripper_joint.clone()
        },
    };
    let mut provenance = BTreeMap::new();
    provenance.insert("source_format".into(), "aloha-hdf5".into());
    provenance.insert("source".into(), path.display().to_string());
    provenance.insert("fps".into(), options.fps.to_string());
    if let Some(sim) = ep.sim {
        provenance.insert("sim".into(), sim.to_string());
    }
    provenance.insert(
        "arm_order".into(),
        match options.arm_order {
            ArmOrder::LeftRight => "left-right",
            ArmOrder::RightLeft => "right-left",
        }
        .into(),
    );
    provenance.insert("recorded".into(), ep.recorded().join(", "));
    let meta = EpisodeMeta {
        format_version: crate::episode::EPISODE_FORMAT_VERSION,
        language_goal: options.language_goal.clone(),
        arms: [arm(true), arm(false)],
        cameras,
        provenance,
        source: Some(path.clone()),
        tf_static: BTreeMap::new(),
    };
    Ok((meta, config, chosen))
}

/// Arm `left`'s block of a state or action row.
fn block(
    row: ndarray::ArrayView1<'_, f64>,
    order: ArmOrder,
    left: bool,
    per_arm: usize,
) -> Vec<f64> {
    let b = order.block(left);
    row.iter()
        .skip(b * per_arm)
        .take(per_arm)
        .copied()
        .collect()
}

/// Step `t` as ropa's step, with the frames of the cameras `chosen`.
pub fn episode_step(
    ep: &Episode,
    meta: &EpisodeMeta,
    chosen: &[usize],
    t: usize,
    options: &EpisodeOptions,
) -> Result<Step, AlohaError> {
    let per_arm = ep.qpos.ncols() / 2;
    let n = per_arm - 1;
    let arm = |left: bool| {
        let q = block(ep.qpos.row(t), options.arm_order, left, per_arm);
        let a = block(ep.action.row(t), options.arm_order, left, per_arm);
        let v = ep
            .qvel
            .as_ref()
            .map(|m| block(m.row(t), options.arm_order, left, per_arm)[..n].to_vec())
            .unwrap_or_default();
        let e = ep
            .effort
            .as_ref()
            .map(|m| block(m.row(t), options.arm_order, left, per_arm)[..n].to_vec())
            .unwrap_or_default();
        ArmState {
            positions: q[..n].to_vec(),
            velocities: v,
            efforts: e,
            gripper_position: q[n],
            action: ArmAction {
                joint_positions: a[..n].to_vec(),
                gripper: a[n],
            },
        }
    };
    let mut frames = Vec::with_capacity(chosen.len());
    for (cam, &c) in meta.cameras.iter().zip(chosen) {
        let rgb = ep.rgb(c, t, options.jpeg_channels)?;
        if rgb.dimensions() != (cam.width, cam.height) {
            return fail(
                &ep.path,
                &format!("/observations/images/{}", cam.name),
                format!(
                    "step {t}: {}×{}, the camera's frames are {}×{}",
                    rgb.width(),
                    rgb.height(),
                    cam.width,
                    cam.height
                ),
            );
        }
        let depth = ep
            .depth(c, t, options.depth_scale_m)?
            .unwrap_or_else(|| DepthImage {
                width: cam.width,
                height: cam.height,
                metres: vec![f32::NAN; (cam.width * cam.height) as usize],
            });
        frames.push(CameraFrame { rgb, depth });
    }
    Ok(Step {
        time_ns: (t as f64 * 1e9 / options.fps).round() as u64,
        left: arm(true),
        right: arm(false),
        cameras: frames,
    })
}

/// The camera topics of a converted episode when the task names none: `/<cam>/rgb`, `/<cam>/depth`,
/// `/<cam>/camera_info`, frame `<cam>_optical`.
pub fn camera_config(name: &str) -> CameraConfig {
    CameraConfig {
        name: name.to_string(),
        image: format!("/{name}/rgb"),
        depth: format!("/{name}/depth"),
        camera_info: format!("/{name}/camera_info"),
        optical_frame: format!("{name}_optical"),
    }
}

/// What one episode holds (`ropa inspect FILE.hdf5`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Inspection {
    pub file: PathBuf,
    pub steps: usize,
    pub values_per_step: usize,
    pub sim: Option<bool>,
    /// `qpos`, `qvel`, `effort`, `action`: which are recorded.
    pub recorded: Vec<String>,
    pub cameras: Vec<CameraSummary>,
    /// Per value of qpos: min and max over the episode.
    pub qpos_range: Vec<[f64; 2]>,
}

/// One camera of [`Inspection`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct CameraSummary {
    pub name: String,
    /// `raw` or `jpeg`.
    pub store: String,
    pub width: u32,
    pub height: u32,
    /// The depth dataset, if any.
    pub depth: Option<String>,
}

/// Reads the episode's arrays and its first frames.
pub fn inspect(path: &Path) -> Result<Inspection, AlohaError> {
    let ep = Episode::open(path)?;
    let mut cameras = Vec::new();
    for (c, cam) in ep.cameras.iter().enumerate() {
        let (width, height) = ep.frame_size(c)?;
        cameras.push(CameraSummary {
            name: cam.name.clone(),
            store: match cam.store {
                ImageStore::Raw { .. } => "raw".into(),
                ImageStore::Jpeg { .. } => "jpeg".into(),
            },
            width,
            height,
            depth: cam.depth.as_ref().map(|d| d.dataset.clone()),
        });
    }
    let qpos_range = (0..ep.qpos.ncols())
        .map(|k| {
            let col = ep.qpos.column(k);
            [
                col.iter().copied().fold(f64::INFINITY, f64::min),
                col.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ]
        })
        .collect();
    let recorded = ep.recorded().into_iter().map(String::from).collect();
    Ok(Inspection {
        file: path.to_path_buf(),
        steps: ep.steps,
        values_per_step: ep.qpos.ncols(),
        sim: ep.sim,
        recorded,
        cameras,
        qpos_range,
    })
}

/// One step's new values for [`update`]: the rows (in the file's own layout) and the frames.
pub struct StepUpdate<'a> {
    pub t: usize,
    pub qpos: Vec<f64>,
    pub qvel: Option<Vec<f64>>,
    pub effort: Option<Vec<f64>>,
    pub action: Vec<f64>,
    /// `(index into Episode::cameras, frame)`.
    pub frames: Vec<(usize, &'a CameraFrame)>,
}

/// Writes `updates` into the HDF5 file `target` (a copy of `ep`'s file) in place: the given rows of
/// the arrays and the frames (JPEG rows re-encoded at `jpeg_quality`; a camera whose rows are too short
/// for a new JPEG gets wider rows, every row keeping its bytes; `/compress_len` updated where its row is
/// known), then `/ropa/replaced` (uint8 per step)
/// and the attribute `ropa_provenance` (`provenance_json` of the notes on what else changed: JPEG
/// rows widened for longer frames). Everything else of the file is left as it is.
pub fn update(
    ep: &Episode,
    target: &Path,
    updates: &[StepUpdate<'_>],
    options: &EpisodeOptions,
    jpeg_quality: u8,
    provenance_json: &dyn Fn(&[String]) -> String,
) -> Result<Vec<String>, AlohaError> {
    let file = h5(target, "", hdf5::File::open_rw(target))?;
    let mut notes = Vec::new();
    let write_row = |field: &str, t: usize, values: &[f64]| -> Result<(), AlohaError> {
        let ds = h5(target, field, file.dataset(field))?;
        let row = ndarray::Array1::from(values.to_vec());
        h5(target, field, ds.write_slice(&row, (t, ..)))
    };
    // the new JPEG rows first: a camera whose rows are too short for them gets wider rows (every
    // row copied, zero-padded to the new width: the loaders decode a row up to its JPEG's end)
    let mut encoded: BTreeMap<(usize, usize), Vec<u8>> = BTreeMap::new();
    let mut widths: BTreeMap<usize, usize> = BTreeMap::new();
    for u in updates {
        for &(c, frame) in &u.frames {
            if let ImageStore::Jpeg { padded } = ep.cameras[c].store {
                let field = format!("observations/images/{}", ep.cameras[c].name);
                let bytes = encode_jpeg(&frame.rgb, options.jpeg_channels, jpeg_quality)
                    .or_else(|e| fail(target, &field, e))?;
                let w = widths.entry(c).or_insert(padded);
                *w = (*w).max(bytes.len());
                encoded.insert((c, u.t), bytes);
            }
        }
    }
    for (&c, &width) in &widths {
        let ImageStore::Jpeg { padded } = ep.cameras[c].store else {
            continue;
        };
        if width > padded {
            if width > MAX_JPEG_ROW {
                return fail(
                    target,
                    &ep.cameras[c].name,
                    format!("a JPEG row of {width} bytes"),
                );
            }
            widen_rows(target, &file, &ep.cameras[c].name, ep.steps, padded, width)?;
            notes.push(format!(
                "/observations/images/{}: rows widened from {padded} to {width} bytes (the new frames' JPEGs are longer; every row keeps its bytes)",
                ep.cameras[c].name
            ));
        }
    }
    let mut replaced = vec![0u8; ep.steps];
    let mut lens = ep.compress_len.clone();
    for u in updates {
        replaced[u.t] = 1;
        write_row("observations/qpos", u.t, &u.qpos)?;
        write_row("action", u.t, &u.action)?;
        if let Some(v) = &u.qvel {
            write_row("observations/qvel", u.t, v)?;
        }
        if let Some(e) = &u.effort {
            write_row("observations/effort", u.t, e)?;
        }
        for &(c, frame) in &u.frames {
            let cam = &ep.cameras[c];
            let field = format!("observations/images/{}", cam.name);
            let ds = h5(target, &field, file.dataset(&field))?;
            match cam.store {
                ImageStore::Raw { height, width } => {
                    let a = Array3::from_shape_vec((height, width, 3), frame.rgb.as_raw().clone())
                        .or_else(|e| fail(target, &field, e.to_string()))?;
                    h5(target, &field, ds.write_slice(&a, (u.t, .., .., ..)))?;
                }
                ImageStore::Jpeg { .. } => {
                    let bytes = &encoded[&(c, u.t)];
                    let padded = widths[&c];
                    let mut row = vec![0u8; padded];
                    row[..bytes.len()].copy_from_slice(bytes);
                    h5(
                        target,
                        &field,
                        ds.write_slice(&ndarray::Array1::from(row), (u.t, ..)),
                    )?;
                    if let (Some(r), Some(l)) = (cam.compress_len_row, lens.as_mut()) {
                        l[(r, u.t)] = bytes.len() as f64;
                    }
                }
            }
            if let Some(d) = &cam.depth {
                let ds = h5(target, &d.dataset, file.dataset(&d.dataset))?;
                let m = &frame.depth.metres;
                let shape3 = ds.ndim() == 4;
                if d.integer {
                    let v: Vec<u16> = m
                        .iter()
                        .map(|&x| {
                            if x.is_finite() && x > 0.0 {
                                (f64::from(x) / options.depth_scale_m)
                                    .round()
                                    .clamp(1.0, 65535.0) as u16
                            } else {
                                0
                            }
                        })
                        .collect();
                    write_plane(target, &d.dataset, &ds, u.t, d.height, d.width, v, shape3)?;
                } else {
                    let v: Vec<f32> = m
                        .iter()
                        .map(|&x| if x.is_finite() { x } else { 0.0 })
                        .collect();
                    write_plane(target, &d.dataset, &ds, u.t, d.height, d.width, v, shape3)?;
                }
            }
        }
    }
    if let (Some(l), true) = (
        &lens,
        ep.cameras.iter().any(|c| c.compress_len_row.is_some()),
    ) {
        let ds = h5(target, "/compress_len", file.dataset("compress_len"))?;
        h5(target, "/compress_len", ds.write(l))?;
    }
    let group = if file.link_exists("ropa") {
        h5(target, "/ropa", file.group("ropa"))?
    } else {
        h5(target, "/ropa", file.create_group("ropa"))?
    };
    // an input that ropa augmented before: its records are replaced
    if group.link_exists("replaced") {
        h5(target, "/ropa/replaced", group.unlink("replaced"))?;
    }
    if file.attr("ropa_provenance").is_ok() {
        h5(
            target,
            "ropa_provenance",
            file.delete_attr("ropa_provenance"),
        )?;
    }
    let arr = ndarray::Array1::from(replaced);
    h5(
        target,
        "/ropa/replaced",
        group
            .new_dataset_builder()
            .with_data(&arr)
            .create("replaced"),
    )?;
    let text: hdf5::types::VarLenUnicode = provenance_json(&notes)
        .parse()
        .or_else(|e| fail(target, "ropa_provenance", format!("{e:?}")))?;
    h5(
        target,
        "ropa_provenance",
        file.new_attr::<hdf5::types::VarLenUnicode>()
            .create("ropa_provenance")
            .and_then(|a| a.write_scalar(&text)),
    )?;
    h5(target, "", file.flush())?;
    Ok(notes)
}

/// Replaces the JPEG rows of camera `cam` by rows `width` bytes wide holding the same bytes.
fn widen_rows(
    target: &Path,
    file: &hdf5::File,
    cam: &str,
    steps: usize,
    padded: usize,
    width: usize,
) -> Result<(), AlohaError> {
    let field = format!("observations/images/{cam}");
    let ds = h5(target, &field, file.dataset(&field))?;
    let old: Array2<u8> = h5(target, &field, ds.read_2d::<u8>())?;
    drop(ds);
    let mut rows = Array2::<u8>::zeros((steps, width));
    for t in 0..steps {
        for k in 0..padded {
            rows[(t, k)] = old[(t, k)];
        }
    }
    drop(old);
    let group = h5(
        target,
        "/observations/images",
        file.group("observations/images"),
    )?;
    h5(target, &field, group.unlink(cam))?;
    h5(
        target,
        &field,
        group
            .new_dataset_builder()
            .with_data(&rows)
            .chunk((1, width))
            .create(cam),
    )?;
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn write_plane<T: hdf5::H5Type + Clone>(
    target: &Path,
    field: &str,
    ds: &hdf5::Dataset,
    t: usize,
    h: usize,
    w: usize,
    v: Vec<T>,
    channel_axis: bool,
) -> Result<(), AlohaError> {
    if channel_axis {
        let a =
            Array3::from_shape_vec((h, w, 1), v).or_else(|e| fail(target, field, e.to_string()))?;
        h5(target, field, ds.write_slice(&a, (t, .., .., ..)))
    } else {
        let a =
            Array2::from_shape_vec((h, w), v).or_else(|e| fail(target, field, e.to_string()))?;
        h5(target, field, ds.write_slice(&a, (t, .., ..)))
    }
}

/// A frame as a JPEG row's bytes (channels as the rows hold them).
pub fn encode_jpeg(rgb: &RgbImage, channels: JpegChannels, quality: u8) -> Result<Vec<u8>, String> {
    let mut img = rgb.clone();
    if channels == JpegChannels::Bgr {
        for p in img.pixels_mut() {
            p.0.swap(0, 2);
        }
    }
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality)
        .encode_image(&img)
        .map_err(|e| format!("JPEG: {e}"))?;
    Ok(out)
}

/// How [`write_episode`] lays out a new file.
#[derive(Debug, Clone)]
pub struct WriteLayout {
    pub arm_order: ArmOrder,
    /// The `sim` attribute.
    pub sim: bool,
    /// Write the frames as JPEG rows at this quality (else raw).
    pub jpeg_quality: Option<u8>,
    pub jpeg_channels: JpegChannels,
}

/// Writes a whole episode as a new HDF5 file at `path` (the caller makes it atomic) from its steps'
/// low-dimensional values (`steps`, frames not needed) and `frames(t)`, each step's frames in
/// `meta.cameras` order, asked for once per step in order: float64 arrays (every value of ropa's
/// model kept; the grippers' velocities and efforts, which the model does not hold, as 0), each
/// camera's frames raw `(T, H, W, 3)` chunked per frame (or JPEG rows), and its depth as float32
/// metres in `/observations/depth/<cam>` (0 where invalid) when the first step has any.
pub fn write_episode(
    path: &Path,
    meta: &EpisodeMeta,
    steps: &[Step],
    frames: &mut dyn FnMut(usize) -> Result<Vec<CameraFrame>, String>,
    layout: &WriteLayout,
) -> Result<(), AlohaError> {
    let t_len = steps.len();
    if t_len == 0 {
        return fail(path, "", "no steps to write");
    }
    let n = meta.arms[0].joints.len();
    if meta.arms[1].joints.len() != n {
        return fail(
            path,
            "/observations/qpos",
            format!(
                "the arms have {} and {} joints: ALOHA's layout needs the same number",
                n,
                meta.arms[1].joints.len()
            ),
        );
    }
    let per_arm = n + 1;
    let file = h5(path, "", hdf5::File::create(path))?;
    let rows = |f: &dyn Fn(&ArmState) -> Vec<f64>| -> Result<Array2<f64>, AlohaError> {
        let mut m = Array2::<f64>::zeros((t_len, 2 * per_arm));
        for (t, s) in steps.iter().enumerate() {
            for (left, arm) in [(true, &s.left), (false, &s.right)] {
                let v = f(arm);
                if v.len() != per_arm {
                    return fail(
                        path,
                        "",
                        format!("step {t}: {} values for {per_arm} per arm", v.len()),
                    );
                }
                let b = layout.arm_order.block(left);
                for (k, x) in v.into_iter().enumerate() {
                    m[(t, b * per_arm + k)] = x;
                }
            }
        }
        Ok(m)
    };
    let with = |mut v: Vec<f64>, last: f64| {
        v.push(last);
        v
    };
    let qpos = rows(&|a| with(a.positions.clone(), a.gripper_position))?;
    let action = rows(&|a| with(a.action.joint_positions.clone(), a.action.gripper))?;
    let has_vel = steps
        .iter()
        .all(|s| s.left.velocities.len() == n && s.right.velocities.len() == n);
    let has_eff = steps
        .iter()
        .all(|s| s.left.efforts.len() == n && s.right.efforts.len() == n);
    let obs = h5(path, "/observations", file.create_group("observations"))?;
    let put = |g: &hdf5::Group, name: &str, m: &Array2<f64>| {
        h5(
            path,
            name,
            g.new_dataset_builder().with_data(m).create(name),
        )
        .map(|_| ())
    };
    put(&obs, "qpos", &qpos)?;
    if has_vel {
        put(&obs, "qvel", &rows(&|a| with(a.velocities.clone(), 0.0))?)?;
    }
    if has_eff {
        put(&obs, "effort", &rows(&|a| with(a.efforts.clone(), 0.0))?)?;
    }
    let root = h5(path, "/", file.group("/"))?;
    put(&root, "action", &action)?;
    let images = h5(path, "/observations/images", obs.create_group("images"))?;
    let mut raw = Vec::new();
    let mut depth = Vec::new();
    let mut encoded: Vec<Vec<Vec<u8>>> = vec![Vec::with_capacity(t_len); meta.cameras.len()];
    let mut depth_group = None;
    for t in 0..t_len {
        let f = frames(t).or_else(|e| fail(path, "", format!("step {t}: {e}")))?;
        if f.len() != meta.cameras.len() {
            return fail(
                path,
                "",
                format!(
                    "step {t}: {} frames for {} cameras",
                    f.len(),
                    meta.cameras.len()
                ),
            );
        }
        if t == 0 {
            if f.iter()
                .any(|k| k.depth.metres.iter().any(|d| d.is_finite()))
            {
                depth_group = Some(h5(path, "/observations/depth", obs.create_group("depth"))?);
            }
            for cam in &meta.cameras {
                let (w, h) = (cam.width as usize, cam.height as usize);
                let field = format!("/observations/images/{}", cam.name);
                if layout.jpeg_quality.is_none() {
                    raw.push(h5(
                        path,
                        &field,
                        images
                            .new_dataset::<u8>()
                            .shape((t_len, h, w, 3))
                            .chunk((1, h, w, 3))
                            .create(cam.name.as_str()),
                    )?);
                }
                if let Some(g) = &depth_group {
                    depth.push(h5(
                        path,
                        &format!("/observations/depth/{}", cam.name),
                        g.new_dataset::<f32>()
                            .shape((t_len, h, w))
                            .chunk((1, h, w))
                            .create(cam.name.as_str()),
                    )?);
                }
            }
        }
        for (c, (cam, frame)) in meta.cameras.iter().zip(&f).enumerate() {
            let (w, h) = (cam.width as usize, cam.height as usize);
            let field = format!("/observations/images/{}", cam.name);
            if frame.rgb.dimensions() != (cam.width, cam.height)
                || frame.depth.metres.len() != w * h
            {
                return fail(path, &field, format!("step {t}: the frame is not {w}×{h}"));
            }
            match layout.jpeg_quality {
                None => {
                    let a = Array4::from_shape_vec((1, h, w, 3), frame.rgb.as_raw().clone())
                        .or_else(|e| fail(path, &field, e.to_string()))?;
                    h5(path, &field, raw[c].write_slice(&a, (t..t + 1, .., .., ..)))?;
                }
                Some(q) => encoded[c].push(
                    encode_jpeg(&frame.rgb, layout.jpeg_channels, q)
                        .or_else(|e| fail(path, &field, e))?,
                ),
            }
            if let Some(ds) = depth.get(c) {
                let v: Vec<f32> = frame
                    .depth
                    .metres
                    .iter()
                    .map(|&x| if x.is_finite() { x } else { 0.0 })
                    .collect();
                let a = Array3::from_shape_vec((1, h, w), v)
                    .or_else(|e| fail(path, &field, e.to_string()))?;
                h5(path, &field, ds.write_slice(&a, (t..t + 1, .., ..)))?;
            }
        }
    }
    if layout.jpeg_quality.is_some() {
        let mut lens = Array2::<f64>::zeros((meta.cameras.len(), t_len));
        for (c, cam) in meta.cameras.iter().enumerate() {
            let padded = encoded[c].iter().map(Vec::len).max().unwrap_or(1);
            let mut m = Array2::<u8>::zeros((t_len, padded));
            for (t, e) in encoded[c].iter().enumerate() {
                for (k, &byte) in e.iter().enumerate() {
                    m[(t, k)] = byte;
                }
                lens[(c, t)] = e.len() as f64;
            }
            h5(
                path,
                &cam.name,
                images
                    .new_dataset_builder()
                    .with_data(&m)
                    .chunk((1, padded))
                    .create(cam.name.as_str()),
            )?;
        }
        put(&root, "compress_len", &lens)?;
    }
    let attr = |name: &str, v: bool| {
        h5(
            path,
            name,
            file.new_attr::<bool>()
                .create(name)
                .and_then(|a| a.write_scalar(&v)),
        )
    };
    attr("sim", layout.sim)?;
    if layout.jpeg_quality.is_some() {
        attr("compress", true)?;
    }
    h5(path, "", file.flush())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jpeg_rows_end_at_their_last_eoi() {
        let mut row = vec![0xFF, 0xD8, 1, 2, 0xFF, 0xD9, 3, 0xFF, 0xD9];
        row.extend([0u8; 7]);
        assert_eq!(jpeg_length(&row), Some(9));
        assert_eq!(jpeg_length(&[0u8; 5]), None);
        assert_eq!(jpeg_length(&[0xFF, 0xD8, 1, 2, 0, 0]), None);
    }

    #[test]
    fn a_camera_looking_at_a_point_sees_it_at_the_principal_point() {
        let cal = CameraCalibration {
            mount: None,
            fx: None,
            fy: None,
            cx: None,
            cy: None,
            fovy_deg: Some(78.0),
            position: [0.0, -0.6, 1.0],
            look_at: Some([0.0, 0.0, 0.0]),
            up: None,
            quaternion_xyzw: None,
            axes: Axes::Opencv,
            near_m: None,
            far_m: None,
        };
        let cam = cal.camera("top", 640, 480).unwrap();
        let (u, v, z) = cam.project(&Point3::origin()).unwrap();
        assert!(
            (u - 319.5).abs() < 1e-9 && (v - 239.5).abs() < 1e-9,
            "{u} {v}"
        );
        assert!((z - (0.36f64 + 1.0).sqrt()).abs() < 1e-12);
        // fovy 78°: f = 240 / tan(39°) = 240 / 0.809784 = 296.3753 px (known answer)
        assert!((cam.fy - 296.3753).abs() < 1e-3, "{}", cam.fy);
        // world up appears at the top of the image: a point above the target has a smaller v
        let (_, v_up, _) = cam.project(&Point3::new(0.0, 0.0, 0.1)).unwrap();
        assert!(v_up < v);
        // the same pose given as an OpenGL quaternion gives the same camera
        let q = cam.world_from_camera.rotation
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let gl = CameraCalibration {
            fovy_deg: Some(78.0),
            look_at: None,
            quaternion_xyzw: Some([q.i, q.j, q.k, q.w]),
            axes: Axes::Opengl,
            ..cal
        };
        let cam2 = gl.camera("top", 640, 480).unwrap();
        assert!(
            cam2.world_from_camera
                .rotation
                .angle_to(&cam.world_from_camera.rotation)
                < 1e-9
        );
    }
}

//! `ropa scene render` and `ropa scene plate`: what the scene-geometry stage sees, as files a user (or a
//! benchmark) can look at — the robot's mesh render at an episode's camera calibration (labels per arm
//! and link, depth, normals), and the robot-free plate of each fixed camera.
//!
//! Files, per camera `CAM`, in `--out DIR` (each written atomically):
//! - `CAM_label.png`: 16-bit grey, the label per pixel (0 = no robot; see
//!   [`crate::pose::geometry::label_of`]); `CAM_depth.npy`: `<f4` `(H, W)`, camera-frame z in metres,
//!   NaN where there is no robot; `CAM_normal.png`: the camera-frame normal as `(n + 1) / 2 · 255`.
//! - `CAM_plate.png`: the plate (at `--step`, or the median of every free frame), black where unknown;
//!   `CAM_plate_depth.npy`: its depth (NaN: unknown or never valid); `CAM_plate_free.png`: 8-bit, the
//!   free frames per pixel; `CAM_plate_agreement.npy`: `<f4`, the share of them agreeing.

use std::path::{Path, PathBuf};

use anyhow::Context;

use super::npy::{Dtype, NpyWriter};
use crate::episode::EpisodeReader;
use crate::pipeline::views::Views;
use crate::pose::geometry::{placed_camera, RigGeometry};
use crate::render::{GeometryJob, RenderContext};
use crate::robot::visual::MeshCache;
use crate::task::{atomic, Task, UsageError};

fn write_f32(path: &Path, w: u32, h: u32, data: &[f32]) -> anyhow::Result<()> {
    let mut npy = NpyWriter::create(path, Dtype::F32, &[h as usize, w as usize])?;
    npy.write_f32(data)?;
    npy.finish()
}

fn write_png16(path: &Path, w: u32, h: u32, data: Vec<u16>) -> anyhow::Result<()> {
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, data)
        .ok_or_else(|| anyhow::anyhow!("internal: label image size"))?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    atomic::write(path, bytes.get_ref())?;
    Ok(())
}

fn write_png8(path: &Path, w: u32, h: u32, data: Vec<u8>) -> anyhow::Result<()> {
    let img = image::GrayImage::from_raw(w, h, data)
        .ok_or_else(|| anyhow::anyhow!("internal: image size"))?;
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    atomic::write(path, bytes.get_ref())?;
    Ok(())
}

fn open(task: &Task, episode: &Path) -> anyhow::Result<(EpisodeReader, Views)> {
    let reader = EpisodeReader::open(episode, &task.file.episode)
        .with_context(|| format!("reading {}", episode.display()))?;
    let views = Views::of(task, &reader.meta().clone(), episode)?;
    Ok((reader, views))
}

/// The robot's geometry at step `step` of `episode` (or at the joints `q`, the arms' full model
/// vectors) for every camera, into `out`. Returns the files written.
pub fn render(
    task: &Task,
    episode: &Path,
    step: usize,
    q: Option<[Vec<f64>; 2]>,
    out: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    let (reader, views) = open(task, episode)?;
    let steps = reader.report().steps;
    if step >= steps {
        return Err(UsageError(format!(
            "--step {step} is out of range: {} has {steps} steps",
            episode.display()
        ))
        .into());
    }
    let q = match q {
        Some(q) => q,
        None => {
            let s = reader
                .steps()?
                .nth(step)
                .ok_or_else(|| anyhow::anyhow!("step {step} is missing"))?
                .with_context(|| format!("reading step {step} of {}", episode.display()))?;
            task.joints.state_qs(&s)?
        }
    };
    for (side, q) in ["left", "right"].iter().zip(&q) {
        let arm = views.rig.arm(if *side == "left" {
            crate::robot::rig::Side::Left
        } else {
            crate::robot::rig::Side::Right
        });
        arm.model
            .check_q(&format!("--q-{side}"), q)
            .map_err(|e| UsageError(e.to_string()))?;
    }
    let mut ctx = RenderContext::new().context("starting the renderer")?;
    let geometry = RigGeometry::new(&mut ctx, &views.rig, &mut MeshCache::new())?;
    let parts = geometry.parts(&views.rig, [&q[0], &q[1]])?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut written = Vec::new();
    for (c, name) in views.names.iter().enumerate() {
        let camera = placed_camera(&views.render[c], &views.rig, [&q[0], &q[1]])?;
        let f = ctx.render_geometry(GeometryJob {
            camera: &camera,
            parts: &parts,
        })?;
        let (w, h) = (f.width, f.height);
        let label = out.join(format!("{name}_label.png"));
        let labels: Vec<u16> = f
            .label
            .iter()
            .map(|&l| l.min(u32::from(u16::MAX)) as u16)
            .collect();
        write_png16(&label, w, h, labels)?;
        let depth = out.join(format!("{name}_depth.npy"));
        let d: Vec<f32> = f
            .depth_m
            .iter()
            .map(|&z| if z > 0.0 { z } else { f32::NAN })
            .collect();
        write_f32(&depth, w, h, &d)?;
        let normal = out.join(format!("{name}_normal.png"));
        let n: Vec<u8> = f
            .normal
            .iter()
            .flat_map(|v| v.map(|c| ((c + 1.0) * 0.5 * 255.0).round().clamp(0.0, 255.0) as u8))
            .collect();
        let img = crate::episode::RgbImage::from_raw(w, h, n)
            .ok_or_else(|| anyhow::anyhow!("internal: normal image size"))?;
        atomic::write_png(&normal, &img)?;
        written.extend([label, depth, normal]);
    }
    Ok(written)
}

/// The plate of every fixed camera of `episode` (at `step`, or the median of every free frame) into
/// `out`. Returns the files written.
pub fn plate(
    task: &Task,
    episode: &Path,
    step: Option<usize>,
    out: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    let (reader, views) = open(task, episode)?;
    let mut ctx = RenderContext::new().context("starting the renderer")?;
    let geometry = RigGeometry::new(&mut ctx, &views.rig, &mut MeshCache::new())?;
    let mut stages = Default::default();
    let plates = super::augment::build_plates(
        task,
        &reader,
        &views,
        &mut ctx,
        &geometry,
        episode,
        &mut stages,
    )?;
    let params = task.file.scene.compose();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut written = Vec::new();
    for (c, plate) in plates.iter().enumerate() {
        let Some(plate) = plate else {
            continue;
        };
        let name = &views.names[c];
        let (w, h) = (plate.width, plate.height);
        let n = plate.len();
        let (mut rgb, mut depth, mut agree) = (vec![0u8; 3 * n], vec![f32::NAN; n], vec![0f32; n]);
        for p in 0..n {
            let b = match step {
                Some(t) => plate.at(p, t, params.plate_window, None, &params.tolerance),
                None => plate.at(p, 0, 0, None, &params.tolerance),
            };
            if let Some(b) = b {
                rgb[3 * p..3 * p + 3].copy_from_slice(&b.rgb);
                depth[p] = b.depth;
                agree[p] = b.agreement;
            }
        }
        let img = crate::episode::RgbImage::from_raw(w, h, rgb)
            .ok_or_else(|| anyhow::anyhow!("internal: plate image size"))?;
        let files = [
            out.join(format!("{name}_plate.png")),
            out.join(format!("{name}_plate_depth.npy")),
            out.join(format!("{name}_plate_free.png")),
            out.join(format!("{name}_plate_agreement.npy")),
        ];
        atomic::write_png(&files[0], &img)?;
        write_f32(&files[1], w, h, &depth)?;
        write_png8(&files[2], w, h, plate.free.clone())?;
        write_f32(&files[3], w, h, &agree)?;
        written.extend(files);
    }
    if written.is_empty() {
        return Err(UsageError(format!(
            "{}: no fixed camera to make a plate of (cameras mounted on an arm move with it)",
            episode.display()
        ))
        .into());
    }
    Ok(written)
}

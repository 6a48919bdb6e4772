//! The scene-geometry stage of `ropa augment` (on the producer's thread, beside the renderer): the
//! rig's meshes added to the render context once, a robot-free plate per fixed camera from one pass
//! over the episode's sampled frames, and per replaced state the robot's mesh render at the recorded
//! and the new joints, the held object carried, and the composed frame ([`crate::scene::compose`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use nalgebra::Point3;

use crate::episode::{EpisodeReader, Step};
use crate::perturb::Perturbation;
use crate::pipeline::views::Views;
use crate::pose::geometry::{placed_camera, side_of, RigGeometry};
use crate::pose::to_isometry;
use crate::render::{Camera, GeometryFrame, GeometryJob, RenderContext};
use crate::robot::rig::{Rig, Side};
use crate::robot::visual::MeshCache;
use crate::robot::RobotData;
use crate::scene::{
    compose, dilate, held_object, move_object, plate_steps, Composed, Plate, PlateBuilder,
    SceneConfig,
};
use crate::task::Task;

/// The rig's meshes in the render context, kept across episodes of one rig (meshes are added once).
#[derive(Default)]
pub(super) struct GeometryCache {
    key: Vec<PathBuf>,
    geometry: Option<RigGeometry>,
    meshes: MeshCache,
}

fn rig_key(rig: &Rig) -> Vec<PathBuf> {
    let mut k: Vec<PathBuf> = Side::BOTH
        .iter()
        .map(|&s| rig.arm(s).model.path().to_path_buf())
        .collect();
    for s in Side::BOTH {
        k.extend(rig.arm(s).package_dirs.iter().cloned());
    }
    k
}

impl GeometryCache {
    /// The rig's geometry in `ctx` (built on first use, and again when the rig's URDFs change).
    pub fn get(&mut self, ctx: &mut RenderContext, rig: &Rig) -> anyhow::Result<&RigGeometry> {
        let key = rig_key(rig);
        if self.geometry.is_none() || self.key != key {
            let g = RigGeometry::new(ctx, rig, &mut self.meshes)
                .context("reading the robot's visuals (URDF <visual> meshes)")?;
            self.geometry = Some(g);
            self.key = key;
        }
        self.geometry
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("internal: no rig geometry"))
    }
}

/// Both arms' model joint vectors, as slices.
fn qs(q: &[Vec<f64>; 2]) -> [&[f64]; 2] {
    [&q[0], &q[1]]
}

/// Every camera of `views` placed at joints `q`, with the robot's geometry frame seen by it.
fn render_cameras(
    ctx: &mut RenderContext,
    geometry: &RigGeometry,
    views: &Views,
    cameras: &[usize],
    q: [&[f64]; 2],
) -> anyhow::Result<(Vec<Camera>, Vec<GeometryFrame>)> {
    let parts = geometry.parts(&views.rig, q)?;
    let placed: Vec<Camera> = cameras
        .iter()
        .map(|&c| placed_camera(&views.render[c], &views.rig, q))
        .collect::<Result<_, _>>()?;
    let jobs: Vec<GeometryJob<'_>> = placed
        .iter()
        .map(|camera| GeometryJob {
            camera,
            parts: &parts,
        })
        .collect();
    let frames = ctx.render_geometry_batch(&jobs)?;
    Ok((placed, frames))
}

/// The plates of the episode's fixed cameras used by `views` (`None` for a mounted camera or one no
/// view uses), from the sampled steps of one pass over `reader`.
pub fn build_plates(
    task: &Task,
    reader: &EpisodeReader,
    views: &Views,
    ctx: &mut RenderContext,
    geometry: &RigGeometry,
    file: &Path,
    stages: &mut std::collections::BTreeMap<String, f64>,
) -> anyhow::Result<Vec<Option<Plate>>> {
    let t0 = Instant::now();
    let cfg = &task.file.scene;
    let n_cams = views.render.len();
    let fixed: Vec<usize> = views
        .cameras
        .iter()
        .copied()
        .filter(|&c| views.render[c].mount.is_none())
        .collect();
    let mut builders: Vec<Option<PlateBuilder>> = (0..n_cams).map(|_| None).collect();
    let steps = reader.report().steps;
    let sampled = plate_steps(steps, cfg.plate_frames);
    let mut next = 0usize;
    if !fixed.is_empty() && !sampled.is_empty() {
        for (t, step) in reader.steps()?.enumerate() {
            if next >= sampled.len() {
                break;
            }
            if t != sampled[next] {
                continue;
            }
            next += 1;
            let step = step.with_context(|| format!("reading step {t} of {}", file.display()))?;
            let q = task
                .joints
                .state_qs(&step)
                .with_context(|| format!("step {t}"))?;
            let (_, frames) = render_cameras(ctx, geometry, views, &fixed, qs(&q))?;
            for (&c, frame) in fixed.iter().zip(&frames) {
                let cam = &step.cameras[c];
                let (w, h) = cam.rgb.dimensions();
                let with_depth = cam.depth.metres.len() == (w * h) as usize;
                if builders[c].is_none() {
                    builders[c] = Some(PlateBuilder::new(w, h, sampled.len(), with_depth)?);
                }
                let robot = dilate(
                    &frame.covered(),
                    w as usize,
                    h as usize,
                    cfg.robot_dilate_px as usize,
                );
                if let Some(b) = builders[c].as_mut() {
                    b.add(
                        &format!("{} step {t} camera {:?}", file.display(), views.names[c]),
                        t,
                        &cam.rgb,
                        with_depth.then_some(&cam.depth),
                        &robot,
                    )?;
                }
            }
        }
    }
    let plates = builders
        .into_iter()
        .map(|b| b.map(|b| b.finish()))
        .collect();
    *stages.entry("plate".into()).or_default() += t0.elapsed().as_secs_f64();
    Ok(plates)
}

/// How far inpainting looks for known scene depth, pixels.
const INPAINT_DISTANCE_PX: usize = 256;

/// What the geometry stage records of one camera of a replaced state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ViewScene {
    /// The camera.
    pub camera: String,
    /// Where each pixel came from.
    pub counts: crate::scene::ComposeCounts,
    /// The held object's pixels in the source frame (0: none moved).
    pub object_source_px: usize,
    /// … and where it landed.
    pub object_target_px: usize,
    /// The camera moves with an arm: its frame is synthesised whole.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub mounted: bool,
    /// The pixels that may differ from the source (row-major), run-length encoded: lengths of
    /// alternating runs, the first one of unchanged pixels (see [`run_lengths`]). Every pixel outside
    /// them is the source's, bit for bit, in RGB and depth.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub changed_runs: Vec<u32>,
}

/// A mask as alternating run lengths, the first run of `false` (0 when the mask starts `true`).
pub fn run_lengths(mask: &[bool]) -> Vec<u32> {
    let mut out = Vec::new();
    let (mut current, mut run) = (false, 0u32);
    for &m in mask {
        if m == current {
            run += 1;
        } else {
            out.push(run);
            current = m;
            run = 1;
        }
    }
    out.push(run);
    out
}

/// The mask of [`run_lengths`] (`None` when the runs do not add up to `pixels`).
pub fn from_run_lengths(runs: &[u32], pixels: usize) -> Option<Vec<bool>> {
    let mut out = Vec::with_capacity(pixels);
    for (i, &r) in runs.iter().enumerate() {
        out.extend(std::iter::repeat_n(i % 2 == 1, r as usize));
        if out.len() > pixels {
            return None;
        }
    }
    (out.len() == pixels).then_some(out)
}

/// The composed frames of one replaced state, per camera of the views (in view order).
pub(super) struct StateScene {
    pub composed: Vec<(usize, Composed)>,
    pub records: Vec<ViewScene>,
}

/// World poses of the TCPs at `q`.
fn tcps(rig: &Rig, q: [&[f64]; 2]) -> anyhow::Result<[nalgebra::Isometry3<f64>; 2]> {
    let mut out = [nalgebra::Isometry3::identity(); 2];
    for (i, side) in Side::BOTH.into_iter().enumerate() {
        let arm = rig.arm(side);
        let mut data = RobotData::new(&arm.model);
        out[i] = to_isometry(&arm.world_from_tcp(&mut data, q[i])?);
    }
    Ok(out)
}

/// Compose every camera of a replaced state (recorded `step` at `original_q`, the new joints in `p`,
/// contact flags `contact`).
#[allow(clippy::too_many_arguments)] // the state, its perturbation and the stage's context
pub(super) fn compose_state(
    cfg: &SceneConfig,
    ctx: &mut RenderContext,
    geometry: &RigGeometry,
    views: &Views,
    plates: &[Option<Plate>],
    t: usize,
    step: &Step,
    original_q: &[Vec<f64>; 2],
    p: &Perturbation,
    contact: [bool; 2],
) -> anyhow::Result<StateScene> {
    let target_q = [p.left.q.clone(), p.right.q.clone()];
    let (src_cams, src_frames) =
        render_cameras(ctx, geometry, views, &views.cameras, qs(original_q))?;
    let (dst_cams, dst_frames) =
        render_cameras(ctx, geometry, views, &views.cameras, qs(&target_q))?;
    let holding: Vec<usize> = (0..2).filter(|&a| contact[a]).collect();
    let (src_tcp, dst_tcp) = (
        tcps(&views.rig, qs(original_q))?,
        tcps(&views.rig, qs(&target_q))?,
    );
    // both TCPs move by one rigid motion in a contact state: the first holding arm's
    let motion = holding.first().map(|&a| dst_tcp[a] * src_tcp[a].inverse());
    let params = cfg.compose();
    let mut out = StateScene {
        composed: Vec::with_capacity(views.cameras.len()),
        records: Vec::with_capacity(views.cameras.len()),
    };
    for (k, &c) in views.cameras.iter().enumerate() {
        let frame = &step.cameras[c];
        let (w, h) = frame.rgb.dimensions();
        let n = (w * h) as usize;
        let depth = (frame.depth.metres.len() == n).then_some(&frame.depth);
        let mounted = views.render[c].mount.is_some();
        let mut moved = None;
        if let (Some(motion), Some(depth), false, true) = (motion, depth, mounted, cfg.carry_object)
        {
            let robot = src_frames[k].covered();
            let gripper = src_frames[k].mask(|l| {
                geometry.is_gripper(l)
                    && side_of(l).is_some_and(|s| holding.contains(&usize::from(s == Side::Right)))
            });
            let points: Vec<Point3<f64>> = holding
                .iter()
                .map(|&a| Point3::from(src_tcp[a].translation.vector))
                .collect();
            let mask = held_object(
                &src_cams[k],
                &frame.rgb,
                depth,
                plates.get(c).and_then(Option::as_ref),
                &robot,
                &gripper,
                &points,
                &cfg.object(),
            );
            if mask.iter().any(|&b| b) {
                moved = Some(move_object(
                    &src_cams[k],
                    &dst_cams[k],
                    &frame.rgb,
                    depth,
                    &mask,
                    &motion,
                ));
            }
        }
        let mut composed = compose(
            &crate::scene::ComposeInput {
                rgb: &frame.rgb,
                depth,
                plate: plates.get(c).and_then(Option::as_ref),
                source_robot: &src_frames[k],
                target_robot: &dst_frames[k],
                object: moved.as_ref(),
                step: t,
            },
            &params,
        );
        if let Some(dir) = std::env::var_os("ROPA_SCENE_DEBUG") {
            let tolerance = params.tolerance;
            debug_dump(
                std::path::Path::new(&dir),
                &views.names[c],
                step.time_ns,
                &frame.rgb,
                plates
                    .get(c)
                    .and_then(Option::as_ref)
                    .map(|p| (p, &tolerance)),
                &composed,
                moved.as_ref(),
            );
        }
        if cfg.depth_fill == crate::scene::DepthFill::Inpaint && !mounted {
            crate::scene::inpaint_depth(&mut composed, INPAINT_DISTANCE_PX);
        }
        if mounted {
            // the camera moves with its arm: nothing of the recorded frame stays where it was
            composed.synth = vec![true; n];
            composed.changed = vec![true; n];
            if let Some(d) = composed.depth.as_mut() {
                d.metres.iter_mut().for_each(|v| *v = f32::NAN);
                composed.depth_fill = vec![true; n];
            }
        }
        out.records.push(ViewScene {
            camera: views.names[c].clone(),
            counts: composed.counts,
            object_source_px: moved.as_ref().map_or(0, |m| m.source_pixels()),
            object_target_px: moved.as_ref().map_or(0, |m| m.target_pixels()),
            mounted,
            changed_runs: run_lengths(&composed.changed),
        });
        out.composed.push((c, composed));
    }
    Ok(out)
}

/// Development aid (`ROPA_SCENE_DEBUG=DIR`): the layers of one composed camera as PNGs.
fn debug_dump(
    dir: &Path,
    camera: &str,
    time_ns: u64,
    rgb: &crate::episode::RgbImage,
    plate: Option<(&Plate, &crate::scene::Tolerance)>,
    composed: &Composed,
    moved: Option<&crate::scene::MovedObject>,
) {
    let (w, h) = rgb.dimensions();
    let mask_img = |m: &[bool]| {
        crate::episode::RgbImage::from_fn(w, h, |x, y| {
            let v = if m[(y * w + x) as usize] { 255 } else { 0 };
            image::Rgb([v, v, v])
        })
    };
    let _ = std::fs::create_dir_all(dir);
    let name = |what: &str| dir.join(format!("{time_ns}_{camera}_{what}.png"));
    let _ = rgb.save(name("source"));
    let _ = composed.rgb.save(name("composed"));
    let _ = mask_img(&composed.synth).save(name("synth"));
    let _ = mask_img(&composed.changed).save(name("changed"));
    if let Some((p, tolerance)) = plate {
        if let Some(img) = crate::episode::RgbImage::from_raw(w, h, p.median(tolerance).0) {
            let _ = img.save(name("plate"));
        }
        let known: Vec<bool> = p.free.iter().map(|&f| f > 0).collect();
        let _ = mask_img(&known).save(name("plate_known"));
    }
    if let Some(m) = moved {
        let _ = mask_img(&m.source).save(name("object_source"));
        let _ = mask_img(&m.footprint).save(name("object_target"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_lengths_round_trip() {
        for mask in [
            vec![],
            vec![true],
            vec![false, false, true, true, true, false],
            vec![true, false, true],
        ] {
            let runs = run_lengths(&mask);
            assert_eq!(from_run_lengths(&runs, mask.len()), Some(mask.clone()));
        }
        assert_eq!(run_lengths(&[true, true, false]), vec![0, 2, 1]);
        assert_eq!(from_run_lengths(&[2, 5], 6), None);
    }
}

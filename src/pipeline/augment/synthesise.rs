//! The synthesis stage of `ropa augment` (the thread holding the Python interpreter): the RGB of each
//! view of a batch of replaced states from the source image, the target skeleton and the goal, then
//! (with a depth model) the depth from the source depth colormap, the new RGB and the skeleton — for
//! a state composed by masks only when the composition left depth pixels to fill. The outputs are
//! whole views; the write stage pastes them into the composed frames. One call per state keeps each
//! state's seeds independent of how states are batched.

use std::path::Path;

use anyhow::Context;
use numpy::ndarray::{Array3, Array4, Axis, Slice};

use super::produce::{Job, Stages};
use crate::episode::{DepthImage, RgbImage};
use crate::synth::{ModelSource, SampleSettings, Synthesiser};
use crate::task::jobs::SynthConfig;
use crate::task::{Task, UsageError};

/// The loaded models and the depth colormap range.
pub(super) struct Models {
    rgb: Synthesiser,
    depth: Option<(Synthesiser, f32, f32)>,
    /// torch's CPU threads.
    pub threads: usize,
}

/// The synthesised images of one replaced state, per view (whole views, before compositing).
pub(super) struct Synthesised {
    pub rgb: Vec<RgbImage>,
    /// `None` without a depth model, or when the composition left no depth to fill.
    pub depth: Option<Vec<DepthImage>>,
}

fn training_depth_range(model: &Path) -> Option<(f32, f32)> {
    let text = std::fs::read_to_string(model.join("ropa_model.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let t = v.get("training")?;
    Some((
        t.get("depth_near")?.as_f64()? as f32,
        t.get("depth_far")?.as_f64()? as f32,
    ))
}

/// A model directory of the config, checked to hold `ropa_model.json`.
fn model_dir(task: &Task, field: &str, path: &Path) -> Result<std::path::PathBuf, UsageError> {
    let dir = task.resolve(path);
    if !dir.join("ropa_model.json").is_file() {
        return Err(UsageError(format!(
            "config {}: synth.{field} = {}: no ropa_model.json there (expected a model directory written by ropa train-controlnet)",
            task.path.display(),
            dir.display()
        )));
    }
    Ok(dir)
}

/// Load one model directory: a model the directory cannot make (missing or unreadable weights, a
/// module not saved, an unknown setting) is a configuration problem (exit 2), any other failure (a
/// device that is not there, out of memory) the job's.
fn load(dir: &Path, device: Option<&str>, field: &str) -> anyhow::Result<Synthesiser> {
    Synthesiser::load(&ModelSource::Run(dir.to_path_buf()), device).map_err(|e| {
        let what = format!("loading synth.{field} {}", dir.display());
        match e.python_kind() {
            Some("ModelError" | "ConfigError" | "FileNotFoundError" | "ValueError") => {
                anyhow::Error::new(UsageError(format!("{what}: {e}")))
            }
            _ => anyhow::Error::new(e).context(what),
        }
    })
}

/// Load the task's models (`[synth] rgb_model`, `depth_model`).
pub(super) fn load_models(task: &Task) -> anyhow::Result<Models> {
    let s = &task.file.synth;
    let Some(rgb_path) = &s.rgb_model else {
        return Err(UsageError(format!(
            "config {}: [synth] rgb_model is not set (a model directory written by ropa train-controlnet)",
            task.path.display()
        ))
        .into());
    };
    let rgb_path = model_dir(task, "rgb_model", rgb_path)?;
    let device = (s.device != "auto").then_some(s.device.as_str());
    crate::synth::start(None, None)?;
    let threads = match s.torch_threads() {
        Some(n) => Synthesiser::set_threads(n)?,
        None => Synthesiser::threads()?,
    };
    let rgb = load(&rgb_path, device, "rgb_model")?;
    let depth = match &s.depth_model {
        None => None,
        Some(p) => {
            let p = model_dir(task, "depth_model", p)?;
            let range = match (s.depth_near_m, s.depth_far_m) {
                (Some(n), Some(f)) => (n, f),
                _ => training_depth_range(&p).ok_or_else(|| {
                    UsageError(format!(
                        "config {}: synth.depth_near_m / depth_far_m not set and {} records no training depth range",
                        task.path.display(),
                        p.display()
                    ))
                })?,
            };
            let m = load(&p, device, "depth_model")?;
            Some((m, range.0, range.1))
        }
    };
    Ok(Models {
        rgb,
        depth,
        threads,
    })
}

fn settings(s: &SynthConfig, depth: bool, seed: u64) -> SampleSettings {
    SampleSettings {
        scheduler: s.scheduler.clone(),
        steps: if depth { s.depth_steps } else { s.steps },
        guidance_scale: s.guidance_scale,
        strength: if depth { s.depth_strength } else { s.strength },
        seed,
        batch_size: s.batch_size,
    }
}

/// The inputs of a batch as arrays (views of all jobs, in order).
struct Inputs {
    src: Array4<u8>,
    skel: Array4<u8>,
    depth: Array3<f32>,
}

fn inputs(jobs: &[Job], nv: usize, (w, h): (usize, usize)) -> Inputs {
    let n = jobs.len() * nv;
    let mut x = Inputs {
        src: Array4::<u8>::zeros((n, h, w, 3)),
        skel: Array4::<u8>::zeros((n, h, w, 3)),
        depth: Array3::<f32>::from_elem((n, h, w), f32::NAN),
    };
    let px = h * w;
    for (j, job) in jobs.iter().enumerate() {
        for v in 0..nv {
            let i = j * nv + v;
            if let Some(d) = x.src.as_slice_mut() {
                d[i * px * 3..(i + 1) * px * 3].copy_from_slice(job.source[v].as_raw());
            }
            if let Some(d) = x.skel.as_slice_mut() {
                d[i * px * 3..(i + 1) * px * 3].copy_from_slice(job.skeleton[v].as_raw());
            }
            if job.source_depth[v].metres.len() == px {
                if let Some(d) = x.depth.as_slice_mut() {
                    d[i * px..(i + 1) * px].copy_from_slice(&job.source_depth[v].metres);
                }
            }
        }
    }
    x
}

/// Synthesise the views of every job of a batch; `what` names the episode in errors.
pub(super) fn synthesise(
    task: &Task,
    models: &Models,
    jobs: &[Job],
    (nv, size): (usize, (u32, u32)),
    goal: &str,
    what: &Path,
    stages: &mut Stages,
) -> anyhow::Result<Vec<Synthesised>> {
    let s = &task.file.synth;
    let (w, h) = (size.0 as usize, size.1 as usize);
    let x = inputs(jobs, nv, (w, h));
    let prompts = vec![goal.to_string(); nv];
    let range = |j: usize| Slice::from(j * nv..(j + 1) * nv);
    let t0 = std::time::Instant::now();
    let mut rgb = Array4::<u8>::zeros((jobs.len() * nv, h, w, 3));
    for (j, job) in jobs.iter().enumerate() {
        let out = models
            .rgb
            .rgb(
                x.src.slice_axis(Axis(0), range(j)),
                x.skel.slice_axis(Axis(0), range(j)),
                &prompts,
                &settings(s, false, job.seed),
            )
            .with_context(|| format!("RGB synthesis, {} step {}", what.display(), job.item))?;
        rgb.slice_axis_mut(Axis(0), range(j)).assign(&out);
    }
    *stages.entry("synth_rgb".into()).or_default() += t0.elapsed().as_secs_f64();
    // a state composed by masks needs the depth model only where geometry left pixels to fill
    let needs_depth: Vec<bool> = jobs
        .iter()
        .map(|job| match &job.scene {
            None => true,
            Some(scene) => scene.composed.iter().any(|(_, c)| c.counts.depth_fill > 0),
        })
        .collect();
    let depth = match &models.depth {
        None => None,
        Some(_) if !needs_depth.contains(&true) => None,
        Some((dm, near, far)) => {
            let t0 = std::time::Instant::now();
            let mut all = Array3::<f32>::from_elem((jobs.len() * nv, h, w), f32::NAN);
            for (j, job) in jobs.iter().enumerate() {
                if !needs_depth[j] {
                    continue;
                }
                let out = dm
                    .depth(
                        x.depth.slice_axis(Axis(0), range(j)),
                        rgb.slice_axis(Axis(0), range(j)),
                        x.skel.slice_axis(Axis(0), range(j)),
                        &prompts,
                        *near,
                        *far,
                        &settings(s, true, job.seed),
                    )
                    .with_context(|| format!("depth synthesis, {}", what.display()))?;
                all.slice_axis_mut(Axis(0), range(j)).assign(&out);
            }
            *stages.entry("synth_depth".into()).or_default() += t0.elapsed().as_secs_f64();
            Some(all)
        }
    };
    let mut out = Vec::with_capacity(jobs.len());
    for (j, &needs) in needs_depth.iter().enumerate() {
        let mut views = Vec::with_capacity(nv);
        let mut depths = Vec::with_capacity(nv);
        for v in 0..nv {
            let i = j * nv + v;
            let data: Vec<u8> = rgb.index_axis(Axis(0), i).iter().copied().collect();
            views.push(
                RgbImage::from_raw(size.0, size.1, data)
                    .ok_or_else(|| anyhow::anyhow!("synthesised image size"))?,
            );
            if let Some(d) = depth.as_ref().filter(|_| needs) {
                depths.push(DepthImage {
                    width: size.0,
                    height: size.1,
                    metres: d.index_axis(Axis(0), i).iter().copied().collect(),
                });
            }
        }
        out.push(Synthesised {
            rgb: views,
            depth: (depth.is_some() && needs).then_some(depths),
        });
    }
    Ok(out)
}

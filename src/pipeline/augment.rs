//! `ropa augment`: the main job. For each episode of the task's dataset:
//!
//! 1. contact flags per arm from the torque residuals ([`crate::cli::contacts::detect`]);
//! 2. every k-th state (`[perturb] every_k`, never frame 0) perturbed and solved by IK
//!    ([`crate::perturb::perturb_state`]); a state with no feasible perturbation is kept as recorded;
//! 3. skeleton images of the new joint state per view ([`super::views::Views`]: each camera, or four
//!    tiled 2×2);
//! 4. RGB synthesis from the source image, the skeleton and the goal; depth synthesis from the source
//!    depth colormap, the new RGB and the skeleton (when `[synth] depth_model` is set; otherwise the
//!    replaced depth is written invalid, and the provenance says so);
//! 5. the augmented copy of the episode: replaced states carry the synthesised images, the new joint
//!    state and the action labels (`[perturb] label_mode`); every other step is written as read.
//!
//! Output under `--out DIR`:
//!
//! ```text
//! DIR/original/<name>.mcap          the input episodes, copied byte for byte (+ <name>.truth.json if any)
//! DIR/augmented/<name>.mcap         the augmented copies (MCAP metadata: ropa.provenance, ropa.augment)
//! DIR/provenance/<name>.json        per k-th state: outcome, contact flags, perturbation, IK errors,
//!                                   optimiser status, synthesis seeds; the recorded joint trajectory
//! DIR/report/index.html             the report (see super::report); DIR/report/contact_sheet.png
//! DIR/manifest.json                 every output file with its size and SHA-256; finished episodes
//! DIR/timing.json                   time per stage of the last run (the only file that varies run to run)
//! ```
//!
//! Concurrency: a producer thread reads, detects contact, perturbs and renders ahead of synthesis
//! and sends batches of `[augment] synth_batch` replaced states over a bounded channel; the main
//! thread (the one holding the Python interpreter) synthesises and writes. At most
//! `[augment] frames_in_flight` steps are held between reading and writing, whatever the episode
//! length. The time the synthesis stage waits for the CPU stages is measured (`synth_wait_s`).
//!
//! Every output file is written under a temporary name and renamed when complete; the manifest is
//! rewritten (atomically) after each episode, so `--resume` after a crash or kill skips finished
//! episodes and redoes the interrupted one. The same config and seed give byte-identical outputs
//! (everything but `timing.json`): perturbations draw from `state_rng(seed, episode, step)` and
//! synthesis seeds are derived from `[synth] seed`, the episode and the step.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::time::{Duration, Instant};

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use nalgebra::Rotation3;
use numpy::ndarray::{Array3, Array4, Axis, Slice};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::config::{OnBadEpisode, SynthConfig};
use super::views::{arm_skeletons, skeleton_options, step_qs, Views};
use crate::cli::config::Task;
use crate::cli::contacts;
use crate::cli::UsageError;
use crate::episode::{
    read_metadata, DepthImage, EpisodeMeta, EpisodeReader, EpisodeWriter, RgbImage, Step,
    WriteOptions,
};
use crate::perturb::{
    perturb_state, state_rng, ArmState as PState, Outcome, PerturbFrame, PerturbScratch,
    Perturbation,
};
use crate::render::RenderContext;
use crate::robot::rig::Side;
use crate::synth::{ModelSource, SampleSettings, Synthesiser};

/// Output format version of `manifest.json` and the provenance files.
pub const AUGMENT_FORMAT_VERSION: u32 = 1;
/// MCAP metadata record with the per-state provenance of an augmented copy.
pub const AUGMENT_RECORD: &str = "ropa.augment";
/// Metadata records copied from the input episode into its augmented copy.
const COPIED_RECORDS: &[&str] = &["ropa.scene"];

/// Flags of `ropa augment`.
#[derive(Debug, Clone)]
pub struct AugmentOptions {
    /// Output directory.
    pub out: PathBuf,
    /// Continue an interrupted run in `out`.
    pub resume: bool,
    /// Draw progress bars (stderr).
    pub progress: bool,
}

/// One k-th state in the provenance.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StateRecord {
    /// Step index.
    pub step: usize,
    /// Step log time, ns.
    pub time_ns: u64,
    /// Contact flags, left and right.
    pub contact: [bool; 2],
    /// `replaced` or `kept`.
    pub outcome: String,
    /// Why it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Details of the optimiser status.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub detail: String,
    /// The perturbation (see [`crate::perturb::Perturbation`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<Perturbation>,
    /// The recorded joint state of the arms' models (full q), left and right.
    pub original_q: [Vec<f64>; 2],
    /// The recorded action of the arms' models (full q), left and right.
    pub original_action: [Vec<f64>; 2],
    /// Synthesis seed per view.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub synthesis_seeds: Vec<u64>,
    /// `synthesised`, `invalidated` (no depth model) or empty.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub depth: String,
}

/// Provenance of one augmented episode (`DIR/provenance/<name>.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeProvenance {
    /// [`AUGMENT_FORMAT_VERSION`].
    pub format_version: u32,
    /// Episode index in the dataset (sorted file names).
    pub episode_index: usize,
    /// The input file.
    pub source: PathBuf,
    /// Views synthesised (camera names, or `tiled`).
    pub views: Vec<String>,
    /// Steps in the episode.
    pub steps: usize,
    /// Every k-th state.
    pub states: Vec<StateRecord>,
    /// Recorded model joint vectors per step, left and right (for the report's plots).
    pub trajectory: [Vec<Vec<f64>>; 2],
}

/// One finished episode in the manifest.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestEpisode {
    /// Index in the dataset.
    pub index: usize,
    /// Input file.
    pub source: PathBuf,
    /// Outputs, relative to DIR.
    pub original: String,
    /// See `original`.
    pub augmented: String,
    /// See `original`.
    pub provenance: String,
    /// Steps.
    pub steps: usize,
    /// Replaced states.
    pub replaced: usize,
    /// Kept k-th states.
    pub kept: usize,
}

/// A file in the manifest.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestFile {
    /// Relative to DIR.
    pub path: String,
    /// Bytes.
    pub bytes: u64,
    /// Hex SHA-256.
    pub sha256: String,
}

/// `DIR/manifest.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
pub struct Manifest {
    /// [`AUGMENT_FORMAT_VERSION`].
    pub format_version: u32,
    /// ropa version.
    pub ropa_version: String,
    /// The task config (path) and the SHA-256 of its text.
    pub config: PathBuf,
    /// See `config`.
    pub config_sha256: String,
    /// Finished episodes, by index.
    pub episodes: Vec<ManifestEpisode>,
    /// Episodes that failed: path and error.
    pub failed: Vec<(PathBuf, String)>,
    /// Every output file but `manifest.json` and `timing.json`.
    pub files: Vec<ManifestFile>,
}

/// Counts and stage times of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    /// Episodes processed now / skipped as finished (resume) / failed.
    pub episodes_done: usize,
    /// See `episodes_done`.
    pub episodes_skipped: usize,
    /// See `episodes_done`.
    pub episodes_failed: usize,
    /// Steps written (augmented copies).
    pub steps: usize,
    /// k-th states replaced.
    pub replaced: usize,
    /// k-th states kept, by reason.
    pub kept: BTreeMap<String, usize>,
    /// Kept k-th states whose last failed attempt was an IK failure (state or action label).
    pub kept_ik_failed: usize,
    /// k-th states in contact (either arm).
    pub contact_states: usize,
    /// Synthesised frames (views × replaced states).
    pub frames_synthesised: usize,
    /// Seconds per stage.
    pub stages_s: BTreeMap<String, f64>,
    /// Seconds the synthesis stage waited for the CPU stages.
    pub synth_wait_s: f64,
    /// Wall time, s.
    pub wall_s: f64,
}

/// A replaced state on its way to synthesis.
struct Job {
    item: usize,
    seed: u64,
    source: Vec<RgbImage>,
    source_depth: Vec<DepthImage>,
    skeleton: Vec<image::RgbImage>,
    /// Composite mask per view (1 = synthesised pixel), when `composite_dilate_px > 0`.
    mask: Vec<Vec<bool>>,
    perturbation: Perturbation,
}

struct Item {
    step: Step,
    record: Option<StateRecord>,
}

enum Msg {
    Start {
        index: usize,
        file: PathBuf,
        meta: Box<EpisodeMeta>,
        views: Views,
        steps: usize,
    },
    Batch {
        items: Vec<Item>,
        jobs: Vec<Job>,
    },
    End {
        trajectory: [Vec<Vec<f64>>; 2],
        stages: BTreeMap<String, f64>,
    },
    Failed {
        index: usize,
        file: PathBuf,
        error: String,
    },
}

fn sha256_file(path: &Path) -> anyhow::Result<(u64, String)> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f
            .read(&mut buf)
            .with_context(|| format!("reading {}", path.display()))?;
        if k == 0 {
            break;
        }
        n += k as u64;
        h.update(&buf[..k]);
    }
    Ok((n, format!("{:x}", h.finalize())))
}

/// Write `bytes` to `path` through a temporary file beside it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

fn copy_atomic(from: &Path, to: &Path) -> anyhow::Result<()> {
    let dir = to.parent().unwrap_or(Path::new("."));
    let name = to
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::copy(from, &tmp)
        .with_context(|| format!("copying {} to {}", from.display(), tmp.display()))?;
    std::fs::rename(&tmp, to)
        .with_context(|| format!("renaming {} to {}", tmp.display(), to.display()))
}

/// Remove temporary files (`.NAME.tmp-…`) a killed run left in `dir`.
fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.contains(".tmp-") {
            let p = e.path();
            let _ = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
        }
    }
}

fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The synthesis seed of the first view of state `step` of episode `episode` (view `v` adds `v`),
/// kept below 2^53 so it survives JSON and torch unchanged.
pub fn synthesis_seed(base: u64, episode: usize, step: usize) -> u64 {
    mix(mix(base, episode as u64), step as u64) & ((1 << 52) - 1)
}

/// Model joint vector of a recorded action.
fn action_q(task: &Task, side: Side, step: &Step) -> anyhow::Result<Vec<f64>> {
    let a = match side {
        Side::Left => &step.left.action,
        Side::Right => &step.right.action,
    };
    crate::cli::render_skeleton::episode_values_to_q(
        task,
        side,
        &a.joint_positions,
        a.gripper,
        "action joint targets",
    )
}

/// Write model joint vectors `q`, `action` back into a step's arm state (episode joint order).
fn set_arm(task: &Task, side: Side, step: &mut Step, q: &[f64], action: &[f64]) {
    let (state, map) = match side {
        Side::Left => (&mut step.left, &task.episode_to_q[0]),
        Side::Right => (&mut step.right, &task.episode_to_q[1]),
    };
    let n = map.len() - 1;
    for (i, &qi) in map.iter().enumerate().take(n) {
        state.positions[i] = q[qi];
        state.action.joint_positions[i] = action[qi];
    }
    state.gripper_position = q[map[n]];
    state.action.gripper = action[map[n]];
}

/// Pixels that differ from the background colour, dilated by `r` (square window).
fn skeleton_mask(images: &[&image::RgbImage], background: [u8; 3], r: u32) -> Vec<bool> {
    let (w, h) = images[0].dimensions();
    let (w, h) = (w as usize, h as usize);
    let mut m = vec![false; w * h];
    for img in images {
        for (i, p) in img.pixels().enumerate() {
            if p.0.iter().zip(background).any(|(a, b)| a.abs_diff(b) > 8) {
                m[i] = true;
            }
        }
    }
    dilate(&m, w, h, r as usize)
}

/// Binary dilation with a `(2r+1)²` square, separably.
pub fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            tmp[y * w + x] = m[y * w + a..=y * w + b].iter().any(|&v| v);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).any(|yy| tmp[yy * w + x]);
        }
    }
    out
}

fn to_rgb(img: image::RgbImage) -> RgbImage {
    let (width, height) = img.dimensions();
    RgbImage {
        width,
        height,
        data: img.into_raw(),
    }
}

fn to_image(img: &RgbImage) -> anyhow::Result<image::RgbImage> {
    image::RgbImage::from_raw(img.width, img.height, img.data.clone())
        .ok_or_else(|| anyhow::anyhow!("image buffer does not match {}x{}", img.width, img.height))
}

/// The producer: reads, detects contact, perturbs and renders; sends to `tx`.
fn produce(
    task: &Task,
    files: &[(usize, PathBuf)],
    composite_px: u32,
    synth_seed: u64,
    tx: &SyncSender<Msg>,
) -> anyhow::Result<()> {
    let aug = &task.file.augment;
    let mut ctx: Option<RenderContext> = None;
    for (index, file) in files {
        let result = produce_episode(task, *index, file, composite_px, synth_seed, &mut ctx, tx);
        match result {
            Ok(()) => {}
            Err(err) => {
                let error = crate::cli::error_chain(&err);
                if tx
                    .send(Msg::Failed {
                        index: *index,
                        file: file.clone(),
                        error,
                    })
                    .is_err()
                {
                    return Ok(()); // the consumer stopped
                }
                if aug.on_bad_episode == OnBadEpisode::Fail {
                    return Ok(());
                }
            }
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn produce_episode(
    task: &Task,
    index: usize,
    file: &Path,
    composite_px: u32,
    synth_seed: u64,
    ctx: &mut Option<RenderContext>,
    tx: &SyncSender<Msg>,
) -> anyhow::Result<()> {
    let mut stages: BTreeMap<String, f64> = BTreeMap::new();
    let add = |stages: &mut BTreeMap<String, f64>, name: &str, t: Instant| {
        *stages.entry(name.to_string()).or_default() += t.elapsed().as_secs_f64();
    };
    let t0 = Instant::now();
    let contacts = contacts::detect(task, file)?;
    add(&mut stages, "contact", t0);
    let t0 = Instant::now();
    let reader = EpisodeReader::open(file, &task.file.episode)
        .with_context(|| format!("reading {}", file.display()))?;
    let meta = reader.meta().clone();
    let views = Views::of(task, &meta, file)?;
    let steps = reader.report().steps;
    add(&mut stages, "read", t0);
    if tx
        .send(Msg::Start {
            index,
            file: file.to_path_buf(),
            meta: Box::new(meta.clone()),
            views: views.clone(),
            steps,
        })
        .is_err()
    {
        return Ok(());
    }
    if ctx.is_none() {
        *ctx = Some(RenderContext::new().context("starting the renderer")?);
    }
    let Some(ctx) = ctx.as_mut() else {
        anyhow::bail!("no renderer");
    };
    let pcfg = &task.file.perturb;
    let aug = &task.file.augment;
    let frame_rotation = match pcfg.frame {
        PerturbFrame::World => Rotation3::identity(),
        PerturbFrame::Camera => meta.cameras[0]
            .world_from_camera
            .rotation
            .to_rotation_matrix(),
    };
    let options = skeleton_options(task);
    let background = task.file.skeleton.background;
    let mut scratch = PerturbScratch::new(&task.rig);
    let mut trajectory: [Vec<Vec<f64>>; 2] = [Vec::new(), Vec::new()];
    let mut items: Vec<Item> = Vec::new();
    let mut jobs: Vec<Job> = Vec::new();
    let mut t_read = Instant::now();
    for (t, step) in reader.steps()?.enumerate() {
        let step = step.with_context(|| format!("reading step {t} of {}", file.display()))?;
        add(&mut stages, "read", t_read);
        let q = step_qs(task, &step).with_context(|| format!("step {t}"))?;
        trajectory[0].push(q[0].clone());
        trajectory[1].push(q[1].clone());
        let mut record = None;
        if pcfg.is_replaced(t) {
            let t0 = Instant::now();
            let contact = [
                contacts.left.get(t).copied().unwrap_or(0) != 0,
                contacts.right.get(t).copied().unwrap_or(0) != 0,
            ];
            let actions = [
                action_q(task, Side::Left, &step).with_context(|| format!("step {t}"))?,
                action_q(task, Side::Right, &step).with_context(|| format!("step {t}"))?,
            ];
            let left = PState {
                q: q[0].clone(),
                action: actions[0].clone(),
            };
            let right = PState {
                q: q[1].clone(),
                action: actions[1].clone(),
            };
            let mut rng = state_rng(pcfg.seed, index as u64, t as u64);
            let outcome = perturb_state(
                &task.rig,
                &mut scratch,
                pcfg,
                &left,
                &right,
                contact[0] || contact[1],
                &frame_rotation,
                &mut rng,
            )
            .with_context(|| format!("perturbing step {t}"))?;
            add(&mut stages, "perturb", t0);
            let mut rec = StateRecord {
                step: t,
                time_ns: step.time_ns,
                contact,
                outcome: String::new(),
                reason: None,
                detail: String::new(),
                perturbation: None,
                original_q: q.clone(),
                original_action: actions,
                synthesis_seeds: Vec::new(),
                depth: String::new(),
            };
            match outcome {
                Outcome::Replaced(p) => {
                    let t0 = Instant::now();
                    let arms = arm_skeletons(task, [&p.left.q, &p.right.q])
                        .with_context(|| format!("step {t}: target skeleton"))?;
                    let skeleton = views.skeletons(ctx, &arms, &options)?;
                    let mask = if composite_px > 0 {
                        let src_arms = arm_skeletons(task, [&q[0], &q[1]])
                            .with_context(|| format!("step {t}: source skeleton"))?;
                        let src = views.skeletons(ctx, &src_arms, &options)?;
                        skeleton
                            .iter()
                            .zip(&src)
                            .map(|(a, b)| skeleton_mask(&[a, b], background, composite_px))
                            .collect()
                    } else {
                        Vec::new()
                    };
                    let source = views.rgb(&step)?.into_iter().map(to_rgb).collect();
                    let source_depth = views.depth(&step);
                    add(&mut stages, "render", t0);
                    rec.outcome = "replaced".into();
                    rec.detail = format!("{:?}", p.method).to_lowercase();
                    let seed = synthesis_seed(synth_seed, index, t);
                    rec.synthesis_seeds = (0..views.len() as u64).map(|v| seed + v).collect();
                    rec.perturbation = Some((*p).clone());
                    jobs.push(Job {
                        item: items.len(),
                        seed,
                        source,
                        source_depth,
                        skeleton,
                        mask,
                        perturbation: *p,
                    });
                }
                Outcome::Kept { reason, detail, .. } => {
                    rec.outcome = "kept".into();
                    rec.reason = Some(
                        serde_json::to_value(reason)
                            .ok()
                            .and_then(|v| v.as_str().map(str::to_string))
                            .unwrap_or_default(),
                    );
                    rec.detail = detail;
                }
            }
            record = Some(rec);
        }
        items.push(Item { step, record });
        // a batch holds at most half the frames in flight: one is synthesised while the next is prepared
        if jobs.len() >= aug.synth_batch || items.len() >= aug.frames_in_flight / 2 {
            let msg = Msg::Batch {
                items: std::mem::take(&mut items),
                jobs: std::mem::take(&mut jobs),
            };
            if tx.send(msg).is_err() {
                return Ok(());
            }
        }
        t_read = Instant::now();
    }
    if !items.is_empty() {
        let _ = tx.send(Msg::Batch { items, jobs });
    }
    let _ = tx.send(Msg::End { trajectory, stages });
    Ok(())
}

/// The loaded models and the depth range.
struct Models {
    rgb: Synthesiser,
    depth: Option<(Synthesiser, f32, f32)>,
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

fn load_models(task: &Task) -> anyhow::Result<Models> {
    let s = &task.file.synth;
    let Some(rgb_path) = &s.rgb_model else {
        return Err(UsageError(format!(
            "config {}: [synth] rgb_model is not set (a model directory written by ropa train-controlnet)",
            task.path.display()
        ))
        .into());
    };
    let rgb_path = SynthConfig::resolve(&task.path, rgb_path);
    if !rgb_path.join("ropa_model.json").is_file() {
        return Err(UsageError(format!(
            "config {}: synth.rgb_model = {}: no ropa_model.json there (expected a model directory written by ropa train-controlnet)",
            task.path.display(),
            rgb_path.display()
        ))
        .into());
    }
    let device = (s.device != "auto").then_some(s.device.as_str());
    let rgb = Synthesiser::load(&ModelSource::Run(rgb_path.clone()), device)
        .with_context(|| format!("loading synth.rgb_model {}", rgb_path.display()))?;
    let depth = match &s.depth_model {
        None => None,
        Some(p) => {
            let p = SynthConfig::resolve(&task.path, p);
            if !p.join("ropa_model.json").is_file() {
                return Err(UsageError(format!(
                    "config {}: synth.depth_model = {}: no ropa_model.json there",
                    task.path.display(),
                    p.display()
                ))
                .into());
            }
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
            let m = Synthesiser::load(&ModelSource::Run(p.clone()), device)
                .with_context(|| format!("loading synth.depth_model {}", p.display()))?;
            Some((m, range.0, range.1))
        }
    };
    Ok(Models { rgb, depth })
}

/// State of the episode being written.
struct Current {
    index: usize,
    file: PathBuf,
    name: String,
    views: Views,
    writer: EpisodeWriter,
    records: Vec<StateRecord>,
    steps: usize,
    goal: String,
}

/// Synthesise one batch and write its steps.
fn synthesise_batch(
    task: &Task,
    models: &Models,
    cur: &mut Current,
    mut items: Vec<Item>,
    jobs: Vec<Job>,
    stages: &mut BTreeMap<String, f64>,
    summary: &mut Summary,
) -> anyhow::Result<()> {
    let s = &task.file.synth;
    if !jobs.is_empty() {
        let nv = cur.views.len();
        let (w, h) = cur.views.size();
        let (w, h) = (w as usize, h as usize);
        let n = jobs.len() * nv;
        let mut src = Array4::<u8>::zeros((n, h, w, 3));
        let mut skel = Array4::<u8>::zeros((n, h, w, 3));
        let mut depth = Array3::<f32>::from_elem((n, h, w), f32::NAN);
        for (j, job) in jobs.iter().enumerate() {
            for v in 0..nv {
                let i = j * nv + v;
                let slot = src
                    .as_slice_mut()
                    .map(|d| &mut d[i * h * w * 3..(i + 1) * h * w * 3]);
                if let Some(slot) = slot {
                    slot.copy_from_slice(&job.source[v].data);
                }
                if let Some(slot) = skel.as_slice_mut() {
                    slot[i * h * w * 3..(i + 1) * h * w * 3]
                        .copy_from_slice(job.skeleton[v].as_raw());
                }
                if job.source_depth[v].metres.len() == h * w {
                    if let Some(slot) = depth.as_slice_mut() {
                        slot[i * h * w..(i + 1) * h * w]
                            .copy_from_slice(&job.source_depth[v].metres);
                    }
                }
            }
        }
        // one call per job keeps each state's seeds independent of how states are batched
        let prompts = vec![cur.goal.clone(); nv];
        let t0 = Instant::now();
        let mut rgb_out = Array4::<u8>::zeros((n, h, w, 3));
        for (j, job) in jobs.iter().enumerate() {
            let r = j * nv..(j + 1) * nv;
            let settings = SampleSettings {
                scheduler: s.scheduler.clone(),
                steps: s.steps,
                guidance_scale: s.guidance_scale,
                strength: s.strength,
                seed: job.seed,
                batch_size: s.batch_size,
            };
            let out = models
                .rgb
                .rgb(
                    src.slice_axis(Axis(0), Slice::from(r.clone())),
                    skel.slice_axis(Axis(0), Slice::from(r.clone())),
                    &prompts,
                    &settings,
                )
                .with_context(|| {
                    format!(
                        "RGB synthesis, {} step {}",
                        cur.file.display(),
                        items[job.item].step.time_ns
                    )
                })?;
            rgb_out.slice_axis_mut(Axis(0), Slice::from(r)).assign(&out);
        }
        *stages.entry("synth_rgb".into()).or_default() += t0.elapsed().as_secs_f64();
        // composite: source pixels outside the dilated skeletons
        for (j, job) in jobs.iter().enumerate() {
            if job.mask.is_empty() {
                continue;
            }
            for v in 0..nv {
                let i = j * nv + v;
                let m = &job.mask[v];
                let srcv = &job.source[v].data;
                if let Some(out) = rgb_out.as_slice_mut() {
                    let o = &mut out[i * h * w * 3..(i + 1) * h * w * 3];
                    for (p, &keep_synth) in m.iter().enumerate() {
                        if !keep_synth {
                            o[3 * p..3 * p + 3].copy_from_slice(&srcv[3 * p..3 * p + 3]);
                        }
                    }
                }
            }
        }
        let depth_out = match &models.depth {
            Some((dm, near, far)) => {
                let t0 = Instant::now();
                let mut all = Array3::<f32>::from_elem((n, h, w), f32::NAN);
                for (j, job) in jobs.iter().enumerate() {
                    let r = j * nv..(j + 1) * nv;
                    let settings = SampleSettings {
                        scheduler: s.scheduler.clone(),
                        steps: s.depth_steps,
                        guidance_scale: s.guidance_scale,
                        strength: s.depth_strength,
                        seed: job.seed,
                        batch_size: s.batch_size,
                    };
                    let out = dm
                        .depth(
                            depth.slice_axis(Axis(0), Slice::from(r.clone())),
                            rgb_out.slice_axis(Axis(0), Slice::from(r.clone())),
                            skel.slice_axis(Axis(0), Slice::from(r.clone())),
                            &prompts,
                            *near,
                            *far,
                            &settings,
                        )
                        .with_context(|| format!("depth synthesis, {}", cur.file.display()))?;
                    all.slice_axis_mut(Axis(0), Slice::from(r)).assign(&out);
                }
                for (j, job) in jobs.iter().enumerate() {
                    if job.mask.is_empty() {
                        continue;
                    }
                    for v in 0..nv {
                        let i = j * nv + v;
                        let sd = &job.source_depth[v].metres;
                        if let Some(out) = all.as_slice_mut() {
                            let o = &mut out[i * h * w..(i + 1) * h * w];
                            for (p, &keep_synth) in job.mask[v].iter().enumerate() {
                                if !keep_synth && sd.len() == h * w {
                                    o[p] = sd[p];
                                }
                            }
                        }
                    }
                }
                *stages.entry("synth_depth".into()).or_default() += t0.elapsed().as_secs_f64();
                Some(all)
            }
            None => None,
        };
        summary.frames_synthesised += n;
        // assemble the replaced steps
        for (j, job) in jobs.into_iter().enumerate() {
            let item = &mut items[job.item];
            let p = &job.perturbation;
            set_arm(task, Side::Left, &mut item.step, &p.left.q, &p.left.action);
            set_arm(
                task,
                Side::Right,
                &mut item.step,
                &p.right.q,
                &p.right.action,
            );
            let mut views_rgb = Vec::with_capacity(nv);
            let mut views_depth = Vec::with_capacity(nv);
            for v in 0..nv {
                let i = j * nv + v;
                let data = rgb_out
                    .index_axis(Axis(0), i)
                    .iter()
                    .copied()
                    .collect::<Vec<u8>>();
                views_rgb.push(
                    image::RgbImage::from_raw(w as u32, h as u32, data)
                        .ok_or_else(|| anyhow::anyhow!("synthesised image size"))?,
                );
                let metres = match &depth_out {
                    Some(d) => d.index_axis(Axis(0), i).iter().copied().collect(),
                    None => vec![f32::NAN; w * h],
                };
                views_depth.push(DepthImage {
                    width: w as u32,
                    height: h as u32,
                    metres,
                });
            }
            for (cam, img) in cur.views.untile(&views_rgb)? {
                item.step.cameras[cam].rgb = to_rgb(img);
            }
            for (cam, d) in cur.views.untile_depth(&views_depth) {
                item.step.cameras[cam].depth = d;
            }
            if let Some(rec) = item.record.as_mut() {
                rec.depth = if depth_out.is_some() {
                    "synthesised".into()
                } else {
                    "invalidated".into()
                };
            }
        }
    }
    let t0 = Instant::now();
    for item in items {
        cur.writer
            .write_step(&item.step)
            .with_context(|| format!("writing the augmented copy of {}", cur.file.display()))?;
        cur.steps += 1;
        if let Some(rec) = item.record {
            if rec.contact[0] || rec.contact[1] {
                summary.contact_states += 1;
            }
            if rec.outcome == "replaced" {
                summary.replaced += 1;
            } else {
                *summary
                    .kept
                    .entry(rec.reason.clone().unwrap_or_default())
                    .or_default() += 1;
                if rec.detail.contains("IK failed") {
                    summary.kept_ik_failed += 1;
                }
            }
            cur.records.push(rec);
        }
    }
    *stages.entry("write".into()).or_default() += t0.elapsed().as_secs_f64();
    Ok(())
}

fn bar_style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar())
}

fn relative(out: &Path, p: &Path) -> String {
    p.strip_prefix(out)
        .unwrap_or(p)
        .to_string_lossy()
        .into_owned()
}

/// Add (or refresh) the manifest entries of one finished episode's files, hashed once.
fn add_episode_files(
    out: &Path,
    manifest: &mut Manifest,
    e: &ManifestEpisode,
) -> anyhow::Result<()> {
    let mut paths = vec![
        out.join(&e.original),
        out.join(&e.augmented),
        out.join(&e.provenance),
    ];
    let truth = out.join(&e.original).with_extension("truth.json");
    if truth.is_file() {
        paths.push(truth);
    }
    for p in paths {
        let (bytes, sha256) = sha256_file(&p)?;
        let path = relative(out, &p);
        manifest.files.retain(|f| f.path != path);
        manifest.files.push(ManifestFile {
            path,
            bytes,
            sha256,
        });
    }
    manifest.files.sort_by(|a, b| a.path.cmp(&b.path));
    Ok(())
}

/// Keep the file entries of the manifest's episodes only.
fn prune_files(manifest: &mut Manifest) {
    let keep: Vec<String> = manifest
        .episodes
        .iter()
        .flat_map(|e| {
            [
                e.original.clone(),
                e.augmented.clone(),
                e.provenance.clone(),
                Path::new(&e.original)
                    .with_extension("truth.json")
                    .to_string_lossy()
                    .into_owned(),
            ]
        })
        .collect();
    manifest.files.retain(|f| keep.contains(&f.path));
}

fn save_manifest(out: &Path, manifest: &Manifest) -> anyhow::Result<()> {
    write_atomic(
        &out.join("manifest.json"),
        format!("{}\n", serde_json::to_string_pretty(manifest)?).as_bytes(),
    )
}

/// Load the manifest of `out` for `--resume` (checking the config is unchanged), or check that
/// `out` is free to use.
fn open_output(task: &Task, options: &AugmentOptions) -> anyhow::Result<Manifest> {
    let out = &options.out;
    let config_sha = format!("{:x}", Sha256::digest(task.text.as_bytes()));
    let manifest_path = out.join("manifest.json");
    if out.exists() && !out.is_dir() {
        return Err(UsageError(format!(
            "--out {}: exists and is not a directory",
            out.display()
        ))
        .into());
    }
    if manifest_path.is_file() {
        if !options.resume {
            return Err(UsageError(format!(
                "--out {} already holds a ropa augment output (manifest.json): use --resume to continue it, or another --out",
                out.display()
            ))
            .into());
        }
        let text = std::fs::read_to_string(&manifest_path)
            .with_context(|| format!("reading {}", manifest_path.display()))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {e}", manifest_path.display()))?;
        if manifest.config_sha256 != config_sha {
            return Err(UsageError(format!(
                "--resume: the config {} changed since {} was started; use a new --out",
                task.path.display(),
                out.display()
            ))
            .into());
        }
        return Ok(manifest);
    }
    if out.is_dir() {
        let user_files = std::fs::read_dir(out)
            .with_context(|| format!("reading {}", out.display()))?
            .flatten()
            .any(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                let ours = matches!(
                    n.as_str(),
                    "original" | "augmented" | "provenance" | "report"
                ) || (n.starts_with('.') && n.contains(".tmp-"));
                !ours
            });
        if user_files && !options.resume {
            return Err(UsageError(format!(
                "--out {} is not empty and holds no ropa augment output: refusing to write into it",
                out.display()
            ))
            .into());
        }
    }
    Ok(Manifest {
        format_version: AUGMENT_FORMAT_VERSION,
        ropa_version: env!("CARGO_PKG_VERSION").to_string(),
        config: task
            .path
            .canonicalize()
            .unwrap_or_else(|_| task.path.clone()),
        config_sha256: config_sha,
        ..Manifest::default()
    })
}

/// Run the job. Returns the summary; bad episodes (skipped) are listed in the manifest and make
/// the caller exit with 1.
pub fn run(task: &Task, options: &AugmentOptions) -> anyhow::Result<(Summary, Manifest)> {
    let wall = Instant::now();
    task.file
        .augment
        .validate()
        .map_err(|e| UsageError(format!("config {}: {e}", task.path.display())))?;
    task.file
        .synth
        .validate()
        .map_err(|e| UsageError(format!("config {}: {e}", task.path.display())))?;
    let out = options.out.clone();
    let mut manifest = open_output(task, options)?;
    for sub in ["original", "augmented", "provenance"] {
        let d = out.join(sub);
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        remove_stale_temporaries(&d);
    }
    remove_stale_temporaries(&out);
    let all_files: Vec<PathBuf> = task
        .episode_files()?
        .into_iter()
        .map(|f| f.canonicalize().unwrap_or(f))
        .collect();
    // refuse to write over an input
    let out_canon = out.canonicalize().unwrap_or_else(|_| out.clone());
    for f in &all_files {
        if let Ok(c) = f.canonicalize() {
            if c.starts_with(&out_canon) {
                return Err(UsageError(format!(
                    "input episode {} lies inside --out {}: refusing to overwrite inputs",
                    f.display(),
                    out.display()
                ))
                .into());
            }
        }
    }
    let mut summary = Summary::default();
    let done = |m: &Manifest, i: usize| -> bool {
        m.episodes.iter().any(|e| {
            e.index == i
                && [&e.original, &e.augmented, &e.provenance]
                    .iter()
                    .all(|p| out.join(p).is_file())
        })
    };
    let todo: Vec<(usize, PathBuf)> = all_files
        .iter()
        .cloned()
        .enumerate()
        .filter(|(i, _)| !done(&manifest, *i))
        .collect();
    summary.episodes_skipped = all_files.len() - todo.len();
    manifest.episodes.retain(|e| done_check(&out, e));
    prune_files(&mut manifest);
    manifest.failed.clear();

    let models = if todo.is_empty() {
        None
    } else {
        let t0 = Instant::now();
        let m = load_models(task)?;
        summary
            .stages_s
            .insert("load_models".into(), t0.elapsed().as_secs_f64());
        Some(m)
    };

    let multi = MultiProgress::new();
    if !options.progress {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let ep_bar = multi.add(ProgressBar::new(all_files.len() as u64));
    ep_bar.set_style(bar_style(
        "episodes {bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}] {msg}",
    ));
    ep_bar.set_position(summary.episodes_skipped as u64);
    let frame_bar = multi.add(ProgressBar::new(0));
    frame_bar.set_style(bar_style(
        "steps    {bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}] {per_sec}",
    ));

    let (tx, rx): (SyncSender<Msg>, Receiver<Msg>) = sync_channel(
        (task.file.augment.frames_in_flight / task.file.augment.synth_batch.max(1)).max(1),
    );
    let composite_px = task.file.synth.composite_dilate_px;
    let synth_seed = task.file.synth.seed;
    let stop_on_bad = task.file.augment.on_bad_episode == OnBadEpisode::Fail;
    let result = std::thread::scope(|scope| -> anyhow::Result<()> {
        let todo = &todo;
        let producer = scope.spawn(move || {
            let tx = tx; // dropped when the producer ends, so the consumer sees the end
            produce(task, todo, composite_px, synth_seed, &tx)
        });
        let consumed = consume(
            task,
            &out,
            models.as_ref(),
            &rx,
            &mut manifest,
            &mut summary,
            &ep_bar,
            &frame_bar,
            stop_on_bad,
        );
        drop(rx);
        let produced = producer
            .join()
            .map_err(|_| anyhow::anyhow!("the reading/rendering thread panicked"))?;
        consumed?;
        produced
    });
    ep_bar.finish_and_clear();
    frame_bar.finish_and_clear();
    result?;
    manifest.episodes.sort_by_key(|e| e.index);
    prune_files(&mut manifest);
    save_manifest(&out, &manifest)?;
    let t0 = Instant::now();
    super::report::write_report(task, &out, &manifest)?;
    summary
        .stages_s
        .insert("report".into(), t0.elapsed().as_secs_f64());
    summary.wall_s = wall.elapsed().as_secs_f64();
    write_atomic(
        &out.join("timing.json"),
        format!("{}\n", serde_json::to_string_pretty(&summary)?).as_bytes(),
    )?;
    Ok((summary, manifest))
}

fn done_check(out: &Path, e: &ManifestEpisode) -> bool {
    [&e.original, &e.augmented, &e.provenance]
        .iter()
        .all(|p| out.join(p).is_file())
}

#[allow(clippy::too_many_arguments)]
fn consume(
    task: &Task,
    out: &Path,
    models: Option<&Models>,
    rx: &Receiver<Msg>,
    manifest: &mut Manifest,
    summary: &mut Summary,
    ep_bar: &ProgressBar,
    frame_bar: &ProgressBar,
    stop_on_bad: bool,
) -> anyhow::Result<()> {
    let mut cur: Option<Current> = None;
    let mut stages: BTreeMap<String, f64> = BTreeMap::new();
    loop {
        let t_wait = Instant::now();
        let Ok(msg) = rx.recv() else {
            break;
        };
        let waited = t_wait.elapsed();
        match msg {
            Msg::Start {
                index,
                file,
                meta,
                views,
                steps,
            } => {
                let name = file
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| format!("episode_{index:04}.mcap"));
                let mut meta = *meta;
                meta.provenance
                    .insert("ropa.version".into(), env!("CARGO_PKG_VERSION").into());
                meta.provenance.insert("ropa.job".into(), "augment".into());
                meta.provenance
                    .insert("source".into(), file.to_string_lossy().into_owned());
                meta.provenance.insert("config".into(), task.text.clone());
                meta.provenance
                    .insert("perturb.seed".into(), task.file.perturb.seed.to_string());
                meta.provenance
                    .insert("synth.seed".into(), task.file.synth.seed.to_string());
                meta.provenance.insert(
                    "label_mode".into(),
                    format!("{:?}", task.file.perturb.label_mode).to_lowercase(),
                );
                let target = out.join("augmented").join(&name);
                let writer = EpisodeWriter::create(
                    &target,
                    &task.file.episode,
                    &meta,
                    &WriteOptions {
                        overwrite: true,
                        inputs: vec![file.clone()],
                        ..WriteOptions::default()
                    },
                )
                .with_context(|| format!("creating {}", target.display()))?;
                let mut writer = writer;
                for record in COPIED_RECORDS {
                    if let Ok(Some(m)) = read_metadata(&file, record) {
                        writer.write_metadata(record, m).with_context(|| {
                            format!("copying metadata {record} into {}", target.display())
                        })?;
                    }
                }
                frame_bar.set_length(steps as u64);
                frame_bar.set_position(0);
                ep_bar.set_message(name.clone());
                cur = Some(Current {
                    index,
                    file,
                    name,
                    views,
                    writer,
                    records: Vec::new(),
                    steps: 0,
                    goal: meta.language_goal.clone().unwrap_or_default(),
                });
                stages.clear();
            }
            Msg::Batch { items, jobs } => {
                let (Some(c), Some(models)) = (cur.as_mut(), models) else {
                    anyhow::bail!("internal: a batch without an episode");
                };
                if !jobs.is_empty() {
                    summary.synth_wait_s += waited.as_secs_f64();
                }
                let n = items.len();
                synthesise_batch(task, models, c, items, jobs, &mut stages, summary)?;
                frame_bar.inc(n as u64);
            }
            Msg::End {
                trajectory,
                stages: cpu,
            } => {
                let Some(c) = cur.take() else {
                    anyhow::bail!("internal: an end without an episode");
                };
                for (k, v) in cpu.iter().chain(stages.iter()) {
                    *summary.stages_s.entry(k.clone()).or_default() += v;
                }
                finish_episode(task, out, c, trajectory, manifest, summary)?;
                ep_bar.inc(1);
            }
            Msg::Failed { index, file, error } => {
                // drop the half-written copy (its temporary file is removed)
                if let Some(c) = cur.take() {
                    drop(c.writer);
                }
                tracing::error!("episode {index} ({}) skipped: {error}", file.display());
                eprintln!("error: episode {} skipped: {error}", file.display());
                manifest.failed.push((file, error));
                summary.episodes_failed += 1;
                save_manifest(out, manifest)?;
                ep_bar.inc(1);
                if stop_on_bad {
                    break;
                }
            }
        }
        let _ = Duration::ZERO;
    }
    if let Some(c) = cur.take() {
        drop(c.writer);
    }
    Ok(())
}

fn finish_episode(
    task: &Task,
    out: &Path,
    mut c: Current,
    trajectory: [Vec<Vec<f64>>; 2],
    manifest: &mut Manifest,
    summary: &mut Summary,
) -> anyhow::Result<()> {
    let states = serde_json::to_string(&c.records)?;
    c.writer.write_metadata(
        AUGMENT_RECORD,
        BTreeMap::from([
            (
                "format_version".to_string(),
                AUGMENT_FORMAT_VERSION.to_string(),
            ),
            ("states".to_string(), states),
        ]),
    )?;
    c.writer.finish()?;
    let stem = Path::new(&c.name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let original = out.join("original").join(&c.name);
    copy_atomic(&c.file, &original)?;
    let truth = c.file.with_extension("truth.json");
    if truth.is_file() {
        copy_atomic(&truth, &original.with_extension("truth.json"))?;
    }
    let prov = EpisodeProvenance {
        format_version: AUGMENT_FORMAT_VERSION,
        episode_index: c.index,
        source: c.file.clone(),
        views: c.views.view_names(),
        steps: c.steps,
        states: c.records.clone(),
        trajectory,
    };
    let prov_path = out.join("provenance").join(format!("{stem}.json"));
    write_atomic(
        &prov_path,
        format!("{}\n", serde_json::to_string_pretty(&prov)?).as_bytes(),
    )?;
    super::report::write_episode_images(task, out, &prov, manifest_len_hint(task))?;
    let replaced = c.records.iter().filter(|r| r.outcome == "replaced").count();
    manifest.episodes.retain(|e| e.index != c.index);
    let entry = ManifestEpisode {
        index: c.index,
        source: c.file.clone(),
        original: relative(out, &original),
        augmented: relative(out, &out.join("augmented").join(&c.name)),
        provenance: relative(out, &prov_path),
        steps: c.steps,
        replaced,
        kept: c.records.len() - replaced,
    };
    add_episode_files(out, manifest, &entry)?;
    manifest.episodes.push(entry);
    manifest.episodes.sort_by_key(|e| e.index);
    summary.episodes_done += 1;
    summary.steps += c.steps;
    save_manifest(out, manifest)
}

/// Replaced states per episode shown in the report.
fn manifest_len_hint(task: &Task) -> usize {
    let n = task.episode_files().map(|f| f.len()).unwrap_or(1).max(1);
    task.file.augment.report_states.div_ceil(n)
}

/// Convert a [`Step`]'s camera frame into an image (report, eval).
pub fn frame_image(img: &RgbImage) -> anyhow::Result<image::RgbImage> {
    to_image(img)
}

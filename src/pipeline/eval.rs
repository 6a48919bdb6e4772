//! `ropa eval`: quality of an augmented dataset, computed from the written files themselves.
//!
//! Which states were replaced is read off the output: the steps whose joint state differs between
//! `DIR/original/<name>` and `DIR/augmented/<name>` (each must be a k-th state listed as replaced in
//! the provenance). For each of them:
//!
//! * **Constraints** ([`crate::perturb::check_written`]), from the written joint states alone: joint
//!   limits; each TCP's displacement `FK(q̃) · FK(q)⁻¹` within the sampled translation and rotation
//!   bounds (in contact: one rigid motion shared by both TCPs); grippers unchanged; table clearance;
//!   TCP distance; action labels per `label_mode`. Contact comes from the detector run on the original.
//!   The written state must also equal the provenance's IK solution and that record must pass
//!   [`crate::perturb::verify`], so the provenance describes the output.
//! * **Images** (only for `ropa demo-data` episodes, which carry their scene): the synthesised image of
//!   every camera against the true image at the written joints ([`crate::demo::Truth`]), and against
//!   two baselines: the source image copied unchanged, and the source blurred (Gaussian, σ = 2 px).
//!   - Robot masks: pixels whose colour differs (max channel difference > [`MASK_THRESHOLD`]) from the
//!     same scene rendered without the robot at the new joints. `pose_iou` = IoU(mask(synth),
//!     mask(true)); the baseline is IoU(mask(source), mask(true)), measured the same way. Two empty
//!     masks score IoU 1.
//!   - PSNR over the robot region (the union of the true robot mask and the source's own robot mask —
//!     the source against the scene at the recorded joints —, dilated by
//!     [`REGION_DILATE_PX`]) and over the whole image; identical images score [`PSNR_CAP_DB`]. An image
//!     whose robot region is empty (no robot in view) is left out of the region PSNR and counted in
//!     `empty_region_images`. SSIM (Gaussian window σ = 1.5, on luma) over the whole image.
//!   - Depth, in metres, over the pixels where the true depth is valid: `depth_mae_m` is the mean
//!     absolute error over those pixels where the prediction is valid too, `depth_coverage` the share of
//!     them where it is; `depth_mae_robot_m` the same error inside the robot region.
//!
//!   Figures are means over states × cameras.
//! * **Contact F1** over every step of the originals against the `*.truth.json` sidecars.

use std::path::Path;

use anyhow::Context;
use serde::Serialize;

use super::augment::{dilate, DepthOutcome, EpisodeProvenance, Manifest, StateRecord};
use crate::episode::{DepthImage, EpisodeReader, Step};
use crate::perturb::{check_written, verify, ArmState as PState};
use crate::pipeline::contact;
use crate::render::RenderContext;
use crate::robot::rig::Side;
use crate::task::Task;

/// A pixel belongs to the robot when a channel differs from the robot-free scene by more than this.
pub const MASK_THRESHOLD: u8 = 24;
/// Dilation of the robot region for the region PSNR, pixels.
pub const REGION_DILATE_PX: usize = 3;
/// PSNR of identical images (the mean squared error is 0), dB.
pub const PSNR_CAP_DB: f64 = 100.0;

/// The figures `ropa eval --json` prints.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct EvalReport {
    /// Replaced states found in the output.
    pub states: usize,
    /// Images compared (states × cameras of demo episodes).
    pub images: usize,
    pub synth_pose_iou: f64,
    pub baseline_pose_iou: f64,
    pub synth_psnr_robot_db: f64,
    pub baseline_psnr_robot_db: f64,
    pub blur_psnr_robot_db: f64,
    /// Images left out of the region PSNR: no robot in view in the source or the truth.
    pub empty_region_images: usize,
    pub synth_psnr_db: f64,
    pub baseline_psnr_db: f64,
    pub blur_psnr_db: f64,
    pub synth_ssim: f64,
    pub baseline_ssim: f64,
    /// `null` when no depth was synthesised.
    pub depth_mae_m: Option<f64>,
    /// Copying the source depth, for comparison.
    pub baseline_depth_mae_m: Option<f64>,
    /// The depth error inside the robot region.
    pub depth_mae_robot_m: Option<f64>,
    /// See `depth_mae_robot_m`.
    pub baseline_depth_mae_robot_m: Option<f64>,
    /// Share of the pixels valid in the true depth where the synthesised depth is valid.
    pub depth_coverage: Option<f64>,
    /// See `depth_coverage`.
    pub baseline_depth_coverage: Option<f64>,
    pub contact_f1: Option<f64>,
    pub constraints_ok_fraction: f64,
    /// States whose constraint check failed, with the reason.
    pub constraint_failures: Vec<String>,
}

fn psnr(mse: f64) -> f64 {
    if mse <= 1e-12 {
        PSNR_CAP_DB
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// Mean squared error over the pixels where `mask` is set (all pixels when `None`); `None` when no
/// pixel is selected.
fn mse(a: &image::RgbImage, b: &image::RgbImage, mask: Option<&[bool]>) -> Option<f64> {
    let mut sum = 0.0;
    let mut n = 0usize;
    for (i, (pa, pb)) in a.pixels().zip(b.pixels()).enumerate() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        for c in 0..3 {
            let d = f64::from(pa.0[c]) - f64::from(pb.0[c]);
            sum += d * d;
        }
        n += 3;
    }
    (n > 0).then(|| sum / n as f64)
}

fn robot_mask(img: &image::RgbImage, background: &image::RgbImage) -> Vec<bool> {
    img.pixels()
        .zip(background.pixels())
        .map(|(a, b)| (0..3).any(|c| a.0[c].abs_diff(b.0[c]) > MASK_THRESHOLD))
        .collect()
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

fn gaussian_kernel(sigma: f64, radius: usize) -> Vec<f64> {
    let k: Vec<f64> = (0..=2 * radius)
        .map(|i| {
            let x = i as f64 - radius as f64;
            (-x * x / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let s: f64 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

/// Separable filtering with edge clamping.
fn filter(img: &[f64], w: usize, h: usize, k: &[f64]) -> Vec<f64> {
    let r = k.len() / 2;
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x + i).saturating_sub(r).min(w - 1);
                s += kv * img[y * w + xx];
            }
            tmp[y * w + x] = s;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y + i).saturating_sub(r).min(h - 1);
                s += kv * tmp[yy * w + x];
            }
            out[y * w + x] = s;
        }
    }
    out
}

fn luma(img: &image::RgbImage) -> Vec<f64> {
    img.pixels()
        .map(|p| 0.299 * f64::from(p.0[0]) + 0.587 * f64::from(p.0[1]) + 0.114 * f64::from(p.0[2]))
        .collect()
}

/// SSIM (Wang et al. 2004) on luma with an 11×11 Gaussian window, σ = 1.5.
pub fn ssim(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    let (w, h) = (a.width() as usize, a.height() as usize);
    let k = gaussian_kernel(1.5, 5);
    let (x, y) = (luma(a), luma(b));
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
    let (mx, my) = (filter(&x, w, h, &k), filter(&y, w, h, &k));
    let (sxx, syy, sxy) = (
        filter(&xx, w, h, &k),
        filter(&yy, w, h, &k),
        filter(&xy, w, h, &k),
    );
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let mut total = 0.0;
    for i in 0..w * h {
        let (vx, vy, cxy) = (
            sxx[i] - mx[i] * mx[i],
            syy[i] - my[i] * my[i],
            sxy[i] - mx[i] * my[i],
        );
        total += ((2.0 * mx[i] * my[i] + c1) * (2.0 * cxy + c2))
            / ((mx[i] * mx[i] + my[i] * my[i] + c1) * (vx + vy + c2));
    }
    total / (w * h) as f64
}

/// Depth error sums over the pixels valid in the truth (inside `region` when given).
#[derive(Debug, Clone, Copy, Default)]
struct DepthError {
    /// Sum of |prediction − truth| where both are valid.
    sum: f64,
    /// Pixels where both are valid.
    compared: usize,
    /// Pixels where the truth is valid.
    valid: usize,
}

fn depth_error(pred: &DepthImage, truth: &DepthImage, region: Option<&[bool]>) -> DepthError {
    let mut e = DepthError::default();
    for (i, (&p, &t)) in pred.metres.iter().zip(&truth.metres).enumerate() {
        if !t.is_finite() || region.is_some_and(|r| !r[i]) {
            continue;
        }
        e.valid += 1;
        if p.is_finite() {
            e.sum += f64::from((p - t).abs());
            e.compared += 1;
        }
    }
    e
}

/// Per-image figures, collected for the means.
#[derive(Default)]
struct Figures {
    iou: [Vec<f64>; 2],
    psnr_robot: [Vec<f64>; 3],
    psnr: [Vec<f64>; 3],
    ssim: [Vec<f64>; 2],
    /// Synthesised and copied source; whole image and robot region.
    depth: [[Vec<DepthError>; 2]; 2],
    empty_region: usize,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Mean per-image MAE and pooled coverage (`None` without images).
fn depth_summary(v: &[DepthError]) -> (Option<f64>, Option<f64>) {
    if v.is_empty() {
        return (None, None);
    }
    let maes: Vec<f64> = v
        .iter()
        .filter(|e| e.compared > 0)
        .map(|e| e.sum / e.compared as f64)
        .collect();
    let valid: usize = v.iter().map(|e| e.valid).sum();
    let compared: usize = v.iter().map(|e| e.compared).sum();
    (
        (!maes.is_empty()).then(|| mean(&maes)),
        (valid > 0).then(|| compared as f64 / valid as f64),
    )
}

/// The images of one camera at a replaced state.
struct Views<'a> {
    synth: &'a image::RgbImage,
    source: &'a image::RgbImage,
    truth: &'a image::RgbImage,
    truth_scene: &'a image::RgbImage,
    source_scene: &'a image::RgbImage,
}

impl Figures {
    fn add(&mut self, v: &Views<'_>) {
        let blur = image::imageops::blur(v.source, 2.0);
        let (m_syn, m_true, m_src) = (
            robot_mask(v.synth, v.truth_scene),
            robot_mask(v.truth, v.truth_scene),
            robot_mask(v.source, v.source_scene),
        );
        // every candidate is measured the same way: its robot mask against the scene at the new joints
        self.iou[0].push(iou(&m_syn, &m_true));
        self.iou[1].push(iou(&robot_mask(v.source, v.truth_scene), &m_true));
        let union: Vec<bool> = m_src.iter().zip(&m_true).map(|(x, y)| *x || *y).collect();
        let (w, h) = v.truth.dimensions();
        let region = dilate(&union, w as usize, h as usize, REGION_DILATE_PX);
        let candidates = [v.synth, v.source, &blur];
        if region.iter().any(|&r| r) {
            for (k, img) in candidates.iter().enumerate() {
                if let Some(e) = mse(img, v.truth, Some(&region)) {
                    self.psnr_robot[k].push(psnr(e));
                }
            }
        } else {
            self.empty_region += 1;
        }
        for (k, img) in candidates.iter().enumerate() {
            if let Some(e) = mse(img, v.truth, None) {
                self.psnr[k].push(psnr(e));
            }
        }
        self.ssim[0].push(ssim(v.synth, v.truth));
        self.ssim[1].push(ssim(v.source, v.truth));
    }

    fn add_depth(
        &mut self,
        synth: &DepthImage,
        source: &DepthImage,
        truth: &DepthImage,
        region: &[bool],
    ) {
        for (k, pred) in [synth, source].into_iter().enumerate() {
            self.depth[k][0].push(depth_error(pred, truth, None));
            self.depth[k][1].push(depth_error(pred, truth, Some(region)));
        }
    }
}

fn contact_truth(path: &Path) -> Option<[Vec<u8>; 2]> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let arm = |k: &str| -> Option<Vec<u8>> {
        v.get("contact")?
            .get(k)?
            .as_array()?
            .iter()
            .map(|x| x.as_u64().map(|x| u8::from(x != 0)))
            .collect()
    };
    Some([arm("left")?, arm("right")?])
}

/// Contact counts (true positives, false positives, false negatives).
#[derive(Default)]
struct Confusion {
    tp: usize,
    fp: usize,
    fneg: usize,
    any: bool,
}

impl Confusion {
    fn add(&mut self, detected: [&[u8]; 2], truth: &[Vec<u8>; 2]) {
        self.any = true;
        for (flags, truth) in detected.into_iter().zip(truth) {
            for (t, &f) in flags.iter().enumerate() {
                match (f != 0, truth.get(t).copied().unwrap_or(0) != 0) {
                    (true, true) => self.tp += 1,
                    (true, false) => self.fp += 1,
                    (false, true) => self.fneg += 1,
                    _ => {}
                }
            }
        }
    }

    fn f1(&self) -> Option<f64> {
        self.any.then(|| {
            let prec = self.tp as f64 / (self.tp + self.fp).max(1) as f64;
            let rec = self.tp as f64 / (self.tp + self.fneg).max(1) as f64;
            2.0 * prec * rec / (prec + rec).max(1e-12)
        })
    }
}

/// The evaluation of one replaced state: constraints (first failure) and images.
struct StateCheck<'a> {
    task: &'a Task,
    rig: crate::robot::rig::Rig,
    name: &'a str,
}

impl StateCheck<'_> {
    /// The first constraint the written state breaks, if any.
    fn constraints(
        &self,
        t: usize,
        o: &Step,
        a: &Step,
        record: Option<&StateRecord>,
        contact: bool,
    ) -> anyhow::Result<Option<String>> {
        let task = self.task;
        if !task.file.perturb.is_replaced(t) {
            return Ok(Some(format!(
                "step {t} changed but is not a replaced k-th state"
            )));
        }
        let j = &task.joints;
        let arm = |s: &Step, side: Side| -> anyhow::Result<PState> {
            Ok(PState {
                q: j.state_q(side, s)?,
                action: j.action_q(side, s)?,
            })
        };
        let (ol, or) = (arm(o, Side::Left)?, arm(o, Side::Right)?);
        let (wl, wr) = (arm(a, Side::Left)?, arm(a, Side::Right)?);
        if let Err(why) = check_written(
            &self.rig,
            &task.file.perturb,
            [&ol, &or],
            [&wl, &wr],
            contact,
        ) {
            return Ok(Some(why));
        }
        let Some(p) =
            record.and_then(|r| r.replaced().then_some(r.perturbation.as_ref()).flatten())
        else {
            return Ok(Some(format!(
                "step {t} changed but the provenance lists no perturbation for it"
            )));
        };
        for (side, w, arm_p) in [(Side::Left, &wl, &p.left), (Side::Right, &wr, &p.right)] {
            let off = |x: &[f64], y: &[f64]| x.iter().zip(y).any(|(a, b)| (a - b).abs() > 1e-9);
            if off(&w.q, &arm_p.q) {
                return Ok(Some(format!(
                    "{} joint state differs from the provenance's IK solution",
                    side.name()
                )));
            }
            if off(&w.action, &arm_p.action) {
                return Ok(Some(format!(
                    "{} action differs from the provenance's label",
                    side.name()
                )));
            }
        }
        Ok(verify(&self.rig, &task.file.perturb, &ol, &or, p).err())
    }
}

/// Evaluate the augmented dataset in `dir`.
pub fn evaluate(task: &Task, dir: &Path) -> anyhow::Result<EvalReport> {
    let manifest = Manifest::read(dir)?;
    let mut ctx: Option<RenderContext> = None;
    let mut r = EvalReport::default();
    let mut fig = Figures::default();
    let mut confusion = Confusion::default();
    let mut ok = 0usize;
    for e in &manifest.episodes {
        let prov = EpisodeProvenance::read(&dir.join(&e.provenance))?;
        let original = dir.join(&e.original);
        let augmented = dir.join(&e.augmented);
        let detected = contact::detect(task, &original)?;
        if let Some(truth) = contact_truth(&original.with_extension("truth.json")) {
            confusion.add([&detected.left, &detected.right], &truth);
        }
        let scene = crate::demo::Truth::load(&original).ok();
        if scene.is_some() && ctx.is_none() {
            ctx = Some(RenderContext::new().context("starting the renderer")?);
        }
        let ro = EpisodeReader::open(&original, &task.file.episode)
            .with_context(|| format!("reading {}", original.display()))?;
        let check = StateCheck {
            task,
            rig: task.rig_for(ro.meta())?,
            name: &e.augmented,
        };
        let ra = EpisodeReader::open(&augmented, &task.file.episode)
            .with_context(|| format!("reading {}", augmented.display()))?;
        if ro.report().steps != ra.report().steps {
            r.constraint_failures.push(format!(
                "{}: {} steps, the original has {}",
                e.augmented,
                ra.report().steps,
                ro.report().steps
            ));
            continue;
        }
        for (t, (o, a)) in ro.steps()?.zip(ra.steps()?).enumerate() {
            let o = o.with_context(|| format!("{} step {t}", original.display()))?;
            let a = a.with_context(|| format!("{} step {t}", augmented.display()))?;
            if task.joints.state_qs(&o)? == task.joints.state_qs(&a)? {
                continue;
            }
            r.states += 1;
            let record = prov.states.iter().find(|s| s.step == t);
            match check.constraints(t, &o, &a, record, detected.at(t).contains(&true))? {
                None => ok += 1,
                Some(why) => r
                    .constraint_failures
                    .push(format!("{} step {t}: {why}", check.name)),
            }
            if let (Some(scene), Some(ctx)) = (&scene, ctx.as_mut()) {
                let depth = record.is_some_and(|s| {
                    matches!(s.depth, DepthOutcome::Synthesised | DepthOutcome::Geometry)
                });
                r.images += compare_images(ctx, scene, task, t, &o, &a, depth, &mut fig)?;
            }
        }
    }
    r.synth_pose_iou = mean(&fig.iou[0]);
    r.baseline_pose_iou = mean(&fig.iou[1]);
    r.synth_psnr_robot_db = mean(&fig.psnr_robot[0]);
    r.baseline_psnr_robot_db = mean(&fig.psnr_robot[1]);
    r.blur_psnr_robot_db = mean(&fig.psnr_robot[2]);
    r.empty_region_images = fig.empty_region;
    r.synth_psnr_db = mean(&fig.psnr[0]);
    r.baseline_psnr_db = mean(&fig.psnr[1]);
    r.blur_psnr_db = mean(&fig.psnr[2]);
    r.synth_ssim = mean(&fig.ssim[0]);
    r.baseline_ssim = mean(&fig.ssim[1]);
    (r.depth_mae_m, r.depth_coverage) = depth_summary(&fig.depth[0][0]);
    (r.baseline_depth_mae_m, r.baseline_depth_coverage) = depth_summary(&fig.depth[1][0]);
    r.depth_mae_robot_m = depth_summary(&fig.depth[0][1]).0;
    r.baseline_depth_mae_robot_m = depth_summary(&fig.depth[1][1]).0;
    r.contact_f1 = confusion.f1();
    r.constraints_ok_fraction = if r.states == 0 {
        1.0
    } else {
        ok as f64 / r.states as f64
    };
    Ok(r)
}

/// Compare every camera of a replaced state with the truth; returns the number of images compared.
#[allow(clippy::too_many_arguments)]
fn compare_images(
    ctx: &mut RenderContext,
    scene: &crate::demo::Truth,
    task: &Task,
    t: usize,
    o: &Step,
    a: &Step,
    depth: bool,
    fig: &mut Figures,
) -> anyhow::Result<usize> {
    let [ql, qr] = task.joints.state_qs(a)?;
    let [sl, sr] = task.joints.state_qs(o)?;
    let truth = scene.render(ctx, t, &ql, &qr, true)?;
    let truth_bg = scene.render(ctx, t, &ql, &qr, false)?;
    let src_bg = scene.render(ctx, t, &sl, &sr, false)?;
    let n = truth.len().min(o.cameras.len());
    for c in 0..n {
        let views = Views {
            synth: &a.cameras[c].rgb,
            source: &o.cameras[c].rgb,
            truth: &truth[c].rgb,
            truth_scene: &truth_bg[c].rgb,
            source_scene: &src_bg[c].rgb,
        };
        fig.add(&views);
        if depth {
            let m_true = robot_mask(views.truth, views.truth_scene);
            let m_src = robot_mask(views.source, views.source_scene);
            let union: Vec<bool> = m_src.iter().zip(&m_true).map(|(x, y)| *x || *y).collect();
            let (w, h) = views.truth.dimensions();
            let region = dilate(&union, w as usize, h as usize, REGION_DILATE_PX);
            fig.add_depth(
                &a.cameras[c].depth,
                &o.cameras[c].depth,
                &truth[c].depth,
                &region,
            );
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ssim_of_an_image_with_itself_is_one_and_drops_with_noise() {
        let a = image::RgbImage::from_fn(32, 32, |x, y| {
            image::Rgb([(x * 8) as u8, (y * 8) as u8, 100])
        });
        assert!((ssim(&a, &a) - 1.0).abs() < 1e-9);
        let b = image::RgbImage::from_fn(32, 32, |x, y| {
            let n = ((x * 7919 + y * 104729) % 61) as u8;
            image::Rgb([(x * 8) as u8 ^ n, (y * 8) as u8, 100])
        });
        assert!(ssim(&a, &b) < 0.9);
    }

    #[test]
    fn psnr_iou_and_depth_error_known_answers() {
        assert!((psnr(255.0 * 255.0) - 0.0).abs() < 1e-9);
        assert_eq!(psnr(0.0), PSNR_CAP_DB);
        assert!((psnr(255.0 * 255.0 / 100.0) - 20.0).abs() < 1e-9);
        assert!((iou(&[true, true, false], &[true, false, false]) - 0.5).abs() < 1e-12);
        assert_eq!(iou(&[false], &[false]), 1.0);
        let a = image::RgbImage::from_pixel(2, 1, image::Rgb([10, 10, 10]));
        let b = image::RgbImage::from_pixel(2, 1, image::Rgb([20, 10, 10]));
        assert_eq!(mse(&a, &b, None), Some(100.0 / 3.0));
        assert_eq!(mse(&a, &b, Some(&[false, false])), None);
        let d = |m: Vec<f32>| DepthImage {
            width: m.len() as u32,
            height: 1,
            metres: m,
        };
        let e = depth_error(
            &d(vec![1.0, f32::NAN, 3.0, 9.0]),
            &d(vec![1.5, 2.0, 2.0, f32::NAN]),
            None,
        );
        assert_eq!((e.compared, e.valid), (2, 3));
        assert!((e.sum - 1.5).abs() < 1e-12);
        let (mae, cov) = depth_summary(&[e]);
        assert!((mae.unwrap() - 0.75).abs() < 1e-12);
        assert!((cov.unwrap() - 2.0 / 3.0).abs() < 1e-12);
    }
}

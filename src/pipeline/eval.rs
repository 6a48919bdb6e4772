//! `ropa eval`: quality of an augmented `ropa demo-data` dataset, measured against the truth.
//!
//! For every replaced state and every camera, the synthesised image is compared with the true image
//! at the new joints (`demo::render_truth`), and with two baselines: the source image copied
//! unchanged, and the source blurred (Gaussian, σ = 2 px).
//!
//! * Robot masks: pixels whose colour differs (max channel difference > [`MASK_THRESHOLD`]) from the
//!   same scene rendered without the robot (`demo::render_truth_scene`); the synthesised and true
//!   images against the scene at the new joints, the source against the scene at the recorded
//!   joints. `pose_iou` = IoU(mask(synth), mask(true)); the baseline is IoU(mask(source), mask(true)).
//! * PSNR over the robot region (the union of the source and true robot masks, dilated by
//!   [`REGION_DILATE_PX`]) and over the whole image; SSIM (Gaussian window σ = 1.5, on luma) over
//!   the whole image. Figures are means over states × cameras.
//! * Depth: mean absolute error in metres over pixels valid in both the synthesised and the true depth.
//! * Contact detection F1 over every step of the originals against the `*.truth.json` sidecars;
//!   `constraints_ok_fraction`: the replaced states whose recorded perturbation passes
//!   [`crate::perturb::verify`] and whose written joint state and action equal it.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use super::augment::{EpisodeProvenance, Manifest};
use crate::cli::config::Task;
use crate::cli::contacts;
use crate::cli::render_skeleton::step_q;
use crate::episode::{EpisodeReader, Step};
use crate::perturb::{verify, ArmState as PState};
use crate::render::RenderContext;
use crate::robot::rig::Side;

/// A pixel belongs to the robot when a channel differs from the robot-free scene by more than this.
pub const MASK_THRESHOLD: u8 = 24;
/// Dilation of the robot region for the region PSNR, pixels.
pub const REGION_DILATE_PX: usize = 3;

/// The figures `ropa eval --json` prints.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EvalReport {
    pub states: usize,
    pub images: usize,
    pub synth_pose_iou: f64,
    pub baseline_pose_iou: f64,
    pub synth_psnr_robot_db: f64,
    pub baseline_psnr_robot_db: f64,
    pub blur_psnr_robot_db: f64,
    pub synth_psnr_db: f64,
    pub baseline_psnr_db: f64,
    pub blur_psnr_db: f64,
    pub synth_ssim: f64,
    pub baseline_ssim: f64,
    /// `null` when no depth was synthesised.
    pub depth_mae_m: Option<f64>,
    /// Copying the source depth, for comparison.
    pub baseline_depth_mae_m: Option<f64>,
    pub contact_f1: Option<f64>,
    pub constraints_ok_fraction: f64,
    /// States whose constraint check failed, with the reason.
    pub constraint_failures: Vec<String>,
}

fn psnr(mse: f64) -> f64 {
    if mse <= 1e-12 {
        100.0
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// Mean squared error over the pixels where `mask` is set (all pixels when `None`).
fn mse(a: &image::RgbImage, b: &image::RgbImage, mask: Option<&[bool]>) -> f64 {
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
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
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

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn read_all(task: &Task, file: &Path, wanted: &[usize]) -> anyhow::Result<Vec<(usize, Step)>> {
    let reader = EpisodeReader::open(file, &task.file.episode)
        .with_context(|| format!("reading {}", file.display()))?;
    let mut out = Vec::new();
    for (t, step) in reader.steps()?.enumerate() {
        if wanted.contains(&t) {
            out.push((
                t,
                step.with_context(|| format!("{} step {t}", file.display()))?,
            ));
        }
    }
    Ok(out)
}

fn to_image(img: &crate::episode::RgbImage) -> anyhow::Result<image::RgbImage> {
    super::augment::frame_image(img)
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

/// Evaluate the augmented dataset in `dir`.
pub fn evaluate(task: &Task, dir: &Path) -> anyhow::Result<EvalReport> {
    let manifest_path = dir.join("manifest.json");
    let manifest: Manifest = serde_json::from_str(
        &std::fs::read_to_string(&manifest_path)
            .with_context(|| format!("reading {}", manifest_path.display()))?,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", manifest_path.display()))?;
    let mut ctx = RenderContext::new().context("starting the renderer")?;
    let mut r = EvalReport::default();
    let (mut iou_s, mut iou_b) = (Vec::new(), Vec::new());
    let (mut pr_s, mut pr_b, mut pr_bl) = (Vec::new(), Vec::new(), Vec::new());
    let (mut p_s, mut p_b, mut p_bl) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ss_s, mut ss_b) = (Vec::new(), Vec::new());
    let (mut dmae, mut dmae_b) = (Vec::new(), Vec::new());
    let (mut tp, mut fp, mut fneg) = (0usize, 0usize, 0usize);
    let mut have_truth = false;
    let mut ok = 0usize;
    for e in &manifest.episodes {
        let prov_path = dir.join(&e.provenance);
        let prov: EpisodeProvenance = serde_json::from_str(
            &std::fs::read_to_string(&prov_path)
                .with_context(|| format!("reading {}", prov_path.display()))?,
        )
        .map_err(|err| anyhow::anyhow!("{}: {err}", prov_path.display()))?;
        let original: PathBuf = dir.join(&e.original);
        let augmented: PathBuf = dir.join(&e.augmented);
        // contact F1 over every step
        if let Some(truth) = contact_truth(&original.with_extension("truth.json")) {
            have_truth = true;
            let det = contacts::detect(task, &original)?;
            for (a, flags) in [&det.left, &det.right].into_iter().enumerate() {
                for (t, &f) in flags.iter().enumerate() {
                    let g = truth[a].get(t).copied().unwrap_or(0);
                    match (f != 0, g != 0) {
                        (true, true) => tp += 1,
                        (true, false) => fp += 1,
                        (false, true) => fneg += 1,
                        _ => {}
                    }
                }
            }
        }
        let replaced: Vec<&super::augment::StateRecord> = prov
            .states
            .iter()
            .filter(|s| s.outcome == "replaced")
            .collect();
        let wanted: Vec<usize> = replaced.iter().map(|s| s.step).collect();
        let orig_steps = read_all(task, &original, &wanted)?;
        let aug_steps = read_all(task, &augmented, &wanted)?;
        for (s, ((_, o), (_, a))) in replaced.iter().zip(orig_steps.iter().zip(&aug_steps)) {
            r.states += 1;
            let Some(p) = &s.perturbation else {
                r.constraint_failures.push(format!(
                    "{} step {}: no perturbation recorded",
                    e.augmented, s.step
                ));
                continue;
            };
            // constraints and labels
            let left = PState {
                q: s.original_q[0].clone(),
                action: s.original_action[0].clone(),
            };
            let right = PState {
                q: s.original_q[1].clone(),
                action: s.original_action[1].clone(),
            };
            let mut why = verify(&task.rig, &task.file.perturb, &left, &right, p).err();
            if why.is_none() {
                for (side, arm_p) in [(Side::Left, &p.left), (Side::Right, &p.right)] {
                    let q = step_q(task, side, a)?;
                    if q.iter().zip(&arm_p.q).any(|(x, y)| (x - y).abs() > 1e-9) {
                        why = Some(format!(
                            "{} joint state differs from the recorded IK solution",
                            side.name()
                        ));
                    }
                    let st = if side == Side::Left {
                        &a.left
                    } else {
                        &a.right
                    };
                    let map = &task.episode_to_q[usize::from(side == Side::Right)];
                    let n = map.len() - 1;
                    let act_ok = (0..n).all(|i| {
                        (st.action.joint_positions[i] - arm_p.action[map[i]]).abs() <= 1e-9
                    }) && (st.action.gripper - arm_p.action[map[n]]).abs() <= 1e-9;
                    if !act_ok {
                        why = Some(format!("{} action differs from the label", side.name()));
                    }
                }
            }
            match why {
                None => ok += 1,
                Some(w) => r
                    .constraint_failures
                    .push(format!("{} step {}: {w}", e.augmented, s.step)),
            }
            // images
            let Ok(truth) =
                crate::demo::render_truth(&mut ctx, &original, s.step, &p.left.q, &p.right.q)
            else {
                continue; // not demo data: no truth images
            };
            let truth_bg = crate::demo::render_truth_scene(
                &mut ctx, &original, s.step, &p.left.q, &p.right.q, false,
            )?;
            let src_bg = crate::demo::render_truth_scene(
                &mut ctx,
                &original,
                s.step,
                &s.original_q[0],
                &s.original_q[1],
                false,
            )?;
            for c in 0..truth.len().min(o.cameras.len()) {
                r.images += 1;
                let synth = to_image(&a.cameras[c].rgb)?;
                let src = to_image(&o.cameras[c].rgb)?;
                let tru = to_image(&truth[c].rgb)?;
                let tbg = to_image(&truth_bg[c].rgb)?;
                let sbg = to_image(&src_bg[c].rgb)?;
                let blur = image::imageops::blur(&src, 2.0);
                let (m_syn, m_true, m_src) = (
                    robot_mask(&synth, &tbg),
                    robot_mask(&tru, &tbg),
                    robot_mask(&src, &sbg),
                );
                iou_s.push(iou(&m_syn, &m_true));
                iou_b.push(iou(&m_src, &m_true));
                let union: Vec<bool> = m_src.iter().zip(&m_true).map(|(x, y)| *x || *y).collect();
                let region = super::augment::dilate(
                    &union,
                    tru.width() as usize,
                    tru.height() as usize,
                    REGION_DILATE_PX,
                );
                pr_s.push(psnr(mse(&synth, &tru, Some(&region))));
                pr_b.push(psnr(mse(&src, &tru, Some(&region))));
                pr_bl.push(psnr(mse(&blur, &tru, Some(&region))));
                p_s.push(psnr(mse(&synth, &tru, None)));
                p_b.push(psnr(mse(&src, &tru, None)));
                p_bl.push(psnr(mse(&blur, &tru, None)));
                ss_s.push(ssim(&synth, &tru));
                ss_b.push(ssim(&src, &tru));
                if s.depth == "synthesised" {
                    let (mut sum, mut sum_b, mut n) = (0.0, 0.0, 0usize);
                    let (ds, dt, d0) = (
                        &a.cameras[c].depth.metres,
                        &truth[c].depth.metres,
                        &o.cameras[c].depth.metres,
                    );
                    for i in 0..dt.len().min(ds.len()).min(d0.len()) {
                        if ds[i].is_finite() && dt[i].is_finite() && d0[i].is_finite() {
                            sum += f64::from((ds[i] - dt[i]).abs());
                            sum_b += f64::from((d0[i] - dt[i]).abs());
                            n += 1;
                        }
                    }
                    if n > 0 {
                        dmae.push(sum / n as f64);
                        dmae_b.push(sum_b / n as f64);
                    }
                }
            }
        }
    }
    r.synth_pose_iou = mean(&iou_s);
    r.baseline_pose_iou = mean(&iou_b);
    r.synth_psnr_robot_db = mean(&pr_s);
    r.baseline_psnr_robot_db = mean(&pr_b);
    r.blur_psnr_robot_db = mean(&pr_bl);
    r.synth_psnr_db = mean(&p_s);
    r.baseline_psnr_db = mean(&p_b);
    r.blur_psnr_db = mean(&p_bl);
    r.synth_ssim = mean(&ss_s);
    r.baseline_ssim = mean(&ss_b);
    r.depth_mae_m = (!dmae.is_empty()).then(|| mean(&dmae));
    r.baseline_depth_mae_m = (!dmae_b.is_empty()).then(|| mean(&dmae_b));
    r.contact_f1 = have_truth.then(|| {
        let prec = tp as f64 / (tp + fp).max(1) as f64;
        let rec = tp as f64 / (tp + fneg).max(1) as f64;
        2.0 * prec * rec / (prec + rec).max(1e-12)
    });
    r.constraints_ok_fraction = if r.states == 0 {
        1.0
    } else {
        ok as f64 / r.states as f64
    };
    Ok(r)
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
    fn psnr_and_iou() {
        assert!((psnr(255.0 * 255.0) - 0.0).abs() < 1e-9);
        assert!((iou(&[true, true, false], &[true, false, false]) - 0.5).abs() < 1e-12);
        assert_eq!(iou(&[false], &[false]), 1.0);
    }
}

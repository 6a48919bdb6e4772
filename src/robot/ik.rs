//! Inverse kinematics of a full SE(3) target by Levenberg–Marquardt (damped least squares) on the
//! position error and the SO(3) log of the rotation error, within joint limits.
//!
//! Each iteration solves `(J Jᵀ + λ I) y = e`, `δq = Jᵀ y` (the same step as `(JᵀJ + λI)⁻¹Jᵀe`, with a
//! 6 × 6 system whatever the chain length), with the error-dependent damping of Sugihara (*Solvability-
//! unconcerned inverse kinematics by the Levenberg–Marquardt method*, IEEE T-RO 2011): `λ = μ (E + λ̄)`,
//! `E = ½|e|²`; a step that does not lower the error is rejected and `μ` raised. Joints are kept inside
//! their limits at every step (revolute joints whose range spans a full turn wrap instead of clamping).
//! The first attempt starts at the seed; when it fails, attempts restart from pseudo-random
//! configurations drawn deterministically from `IkOptions::rng_seed`. Revolute joints of the answer are
//! finally moved by whole turns, within limits, to the representation nearest the seed.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::kinematics::{check_frame, frame_pose_unchecked, jacobian_columns_unchecked};
use super::model::JointKind;
use super::{Pose, RobotData, RobotError, RobotModel};

/// Options of [`solve_ik`].
#[derive(Debug, Clone)]
pub struct IkOptions {
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Attempts (the seeded one plus random restarts).
    pub max_attempts: usize,
    /// Success when the position error is below this (m)…
    pub position_tolerance: f64,
    /// …and the rotation error below this (rad).
    pub rotation_tolerance: f64,
    /// `λ̄` of the damping `λ = μ (½|e|² + λ̄)`.
    pub damping: f64,
    /// The largest change of one joint in one step (rad or m); longer steps are scaled down.
    pub max_step: f64,
    /// Seed of the deterministic restart sequence.
    pub rng_seed: u64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            max_iterations: 60,
            max_attempts: 60,
            position_tolerance: 1e-10,
            rotation_tolerance: 1e-10,
            damping: 1e-12,
            max_step: 0.6,
            rng_seed: 0x5eed_1c0f_fee5_u64,
        }
    }
}

/// A converged IK answer.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IkSolution {
    /// The full joint vector (`nq` values; joints off the chain keep their seed values).
    pub q: Vec<f64>,
    /// Distance between the frame's position and the target (m).
    pub position_error_m: f64,
    /// Angle of the rotation between the frame's orientation and the target (rad).
    pub rotation_error_rad: f64,
    /// Iterations over all attempts.
    pub iterations: usize,
    /// Attempts used (1 = converged from the seed).
    pub attempts: usize,
}

/// The SO(3) logarithm (rotation vector) of a rotation matrix, accurate near 0 and near π.
pub fn log3(r: &Matrix3<f64>) -> Vector3<f64> {
    let skew = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    ) * 0.5;
    let sin = skew.norm();
    let cos = 0.5 * (r.trace() - 1.0);
    let angle = sin.atan2(cos);
    if angle < 1e-6 {
        // θ/sinθ ≈ 1 + θ²/6
        return skew * (1.0 + angle * angle / 6.0);
    }
    if std::f64::consts::PI - angle > 1e-6 {
        return skew * (angle / sin);
    }
    // near π: the axis from the symmetric part, R ≈ 2aaᵀ − 1, sign from the skew part
    let mut k = 0;
    for i in 1..3 {
        if r[(i, i)] > r[(k, k)] {
            k = i;
        }
    }
    let mut axis = Vector3::zeros();
    let denom = (2.0 * (1.0 + r[(k, k)])).max(0.0).sqrt();
    if denom < 1e-12 {
        return Vector3::new(angle, 0.0, 0.0);
    }
    for i in 0..3 {
        axis[i] = (r[(i, k)] + r[(k, i)]) / (2.0 * denom);
    }
    axis[k] = 0.5 * denom;
    if axis.dot(&skew) < 0.0 {
        axis = -axis;
    }
    axis.normalize() * angle
}

/// Error `[p_target − p; log(R_target Rᵀ)]` in base-frame axes.
#[inline]
fn pose_error(target: &Pose, pose: &Pose) -> Vector6<f64> {
    let dp = target.translation.vector - pose.translation.vector;
    let rot = target.rotation.matrix() * pose.rotation.matrix().transpose();
    let w = log3(&rot);
    Vector6::new(dp.x, dp.y, dp.z, w.x, w.y, w.z)
}

#[inline]
fn split_norms(e: &Vector6<f64>) -> (f64, f64) {
    (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm())
}

/// SplitMix64: a small deterministic generator for restart configurations.
struct SplitMix(u64);
impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Solve IK for `frame` (a frame index) to reach `target` (base frame).
///
/// `seed` is a full joint vector (within limits): the search starts there and the answer is the one
/// reached from it, so a seed near a known configuration gives the solution nearest to it; joints that
/// do not move the frame keep their seed values. Without a seed, the search starts at
/// [`RobotModel::neutral`]. Returns [`RobotError::Unreachable`] when no attempt converges.
///
/// ```
/// use ropa::robot::{RobotModel, RobotData, frame_pose, solve_ik, IkOptions};
/// let model = RobotModel::from_urdf_file("assets/robots/ur5/ur5_arm.urdf".as_ref(), None, "tool0").unwrap();
/// let mut data = RobotData::new(&model);
/// let q = [0.3, -1.2, 1.5, -0.8, 1.1, 0.4];
/// let target = frame_pose(&model, &mut data, &q, model.tip_frame()).unwrap();
/// let seed = [0.4, -1.1, 1.4, -0.9, 1.0, 0.5];
/// let sol = solve_ik(&model, &mut data, model.tip_frame(), &target, Some(&seed), &IkOptions::default()).unwrap();
/// assert!(sol.position_error_m < 1e-9 && sol.rotation_error_rad < 1e-9);
/// ```
pub fn solve_ik(
    model: &RobotModel,
    data: &mut RobotData,
    frame: usize,
    target: &Pose,
    seed: Option<&[f64]>,
    options: &IkOptions,
) -> Result<IkSolution, RobotError> {
    check_frame(model, frame)?;
    let target_ok = target
        .translation
        .vector
        .iter()
        .chain(target.rotation.matrix().iter())
        .all(|v| v.is_finite());
    if !target_ok {
        return Err(RobotError::InvalidPose {
            what: "IK target".to_string(),
            reason: "not finite".to_string(),
        });
    }
    let start: Vec<f64> = match seed {
        Some(s) => {
            model.check_limits("IK seed", s, 1e-9)?;
            s.iter()
                .zip(model.limits())
                .map(|(v, l)| v.clamp(l.lower, l.upper))
                .collect()
        }
        None => model.neutral(),
    };
    let owned_chain;
    let chain: &[usize] = if frame == model.tip {
        &model.tip_q
    } else {
        owned_chain = model.joints_moving(frame);
        &owned_chain
    };
    let mut rng = SplitMix(options.rng_seed);
    let mut iterations = 0;
    let mut best = (f64::INFINITY, f64::INFINITY);
    data.q_work.copy_from_slice(&start);
    for attempt in 1..=options.max_attempts.max(1) {
        if attempt > 1 {
            data.q_work.copy_from_slice(&start);
            for &qi in chain {
                let l = model.limits[qi];
                let (lo, hi) = if l.lower.is_finite() && l.upper.is_finite() {
                    (l.lower, l.upper)
                } else {
                    (-std::f64::consts::PI, std::f64::consts::PI)
                };
                data.q_work[qi] = lo + (hi - lo) * rng.next_f64();
            }
        }
        let (converged, iters, err) = lm_attempt(model, data, frame, target, chain, options);
        iterations += iters;
        let norms = split_norms(&err);
        if norms.0 + norms.1 < best.0 + best.1 {
            best = norms;
        }
        if converged {
            let mut q = data.q_work.clone();
            unwrap_toward(model, chain, &mut q, &start);
            let pose = frame_pose_unchecked(model, data, &q, frame);
            let (position_error_m, rotation_error_rad) = split_norms(&pose_error(target, &pose));
            return Ok(IkSolution {
                q,
                position_error_m,
                rotation_error_rad,
                iterations,
                attempts: attempt,
            });
        }
    }
    Err(RobotError::Unreachable {
        frame: model.frames[frame].name.clone(),
        position_error_m: best.0,
        rotation_error_rad: best.1,
        attempts: options.max_attempts.max(1),
    })
}

/// Keep `value` of joint `qi` inside its limits: wrap by whole turns when the range spans one, clamp
/// otherwise.
#[inline]
fn into_limits(model: &RobotModel, qi: usize, value: f64) -> f64 {
    let l = model.limits[qi];
    let turn = std::f64::consts::TAU;
    let revolute = model.q_kinds[qi] != JointKind::Prismatic;
    if revolute && l.upper - l.lower >= turn {
        let mut v = value;
        while v > l.upper {
            v -= turn;
        }
        while v < l.lower {
            v += turn;
        }
        v
    } else {
        value.clamp(l.lower, l.upper)
    }
}

/// Move revolute joints by whole turns (staying within limits) to the value nearest `reference`.
fn unwrap_toward(model: &RobotModel, chain: &[usize], q: &mut [f64], reference: &[f64]) {
    let turn = std::f64::consts::TAU;
    for &qi in chain {
        if model.q_kinds[qi] == JointKind::Prismatic {
            continue;
        }
        let l = model.limits[qi];
        let k = ((reference[qi] - q[qi]) / turn).round();
        let candidate = q[qi] + k * turn;
        if candidate >= l.lower && candidate <= l.upper {
            q[qi] = candidate;
        }
    }
}

/// One LM run from `data.q_work`; returns (converged, iterations, final error).
fn lm_attempt(
    model: &RobotModel,
    data: &mut RobotData,
    frame: usize,
    target: &Pose,
    chain: &[usize],
    options: &IkOptions,
) -> (bool, usize, Vector6<f64>) {
    let q_work = std::mem::take(&mut data.q_work);
    let mut q_trial = std::mem::take(&mut data.q_trial);
    let mut q = q_work;
    let mut pose = frame_pose_unchecked(model, data, &q, frame);
    let mut err = pose_error(target, &pose);
    let mut energy = 0.5 * err.norm_squared();
    let mut mu = 1.0;
    let mut converged = false;
    let mut iters = 0;
    while iters < options.max_iterations {
        let (ep, er) = split_norms(&err);
        if ep < options.position_tolerance && er < options.rotation_tolerance {
            converged = true;
            break;
        }
        iters += 1;
        // Jacobian columns of the chain at q (pose and bodies are up to date for q)
        for &qi in chain {
            data.jac_cols[qi] = Vector6::zeros();
        }
        {
            let cols = &mut data.jac_cols;
            jacobian_columns_unchecked(model, &data.base_from_body, frame, &pose, |qi, c| {
                cols[qi] += c
            });
        }
        let mut jjt = Matrix6::zeros();
        for &qi in chain {
            let c = &data.jac_cols[qi];
            jjt += c * c.transpose();
        }
        let mut accepted = false;
        while !accepted && iters <= options.max_iterations {
            let lambda = mu * (energy + options.damping);
            let mut a = jjt;
            for d in 0..6 {
                a[(d, d)] += lambda;
            }
            let Some(chol) = a.cholesky() else {
                mu *= 10.0;
                iters += 1;
                continue;
            };
            let y = chol.solve(&err);
            let mut largest = 0.0_f64;
            for &qi in chain {
                largest = largest.max(data.jac_cols[qi].dot(&y).abs());
            }
            let scale = if largest > options.max_step {
                options.max_step / largest
            } else {
                1.0
            };
            q_trial.copy_from_slice(&q);
            for &qi in chain {
                let step = data.jac_cols[qi].dot(&y) * scale;
                q_trial[qi] = into_limits(model, qi, q[qi] + step);
            }
            let trial_pose = frame_pose_unchecked(model, data, &q_trial, frame);
            let trial_err = pose_error(target, &trial_pose);
            let trial_energy = 0.5 * trial_err.norm_squared();
            if trial_energy < energy {
                std::mem::swap(&mut q, &mut q_trial);
                pose = trial_pose;
                err = trial_err;
                energy = trial_energy;
                mu = (mu * 0.1).max(1.0);
                accepted = true;
            } else {
                mu *= 10.0;
                iters += 1;
                if mu > 1e12 {
                    break;
                }
            }
        }
        if !accepted {
            break;
        }
    }
    if !converged {
        let (ep, er) = split_norms(&err);
        converged = ep < options.position_tolerance && er < options.rotation_tolerance;
    }
    // bodies must reflect q for callers; restore the scratch vectors
    let _ = frame_pose_unchecked(model, data, &q, frame);
    data.q_work = q;
    data.q_trial = q_trial;
    (converged, iters, err)
}

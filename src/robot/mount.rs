//! An arm's mounting from recorded end-effector poses: given the model's `base_from_tcp(q_i)` and a
//! recorder's `world_from_tip_i` at the same steps, find `world_from_base` (W) and `tcp_from_tip` (X)
//! with `world_from_tip_i = W · base_from_tcp(q_i) · X` — the base of an arm whose dataset records
//! gripper poses but not where the arm stands (RLBench / PerAct2).
//!
//! When the tip turns about two independent axes during the episode, both are fitted: the hand-eye
//! equation `A W = W B` for step pairs (`A = T_i T_j⁻¹`, `B = F_i F_j⁻¹`) gives the rotation from the
//! pairs' rotation vectors (`log A = R_W log B`, Kabsch) and the translation by least squares from
//! `(R_A − I) t_W = R_W t_B − t_A`; `X` is then the mean of `(W F_i)⁻¹ T_i`. Otherwise an offset tip
//! cannot be told from a shifted base, so the tip is taken as the model's TCP (`X = I`, `W` the
//! chordal mean of `T_i F_i⁻¹`) and the fit says it assumed so ([`TipFrom::Assumed`]).

use nalgebra::{Matrix3, Rotation3, Translation3, Vector3};

use super::{log3_angle, Pose};

/// A fitted mounting and how well it explains the recorded poses.
#[derive(Debug, Clone, PartialEq)]
pub struct MountFit {
    /// The arm base in the world.
    pub world_from_base: Pose,
    /// The recorder's tip in the model's TCP frame (identity when the tip is the TCP).
    pub tcp_from_tip: Pose,
    /// Largest position disagreement over the steps, metres.
    pub max_position_m: f64,
    /// Largest rotation disagreement over the steps, radians.
    pub max_rotation_rad: f64,
    /// How `tcp_from_tip` was found.
    pub tip: TipFrom,
}

/// How a fit found the recorder's tip frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TipFrom {
    /// Fitted with the base (the tip turned about two axes).
    Fitted,
    /// Taken as the model's TCP: the tip turned about fewer than two axes, so an offset tip would
    /// look like a base shifted by that offset.
    Assumed,
}

/// Poses that agree within these are explained by a fit.
pub const FIT_POSITION_M: f64 = 1e-3;
/// See [`FIT_POSITION_M`].
pub const FIT_ROTATION_RAD: f64 = 1e-3;
/// The most step pairs the hand-eye fit uses.
const MAX_PAIRS: usize = 4096;
/// Pair rotations below this (rad) carry no usable axis.
const MIN_TURN_RAD: f64 = 0.02;
/// The second rotation axis must carry at least this share of the first's weight.
const MIN_SPREAD: f64 = 0.02;

/// The rotation nearest (Frobenius) to `m`.
fn project(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.unwrap_or_default(), svd.v_t.unwrap_or_default());
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Rotation3::from_matrix_unchecked(u * d * v_t)
}

/// The chordal mean of poses (mean rotation matrix projected onto SO(3), mean translation).
fn mean(poses: impl Iterator<Item = Pose>) -> Option<Pose> {
    let (mut r, mut t, mut n) = (Matrix3::zeros(), Vector3::zeros(), 0.0);
    for p in poses {
        r += p.rotation.matrix();
        t += p.translation.vector;
        n += 1.0;
    }
    (n > 0.0).then(|| Pose::from_parts(Translation3::from(t / n), project(&(r / n))))
}

fn residuals(w: &Pose, x: &Pose, tcp: &[Pose], tip: &[Pose]) -> (f64, f64) {
    let (mut dp, mut dr) = (0.0_f64, 0.0_f64);
    for (f, t) in tcp.iter().zip(tip) {
        let e = t.inverse() * (w * f * x);
        dp = dp.max(e.translation.vector.norm());
        dr = dr.max(log3_angle(&e.rotation));
    }
    (dp, dr)
}

/// A frame rigidly mounted on a link (a wrist camera): from the link's poses and the frame's recorded
/// poses at the same steps, the mount `link_from_frame` (the chordal mean of `link_i⁻¹ · frame_i`) and
/// the largest disagreement of `link_i · mount` with `frame_i`, metres and radians.
pub fn fit_rigid_mount(link: &[Pose], recorded: &[Pose]) -> Option<(Pose, f64, f64)> {
    if link.len() != recorded.len() {
        return None;
    }
    let m = mean(link.iter().zip(recorded).map(|(l, r)| l.inverse() * r))?;
    let (dp, dr) = residuals(&Pose::identity(), &m, link, recorded);
    Some((m, dp, dr))
}

/// The rigid transform of a 4 × 4 homogeneous matrix, its rotation block projected onto SO(3)
/// (recorders store rotations in single precision).
pub fn rigid(m: &nalgebra::Matrix4<f64>) -> Pose {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    Pose::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        project(&r),
    )
}

/// Fits the mounting (see the module doc). `Err` says why no mounting explains the poses.
pub fn fit_mount(tcp: &[Pose], tip: &[Pose]) -> Result<MountFit, String> {
    if tcp.len() != tip.len() || tcp.is_empty() {
        return Err(format!(
            "{} model poses and {} recorded poses",
            tcp.len(),
            tip.len()
        ));
    }
    let finite = |p: &Pose| {
        p.translation
            .vector
            .iter()
            .chain(p.rotation.matrix().iter())
            .all(|x| x.is_finite())
    };
    if !tcp.iter().chain(tip).all(finite) {
        return Err("a pose is not finite".into());
    }
    let (w, x, tip_from) = match hand_eye(tcp, tip) {
        Some((w, x)) => (w, x, TipFrom::Fitted),
        None => {
            let w = mean(tcp.iter().zip(tip).map(|(f, t)| t * f.inverse())).ok_or("no poses")?;
            (w, Pose::identity(), TipFrom::Assumed)
        }
    };
    let (dp, dr) = residuals(&w, &x, tcp, tip);
    if dp <= FIT_POSITION_M && dr <= FIT_ROTATION_RAD {
        return Ok(MountFit {
            world_from_base: w,
            tcp_from_tip: x,
            max_position_m: dp,
            max_rotation_rad: dr,
            tip: tip_from,
        });
    }
    Err(format!(
        "no base explains the recorded gripper poses with this arm model: {:.1} mm / {:.1} mrad apart at worst{} (is it the right URDF, tcp and joint order?)",
        dp * 1e3,
        dr * 1e3,
        match tip_from {
            TipFrom::Fitted => " with a fitted tip offset",
            TipFrom::Assumed => " with the tip at the model's TCP (the gripper does not turn about two axes, so a tip offset cannot be fitted)",
        }
    ))
}

/// `A W = W B` over step pairs: `(W, X)`, or `None` when the tip's rotations do not span two axes.
fn hand_eye(tcp: &[Pose], tip: &[Pose]) -> Option<(Pose, Pose)> {
    let n = tcp.len();
    let total = n * n.saturating_sub(1) / 2;
    let stride = total.div_ceil(MAX_PAIRS).max(1);
    let mut pairs = Vec::new();
    let mut k = 0;
    for i in 0..n {
        for j in i + 1..n {
            if k % stride == 0 {
                pairs.push((tip[i] * tip[j].inverse(), tcp[i] * tcp[j].inverse()));
            }
            k += 1;
        }
    }
    let mut m = Matrix3::zeros();
    for (a, b) in &pairs {
        let (alpha, beta) = (a.rotation.scaled_axis(), b.rotation.scaled_axis());
        if beta.norm() > MIN_TURN_RAD {
            m += alpha * beta.transpose();
        }
    }
    let mut s: Vec<f64> = m.singular_values().iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    // two independent axes, each turned by a usable angle
    if !(s[0] > 0.0 && s[1] > MIN_SPREAD * s[0] && s[1] > MIN_TURN_RAD * MIN_TURN_RAD) {
        return None;
    }
    let r_w = project(&m);
    let (mut ata, mut atb) = (Matrix3::zeros(), Vector3::zeros());
    for (a, b) in &pairs {
        let c = a.rotation.matrix() - Matrix3::identity();
        let d = r_w * b.translation.vector - a.translation.vector;
        ata += c.transpose() * c;
        atb += c.transpose() * d;
    }
    let t_w = ata.try_inverse()? * atb;
    let w = Pose::from_parts(Translation3::from(t_w), r_w);
    let x = mean(tcp.iter().zip(tip).map(|(f, t)| (w * f).inverse() * t))?;
    Some((w, x))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(xyz: [f64; 3], axis_angle: [f64; 3]) -> Pose {
        Pose::from_parts(
            Translation3::new(xyz[0], xyz[1], xyz[2]),
            Rotation3::new(Vector3::from(axis_angle)),
        )
    }

    /// TCP poses of a wrist turning about several axes.
    fn tcp_poses(n: usize, turn: f64) -> Vec<Pose> {
        (0..n)
            .map(|i| {
                let s = i as f64 / n as f64;
                pose(
                    [0.4 + 0.1 * s, -0.2 + 0.3 * s, 0.3 + 0.05 * (6.0 * s).sin()],
                    [turn * (5.0 * s).sin(), turn * (3.0 * s).cos(), 0.3 * s],
                )
            })
            .collect()
    }

    #[test]
    fn a_known_base_and_tip_offset_are_recovered_when_the_tip_turns() {
        let w = pose([0.1, 0.45, 0.02], [0.0, 0.0, -1.2]);
        for x in [Pose::identity(), pose([0.0, 0.01, 0.03], [0.0, 0.0, 0.785])] {
            let tcp = tcp_poses(50, 0.4);
            let tip: Vec<Pose> = tcp.iter().map(|f| w * f * x).collect();
            let fit = fit_mount(&tcp, &tip).unwrap();
            assert_eq!(fit.tip, TipFrom::Fitted);
            let e = fit.world_from_base.inverse() * w;
            assert!(e.translation.vector.norm() < 1e-9, "{e}");
            assert!(log3_angle(&e.rotation) < 1e-9);
            let ex = fit.tcp_from_tip.inverse() * x;
            assert!(ex.translation.vector.norm() < 1e-9 && log3_angle(&ex.rotation) < 1e-9);
            assert!(fit.max_position_m < 1e-9 && fit.max_rotation_rad < 1e-9);
        }
    }

    #[test]
    fn a_tip_that_does_not_turn_is_taken_as_the_tcp_and_says_so() {
        let w = pose([0.1, 0.45, 0.02], [0.0, 0.0, -1.2]);
        // the wrist turns about one axis only (z)
        let tcp: Vec<Pose> = tcp_poses(30, 0.0);
        let fit = fit_mount(&tcp, &tcp.iter().map(|f| w * f).collect::<Vec<_>>()).unwrap();
        assert_eq!(fit.tip, TipFrom::Assumed);
        let e = fit.world_from_base.inverse() * w;
        assert!(e.translation.vector.norm() < 1e-9 && log3_angle(&e.rotation) < 1e-9);
        // an offset along the turning axis is indistinguishable from a shifted base: the fit
        // explains the poses, with the tip assumed at the TCP and the base shifted by the offset
        let x = pose([0.0, 0.0, 0.05], [0.0, 0.0, 0.0]);
        let tip: Vec<Pose> = tcp.iter().map(|f| w * f * x).collect();
        let fit = fit_mount(&tcp, &tip).unwrap();
        assert_eq!(fit.tip, TipFrom::Assumed);
        let shift = (fit.world_from_base.inverse() * w)
            .translation
            .vector
            .norm();
        assert!((shift - 0.05).abs() < 1e-9, "{shift}");
    }

    #[test]
    fn a_rigid_mount_is_recovered_and_a_loose_one_measured() {
        let link = tcp_poses(20, 0.4);
        let m = pose([0.0, 0.05, -0.08], [0.3, 0.0, 0.0]);
        let cam: Vec<Pose> = link.iter().map(|l| l * m).collect();
        let (fit, dp, dr) = fit_rigid_mount(&link, &cam).unwrap();
        let e = fit.inverse() * m;
        assert!(e.translation.vector.norm() < 1e-12 && log3_angle(&e.rotation) < 1e-12);
        assert!(dp < 1e-12 && dr < 1e-12);
        // one step 3 mm off: the disagreement says so
        let mut moved = cam.clone();
        moved[7].translation.vector.x += 0.003;
        let (_, dp, _) = fit_rigid_mount(&link, &moved).unwrap();
        assert!((dp - 0.003 * 19.0 / 20.0).abs() < 1e-9, "{dp}");
        let h = m.to_homogeneous();
        let back = rigid(&h);
        assert!((back.to_homogeneous() - h).abs().max() < 1e-15);
    }

    #[test]
    fn poses_of_another_arm_are_refused_with_the_figures() {
        let w = pose([0.1, 0.45, 0.02], [0.0, 0.0, -1.2]);
        for turn in [0.4, 0.0] {
            let tcp = tcp_poses(40, turn);
            // recorded poses from another arm (its motion 20 % larger): nothing explains them
            let tip: Vec<Pose> = tcp
                .iter()
                .map(|f| {
                    let mut g = *f;
                    g.translation.vector *= 1.2;
                    w * g
                })
                .collect();
            let err = fit_mount(&tcp, &tip).unwrap_err();
            assert!(
                err.contains("no base explains") && err.contains(" mm / "),
                "{err}"
            );
        }
        let tcp = tcp_poses(3, 0.4);
        assert!(fit_mount(&tcp, &tcp[..2]).is_err());
        let mut bad = tcp.clone();
        bad[1].translation.vector.x = f64::NAN;
        assert!(fit_mount(&tcp, &bad).unwrap_err().contains("not finite"));
    }
}

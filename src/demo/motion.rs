//! The coordinated bimanual motion of one demo episode: TCP waypoints per phase, minimum-jerk
//! time-parametrisation in Cartesian space, IK seeded along the way, analytic joint velocities and
//! accelerations (`q̇ = J⁻¹ V`, `q̈ = J⁻¹ (A − J̇ q̇)`), and physically derived efforts:
//! `τ = RNEA(q, q̇, q̈) − Jᵀ w + b_v q̇ + b_c tanh(q̇/ε) + noise`, with `w` the wrench the held object
//! exerts on the robot at the TCP (weight and inertia `m (g − a)` shared by the two grippers, plus
//! the squeeze along the TCP's y axis).

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Translation3, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::scene::ObjectShape;
use super::{DemoError, DemoOptions};
use crate::robot::rig::{Arm, Rig, Side};
use crate::robot::{frame_jacobian, frame_pose, log3, rnea, IkOptions, Pose, RobotData};

/// Phases of the task, in order.
pub const PHASES: [&str; 7] = [
    "approach", "grasp", "lift", "hold", "place", "release", "retreat",
];
/// Share of the episode's steps per phase (sums to 1).
const PHASE_SHARE: [f64; 7] = [0.22, 0.10, 0.14, 0.12, 0.14, 0.08, 0.20];

/// Viscous friction per arm joint, N·m·s/rad.
pub const FRICTION_VISCOUS: [f64; 6] = [1.2, 1.0, 0.8, 0.4, 0.3, 0.25];
/// Coulomb friction per arm joint, N·m (times `tanh(q̇ / FRICTION_EPSILON)`).
pub const FRICTION_COULOMB: [f64; 6] = [1.0, 0.9, 0.7, 0.3, 0.25, 0.2];
/// Smoothing velocity of the Coulomb term, rad/s.
pub const FRICTION_EPSILON: f64 = 0.01;
/// Effort sensor noise σ per arm joint, N·m.
pub const EFFORT_NOISE: [f64; 6] = [0.15, 0.15, 0.1, 0.04, 0.04, 0.03];
/// Velocity sensor noise σ, rad/s.
pub const VELOCITY_NOISE: f64 = 0.002;
/// Capsule radius of the arm links for the collision checks, m.
pub const LINK_RADIUS_M: f64 = 0.045;
/// Least TCP–TCP distance, m.
pub const MIN_TCP_DISTANCE_M: f64 = 0.05;
/// Link frames whose z is a joint axis, base to wrist (the UR5 URDF's link names).
pub const JOINT_LINKS: [&str; 6] = [
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
];
/// Fully open gripper, m.
pub const GRIPPER_OPEN_M: f64 = 0.085;

/// One arm's recorded and true signals over an episode (rows are steps; `q`-wide rows hold the
/// six arm joints then the gripper).
#[derive(Debug, Clone, Default)]
pub struct ArmTrack {
    /// True joint positions (7).
    pub q: Vec<Vec<f64>>,
    /// True joint velocities (7), analytic.
    pub v: Vec<Vec<f64>>,
    /// True joint accelerations (7), analytic.
    pub a: Vec<Vec<f64>>,
    /// Recorded velocities (7): true + noise.
    pub velocity: Vec<Vec<f64>>,
    /// Recorded efforts of the six arm joints.
    pub effort: Vec<Vec<f64>>,
    /// Wrench `[f; m]` the object exerts on the robot at the TCP, world axes (zero without contact).
    pub wrench_in_world: Vec<[f64; 6]>,
    /// Gripper command (0 = closed).
    pub gripper_command: Vec<f64>,
    /// The gripper touches the object.
    pub contact: Vec<bool>,
    /// World pose of the TCP.
    pub world_from_tcp: Vec<Pose>,
}

/// The motion of one episode.
#[derive(Debug, Clone)]
pub struct Motion {
    /// Phase index per step (into [`PHASES`]).
    pub phase: Vec<usize>,
    /// Left and right arm.
    pub arms: [ArmTrack; 2],
    /// Object pose per step.
    pub world_from_object: Vec<Pose>,
    /// The object is lifted off the table (its weight is on the grippers).
    pub lifted: Vec<bool>,
    /// Object mass, kg.
    pub mass_kg: f64,
    /// Squeeze force per gripper, N.
    pub squeeze_n: f64,
    /// Step rate, Hz.
    pub hz: f64,
}

/// What the object asks of the motion.
#[derive(Debug, Clone)]
pub(crate) struct GraspPlan {
    pub world_from_object: Pose,
    pub object_from_tcp: [Pose; 2],
    pub grasp_width_m: f64,
    pub mass_kg: f64,
}

fn rotation_from_axes(x: Vector3<f64>, y: Vector3<f64>, z: Vector3<f64>) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]))
}

/// The grasp of an object: TCP poses in the object frame and the width between the pads.
pub(crate) fn grasp_plan(shape: &ObjectShape, world_from_object: Pose, mass_kg: f64) -> GraspPlan {
    match shape {
        ObjectShape::Ball {
            radius_m,
            pinch_offset_m,
        } => {
            // each gripper pinches a chord of the ball at ±pinch_offset along y, opening along x
            let d = *pinch_offset_m;
            let w = 2.0 * (radius_m * radius_m - d * d).max(0.0).sqrt();
            let left = Pose::from_parts(
                Translation3::new(0.0, d, 0.0),
                rotation_from_axes(-Vector3::z(), Vector3::x(), -Vector3::y()),
            );
            let right = Pose::from_parts(
                Translation3::new(0.0, -d, 0.0),
                rotation_from_axes(-Vector3::z(), -Vector3::x(), Vector3::y()),
            );
            GraspPlan {
                world_from_object,
                object_from_tcp: [left, right],
                grasp_width_m: w,
                mass_kg,
            }
        }
        ObjectShape::Tray {
            size_m, handle_m, ..
        } => {
            // handles stick out along ±y at the rim; the pads pinch them top and bottom
            let y = 0.5 * size_m[1] + 0.5 * handle_m[1];
            let z = 0.5 * size_m[2] - 0.5 * handle_m[2];
            let left = Pose::from_parts(
                Translation3::new(0.0, y, z),
                rotation_from_axes(Vector3::x(), Vector3::z(), -Vector3::y()),
            );
            let right = Pose::from_parts(
                Translation3::new(0.0, -y, z),
                rotation_from_axes(-Vector3::x(), Vector3::z(), Vector3::y()),
            );
            GraspPlan {
                world_from_object,
                object_from_tcp: [left, right],
                grasp_width_m: handle_m[2],
                mass_kg,
            }
        }
    }
}

/// Minimum-jerk profile `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵` over a duration: `(s, ṡ, s̈)` at time `t`.
pub fn min_jerk(t: f64, duration: f64) -> (f64, f64, f64) {
    if duration <= 0.0 || t >= duration {
        return (1.0, 0.0, 0.0);
    }
    if t <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let x = t / duration;
    let s = x * x * x * (10.0 - 15.0 * x + 6.0 * x * x);
    let ds = 30.0 * x * x * (1.0 - x) * (1.0 - x) / duration;
    let dds = 60.0 * x * (1.0 - 3.0 * x + 2.0 * x * x) / (duration * duration);
    (s, ds, dds)
}

/// A TCP segment: from one pose to another with a minimum-jerk profile (linear translation,
/// rotation along the geodesic), starting at `start_s` for `duration_s`.
#[derive(Debug, Clone)]
struct Segment {
    start_s: f64,
    duration_s: f64,
    from: Pose,
    to: Pose,
}

impl Segment {
    /// Pose, twist `[v; ω]` and its derivative in world axes at time `t`.
    fn sample(&self, t: f64) -> (Pose, Vector6<f64>, Vector6<f64>) {
        let (s, ds, dds) = min_jerk(t - self.start_s, self.duration_s);
        let dp = self.to.translation.vector - self.from.translation.vector;
        let omega_body = log3(&(self.from.rotation.transpose() * self.to.rotation).into_inner());
        let rot = self.from.rotation * Rotation3::new(omega_body * s);
        let omega_world = self.from.rotation * omega_body;
        let pose = Pose::from_parts(
            Translation3::from(self.from.translation.vector + dp * s),
            rot,
        );
        let twist = Vector6::new(
            dp.x * ds,
            dp.y * ds,
            dp.z * ds,
            omega_world.x * ds,
            omega_world.y * ds,
            omega_world.z * ds,
        );
        let dtwist = Vector6::new(
            dp.x * dds,
            dp.y * dds,
            dp.z * dds,
            omega_world.x * dds,
            omega_world.y * dds,
            omega_world.z * dds,
        );
        (pose, twist, dtwist)
    }
}

/// Phase boundaries (first step of each phase, plus the end) for `steps` steps.
pub fn phase_starts(steps: usize) -> [usize; 8] {
    let mut out = [0usize; 8];
    let mut acc = 0.0;
    for (i, share) in PHASE_SHARE.iter().enumerate() {
        acc += share;
        out[i + 1] = ((acc * steps as f64).round() as usize).min(steps);
    }
    out[7] = steps;
    out
}

/// IK seed of the first step: elbow up, wrist below the forearm (the rig turns the two bases by π
/// about z relative to each other, so the same configuration suits both arms; the pan follows the
/// object's side).
fn seed_q(side: Side) -> Vec<f64> {
    let pan = match side {
        Side::Left => 0.3,
        Side::Right => -0.3,
    };
    vec![pan, -1.9, -1.5, -1.2, 1.57, 0.0, GRIPPER_OPEN_M]
}

/// Generate the motion of one episode.
pub(crate) fn generate(
    rig: &Rig,
    plan: &GraspPlan,
    options: &DemoOptions,
    rng: &mut ChaCha8Rng,
    episode: usize,
) -> Result<Motion, DemoError> {
    let steps = options.steps;
    let dt = 1.0 / options.hz;
    let starts = phase_starts(steps);
    let t_of = |k: usize| k as f64 * dt;
    let lift_m: f64 = rng.random_range(0.12..0.20);
    let squeeze_n: f64 = rng.random_range(10.0..20.0);
    let back_m: f64 = rng.random_range(0.08..0.12);
    let home_back_m: f64 = rng.random_range(0.16..0.22);
    let home_up_m: f64 = rng.random_range(0.15..0.25);
    let open_m = (plan.grasp_width_m + 0.025).min(GRIPPER_OPEN_M);
    let w = plan.grasp_width_m;
    let noise_seed: u64 = rng.random();
    let mut noise_rng = ChaCha8Rng::seed_from_u64(noise_seed);

    // object trajectory: on the table, lifted by lift_m with min-jerk, held, placed back
    let lift_seg = |t: f64| -> (f64, f64, f64) {
        let (s_up, ds_up, dds_up) =
            min_jerk(t - t_of(starts[2]), t_of(starts[3]) - t_of(starts[2]));
        let (s_dn, ds_dn, dds_dn) =
            min_jerk(t - t_of(starts[4]), t_of(starts[5]) - t_of(starts[4]));
        (
            lift_m * (s_up - s_dn),
            lift_m * (ds_up - ds_dn),
            lift_m * (dds_up - dds_dn),
        )
    };

    let mut phase = Vec::with_capacity(steps);
    let mut world_from_object = Vec::with_capacity(steps);
    let mut lifted = Vec::with_capacity(steps);
    for k in 0..steps {
        let p = (0..7).rfind(|&i| k >= starts[i]).unwrap_or(0);
        phase.push(p);
        let (z, _, _) = lift_seg(t_of(k));
        let mut pose = plan.world_from_object;
        pose.translation.vector.z += z;
        world_from_object.push(pose);
        lifted.push(z > 5e-4);
    }

    let mut arms = [ArmTrack::default(), ArmTrack::default()];
    for (a, side) in Side::BOTH.into_iter().enumerate() {
        let arm = rig.arm(side);
        let approach_dir =
            plan.world_from_object.rotation * plan.object_from_tcp[a].rotation * Vector3::z();
        let grasp = plan.world_from_object * plan.object_from_tcp[a];
        let shifted = |back: f64, up: f64| {
            let mut p = grasp;
            p.translation.vector += -approach_dir * back + Vector3::z() * up;
            p
        };
        let pre = shifted(back_m, 0.0);
        let home = shifted(home_back_m, home_up_m);
        let seg = |from: Pose, to: Pose, k0: usize, k1: usize| Segment {
            start_s: t_of(k0),
            duration_s: t_of(k1) - t_of(k0),
            from,
            to,
        };
        let k_split_a = starts[0] + (starts[1] - starts[0]) * 3 / 5;
        let k_split_r = starts[6] + (starts[7] - starts[6]) * 2 / 5;
        let segments = [
            seg(home, pre, starts[0], k_split_a),
            seg(pre, grasp, k_split_a, starts[1]),
            seg(grasp, grasp, starts[1], starts[2]),
            seg(grasp, grasp, starts[5], starts[6]),
            seg(grasp, pre, starts[6], k_split_r),
            seg(pre, home, k_split_r, steps.saturating_sub(1).max(k_split_r)),
        ];
        let mut data = RobotData::new(&arm.model);
        let track = &mut arms[a];
        let mut seed = seed_q(side);
        let ik_options = IkOptions {
            max_attempts: 1,
            ..IkOptions::default()
        };
        let ik_first = IkOptions::default();
        let base_rot = arm.world_from_base.rotation;
        let gravity_base = base_rot.inverse() * Vector3::new(0.0, 0.0, -9.81);
        let gravity = [gravity_base.x, gravity_base.y, gravity_base.z];
        let mut tau = vec![0.0; arm.model.nq()];
        for k in 0..steps {
            let t = t_of(k);
            let p = phase[k];
            // TCP pose, twist and its derivative
            let (pose, twist, dtwist) = if (2..=4).contains(&p) {
                let (z, dz, ddz) = lift_seg(t);
                let mut pose = grasp;
                pose.translation.vector.z += z;
                (
                    pose,
                    Vector6::new(0.0, 0.0, dz, 0.0, 0.0, 0.0),
                    Vector6::new(0.0, 0.0, ddz, 0.0, 0.0, 0.0),
                )
            } else {
                let s = match p {
                    0 if k < k_split_a => &segments[0],
                    0 => &segments[1],
                    1 => &segments[2],
                    5 => &segments[3],
                    _ if k < k_split_r => &segments[4],
                    _ => &segments[5],
                };
                s.sample(t)
            };
            // gripper opening (analytic) and command
            let (g, dg, ddg, cmd) = match p {
                0 => (open_m, 0.0, 0.0, open_m),
                1 => {
                    let dur = t_of(starts[2]) - t_of(starts[1]);
                    let (s, ds, dds) = min_jerk(t - t_of(starts[1]), 0.5 * dur);
                    (
                        open_m + (w - open_m) * s,
                        (w - open_m) * ds,
                        (w - open_m) * dds,
                        0.0,
                    )
                }
                2..=4 => (w, 0.0, 0.0, 0.0),
                5 => {
                    let dur = t_of(starts[6]) - t_of(starts[5]);
                    let (s, ds, dds) = min_jerk(t - t_of(starts[5]) - 0.2 * dur, 0.6 * dur);
                    (
                        w + (open_m - w) * s,
                        (open_m - w) * ds,
                        (open_m - w) * dds,
                        open_m,
                    )
                }
                _ => (open_m, 0.0, 0.0, open_m),
            };
            let contact = (1..=5).contains(&p) && g <= w + 1e-9;
            // IK, seeded at the previous step
            let ik = if k == 0 { &ik_first } else { &ik_options };
            let sol = arm
                .solve_tcp(&mut data, &pose, Some(&seed), ik)
                .map_err(|e| DemoError::Motion {
                    episode,
                    step: k,
                    arm: side.name(),
                    what: format!("IK of the TCP waypoint failed: {e}"),
                })?;
            let mut q = sol.q;
            q[6] = g;
            // joint velocity and acceleration from the twist (base axes)
            let jac = frame_jacobian(&arm.model, &mut data, &q, arm.tcp)
                .map_err(|e| motion_err(episode, k, side, e))?;
            let j6 = jac.columns(0, 6).into_owned();
            let lu = j6.clone().lu();
            let to_base = |x: &Vector6<f64>| {
                let l = base_rot.inverse() * Vector3::new(x[0], x[1], x[2]);
                let r = base_rot.inverse() * Vector3::new(x[3], x[4], x[5]);
                DVector::from_vec(vec![l.x, l.y, l.z, r.x, r.y, r.z])
            };
            let mut rhs_v = to_base(&twist);
            // the gripper joint does not move the TCP frame (column 6 is zero); keep it general
            rhs_v -= jac.column(6) * dg;
            let qd6 = lu.solve(&rhs_v).ok_or_else(|| DemoError::Motion {
                episode,
                step: k,
                arm: side.name(),
                what: "singular Jacobian".into(),
            })?;
            let mut v = qd6.iter().copied().collect::<Vec<_>>();
            v.push(dg);
            // J̇ q̇ as the directional derivative of J along q̇ (central, h = 1e-6 s)
            let h = 1e-6;
            let qp: Vec<f64> = q.iter().zip(&v).map(|(x, d)| x + h * d).collect();
            let qm: Vec<f64> = q.iter().zip(&v).map(|(x, d)| x - h * d).collect();
            let jp = frame_jacobian(&arm.model, &mut data, &qp, arm.tcp)
                .map_err(|e| motion_err(episode, k, side, e))?;
            let jm = frame_jacobian(&arm.model, &mut data, &qm, arm.tcp)
                .map_err(|e| motion_err(episode, k, side, e))?;
            let jdot: DMatrix<f64> = (jp - jm) / (2.0 * h);
            let vv = DVector::from_vec(v.clone());
            let mut rhs_a = to_base(&dtwist) - &jdot * &vv;
            rhs_a -= jac.column(6) * ddg;
            let qdd6 = lu.solve(&rhs_a).ok_or_else(|| DemoError::Motion {
                episode,
                step: k,
                arm: side.name(),
                what: "singular Jacobian".into(),
            })?;
            let mut acc = qdd6.iter().copied().collect::<Vec<_>>();
            acc.push(ddg);
            // limits
            arm.model
                .check_limits("q", &q, 1e-9)
                .map_err(|e| motion_err(episode, k, side, e))?;
            for (i, lim) in arm.model.limits().iter().enumerate() {
                if v[i].abs() > lim.velocity {
                    return Err(DemoError::Motion {
                        episode,
                        step: k,
                        arm: side.name(),
                        what: format!(
                            "joint {} velocity {:.3} exceeds its limit {:.3}",
                            arm.model.joint_names()[i],
                            v[i],
                            lim.velocity
                        ),
                    });
                }
            }
            // efforts: RNEA + object wrench + friction + noise
            rnea(&arm.model, &mut data, &q, &v, &acc, gravity, &mut tau)
                .map_err(|e| motion_err(episode, k, side, e))?;
            let world_from_tcp = arm.world_from_base
                * frame_pose(&arm.model, &mut data, &q, arm.tcp)
                    .map_err(|e| motion_err(episode, k, side, e))?;
            let mut wrench = [0.0; 6];
            if contact && options.with_object {
                let y_tcp = world_from_tcp.rotation * Vector3::y();
                let mut f = y_tcp * squeeze_n;
                if lifted[k] {
                    let (_, _, ddz) = lift_seg(t);
                    // the object needs m (a − g) from the grippers; each carries half of it and
                    // feels the reaction m (g − a) / 2
                    let a_obj = Vector3::new(0.0, 0.0, ddz);
                    let g_vec = Vector3::new(0.0, 0.0, -9.81);
                    f += (g_vec - a_obj) * (0.5 * plan.mass_kg);
                }
                wrench = [f.x, f.y, f.z, 0.0, 0.0, 0.0];
            }
            let f_base = base_rot.inverse() * Vector3::new(wrench[0], wrench[1], wrench[2]);
            let m_base = base_rot.inverse() * Vector3::new(wrench[3], wrench[4], wrench[5]);
            let w_base = DVector::from_vec(vec![
                f_base.x, f_base.y, f_base.z, m_base.x, m_base.y, m_base.z,
            ]);
            let ext = jac.transpose() * w_base;
            let mut effort = Vec::with_capacity(6);
            let mut velocity = Vec::with_capacity(7);
            for i in 0..6 {
                let friction = FRICTION_VISCOUS[i] * v[i]
                    + FRICTION_COULOMB[i] * (v[i] / FRICTION_EPSILON).tanh();
                let noise = if options.noise {
                    sample(&mut noise_rng, EFFORT_NOISE[i])
                } else {
                    0.0
                };
                effort.push(tau[i] - ext[i] + friction + noise);
            }
            for x in &v {
                let noise = if options.noise {
                    sample(&mut noise_rng, VELOCITY_NOISE)
                } else {
                    0.0
                };
                velocity.push(x + noise);
            }
            seed = q.clone();
            track.q.push(q);
            track.v.push(v);
            track.a.push(acc);
            track.velocity.push(velocity);
            track.effort.push(effort);
            track.wrench_in_world.push(wrench);
            track.gripper_command.push(cmd);
            track.contact.push(contact);
            track.world_from_tcp.push(world_from_tcp);
        }
        if !options.with_object {
            track.contact.iter_mut().for_each(|c| *c = false);
        }
    }
    // the object is carried rigidly by the left gripper while lifted
    for k in 0..steps {
        if lifted[k] {
            let tcp_from_object = plan.object_from_tcp[0].inverse();
            world_from_object[k] = arms[0].world_from_tcp[k] * tcp_from_object;
        }
    }
    check_collisions(rig, &arms, episode)?;
    Ok(Motion {
        phase,
        arms,
        world_from_object,
        lifted,
        mass_kg: plan.mass_kg,
        squeeze_n,
        hz: options.hz,
    })
}

fn sample(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    Normal::new(0.0, sigma).map_or(0.0, |n| n.sample(rng))
}

fn motion_err(episode: usize, step: usize, side: Side, e: crate::robot::RobotError) -> DemoError {
    DemoError::Motion {
        episode,
        step,
        arm: side.name(),
        what: e.to_string(),
    }
}

/// A capsule's axis segment (world frame), radius [`LINK_RADIUS_M`].
pub type Capsule = (Vector3<f64>, Vector3<f64>);

/// Capsule segments of one arm at `q` (world frame): base → shoulder, the joint chain, and the
/// wrist → palm (the fingers are checked through the TCP–TCP distance).
pub fn arm_capsules(
    arm: &Arm,
    data: &mut RobotData,
    q: &[f64],
) -> Result<Vec<Capsule>, crate::robot::RobotError> {
    let mut points = vec![arm.world_from_base.translation.vector];
    for link in JOINT_LINKS {
        let frame = arm.model.frame_index(link)?;
        points.push(
            (arm.world_from_base * frame_pose(&arm.model, data, q, frame)?)
                .translation
                .vector,
        );
    }
    let tcp = arm.world_from_base * frame_pose(&arm.model, data, q, arm.tcp)?;
    points.push(
        (tcp * Translation3::new(0.0, 0.0, -0.07))
            .translation
            .vector,
    );
    Ok(points.windows(2).map(|w| (w[0], w[1])).collect())
}

/// Distance between segments `[p0, p1]` and `[q0, q1]`.
pub fn segment_distance(
    p0: &Vector3<f64>,
    p1: &Vector3<f64>,
    q0: &Vector3<f64>,
    q1: &Vector3<f64>,
) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let (s, t) = if a < 1e-12 && e < 1e-12 {
        (0.0, 0.0)
    } else if a < 1e-12 {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e < 1e-12 {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > 1e-12 {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

/// Least arm–arm capsule clearance (surface distance) and TCP–TCP distance at one step.
pub fn clearances(
    rig: &Rig,
    q_left: &[f64],
    q_right: &[f64],
) -> Result<(f64, f64, f64), crate::robot::RobotError> {
    let mut dl = RobotData::new(&rig.left.model);
    let mut dr = RobotData::new(&rig.right.model);
    let cl = arm_capsules(&rig.left, &mut dl, q_left)?;
    let cr = arm_capsules(&rig.right, &mut dr, q_right)?;
    let mut arm_arm = f64::INFINITY;
    for (a0, a1) in &cl {
        for (b0, b1) in &cr {
            arm_arm = arm_arm.min(segment_distance(a0, a1, b0, b1) - 2.0 * LINK_RADIUS_M);
        }
    }
    // self: segments at least three apart in the chain
    let mut self_clear = f64::INFINITY;
    for caps in [&cl, &cr] {
        for i in 0..caps.len() {
            for j in (i + 3)..caps.len() {
                let d = segment_distance(&caps[i].0, &caps[i].1, &caps[j].0, &caps[j].1);
                self_clear = self_clear.min(d - 2.0 * 0.035);
            }
        }
    }
    let tl = rig.left.world_from_tcp(&mut dl, q_left)?;
    let tr = rig.right.world_from_tcp(&mut dr, q_right)?;
    let tcp = (tl.translation.vector - tr.translation.vector).norm();
    Ok((arm_arm, self_clear, tcp))
}

/// The lowest world z of the arm's joint chain above the shoulder (elbow, wrist joints, palm).
pub fn lowest_link_point(
    rig: &Rig,
    side: Side,
    q: &[f64],
) -> Result<f64, crate::robot::RobotError> {
    let arm = rig.arm(side);
    let mut data = RobotData::new(&arm.model);
    let caps = arm_capsules(arm, &mut data, q)?;
    Ok(caps
        .iter()
        .skip(2)
        .flat_map(|(a, b)| [a.z, b.z])
        .fold(f64::INFINITY, f64::min))
}

fn check_collisions(rig: &Rig, arms: &[ArmTrack; 2], episode: usize) -> Result<(), DemoError> {
    for k in 0..arms[0].q.len() {
        let (arm_arm, self_clear, tcp) = clearances(rig, &arms[0].q[k], &arms[1].q[k])
            .map_err(|e| motion_err(episode, k, Side::Left, e))?;
        let (low_l, low_r) = (
            lowest_link_point(rig, Side::Left, &arms[0].q[k]),
            lowest_link_point(rig, Side::Right, &arms[1].q[k]),
        );
        let low = low_l
            .and_then(|l| low_r.map(|r| l.min(r)))
            .map_err(|e| motion_err(episode, k, Side::Left, e))?;
        if low < super::TABLE_HEIGHT_M + 0.02 {
            return Err(DemoError::Motion {
                episode,
                step: k,
                arm: "both",
                what: format!("a link comes down to z = {low:.3} m, at or below the table"),
            });
        }
        if arm_arm < 0.0 || self_clear < 0.0 || tcp < MIN_TCP_DISTANCE_M {
            return Err(DemoError::Motion {
                episode,
                step: k,
                arm: "both",
                what: format!(
                    "collision: arm–arm clearance {arm_arm:.3} m, self clearance {self_clear:.3} m, TCP–TCP {tcp:.3} m"
                ),
            });
        }
    }
    Ok(())
}

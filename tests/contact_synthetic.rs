//! Contact detection on synthetic torque signals with known contact segments: efforts = RNEA of a
//! smooth trajectory + viscous/Coulomb friction + Gaussian sensor noise + Jᵀ·wrench of a held object
//! while in contact. Requirements (issue 5): F1 ≥ 0.95, onset delay ≤ 3 steps, < 1 % false positives
//! on contact-free data. Fixed seeds; 10 Hz like the demo data.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use ropa::contact::{detect_arm, ArmSignals, ContactConfig};
use ropa::robot::{frame_jacobian, rnea, RobotData, RobotModel, DEFAULT_GRAVITY};

struct Episode {
    time: Vec<f64>,
    q: Vec<Vec<f64>>,
    v: Vec<Vec<f64>>,
    effort: Vec<Vec<f64>>,
    truth: Vec<bool>,
}

fn model() -> RobotModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/ur5/ur5.urdf");
    RobotModel::from_urdf_file(&path, None, "tcp").unwrap()
}

fn synth(model: &RobotModel, seed: u64, steps: usize, contacts: &[(usize, usize)]) -> Episode {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = RobotData::new(model);
    let nq = model.nq();
    let hz = 10.0;
    let q0 = [0.0, -1.3, 1.6, -1.9, -1.57, 0.0, 0.03];
    let amp: Vec<f64> = (0..6).map(|_| rng.random_range(0.1..0.4)).collect();
    let omega: Vec<f64> = (0..6).map(|_| rng.random_range(0.3..1.0)).collect();
    let phase: Vec<f64> = (0..6)
        .map(|_| rng.random_range(0.0..std::f64::consts::TAU))
        .collect();
    let viscous: Vec<f64> = (0..6).map(|_| rng.random_range(0.5..2.0)).collect();
    let coulomb: Vec<f64> = (0..6).map(|_| rng.random_range(0.3..1.5)).collect();
    let noise_sd = [0.15, 0.15, 0.1, 0.04, 0.04, 0.03];
    let mass = rng.random_range(0.5..1.5);
    let squeeze = rng.random_range(5.0..20.0);
    let mut ep = Episode {
        time: vec![],
        q: vec![],
        v: vec![],
        effort: vec![],
        truth: vec![false; steps],
    };
    let mut tau = vec![0.0; nq];
    for t in 0..steps {
        let time = t as f64 / hz;
        let mut q = q0.to_vec();
        let mut v = vec![0.0; nq];
        let mut a = vec![0.0; nq];
        for j in 0..6 {
            let arg = omega[j] * time + phase[j];
            q[j] += amp[j] * arg.sin();
            v[j] = amp[j] * omega[j] * arg.cos();
            a[j] = -amp[j] * omega[j] * omega[j] * arg.sin();
        }
        rnea(model, &mut data, &q, &v, &a, DEFAULT_GRAVITY, &mut tau).unwrap();
        let mut effort = tau.clone();
        // ramp 0.5 → 1 over the first two contact steps
        let mut weight = 0.0;
        for &(s, e) in contacts {
            if t >= s && t <= e {
                ep.truth[t] = true;
                weight = if t == s { 0.5 } else { 1.0 };
            }
        }
        if weight > 0.0 {
            let jac = frame_jacobian(model, &mut data, &q, model.tip_frame()).unwrap();
            // the object's weight pulls the TCP down, the grasp pushes along the TCP's y axis
            let tcp = ropa::robot::frame_pose(model, &mut data, &q, model.tip_frame()).unwrap();
            let push = tcp.rotation * nalgebra::Vector3::y() * squeeze;
            let wrench =
                nalgebra::Vector6::new(push.x, push.y, push.z - mass * 9.81, 0.0, 0.0, 0.0)
                    * weight;
            // τ = −Jᵀ w (the wrench acts on the robot; the motors hold against it)
            let ext = -(jac.transpose() * wrench);
            for j in 0..nq {
                effort[j] += ext[j];
            }
        }
        for j in 0..6 {
            effort[j] += viscous[j] * v[j] + coulomb[j] * (v[j] / 0.02).tanh();
            effort[j] += Normal::new(0.0, noise_sd[j]).unwrap().sample(&mut rng);
        }
        let v_measured: Vec<f64> = v
            .iter()
            .map(|x| x + Normal::new(0.0, 0.002).unwrap().sample(&mut rng))
            .collect();
        ep.time.push(time);
        ep.q.push(q);
        ep.v.push(v_measured);
        ep.effort.push(effort);
    }
    ep
}

fn run(model: &RobotModel, ep: &Episode) -> Vec<bool> {
    let mut data = RobotData::new(model);
    let signals = ArmSignals {
        arm: "left",
        time_s: &ep.time,
        position: &ep.q,
        velocity: Some(&ep.v),
        effort: &ep.effort,
        gripper: None,
    };
    let joints: Vec<usize> = model.chain_joints().to_vec();
    detect_arm(
        model,
        &mut data,
        DEFAULT_GRAVITY,
        &joints,
        &signals,
        &ContactConfig::default(),
    )
    .unwrap()
    .flags
}

#[test]
fn detects_known_contact_segments() {
    let model = model();
    let (mut tp, mut fp, mut fn_) = (0usize, 0usize, 0usize);
    let mut worst_delay = 0;
    for seed in 0..40 {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let s1 = rng.random_range(30..50);
        let e1 = s1 + rng.random_range(20..50);
        let s2 = e1 + rng.random_range(15..30);
        let e2 = s2 + rng.random_range(10..30);
        let ep = synth(&model, seed, 200, &[(s1, e1), (s2, e2)]);
        let flags = run(&model, &ep);
        for (f, t) in flags.iter().zip(&ep.truth) {
            match (f, t) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fn_ += 1,
                _ => {}
            }
        }
        for (s, e) in [(s1, e1), (s2, e2)] {
            let onset = (s..=e).find(|&t| flags[t]).unwrap_or(e + 1);
            worst_delay = worst_delay.max(onset - s);
        }
    }
    let precision = tp as f64 / (tp + fp) as f64;
    let recall = tp as f64 / (tp + fn_) as f64;
    let f1 = 2.0 * precision * recall / (precision + recall);
    eprintln!("F1 {f1:.4} (precision {precision:.4}, recall {recall:.4}), worst onset delay {worst_delay} steps");
    assert!(f1 >= 0.95, "F1 {f1}");
    assert!(worst_delay <= 3, "onset delay {worst_delay}");
}

#[test]
fn few_false_positives_without_contact() {
    let model = model();
    let (mut flagged, mut total) = (0usize, 0usize);
    for seed in 100..140 {
        let ep = synth(&model, seed, 200, &[]);
        let flags = run(&model, &ep);
        flagged += flags.iter().filter(|f| **f).count();
        total += flags.len();
    }
    let rate = flagged as f64 / total as f64;
    eprintln!(
        "false-positive rate {:.4} % ({flagged}/{total})",
        rate * 100.0
    );
    assert!(rate < 0.01, "false-positive rate {rate}");
}

/// The gripper's hold evidence, by hand: fingers close from open onto an object at 0.6, stand still
/// while commanded closed, and open one step after the command does. The hold is the still stretch
/// short of open (the step after the command opens included, the fingers have not moved yet); the
/// closing and opening steps, a gripper closed on nothing, one standing still half-open without a
/// close command, and one that never moves hold nothing.
#[test]
fn gripper_hold_is_the_still_stretch_of_a_closed_command() {
    let time: Vec<f64> = (0..20).map(|i| i as f64 * 0.1).collect();
    let mut pos = vec![1.0; 20];
    pos[6] = 0.9;
    pos[7] = 0.75;
    pos[8..16].iter_mut().for_each(|p| *p = 0.6);
    pos[16] = 0.8;
    let mut cmd = vec![1.0; 20];
    cmd[5..15].iter_mut().for_each(|c| *c = 0.0);
    let config = ContactConfig::default();
    let hold = ropa::contact::gripper_hold(&time, &pos, &cmd, &config);
    let expected: Vec<bool> = (0..20).map(|t| (8..=15).contains(&t)).collect();
    assert_eq!(hold, expected);
    // closed on nothing: the fingers reach 0
    let empty: Vec<f64> = pos
        .iter()
        .map(|&p| if p == 0.6 { 0.0 } else { p })
        .collect();
    assert!(ropa::contact::gripper_hold(&time, &empty, &cmd, &config)
        .iter()
        .all(|h| !h));
    // half-open and still, never commanded closed
    assert!(
        ropa::contact::gripper_hold(&time, &pos, &[1.0; 20], &config)
            .iter()
            .all(|h| !h)
    );
    // a gripper that never moves
    assert!(
        ropa::contact::gripper_hold(&time, &[0.5; 20], &cmd, &config)
            .iter()
            .all(|h| !h)
    );
}

/// Where a hold starts. A soft landing (a minimum-jerk closing profile that ends at the object's
/// width over 2.3 s at 10 Hz, as the twin's fingers move: still slow for the last 0.2 s before they
/// touch) holds from the step the fingers reach the object; an impact (the fingers arrive at full
/// speed, then squeeze the pads 0.6 mm and a few µm more, as MuJoCo's position servos do) holds from
/// the impact step.
#[test]
fn gripper_hold_starts_when_the_fingers_touch() {
    let time: Vec<f64> = (0..60).map(|i| i as f64 * 0.1).collect();
    let (open, width) = (1.0, 0.55);
    let (start, touch) = (5, 28);
    let soft: Vec<f64> = (0..60)
        .map(|k| {
            if k <= start {
                open
            } else if k < touch {
                let s = (k - start) as f64 / (touch - start) as f64;
                open + (width - open) * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5))
            } else if k < 50 {
                width
            } else {
                // opening, as fast as the closing's peak
                (width + 0.04 * (k - 49) as f64).min(open)
            }
        })
        .collect();
    let mut cmd = vec![1.0; 60];
    cmd[start..48].iter_mut().for_each(|c| *c = 0.0);
    let config = ContactConfig::default();
    let hold = ropa::contact::gripper_hold(&time, &soft, &cmd, &config);
    let first = hold.iter().position(|h| *h).unwrap();
    assert_eq!(first, touch, "soft landing: {hold:?}");
    // impact at step 20, then the pads squeeze the object a little
    let mut hit = vec![open; 60];
    for (k, p) in hit.iter_mut().enumerate() {
        *p = match k {
            0..=17 => open,
            18 => 0.85,
            19 => 0.7,
            20 => width,
            21 => width - 6e-3,
            22 => width - 6.1e-3,
            23..=49 => width - 6.15e-3,
            50 => 0.7,
            51 => 0.85,
            _ => open,
        };
    }
    let hold = ropa::contact::gripper_hold(&time, &hit, &cmd, &config);
    let first = hold.iter().position(|h| *h).unwrap();
    assert_eq!(first, 20, "impact: {hold:?}");
}

/// The new fields are bounded and named.
#[test]
fn gripper_and_floor_fields_are_checked() {
    for (config, field) in [
        (
            ContactConfig {
                gripper_still_fraction: 1.5,
                ..ContactConfig::default()
            },
            "contact.gripper_still_fraction",
        ),
        (
            ContactConfig {
                sigma_floor_of_limit: f64::NAN,
                ..ContactConfig::default()
            },
            "contact.sigma_floor_of_limit",
        ),
    ] {
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains(field), "{err}");
    }
}

//! FK → IK → FK on 10,000 random reachable targets of the shipped UR5 (+ 2F-85) TCP and of the bare
//! arm's tool0: 100 % success from seeds within 0.3 rad of the answer, ≥ 99.9 % from random seeds;
//! errors < 1e-9 m and < 1e-9 rad (checked by an independent FK of the answer); every answer within
//! the joint limits. Fixed RNG seeds.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ropa::robot::{frame_pose, solve_ik, IkOptions, Pose, RobotData, RobotModel};

const N: usize = 10_000;

fn random_q(model: &RobotModel, rng: &mut ChaCha8Rng) -> Vec<f64> {
    model
        .limits()
        .iter()
        .map(|l| rng.random_range(l.lower.max(-7.0)..=l.upper.min(7.0)))
        .collect()
}

fn errors(a: &Pose, b: &Pose) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    // angle of the relative rotation from its quaternion (atan2: accurate near 0)
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&(a.rotation.inverse() * b.rotation));
    let dr = 2.0 * q.imag().norm().atan2(q.w.abs());
    (dp, dr)
}

fn run(file: &str, tip: &str, seed: u64) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets/robots/ur5")
        .join(file);
    let model = RobotModel::from_urdf_file(&path, None, tip).unwrap();
    let mut data = RobotData::new(&model);
    let frame = model.tip_frame();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let options = IkOptions::default();
    let (mut near_fail, mut random_fail) = (0, 0);
    let mut worst = (0.0_f64, 0.0_f64);
    let mut iterations = Vec::with_capacity(N);
    for _ in 0..N {
        let answer = random_q(&model, &mut rng);
        let target = frame_pose(&model, &mut data, &answer, frame).unwrap();
        let near: Vec<f64> = answer
            .iter()
            .zip(model.limits())
            .map(|(v, l)| (v + rng.random_range(-0.3..=0.3)).clamp(l.lower, l.upper))
            .collect();
        let random = random_q(&model, &mut rng);
        for (seed, fails) in [(&near, &mut near_fail), (&random, &mut random_fail)] {
            match solve_ik(&model, &mut data, frame, &target, Some(seed), &options) {
                Ok(sol) => {
                    model.check_limits("IK answer", &sol.q, 0.0).unwrap();
                    let reached = frame_pose(&model, &mut data, &sol.q, frame).unwrap();
                    let (dp, dr) = errors(&reached, &target);
                    assert!(dp < 1e-9 && dr < 1e-9, "errors {dp:e} m {dr:e} rad");
                    assert!((dp - sol.position_error_m).abs() < 1e-12);
                    worst = (worst.0.max(dp), worst.1.max(dr));
                    iterations.push(sol.iterations);
                }
                Err(e) => {
                    if *fails < 3 {
                        eprintln!("failure: {e} answer {answer:?} seed {seed:?}");
                    }
                    *fails += 1
                }
            }
        }
    }
    iterations.sort_unstable();
    eprintln!(
        "{file}/{tip}: near-seed failures {near_fail}/{N}, random-seed failures {random_fail}/{N}, \
         worst error {:.1e} m {:.1e} rad, median iterations {}",
        worst.0,
        worst.1,
        iterations[iterations.len() / 2]
    );
    assert_eq!(near_fail, 0, "seeds within 0.3 rad must always succeed");
    assert!(
        random_fail * 1000 <= N,
        "random seeds: {random_fail} failures in {N}"
    );
}

#[test]
fn ik_round_trip_ur5_with_gripper_tcp() {
    run("ur5.urdf", "tcp", 11);
}

#[test]
fn ik_round_trip_bare_ur5_tool0() {
    run("ur5_arm.urdf", "tool0", 12);
}

#[test]
fn seeded_ik_returns_the_nearby_solution() {
    // UR5 targets have up to 8 solutions (and more with ±2π joint ranges): a seed near the original
    // configuration must return that configuration, not another branch.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/ur5/ur5.urdf");
    let model = RobotModel::from_urdf_file(&path, None, "tcp").unwrap();
    let mut data = RobotData::new(&model);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut checked = 0;
    while checked < 2000 {
        let answer = random_q(&model, &mut rng);
        // near a singularity distinct solutions come arbitrarily close: "the nearby one" is only
        // defined away from them (smallest singular value of the chain Jacobian > 0.05)
        let jac =
            ropa::robot::frame_jacobian(&model, &mut data, &answer, model.tip_frame()).unwrap();
        let chain = jac.columns(0, 6).into_owned();
        if chain.singular_values().min() < 0.05 {
            continue;
        }
        checked += 1;
        let target = frame_pose(&model, &mut data, &answer, model.tip_frame()).unwrap();
        let seed: Vec<f64> = answer
            .iter()
            .map(|v| v + rng.random_range(-0.05..=0.05))
            .collect();
        let seed: Vec<f64> = seed
            .iter()
            .zip(model.limits())
            .map(|(v, l)| v.clamp(l.lower, l.upper))
            .collect();
        let sol = solve_ik(
            &model,
            &mut data,
            model.tip_frame(),
            &target,
            Some(&seed),
            &IkOptions::default(),
        )
        .unwrap();
        let far = model
            .chain_joints()
            .iter()
            .map(|&i| (sol.q[i] - answer[i]).abs())
            .fold(0.0, f64::max);
        assert!(
            far < 1e-6,
            "seeded IK moved {far} rad away from the original configuration {answer:?} -> {:?}",
            sol.q
        );
        assert_eq!(sol.q[6], seed[6], "the gripper joint keeps its seed value");
    }
}

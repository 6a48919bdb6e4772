//! Perturbations over thousands of random states of the shipped demo rig (two UR5 + 2F-85):
//! every emitted state satisfies every constraint and bound (checked by `perturb::verify`, which
//! recomputes FK independently of the sampler), contact states share one translation, the seed
//! reproduces the results exactly, and "shift" labels equal IK(Δρ · FK(a)).

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use nalgebra::Rotation3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ropa::cli::robot::load_rig;
use ropa::perturb::{
    perturb_state, state_rng, verify, ArmState, LabelMode, Outcome, PerturbConfig, PerturbScratch,
};
use ropa::robot::rig::{Rig, Side};
use ropa::robot::RobotData;

fn rig() -> Rig {
    load_rig(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")).unwrap()
}

/// A plausible recorded state: joints around a working pose over the table, TCP above it.
fn random_state(rig: &Rig, rng: &mut ChaCha8Rng, config: &PerturbConfig) -> (ArmState, ArmState) {
    let home = [
        0.0,
        -1.3,
        1.7,
        -1.95,
        -std::f64::consts::FRAC_PI_2,
        0.0,
        0.04,
    ];
    loop {
        let mut arms = Vec::new();
        for side in Side::BOTH {
            let arm = rig.arm(side);
            let q: Vec<f64> = home
                .iter()
                .enumerate()
                .map(|(j, h)| {
                    if j == 6 {
                        rng.random_range(0.0..0.085)
                    } else {
                        h + rng.random_range(-0.4..0.4)
                    }
                })
                .collect();
            let action: Vec<f64> = q
                .iter()
                .enumerate()
                .map(|(j, v)| {
                    if j == 6 {
                        *v
                    } else {
                        v + rng.random_range(-0.03..0.03)
                    }
                })
                .collect();
            let mut data = RobotData::new(&arm.model);
            let tcp = arm.world_from_tcp(&mut data, &q).unwrap();
            if tcp.translation.z < config.table_height_m + config.table_clearance_m + 0.02 {
                break;
            }
            arms.push(ArmState { q, action });
        }
        if arms.len() == 2 {
            let right = arms.pop().unwrap();
            let left = arms.pop().unwrap();
            return (left, right);
        }
    }
}

fn run_many(label_mode: LabelMode, n: usize, seed: u64) -> (Vec<String>, usize, usize) {
    let rig = rig();
    let config = PerturbConfig {
        label_mode,
        table_height_m: 0.0,
        ..PerturbConfig::default()
    };
    let mut scratch = PerturbScratch::new(&rig);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut replaced, mut kept) = (0, 0);
    let mut outcomes = Vec::new();
    for i in 0..n {
        let (left, right) = random_state(&rig, &mut rng, &config);
        let contact = i % 2 == 1;
        let mut state = state_rng(config.seed, 0, i as u64);
        let out = perturb_state(
            &rig,
            &mut scratch,
            &config,
            &left,
            &right,
            contact,
            &Rotation3::identity(),
            &mut state,
        )
        .unwrap();
        match &out {
            Outcome::Replaced(p) => {
                verify(&rig, &config, &left, &right, p)
                    .unwrap_or_else(|e| panic!("state {i}: {e}"));
                assert_eq!(p.contact, contact);
                replaced += 1;
            }
            Outcome::Kept { .. } => kept += 1,
        }
        outcomes.push(serde_json::to_string(&out).unwrap());
    }
    (outcomes, replaced, kept)
}

#[test]
fn every_emitted_perturbation_satisfies_its_constraints() {
    let (_, replaced, kept) = run_many(LabelMode::Recover, 3000, 1);
    eprintln!("replaced {replaced}, kept {kept}");
    assert!(
        replaced as f64 >= 0.99 * 3000.0,
        "only {replaced} of 3000 states perturbed ({kept} kept)"
    );
}

#[test]
fn shift_labels_follow_the_perturbation() {
    let (_, replaced, _) = run_many(LabelMode::Shift, 400, 2);
    assert!(replaced >= 390, "{replaced}");
}

#[test]
fn same_seed_same_perturbations() {
    let (a, _, _) = run_many(LabelMode::Recover, 200, 3);
    let (b, _, _) = run_many(LabelMode::Recover, 200, 3);
    assert_eq!(a, b);
}

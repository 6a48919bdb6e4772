//! Plausible recorded states of the demo rig for perturbation tests and benches: joints around a
//! working pose over the table, TCP above it, action a small step away, gripper anywhere in its stroke.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use ropa::perturb::{ArmState, PerturbConfig};
use ropa::robot::rig::{Rig, Side};
use ropa::robot::RobotData;

/// One state (left, right), redrawn until both TCPs are above the table plus clearance.
pub fn random_state(
    rig: &Rig,
    rng: &mut ChaCha8Rng,
    config: &PerturbConfig,
) -> (ArmState, ArmState) {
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

//! ropa's FK, Jacobians and RNEA against Pinocchio (an independent implementation), on the shipped
//! UR5 models and a test URDF with fixed, prismatic, continuous, unaligned and mimic joints.
//! Fixtures: `tests/fixtures/pinocchio/*.json`, written by `tests/python/make_pinocchio_fixtures.py`
//! (a pytest checks that the script still reproduces them). Tolerance: 1e-9 (relative for torques).

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use ropa::robot::{
    forward_kinematics, frame_jacobian, rnea, RobotData, RobotModel, DEFAULT_GRAVITY,
};
use serde_json::Value;

const TOL: f64 = 1e-9;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn check_fixture(name: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join(format!("tests/fixtures/pinocchio/{name}.json")))
        .unwrap();
    let fixture: Value = serde_json::from_str(&text).unwrap();
    let urdf = root.join(fixture["urdf"].as_str().unwrap());
    let model = RobotModel::from_urdf_file(&urdf, None, fixture["tip"].as_str().unwrap()).unwrap();
    let names: Vec<String> = fixture["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        model.joint_names(),
        names.as_slice(),
        "joint order of {name}"
    );
    let mut data = RobotData::new(&model);
    let states = fixture["states"].as_array().unwrap();
    assert!(states.len() >= 100);
    let (mut worst_pose, mut worst_jac, mut worst_tau) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (s, state) in states.iter().enumerate() {
        let q = floats(&state["q"]);
        let v = floats(&state["v"]);
        let a = floats(&state["a"]);
        forward_kinematics(&model, &mut data, &q).unwrap();
        let frames = state["frames"].as_object().unwrap();
        assert_eq!(frames.len(), model.nframes(), "frame count of {name}");
        for (frame, expected) in frames {
            let index = model.frame_index(frame).unwrap();
            let m = data.base_from_frame(index).unwrap().to_homogeneous();
            let expected = floats(expected);
            for r in 0..3 {
                for c in 0..4 {
                    let err = (m[(r, c)] - expected[4 * r + c]).abs();
                    worst_pose = worst_pose.max(err);
                    assert!(
                        err < TOL,
                        "{name} state {s} frame {frame} ({r},{c}): {} vs {}",
                        m[(r, c)],
                        expected[4 * r + c]
                    );
                }
            }
        }
        for (frame, expected) in state["jacobians"].as_object().unwrap() {
            let index = model.frame_index(frame).unwrap();
            let j = frame_jacobian(&model, &mut data, &q, index).unwrap();
            let expected = floats(expected);
            for r in 0..6 {
                for c in 0..model.nq() {
                    let err = (j[(r, c)] - expected[r * model.nq() + c]).abs();
                    worst_jac = worst_jac.max(err);
                    assert!(
                        err < TOL,
                        "{name} state {s} Jacobian of {frame} ({r},{c}): {} vs {}",
                        j[(r, c)],
                        expected[r * model.nq() + c]
                    );
                }
            }
        }
        let mut tau = vec![0.0; model.nq()];
        rnea(&model, &mut data, &q, &v, &a, DEFAULT_GRAVITY, &mut tau).unwrap();
        for (k, (got, want)) in tau.iter().zip(floats(&state["tau"])).enumerate() {
            let err = (got - want).abs() / want.abs().max(1.0);
            worst_tau = worst_tau.max(err);
            assert!(
                err < TOL,
                "{name} state {s} tau[{k}] ({}): {got} vs {want}",
                names[k]
            );
        }
    }
    eprintln!("{name}: {} states, worst pose {worst_pose:.1e}, Jacobian {worst_jac:.1e}, torque (rel) {worst_tau:.1e}", states.len());
}

#[test]
fn ur5_arm_matches_pinocchio() {
    check_fixture("ur5_arm");
}

#[test]
fn ur5_with_gripper_matches_pinocchio() {
    check_fixture("ur5");
}

#[test]
fn mixed_chain_matches_pinocchio() {
    check_fixture("mixed_chain");
}

//! Bad input gives an error that names the file, link or joint, never a panic; the CLI maps it to
//! the documented exit codes (2 for bad usage/config, 1 for a failed job) and prints it on stderr.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

use ropa::robot::{
    frame_pose, rnea, solve_ik, IkOptions, RobotData, RobotError, RobotModel, DEFAULT_GRAVITY,
};

fn asset(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn ur5() -> RobotModel {
    RobotModel::from_urdf_file(&asset("assets/robots/ur5/ur5.urdf"), None, "tcp").unwrap()
}

#[test]
fn missing_and_malformed_urdf_name_the_file() {
    let err =
        RobotModel::from_urdf_file(Path::new("/nonexistent/robot.urdf"), None, "tcp").unwrap_err();
    assert!(matches!(err, RobotError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/robot.urdf"), "{err}");

    let err = RobotModel::from_urdf_str(
        "<robot name='x'><link name='a'>",
        Path::new("bad.urdf"),
        None,
        "a",
    )
    .unwrap_err();
    assert!(matches!(err, RobotError::Parse { .. }), "{err:?}");
    assert!(err.to_string().contains("bad.urdf"), "{err}");

    let dangling = r#"<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/>
        <child link="missing"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
    let err = RobotModel::from_urdf_str(dangling, Path::new("d.urdf"), None, "a").unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("d.urdf") && text.contains("\"j\"") && text.contains("missing"),
        "{text}"
    );

    let zero_axis = r#"<robot name="x"><link name="a"/><link name="b"/><joint name="j0" type="revolute"><parent link="a"/>
        <child link="b"/><axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
    let err = RobotModel::from_urdf_str(zero_axis, Path::new("z.urdf"), None, "b").unwrap_err();
    assert!(
        err.to_string().contains("\"j0\"") && err.to_string().contains("axis"),
        "{err}"
    );

    let floating = r#"<robot name="x"><link name="a"/><link name="b"/><joint name="free" type="floating"><parent link="a"/>
        <child link="b"/></joint></robot>"#;
    let err = RobotModel::from_urdf_str(floating, Path::new("f.urdf"), None, "b").unwrap_err();
    assert!(
        err.to_string().contains("\"free\"") && err.to_string().contains("not supported"),
        "{err}"
    );
}

#[test]
fn unknown_tip_and_base_name_the_link() {
    let path = asset("assets/robots/ur5/ur5.urdf");
    let err = RobotModel::from_urdf_file(&path, None, "no_such_link").unwrap_err();
    assert!(matches!(err, RobotError::UnknownFrame { ref name, .. } if name == "no_such_link"));
    assert!(
        err.to_string().contains("ur5.urdf") && err.to_string().contains("tool0"),
        "lists known frames: {err}"
    );
    let err = RobotModel::from_urdf_file(&path, Some("nope_base"), "tcp").unwrap_err();
    assert!(err.to_string().contains("nope_base"), "{err}");
    // a tip outside the subtree below the base
    let err = RobotModel::from_urdf_file(&path, Some("wrist_3_link"), "shoulder_link").unwrap_err();
    assert!(err.to_string().contains("shoulder_link"), "{err}");
}

#[test]
fn wrong_length_nan_and_out_of_limit_inputs_name_the_joint() {
    let model = ur5();
    let mut data = RobotData::new(&model);
    let tip = model.tip_frame();
    let err = frame_pose(&model, &mut data, &[0.0; 5], tip).unwrap_err();
    assert!(
        matches!(
            err,
            RobotError::WrongLength {
                got: 5,
                expected: 7,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("shoulder_pan_joint"), "{err}");

    let mut q = model.neutral();
    q[2] = f64::NAN;
    let err = frame_pose(&model, &mut data, &q, tip).unwrap_err();
    assert!(err.to_string().contains("elbow_joint"), "{err}");

    let mut tau = vec![0.0; 7];
    let mut v = vec![0.0; 7];
    v[4] = f64::INFINITY;
    let err = rnea(
        &model,
        &mut data,
        &model.neutral(),
        &v,
        &[0.0; 7],
        DEFAULT_GRAVITY,
        &mut tau,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("wrist_2_joint") && err.to_string().starts_with('v'),
        "{err}"
    );

    let target = frame_pose(&model, &mut data, &model.neutral(), tip).unwrap();
    let mut seed = model.neutral();
    seed[2] = 4.0; // elbow limit is ±π
    let err = solve_ik(
        &model,
        &mut data,
        tip,
        &target,
        Some(&seed),
        &IkOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, RobotError::OutOfLimits { ref joint, .. } if joint == "elbow_joint"),
        "{err:?}"
    );
}

#[test]
fn unreachable_target_is_a_clear_error() {
    let model = ur5();
    let mut data = RobotData::new(&model);
    let mut target = frame_pose(&model, &mut data, &model.neutral(), model.tip_frame()).unwrap();
    target.translation.vector = nalgebra::Vector3::new(2.0, 0.0, 0.5); // 2 m away: the UR5 reaches ~1 m
    let options = IkOptions {
        max_attempts: 5,
        ..IkOptions::default()
    };
    let err = solve_ik(
        &model,
        &mut data,
        model.tip_frame(),
        &target,
        None,
        &options,
    )
    .unwrap_err();
    assert!(matches!(err, RobotError::Unreachable { .. }), "{err:?}");
    assert!(
        err.to_string().contains("\"tcp\"") && err.to_string().contains("unreachable"),
        "{err}"
    );
}

#[test]
fn new_models_name_the_joint_outside_its_limits() {
    // Panda joint 4 only bends one way (−3.0718 .. −0.0698 rad): q = 0 is outside
    let panda =
        RobotModel::from_urdf_file(&asset("assets/robots/panda/panda.urdf"), None, "tcp").unwrap();
    let mut data = RobotData::new(&panda);
    let target = frame_pose(&panda, &mut data, &panda.neutral(), panda.tip_frame()).unwrap();
    let mut seed = panda.neutral();
    seed[3] = 0.0;
    let err = solve_ik(
        &panda,
        &mut data,
        panda.tip_frame(),
        &target,
        Some(&seed),
        &IkOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, RobotError::OutOfLimits { ref joint, upper, .. } if joint == "panda_joint4" && upper == -0.0698),
        "{err:?}"
    );
    // ViperX 300 fingers: 0.021 .. 0.057 m per finger
    let vx = RobotModel::from_urdf_file(&asset("assets/robots/viperx300/vx300s.urdf"), None, "tcp")
        .unwrap();
    let mut data = RobotData::new(&vx);
    let target = frame_pose(&vx, &mut data, &vx.neutral(), vx.tip_frame()).unwrap();
    let mut seed = vx.neutral();
    seed[6] = 0.08;
    let err = solve_ik(
        &vx,
        &mut data,
        vx.tip_frame(),
        &target,
        Some(&seed),
        &IkOptions::default(),
    )
    .unwrap_err();
    assert!(
        matches!(err, RobotError::OutOfLimits { ref joint, .. } if joint == "left_finger"),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("left_finger") && err.to_string().contains("0.057"),
        "{err}"
    );
}

fn ropa() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ropa"))
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = ropa()
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_fk_ik_rnea_contract() {
    let urdf = "assets/robots/ur5/ur5_arm.urdf";
    let (code, out, err) = run(&[
        "robot",
        "fk",
        "--urdf",
        urdf,
        "--tip",
        "tool0",
        "--q=0.3,-1.2,1.5,-0.8,1.1,0.4",
    ]);
    assert_eq!(code, 0, "{err}");
    let fk: serde_json::Value = serde_json::from_str(&out).unwrap();
    let p: Vec<f64> = fk["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (got, want) in p.iter().zip([0.566673, 0.328622, 0.321459]) {
        assert!((got - want).abs() < 1e-6, "NOTES check value: {p:?}");
    }
    assert_eq!(fk["quaternion_xyzw"].as_array().unwrap().len(), 4);
    assert_eq!(fk["matrix"].as_array().unwrap().len(), 4);
    // the same with a space-separated negative list
    let (code2, out2, _) = run(&[
        "robot",
        "fk",
        "--urdf",
        urdf,
        "--tip",
        "tool0",
        "--q",
        "0.3,-1.2,1.5,-0.8,1.1,0.4",
    ]);
    assert_eq!((code2, &out2), (0, &out));

    let q = fk["quaternion_xyzw"].as_array().unwrap();
    let target = format!(
        "{},{},{},{},{},{},{}",
        p[0],
        p[1],
        p[2],
        q[0].as_f64().unwrap(),
        q[1].as_f64().unwrap(),
        q[2].as_f64().unwrap(),
        q[3].as_f64().unwrap()
    );
    let (code, out, err) = run(&[
        "robot",
        "ik",
        "--urdf",
        urdf,
        "--tip",
        "tool0",
        "--target",
        &target,
        "--seed",
        "0.4,-1.1,1.4,-0.9,1.0,0.5",
    ]);
    assert_eq!(code, 0, "{err}");
    let ik: serde_json::Value = serde_json::from_str(&out).unwrap();
    let sol: Vec<f64> = ik["q"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (got, want) in sol.iter().zip([0.3, -1.2, 1.5, -0.8, 1.1, 0.4]) {
        assert!((got - want).abs() < 1e-6, "{sol:?}");
    }
    assert!(ik["position_error_m"].as_f64().unwrap() < 1e-9);
    assert!(ik["rotation_error_rad"].as_f64().unwrap() < 1e-9);
    assert!(ik["iterations"].as_u64().unwrap() >= 1);

    let (code, out, err) = run(&[
        "robot",
        "rnea",
        "--urdf",
        urdf,
        "--q",
        "0,0,0,0,0,0",
        "--v",
        "0,0,0,0,0,0",
        "--a",
        "0,0,0,0,0,0",
    ]);
    assert_eq!(code, 0, "{err}");
    let tau: serde_json::Value = serde_json::from_str(&out).unwrap();
    let tau: Vec<f64> = tau["tau"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (got, want) in tau.iter().zip([0.0, -53.8002, -15.6416, 0.0, 0.0, 0.0]) {
        assert!((got - want).abs() < 1e-3, "NOTES gravity torque: {tau:?}");
    }
}

#[test]
fn cli_errors_exit_codes() {
    let urdf = "assets/robots/ur5/ur5_arm.urdf";
    // bad usage: malformed list, wrong joint count, unknown tip, missing file -> exit 2, message on stderr
    for (args, needle) in [
        (
            vec![
                "robot", "fk", "--urdf", urdf, "--tip", "tool0", "--q", "0,x,0",
            ],
            "\"x\" is not a number",
        ),
        (
            vec![
                "robot", "fk", "--urdf", urdf, "--tip", "tool0", "--q", "0,0",
            ],
            "has 2 values",
        ),
        (
            vec![
                "robot",
                "fk",
                "--urdf",
                urdf,
                "--tip",
                "nowhere",
                "--q",
                "0,0,0,0,0,0",
            ],
            "nowhere",
        ),
        (
            vec![
                "robot",
                "fk",
                "--urdf",
                "missing.urdf",
                "--tip",
                "tool0",
                "--q",
                "0,0,0,0,0,0",
            ],
            "missing.urdf",
        ),
        (
            vec![
                "robot",
                "fk",
                "--urdf",
                urdf,
                "--tip",
                "tool0",
                "--q",
                "0,0,nan,0,0,0",
            ],
            "not finite",
        ),
        (
            vec![
                "robot",
                "ik",
                "--urdf",
                urdf,
                "--tip",
                "tool0",
                "--target",
                "0.5,0,0.5,0,0,0,1",
                "--seed",
                "0,0,9,0,0,0",
            ],
            "elbow_joint",
        ),
        (vec!["robot", "fk", "--bogus"], "--bogus"),
    ] {
        let (code, out, err) = run(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?}: nothing on stdout");
        assert!(
            err.contains(needle),
            "{args:?}: stderr {err:?} should contain {needle:?}"
        );
    }
    // a failed job: unreachable target -> exit 1
    let (code, _, err) = run(&[
        "robot",
        "ik",
        "--urdf",
        urdf,
        "--tip",
        "tool0",
        "--target",
        "3,0,0,0,0,0,1",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("unreachable"), "{err}");
}

#[test]
fn cli_robot_check_on_demo_config() {
    let (code, out, err) = run(&["robot", "check", "--config", "configs/demo.toml"]);
    assert_eq!(code, 0, "{err}");
    let report: serde_json::Value = serde_json::from_str(&out).unwrap();
    for side in ["left", "right"] {
        assert!(
            report[side]["ik_round_trip"]["position_error_m"]
                .as_f64()
                .unwrap()
                < 1e-9
        );
        assert_eq!(report[side]["joints"].as_array().unwrap().len(), 7);
    }
    assert!(report["tcp_distance_at_neutral_m"].as_f64().unwrap() > 0.1);
}

#[test]
fn rig_config_errors_name_the_field() {
    let dir = std::env::temp_dir().join(format!("ropa-rig-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let urdf = asset("assets/robots/ur5/ur5.urdf");
    let arm = |extra: &str| {
        format!("urdf = {urdf:?}\ntcp = \"tcp\"\nworld_from_base = {{ xyz = [0.0, 0.4, 0.0], rpy = [0.0, 0.0, 0.0] }}\n{extra}")
    };
    let cases = [
        (
            format!(
                "[rig.left]\n{}\n[rig.right]\n{}",
                arm("joint_names = [\"a\"]"),
                arm("")
            ),
            "rig.left.joint_names",
        ),
        (
            format!(
                "[rig.left]\n{}\n[rig.right]\n{}",
                arm(""),
                arm("gripper_joint = \"nope\"")
            ),
            "rig.right.gripper_joint",
        ),
        (
            format!(
                "[rig.left]\n{}\n[rig.right]\n{}",
                arm("colour = 3"),
                arm("")
            ),
            "colour",
        ),
        (format!("[rig.left]\n{}", arm("")), "right"),
        (
            "[dataset]\npath = \"d\"\n".to_string(),
            "missing field `rig`",
        ),
        ("[other]\nx = 1\n".to_string(), "unknown field `other`"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let path = dir.join(format!("case{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let (code, _, err) = run(&["robot", "check", "--config", path.to_str().unwrap()]);
        assert_eq!(code, 2, "case {i}: {err}");
        assert!(
            err.contains(needle) && err.contains(&format!("case{i}.toml")),
            "case {i}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

//! The task config: the demo config loads and maps episode joints onto model joints; bad fields are
//! errors naming the file and the field.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;

use ropa::task::Task;

#[test]
fn demo_config_loads() {
    let task =
        Task::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")).unwrap();
    assert_eq!(task.joints.arms[0].arm_to_q, (0..6).collect::<Vec<_>>());
    assert_eq!(task.joints.arms[0].gripper.as_ref().map(|g| g.0), Some(6));
    assert_eq!(task.file.perturb.every_k, 8);
}

#[test]
fn bad_fields_are_named() {
    let dir = std::env::temp_dir().join(format!("ropa-task-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml"))
            .unwrap()
            .replace(
                "../assets",
                &format!("{}/assets", env!("CARGO_MANIFEST_DIR")),
            );
    // the cases below append their own [perturb] / [contact] tables: drop the demo's [perturb]
    let base = match base.find("\n[perturb]") {
        Some(i) => base[..i + 1].to_string(),
        None => base,
    };
    for (extra, needle) in [
        (
            "\n[perturb]\ntranslation_max_m = 5.0\n",
            "perturb.translation_max_m",
        ),
        ("\n[contact]\nar_order = 0\n", "contact.ar_order"),
        ("\n[perturb]\nbogus = 1\n", "bogus"),
    ] {
        let path = dir.join("task.toml");
        std::fs::write(&path, format!("{base}{extra}")).unwrap();
        let err = format!("{:#}", Task::load(&path).unwrap_err());
        assert!(err.contains(needle) && err.contains("task.toml"), "{err}");
    }
    let path = dir.join("task2.toml");
    std::fs::write(
        &path,
        base.replace("\"right_elbow_joint\"", "\"right_nope\""),
    )
    .unwrap();
    let err = format!("{:#}", Task::load(&path).unwrap_err());
    assert!(
        err.contains("right_nope") && err.contains("episode.right_joints"),
        "{err}"
    );
    // a gripper joint named among the arm joints names the gripper field
    let path = dir.join("task3.toml");
    std::fs::write(
        &path,
        base.replace(
            "right_gripper_joint = \"right_robotiq_opening_joint\"",
            "right_gripper_joint = \"right_elbow_joint\"",
        ),
    )
    .unwrap();
    let err = format!("{:#}", Task::load(&path).unwrap_err());
    assert!(err.contains("episode.right_gripper_joint"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn every_bundled_task_config_loads() {
    // the demo, the four-camera tiled example, its training data, the real-rig example, PerAct2
    for name in [
        "demo",
        "demo-4cam",
        "train-data-4cam",
        "real-rig",
        "peract2",
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("configs/{name}.toml"));
        let task = Task::load(&path).unwrap_or_else(|e| panic!("{}: {e:#}", path.display()));
        assert_eq!(task.file.perturb.every_k, 8, "{name}");
        if name.contains("4cam") || name == "peract2" {
            assert!(task.file.skeleton.tiled, "{name}");
            assert_eq!(task.file.episode.cameras.len(), 4, "{name}");
        }
    }
}

/// The bundled configs for other people's datasets load (rig, joint names, camera calibration), and
/// the ALOHA simulation's `top` camera is where the simulation assets put it: straight above the
/// table's centre (0, 0.6, 0), which it sees at the image centre, world +x to the right and +y up
/// (known answer from gym-aloha's scene.xml: pos 0 0.6 0.8, fovy 78, MuJoCo's identity frame).
#[test]
fn bundled_dataset_configs_load_and_the_aloha_camera_looks_down_at_the_table() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for name in [
        "peract2.toml",
        "act-sim.toml",
        "aloha-sim.toml",
        "aloha-real.toml",
    ] {
        Task::load(&root.join("configs").join(name)).unwrap_or_else(|e| panic!("{name}: {e:#}"));
    }
    for name in ["act-sim.toml", "aloha-sim.toml"] {
        let task = Task::load(&root.join("configs").join(name)).unwrap();
        let cal = &task.file.dataset.as_ref().unwrap().cameras["top"];
        let cam = cal.camera("top", 640, 480).unwrap();
        let (u, v, z) = cam.project(&nalgebra::Point3::new(0.0, 0.6, 0.0)).unwrap();
        assert!((u - 319.5).abs() < 1e-9 && (v - 239.5).abs() < 1e-9 && (z - 0.8).abs() < 1e-12);
        let (u_x, v_x, _) = cam.project(&nalgebra::Point3::new(0.1, 0.6, 0.0)).unwrap();
        let (u_y, v_y, _) = cam.project(&nalgebra::Point3::new(0.0, 0.7, 0.0)).unwrap();
        assert!(
            u_x > u + 1.0 && (v_x - v).abs() < 1e-9,
            "+x is to the right"
        );
        assert!(v_y < v - 1.0 && (u_y - u).abs() < 1e-9, "+y is up");
        // fovy 78° over 480 rows: f = 240 / tan(39°)
        assert!((cam.fy - 296.3753).abs() < 1e-3, "{}", cam.fy);
    }
}

/// `configs/aloha-real.toml`'s wrist cameras, placed by the rig's forward kinematics at q = 0, are where
/// MuJoCo Menagerie's ALOHA 2 model puts `wrist_cam_left` / `wrist_cam_right` by its own body chain
/// (base → gripper_link translations, gripper_base euler (0, 1.57, −1.57), the camera's euler
/// (2.70526, 0, 0)): a known answer the config's TCP-relative numbers were not taken from directly.
#[test]
fn aloha_real_wrist_cameras_follow_the_arms_as_the_simulation_model_places_them() {
    use ropa::robot::rig::Side;
    use ropa::robot::RobotData;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let task = Task::load(&root.join("configs/aloha-real.toml")).unwrap();
    let cams = &task.file.dataset.as_ref().unwrap().cameras;
    assert_eq!(cams.len(), 4);
    for (name, side, position, view) in [
        (
            "cam_left_wrist",
            Side::Left,
            [-0.014367, -0.019066, 0.529517],
            [0.90664, 0.00034, -0.42190],
        ),
        (
            "cam_right_wrist",
            Side::Right,
            [0.014367, -0.018934, 0.529517],
            [-0.90664, -0.00034, -0.42190],
        ),
    ] {
        let cam = cams[name].camera(name, 640, 480).unwrap();
        let mount = cam.mount.as_ref().expect("a mounted camera");
        assert_eq!(mount.arm, side.name());
        let arm = task.rig.arm(side);
        let q = vec![0.0; arm.model.nq()];
        let tcp = arm
            .world_from_tcp(&mut RobotData::new(&arm.model), &q)
            .unwrap();
        let tcp = ropa::pose::to_isometry(&tcp);
        let placed = cam.placed(&tcp).world_from_camera;
        let p = placed.translation.vector;
        let z = placed.rotation * nalgebra::Vector3::z();
        for k in 0..3 {
            assert!(
                (p[k] - position[k]).abs() < 1e-5,
                "{name} position {k}: {} vs {}",
                p[k],
                position[k]
            );
            assert!(
                (z[k] - view[k]).abs() < 1e-4,
                "{name} optical axis {k}: {} vs {}",
                z[k],
                view[k]
            );
        }
    }
    // the fixed cameras look at the table: its centre is in view of both
    for name in ["cam_high", "cam_low"] {
        let cam = cams[name].camera(name, 640, 480).unwrap();
        assert!(cam.mount.is_none());
        let (u, v, _) = cam.project(&nalgebra::Point3::new(0.0, 0.0, 0.05)).unwrap();
        assert!(
            (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v),
            "{name}: ({u}, {v})"
        );
    }
}

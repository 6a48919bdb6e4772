//! A camera mounted on an arm (a wrist camera) through the whole pipeline: the twin episode
//! (`ropa demo-data`) with a `wrist` camera on the left arm's TCP added (its frames the front
//! camera's: what it shows does not matter here, where it looks does), written as an episode whose
//! `/tf_static` hangs the camera's optical frame from `left_tcp`. Checked:
//! - reading the episode gives the camera its mount, the pose in the TCP frame as written;
//! - `ropa augment` synthesises the wrist view at the replaced states like any other (its frames
//!   change there and only there) and the augmented episode keeps the mount;
//! - `ropa render-skeleton` renders it from where the arm's TCP puts it at each step: exactly as a
//!   fixed camera placed there by the rig's forward kinematics;
//! - `[output] format = "lerobot"` / `"aloha-hdf5"` for this MCAP input writes the MCAP outputs
//!   converted (`DIR/lerobot`, `DIR/aloha`: the episode, then its copy).
//! - that HDF5 file as an ALOHA HDF5 input, its wrist camera calibrated in the config (`mount =
//!   "left"`, as `ropa convert` prints it): augmented with the mount, the wrist view synthesised at
//!   the replaced states only and written back into the HDF5 copy's rows; and likewise as a LeRobot
//!   input (the LeRobot dataset written above).

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod datasets;

use std::path::Path;

use datasets::run;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use ropa::camera::Mount;
use ropa::episode::{read_episode, write_episode, WriteOptions};
use ropa::pipeline::augment::EpisodeProvenance;
use ropa::task::Task;

#[test]
fn a_wrist_camera_is_read_augmented_and_rendered_from_its_arm() {
    if std::env::var_os("ROPA_VENV").is_none()
        && std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1")
    {
        return;
    }
    let dir = std::env::temp_dir().join(format!("ropa-wrist-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    run(datasets::ropa()
        .args(["demo-data", "--out"])
        .arg(dir.join("twin"))
        .args([
            "--episodes",
            "1",
            "--steps",
            "60",
            "--size",
            "64",
            "--seed",
            "4",
        ]));
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models");
    let task_text = std::fs::read_to_string(dir.join("twin/task.toml")).unwrap()
        + "\n[[episode.cameras]]\nname = \"wrist\"\nimage = \"/wrist/rgb\"\ndepth = \"/wrist/depth\"\ncamera_info = \"/wrist/camera_info\"\noptical_frame = \"wrist_optical\"\n"
        + &format!(
            "\n[augment]\nsynth_batch = 3\nframes_in_flight = 20\n\n[synth]\nrgb_model = \"{m}/demo-rgb\"\ndepth_model = \"{m}/demo-depth\"\nsteps = 3\ndepth_steps = 3\n",
            m = models.display()
        );
    let twin = Task::load(&dir.join("twin/task.toml")).unwrap();
    let mut episode =
        read_episode(&dir.join("twin/episode_0000.mcap"), &twin.file.episode).unwrap();
    // 25 cm behind the left TCP, turned a little about its x axis
    let tcp_from_camera = Isometry3::from_parts(
        Translation3::new(0.01, -0.02, -0.25),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.2),
    );
    let mut wrist = episode.meta.cameras[0].clone();
    wrist.name = "wrist".into();
    wrist.frame_id = "wrist_optical".into();
    wrist.world_from_camera = Isometry3::identity();
    wrist.mount = Some(Mount {
        arm: "left".into(),
        tcp_from_camera,
    });
    episode.meta.cameras.push(wrist);
    for s in &mut episode.steps {
        let front = s.cameras[0].clone();
        s.cameras.push(front);
    }
    let input = dir.join("in");
    std::fs::create_dir_all(&input).unwrap();
    std::fs::write(
        input.join("task.toml"),
        task_text.replace(
            "urdf = \"ur5_meshes.urdf\"",
            &format!(
                "urdf = {:?}",
                dir.join("twin/ur5_meshes.urdf").display().to_string()
            ),
        ),
    )
    .unwrap();
    let task = Task::load(&input.join("task.toml")).unwrap();
    let file = input.join("episode_0000.mcap");
    let sink = std::fs::File::create(&file).unwrap();
    write_episode(
        sink,
        &file,
        &task.file.episode,
        &episode,
        &WriteOptions::default(),
    )
    .unwrap();

    // read back: the mount, as written
    let back = read_episode(&file, &task.file.episode).unwrap();
    let cam = back
        .meta
        .cameras
        .iter()
        .find(|c| c.name == "wrist")
        .unwrap();
    let m = cam.mount.as_ref().expect("the wrist camera is mounted");
    assert_eq!(m.arm, "left");
    assert!(
        (m.tcp_from_camera.translation.vector - tcp_from_camera.translation.vector).norm() < 1e-12
    );
    assert!(
        m.tcp_from_camera
            .rotation
            .angle_to(&tcp_from_camera.rotation)
            < 1e-9
    );
    assert!(back.meta.cameras[0].mount.is_none());

    // augmented: the wrist view is synthesised at the replaced states only
    let out = dir.join("out");
    run(datasets::ropa()
        .args(["augment", "--no-progress", "--config"])
        .arg(input.join("task.toml"))
        .arg("--out")
        .arg(&out));
    let prov = EpisodeProvenance::read(&out.join("provenance/episode_0000.json")).unwrap();
    let replaced: Vec<usize> = prov.replaced().map(|r| r.step).collect();
    assert!(!replaced.is_empty());
    let aug = read_episode(&out.join("augmented/episode_0000.mcap"), &task.file.episode).unwrap();
    let w = aug
        .meta
        .cameras
        .iter()
        .position(|c| c.name == "wrist")
        .unwrap();
    assert!(
        aug.meta.cameras[w].mount.is_some(),
        "the augmented episode keeps the mount"
    );
    for (t, (a, o)) in aug.steps.iter().zip(&back.steps).enumerate() {
        assert_eq!(
            a.cameras[w].rgb != o.cameras[w].rgb,
            replaced.contains(&t),
            "step {t}: the wrist frame changes at the replaced states only"
        );
    }

    // rendered from the TCP: at step 30 the wrist view is exactly the view of a fixed camera put where
    // the left arm's forward kinematics puts the mount at that step (written as a second episode)
    let render = |episode: &Path, step: usize| {
        let png = dir.join(format!("skeleton-{step}.png"));
        run(datasets::ropa()
            .args(["render-skeleton", "--config"])
            .arg(input.join("task.toml"))
            .arg("--episode")
            .arg(episode)
            .args(["--step", &step.to_string(), "--camera", "wrist", "--out"])
            .arg(&png));
        image::open(&png).unwrap().to_rgb8()
    };
    let step = 30;
    let qs = task.joints.state_qs(&back.steps[step]).unwrap();
    let arm = task.rig.arm(ropa::robot::rig::Side::Left);
    let tcp = arm
        .world_from_tcp(&mut ropa::robot::RobotData::new(&arm.model), &qs[0])
        .unwrap();
    let mut fixed = episode.clone();
    let w = fixed.meta.cameras.len() - 1;
    fixed.meta.cameras[w].mount = None;
    fixed.meta.cameras[w].world_from_camera = ropa::pose::to_isometry(&tcp) * tcp_from_camera;
    let fixed_file = dir.join("fixed.mcap");
    let sink = std::fs::File::create(&fixed_file).unwrap();
    write_episode(
        sink,
        &fixed_file,
        &task.file.episode,
        &fixed,
        &WriteOptions::default(),
    )
    .unwrap();
    let (mounted, placed) = (render(&file, step), render(&fixed_file, step));
    assert!(
        mounted.pixels().any(|p| p.0 != [0, 0, 0]),
        "the wrist view shows the arm"
    );
    assert!(
        mounted == placed,
        "step {step}: the mounted camera renders from where FK puts it"
    );
    assert!(render(&file, 0) != mounted, "and it moves with the arm");

    // [output] format other than the input's: the MCAP outputs converted, the episode then its copy
    for (format, expect) in [
        (
            "lerobot",
            vec![
                "lerobot/meta/info.json",
                "lerobot/meta/ropa_provenance.json",
            ],
        ),
        (
            "aloha-hdf5",
            vec![
                "aloha/episode_0.hdf5",
                "aloha/episode_1.hdf5",
                "aloha/ropa_provenance.json",
            ],
        ),
    ] {
        let cfg = input.join(format!("task-{format}.toml"));
        std::fs::write(
            &cfg,
            std::fs::read_to_string(input.join("task.toml")).unwrap()
                + &format!("\n[output]\nformat = \"{format}\"\n"),
        )
        .unwrap();
        let o = dir.join(format!("out-{format}"));
        run(datasets::ropa()
            .args(["augment", "--no-progress", "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&o));
        for f in expect {
            assert!(o.join(f).is_file(), "{format}: {f}");
        }
        if format == "lerobot" {
            let info: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(o.join("lerobot/meta/info.json")).unwrap(),
            )
            .unwrap();
            assert_eq!(info["total_episodes"], 2);
            assert_eq!(info["total_frames"], 120);
            assert!(info["features"].get("observation.images.wrist").is_some());
        }
    }

    // an ALOHA HDF5 input with the wrist camera (the file the conversion above wrote, ropa's writer's
    // raw frames), its calibration from the config (`mount = "left"`, the pose in the TCP frame, as
    // `ropa convert` prints it): the converted episode has the mount, the wrist view is synthesised
    // at the replaced states only, and the HDF5 copy holds the augmented frames, row for row
    std::fs::create_dir_all(dir.join("h5")).unwrap();
    std::fs::copy(
        dir.join("out-aloha-hdf5/aloha/episode_0.hdf5"),
        dir.join("h5/episode_0.hdf5"),
    )
    .unwrap();
    let calibration = ropa::pipeline::to_aloha::calibration_toml(&back.meta.cameras);
    assert!(calibration.contains("mount = \"left\""), "{calibration}");
    // augments the dataset at `path` in `format` with that calibration into `out`: the converted
    // episode `name` has the mount and the wrist view changes at the replaced states only; gives the
    // config, the augmented episode and the wrist camera's index
    let augment_as = |format: &str, fields: &str, path: &Path, out: &str, name: &str| {
        let config = dir.join(format!("{out}.toml"));
        std::fs::write(
            &config,
            std::fs::read_to_string(input.join("task.toml"))
                .unwrap()
                .replace(
                    "path = \".\"",
                    &format!(
                        "path = {:?}\nformat = \"{format}\"{fields}",
                        path.display().to_string()
                    ),
                )
                + "\n"
                + &calibration,
        )
        .unwrap();
        let o = dir.join(out);
        run(datasets::ropa()
            .args(["augment", "--no-progress", "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&o));
        let task = Task::load(&config).unwrap();
        let read = |sub: &str| {
            read_episode(&o.join(format!("{sub}/{name}.mcap")), &task.file.episode).unwrap()
        };
        let (aug, original) = (read("augmented"), read("converted"));
        let w = aug
            .meta
            .cameras
            .iter()
            .position(|c| c.name == "wrist")
            .unwrap();
        let m = aug.meta.cameras[w].mount.as_ref().expect("mounted");
        assert_eq!(m.arm, "left", "{format}");
        assert!(
            (m.tcp_from_camera.translation.vector - tcp_from_camera.translation.vector).norm()
                < 1e-9,
            "{format}"
        );
        let prov = EpisodeProvenance::read(&o.join(format!("provenance/{name}.json"))).unwrap();
        let replaced: Vec<usize> = prov.replaced().map(|r| r.step).collect();
        assert!(!replaced.is_empty(), "{format}");
        for (t, (a, b)) in aug.steps.iter().zip(&original.steps).enumerate() {
            assert_eq!(
                a.cameras[w].rgb != b.cameras[w].rgb,
                replaced.contains(&t),
                "{format} step {t}: the wrist frame changes at the replaced states only"
            );
        }
        (config, aug, w)
    };
    let (h5_config, aug, w) = augment_as(
        "aloha-hdf5",
        "\nfps = 10",
        &dir.join("h5"),
        "out-h5",
        "episode_0",
    );
    run(datasets::ropa()
        .args(["convert", "--config"])
        .arg(&h5_config)
        .arg("--in")
        .arg(dir.join("out-h5/aloha/episode_1.hdf5"))
        .arg("--out")
        .arg(dir.join("h5-copy.mcap")));
    let h5_task = Task::load(&h5_config).unwrap();
    let copy = read_episode(&dir.join("h5-copy.mcap"), &h5_task.file.episode).unwrap();
    for (t, (c, a)) in copy.steps.iter().zip(&aug.steps).enumerate() {
        assert!(
            c.cameras[w].rgb == a.cameras[w].rgb,
            "step {t}: the copy's wrist row"
        );
    }

    // the same as a LeRobot input (the dataset the conversion above wrote: the episode and its copy)
    augment_as(
        "lerobot",
        "",
        &dir.join("out-lerobot/lerobot"),
        "out-lr",
        "episode_000000",
    );
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("out-lr/lerobot/meta/info.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        info["total_episodes"], 4,
        "the two episodes, then their copies"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

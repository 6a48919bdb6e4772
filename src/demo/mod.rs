//! `ropa demo-data`: a synthetic bimanual dataset whose truth is known. Two UR5 + Robotiq 2F-85 arms
//! facing each other across a table lift a ball or a tray together (approach → grasp → lift → hold →
//! place → release → retreat), at 10 Hz, with RGB-D from 1 or 4 fixed cameras rendered by the shaded
//! renderer, and physically derived efforts (see [`motion`]).
//!
//! # World and conventions
//! - World z up, metres; the table top is the plane `z = TABLE_HEIGHT_M` (0.0) and the arm bases stand
//!   on it at `y = ±0.45` (the rig of `configs/demo.toml`). Poses in the JSON outputs are
//!   `[x, y, z, qx, qy, qz, qw]`. Cameras use OpenCV axes.
//! - Step `k` has log time `LOG_TIME_START_NS + k · 100 ms` (fixed, so files are byte-identical for a
//!   seed).
//!
//! # Outputs (per episode `i`, in `DIR`)
//! - `episode_{i:04}.mcap`: ROS 2 MCAP written by [`crate::episode::EpisodeWriter`] with the topics of
//!   [`episode_config`], plus the Metadata record [`scene::SCENE_RECORD`] (key `scene`, JSON
//!   [`scene::SceneDescription`]).
//! - `episode_{i:04}.truth.json`: `{"contact":{"left":[0,1,…],"right":[…]},"phase":[…],"object_poses":[…]}`.
//! - once: `ur5_meshes.urdf` with its `meshes/` (the bundled meshed model, [`DEMO_MODEL`], licences
//!   included) and `task.toml` ([`task_toml`]), so that `ropa <command> --config DIR/task.toml` runs on
//!   the data.
//!
//! The twin draws its robot with that model's meshes in their plain materials (the URDF's colours,
//! Lambert shading), not in skeleton colours, so a model trained on it cannot learn to paint the
//! skeleton; its truth renderer ([`Truth`]) draws the same meshes.
//!
//! Imports `robot`, `render` and `episode`; nothing imports it but `cli`.

pub mod motion;
pub mod scene;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::episode::{
    ArmAction, ArmState, CameraConfig, CameraFrame, DepthImage, EpisodeConfig, EpisodeMeta, Step,
    WriteOptions,
};
use crate::pose::geometry::RigGeometry;
use crate::render::RenderContext;
use crate::robot::rig::{Arm, Rig, Side};
use crate::robot::visual::{MeshCache, MeshFile};
use crate::robot::{Pose, RobotModel};
pub use motion::{ArmTrack, Motion, PHASES};
use scene::{
    CameraSpec, LightSpec, ObjectShape, ObjectSpec, SceneDescription, StepTruth,
    SCENE_FORMAT_VERSION,
};

include!(concat!(env!("OUT_DIR"), "/demo_model.rs"));

/// The file name of the twin's meshed model (the first file of [`DEMO_MODEL`]).
pub const DEMO_URDF_NAME: &str = "ur5_meshes.urdf";

/// The twin's URDF: the bundled UR5 + 2F-85 with its meshes (`assets/robots/ur5/ur5_meshes.urdf`).
pub fn demo_urdf() -> Result<&'static str, DemoError> {
    DEMO_MODEL
        .iter()
        .find(|(name, _)| *name == DEMO_URDF_NAME)
        .and_then(|(_, bytes)| std::str::from_utf8(bytes).ok())
        .ok_or_else(|| DemoError::Scene(format!("the embedded model has no {DEMO_URDF_NAME}")))
}

/// The twin's meshes, parsed once per process from the embedded files.
fn demo_mesh_files() -> Result<&'static [(PathBuf, std::sync::Arc<MeshFile>)], DemoError> {
    type Parsed = Result<Vec<(PathBuf, std::sync::Arc<MeshFile>)>, String>;
    static FILES: std::sync::OnceLock<Parsed> = std::sync::OnceLock::new();
    let parsed = FILES.get_or_init(|| {
        DEMO_MODEL
            .iter()
            .filter(|(name, _)| {
                name.ends_with(".dae") || name.ends_with(".stl") || name.ends_with(".obj")
            })
            .map(|(name, bytes)| {
                // served under the path a relative URI of the model resolves to, named in memory
                let shown = PathBuf::from(format!("<ropa demo model>/{name}"));
                crate::robot::visual::parse_mesh("demo", name, &shown, bytes)
                    .map(|m| (PathBuf::from(name), std::sync::Arc::new(m)))
                    .map_err(|e| e.to_string())
            })
            .collect()
    });
    parsed
        .as_ref()
        .map(|v| v.as_slice())
        .map_err(|e| DemoError::Scene(e.clone()))
}

/// A mesh cache serving the twin's meshes from memory.
pub fn demo_meshes() -> Result<MeshCache, DemoError> {
    let mut cache = MeshCache::new();
    for (path, file) in demo_mesh_files()? {
        cache.preload(path.clone(), file.clone());
    }
    Ok(cache)
}

/// The twin's rig geometry in `ctx` (its meshes added once per context).
pub fn demo_geometry(ctx: &mut RenderContext, rig: &Rig) -> Result<RigGeometry, DemoError> {
    let mut cache = demo_meshes()?;
    RigGeometry::new(ctx, rig, &mut cache).map_err(|e| DemoError::Scene(e.to_string()))
}
/// Table top height (world z), m.
pub const TABLE_HEIGHT_M: f64 = 0.0;
/// Log time of step 0, ns.
pub const LOG_TIME_START_NS: u64 = 1_000_000_000;
/// The UR5 arm joints (URDF names).
pub const ARM_JOINTS: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];
/// The gripper joint (URDF name).
pub const GRIPPER_JOINT: &str = "robotiq_opening_joint";

/// Errors of the demo generator; each names the episode, step, arm or file at fault.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Invalid options.
    #[error("demo-data option {field} = {value}: {reason}")]
    Options {
        /// The option.
        field: &'static str,
        /// The value received.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The motion cannot be generated or breaks a limit.
    #[error("episode {episode}, step {step}, {arm} arm: {what}")]
    Motion {
        /// Episode index.
        episode: usize,
        /// Step.
        step: usize,
        /// Arm (`left`, `right`, `both`).
        arm: &'static str,
        /// What failed.
        what: String,
    },
    /// The robot model.
    #[error("robot model: {0}")]
    Robot(#[from] crate::robot::RobotError),
    /// Building the scene.
    #[error("scene: {0}")]
    Scene(String),
    /// Rendering.
    #[error("rendering: {0}")]
    Render(#[from] crate::render::RenderError),
    /// Writing or reading an episode.
    #[error(transparent)]
    Episode(#[from] crate::episode::EpisodeError),
    /// Writing an output file.
    #[error(transparent)]
    Atomic(#[from] crate::task::atomic::AtomicError),
    /// Writing an episode file.
    #[error(transparent)]
    Output(#[from] crate::task::atomic::EpisodeOutputError),
    /// File I/O.
    #[error("{file}: {what}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// What was being done.
        what: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A bad scene record or render-truth input.
    #[error("{file}: {what}")]
    Input {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        what: String,
    },
}

/// Generator options.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DemoOptions {
    /// Episodes.
    pub episodes: usize,
    /// Steps per episode (≥ 60).
    pub steps: usize,
    /// Cameras: 1 (front) or 4 (front, left, right, top).
    pub cameras: usize,
    /// Image width (and height, unless `height` is set), px.
    pub size: u32,
    /// Image height, px (default: `size`, square images).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Seed.
    pub seed: u64,
    /// Rate, Hz.
    pub hz: f64,
    /// With the object's wrench in the efforts (false: the arms move as if the object were absent).
    pub with_object: bool,
    /// Sensor noise on efforts and velocities.
    pub noise: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            episodes: 4,
            steps: 120,
            cameras: 1,
            size: 128,
            height: None,
            seed: 0,
            hz: 10.0,
            with_object: true,
            noise: true,
        }
    }
}

impl DemoOptions {
    /// Check every option; the error names it.
    pub fn validate(&self) -> Result<(), DemoError> {
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(DemoError::Options {
                field,
                value,
                reason: reason.into(),
            })
        };
        if self.episodes == 0 {
            return bad("episodes", self.episodes.to_string(), "must be ≥ 1");
        }
        if !(60..=100_000).contains(&self.steps) {
            return bad(
                "steps",
                self.steps.to_string(),
                "must be in 60..=100000 (shorter episodes break the joint velocity limits)",
            );
        }
        if self.cameras != 1 && self.cameras != 4 {
            return bad("cameras", self.cameras.to_string(), "must be 1 or 4");
        }
        if !(16..=2048).contains(&self.size) {
            return bad("size", self.size.to_string(), "must be in 16..=2048 px");
        }
        if let Some(h) = self.height {
            if !(16..=2048).contains(&h) {
                return bad("height", h.to_string(), "must be in 16..=2048 px");
            }
        }
        if !(self.hz.is_finite() && self.hz > 0.0 && self.hz <= 1000.0) {
            return bad("hz", self.hz.to_string(), "must be in (0, 1000]");
        }
        Ok(())
    }
}

/// One generated episode (before rendering).
#[derive(Debug, Clone)]
pub struct DemoEpisode {
    /// Episode index.
    pub index: usize,
    /// The motion and its signals.
    pub motion: Motion,
    /// The scene (with the per-step truth).
    pub scene: SceneDescription,
}

/// The demo rig (the bundled meshed URDF, bases at `y = ±0.45` facing each other), as
/// `configs/demo.toml`.
pub fn demo_rig() -> Result<Rig, DemoError> {
    let urdf = demo_urdf()?;
    let arm = |side: Side, y: f64, yaw: f64| -> Result<Arm, DemoError> {
        let model = RobotModel::from_urdf_str(urdf, Path::new(DEMO_URDF_NAME), None, "tcp")?;
        let config = crate::robot::rig::ArmConfig {
            urdf: DEMO_URDF_NAME.into(),
            base_link: None,
            tcp: "tcp".into(),
            world_from_base: Some(crate::robot::rig::PoseConfig {
                xyz: [0.0, y, 0.0],
                rpy: Some([0.0, 0.0, yaw]),
                quat_xyzw: None,
            }),
            base_frame: None,
            base_from: None,
            joint_prefix: format!("{}_", side.name()),
            joint_names: None,
            gripper_joint: Some(GRIPPER_JOINT.into()),
            gripper: None,
            package_dirs: Vec::new(),
        };
        Ok(Arm::from_model(
            side,
            model,
            &config,
            Path::new(DEMO_URDF_NAME),
        )?)
    };
    Ok(Rig {
        left: arm(Side::Left, 0.45, -std::f64::consts::FRAC_PI_2)?,
        right: arm(Side::Right, -0.45, std::f64::consts::FRAC_PI_2)?,
    })
}

/// Camera names for `count` cameras.
pub fn camera_names(count: usize) -> Vec<&'static str> {
    ["front", "left", "right", "top"]
        .into_iter()
        .take(count)
        .collect()
}

/// The `[episode]` config the writer uses (RealSense-style topics per camera).
pub fn episode_config(cameras: usize) -> EpisodeConfig {
    let joints = |side: &str| ARM_JOINTS.iter().map(|j| format!("{side}_{j}")).collect();
    EpisodeConfig {
        left_joints: joints("left"),
        left_gripper_joint: format!("left_{GRIPPER_JOINT}"),
        right_joints: joints("right"),
        right_gripper_joint: format!("right_{GRIPPER_JOINT}"),
        cameras: camera_names(cameras)
            .into_iter()
            .map(|name| CameraConfig {
                name: name.into(),
                image: format!("/{name}/color/image_raw"),
                depth: format!("/{name}/aligned_depth_to_color/image_raw"),
                camera_info: format!("/{name}/color/camera_info"),
                optical_frame: format!("{name}_color_optical_frame"),
            })
            .collect(),
        ..EpisodeConfig::default()
    }
}

/// The task config for the data: `urdf` is the URDF path and `dataset` the dataset path as written
/// (relative to the config file). `configs/demo.toml` is this text for one camera with
/// `urdf = "../assets/robots/ur5/ur5.urdf"`, `dataset = "../out/demo"`.
pub fn task_toml(urdf: &str, dataset: &str, cameras: usize) -> String {
    let mut s = String::new();
    s.push_str(
        "# ropa task config for the bundled demo (`ropa demo-data`): two UR5 arms with Robotiq 2F-85\n\
         # grippers facing each other across a table. Paths are relative to this file.\n\n",
    );
    s.push_str(&format!("[dataset]\npath = {dataset:?}\n\n"));
    for (side, y, yaw) in [
        ("left", 0.45, "-1.5707963267948966"),
        ("right", -0.45, "1.5707963267948966"),
    ] {
        s.push_str(&format!(
            "[rig.{side}]\nurdf = {urdf:?}\ntcp = \"tcp\"\n\
             world_from_base = {{ xyz = [0.0, {y:?}, 0.0], rpy = [0.0, 0.0, {yaw}] }}\n\
             joint_prefix = \"{side}_\"\ngripper_joint = \"{GRIPPER_JOINT}\"\n\n"
        ));
    }
    let ep = episode_config(cameras);
    let list = |v: &[String]| {
        v.iter()
            .map(|j| format!("{j:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    s.push_str(&format!(
        "[episode]\nworld_frame = {:?}\nreference_topic = {:?}\nleft_joints = [{}]\n\
         left_gripper_joint = {:?}\nright_joints = [{}]\nright_gripper_joint = {:?}\n\n",
        ep.world_frame,
        ep.reference_topic,
        list(&ep.left_joints),
        ep.left_gripper_joint,
        list(&ep.right_joints),
        ep.right_gripper_joint
    ));
    let t = &ep.topics;
    s.push_str(&format!(
        "[episode.topics]\nleft_joint_states = {:?}\nright_joint_states = {:?}\nleft_action = {:?}\n\
         right_action = {:?}\ngoal = {:?}\ntf_static = {:?}\n\n",
        t.left_joint_states, t.right_joint_states, t.left_action, t.right_action, t.goal, t.tf_static
    ));
    for c in &ep.cameras {
        s.push_str(&format!(
            "[[episode.cameras]]\nname = {:?}\nimage = {:?}\ndepth = {:?}\ncamera_info = {:?}\n\
             optical_frame = {:?}\n\n",
            c.name, c.image, c.depth, c.camera_info, c.optical_frame
        ));
    }
    s.push_str(&format!(
        "[perturb]\n# the table top is the world plane z = {TABLE_HEIGHT_M:?}; the arm bases stand on it\n\
         table_height_m = {TABLE_HEIGHT_M:?}\n"
    ));
    s
}

const PALETTE: [[u8; 3]; 6] = [
    [220, 60, 50],
    [40, 150, 220],
    [240, 190, 40],
    [80, 190, 90],
    [200, 90, 200],
    [240, 130, 40],
];

/// Generate episode `index` (motion, signals and truth; no images).
pub fn generate_episode(
    rig: &Rig,
    options: &DemoOptions,
    index: usize,
) -> Result<DemoEpisode, DemoError> {
    options.validate()?;
    let mut rng =
        ChaCha8Rng::seed_from_u64(crate::task::seed::demo_episode_seed(options.seed, index));
    let ball = (index as u64).wrapping_add(options.seed).is_multiple_of(2);
    let x: f64 = rng.random_range(0.15..0.28);
    let y: f64 = rng.random_range(-0.03..0.03);
    let colour = PALETTE[rng.random_range(0..PALETTE.len())];
    let (shape, centre_z, mass_kg) = if ball {
        let chord: f64 = rng.random_range(0.06..0.08);
        let d = 0.03;
        let r = ((0.5 * chord).powi(2) + d * d).sqrt();
        (
            ObjectShape::Ball {
                radius_m: r,
                pinch_offset_m: d,
            },
            r,
            rng.random_range(0.3..0.6),
        )
    } else {
        let size = [
            rng.random_range(0.20..0.26),
            rng.random_range(0.20..0.26),
            0.065,
        ];
        let handle = [0.08, 0.05, rng.random_range(0.02..0.03)];
        (
            ObjectShape::Tray {
                size_m: size,
                wall_m: 0.008,
                handle_m: handle,
            },
            0.5 * size[2],
            rng.random_range(0.4..0.8),
        )
    };
    let world_from_object = Pose::translation(x, y, TABLE_HEIGHT_M + centre_z);
    let object = ObjectSpec {
        shape,
        colour,
        mass_kg,
    };
    let plan = motion::grasp_plan(&object.shape, world_from_object, mass_kg);
    let motion = motion::generate(rig, &plan, options, &mut rng, index)?;
    let steps = (0..options.steps)
        .map(|k| {
            let carried = motion.lifted[k];
            let tcp_from_object =
                motion.arms[0].world_from_tcp[k].inverse() * motion.world_from_object[k];
            StepTruth {
                phase: PHASES[motion.phase[k]].to_string(),
                world_from_object: scene::pose_to_array(&motion.world_from_object[k]),
                carried_by: carried.then_some(Side::Left),
                tcp_from_object: carried.then(|| scene::pose_to_array(&tcp_from_object)),
                gripper_opening_m: [motion.arms[0].q[k][6], motion.arms[1].q[k][6]],
                gripper_closed: [
                    motion.arms[0].gripper_command[k] == 0.0,
                    motion.arms[1].gripper_command[k] == 0.0,
                ],
            }
        })
        .collect();
    let scene = SceneDescription {
        format_version: SCENE_FORMAT_VERSION,
        table_height_m: TABLE_HEIGHT_M,
        table_centre: [0.25, 0.0, TABLE_HEIGHT_M - 0.025],
        table_size_m: [1.1, 1.5, 0.05],
        table_colour: [150, 115, 80],
        floor_z_m: TABLE_HEIGHT_M - 0.75,
        floor_colour: [90, 90, 100],
        object,
        lights: vec![
            LightSpec::Directional {
                direction: [-0.3, -0.2, -1.0],
                intensity: [0.7, 0.7, 0.7],
            },
            LightSpec::Directional {
                direction: [-0.6, 0.5, -0.4],
                intensity: [0.25, 0.25, 0.25],
            },
            LightSpec::Point {
                position: [0.8, 0.0, 1.2],
                intensity: [0.15, 0.15, 0.15],
            },
        ],
        ambient: [0.2, 0.2, 0.2],
        background: [30, 30, 40],
        cameras: scene::demo_cameras(
            options.cameras,
            options.size,
            options.height.unwrap_or(options.size),
        ),
        world_from_base: [
            scene::pose_to_array(&rig.left.world_from_base),
            scene::pose_to_array(&rig.right.world_from_base),
        ],
        arm_colours: [[210, 80, 60], [60, 110, 210]],
        steps,
    };
    Ok(DemoEpisode {
        index,
        motion,
        scene,
    })
}

/// Render one camera of a scene with the arms at `q` and the object at `world_from_object`.
#[allow(clippy::too_many_arguments)] // the scene, the view and the state to draw; all distinct
fn render_view(
    ctx: &mut RenderContext,
    desc: &SceneDescription,
    rig: &Rig,
    geometry: &RigGeometry,
    camera: &CameraSpec,
    q: [&[f64]; 2],
    closed: [bool; 2],
    world_from_object: &Pose,
    with_arms: bool,
) -> Result<CameraFrame, DemoError> {
    let arms = with_arms.then_some(geometry);
    let scene = scene::build_scene(desc, rig, q, closed, world_from_object, arms)?;
    let cam = scene::render_camera(camera)?;
    let frame = ctx.render_scene(&cam, &scene)?;
    Ok(CameraFrame {
        rgb: frame.rgb,
        depth: DepthImage {
            width: frame.depth.width(),
            height: frame.depth.height(),
            metres: frame
                .depth
                .into_raw()
                .into_iter()
                .map(|d| if d > 0.0 { d } else { f32::NAN })
                .collect(),
        },
    })
}

/// Render every camera at every step of an episode.
pub fn render_episode(
    ctx: &mut RenderContext,
    rig: &Rig,
    episode: &DemoEpisode,
) -> Result<Vec<Vec<CameraFrame>>, DemoError> {
    let geometry = demo_geometry(ctx, rig)?;
    let m = &episode.motion;
    let mut out = Vec::with_capacity(m.phase.len());
    for k in 0..m.phase.len() {
        let truth = &episode.scene.steps[k];
        let mut frames = Vec::with_capacity(episode.scene.cameras.len());
        for cam in &episode.scene.cameras {
            frames.push(render_view(
                ctx,
                &episode.scene,
                rig,
                &geometry,
                cam,
                [&m.arms[0].q[k], &m.arms[1].q[k]],
                truth.gripper_closed,
                &m.world_from_object[k],
                true,
            )?);
        }
        out.push(frames);
    }
    Ok(out)
}

fn io_err(file: &Path, what: &str) -> impl FnOnce(std::io::Error) -> DemoError {
    let file = file.to_path_buf();
    let what = what.to_string();
    move |source| DemoError::Io { file, what, source }
}

/// Write `bytes` to `path` atomically ([`crate::task::atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DemoError> {
    crate::task::atomic::write(path, bytes)?;
    Ok(())
}

/// The truth sidecar JSON of an episode.
pub fn truth_json(episode: &DemoEpisode) -> Result<String, DemoError> {
    let m = &episode.motion;
    let flags = |a: usize| -> Vec<u8> { m.arms[a].contact.iter().map(|&c| u8::from(c)).collect() };
    let value = serde_json::json!({
        "contact": {"left": flags(0), "right": flags(1)},
        "phase": m.phase.iter().map(|&p| PHASES[p]).collect::<Vec<_>>(),
        "object_poses": m.world_from_object.iter().map(scene::pose_to_array).collect::<Vec<_>>(),
    });
    serde_json::to_string(&value).map_err(|e| DemoError::Scene(format!("truth JSON: {e}")))
}

/// The episode as the writer's typed steps (with rendered frames).
pub fn episode_steps(episode: &DemoEpisode, frames: Vec<Vec<CameraFrame>>) -> Vec<Step> {
    let m = &episode.motion;
    let steps = m.phase.len();
    frames
        .into_iter()
        .enumerate()
        .map(|(k, cameras)| {
            let arm = |a: usize| {
                let t = &m.arms[a];
                let next = (k + 1).min(steps - 1);
                ArmState {
                    positions: t.q[k][..6].to_vec(),
                    velocities: t.velocity[k][..6].to_vec(),
                    efforts: t.effort[k].clone(),
                    gripper_position: t.q[k][6],
                    action: ArmAction {
                        joint_positions: t.q[next][..6].to_vec(),
                        gripper: t.gripper_command[k],
                    },
                }
            };
            Step {
                time_ns: LOG_TIME_START_NS + (k as f64 * 1e9 / m.hz).round() as u64,
                left: arm(0),
                right: arm(1),
                cameras,
            }
        })
        .collect()
}

/// What [`write_dataset`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetReport {
    /// Episode files.
    pub episodes: Vec<PathBuf>,
    /// The task config.
    pub task: PathBuf,
    /// Total bytes of the episode files.
    pub bytes: u64,
}

/// Write the episode MCAP (with the scene record) and its truth sidecar.
pub fn write_episode_files(
    dir: &Path,
    options: &DemoOptions,
    episode: &DemoEpisode,
    frames: Vec<Vec<CameraFrame>>,
) -> Result<(PathBuf, u64), DemoError> {
    let config = episode_config(options.cameras);
    let path = dir.join(format!("episode_{:04}.mcap", episode.index));
    let cameras = episode
        .scene
        .cameras
        .iter()
        .zip(&config.cameras)
        .map(|(spec, cfg)| {
            let pose = scene::pose_from_array(&spec.name, &spec.world_from_camera)?;
            Ok(crate::episode::Camera {
                name: spec.name.clone(),
                width: spec.width,
                height: spec.height,
                fx: spec.k[0],
                fy: spec.k[1],
                cx: spec.k[2],
                cy: spec.k[3],
                distortion_model: "plumb_bob".into(),
                distortion: vec![0.0; 5],
                frame_id: cfg.optical_frame.clone(),
                world_from_camera: scene::to_isometry(&pose),
                mount: None,
                near_m: crate::camera::Camera::DEFAULT_NEAR_M,
                far_m: crate::camera::Camera::DEFAULT_FAR_M,
            })
        })
        .collect::<Result<Vec<_>, DemoError>>()?;
    let mut provenance = BTreeMap::new();
    provenance.insert("generator".to_owned(), "ropa demo-data".to_owned());
    provenance.insert("seed".to_owned(), options.seed.to_string());
    provenance.insert("episode_index".to_owned(), episode.index.to_string());
    provenance.insert(
        "options".to_owned(),
        serde_json::to_string(options).map_err(|e| DemoError::Scene(e.to_string()))?,
    );
    let kind = match episode.scene.object.shape {
        ObjectShape::Ball { .. } => "ball",
        ObjectShape::Tray { .. } => "tray",
    };
    let meta = EpisodeMeta {
        format_version: crate::episode::EPISODE_FORMAT_VERSION,
        language_goal: Some(format!("lift the {kind} with both arms and put it back")),
        arms: config.arm_infos(),
        cameras,
        provenance,
        source: None,
        tf_static: Default::default(),
    };
    let mut writer = crate::task::atomic::create_episode(
        &path,
        &config,
        &meta,
        &WriteOptions::default(),
        &crate::task::atomic::Policy::overwrite(),
    )?;
    let mut record = BTreeMap::new();
    record.insert(
        scene::SCENE_KEY.to_owned(),
        serde_json::to_string(&episode.scene).map_err(|e| DemoError::Scene(e.to_string()))?,
    );
    writer.write_metadata(scene::SCENE_RECORD, record)?;
    for step in episode_steps(episode, frames) {
        writer.write_step(&step)?;
    }
    let report = crate::task::atomic::finish_episode(writer)?;
    let truth = dir.join(format!("episode_{:04}.truth.json", episode.index));
    write_atomic(&truth, truth_json(episode)?.as_bytes())?;
    Ok((path, report.bytes))
}

/// Generate the whole dataset into `dir`: the meshed model (`ur5_meshes.urdf`, `meshes/`),
/// `task.toml`, and per episode the MCAP file and its truth sidecar. One [`RenderContext`] renders every frame.
pub fn write_dataset(dir: &Path, options: &DemoOptions) -> Result<DatasetReport, DemoError> {
    options.validate()?;
    std::fs::create_dir_all(dir).map_err(io_err(dir, "cannot create the output directory"))?;
    for (name, bytes) in DEMO_MODEL {
        let path = dir.join(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io_err(parent, "cannot create a directory"))?;
        }
        write_atomic(&path, bytes)?;
    }
    let task = dir.join("task.toml");
    write_atomic(
        &task,
        task_toml(DEMO_URDF_NAME, ".", options.cameras).as_bytes(),
    )?;
    let rig = demo_rig()?;
    let mut ctx = RenderContext::new()?;
    let mut report = DatasetReport {
        episodes: Vec::new(),
        task,
        bytes: 0,
    };
    for index in 0..options.episodes {
        let episode = generate_episode(&rig, options, index)?;
        let frames = render_episode(&mut ctx, &rig, &episode)?;
        let (path, bytes) = write_episode_files(dir, options, &episode, frames)?;
        report.episodes.push(path);
        report.bytes += bytes;
    }
    Ok(report)
}

/// Read the scene record of a demo episode file.
pub fn read_scene(path: &Path) -> Result<SceneDescription, DemoError> {
    let record = crate::episode::read_metadata(path, scene::SCENE_RECORD)?.ok_or_else(|| {
        DemoError::Input {
            file: path.to_path_buf(),
            what: format!(
                "no {} metadata record (not made by ropa demo-data?)",
                scene::SCENE_RECORD
            ),
        }
    })?;
    let text = record
        .get(scene::SCENE_KEY)
        .ok_or_else(|| DemoError::Input {
            file: path.to_path_buf(),
            what: format!(
                "metadata {} has no key {:?}",
                scene::SCENE_RECORD,
                scene::SCENE_KEY
            ),
        })?;
    let desc: SceneDescription = serde_json::from_str(text).map_err(|e| DemoError::Input {
        file: path.to_path_buf(),
        what: format!("metadata {}: {e}", scene::SCENE_RECORD),
    })?;
    if desc.format_version > SCENE_FORMAT_VERSION {
        return Err(DemoError::Input {
            file: path.to_path_buf(),
            what: format!(
                "scene format version {} is newer than this ropa reads ({SCENE_FORMAT_VERSION})",
                desc.format_version
            ),
        });
    }
    Ok(desc)
}

/// What the cameras would see at step `step` of a demo episode with the arms at `q_left`, `q_right`
/// (6 arm joints, optionally the gripper opening as a 7th value; without it the recorded opening):
/// the object, when carried at that step, moves rigidly with the carrying gripper
/// (`world_from_object = world_from_tcp(q) · tcp_from_object(recorded)`). One frame per camera.
pub fn render_truth(
    ctx: &mut RenderContext,
    episode_file: &Path,
    step: usize,
    q_left: &[f64],
    q_right: &[f64],
) -> Result<Vec<CameraFrame>, DemoError> {
    render_truth_scene(ctx, episode_file, step, q_left, q_right, true)
}

/// [`render_truth`], optionally without the arms (the object still where the arms would carry it):
/// the "scene without the robot" that robot masks are measured against.
pub fn render_truth_scene(
    ctx: &mut RenderContext,
    episode_file: &Path,
    step: usize,
    q_left: &[f64],
    q_right: &[f64],
    with_arms: bool,
) -> Result<Vec<CameraFrame>, DemoError> {
    Truth::load(episode_file)?.render(ctx, step, q_left, q_right, with_arms)
}

/// The scene of a demo episode, read once (its `ropa.scene` record), to render what the cameras
/// would see at other joints ([`render_truth`]).
pub struct Truth {
    file: PathBuf,
    desc: SceneDescription,
    rig: Rig,
    /// The rig's meshes in the context they were added to (by its id).
    geometry: std::sync::Mutex<Option<(u64, RigGeometry)>>,
}

impl Truth {
    /// Read the scene record of `episode_file` (an error when it is not `ropa demo-data` output).
    pub fn load(episode_file: &Path) -> Result<Truth, DemoError> {
        let desc = read_scene(episode_file)?;
        let mut rig = demo_rig()?;
        rig.left.world_from_base = scene::pose_from_array("left base", &desc.world_from_base[0])?;
        rig.right.world_from_base = scene::pose_from_array("right base", &desc.world_from_base[1])?;
        Ok(Truth {
            file: episode_file.to_path_buf(),
            desc,
            rig,
            geometry: std::sync::Mutex::new(None),
        })
    }

    /// One frame per camera of step `step` with the arms at `q_left`, `q_right` (see
    /// [`render_truth`]), with or without the arms.
    pub fn render(
        &self,
        ctx: &mut RenderContext,
        step: usize,
        q_left: &[f64],
        q_right: &[f64],
        with_arms: bool,
    ) -> Result<Vec<CameraFrame>, DemoError> {
        let (desc, rig) = (&self.desc, &self.rig);
        let input = |what: String| DemoError::Input {
            file: self.file.clone(),
            what,
        };
        let truth = desc.steps.get(step).ok_or_else(|| {
            input(format!(
                "step {step} is out of range (the episode has {} steps)",
                desc.steps.len()
            ))
        })?;
        let mut qs = [Vec::new(), Vec::new()];
        for (a, (name, q)) in [("q-left", q_left), ("q-right", q_right)]
            .into_iter()
            .enumerate()
        {
            if q.len() != 6 && q.len() != 7 {
                return Err(input(format!(
                    "{name}: {} values, expected 6 (or 7 with the gripper)",
                    q.len()
                )));
            }
            let mut full = q.to_vec();
            if full.len() == 6 {
                full.push(truth.gripper_opening_m[a]);
            }
            qs[a] = full;
        }
        let mut world_from_object =
            scene::pose_from_array("world_from_object", &truth.world_from_object)?;
        if let (Some(side), Some(tcp_from_object)) = (truth.carried_by, truth.tcp_from_object) {
            let a = usize::from(side == Side::Right);
            let arm = rig.arm(side);
            let mut data = crate::robot::RobotData::new(&arm.model);
            let world_from_tcp = arm.world_from_tcp(&mut data, &qs[a])?;
            world_from_object =
                world_from_tcp * scene::pose_from_array("tcp_from_object", &tcp_from_object)?;
        }
        let mut cached = self
            .geometry
            .lock()
            .map_err(|_| DemoError::Scene("the truth renderer's lock is poisoned".into()))?;
        if cached.as_ref().map(|(id, _)| *id) != Some(ctx.id()) {
            *cached = Some((ctx.id(), demo_geometry(ctx, rig)?));
        }
        let Some((_, geometry)) = cached.as_ref() else {
            return Err(DemoError::Scene("no rig geometry".into()));
        };
        desc.cameras
            .iter()
            .map(|cam| {
                render_view(
                    ctx,
                    desc,
                    rig,
                    geometry,
                    cam,
                    [&qs[0], &qs[1]],
                    truth.gripper_closed,
                    &world_from_object,
                    with_arms,
                )
            })
            .collect()
    }
}

/// Write a depth image as a NumPy `.npy` file (version 1.0, `<f4`, shape `(height, width)`), NaN
/// where invalid; atomically.
pub fn write_npy(path: &Path, depth: &DepthImage) -> Result<(), DemoError> {
    let mut header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}), }}",
        depth.height, depth.width
    );
    // magic (6) + version (2) + header length (2) + header, padded with spaces to a multiple of 64
    // and ended by a newline
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + depth.metres.len() * 4);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    let len = u16::try_from(header.len()).map_err(|_| DemoError::Input {
        file: path.to_path_buf(),
        what: "npy header too long".into(),
    })?;
    bytes.extend_from_slice(&len.to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in &depth.metres {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    write_atomic(path, &bytes)
}

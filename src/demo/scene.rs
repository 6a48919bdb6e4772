//! The scene description of a demo episode (table, object, lights, cameras, rig placement and the
//! per-step object truth), stored as JSON in the MCAP Metadata record [`SCENE_RECORD`], and its
//! conversion to the renderer's [`Scene`] at any joint state.
//!
//! Poses in the JSON are `[x, y, z, qx, qy, qz, qw]` (metres, unit quaternion `[x, y, z, w]`).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::motion::JOINT_LINKS;
use super::DemoError;
use crate::pose::geometry::RigGeometry;
use crate::render::{self, ArmSide, ArmSkeleton, Light, Primitive, Scene, Shape};
use crate::robot::rig::{Arm, Rig, Side};
use crate::robot::{frame_pose, Pose, RobotData};

/// Name of the MCAP Metadata record holding the scene (key [`SCENE_KEY`], JSON).
pub const SCENE_RECORD: &str = "ropa.scene";
/// Key of the JSON text inside [`SCENE_RECORD`].
pub const SCENE_KEY: &str = "scene";
/// Version of the scene JSON.
pub const SCENE_FORMAT_VERSION: u32 = 1;

/// The held object's geometry (object frame at its centre; z up when resting).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum ObjectShape {
    /// A ball; each gripper pinches the chord at `±pinch_offset_m` along the object's y axis.
    Ball {
        /// Radius, m.
        radius_m: f64,
        /// Distance of each gripper's pad plane from the centre along y, m.
        pinch_offset_m: f64,
    },
    /// An open tray with a handle sticking out at the rim on each side (±y).
    Tray {
        /// Outer size, m.
        size_m: [f64; 3],
        /// Wall thickness, m.
        wall_m: f64,
        /// Handle size (x along the rim, y outwards, z thickness pinched by the pads), m.
        handle_m: [f64; 3],
    },
}

/// The object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    /// Geometry.
    pub shape: ObjectShape,
    /// Colour, sRGB.
    pub colour: [u8; 3],
    /// Mass, kg.
    pub mass_kg: f64,
}

/// A light as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum LightSpec {
    /// Parallel light travelling along `direction`.
    Directional {
        /// Direction of travel (world).
        direction: [f64; 3],
        /// RGB intensity.
        intensity: [f64; 3],
    },
    /// Point light.
    Point {
        /// Position (world).
        position: [f64; 3],
        /// RGB intensity.
        intensity: [f64; 3],
    },
}

/// A camera as stored (OpenCV axes; no distortion).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraSpec {
    /// Name (`front`, `left`, `right`, `top`).
    pub name: String,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `[fx, fy, cx, cy]`, px.
    pub k: [f64; 4],
    /// Pose of the optical frame in the world.
    pub world_from_camera: [f64; 7],
}

/// Per-step truth needed to re-render the step at other joints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTruth {
    /// Phase name.
    pub phase: String,
    /// Object pose.
    pub world_from_object: [f64; 7],
    /// The arm whose gripper carries the object rigidly at this step (`None`: it rests on the table).
    pub carried_by: Option<Side>,
    /// The object in that arm's TCP frame (when carried).
    pub tcp_from_object: Option<[f64; 7]>,
    /// Gripper openings, left and right, m.
    pub gripper_opening_m: [f64; 2],
    /// Gripper commanded closed, left and right.
    pub gripper_closed: [bool; 2],
}

/// Everything needed to render a demo episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneDescription {
    /// [`SCENE_FORMAT_VERSION`].
    pub format_version: u32,
    /// Table top height (world z), m.
    pub table_height_m: f64,
    /// Table box: centre and size, m.
    pub table_centre: [f64; 3],
    /// Table size, m.
    pub table_size_m: [f64; 3],
    /// Table colour.
    pub table_colour: [u8; 3],
    /// Floor height, m, and colour.
    pub floor_z_m: f64,
    /// Floor colour.
    pub floor_colour: [u8; 3],
    /// The object.
    pub object: ObjectSpec,
    /// Lights.
    pub lights: Vec<LightSpec>,
    /// Ambient RGB.
    pub ambient: [f64; 3],
    /// Background colour.
    pub background: [u8; 3],
    /// Cameras.
    pub cameras: Vec<CameraSpec>,
    /// World pose of each arm's base, left then right.
    pub world_from_base: [[f64; 7]; 2],
    /// Colour of each arm's links, left then right (the skeleton-drawn twin's; the meshed twin draws
    /// the model's own materials, and keeps the field for the records it reads).
    pub arm_colours: [[u8; 3]; 2],
    /// Per-step truth.
    pub steps: Vec<StepTruth>,
}

/// Pose as `[x, y, z, qx, qy, qz, qw]`.
pub fn pose_to_array(pose: &Pose) -> [f64; 7] {
    let t = pose.translation.vector;
    let q = crate::robot::quat_xyzw(pose);
    [t.x, t.y, t.z, q[0], q[1], q[2], q[3]]
}

/// Pose from `[x, y, z, qx, qy, qz, qw]`.
pub fn pose_from_array(what: &str, a: &[f64; 7]) -> Result<Pose, DemoError> {
    crate::robot::pose_from_xyz_quat(what, [a[0], a[1], a[2]], [a[3], a[4], a[5], a[6]])
        .map_err(|e| DemoError::Scene(e.to_string()))
}

/// `IsometryMatrix3` → `Isometry3`.
pub fn to_isometry(pose: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        pose.translation,
        UnitQuaternion::from_rotation_matrix(&pose.rotation),
    )
}

/// A camera at `eye` looking at `target` (OpenCV axes: z forward, y down), `up` a hint.
pub fn look_at(eye: Point3<f64>, target: Point3<f64>, up: Vector3<f64>) -> Pose {
    let z = (target - eye).normalize();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Pose::from_parts(Translation3::from(eye.coords), r)
}

/// The demo cameras: `front` (default), plus `left`, `right`, `top` when `count` is 4. Intrinsics of
/// a RealSense D415-like colour stream: 65° horizontal field of view, principal point at the centre.
/// `width × height` px, a horizontal field of view of 65°, square pixels.
pub fn demo_cameras(count: usize, width: u32, height: u32) -> Vec<CameraSpec> {
    let f = 0.5 * f64::from(width) / (32.5f64.to_radians()).tan();
    let (cx, cy) = (
        0.5 * (f64::from(width) - 1.0),
        0.5 * (f64::from(height) - 1.0),
    );
    let target = Point3::new(0.2, 0.0, 0.12);
    let views = [
        ("front", Point3::new(1.05, 0.0, 0.6), Vector3::z()),
        ("left", Point3::new(0.7, 0.85, 0.65), Vector3::z()),
        ("right", Point3::new(0.7, -0.85, 0.65), Vector3::z()),
        ("top", Point3::new(0.22, 0.0, 1.3), -Vector3::x()),
    ];
    views
        .iter()
        .take(count)
        .map(|(name, eye, up)| CameraSpec {
            name: (*name).to_string(),
            width,
            height,
            k: [f, f, cx, cy],
            world_from_camera: pose_to_array(&look_at(*eye, target, *up)),
        })
        .collect()
}

/// The renderer's camera for a stored one.
pub fn render_camera(spec: &CameraSpec) -> Result<render::Camera, DemoError> {
    let pose = pose_from_array(&format!("camera {}", spec.name), &spec.world_from_camera)?;
    let mut cam = render::Camera::pinhole(spec.width, spec.height, spec.k, to_isometry(&pose));
    cam.far_m = 6.0;
    Ok(cam)
}

/// The object's primitives at a pose.
pub fn object_primitives(object: &ObjectSpec, world_from_object: &Pose) -> Vec<Primitive> {
    let pose = to_isometry(world_from_object);
    match &object.shape {
        ObjectShape::Ball { radius_m, .. } => vec![Primitive {
            shape: Shape::Sphere {
                radius_m: *radius_m,
            },
            world_from_shape: pose,
            colour: object.colour,
        }],
        ObjectShape::Tray {
            size_m,
            wall_m,
            handle_m,
        } => {
            let mut out = vec![Primitive {
                shape: Shape::Tray {
                    size_m: Vector3::from(*size_m),
                    wall_m: *wall_m,
                },
                world_from_shape: pose,
                colour: object.colour,
            }];
            for s in [1.0, -1.0] {
                out.push(Primitive {
                    shape: Shape::Box {
                        size_m: Vector3::from(*handle_m),
                    },
                    world_from_shape: pose
                        * Translation3::new(
                            0.0,
                            s * 0.5 * (size_m[1] + handle_m[1]),
                            0.5 * (size_m[2] - handle_m[2]),
                        ),
                    colour: object.colour,
                });
            }
            out
        }
    }
}

/// The geometry-level skeleton of one arm at `q` (7 values: six joints and the gripper opening).
pub fn arm_skeleton(
    arm: &Arm,
    data: &mut RobotData,
    q: &[f64],
    closed: bool,
) -> Result<ArmSkeleton, DemoError> {
    let err =
        |e: crate::robot::RobotError| DemoError::Scene(format!("{} arm: {e}", arm.side.name()));
    let mut joints = Vec::with_capacity(JOINT_LINKS.len());
    for link in JOINT_LINKS {
        let frame = arm.model.frame_index(link).map_err(err)?;
        let pose = arm.world_from_base * frame_pose(&arm.model, data, q, frame).map_err(err)?;
        joints.push(to_isometry(&pose));
    }
    let tcp = arm.world_from_tcp(data, q).map_err(err)?;
    let opening = arm
        .gripper_joint
        .and_then(|g| q.get(g).copied())
        .unwrap_or(0.0);
    Ok(ArmSkeleton {
        side: match arm.side {
            Side::Left => ArmSide::Left,
            Side::Right => ArmSide::Right,
        },
        joints,
        tcp: to_isometry(&tcp),
        gripper_opening_m: opening.clamp(0.0, 0.085),
        gripper_closed: closed,
    })
}

/// The scene with the arms at `q` (7 values each; drawn with the rig's meshes in their materials when
/// `arms` is given) and the object at `world_from_object`.
pub fn build_scene(
    desc: &SceneDescription,
    rig: &Rig,
    q: [&[f64]; 2],
    _closed: [bool; 2],
    world_from_object: &Pose,
    arms: Option<&RigGeometry>,
) -> Result<Scene, DemoError> {
    let mut primitives = vec![
        Primitive {
            shape: Shape::Plane { size_m: [8.0, 8.0] },
            world_from_shape: Isometry3::translation(0.0, 0.0, desc.floor_z_m),
            colour: desc.floor_colour,
        },
        Primitive {
            shape: Shape::Box {
                size_m: Vector3::from(desc.table_size_m),
            },
            world_from_shape: Isometry3::translation(
                desc.table_centre[0],
                desc.table_centre[1],
                desc.table_centre[2],
            ),
            colour: desc.table_colour,
        },
    ];
    primitives.extend(object_primitives(&desc.object, world_from_object));
    if let Some(geometry) = arms {
        primitives.extend(
            geometry
                .primitives(rig, q)
                .map_err(|e| DemoError::Scene(format!("arms: {e}")))?,
        );
    }
    let lights = desc
        .lights
        .iter()
        .map(|l| match l {
            LightSpec::Directional {
                direction,
                intensity,
            } => Light::Directional {
                direction_in_world: Vector3::from(*direction),
                intensity: *intensity,
            },
            LightSpec::Point {
                position,
                intensity,
            } => Light::Point {
                position_in_world: Vector3::from(*position),
                intensity: *intensity,
            },
        })
        .collect();
    Ok(Scene {
        primitives,
        lights,
        ambient: desc.ambient,
        background: desc.background,
    })
}

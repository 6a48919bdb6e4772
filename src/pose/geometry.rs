//! The rig's link visuals as the renderer's parts: every URDF `<visual>` of both arms (meshes read
//! once and added to the render context, primitives as the renderer's shapes), posed at a joint state
//! and labelled by arm and link, for the geometry pass (masks per arm and link, depth, normals) and
//! for the shaded twin.
//!
//! # Labels
//! `label = 1 + arm · LABELS_PER_ARM + frame`, with `arm` 0 (left) or 1 (right) and `frame` the link's
//! frame index in the arm's model ([`label_of`], [`side_of`], [`frame_of`]); 0 is "no robot".
//!
//! # Poses
//! `world_from_visual = world_from_base · base_from_frame(q) · frame_from_visual`, the mesh's vertices
//! scaled by the visual's `scale` in the visual frame (URDF conventions, see [`crate::robot::visual`]).

use std::sync::Arc;

use nalgebra::Vector3;

use super::{to_isometry, PoseError};
use crate::camera::Camera;
use crate::render::{GeometryPart, Primitive, RenderContext, Shape, TriangleMesh};
use crate::robot::rig::{Arm, Rig, Side};
use crate::robot::visual::{MeshCache, MeshFile, VisualGeometry};
use crate::robot::{forward_kinematics, Pose, RobotData};

/// Labels reserved per arm (frames of one arm's model).
pub const LABELS_PER_ARM: u32 = 4096;
/// Colour of a visual whose URDF and mesh name none, sRGB.
pub const DEFAULT_COLOUR: [u8; 3] = [160, 160, 165];

/// The label of `frame` of the arm on `side`.
pub fn label_of(side: Side, frame: usize) -> u32 {
    let arm = match side {
        Side::Left => 0,
        Side::Right => 1,
    };
    1 + arm * LABELS_PER_ARM + frame as u32
}

/// The arm a label belongs to (`None` for 0 or a label out of range).
pub fn side_of(label: u32) -> Option<Side> {
    match label.checked_sub(1).map(|l| l / LABELS_PER_ARM) {
        Some(0) => Some(Side::Left),
        Some(1) => Some(Side::Right),
        _ => None,
    }
}

/// The link frame a label belongs to.
pub fn frame_of(label: u32) -> Option<usize> {
    side_of(label).map(|_| ((label - 1) % LABELS_PER_ARM) as usize)
}

/// One visual, ready to pose.
#[derive(Debug, Clone)]
struct Placed {
    frame: usize,
    frame_from_visual: Pose,
    shape: Shape,
    colour: [u8; 3],
}

/// Both arms' visuals, with their meshes in one render context.
#[derive(Debug, Clone)]
pub struct RigGeometry {
    arms: [Vec<Placed>; 2],
    /// Per arm and frame: does the frame move with the gripper (the TCP's body or a body below it)?
    gripper: [Vec<bool>; 2],
    triangles: usize,
}

fn colour_of(rgba: Option<[f64; 4]>, fallback: Option<[f32; 4]>) -> [u8; 3] {
    let byte = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    match (rgba, fallback) {
        (Some(c), _) => [byte(c[0]), byte(c[1]), byte(c[2])],
        (None, Some(c)) => [
            byte(f64::from(c[0])),
            byte(f64::from(c[1])),
            byte(f64::from(c[2])),
        ],
        (None, None) => DEFAULT_COLOUR,
    }
}

fn arm_index(side: Side) -> usize {
    usize::from(side == Side::Right)
}

/// Frames that move with the TCP's body: that body and every body below it.
fn gripper_frames(arm: &Arm) -> Vec<bool> {
    let model = &arm.model;
    let tcp_body = model.frames.get(arm.tcp).and_then(|f| f.body);
    let below = |body: Option<usize>| -> bool {
        match (body, tcp_body) {
            (Some(b), Some(t)) => model.ancestors[b].contains(&t),
            (None, None) => true,
            _ => false,
        }
    };
    model.frames.iter().map(|f| below(f.body)).collect()
}

impl RigGeometry {
    /// Read both arms' visuals (meshes through `cache`, resolved with each arm's package directories
    /// and `ROS_PACKAGE_PATH`) and add their meshes to `ctx` (once per file and part, however many
    /// arms, episodes or rigs use them). An arm without visuals is an error naming its URDF: ropa
    /// needs the robot's shape for its masks and depth.
    pub fn new(
        ctx: &mut RenderContext,
        rig: &Rig,
        cache: &mut MeshCache,
    ) -> Result<RigGeometry, PoseError> {
        let mut arms: [Vec<Placed>; 2] = [Vec::new(), Vec::new()];
        let mut triangles = 0usize;
        for side in Side::BOTH {
            let arm = rig.arm(side);
            let name = side.name();
            let visuals = arm.model.visuals();
            if visuals.is_empty() {
                return Err(PoseError::NoVisuals {
                    arm: name,
                    urdf: arm.model.path().to_path_buf(),
                });
            }
            let resolver = arm.mesh_resolver();
            let out = &mut arms[arm_index(side)];
            for v in visuals {
                let prim = |shape: Shape| Placed {
                    frame: v.frame,
                    frame_from_visual: v.frame_from_visual,
                    shape,
                    colour: colour_of(v.rgba, None),
                };
                match &v.geometry {
                    VisualGeometry::Box { size_m } => out.push(prim(Shape::Box {
                        size_m: Vector3::from(*size_m),
                    })),
                    VisualGeometry::Cylinder { radius_m, length_m } => {
                        out.push(prim(Shape::Cylinder {
                            radius_m: *radius_m,
                            length_m: *length_m,
                        }))
                    }
                    VisualGeometry::Sphere { radius_m } => out.push(prim(Shape::Sphere {
                        radius_m: *radius_m,
                    })),
                    VisualGeometry::Capsule { radius_m, length_m } => {
                        out.push(prim(Shape::Cylinder {
                            radius_m: *radius_m,
                            length_m: *length_m,
                        }));
                        for s in [-0.5, 0.5] {
                            out.push(Placed {
                                frame_from_visual: v.frame_from_visual
                                    * Pose::translation(0.0, 0.0, s * length_m),
                                ..prim(Shape::Sphere {
                                    radius_m: *radius_m,
                                })
                            });
                        }
                    }
                    VisualGeometry::Mesh { uri, scale } => {
                        let file: Arc<MeshFile> = cache
                            .load(&resolver, &v.link, uri)
                            .map_err(|source| PoseError::Robot { arm: name, source })?;
                        let mut ids = Vec::with_capacity(file.parts.len());
                        for (i, part) in file.parts.iter().enumerate() {
                            let key = format!("{}#{i}", file.path.display());
                            let id = ctx.add_mesh_once(&key, || TriangleMesh {
                                positions: part.positions.clone(),
                                triangles: part.triangles.clone(),
                            })?;
                            ids.push((id, part.rgba));
                        }
                        triangles += file.triangle_count();
                        for (id, part_rgba) in ids {
                            out.push(Placed {
                                frame: v.frame,
                                frame_from_visual: v.frame_from_visual,
                                shape: Shape::Mesh {
                                    mesh: id,
                                    scale: Vector3::from(*scale),
                                },
                                colour: colour_of(v.rgba, part_rgba),
                            });
                        }
                    }
                }
            }
        }
        Ok(RigGeometry {
            gripper: [gripper_frames(&rig.left), gripper_frames(&rig.right)],
            arms,
            triangles,
        })
    }

    /// Triangles of the meshes drawn per frame (both arms).
    pub fn triangles(&self) -> usize {
        self.triangles
    }

    /// Does `label` belong to a link that moves with its arm's gripper (the TCP's body or below)?
    pub fn is_gripper(&self, label: u32) -> bool {
        match (side_of(label), frame_of(label)) {
            (Some(side), Some(frame)) => self.gripper[arm_index(side)]
                .get(frame)
                .copied()
                .unwrap_or(false),
            _ => false,
        }
    }

    fn posed(
        &self,
        rig: &Rig,
        q: [&[f64]; 2],
        mut each: impl FnMut(Side, &Placed, nalgebra::Isometry3<f64>),
    ) -> Result<(), PoseError> {
        for side in Side::BOTH {
            let arm = rig.arm(side);
            let mut data = RobotData::new(&arm.model);
            forward_kinematics(&arm.model, &mut data, q[arm_index(side)]).map_err(|source| {
                PoseError::Robot {
                    arm: side.name(),
                    source,
                }
            })?;
            for v in &self.arms[arm_index(side)] {
                let base_from_frame = data.frame_poses()[v.frame];
                let pose = arm.world_from_base * base_from_frame * v.frame_from_visual;
                each(side, v, to_isometry(&pose));
            }
        }
        Ok(())
    }

    /// The labelled parts of both arms at joint states `q` (left, right; each arm model's full `q`).
    pub fn parts(&self, rig: &Rig, q: [&[f64]; 2]) -> Result<Vec<GeometryPart>, PoseError> {
        let mut out = Vec::with_capacity(self.arms[0].len() + self.arms[1].len());
        self.posed(rig, q, |side, v, pose| {
            out.push(GeometryPart {
                primitive: Primitive {
                    shape: v.shape.clone(),
                    world_from_shape: pose,
                    colour: v.colour,
                },
                label: label_of(side, v.frame),
            })
        })?;
        Ok(out)
    }

    /// Both arms as coloured primitives of a shaded scene, at `q`.
    pub fn primitives(&self, rig: &Rig, q: [&[f64]; 2]) -> Result<Vec<Primitive>, PoseError> {
        Ok(self
            .parts(rig, q)?
            .into_iter()
            .map(|p| p.primitive)
            .collect())
    }
}

/// `camera` placed where it is at joint states `q`: a camera mounted on an arm moves with that arm's
/// TCP ([`Camera::placed`]); a fixed camera is itself.
pub fn placed_camera(camera: &Camera, rig: &Rig, q: [&[f64]; 2]) -> Result<Camera, PoseError> {
    let Some(m) = &camera.mount else {
        return Ok(camera.clone());
    };
    let side = match m.arm.as_str() {
        "left" => Side::Left,
        "right" => Side::Right,
        other => {
            return Err(PoseError::Mount {
                camera: camera.name.clone(),
                arm: other.to_string(),
            })
        }
    };
    let arm = rig.arm(side);
    let mut data = RobotData::new(&arm.model);
    let world_from_tcp = arm
        .world_from_tcp(&mut data, q[arm_index(side)])
        .map_err(|source| PoseError::Robot {
            arm: side.name(),
            source,
        })?;
    Ok(camera.placed(&to_isometry(&world_from_tcp)))
}

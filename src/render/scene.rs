//! Scene description for the shaded mode (and the primitives the skeleton is made of): posed shapes
//! with a colour, directional and point lights, and an ambient term. Shapes are centred on their frame
//! (URDF convention): boxes span `±size/2`, cylinders lie along z over `±length/2`, planes lie in z = 0
//! with their normal along +z (drawn from both sides), trays are an open box (floor at `z = −size.z/2`),
//! meshes are a [`MeshId`] added to the context ([`super::RenderContext::add_mesh`]), scaled per axis
//! in their own frame.

use nalgebra::{Isometry3, Matrix4, Translation3, Vector3};

use super::mesh::MeshKind;
use super::{isometry_is_finite, RenderError, Result};

/// A triangle mesh added to one [`super::RenderContext`] (valid in that context only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MeshId {
    pub(crate) context: u64,
    pub(crate) index: u32,
}

/// A primitive's geometry, metres.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Box with full edge lengths along x, y, z.
    Box {
        /// Edge lengths.
        size_m: Vector3<f64>,
    },
    /// Sphere.
    Sphere {
        /// Radius.
        radius_m: f64,
    },
    /// Capped cylinder along z.
    Cylinder {
        /// Radius.
        radius_m: f64,
        /// Length along z.
        length_m: f64,
    },
    /// Rectangle in the frame's z = 0 plane (e.g. a table top or the floor).
    Plane {
        /// Edge lengths along x and y.
        size_m: [f64; 2],
    },
    /// Open box: a floor and four walls of thickness `wall_m` inside the outer size `size_m`.
    Tray {
        /// Outer edge lengths.
        size_m: Vector3<f64>,
        /// Wall and floor thickness.
        wall_m: f64,
    },
    /// A mesh added to the context, its vertices scaled per axis in its own frame.
    Mesh {
        /// The mesh.
        mesh: MeshId,
        /// Scale along x, y, z (a negative value mirrors).
        scale: Vector3<f64>,
    },
}

/// One coloured, posed shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    /// Geometry.
    pub shape: Shape,
    /// Pose of the shape's frame in the world.
    pub world_from_shape: Isometry3<f64>,
    /// Base colour, sRGB bytes.
    pub colour: [u8; 3],
}

/// A light for Lambert shading (no attenuation, no shadows).
#[derive(Debug, Clone, PartialEq)]
pub enum Light {
    /// Parallel light travelling along `direction_in_world`.
    Directional {
        /// Direction the light travels (need not be unit length).
        direction_in_world: Vector3<f64>,
        /// RGB intensity (1.0 = full colour at normal incidence).
        intensity: [f64; 3],
    },
    /// Point light at a world position.
    Point {
        /// Position.
        position_in_world: Vector3<f64>,
        /// RGB intensity.
        intensity: [f64; 3],
    },
}

/// What the shaded mode draws.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Shapes.
    pub primitives: Vec<Primitive>,
    /// At most [`Scene::MAX_LIGHTS`] lights.
    pub lights: Vec<Light>,
    /// Ambient RGB intensity added to every surface.
    pub ambient: [f64; 3],
    /// Background colour, sRGB bytes.
    pub background: [u8; 3],
}

impl Scene {
    /// Lights the shader supports.
    pub const MAX_LIGHTS: usize = 4;

    /// Two directional lights from above and a weak ambient term: a reasonable default rig.
    pub fn default_lights() -> (Vec<Light>, [f64; 3]) {
        (
            vec![
                Light::Directional {
                    direction_in_world: Vector3::new(-0.3, -0.2, -1.0),
                    intensity: [0.75, 0.75, 0.75],
                },
                Light::Directional {
                    direction_in_world: Vector3::new(0.5, 0.6, -0.4),
                    intensity: [0.3, 0.3, 0.3],
                },
            ],
            [0.2, 0.2, 0.2],
        )
    }
}

/// A mesh instance: which mesh (a [`MeshKind`] index or an added mesh), its model matrix (world from
/// mesh), colour, texture flag.
#[derive(Debug, Clone)]
pub(crate) struct MeshInstance {
    pub mesh: u32,
    pub world_from_mesh: Matrix4<f64>,
    pub colour: [u8; 3],
    pub textured: bool,
}

fn check_positive(what: &dyn Fn() -> String, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite() && *v > 0.0) {
        Ok(())
    } else {
        Err(RenderError::Geometry {
            what: what(),
            reason: format!("sizes must be finite and > 0, got {values:?}"),
        })
    }
}

fn scaled(pose: &Isometry3<f64>, s: Vector3<f64>) -> Matrix4<f64> {
    pose.to_homogeneous() * Matrix4::new_nonuniform_scaling(&s)
}

/// Expand one primitive into unit-mesh instances (a tray becomes five boxes).
pub(crate) fn push_instances(
    index: usize,
    primitive: &Primitive,
    textured: bool,
    context: u64,
    out: &mut Vec<MeshInstance>,
) -> Result<()> {
    let what = || format!("primitive {index} ({:?})", primitive.shape);
    if !isometry_is_finite(&primitive.world_from_shape) {
        return Err(RenderError::Geometry {
            what: what(),
            reason: "world_from_shape is not finite".into(),
        });
    }
    let pose = &primitive.world_from_shape;
    let mut push = |kind: MeshKind, world_from_mesh| {
        out.push(MeshInstance {
            mesh: kind as u32,
            world_from_mesh,
            colour: primitive.colour,
            textured,
        })
    };
    match &primitive.shape {
        Shape::Sphere { radius_m } => {
            check_positive(&what, &[*radius_m])?;
            push(MeshKind::Sphere, scaled(pose, Vector3::repeat(*radius_m)));
        }
        Shape::Cylinder { radius_m, length_m } => {
            check_positive(&what, &[*radius_m, *length_m])?;
            push(
                MeshKind::Cylinder,
                scaled(pose, Vector3::new(*radius_m, *radius_m, *length_m)),
            );
        }
        Shape::Box { size_m } => {
            check_positive(&what, size_m.as_slice())?;
            push(MeshKind::Cube, scaled(pose, *size_m));
        }
        Shape::Plane { size_m } => {
            check_positive(&what, size_m)?;
            push(
                MeshKind::Plane,
                scaled(pose, Vector3::new(size_m[0], size_m[1], 1.0)),
            );
        }
        Shape::Tray { size_m, wall_m } => {
            check_positive(&what, &[size_m.x, size_m.y, size_m.z, *wall_m])?;
            if 2.0 * wall_m >= size_m.x.min(size_m.y) || *wall_m >= size_m.z {
                return Err(RenderError::Geometry {
                    what: what(),
                    reason: "walls thicker than the tray".into(),
                });
            }
            let (sx, sy, sz, w) = (size_m.x, size_m.y, size_m.z, *wall_m);
            let parts = [
                // floor
                (
                    Vector3::new(0.0, 0.0, -0.5 * sz + 0.5 * w),
                    Vector3::new(sx, sy, w),
                ),
                // walls at ±x (full depth) and ±y (between them)
                (
                    Vector3::new(0.5 * (sx - w), 0.0, 0.0),
                    Vector3::new(w, sy, sz),
                ),
                (
                    Vector3::new(-0.5 * (sx - w), 0.0, 0.0),
                    Vector3::new(w, sy, sz),
                ),
                (
                    Vector3::new(0.0, 0.5 * (sy - w), 0.0),
                    Vector3::new(sx - 2.0 * w, w, sz),
                ),
                (
                    Vector3::new(0.0, -0.5 * (sy - w), 0.0),
                    Vector3::new(sx - 2.0 * w, w, sz),
                ),
            ];
            for (centre, size) in parts {
                push(
                    MeshKind::Cube,
                    scaled(&(pose * Translation3::from(centre)), size),
                );
            }
        }
        Shape::Mesh { mesh, scale } => {
            if !scale.iter().all(|v| v.is_finite() && *v != 0.0) {
                return Err(RenderError::Geometry {
                    what: what(),
                    reason: format!("scale {:?} must be finite and non-zero", scale.as_slice()),
                });
            }
            if mesh.context != context {
                return Err(RenderError::Geometry {
                    what: what(),
                    reason: "the mesh was added to another render context".into(),
                });
            }
            out.push(MeshInstance {
                mesh: mesh.index,
                world_from_mesh: scaled(pose, *scale),
                colour: primitive.colour,
                textured,
            });
        }
    }
    Ok(())
}

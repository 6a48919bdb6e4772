//! Skeleton pose geometry (ROPA §III-B, after GENIMA): per arm, a sphere at every joint origin posed by
//! the full joint frame (z = joint axis), cylinders between consecutive joint origins, a gripper sphere
//! and two finger boxes at the real opening, in one of three styles (the paper's ablation):
//!
//! - `ropa`: GENIMA striped texture on the joint and gripper spheres, one colour per joint, link
//!   colour per arm (left and right differ), gripper sphere colour by open/closed;
//! - `openpose`: OpenPose-like — each limb its own saturated colour from OpenPose's limb palette
//!   (left arm the first half, right arm the second), smaller untextured keypoint spheres in the colour of
//!   the limb leaving them, no texture;
//! - `white`: the same geometry as `ropa`, everything plain white, no texture (low contrast).
//!
//! Gripper geometry, in the TCP frame (z approach, y opening): finger boxes span
//! `z ∈ [tip − L, tip]`, their inner faces at `y = ±opening/2`; a palm bar joins them behind the
//! fingers; the gripper sphere sits behind the palm and the last link runs from the last joint to it.

use std::fmt;
use std::str::FromStr;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::scene::{Primitive, Shape};
use super::{isometry_is_finite, RenderError, Result};

/// Which arm of the bimanual rig (selects the link colour).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ArmSide {
    /// The left arm.
    Left,
    /// The right arm.
    Right,
}

/// One arm at one joint state, at the geometry level. All poses `world_from_x`, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSkeleton {
    /// Left or right arm.
    pub side: ArmSide,
    /// Frame of each revolute joint along the chain, base to wrist, **z along the joint axis**
    /// (the bridge from the robot model passes frames whose z is the axis).
    pub joints: Vec<Isometry3<f64>>,
    /// Tool centre point between the finger pads: z along the approach direction, y along the finger
    /// opening direction.
    pub tcp: Isometry3<f64>,
    /// Distance between the finger pads, 0 (closed) ..= [`GripperGeometry::max_opening_m`].
    pub gripper_opening_m: f64,
    /// Selects the gripper sphere colour (closed or open).
    pub gripper_closed: bool,
}

/// Skeleton ablation style (the paper's Fig. 3 and Table III).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SkeletonStyle {
    /// Striped GENIMA spheres, a colour per joint (the method).
    #[default]
    Ropa,
    /// OpenPose-like coloured limbs and keypoints, no texture.
    OpenPose,
    /// Everything plain white.
    White,
}

impl FromStr for SkeletonStyle {
    type Err = RenderError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "ropa" => Ok(Self::Ropa),
            "openpose" => Ok(Self::OpenPose),
            "white" => Ok(Self::White),
            other => Err(RenderError::Geometry {
                what: format!("skeleton style `{other}`"),
                reason: "expected ropa, openpose or white".into(),
            }),
        }
    }
}

impl fmt::Display for SkeletonStyle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Ropa => "ropa",
            Self::OpenPose => "openpose",
            Self::White => "white",
        })
    }
}

/// Gripper drawing dimensions (defaults approximate a Robotiq 2F-85 at skeleton scale).
#[derive(Debug, Clone, PartialEq)]
pub struct GripperGeometry {
    /// Largest opening (stroke), metres.
    pub max_opening_m: f64,
    /// Finger length along z, metres.
    pub finger_length_m: f64,
    /// How far the fingertips reach past the TCP along z, metres.
    pub finger_tip_beyond_tcp_m: f64,
    /// Finger width along x, metres.
    pub finger_width_m: f64,
    /// Finger thickness along y, metres.
    pub finger_thickness_m: f64,
    /// Palm bar thickness along z, metres.
    pub palm_thickness_m: f64,
}

impl Default for GripperGeometry {
    fn default() -> Self {
        Self {
            max_opening_m: 0.085,
            finger_length_m: 0.05,
            finger_tip_beyond_tcp_m: 0.015,
            finger_width_m: 0.02,
            finger_thickness_m: 0.01,
            palm_thickness_m: 0.012,
        }
    }
}

/// Colours (sRGB bytes) of the `ropa` style.
#[derive(Debug, Clone, PartialEq)]
pub struct Palette {
    /// Joint sphere colours by joint index along the chain (cycled if the chain is longer).
    pub joints: Vec<[u8; 3]>,
    /// Link (cylinder) and finger colour of the left and right arm.
    pub links: [[u8; 3]; 2],
    /// Gripper sphere colour when open.
    pub gripper_open: [u8; 3],
    /// Gripper sphere colour when closed.
    pub gripper_closed: [u8; 3],
}

impl Default for Palette {
    fn default() -> Self {
        Self {
            // GENIMA's five, then orange and pink
            joints: vec![
                [255, 0, 0],
                [71, 240, 62],
                [218, 120, 240],
                [8, 239, 235],
                [255, 255, 0],
                [255, 140, 0],
                [255, 20, 147],
            ],
            links: [[170, 200, 255], [255, 205, 150]],
            gripper_open: [0, 90, 255],
            gripper_closed: [255, 255, 255],
        }
    }
}

/// OpenPose's limb colours (its 18-limb body palette), used by the `openpose` style.
pub const OPENPOSE_LIMB_COLOURS: [[u8; 3]; 18] = [
    [255, 0, 0],
    [255, 85, 0],
    [255, 170, 0],
    [255, 255, 0],
    [170, 255, 0],
    [85, 255, 0],
    [0, 255, 0],
    [0, 255, 85],
    [0, 255, 170],
    [0, 255, 255],
    [0, 170, 255],
    [0, 85, 255],
    [0, 0, 255],
    [85, 0, 255],
    [170, 0, 255],
    [255, 0, 255],
    [255, 0, 170],
    [255, 0, 85],
];

/// Everything that shapes a skeleton image besides the arms and the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonOptions {
    /// Ablation style.
    pub style: SkeletonStyle,
    /// Background colour (sRGB bytes), black by default.
    pub background: [u8; 3],
    /// Joint sphere radius, metres.
    pub joint_radius_m: f64,
    /// Link cylinder radius, metres.
    pub link_radius_m: f64,
    /// Gripper sphere radius, metres.
    pub gripper_sphere_radius_m: f64,
    /// Keypoint radius relative to `joint_radius_m` in the `openpose` style.
    pub openpose_keypoint_scale: f64,
    /// Gripper dimensions.
    pub gripper: GripperGeometry,
    /// Colours of the `ropa` style.
    pub palette: Palette,
}

impl Default for SkeletonOptions {
    fn default() -> Self {
        Self {
            style: SkeletonStyle::Ropa,
            background: [0, 0, 0],
            joint_radius_m: 0.04,
            link_radius_m: 0.015,
            gripper_sphere_radius_m: 0.03,
            openpose_keypoint_scale: 0.6,
            gripper: GripperGeometry::default(),
            palette: Palette::default(),
        }
    }
}

impl SkeletonOptions {
    fn validate(&self) -> Result<()> {
        let g = &self.gripper;
        for (what, value) in [
            ("joint_radius_m", self.joint_radius_m),
            ("link_radius_m", self.link_radius_m),
            ("gripper_sphere_radius_m", self.gripper_sphere_radius_m),
            ("openpose_keypoint_scale", self.openpose_keypoint_scale),
            ("gripper.max_opening_m", g.max_opening_m),
            ("gripper.finger_length_m", g.finger_length_m),
            ("gripper.finger_width_m", g.finger_width_m),
            ("gripper.finger_thickness_m", g.finger_thickness_m),
            ("gripper.palm_thickness_m", g.palm_thickness_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(RenderError::Geometry {
                    what: format!("skeleton option {what} = {value}"),
                    reason: "must be finite and > 0".into(),
                });
            }
        }
        if !g.finger_tip_beyond_tcp_m.is_finite() {
            return Err(RenderError::Geometry {
                what: "skeleton option gripper.finger_tip_beyond_tcp_m".into(),
                reason: "must be finite".into(),
            });
        }
        if self.palette.joints.is_empty() {
            return Err(RenderError::Geometry {
                what: "skeleton option palette.joints".into(),
                reason: "needs at least one colour".into(),
            });
        }
        Ok(())
    }
}

/// A primitive drawn unlit, and whether it carries the GENIMA stripe texture (spheres only: the
/// texture's u comes from the unit sphere's local x).
#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonPart {
    /// Shape, pose and colour.
    pub primitive: Primitive,
    /// Multiply the colour by the stripe texture.
    pub textured: bool,
}

/// Pose of a cylinder of length |b − a| centred between `a` and `b`, z along `b − a`; `None` when the
/// points coincide.
pub fn cylinder_between(a: &Point3<f64>, b: &Point3<f64>) -> Option<(Isometry3<f64>, f64)> {
    let d = b - a;
    let length = d.norm();
    if length < 1e-9 {
        return None;
    }
    let rotation = UnitQuaternion::rotation_between(&Vector3::z(), &d).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let centre = a + d * 0.5;
    Some((
        Isometry3::from_parts(Translation3::from(centre.coords), rotation),
        length,
    ))
}

/// Validate the arms and build the skeleton parts (in drawing order).
pub fn skeleton_parts(
    arms: &[ArmSkeleton],
    options: &SkeletonOptions,
) -> Result<Vec<SkeletonPart>> {
    build_skeleton(arms, options)
}

pub(crate) fn build_skeleton(
    arms: &[ArmSkeleton],
    options: &SkeletonOptions,
) -> Result<Vec<SkeletonPart>> {
    options.validate()?;
    let mut parts = Vec::new();
    let white = [255, 255, 255];
    for (arm_index, arm) in arms.iter().enumerate() {
        if arm.joints.is_empty() {
            return Err(RenderError::Geometry {
                what: format!("arm {arm_index} joints"),
                reason: "empty chain".into(),
            });
        }
        for (j, pose) in arm.joints.iter().enumerate() {
            if !isometry_is_finite(pose) {
                return Err(RenderError::Geometry {
                    what: format!("arm {arm_index} joint {j} pose"),
                    reason: "not finite".into(),
                });
            }
        }
        if !isometry_is_finite(&arm.tcp) {
            return Err(RenderError::Geometry {
                what: format!("arm {arm_index} tcp pose"),
                reason: "not finite".into(),
            });
        }
        let g = &options.gripper;
        let opening = arm.gripper_opening_m;
        if !(opening.is_finite() && (-1e-6..=g.max_opening_m + 1e-3).contains(&opening)) {
            return Err(RenderError::GripperOpening {
                arm: arm_index,
                value: opening,
                max: g.max_opening_m,
            });
        }
        let opening = opening.clamp(0.0, g.max_opening_m);
        let side = match arm.side {
            ArmSide::Left => 0,
            ArmSide::Right => 1,
        };
        let style = options.style;
        let link_colour = match style {
            SkeletonStyle::White => white,
            _ => options.palette.links[side],
        };
        let gripper_colour = match style {
            SkeletonStyle::White => white,
            _ if arm.gripper_closed => options.palette.gripper_closed,
            _ => options.palette.gripper_open,
        };
        let limb_colour = |limb: usize| OPENPOSE_LIMB_COLOURS[(side * 9 + limb) % 18];

        // Gripper points in the TCP frame.
        let fingers_back_z = g.finger_tip_beyond_tcp_m - g.finger_length_m;
        let palm_z = fingers_back_z - 0.5 * g.palm_thickness_m;
        let sphere_z = fingers_back_z - g.palm_thickness_m - options.gripper_sphere_radius_m;
        let gripper_centre = arm.tcp * Point3::new(0.0, 0.0, sphere_z);

        // Joint spheres.
        let keypoint_radius = options.joint_radius_m * options.openpose_keypoint_scale;
        for (j, pose) in arm.joints.iter().enumerate() {
            let (colour, radius, textured) = match style {
                SkeletonStyle::Ropa => (
                    options.palette.joints[j % options.palette.joints.len()],
                    options.joint_radius_m,
                    true,
                ),
                SkeletonStyle::White => (white, options.joint_radius_m, false),
                SkeletonStyle::OpenPose => (limb_colour(j), keypoint_radius, false),
            };
            parts.push(SkeletonPart {
                primitive: Primitive {
                    shape: Shape::Sphere { radius_m: radius },
                    world_from_shape: *pose,
                    colour,
                },
                textured,
            });
        }
        // Gripper sphere, posed by the tool frame so its stripes show the wrist rotation.
        let (radius, textured) = match style {
            SkeletonStyle::Ropa => (options.gripper_sphere_radius_m, true),
            SkeletonStyle::White => (options.gripper_sphere_radius_m, false),
            SkeletonStyle::OpenPose => (
                options.gripper_sphere_radius_m * options.openpose_keypoint_scale,
                false,
            ),
        };
        parts.push(SkeletonPart {
            primitive: Primitive {
                shape: Shape::Sphere { radius_m: radius },
                world_from_shape: Isometry3::from_parts(
                    Translation3::from(gripper_centre.coords),
                    arm.tcp.rotation,
                ),
                colour: gripper_colour,
            },
            textured,
        });
        // Links: consecutive joint origins, then the last joint to the gripper sphere.
        let mut points: Vec<Point3<f64>> = arm
            .joints
            .iter()
            .map(|p| Point3::from(p.translation.vector))
            .collect();
        points.push(gripper_centre);
        for (limb, pair) in points.windows(2).enumerate() {
            if let Some((pose, length)) = cylinder_between(&pair[0], &pair[1]) {
                let colour = match style {
                    SkeletonStyle::OpenPose => limb_colour(limb),
                    _ => link_colour,
                };
                parts.push(SkeletonPart {
                    primitive: Primitive {
                        shape: Shape::Cylinder {
                            radius_m: options.link_radius_m,
                            length_m: length,
                        },
                        world_from_shape: pose,
                        colour,
                    },
                    textured: false,
                });
            }
        }
        // Palm bar and fingers.
        let finger_colour = match style {
            SkeletonStyle::OpenPose => limb_colour(points.len() - 1),
            _ => link_colour,
        };
        let boxes = [
            (
                Vector3::new(0.0, 0.0, palm_z),
                Vector3::new(
                    g.finger_width_m,
                    opening + 2.0 * g.finger_thickness_m,
                    g.palm_thickness_m,
                ),
            ),
            (
                Vector3::new(
                    0.0,
                    0.5 * (opening + g.finger_thickness_m),
                    fingers_back_z + 0.5 * g.finger_length_m,
                ),
                Vector3::new(g.finger_width_m, g.finger_thickness_m, g.finger_length_m),
            ),
            (
                Vector3::new(
                    0.0,
                    -0.5 * (opening + g.finger_thickness_m),
                    fingers_back_z + 0.5 * g.finger_length_m,
                ),
                Vector3::new(g.finger_width_m, g.finger_thickness_m, g.finger_length_m),
            ),
        ];
        for (centre_in_tcp, size_m) in boxes {
            parts.push(SkeletonPart {
                primitive: Primitive {
                    shape: Shape::Box { size_m },
                    world_from_shape: arm.tcp * Translation3::from(centre_in_tcp),
                    colour: finger_colour,
                },
                textured: false,
            });
        }
    }
    Ok(parts)
}

/// The skeleton as plain primitives (no texture), e.g. to draw the robot in the shaded scene mode.
pub fn skeleton_primitives(
    arms: &[ArmSkeleton],
    options: &SkeletonOptions,
) -> Result<Vec<Primitive>> {
    Ok(build_skeleton(arms, options)?
        .into_iter()
        .map(|part| part.primitive)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> ArmSkeleton {
        ArmSkeleton {
            side: ArmSide::Left,
            joints: vec![
                Isometry3::translation(0.0, 0.0, 0.1),
                Isometry3::translation(0.0, 0.0, 0.1),
                Isometry3::translation(0.3, 0.0, 0.1),
            ],
            tcp: Isometry3::translation(0.3, 0.0, 0.4),
            gripper_opening_m: 0.04,
            gripper_closed: false,
        }
    }

    #[test]
    fn parts_per_arm_and_coincident_joints_skip_their_link() {
        let parts = build_skeleton(&[arm()], &SkeletonOptions::default()).unwrap_or_default();
        // 3 joint spheres + gripper sphere + 2 links (one pair coincides) + 3 boxes
        assert_eq!(parts.len(), 3 + 1 + 2 + 3);
        assert_eq!(parts.iter().filter(|p| p.textured).count(), 4);
    }

    #[test]
    fn finger_inner_faces_are_at_the_opening() {
        let a = arm();
        let parts = build_skeleton(std::slice::from_ref(&a), &SkeletonOptions::default())
            .unwrap_or_default();
        let fingers: Vec<&SkeletonPart> = parts.iter().rev().take(2).collect();
        let mut inner = Vec::new();
        for f in fingers {
            if let Shape::Box { size_m } = f.primitive.shape {
                let c = a.tcp.inverse() * f.primitive.world_from_shape;
                inner.push(c.translation.y.abs() - 0.5 * size_m.y);
            }
        }
        assert_eq!(inner.len(), 2);
        for gap in inner {
            assert!((gap - 0.02).abs() < 1e-12, "{gap}");
        }
    }

    #[test]
    fn bad_inputs_are_named() {
        let mut a = arm();
        a.gripper_opening_m = 0.2;
        let err = build_skeleton(&[a], &SkeletonOptions::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("gripper_opening_m"), "{err}");
        let mut a = arm();
        a.joints[1].translation.x = f64::NAN;
        let err = build_skeleton(&[a], &SkeletonOptions::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("arm 0 joint 1"), "{err}");
        assert!("purple".parse::<SkeletonStyle>().is_err());
        assert_eq!(
            "openpose".parse::<SkeletonStyle>().ok(),
            Some(SkeletonStyle::OpenPose)
        );
    }
}

//! URDF → [`RobotModel`] (immutable) and [`RobotData`] (scratch).
//!
//! Building folds fixed joints: every movable joint defines one rigid body (its child link plus all
//! links fixed to it); each link becomes a frame attached to a body (or to the base body) by a fixed
//! transform. Inertias of merged links are combined in the body frame (parallel-axis theorem).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Unit, Vector3};

use super::{pose_from_xyz_rpy, Pose, RobotError};

/// The motion a movable joint allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis, bounded by limits.
    Revolute,
    /// Rotation about the axis without limits.
    Continuous,
    /// Translation along the axis.
    Prismatic,
}

/// Limits of one independent joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit (rad or m; `-inf` for continuous joints).
    pub lower: f64,
    /// Upper position limit (rad or m; `+inf` for continuous joints).
    pub upper: f64,
    /// Velocity limit (rad/s or m/s), as given in the URDF.
    pub velocity: f64,
    /// Effort limit (N·m or N), as given in the URDF.
    pub effort: f64,
}

/// Axis of a joint, with a fast path for axis-aligned ones.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Axis {
    /// ± a coordinate axis: index and sign.
    Aligned(usize, f64),
    General(Unit<Vector3<f64>>),
}

impl Axis {
    pub(crate) fn vector(&self) -> Vector3<f64> {
        match *self {
            Axis::Aligned(k, s) => {
                let mut v = Vector3::zeros();
                v[k] = s;
                v
            }
            Axis::General(a) => a.into_inner(),
        }
    }
}

/// One movable joint and the rigid body it carries.
#[derive(Debug, Clone)]
pub(crate) struct Joint {
    pub(crate) name: String,
    pub(crate) kind: JointKind,
    /// Parent body (a joint index), `None` for the base body.
    pub(crate) parent: Option<usize>,
    /// Joint frame in the parent body frame at zero joint value (fixed joints folded in).
    pub(crate) parent_from_joint: Pose,
    pub(crate) axis: Axis,
    /// `value = multiplier · q[q_index] + offset` (1 and 0 for an independent joint).
    pub(crate) q_index: usize,
    pub(crate) multiplier: f64,
    pub(crate) offset: f64,
    /// Body inertia: mass, centre of mass and rotational inertia about the origin, in the joint frame.
    pub(crate) mass: f64,
    pub(crate) com: Vector3<f64>,
    pub(crate) inertia_origin: Matrix3<f64>,
}

/// A named frame (URDF link) rigidly attached to a body.
#[derive(Debug, Clone)]
pub(crate) struct Frame {
    pub(crate) name: String,
    /// `None`: the base body.
    pub(crate) body: Option<usize>,
    pub(crate) body_from_frame: Pose,
}

/// An immutable kinematic and dynamic model of the link tree below a base link, built from a URDF.
///
/// ```
/// use ropa::robot::{RobotModel, RobotData, frame_pose};
/// let model = RobotModel::from_urdf_file("assets/robots/ur5/ur5_arm.urdf".as_ref(), None, "tool0").unwrap();
/// let mut data = RobotData::new(&model);
/// let tool0 = model.frame_index("tool0").unwrap();
/// let pose = frame_pose(&model, &mut data, &[0.0; 6], tool0).unwrap();
/// // check value from the ros-industrial UR5 description
/// assert!((pose.translation.vector - nalgebra::Vector3::new(0.81725, 0.19145, -0.005491)).norm() < 1e-9);
/// ```
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub(crate) name: String,
    pub(crate) path: PathBuf,
    pub(crate) base: String,
    pub(crate) joints: Vec<Joint>,
    pub(crate) frames: Vec<Frame>,
    pub(crate) q_names: Vec<String>,
    pub(crate) q_kinds: Vec<JointKind>,
    pub(crate) limits: Vec<JointLimits>,
    /// For each body, its ancestor joints from the base to itself (inclusive).
    pub(crate) ancestors: Vec<Vec<usize>>,
    /// Default tip frame (IK target) and the independent joints that move it, base to tip.
    pub(crate) tip: usize,
    pub(crate) tip_q: Vec<usize>,
    frame_lookup: HashMap<String, usize>,
    /// The links' `<visual>` elements, in frame order.
    pub(crate) visuals: Vec<super::visual::Visual>,
}

impl RobotModel {
    /// Read a URDF file and build the model of the tree below `base` (the URDF root when `None`),
    /// with `tip` as the default IK frame.
    pub fn from_urdf_file(path: &Path, base: Option<&str>, tip: &str) -> Result<Self, RobotError> {
        let io = |source| RobotError::Io {
            path: path.to_path_buf(),
            source,
        };
        let len = std::fs::metadata(path).map_err(io)?.len();
        if len > MAX_URDF_BYTES as u64 {
            return Err(RobotError::Parse {
                path: path.to_path_buf(),
                reason: format!("{len} bytes: larger than a URDF can be ({MAX_URDF_BYTES} bytes)"),
            });
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        Self::from_urdf_str(&text, path, base, tip)
    }

    /// Build the model from URDF text; `path` is used in error messages only.
    pub fn from_urdf_str(
        text: &str,
        path: &Path,
        base: Option<&str>,
        tip: &str,
    ) -> Result<Self, RobotError> {
        check_xml_shape(text).map_err(|reason| RobotError::Parse {
            path: path.to_path_buf(),
            reason,
        })?;
        let urdf = urdf_rs::read_from_string(text).map_err(|e| RobotError::Parse {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        check_finite(&urdf, path)?;
        build(&urdf, path, base, tip)
    }

    /// The robot's name in the URDF.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The URDF file the model came from.
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// The base link: all poses are in its frame.
    pub fn base_link(&self) -> &str {
        &self.base
    }
    /// Number of independent joints (length of `q`).
    pub fn nq(&self) -> usize {
        self.q_names.len()
    }
    /// Names of the independent joints, in `q` order.
    pub fn joint_names(&self) -> &[String] {
        &self.q_names
    }
    /// Kinds of the independent joints, in `q` order.
    pub fn joint_kinds(&self) -> &[JointKind] {
        &self.q_kinds
    }
    /// Limits of the independent joints, in `q` order.
    pub fn limits(&self) -> &[JointLimits] {
        &self.limits
    }
    /// Index in `q` of an independent joint.
    pub fn joint_index(&self, name: &str) -> Result<usize, RobotError> {
        self.q_names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| RobotError::UnknownJoint {
                path: self.path.clone(),
                name: name.to_string(),
                known: self.q_names.join(", "),
            })
    }
    /// Number of frames (one per URDF link of the tree).
    pub fn nframes(&self) -> usize {
        self.frames.len()
    }
    /// Frame names, in frame-index order (the base link first).
    pub fn frame_names(&self) -> impl Iterator<Item = &str> {
        self.frames.iter().map(|f| f.name.as_str())
    }
    /// Name of frame `index`.
    pub fn frame_name(&self, index: usize) -> Option<&str> {
        self.frames.get(index).map(|f| f.name.as_str())
    }
    /// Index of a frame by link name, or an error listing the known frames.
    pub fn frame_index(&self, name: &str) -> Result<usize, RobotError> {
        self.frame_lookup
            .get(name)
            .copied()
            .ok_or_else(|| RobotError::UnknownFrame {
                path: self.path.clone(),
                name: name.to_string(),
                known: self
                    .frames
                    .iter()
                    .map(|f| f.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
    /// The default tip frame (IK target).
    pub fn tip_frame(&self) -> usize {
        self.tip
    }
    /// Independent joints that move the tip frame, from base to tip (the IK chain).
    pub fn chain_joints(&self) -> &[usize] {
        &self.tip_q
    }
    /// Independent joints that move `frame`, from base to frame.
    pub fn joints_moving(&self, frame: usize) -> Vec<usize> {
        let mut out = Vec::new();
        if let Some(Some(body)) = self.frames.get(frame).map(|f| f.body) {
            for &j in &self.ancestors[body] {
                let qi = self.joints[j].q_index;
                if !out.contains(&qi) {
                    out.push(qi);
                }
            }
        }
        out
    }
    /// The `<visual>` elements of the links below the base, in frame order (resolve and read their
    /// meshes with [`super::visual::MeshResolver`] and [`super::visual::MeshCache`]).
    pub fn visuals(&self) -> &[super::visual::Visual] {
        &self.visuals
    }
    /// Total mass of the model (kg).
    pub fn total_mass(&self) -> f64 {
        self.joints.iter().map(|j| j.mass).sum()
    }
    /// A neutral configuration: 0 clamped into each joint's limits.
    pub fn neutral(&self) -> Vec<f64> {
        self.limits
            .iter()
            .map(|l| 0.0_f64.clamp(l.lower, l.upper))
            .collect()
    }

    /// Check that `q` has `nq` finite values; `what` names the input in errors.
    pub fn check_q(&self, what: &str, q: &[f64]) -> Result<(), RobotError> {
        if q.len() != self.nq() {
            return Err(RobotError::WrongLength {
                what: what.to_string(),
                got: q.len(),
                expected: self.nq(),
                names: self.q_names.join(", "),
            });
        }
        for (value, name) in q.iter().zip(&self.q_names) {
            if !value.is_finite() {
                return Err(RobotError::NotFinite {
                    what: what.to_string(),
                    joint: name.clone(),
                    value: *value,
                });
            }
        }
        Ok(())
    }

    /// Check that every value of `q` is within its joint's limits (plus `tolerance`).
    pub fn check_limits(&self, what: &str, q: &[f64], tolerance: f64) -> Result<(), RobotError> {
        self.check_q(what, q)?;
        for ((value, name), l) in q.iter().zip(&self.q_names).zip(&self.limits) {
            if *value < l.lower - tolerance || *value > l.upper + tolerance {
                return Err(RobotError::OutOfLimits {
                    what: what.to_string(),
                    joint: name.clone(),
                    value: *value,
                    lower: l.lower,
                    upper: l.upper,
                });
            }
        }
        Ok(())
    }
}

/// Scratch space for the algorithms: one per thread, sized for one model.
#[derive(Debug, Clone)]
pub struct RobotData {
    /// Value of every movable joint (mimic joints included).
    pub(crate) joint_value: Vec<f64>,
    /// `parent_from_body` per joint, at the current configuration.
    pub(crate) parent_from_body: Vec<Pose>,
    /// `base_from_body` per joint.
    pub(crate) base_from_body: Vec<Pose>,
    /// `base_from_frame` per frame (filled by [`super::forward_kinematics`]).
    pub(crate) base_from_frame: Vec<Pose>,
    /// RNEA spatial velocity, acceleration and force per body, `[angular; linear]`, body frame.
    pub(crate) v: Vec<[Vector3<f64>; 2]>,
    pub(crate) a: Vec<[Vector3<f64>; 2]>,
    pub(crate) f: Vec<[Vector3<f64>; 2]>,
    /// Per-joint velocity and acceleration (mimic joints included).
    pub(crate) joint_v: Vec<f64>,
    pub(crate) joint_a: Vec<f64>,
    /// IK scratch: Jacobian columns of the chain, and the chain configuration.
    pub(crate) jac_cols: Vec<nalgebra::Vector6<f64>>,
    pub(crate) q_work: Vec<f64>,
    pub(crate) q_trial: Vec<f64>,
    /// IK scratch: joints held on a limit in the current LM step.
    pub(crate) q_locked: Vec<bool>,
    /// IK scratch of redundant chains: the best converged answer, the null-space step (and the last
    /// accepted one) and the joints it leaves on their limits.
    pub(crate) q_best: Vec<f64>,
    pub(crate) q_step: Vec<f64>,
    pub(crate) q_step_previous: Vec<f64>,
    pub(crate) null_locked: Vec<bool>,
}

impl RobotData {
    /// Allocate the scratch for `model`.
    pub fn new(model: &RobotModel) -> Self {
        let nj = model.joints.len();
        let zero = [Vector3::zeros(); 2];
        RobotData {
            joint_value: vec![0.0; nj],
            parent_from_body: vec![Pose::identity(); nj],
            base_from_body: vec![Pose::identity(); nj],
            base_from_frame: vec![Pose::identity(); model.frames.len()],
            v: vec![zero; nj],
            a: vec![zero; nj],
            f: vec![zero; nj],
            joint_v: vec![0.0; nj],
            joint_a: vec![0.0; nj],
            jac_cols: vec![nalgebra::Vector6::zeros(); model.nq()],
            q_work: vec![0.0; model.nq()],
            q_trial: vec![0.0; model.nq()],
            q_locked: vec![false; model.nq()],
            q_best: vec![0.0; model.nq()],
            q_step: vec![0.0; model.nq()],
            q_step_previous: vec![0.0; model.nq()],
            null_locked: vec![false; model.nq()],
        }
    }

    /// Pose of frame `index` in the base frame, as of the last [`super::forward_kinematics`].
    pub fn base_from_frame(&self, index: usize) -> Option<&Pose> {
        self.base_from_frame.get(index)
    }

    /// All frame poses in the base frame, in frame-index order, as of the last
    /// [`super::forward_kinematics`].
    pub fn frame_poses(&self) -> &[Pose] {
        &self.base_from_frame
    }
}

fn invalid(path: &Path, reason: String) -> RobotError {
    RobotError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}

fn urdf_pose(p: &urdf_rs::Pose) -> Pose {
    pose_from_xyz_rpy(p.xyz.0, p.rpy.0)
}

/// Accumulated inertia of one body, about its centre of mass.
#[derive(Clone, Copy)]
struct BodyInertia {
    mass: f64,
    first_moment: Vector3<f64>,
    /// Σ (R I Rᵀ + m (|c|² 1 − c cᵀ)): rotational inertia about the body origin.
    inertia_origin: Matrix3<f64>,
}

impl BodyInertia {
    fn zero() -> Self {
        BodyInertia {
            mass: 0.0,
            first_moment: Vector3::zeros(),
            inertia_origin: Matrix3::zeros(),
        }
    }

    fn add(&mut self, body_from_inertial: &Pose, mass: f64, inertia_com: &Matrix3<f64>) {
        let r = body_from_inertial.rotation.matrix();
        let c = body_from_inertial.translation.vector;
        self.mass += mass;
        self.first_moment += mass * c;
        self.inertia_origin += r * inertia_com * r.transpose()
            + mass * (Matrix3::identity() * c.norm_squared() - c * c.transpose());
    }
}

#[allow(clippy::too_many_arguments)] // one call site: the URDF walk's accumulators
fn push_joint(
    path: &Path,
    joint: &urdf_rs::Joint,
    kind: JointKind,
    parent: Option<usize>,
    parent_from_joint: Pose,
    joints: &mut Vec<Joint>,
    urdf_limits: &mut Vec<JointLimits>,
    mimic_of: &mut Vec<Option<(String, f64, f64)>>,
) -> Result<usize, RobotError> {
    let axis = Vector3::from(joint.axis.xyz.0);
    let norm = axis.norm();
    if !norm.is_finite() || norm < 1e-9 {
        return Err(invalid(
            path,
            format!(
                "joint {:?}: axis {:?} is zero or not finite",
                joint.name, joint.axis.xyz.0
            ),
        ));
    }
    let axis = axis / norm;
    let axis = match (0..3).find(|&k| (axis[k].abs() - 1.0).abs() < 1e-12) {
        Some(k) => Axis::Aligned(k, axis[k].signum()),
        None => Axis::General(Unit::new_unchecked(axis)),
    };
    let limit = &joint.limit;
    let (lower, upper) = match kind {
        JointKind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
        _ => (limit.lower, limit.upper),
    };
    if lower.is_nan() || upper.is_nan() || lower > upper {
        return Err(invalid(
            path,
            format!(
                "joint {:?}: limits [{lower}, {upper}] are invalid",
                joint.name
            ),
        ));
    }
    let index = joints.len();
    joints.push(Joint {
        name: joint.name.clone(),
        kind,
        parent,
        parent_from_joint,
        axis,
        q_index: usize::MAX,
        multiplier: 1.0,
        offset: 0.0,
        mass: 0.0,
        com: Vector3::zeros(),
        inertia_origin: Matrix3::zeros(),
    });
    urdf_limits.push(JointLimits {
        lower,
        upper,
        velocity: limit.velocity,
        effort: limit.effort,
    });
    mimic_of.push(joint.mimic.as_ref().map(|m| {
        (
            m.joint.clone(),
            m.multiplier.unwrap_or(1.0),
            m.offset.unwrap_or(0.0),
        )
    }));
    Ok(index)
}

/// The largest URDF text ropa reads (bytes); real ones, meshes referenced by file, are far smaller.
pub const MAX_URDF_BYTES: usize = 16 << 20;
/// The deepest element nesting ropa lets the XML parser see (a URDF needs 4 or 5).
pub const MAX_URDF_DEPTH: usize = 64;

/// Refuse XML nested deeper than [`MAX_URDF_DEPTH`] or longer than [`MAX_URDF_BYTES`] before the
/// parser (which recurses per level) sees it.
fn check_xml_shape(text: &str) -> Result<(), String> {
    if text.len() > MAX_URDF_BYTES {
        return Err(format!(
            "{} bytes: larger than a URDF can be ({MAX_URDF_BYTES} bytes)",
            text.len()
        ));
    }
    let b = text.as_bytes();
    let (mut i, mut depth) = (0usize, 0usize);
    while let Some(off) = b[i..].iter().position(|&c| c == b'<') {
        let start = i + off;
        let rest = &text[start..];
        // comments, CDATA, declarations and processing instructions do not nest
        let skip_to = |end: &str| rest.find(end).map(|e| start + e + end.len());
        let next = if rest.starts_with("<!--") {
            skip_to("-->")
        } else if rest.starts_with("<![CDATA[") {
            skip_to("]]>")
        } else if rest.starts_with("<?") || rest.starts_with("<!") {
            skip_to(">")
        } else {
            // a tag: find its end outside quoted attribute values
            let mut quote = None;
            let mut end = None;
            for (k, &c) in b[start + 1..].iter().enumerate() {
                match (quote, c) {
                    (None, b'"' | b'\'') => quote = Some(c),
                    (Some(q), c) if c == q => quote = None,
                    (None, b'>') => {
                        end = Some(start + 1 + k);
                        break;
                    }
                    _ => {}
                }
            }
            end.map(|e| {
                if b[start + 1] == b'/' {
                    depth = depth.saturating_sub(1);
                } else if b[e - 1] != b'/' {
                    depth += 1;
                }
                e + 1
            })
        };
        if depth > MAX_URDF_DEPTH {
            return Err(format!(
                "elements nested more than {MAX_URDF_DEPTH} deep (at byte {start}): not a URDF"
            ));
        }
        match next {
            Some(n) => i = n,
            None => break, // unterminated: the parser reports it
        }
    }
    Ok(())
}

/// Refuse non-finite numbers anywhere in the model, naming the link or joint and the field.
fn check_finite(urdf: &urdf_rs::Robot, path: &Path) -> Result<(), RobotError> {
    let bad = |what: String| Err(invalid(path, format!("{what} is not finite")));
    let pose_ok = |p: &urdf_rs::Pose| p.xyz.iter().chain(p.rpy.iter()).all(|v| v.is_finite());
    for j in &urdf.joints {
        let name = &j.name;
        if !pose_ok(&j.origin) {
            return bad(format!(
                "joint {name:?}: origin xyz {:?} / rpy {:?}",
                j.origin.xyz.0, j.origin.rpy.0
            ));
        }
        if !j.axis.xyz.iter().all(|v| v.is_finite()) {
            return bad(format!("joint {name:?}: axis {:?}", j.axis.xyz.0));
        }
        let l = &j.limit;
        if ![l.lower, l.upper, l.effort, l.velocity]
            .iter()
            .all(|v| v.is_finite())
        {
            return bad(format!(
                "joint {name:?}: limit lower/upper/effort/velocity {} / {} / {} / {}",
                l.lower, l.upper, l.effort, l.velocity
            ));
        }
        if let Some(m) = &j.mimic {
            if !m.multiplier.unwrap_or(1.0).is_finite() || !m.offset.unwrap_or(0.0).is_finite() {
                return bad(format!("joint {name:?}: mimic multiplier/offset"));
            }
        }
    }
    for link in &urdf.links {
        let i = &link.inertial;
        let values = [
            i.mass.value,
            i.inertia.ixx,
            i.inertia.ixy,
            i.inertia.ixz,
            i.inertia.iyy,
            i.inertia.iyz,
            i.inertia.izz,
        ];
        if !pose_ok(&i.origin) || !values.iter().all(|v| v.is_finite()) {
            return bad(format!("link {:?}: inertial", link.name));
        }
    }
    Ok(())
}

fn build(
    urdf: &urdf_rs::Robot,
    path: &Path,
    base: Option<&str>,
    tip: &str,
) -> Result<RobotModel, RobotError> {
    let mut link_index = HashMap::new();
    for (i, link) in urdf.links.iter().enumerate() {
        if link_index.insert(link.name.as_str(), i).is_some() {
            return Err(invalid(
                path,
                format!("link {:?} is defined twice", link.name),
            ));
        }
    }
    // children per link, and the parent joint of each link
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); urdf.links.len()];
    let mut has_parent = vec![false; urdf.links.len()];
    let mut joint_names = HashMap::new();
    for (ji, joint) in urdf.joints.iter().enumerate() {
        if joint_names.insert(joint.name.as_str(), ji).is_some() {
            return Err(invalid(
                path,
                format!("joint {:?} is defined twice", joint.name),
            ));
        }
        let parent = *link_index.get(joint.parent.link.as_str()).ok_or_else(|| {
            invalid(
                path,
                format!(
                    "joint {:?}: parent link {:?} does not exist",
                    joint.name, joint.parent.link
                ),
            )
        })?;
        let child = *link_index.get(joint.child.link.as_str()).ok_or_else(|| {
            invalid(
                path,
                format!(
                    "joint {:?}: child link {:?} does not exist",
                    joint.name, joint.child.link
                ),
            )
        })?;
        if has_parent[child] {
            return Err(invalid(
                path,
                format!("link {:?} has two parent joints", joint.child.link),
            ));
        }
        has_parent[child] = true;
        children[parent].push(ji);
    }
    let base_link = match base {
        Some(name) => *link_index
            .get(name)
            .ok_or_else(|| RobotError::UnknownFrame {
                path: path.to_path_buf(),
                name: name.to_string(),
                known: urdf
                    .links
                    .iter()
                    .map(|l| l.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })?,
        None => {
            let roots: Vec<usize> = (0..urdf.links.len()).filter(|&i| !has_parent[i]).collect();
            match roots.as_slice() {
                [root] => *root,
                [] => {
                    return Err(invalid(
                        path,
                        "no root link (the joints form a cycle)".to_string(),
                    ))
                }
                _ => {
                    let names: Vec<&str> =
                        roots.iter().map(|&i| urdf.links[i].name.as_str()).collect();
                    return Err(invalid(
                        path,
                        format!(
                            "several root links ({}): name the base link",
                            names.join(", ")
                        ),
                    ));
                }
            }
        }
    };

    let mut joints: Vec<Joint> = Vec::new();
    let mut inertias: Vec<BodyInertia> = Vec::new();
    let mut frames: Vec<Frame> = Vec::new();
    let mut mimic_of: Vec<Option<(String, f64, f64)>> = Vec::new();
    let mut urdf_limits: Vec<JointLimits> = Vec::new();
    let mut root_inertia = BodyInertia::zero();
    let mut visuals = Vec::new();

    // depth-first walk in URDF order; a movable joint is numbered when its child link is reached, so
    // joints come in depth-first pre-order (as in Pinocchio). Stack entries: (link, parent body,
    // parent_body_from_joint_origin, incoming joint)
    let mut stack: Vec<(usize, Option<usize>, Pose, Option<usize>)> =
        vec![(base_link, None, Pose::identity(), None)];
    let mut visited = vec![false; urdf.links.len()];
    while let Some((li, parent_body, parent_from_origin, incoming)) = stack.pop() {
        if visited[li] {
            return Err(invalid(
                path,
                format!("link {:?} is reached twice", urdf.links[li].name),
            ));
        }
        visited[li] = true;
        let (body, body_from_link) = match incoming.map(|ji| &urdf.joints[ji]) {
            None => (parent_body, parent_from_origin),
            Some(joint) => {
                let kind = match joint.joint_type {
                    urdf_rs::JointType::Fixed => None,
                    urdf_rs::JointType::Revolute => Some(JointKind::Revolute),
                    urdf_rs::JointType::Continuous => Some(JointKind::Continuous),
                    urdf_rs::JointType::Prismatic => Some(JointKind::Prismatic),
                    ref other => {
                        return Err(invalid(path, format!("joint {:?}: type {other:?} is not supported (revolute, continuous, prismatic, fixed)", joint.name)));
                    }
                };
                match kind {
                    None => (parent_body, parent_from_origin),
                    Some(kind) => {
                        let index = push_joint(
                            path,
                            joint,
                            kind,
                            parent_body,
                            parent_from_origin,
                            &mut joints,
                            &mut urdf_limits,
                            &mut mimic_of,
                        )?;
                        inertias.push(BodyInertia::zero());
                        (Some(index), Pose::identity())
                    }
                }
            }
        };
        let link = &urdf.links[li];
        frames.push(Frame {
            name: link.name.clone(),
            body,
            body_from_frame: body_from_link,
        });
        visuals.extend(super::visual::link_visuals(
            path,
            link,
            frames.len() - 1,
            &urdf.materials,
        )?);
        let inertial = &link.inertial;
        let mass = inertial.mass.value;
        if !mass.is_finite() || mass < 0.0 {
            return Err(invalid(
                path,
                format!(
                    "link {:?}: mass {mass} must be finite and non-negative",
                    link.name
                ),
            ));
        }
        if mass > 0.0 {
            let i = &inertial.inertia;
            let inertia = Matrix3::new(
                i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
            );
            if inertia.iter().any(|v| !v.is_finite()) {
                return Err(invalid(
                    path,
                    format!("link {:?}: inertia is not finite", link.name),
                ));
            }
            let body_from_inertial = body_from_link * urdf_pose(&inertial.origin);
            match body {
                Some(b) => inertias[b].add(&body_from_inertial, mass, &inertia),
                None => root_inertia.add(&body_from_inertial, mass, &inertia),
            }
        }
        // push children in reverse so they pop in URDF order
        for &ji in children[li].iter().rev() {
            let joint = &urdf.joints[ji];
            let child = link_index[joint.child.link.as_str()];
            stack.push((
                child,
                body,
                body_from_link * urdf_pose(&joint.origin),
                Some(ji),
            ));
        }
    }

    // independent joints get q indices in walk order; mimic joints resolve to their (final) source
    let mut q_names = Vec::new();
    let mut q_kinds = Vec::new();
    let mut limits = Vec::new();
    for (j, joint) in joints.iter_mut().enumerate() {
        if mimic_of[j].is_none() {
            joint.q_index = q_names.len();
            q_names.push(joint.name.clone());
            q_kinds.push(joint.kind);
            limits.push(urdf_limits[j]);
        }
    }
    let by_name: HashMap<String, usize> = joints
        .iter()
        .enumerate()
        .map(|(j, jt)| (jt.name.clone(), j))
        .collect();
    for j in 0..joints.len() {
        let (mut multiplier, mut offset) = (1.0, 0.0);
        let mut current = j;
        let mut hops = 0;
        while let Some((source, m, o)) = &mimic_of[current] {
            let next = *by_name.get(source).ok_or_else(|| {
                invalid(path, format!("joint {:?} mimics {source:?}, which is not a movable joint below the base link", joints[current].name))
            })?;
            if !m.is_finite() || !o.is_finite() {
                return Err(invalid(
                    path,
                    format!(
                        "joint {:?}: mimic multiplier/offset must be finite",
                        joints[current].name
                    ),
                ));
            }
            // value(current) = m·value(next) + o
            offset += multiplier * o;
            multiplier *= m;
            current = next;
            hops += 1;
            if hops > joints.len() {
                return Err(invalid(
                    path,
                    format!("joint {:?}: mimic joints form a cycle", joints[j].name),
                ));
            }
        }
        joints[j].q_index = joints[current].q_index;
        joints[j].multiplier = multiplier;
        joints[j].offset = offset;
    }
    for (joint, inertia) in joints.iter_mut().zip(&inertias) {
        joint.mass = inertia.mass;
        joint.com = if inertia.mass > 0.0 {
            inertia.first_moment / inertia.mass
        } else {
            Vector3::zeros()
        };
        joint.inertia_origin = inertia.inertia_origin;
    }
    let mut ancestors: Vec<Vec<usize>> = Vec::with_capacity(joints.len());
    for (j, joint) in joints.iter().enumerate() {
        let mut chain = match joint.parent {
            Some(p) => ancestors[p].clone(),
            None => Vec::new(),
        };
        chain.push(j);
        ancestors.push(chain);
    }
    let frame_lookup: HashMap<String, usize> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| (f.name.clone(), i))
        .collect();
    let mut model = RobotModel {
        name: urdf.name.clone(),
        path: path.to_path_buf(),
        base: urdf.links[base_link].name.clone(),
        joints,
        frames,
        q_names,
        q_kinds,
        limits,
        ancestors,
        tip: 0,
        tip_q: Vec::new(),
        frame_lookup,
        visuals,
    };
    model.tip = model.frame_index(tip)?;
    model.tip_q = model.joints_moving(model.tip);
    Ok(model)
}

//! The robot module's error type: every variant names the file, link, joint or input at fault.

use std::path::PathBuf;

/// Errors of the robot model and its algorithms.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The URDF file could not be read.
    #[error("cannot read URDF {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The URDF could not be parsed.
    #[error("malformed URDF {path}: {reason}")]
    Parse { path: PathBuf, reason: String },
    /// The URDF parses but its content is not a valid model (unknown link, cycle, bad joint, …).
    #[error("invalid URDF {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    /// A link or frame name that the model does not have.
    #[error("unknown link/frame {name:?} in {path} (known: {known})")]
    UnknownFrame {
        path: PathBuf,
        name: String,
        known: String,
    },
    /// A joint name that the model does not have.
    #[error("unknown joint {name:?} in {path} (movable joints: {known})")]
    UnknownJoint {
        path: PathBuf,
        name: String,
        known: String,
    },
    /// An input vector of the wrong length.
    #[error("{what} has {got} values, expected {expected} ({names})")]
    WrongLength {
        what: String,
        got: usize,
        expected: usize,
        names: String,
    },
    /// A non-finite value in an input vector.
    #[error("{what}: value for joint {joint:?} is not finite ({value})")]
    NotFinite {
        what: String,
        joint: String,
        value: f64,
    },
    /// A joint value outside the joint's limits.
    #[error("{what}: joint {joint:?} = {value} is outside its limits [{lower}, {upper}]")]
    OutOfLimits {
        what: String,
        joint: String,
        value: f64,
        lower: f64,
        upper: f64,
    },
    /// A pose given by the user is not a valid rigid transform.
    #[error("invalid pose {what}: {reason}")]
    InvalidPose { what: String, reason: String },
    /// IK found no solution within the joint limits.
    #[error(
        "target for frame {frame:?} is unreachable within the joint limits: best position error \
         {position_error_m:.3e} m, rotation error {rotation_error_rad:.3e} rad after {attempts} attempts"
    )]
    Unreachable {
        frame: String,
        position_error_m: f64,
        rotation_error_rad: f64,
        attempts: usize,
    },
    /// A visual's mesh that cannot be found or read.
    #[error("link {link:?}: mesh {uri:?}: {reason}")]
    Mesh {
        link: String,
        uri: String,
        reason: String,
    },
    /// A bad rig configuration.
    #[error("rig config {path}: field `{field}`: {reason}")]
    Rig {
        path: PathBuf,
        field: String,
        reason: String,
    },
}

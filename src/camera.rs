//! The one camera type of ropa: a calibrated pinhole camera with its pose, as an episode records it
//! (CameraInfo intrinsics and distortion, the optical frame and its `/tf_static` pose) and as the
//! renderer projects with it (plus a clip range).
//!
//! # Conventions
//! - OpenCV camera axes: x right, y down, z forward; pixel coordinates with integer pixel centres
//!   (pixel (0, 0) covers u ∈ [−0.5, 0.5)).
//! - `world_from_camera` maps points in the camera's optical frame to the world frame
//!   (`p_in_world = world_from_camera * p_in_camera`).
//! - `fx`, `fy`, `cx`, `cy` are CameraInfo's `k[0]`, `k[4]`, `k[2]`, `k[5]`. The distortion is kept
//!   as recorded; ropa renders undistorted pinhole images.
//!
//! This module imports nothing of ropa.

use nalgebra::{Isometry3, Point3};

/// A camera field that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("camera {camera:?}: {field} = {value}: {reason}")]
pub struct CameraError {
    /// The camera's name.
    pub camera: String,
    /// The field at fault.
    pub field: &'static str,
    /// Its value (for a pose: NaN).
    pub value: f64,
    /// Why it is refused.
    pub reason: &'static str,
}

/// Where a camera is mounted when it moves with an arm (a wrist camera): its pose in the arm's
/// TCP frame (the rig's `tcp` link). Its world pose at a joint state is that arm's
/// `world_from_tcp · tcp_from_camera`.
#[derive(Debug, Clone, PartialEq)]
pub struct Mount {
    /// `"left"` or `"right"`.
    pub arm: String,
    /// The camera's optical frame (OpenCV axes) in the TCP frame.
    pub tcp_from_camera: Isometry3<f64>,
}

impl Mount {
    /// The `/tf_static` parent frame of a mounted camera in ropa's episodes: `left_tcp` / `right_tcp`.
    pub fn frame(&self) -> String {
        format!("{}_tcp", self.arm)
    }

    /// The mount a `/tf_static` parent frame names (`left_tcp`, `right_tcp`), if any.
    pub fn arm_of_frame(frame: &str) -> Option<&'static str> {
        match frame {
            "left_tcp" => Some("left"),
            "right_tcp" => Some("right"),
            _ => None,
        }
    }
}

/// A calibrated pinhole camera (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Name (from the task config; empty for cameras made in code).
    pub name: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length in pixels along u.
    pub fx: f64,
    /// Focal length in pixels along v.
    pub fy: f64,
    /// Principal point u in pixels (integer pixel centres).
    pub cx: f64,
    /// Principal point v in pixels (integer pixel centres).
    pub cy: f64,
    /// Distortion model (`plumb_bob`, …), as in CameraInfo.
    pub distortion_model: String,
    /// Distortion coefficients, as in CameraInfo `d`.
    pub distortion: Vec<f64>,
    /// Optical frame id.
    pub frame_id: String,
    /// Camera pose in the world (OpenCV axes). For a mounted camera: its pose where it was last
    /// placed ([`Camera::placed`]; identity until then).
    pub world_from_camera: Isometry3<f64>,
    /// The arm it moves with, if it is mounted on one (a wrist camera).
    pub mount: Option<Mount>,
    /// Near clip distance along z, metres (> 0).
    pub near_m: f64,
    /// Far clip distance along z, metres (> near).
    pub far_m: f64,
}

impl Camera {
    /// Default near clip distance (1 cm).
    pub const DEFAULT_NEAR_M: f64 = 0.01;
    /// Default far clip distance (20 m).
    pub const DEFAULT_FAR_M: f64 = 20.0;

    /// An unnamed camera without distortion and with the default clip range; `k = [fx, fy, cx, cy]`.
    pub fn pinhole(
        width: u32,
        height: u32,
        k: [f64; 4],
        world_from_camera: Isometry3<f64>,
    ) -> Self {
        Self {
            name: String::new(),
            width,
            height,
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
            distortion_model: String::new(),
            distortion: Vec::new(),
            frame_id: String::new(),
            world_from_camera,
            mount: None,
            near_m: Self::DEFAULT_NEAR_M,
            far_m: Self::DEFAULT_FAR_M,
        }
    }

    /// The camera where its mount puts it when the arm's TCP is at `world_from_tcp` (a fixed
    /// camera: itself).
    pub fn placed(&self, world_from_tcp: &Isometry3<f64>) -> Camera {
        let mut c = self.clone();
        if let Some(m) = &self.mount {
            c.world_from_camera = world_from_tcp * m.tcp_from_camera;
        }
        c
    }

    /// Check the intrinsics, clip range and pose (the size is checked by whoever allocates).
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| CameraError {
            camera: self.name.clone(),
            field,
            value,
            reason,
        };
        for (field, value) in [("fx", self.fx), ("fy", self.fy), ("near_m", self.near_m)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(bad(field, value, "must be finite and > 0"));
            }
        }
        for (field, value) in [("cx", self.cx), ("cy", self.cy)] {
            if !value.is_finite() {
                return Err(bad(field, value, "must be finite"));
            }
        }
        if !(self.far_m.is_finite() && self.far_m > self.near_m) {
            return Err(bad("far_m", self.far_m, "must be finite and > near_m"));
        }
        let pose = &self.world_from_camera;
        if !(pose.translation.vector.iter().all(|v| v.is_finite())
            && pose.rotation.coords.iter().all(|v| v.is_finite()))
        {
            return Err(bad("world_from_camera", f64::NAN, "not finite"));
        }
        Ok(())
    }

    /// Pinhole projection of a world point to pixel coordinates `(u, v)` (integer pixel centres) and
    /// the camera-frame depth `z`; `None` when the point is not in front of the camera.
    ///
    /// ```
    /// use nalgebra::{Isometry3, Point3};
    /// let cam = ropa::camera::Camera::pinhole(640, 480, [500.0, 500.0, 320.0, 240.0], Isometry3::identity());
    /// let (u, v, z) = cam.project(&Point3::new(0.1, -0.2, 2.0)).unwrap();
    /// assert!((u - 345.0).abs() < 1e-12 && (v - 190.0).abs() < 1e-12 && z == 2.0);
    /// ```
    pub fn project(&self, p_in_world: &Point3<f64>) -> Option<(f64, f64, f64)> {
        let p = self.world_from_camera.inverse_transform_point(p_in_world);
        if p.z <= 0.0 {
            return None;
        }
        Some((
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
            p.z,
        ))
    }
}

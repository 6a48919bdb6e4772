//! Headless off-screen renderer (wgpu 30): ROPA's skeleton pose images (the ControlNet control signal)
//! at a real camera's exact calibration, 2×2 multi-view tiling, overlays, a Lambert-shaded scene
//! mode with metric depth for synthetic data, and a geometry pass (labels, depth, normals of meshes).
//!
//! The renderer works at the geometry level: it takes joint frames and a tool frame per arm
//! ([`ArmSkeleton`]) or a list of posed primitives ([`Scene`]), never a robot model, an episode or a
//! diffusion pipeline. It must not import `synth` or `episode` (nor `robot`: the bridge from a rig and a
//! joint state to [`ArmSkeleton`] lives with the caller).
//!
//! # Conventions
//! - Poses are `world_from_x: Isometry3<f64>` in metres; colours are sRGB-encoded bytes written to the
//!   image unchanged (the render targets are `Rgba8Unorm`, no colour-space conversion, no lighting in
//!   skeleton mode).
//! - Camera: OpenCV pinhole, axes x right, y down, z forward; `u = fx·x/z + cx`, `v = fy·y/z + cy`,
//!   with pixel `(i, j)` covering `[i − ½, i + ½) × [j − ½, j + ½)`, i.e. **integer pixel centres**
//!   (OpenCV's convention; pixel `(0, 0)`'s centre is `u = v = 0`). No lens distortion: pass
//!   rectified intrinsics. Skew is not modelled.
//! - Camera → clip space ([`clip_from_camera`]): wgpu's framebuffer has its origin at the top-left
//!   corner with pixel centres at `i + ½`, and NDC y points **up**. So
//!   `x_ndc = 2(u + ½)/W − 1` and `y_ndc = 1 − 2(v + ½)/H`: the OpenCV y (down) axis is flipped into NDC
//!   y (up) by the sign of the second row, and the OpenCV z (forward) becomes the clip `w`. This replaces
//!   the "180° about x" OpenCV→OpenGL rotation that pyrender users apply.
//! - Depth is **reversed-z** in `[0, 1]`: `z_ndc = 1` at `near_m`, `0` at `far_m`
//!   (`z_ndc = n·f / ((f − n)·z) − n/(f − n)`), depth buffers are cleared to 0 and tested with
//!   `Greater`. With `Depth32Float` this keeps sub-millimetre precision over the whole range. The
//!   inverse is [`linear_depth`]: `z = n·f / ((f − n)·d + n)`.
//! - Metric depth from [`RenderContext::render_scene`] is the camera-frame `z` (distance along the
//!   optical axis, as an RGB-D camera reports it), in metres, at each pixel centre; background
//!   (nothing drawn, or beyond `far_m`) is **0.0**.
//! - Joint frames: the skeleton takes the frame of each revolute joint with **z along the joint axis**
//!   (the caller passes frames whose z is the axis); spheres are posed with the full frame so the
//!   GENIMA stripes (planar UV from the sphere's local x, y) turn with rotation about that axis.
//! - Tool frame (TCP): between the finger pads, z along the approach direction, y along the finger
//!   opening direction.
//!
//! # Parts
//! - [`RenderContext`]: instance, adapter, device, pipelines, meshes, stripe texture and per-size render
//!   targets, created once and reused; readback with 256-byte row padding; every wait bounded.
//! - [`skeleton`]: [`ArmSkeleton`], [`SkeletonStyle`] (`ropa | openpose | white`), [`SkeletonOptions`].
//! - [`scene`]: [`Scene`], [`Primitive`], [`Shape`], [`Light`] for the shaded mode; [`Shape::Mesh`]
//!   draws a [`TriangleMesh`] added with [`RenderContext::add_mesh`] (a robot's link meshes).
//! - [`geometry`]: the geometry pass ([`RenderContext::render_geometry`], batched by
//!   [`RenderContext::render_geometry_batch`]): per camera a label per pixel (which part, e.g. which
//!   arm and link), metric depth and camera-frame normals, exact at pixel centres.
//! - [`tile`]: 2×2 tiling, untiling and overlay.

mod context;
pub mod geometry;
mod mesh;
pub mod scene;
pub mod skeleton;
pub mod tile;

use nalgebra::{Isometry3, Matrix4};

pub use context::{
    place, RenderContext, ShadedFrame, SkeletonFrame, SkeletonView, DEFAULT_TIMEOUT,
};
pub use geometry::{GeometryFrame, GeometryJob, GeometryPart};
pub use mesh::TriangleMesh;
pub use scene::{Light, MeshId, Primitive, Scene, Shape};
pub use skeleton::{
    skeleton_parts, skeleton_primitives, ArmSide, ArmSkeleton, GripperGeometry, Palette,
    SkeletonOptions, SkeletonPart, SkeletonStyle,
};
pub use tile::{overlay, tile_2x2, untile_2x2, TileOrder};

/// Metric depth image: camera-frame z in metres per pixel, 0.0 where nothing was drawn.
pub type DepthImage = image::ImageBuffer<image::Luma<f32>, Vec<f32>>;

/// WGSL source of the unlit skeleton shader.
pub const SKELETON_WGSL: &str = include_str!("shaders/skeleton.wgsl");
/// WGSL source of the Lambert-shaded scene shader.
pub const SHADED_WGSL: &str = include_str!("shaders/shaded.wgsl");
/// WGSL source of the geometry pass (labels, normals, depth).
pub const GEOMETRY_WGSL: &str = include_str!("shaders/geometry.wgsl");
/// Every shader of this module, by file name (for validation tests).
pub const SHADERS: &[(&str, &str)] = &[
    ("skeleton.wgsl", SKELETON_WGSL),
    ("shaded.wgsl", SHADED_WGSL),
    ("geometry.wgsl", GEOMETRY_WGSL),
];

/// Errors of the renderer; each variant names the input or the resource at fault.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No graphics adapter: no GPU driver and no software Vulkan.
    #[error(
        "no graphics adapter found for backends {backends} ({detail}); install the software Vulkan \
         driver (Debian/Ubuntu: `apt-get install mesa-vulkan-drivers libvulkan1`, or `make sysdeps`) \
         or a GPU driver, or choose backends with WGPU_BACKEND=vulkan|gl"
    )]
    NoAdapter {
        /// The backends that were tried.
        backends: String,
        /// wgpu's own message.
        detail: String,
    },
    /// The adapter refused to create a device.
    #[error("adapter `{adapter}` refused to create a device: {source}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// wgpu's error.
        source: wgpu::RequestDeviceError,
    },
    /// A camera's image size is zero or above the device limit.
    #[error("camera image size {width}x{height} is invalid (each side must be 1..={max})")]
    CameraSize {
        /// Requested width in pixels.
        width: u32,
        /// Requested height in pixels.
        height: u32,
        /// The device's largest texture side.
        max: u32,
    },
    /// A camera intrinsic, clip distance or pose is not finite or out of range.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraError),
    /// A pose, size or radius in the input is not finite or not positive.
    #[error("{what} is invalid: {reason}")]
    Geometry {
        /// The input at fault, e.g. `arm 0 joint 3 pose` or `primitive 2 shape`.
        what: String,
        /// What was expected.
        reason: String,
    },
    /// A gripper opening outside the gripper's stroke.
    #[error("arm {arm}: gripper_opening_m = {value} is outside 0..={max} m")]
    GripperOpening {
        /// Index of the arm.
        arm: usize,
        /// The value received.
        value: f64,
        /// The stroke of the gripper.
        max: f64,
    },
    /// A scene has more lights than the shader supports.
    #[error("scene has {count} lights; at most {max} are supported")]
    TooManyLights {
        /// Lights received.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// Tiling needs four images (or cameras) of one size.
    #[error("tiling: {what}")]
    Tiling {
        /// What is wrong, naming the view.
        what: String,
    },
    /// Overlay needs the source image at the skeleton's size.
    #[error("overlay: source image is {got_w}x{got_h}, the skeleton is {want_w}x{want_h}")]
    OverlaySize {
        /// Source width.
        got_w: u32,
        /// Source height.
        got_h: u32,
        /// Skeleton width.
        want_w: u32,
        /// Skeleton height.
        want_h: u32,
    },
    /// Overlay opacity outside [0, 1].
    #[error("overlay alpha = {0} is outside [0, 1]")]
    OverlayAlpha(f64),
    /// The GPU did not finish a frame in time.
    #[error("GPU did not finish {what} within {seconds:.1} s (timeout)")]
    Timeout {
        /// The operation that timed out.
        what: &'static str,
        /// The bound.
        seconds: f64,
    },
    /// The device was lost or polling failed.
    #[error("GPU poll failed while waiting for {what}: {detail}")]
    Poll {
        /// The operation waited for.
        what: &'static str,
        /// wgpu's message.
        detail: String,
    },
    /// Mapping a readback buffer failed.
    #[error("mapping the readback buffer failed: {0}")]
    Map(String),
}

/// Result alias of this module.
pub type Result<T, E = RenderError> = std::result::Result<T, E>;

pub use crate::camera::Camera;

/// The projection from OpenCV camera coordinates to wgpu clip space for `camera` (see the module doc):
/// integer pixel centres, y flipped into NDC-up, reversed-z between `near_m` and `far_m`.
pub fn clip_from_camera(camera: &Camera) -> Matrix4<f64> {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    let (n, f) = (camera.near_m, camera.far_m);
    Matrix4::new(
        2.0 * camera.fx / w,
        0.0,
        2.0 * (camera.cx + 0.5) / w - 1.0,
        0.0,
        0.0,
        -2.0 * camera.fy / h,
        1.0 - 2.0 * (camera.cy + 0.5) / h,
        0.0,
        0.0,
        0.0,
        -n / (f - n),
        n * f / (f - n),
        0.0,
        0.0,
        1.0,
        0.0,
    )
}

/// Camera-frame z in metres from a reversed-z depth-buffer value `d` (1 at near, 0 at far);
/// `None` for `d <= 0` (cleared background or beyond far).
pub fn linear_depth(d: f32, near_m: f64, far_m: f64) -> Option<f64> {
    if d > 0.0 {
        Some(near_m * far_m / ((far_m - near_m) * f64::from(d) + near_m))
    } else {
        None
    }
}

pub(crate) fn isometry_is_finite(pose: &Isometry3<f64>) -> bool {
    pose.translation.vector.iter().all(|x| x.is_finite())
        && pose.rotation.coords.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3, Vector4};

    #[test]
    fn clip_matrix_maps_pixel_centres_and_depth_range() {
        let cam = Camera {
            near_m: 0.1,
            far_m: 5.0,
            ..Camera::pinhole(64, 48, [50.0, 60.0, 31.5, 20.0], Isometry3::identity())
        };
        let m = clip_from_camera(&cam);
        for (x, y, z) in [(0.1, 0.2, 1.0), (-0.3, 0.1, 0.1), (0.0, 0.0, 4.9)] {
            let c = m * Vector4::new(x, y, z, 1.0);
            let (u, v, _) = cam
                .project(&Point3::new(x, y, z))
                .unwrap_or((0.0, 0.0, 0.0));
            // framebuffer coordinate = pixel index + 0.5
            let x_fb = (c.x / c.w + 1.0) * 0.5 * 64.0;
            let y_fb = (1.0 - c.y / c.w) * 0.5 * 48.0;
            assert!((x_fb - (u + 0.5)).abs() < 1e-9);
            assert!((y_fb - (v + 0.5)).abs() < 1e-9);
            let d = c.z / c.w;
            let z_back = linear_depth(d as f32, 0.1, 5.0).unwrap_or(0.0);
            assert!((z_back - z).abs() < 1e-5 * z, "{z_back} vs {z}");
        }
        let near = m * Vector4::new(0.0, 0.0, 0.1, 1.0);
        assert!((near.z / near.w - 1.0).abs() < 1e-12);
        let far = m * Vector4::new(0.0, 0.0, 5.0, 1.0);
        assert!((far.z / far.w).abs() < 1e-12);
        let _ = Vector3::<f64>::zeros();
    }

    #[test]
    fn camera_validation_names_the_field() {
        let mut cam = Camera::pinhole(8, 8, [1.0, 1.0, 4.0, 4.0], Isometry3::identity());
        cam.far_m = cam.near_m;
        let err = cam
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("far_m"), "{err}");
        cam.far_m = 1.0;
        cam.fx = f64::NAN;
        let err = cam
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("fx"), "{err}");
    }
}

//! The geometry pass's inputs and outputs: labelled parts in, and per camera a label image (which part
//! is nearest at each pixel centre; 0 = none), metric depth (camera-frame z, as an RGB-D camera reports
//! it) and camera-frame normals (OpenCV axes, facing the camera) out. Not antialiased: every value is
//! the surface at the pixel centre, so masks are exact to the pixel and depth exact to the float.
//!
//! Labels are the caller's: e.g. one per robot link and arm ([`GeometryFrame::mask`] selects them).

use super::scene::Primitive;
use super::Camera;

/// One drawn part: a primitive (its colour is ignored) and its label (≥ 1).
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryPart {
    /// Shape and pose.
    pub primitive: Primitive,
    /// Label written where this part is the nearest surface; must be ≥ 1 and < 2²⁴.
    pub label: u32,
}

/// The largest label the pass carries exactly (it travels as a 32-bit float).
pub const MAX_LABEL: u32 = (1 << 24) - 1;

/// One frame of the geometry pass.
#[derive(Debug, Clone, Copy)]
pub struct GeometryJob<'a> {
    /// The camera (already placed, for a camera mounted on an arm).
    pub camera: &'a Camera,
    /// What to draw.
    pub parts: &'a [GeometryPart],
}

/// The geometry seen by one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryFrame {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Per pixel (row-major) the label of the nearest part, 0 where nothing was drawn.
    pub label: Vec<u32>,
    /// Per pixel camera-frame z of that surface, metres; 0.0 where nothing was drawn.
    pub depth_m: Vec<f32>,
    /// Per pixel unit normal in the camera frame, turned towards the camera; zero where nothing was
    /// drawn.
    pub normal: Vec<[f32; 3]>,
}

impl GeometryFrame {
    /// An empty frame (nothing drawn) of `width × height`.
    pub fn empty(width: u32, height: u32) -> Self {
        let n = (width as usize) * (height as usize);
        GeometryFrame {
            width,
            height,
            label: vec![0; n],
            depth_m: vec![0.0; n],
            normal: vec![[0.0; 3]; n],
        }
    }

    /// Pixels whose label satisfies `keep` (row-major).
    pub fn mask(&self, keep: impl Fn(u32) -> bool) -> Vec<bool> {
        self.label.iter().map(|&l| l != 0 && keep(l)).collect()
    }

    /// Pixels where anything was drawn.
    pub fn covered(&self) -> Vec<bool> {
        self.label.iter().map(|&l| l != 0).collect()
    }
}

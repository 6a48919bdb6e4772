//! Meshes the renderer draws: the unit meshes shared by every mode, generated once (a sphere of radius
//! 1, a cylinder of radius 1 along z over `[-½, ½]`, a cube `[-½, ½]³` and a square plane `[-½, ½]²` at
//! z = 0, normal +z), and triangle meshes added at run time ([`TriangleMesh`]: a robot's link meshes),
//! all packed into one vertex and one index list.
//! Unit-mesh triangles wind counter-clockwise seen from outside (right-hand normal points outwards),
//! which is the `FrontFace::Ccw` front face under [`super::clip_from_camera`] (see the test below).
//! Added meshes are drawn flat-shaded: each triangle gets its own three vertices carrying its face
//! normal, so the normals the geometry pass reports are the surface's own.

use std::f64::consts::PI;

/// One vertex: position and normal in the mesh frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct Vertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
}

/// Which unit mesh a primitive instance draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) enum MeshKind {
    Sphere = 0,
    Cylinder = 1,
    Cube = 2,
    Plane = 3,
    /// Finer sphere for the shaded mode, where depth is ground truth.
    SphereFine = 4,
}

impl MeshKind {
    pub const ALL: [MeshKind; 5] = [
        MeshKind::Sphere,
        MeshKind::Cylinder,
        MeshKind::Cube,
        MeshKind::Plane,
        MeshKind::SphereFine,
    ];
}

/// A triangle mesh in its own frame, metres: what [`super::RenderContext::add_mesh`] takes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Triangles (indices into `positions`), counter-clockwise seen from outside where the file's
    /// winding is consistent (the passes that need it do not depend on it).
    pub triangles: Vec<[u32; 3]>,
}

impl TriangleMesh {
    /// Check that every index is in range and every position finite; `what` names the mesh.
    pub fn validate(&self, what: &str) -> super::Result<()> {
        let n = self.positions.len();
        if self.triangles.is_empty() {
            return Err(super::RenderError::Geometry {
                what: what.to_string(),
                reason: "holds no triangles".into(),
            });
        }
        if let Some(t) = self
            .triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= n))
        {
            return Err(super::RenderError::Geometry {
                what: what.to_string(),
                reason: format!("triangle {t:?} refers to a vertex beyond its {n} vertices"),
            });
        }
        if self.positions.iter().flatten().any(|v| !v.is_finite()) {
            return Err(super::RenderError::Geometry {
                what: what.to_string(),
                reason: "a vertex is not finite".into(),
            });
        }
        Ok(())
    }

    /// Flat-shaded vertices and sequential indices (degenerate triangles dropped).
    fn flat(&self) -> MeshData {
        let mut vertices = Vec::with_capacity(3 * self.triangles.len());
        for t in &self.triangles {
            let p = t.map(|i| {
                let q = self.positions[i as usize];
                [f64::from(q[0]), f64::from(q[1]), f64::from(q[2])]
            });
            let e1 = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
            let e2 = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                continue;
            }
            let n = [n[0] / len, n[1] / len, n[2] / len];
            for q in p {
                vertices.push(v(q, n));
            }
        }
        let indices = (0..vertices.len() as u32).collect();
        MeshData { vertices, indices }
    }
}

/// Where a mesh lives in the shared vertex and index buffers.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct MeshRange {
    pub first_index: u32,
    pub index_count: u32,
    pub base_vertex: i32,
}

/// All meshes packed into one vertex and one index list: the unit meshes first (index = their
/// [`MeshKind`]), then the added ones.
pub(crate) struct MeshSet {
    pub vertices: Vec<Vertex>,
    pub indices: Vec<u32>,
    pub ranges: Vec<MeshRange>,
}

/// Sphere tessellation: segments around z and rings from pole to pole.
pub(crate) const SPHERE_SEGMENTS: u32 = 32;
pub(crate) const SPHERE_RINGS: u32 = 16;
/// Shaded-mode sphere tessellation (radial error ≤ 0.25 mm at 0.1 m radius).
pub(crate) const FINE_SPHERE_SEGMENTS: u32 = 96;
pub(crate) const FINE_SPHERE_RINGS: u32 = 48;
/// Cylinder segments around z.
pub(crate) const CYLINDER_SEGMENTS: u32 = 16;

struct MeshData {
    vertices: Vec<Vertex>,
    indices: Vec<u32>,
}

fn v(p: [f64; 3], n: [f64; 3]) -> Vertex {
    Vertex {
        position: [p[0] as f32, p[1] as f32, p[2] as f32],
        normal: [n[0] as f32, n[1] as f32, n[2] as f32],
    }
}

fn sphere(seg: u32, rings: u32) -> MeshData {
    let mut vertices = Vec::new();
    for r in 0..=rings {
        let theta = PI * f64::from(r) / f64::from(rings); // from +z pole
        for s in 0..=seg {
            let phi = 2.0 * PI * f64::from(s) / f64::from(seg);
            let p = [
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ];
            vertices.push(v(p, p));
        }
    }
    let mut indices = Vec::new();
    let row = seg + 1;
    for r in 0..rings {
        for s in 0..seg {
            let a = r * row + s;
            let b = a + row;
            // a (upper ring), b (lower ring); phi grows counter-clockwise about +z
            if r != 0 {
                indices.extend([a, b, a + 1]);
            }
            if r != rings - 1 {
                indices.extend([a + 1, b, b + 1]);
            }
        }
    }
    MeshData { vertices, indices }
}

fn cylinder() -> MeshData {
    let seg = CYLINDER_SEGMENTS;
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    // side
    for s in 0..=seg {
        let phi = 2.0 * PI * f64::from(s) / f64::from(seg);
        let (c, sn) = (phi.cos(), phi.sin());
        vertices.push(v([c, sn, -0.5], [c, sn, 0.0]));
        vertices.push(v([c, sn, 0.5], [c, sn, 0.0]));
    }
    for s in 0..seg {
        let a = 2 * s;
        indices.extend([a, a + 2, a + 1, a + 1, a + 2, a + 3]);
    }
    // caps
    for (z, nz) in [(0.5, 1.0), (-0.5, -1.0)] {
        let centre = vertices.len() as u32;
        vertices.push(v([0.0, 0.0, z], [0.0, 0.0, nz]));
        for s in 0..seg {
            let phi = 2.0 * PI * f64::from(s) / f64::from(seg);
            vertices.push(v([phi.cos(), phi.sin(), z], [0.0, 0.0, nz]));
        }
        for s in 0..seg {
            let a = centre + 1 + s;
            let b = centre + 1 + (s + 1) % seg;
            if nz > 0.0 {
                indices.extend([centre, a, b]);
            } else {
                indices.extend([centre, b, a]);
            }
        }
    }
    MeshData { vertices, indices }
}

fn cube() -> MeshData {
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    // for each axis and sign: the face normal n and two tangents (t1, t2) with t1 × t2 = n
    let faces: [([f64; 3], [f64; 3], [f64; 3]); 6] = [
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    for (n, t1, t2) in faces {
        let base = vertices.len() as u32;
        for (a, b) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
            let p = [
                0.5 * n[0] + a * t1[0] + b * t2[0],
                0.5 * n[1] + a * t1[1] + b * t2[1],
                0.5 * n[2] + a * t1[2] + b * t2[2],
            ];
            vertices.push(v(p, n));
        }
        indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
    }
    MeshData { vertices, indices }
}

fn plane() -> MeshData {
    let n = [0.0, 0.0, 1.0];
    let vertices = vec![
        v([-0.5, -0.5, 0.0], n),
        v([0.5, -0.5, 0.0], n),
        v([0.5, 0.5, 0.0], n),
        v([-0.5, 0.5, 0.0], n),
    ];
    MeshData {
        vertices,
        indices: vec![0, 1, 2, 0, 2, 3],
    }
}

impl MeshSet {
    /// Append a mesh; returns its index.
    pub fn push(&mut self, mesh: &TriangleMesh) -> u32 {
        let data = mesh.flat();
        self.ranges.push(MeshRange {
            first_index: self.indices.len() as u32,
            index_count: data.indices.len() as u32,
            base_vertex: self.vertices.len() as i32,
        });
        self.vertices.extend(data.vertices);
        self.indices.extend(data.indices);
        (self.ranges.len() - 1) as u32
    }

    pub fn build() -> Self {
        let mut vertices = Vec::new();
        let mut indices = Vec::new();
        let mut ranges = vec![MeshRange::default(); MeshKind::ALL.len()];
        for kind in MeshKind::ALL {
            let mesh = match kind {
                MeshKind::Sphere => sphere(SPHERE_SEGMENTS, SPHERE_RINGS),
                MeshKind::SphereFine => sphere(FINE_SPHERE_SEGMENTS, FINE_SPHERE_RINGS),
                MeshKind::Cylinder => cylinder(),
                MeshKind::Cube => cube(),
                MeshKind::Plane => plane(),
            };
            ranges[kind as usize] = MeshRange {
                first_index: indices.len() as u32,
                index_count: mesh.indices.len() as u32,
                base_vertex: vertices.len() as i32,
            };
            vertices.extend(mesh.vertices);
            indices.extend(mesh.indices);
        }
        Self {
            vertices,
            indices,
            ranges,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn p(v: &Vertex) -> Vector3<f64> {
        Vector3::new(
            f64::from(v.position[0]),
            f64::from(v.position[1]),
            f64::from(v.position[2]),
        )
    }

    /// Every triangle's right-hand normal points away from the mesh centre and agrees with the
    /// vertex normals, so `FrontFace::Ccw` + back-face culling keeps the outside.
    #[test]
    fn triangles_wind_outwards() {
        let set = MeshSet::build();
        for kind in [
            MeshKind::Sphere,
            MeshKind::SphereFine,
            MeshKind::Cylinder,
            MeshKind::Cube,
        ] {
            let r = set.ranges[kind as usize];
            let idx =
                &set.indices[r.first_index as usize..(r.first_index + r.index_count) as usize];
            assert!(!idx.is_empty());
            for tri in idx.chunks(3) {
                let vs: Vec<&Vertex> = tri
                    .iter()
                    .map(|&i| &set.vertices[(r.base_vertex as u32 + i) as usize])
                    .collect();
                let (a, b, c) = (p(vs[0]), p(vs[1]), p(vs[2]));
                let n = (b - a).cross(&(c - a));
                assert!(n.norm() > 1e-9, "{kind:?}: degenerate triangle");
                let centroid = (a + b + c) / 3.0;
                assert!(n.dot(&centroid) > 0.0, "{kind:?}: inward triangle {tri:?}");
                let vn = Vector3::new(
                    f64::from(vs[0].normal[0]),
                    f64::from(vs[0].normal[1]),
                    f64::from(vs[0].normal[2]),
                );
                assert!(n.dot(&vn) > 0.0, "{kind:?}: normal disagrees");
            }
        }
    }

    /// With the OpenCV→clip projection, a triangle facing the camera is counter-clockwise in NDC
    /// (wgpu's `FrontFace::Ccw`).
    #[test]
    fn camera_facing_triangle_is_ccw_in_ndc() {
        use nalgebra::{Isometry3, Vector4};
        let cam = crate::render::Camera::pinhole(
            100,
            100,
            [100.0, 100.0, 50.0, 50.0],
            Isometry3::identity(),
        );
        let m = crate::render::clip_from_camera(&cam);
        // triangle at z = 1 whose right-hand normal is -z (towards the camera)
        let tri = [[0.0, 0.0, 1.0], [0.0, 0.1, 1.0], [0.1, 0.0, 1.0]];
        let n = (Vector3::from(tri[1]) - Vector3::from(tri[0]))
            .cross(&(Vector3::from(tri[2]) - Vector3::from(tri[0])));
        assert!(n.z < 0.0);
        let ndc: Vec<(f64, f64)> = tri
            .iter()
            .map(|q| {
                let c = m * Vector4::new(q[0], q[1], q[2], 1.0);
                (c.x / c.w, c.y / c.w)
            })
            .collect();
        let area2 = (ndc[1].0 - ndc[0].0) * (ndc[2].1 - ndc[0].1)
            - (ndc[2].0 - ndc[0].0) * (ndc[1].1 - ndc[0].1);
        assert!(area2 > 0.0, "camera-facing triangle is clockwise in NDC");
    }
}

//! What each link looks like: the URDF's `<visual>` elements (primitives and meshes), the resolution
//! of their mesh URIs as ROS resolves them, and the mesh files themselves (STL, OBJ, COLLADA, read with
//! `mesh-loader`).
//!
//! # Conventions
//! - A visual is posed in its link's frame: `frame_from_visual` is the URDF `<origin>` (xyz, then
//!   rpy = Rz·Ry·Rx); a mesh's vertices are multiplied by its `scale` in the visual frame, then posed.
//! - Units: metres. COLLADA files carry their own `<unit meter="…">`, which `mesh-loader` applies, and an
//!   `<up_axis>`, which it ignores: a `Y_UP` or `X_UP` file is turned here so that its up axis becomes
//!   +z, as Gazebo does (`Y_UP`: (x, y, z) → (x, −z, y); `X_UP`: (x, y, z) → (−z, y, x)).
//! - COLLADA node transforms: `mesh-loader` 0.1 skips a geometry's node transform when every entry is
//!   within 0.01 of the identity (a 3 mm offset is dropped). The transforms are therefore computed
//!   here too ([`collada_instances`]: `<matrix>`, `<translate>`, `<rotate>`, `<scale>` in document
//!   order, parent before child, the unit at the root) and a skipped one is applied; a geometry that
//!   no node instances is not drawn, and one instanced by several nodes is refused by name.
//! - Mesh URIs ([`MeshResolver`]): `package://PKG/REST` is looked up in the configured package
//!   directories first (`[rig.*] package_dirs`), then in `ROS_PACKAGE_PATH` (colon-separated): a
//!   directory that is the package (its name is `PKG`, or its `package.xml` names `PKG`), that holds it
//!   as `PKG/`, or below which a package of that name lies (searched [`PACKAGE_SEARCH_DEPTH`] levels
//!   deep, as ROS crawls its package path). `file:///abs` and absolute paths are taken as they are;
//!   any other URI is relative to the URDF's directory.
//! - Every size read from a mesh file is bounded ([`MAX_MESH_BYTES`], [`MAX_MESH_TRIANGLES`]) and
//!   every face index checked against the vertex count before anything uses it.
//!
//! Must not depend on any other ropa module (the robot module is at the bottom of the map).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{Pose, RobotError};

/// A link's visual geometry, in the visual's frame (URDF conventions: boxes centred, cylinders and
/// capsules along z).
#[derive(Debug, Clone, PartialEq)]
pub enum VisualGeometry {
    /// Box with full edge lengths, m.
    Box {
        /// Edge lengths along x, y, z.
        size_m: [f64; 3],
    },
    /// Cylinder along z.
    Cylinder {
        /// Radius, m.
        radius_m: f64,
        /// Length, m.
        length_m: f64,
    },
    /// Sphere.
    Sphere {
        /// Radius, m.
        radius_m: f64,
    },
    /// Capsule along z (`length_m` between the centres of its end spheres).
    Capsule {
        /// Radius, m.
        radius_m: f64,
        /// Length of the cylindrical part, m.
        length_m: f64,
    },
    /// A mesh file, as written in the URDF (resolve it with [`MeshResolver`]).
    Mesh {
        /// The URI (`package://…`, `file://…`, absolute or relative path).
        uri: String,
        /// Scale per axis.
        scale: [f64; 3],
    },
}

/// One `<visual>` of a link.
#[derive(Debug, Clone, PartialEq)]
pub struct Visual {
    /// The link's name.
    pub link: String,
    /// The link's frame index in the model.
    pub frame: usize,
    /// Pose of the visual in the link frame.
    pub frame_from_visual: Pose,
    /// Geometry.
    pub geometry: VisualGeometry,
    /// Colour (RGBA, 0..1) from the visual's material, or the robot-level material it names.
    pub rgba: Option<[f64; 4]>,
}

/// The largest mesh file ropa reads, bytes.
pub const MAX_MESH_BYTES: u64 = 256 << 20;
/// The most triangles one mesh file may hold.
pub const MAX_MESH_TRIANGLES: usize = 8_000_000;
/// How deep below a package-path entry a package is searched for.
pub const PACKAGE_SEARCH_DEPTH: usize = 4;

/// One part of a mesh file with one material: triangles over its own vertices.
#[derive(Debug, Clone, PartialEq)]
pub struct SubMesh {
    /// Vertex positions in the mesh file's frame, m (unit and up axis applied, not the URDF scale).
    pub positions: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise as the file gives them (every index < `positions.len()`).
    pub triangles: Vec<[u32; 3]>,
    /// The part's diffuse colour in the file, if it has one.
    pub rgba: Option<[f32; 4]>,
}

/// A mesh file, read.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshFile {
    /// The file.
    pub path: PathBuf,
    /// Its parts, one per material.
    pub parts: Vec<SubMesh>,
}

impl MeshFile {
    /// Triangles over all parts.
    pub fn triangle_count(&self) -> usize {
        self.parts.iter().map(|p| p.triangles.len()).sum()
    }
}

fn mesh_error(link: &str, uri: &str, reason: String) -> RobotError {
    RobotError::Mesh {
        link: link.to_string(),
        uri: uri.to_string(),
        reason,
    }
}

/// Resolves mesh URIs of one URDF (see the module doc).
#[derive(Debug, Clone)]
pub struct MeshResolver {
    urdf_dir: PathBuf,
    package_dirs: Vec<PathBuf>,
    ros_package_path: Vec<PathBuf>,
}

impl MeshResolver {
    /// A resolver for the URDF at `urdf`, with the configured `package_dirs` and `ROS_PACKAGE_PATH`
    /// from the environment.
    pub fn new(urdf: &Path, package_dirs: &[PathBuf]) -> Self {
        let ros = std::env::var_os("ROS_PACKAGE_PATH")
            .map(|v| {
                std::env::split_paths(&v)
                    .filter(|p| !p.as_os_str().is_empty())
                    .collect()
            })
            .unwrap_or_default();
        Self::with_ros_package_path(urdf, package_dirs, ros)
    }

    /// [`MeshResolver::new`] with an explicit package path instead of the environment's.
    pub fn with_ros_package_path(
        urdf: &Path,
        package_dirs: &[PathBuf],
        ros_package_path: Vec<PathBuf>,
    ) -> Self {
        MeshResolver {
            urdf_dir: urdf.parent().unwrap_or(Path::new(".")).to_path_buf(),
            package_dirs: package_dirs.to_vec(),
            ros_package_path,
        }
    }

    /// Where a relative, absolute or `file://` URI points (without looking at the file system);
    /// `None` for `package://` URIs.
    pub fn candidate(&self, uri: &str) -> Option<PathBuf> {
        if uri.starts_with("package://") || (uri.contains("://") && !uri.starts_with("file://")) {
            return None;
        }
        let p = Path::new(uri.strip_prefix("file://").unwrap_or(uri));
        Some(if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.urdf_dir.join(p)
        })
    }

    /// The file `uri` (of a visual of `link`) names; an error names the link, the URI and where it
    /// was looked for.
    pub fn resolve(&self, link: &str, uri: &str) -> Result<PathBuf, RobotError> {
        let err = |reason: String| mesh_error(link, uri, reason);
        let path = if let Some(rest) = uri.strip_prefix("package://") {
            let (package, file) = rest
                .split_once('/')
                .ok_or_else(|| err("a package URI needs package://PACKAGE/PATH".to_string()))?;
            if package.is_empty() || file.is_empty() {
                return Err(err("a package URI needs package://PACKAGE/PATH".into()));
            }
            let roots: Vec<&PathBuf> = self
                .package_dirs
                .iter()
                .chain(&self.ros_package_path)
                .collect();
            let Some(dir) = roots.iter().find_map(|r| find_package(r, package)) else {
                let list = |v: &[PathBuf]| {
                    if v.is_empty() {
                        "none".to_string()
                    } else {
                        v.iter()
                            .map(|p| p.display().to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    }
                };
                return Err(err(format!(
                    "package {package:?} not found in [rig] package_dirs ({}) or ROS_PACKAGE_PATH ({})",
                    list(&self.package_dirs),
                    list(&self.ros_package_path)
                )));
            };
            dir.join(file)
        } else if let Some(rest) = uri.strip_prefix("file://") {
            PathBuf::from(rest)
        } else if uri.contains("://") {
            return Err(err(
                "only package://, file:// and file paths are supported".into()
            ));
        } else {
            let p = Path::new(uri);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                self.urdf_dir.join(p)
            }
        };
        if !path.is_file() {
            return Err(err(format!("{} does not exist", path.display())));
        }
        Ok(path)
    }
}

fn package_name(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("package.xml")).ok()?;
    let start = text.find("<name>")? + "<name>".len();
    let end = text[start..].find("</name>")? + start;
    Some(text[start..end].trim().to_string())
}

fn is_package(dir: &Path, package: &str) -> bool {
    match package_name(dir) {
        Some(name) => name == package,
        None => dir.file_name().is_some_and(|n| n == package) && dir.is_dir(),
    }
}

/// The directory of `package` at or below `root`, searched breadth-first.
fn find_package(root: &Path, package: &str) -> Option<PathBuf> {
    let mut level = vec![root.to_path_buf()];
    for _ in 0..=PACKAGE_SEARCH_DEPTH {
        let mut next = Vec::new();
        for dir in &level {
            if is_package(dir, package) {
                return Some(dir.clone());
            }
            let Ok(entries) = std::fs::read_dir(dir) else {
                continue;
            };
            let mut subdirs: Vec<PathBuf> = entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.is_dir()
                        && !p
                            .file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with('.'))
                })
                .collect();
            subdirs.sort();
            next.extend(subdirs);
        }
        level = next;
        if level.is_empty() {
            break;
        }
    }
    None
}

/// The up axis a COLLADA document declares (`None` for other files or when it says nothing).
fn collada_up_axis(bytes: &[u8]) -> Option<char> {
    let head = &bytes[..bytes.len().min(64 << 10)];
    let text = String::from_utf8_lossy(head);
    let start = text.find("<up_axis>")? + "<up_axis>".len();
    let end = text[start..].find("</up_axis>")? + start;
    text[start..end].trim().chars().next()
}

/// Read a mesh file (for a visual of `link` written as `uri`): every part with its triangles checked.
pub fn load_mesh_file(link: &str, uri: &str, path: &Path) -> Result<MeshFile, RobotError> {
    let err = |reason: String| mesh_error(link, uri, format!("{}: {reason}", path.display()));
    let len = std::fs::metadata(path)
        .map_err(|e| err(e.to_string()))?
        .len();
    if len > MAX_MESH_BYTES {
        return Err(err(format!(
            "{len} bytes: larger than a mesh ropa reads ({MAX_MESH_BYTES} bytes)"
        )));
    }
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    parse_mesh(link, uri, path, &bytes)
}

/// [`load_mesh_file`] of bytes already read; `path` names the file (and its extension the format).
pub fn parse_mesh(
    link: &str,
    uri: &str,
    path: &Path,
    bytes: &[u8],
) -> Result<MeshFile, RobotError> {
    let err = |reason: String| mesh_error(link, uri, format!("{}: {reason}", path.display()));
    if bytes.len() as u64 > MAX_MESH_BYTES {
        return Err(err(format!(
            "{} bytes: larger than a mesh ropa reads ({MAX_MESH_BYTES} bytes)",
            bytes.len()
        )));
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if !["stl", "obj", "dae"].contains(&ext.as_str()) {
        return Err(err(format!(
            "unsupported mesh format {ext:?} (STL, OBJ and COLLADA .dae are read)"
        )));
    }
    let scene = mesh_loader::Loader::default()
        .load_from_slice(bytes, path)
        .map_err(|e| err(e.to_string()))?;
    let (up, instances) = if ext == "dae" {
        let text = std::str::from_utf8(bytes).map_err(|e| err(format!("not UTF-8 text: {e}")))?;
        (
            collada_up_axis(bytes),
            Some(collada_instances(text).map_err(err)?),
        )
    } else {
        (None, None)
    };
    let turn = |v: [f32; 3]| -> [f32; 3] {
        match up {
            Some('Y') | Some('y') => [v[0], -v[2], v[1]],
            Some('X') | Some('x') => [-v[2], v[1], v[0]],
            _ => v,
        }
    };
    let mut parts = Vec::with_capacity(scene.meshes.len());
    let mut triangles_total = 0usize;
    for (i, mesh) in scene.meshes.iter().enumerate() {
        if mesh.faces.is_empty() {
            continue;
        }
        // the node transform mesh-loader skipped, if it did (COLLADA only)
        let mut fix: Option<[[f64; 4]; 4]> = None;
        if let Some(map) = &instances {
            match map.get(&mesh.name).map(Vec::as_slice) {
                None | Some([]) => continue, // not in the scene: not drawn
                Some([t]) => {
                    if mesh_loader_skips(t) && !is_identity(t, 1e-9) {
                        fix = Some(*t);
                    }
                }
                Some(many) => {
                    return Err(err(format!(
                        "geometry {:?} is instanced by {} nodes; ropa reads each geometry once (export the mesh with its instances merged)",
                        mesh.name,
                        many.len()
                    )))
                }
            }
        }
        triangles_total += mesh.faces.len();
        if triangles_total > MAX_MESH_TRIANGLES {
            return Err(err(format!(
                "more than {MAX_MESH_TRIANGLES} triangles: larger than a mesh ropa reads"
            )));
        }
        let n = mesh.vertices.len();
        if let Some(f) = mesh
            .faces
            .iter()
            .find(|f| f.iter().any(|&k| k as usize >= n))
        {
            return Err(err(format!(
                "part {i}: face {f:?} refers to a vertex beyond its {n} vertices"
            )));
        }
        if mesh.vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(err(format!("part {i}: a vertex is not finite")));
        }
        let rgba = scene
            .materials
            .get(i)
            .and_then(|m| m.color.diffuse)
            .map(|c| [c[0], c[1], c[2], c[3]]);
        let place = |v: [f32; 3]| -> [f32; 3] {
            match &fix {
                None => v,
                Some(t) => {
                    let p = [f64::from(v[0]), f64::from(v[1]), f64::from(v[2])];
                    let r = |k: usize| t[k][0] * p[0] + t[k][1] * p[1] + t[k][2] * p[2] + t[k][3];
                    [r(0) as f32, r(1) as f32, r(2) as f32]
                }
            }
        };
        parts.push(SubMesh {
            positions: mesh.vertices.iter().map(|&v| turn(place(v))).collect(),
            triangles: mesh.faces.clone(),
            rgba,
        });
    }
    if parts.is_empty() {
        return Err(err("holds no triangles".into()));
    }
    Ok(MeshFile {
        path: path.to_path_buf(),
        parts,
    })
}

type Matrix = [[f64; 4]; 4];

fn mat_mul(a: &Matrix, b: &Matrix) -> Matrix {
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

const IDENTITY: Matrix = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn is_identity(m: &Matrix, eps: f64) -> bool {
    (0..4).all(|i| (0..4).all(|j| (m[i][j] - IDENTITY[i][j]).abs() <= eps))
}

/// mesh-loader 0.1.13 treats a transform whose every entry is within 0.01 of the identity's as the
/// identity (and applies nothing).
fn mesh_loader_skips(m: &Matrix) -> bool {
    is_identity(m, 0.01)
}

fn floats(text: &str, n: usize, what: &str) -> Result<Vec<f64>, String> {
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse::<f64>().map_err(|e| format!("{what}: {t:?}: {e}")))
        .collect::<Result<_, _>>()?;
    if v.len() != n || v.iter().any(|x| !x.is_finite()) {
        return Err(format!(
            "{what}: expected {n} finite numbers, got {:?}",
            text.trim()
        ));
    }
    Ok(v)
}

/// The transform of one node's own transform elements, in document order.
fn node_local(node: roxmltree::Node<'_, '_>) -> Result<Matrix, String> {
    let mut m = IDENTITY;
    for c in node.children().filter(|c| c.is_element()) {
        let text = c.text().unwrap_or("");
        let t: Matrix = match c.tag_name().name() {
            "matrix" => {
                let f = floats(text, 16, "<matrix>")?;
                [
                    [f[0], f[1], f[2], f[3]],
                    [f[4], f[5], f[6], f[7]],
                    [f[8], f[9], f[10], f[11]],
                    [f[12], f[13], f[14], f[15]],
                ]
            }
            "translate" => {
                let f = floats(text, 3, "<translate>")?;
                let mut t = IDENTITY;
                t[0][3] = f[0];
                t[1][3] = f[1];
                t[2][3] = f[2];
                t
            }
            "scale" => {
                let f = floats(text, 3, "<scale>")?;
                let mut t = IDENTITY;
                t[0][0] = f[0];
                t[1][1] = f[1];
                t[2][2] = f[2];
                t
            }
            "rotate" => {
                let f = floats(text, 4, "<rotate>")?;
                let axis = nalgebra::Vector3::new(f[0], f[1], f[2]);
                let Some(axis) = nalgebra::Unit::try_new(axis, 1e-12) else {
                    continue;
                };
                let r = nalgebra::Rotation3::from_axis_angle(&axis, f[3].to_radians());
                let mut t = IDENTITY;
                for (i, row) in t.iter_mut().enumerate().take(3) {
                    for (j, v) in row.iter_mut().enumerate().take(3) {
                        *v = r[(i, j)];
                    }
                }
                t
            }
            "lookat" | "skew" => {
                return Err(format!(
                    "node transform <{}> is not supported (bake it into the vertices)",
                    c.tag_name().name()
                ))
            }
            _ => continue,
        };
        m = mat_mul(&m, &t);
    }
    Ok(m)
}

/// For each geometry id of a COLLADA document, the world transform of every node of the scene that
/// instances it (the node chain from the visual scene down, the document's unit at the root).
pub fn collada_instances(text: &str) -> Result<HashMap<String, Vec<Matrix>>, String> {
    let doc = roxmltree::Document::parse_with_options(
        text,
        roxmltree::ParsingOptions {
            allow_dtd: false,
            nodes_limit: 50_000_000,
        },
    )
    .map_err(|e| format!("not a COLLADA document: {e}"))?;
    let root = doc.root_element();
    let unit = root
        .descendants()
        .find(|n| n.has_tag_name("unit"))
        .and_then(|n| n.attribute("meter"))
        .map(|m| {
            m.trim()
                .parse::<f64>()
                .map_err(|e| format!("<unit meter={m:?}>: {e}"))
        })
        .transpose()?
        .unwrap_or(1.0);
    let mut scale = IDENTITY;
    for (i, row) in scale.iter_mut().enumerate().take(3) {
        row[i] = unit;
    }
    // the scene shown: <scene><instance_visual_scene url="#id"/>, else the first visual scene
    let wanted = root
        .children()
        .find(|n| n.has_tag_name("scene"))
        .and_then(|s| {
            s.children()
                .find(|n| n.has_tag_name("instance_visual_scene"))
        })
        .and_then(|i| i.attribute("url"))
        .map(|u| u.trim_start_matches('#').to_string());
    let scenes: Vec<roxmltree::Node<'_, '_>> = root
        .descendants()
        .filter(|n| n.has_tag_name("visual_scene"))
        .collect();
    let scene = match &wanted {
        Some(id) => scenes
            .iter()
            .find(|s| s.attribute("id") == Some(id.as_str())),
        None => scenes.first(),
    };
    let mut out: HashMap<String, Vec<Matrix>> = HashMap::new();
    let Some(scene) = scene else {
        return Ok(out);
    };
    let mut stack: Vec<(roxmltree::Node<'_, '_>, Matrix)> = scene
        .children()
        .filter(|n| n.has_tag_name("node"))
        .map(|n| (n, scale))
        .collect();
    let mut visited = 0usize;
    while let Some((node, parent)) = stack.pop() {
        visited += 1;
        if visited > 1_000_000 {
            return Err("more than 1,000,000 scene nodes".into());
        }
        let world = mat_mul(&parent, &node_local(node)?);
        for c in node.children().filter(|c| c.is_element()) {
            match c.tag_name().name() {
                "node" => stack.push((c, world)),
                "instance_geometry" => {
                    if let Some(url) = c.attribute("url") {
                        out.entry(url.trim_start_matches('#').to_string())
                            .or_default()
                            .push(world);
                    }
                }
                "instance_node" => return Err(
                    "<instance_node> is not supported (export the scene without node instances)"
                        .into(),
                ),
                _ => {}
            }
        }
    }
    Ok(out)
}

/// Mesh files read once each, however many visuals (or arms) use them.
#[derive(Debug, Default)]
pub struct MeshCache {
    files: HashMap<PathBuf, Arc<MeshFile>>,
}

impl MeshCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// Make `file` the mesh found at `path` (a model whose files travel inside the program, like the
    /// demo twin's): a relative or absolute URI pointing there is served from memory.
    pub fn preload(&mut self, path: PathBuf, file: Arc<MeshFile>) {
        self.files.insert(path, file);
    }

    /// The mesh of a visual of `link` written as `uri`, resolved by `resolver`.
    pub fn load(
        &mut self,
        resolver: &MeshResolver,
        link: &str,
        uri: &str,
    ) -> Result<Arc<MeshFile>, RobotError> {
        if let Some(m) = resolver.candidate(uri).and_then(|p| self.files.get(&p)) {
            return Ok(m.clone());
        }
        let path = resolver.resolve(link, uri)?;
        let key = path.canonicalize().unwrap_or_else(|_| path.clone());
        if let Some(m) = self.files.get(&key) {
            return Ok(m.clone());
        }
        let mesh = Arc::new(load_mesh_file(link, uri, &path)?);
        self.files.insert(key, mesh.clone());
        Ok(mesh)
    }
}

/// The visuals of `link` (frame `frame`), from its URDF element; `materials` are the robot-level ones.
pub(crate) fn link_visuals(
    path: &Path,
    link: &urdf_rs::Link,
    frame: usize,
    materials: &[urdf_rs::Material],
) -> Result<Vec<Visual>, RobotError> {
    let invalid = |reason: String| RobotError::Invalid {
        path: path.to_path_buf(),
        reason: format!("link {:?} visual: {reason}", link.name),
    };
    let mut out = Vec::with_capacity(link.visual.len());
    for v in &link.visual {
        let o = &v.origin;
        if !o.xyz.iter().chain(o.rpy.iter()).all(|x| x.is_finite()) {
            return Err(invalid(format!(
                "origin xyz {:?} / rpy {:?} is not finite",
                o.xyz.0, o.rpy.0
            )));
        }
        let positive = |what: &str, values: &[f64]| -> Result<(), RobotError> {
            if values.iter().all(|x| x.is_finite() && *x > 0.0) {
                Ok(())
            } else {
                Err(invalid(format!("{what} {values:?} must be finite and > 0")))
            }
        };
        let geometry = match &v.geometry {
            urdf_rs::Geometry::Box { size } => {
                positive("box size", &size.0)?;
                VisualGeometry::Box { size_m: size.0 }
            }
            urdf_rs::Geometry::Cylinder { radius, length } => {
                positive("cylinder radius/length", &[*radius, *length])?;
                VisualGeometry::Cylinder {
                    radius_m: *radius,
                    length_m: *length,
                }
            }
            urdf_rs::Geometry::Capsule { radius, length } => {
                positive("capsule radius/length", &[*radius, *length])?;
                VisualGeometry::Capsule {
                    radius_m: *radius,
                    length_m: *length,
                }
            }
            urdf_rs::Geometry::Sphere { radius } => {
                positive("sphere radius", &[*radius])?;
                VisualGeometry::Sphere { radius_m: *radius }
            }
            urdf_rs::Geometry::Mesh { filename, scale } => {
                let scale = scale.map(|s| s.0).unwrap_or([1.0; 3]);
                if !scale.iter().all(|s| s.is_finite() && *s != 0.0) {
                    return Err(invalid(format!(
                        "mesh {filename:?}: scale {scale:?} must be finite and non-zero"
                    )));
                }
                if filename.trim().is_empty() {
                    return Err(invalid("mesh filename is empty".into()));
                }
                VisualGeometry::Mesh {
                    uri: filename.trim().to_string(),
                    scale,
                }
            }
        };
        let rgba = v.material.as_ref().and_then(|m| {
            m.color.as_ref().map(|c| c.rgba.0).or_else(|| {
                materials
                    .iter()
                    .find(|r| !m.name.is_empty() && r.name == m.name)
                    .and_then(|r| r.color.as_ref().map(|c| c.rgba.0))
            })
        });
        if let Some(c) = rgba {
            if !c.iter().all(|x| x.is_finite()) {
                return Err(invalid(format!("material colour {c:?} is not finite")));
            }
        }
        out.push(Visual {
            link: link.name.clone(),
            frame,
            frame_from_visual: super::pose_from_xyz_rpy(o.xyz.0, o.rpy.0),
            geometry,
            rgba,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ropa-visual-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A binary STL of one triangle.
    fn stl_triangle(path: &Path, tri: [[f32; 3]; 3]) {
        let mut b = vec![0u8; 80];
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&[0u8; 12]);
        for v in tri {
            for c in v {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        b.extend_from_slice(&[0u8; 2]);
        std::fs::write(path, b).unwrap();
    }

    #[test]
    fn package_uris_resolve_as_ros_resolves_them() {
        let root = tmp("pkg");
        // a workspace: src/my_robot_description (package.xml names it), meshes inside
        let pkg = root.join("ws/src/my_robot_description");
        std::fs::create_dir_all(pkg.join("meshes/visual")).unwrap();
        std::fs::write(
            pkg.join("package.xml"),
            "<package><name>my_robot_description</name></package>",
        )
        .unwrap();
        stl_triangle(
            &pkg.join("meshes/visual/link.stl"),
            [[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        );
        let urdf = root.join("elsewhere/robot.urdf");
        let uri = "package://my_robot_description/meshes/visual/link.stl";
        // not configured: the error names the link, the URI and where it looked
        let none = MeshResolver::with_ros_package_path(&urdf, &[], Vec::new());
        let e = none.resolve("forearm", uri).unwrap_err().to_string();
        assert!(
            e.contains("forearm") && e.contains(uri) && e.contains("ROS_PACKAGE_PATH"),
            "{e}"
        );
        // found through ROS_PACKAGE_PATH (the workspace's src, searched below)
        let ros = MeshResolver::with_ros_package_path(&urdf, &[], vec![root.join("ws/src")]);
        assert_eq!(
            ros.resolve("forearm", uri).unwrap(),
            pkg.join("meshes/visual/link.stl")
        );
        // package_dirs: the package itself, or its parent, and before ROS_PACKAGE_PATH
        for dir in [pkg.clone(), root.join("ws/src"), root.join("ws")] {
            let r = MeshResolver::with_ros_package_path(&urdf, &[dir], Vec::new());
            assert_eq!(
                r.resolve("forearm", uri).unwrap(),
                pkg.join("meshes/visual/link.stl")
            );
        }
        // a relative URI is relative to the URDF; file:// is absolute
        std::fs::create_dir_all(root.join("elsewhere/meshes")).unwrap();
        stl_triangle(
            &root.join("elsewhere/meshes/a.stl"),
            [[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        );
        assert_eq!(
            none.resolve("x", "meshes/a.stl").unwrap(),
            root.join("elsewhere/meshes/a.stl")
        );
        let abs = format!("file://{}", root.join("elsewhere/meshes/a.stl").display());
        assert!(none.resolve("x", &abs).is_ok());
        let e = none
            .resolve("x", "meshes/missing.stl")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("missing.stl") && e.contains("does not exist"),
            "{e}"
        );
        let e = none
            .resolve("x", "http://example.com/a.stl")
            .unwrap_err()
            .to_string();
        assert!(e.contains("package://"), "{e}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn mesh_files_are_read_and_checked() {
        let root = tmp("load");
        let stl = root.join("t.stl");
        stl_triangle(&stl, [[0.0; 3], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]);
        let m = load_mesh_file("l", "t.stl", &stl).unwrap();
        assert_eq!(m.triangle_count(), 1);
        assert_eq!(m.parts[0].positions.len(), 3);
        // an OBJ with a bad index is refused, naming the file
        let obj = root.join("bad.obj");
        std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
        let e = load_mesh_file("link_x", "bad.obj", &obj)
            .unwrap_err()
            .to_string();
        assert!(e.contains("link_x") && e.contains("bad.obj"), "{e}");
        // an unknown format and an unreadable file
        let ply = root.join("a.ply");
        std::fs::write(&ply, "ply\n").unwrap();
        let e = load_mesh_file("l", "a.ply", &ply).unwrap_err().to_string();
        assert!(e.contains("unsupported"), "{e}");
        let junk = root.join("junk.stl");
        std::fs::write(&junk, [1u8, 2, 3]).unwrap();
        assert!(load_mesh_file("l", "junk.stl", &junk).is_err());
        // COLLADA with Y up is turned to z up
        let dae = root.join("y.dae");
        std::fs::write(&dae, COLLADA_Y_UP).unwrap();
        let m = load_mesh_file("l", "y.dae", &dae).unwrap();
        let top = m.parts[0]
            .positions
            .iter()
            .fold(f32::MIN, |a, p| a.max(p[2]));
        assert!(
            (top - 2.0).abs() < 1e-6,
            "the file's y = 2 becomes z = 2: {top}"
        );
        let _ = std::fs::remove_dir_all(&root);
    }

    /// Node transforms are honoured, the small ones mesh-loader drops included; a geometry
    /// instanced twice is refused and one no node instances is not drawn.
    #[test]
    fn collada_node_transforms_are_applied() {
        let root = tmp("dae");
        let min_x = |m: &MeshFile| {
            m.parts[0]
                .positions
                .iter()
                .fold(f32::MAX, |a, p| a.min(p[0]))
        };
        for (node, expected) in [
            ("<translate>0.003 0 0</translate>", 0.003f32),
            ("<translate>0.5 0 0</translate>", 0.5),
            (
                "<matrix>1 0 0 0.004 0 1 0 0 0 0 1 0 0 0 0 1</matrix>",
                0.004,
            ),
        ] {
            let text = COLLADA_Y_UP
                .replace("<up_axis>Y_UP</up_axis>", "<up_axis>Z_UP</up_axis>")
                .replace(r#"meter="0.01""#, r#"meter="1""#)
                .replace("0 0 0 100 0 0 0 200 0", "0 0 0 1 0 0 0 2 0")
                .replace(r#"<node id="n">"#, &format!(r#"<node id="n">{node}"#));
            let dae = root.join("t.dae");
            std::fs::write(&dae, text).unwrap();
            let m = load_mesh_file("l", "t.dae", &dae).unwrap();
            assert!((min_x(&m) - expected).abs() < 1e-6, "{node}: {}", min_x(&m));
        }
        let twice = COLLADA_Y_UP.replace(
            r##"<node id="n"><instance_geometry url="#tri"/></node>"##,
            r##"<node id="n"><instance_geometry url="#tri"/></node><node id="m"><instance_geometry url="#tri"/></node>"##,
        );
        let dae = root.join("twice.dae");
        std::fs::write(&dae, twice).unwrap();
        let e = load_mesh_file("l", "twice.dae", &dae)
            .unwrap_err()
            .to_string();
        assert!(e.contains("instanced by 2 nodes"), "{e}");
        let none = COLLADA_Y_UP.replace(r##"<instance_geometry url="#tri"/>"##, "");
        let dae = root.join("none.dae");
        std::fs::write(&dae, none).unwrap();
        let e = load_mesh_file("l", "none.dae", &dae)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no triangles"), "{e}");
        let _ = std::fs::remove_dir_all(&root);
    }

    /// One triangle whose apex is at y = 2 in a Y_UP document, in centimetres.
    const COLLADA_Y_UP: &str = r##"<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="centimeter" meter="0.01"/><up_axis>Y_UP</up_axis></asset>
  <library_geometries>
    <geometry id="tri" name="tri">
      <mesh>
        <source id="tri-pos">
          <float_array id="tri-pos-array" count="9">0 0 0 100 0 0 0 200 0</float_array>
          <technique_common>
            <accessor source="#tri-pos-array" count="3" stride="3">
              <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
            </accessor>
          </technique_common>
        </source>
        <vertices id="tri-vtx"><input semantic="POSITION" source="#tri-pos"/></vertices>
        <triangles count="1"><input semantic="VERTEX" source="#tri-vtx" offset="0"/><p>0 1 2</p></triangles>
      </mesh>
    </geometry>
  </library_geometries>
  <library_visual_scenes>
    <visual_scene id="scene"><node id="n"><instance_geometry url="#tri"/></node></visual_scene>
  </library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
"##;
}

//! The geometry pass (labels, depth, normals of meshes), headless on whatever adapter wgpu picks
//! (lavapipe in CI), against known answers: the exact depth and normal of planes, the projection of a
//! convex mesh's visible faces, and a second rasteriser (written here, on the CPU) drawing a real
//! robot mesh; the rig's meshed URDFs posed as labelled parts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: failing loudly is the point

use std::path::Path;
use std::time::Duration;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use ropa::render::{
    Camera, GeometryJob, GeometryPart, Light, Primitive, RenderContext, Scene, Shape, TriangleMesh,
};

fn ctx() -> RenderContext {
    RenderContext::new()
        .expect("renderer context")
        .with_timeout(Duration::from_secs(60))
}

fn part(mesh: ropa::render::MeshId, pose: Isometry3<f64>, label: u32) -> GeometryPart {
    GeometryPart {
        primitive: Primitive {
            shape: Shape::Mesh {
                mesh,
                scale: Vector3::repeat(1.0),
            },
            world_from_shape: pose,
            colour: [200, 200, 200],
        },
        label,
    }
}

/// A unit square in z = 0 (two triangles).
fn square() -> TriangleMesh {
    TriangleMesh {
        positions: vec![
            [-0.5, -0.5, 0.0],
            [0.5, -0.5, 0.0],
            [0.5, 0.5, 0.0],
            [-0.5, 0.5, 0.0],
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    }
}

fn camera(w: u32, h: u32) -> Camera {
    let mut c = Camera::pinhole(
        w,
        h,
        [
            0.9 * f64::from(w),
            0.9 * f64::from(w),
            0.5 * f64::from(w) - 0.5,
            0.5 * f64::from(h) - 0.5,
        ],
        Isometry3::identity(),
    );
    c.far_m = 10.0;
    c
}

/// Depth of a tilted plane at every pixel centre is the ray–plane intersection; its normal faces the
/// camera; nothing is drawn outside it.
#[test]
fn geometry_depth_and_normal_of_a_tilted_plane_are_exact() {
    let mut ctx = ctx();
    let cam = camera(96, 72);
    let mesh = ctx.add_mesh(&square(), "square").unwrap();
    // a 3 m square at 1.7 m, turned 35° about y (its normal leans away from the camera's axis)
    let pose = Isometry3::from_parts(
        Translation3::new(0.05, -0.03, 1.7),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 35f64.to_radians()),
    );
    let mut p = part(mesh, pose, 7);
    p.primitive.shape = Shape::Mesh {
        mesh,
        scale: Vector3::new(1.4, 1.0, 1.0),
    };
    let f = ctx
        .render_geometry(GeometryJob {
            camera: &cam,
            parts: std::slice::from_ref(&p),
        })
        .unwrap();
    let n = pose.rotation * Vector3::z();
    let c = pose.translation.vector;
    let (mut worst, mut covered) = (0.0f64, 0usize);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let i = (y * cam.width + x) as usize;
            let ray = Vector3::new(
                (f64::from(x) - cam.cx) / cam.fx,
                (f64::from(y) - cam.cy) / cam.fy,
                1.0,
            );
            let t = n.dot(&c) / n.dot(&ray);
            let hit = ray * t;
            let local = pose.inverse_transform_point(&Point3::from(hit));
            let inside = local.x.abs() < 0.5 * 1.4 - 1e-3 && local.y.abs() < 0.5 - 1e-3;
            let outside = local.x.abs() > 0.5 * 1.4 + 1e-3 || local.y.abs() > 0.5 + 1e-3;
            if inside {
                assert_eq!(f.label[i], 7, "pixel {x},{y}");
                worst = worst.max((f64::from(f.depth_m[i]) - hit.z).abs());
                let nn = Vector3::from(f.normal[i].map(f64::from));
                // the normal faces the camera (towards -ray)
                let facing = if n.dot(&ray) < 0.0 { n } else { -n };
                assert!((nn - facing).norm() < 1e-4, "normal {nn:?} vs {facing:?}");
                covered += 1;
            } else if outside {
                assert_eq!(f.label[i], 0, "pixel {x},{y} is outside the plane");
                assert_eq!(f.depth_m[i], 0.0);
            }
        }
    }
    assert!(covered > 1000, "{covered}");
    assert!(worst < 2e-5, "depth error {worst} m");
}

/// The nearer of two overlapping parts wins its pixels; each keeps its own label.
#[test]
fn geometry_labels_are_those_of_the_nearest_part() {
    let mut ctx = ctx();
    let cam = camera(64, 48);
    let mesh = ctx.add_mesh(&square(), "square").unwrap();
    let far = part(mesh, Isometry3::translation(0.0, 0.0, 2.0), 1);
    let near = part(mesh, Isometry3::translation(0.3, 0.0, 1.0), 4097);
    let f = ctx
        .render_geometry(GeometryJob {
            camera: &cam,
            parts: &[far, near],
        })
        .unwrap();
    let centre = (24 * 64 + 32) as usize;
    // (0,0) at 1 m: x_near in [-0.2, 0.8] covers the centre
    assert_eq!(f.label[centre], 4097);
    assert!((f.depth_m[centre] - 1.0).abs() < 1e-5);
    // column 19 at 2 m (x = -0.43 m) is inside the far square, left of the near one (-0.22 m at 1 m)
    let left = (24 * 64 + 19) as usize;
    assert_eq!(f.label[left], 1);
    assert!((f.depth_m[left] - 2.0).abs() < 1e-5);
    // an empty part list draws nothing; a zero label is refused
    let empty = ctx
        .render_geometry(GeometryJob {
            camera: &cam,
            parts: &[],
        })
        .unwrap();
    assert!(empty.label.iter().all(|&l| l == 0));
    let bad = part(mesh, Isometry3::translation(0.0, 0.0, 2.0), 0);
    let e = ctx
        .render_geometry(GeometryJob {
            camera: &cam,
            parts: &[bad],
        })
        .unwrap_err()
        .to_string();
    assert!(e.contains("label"), "{e}");
}

/// An icosphere-like convex mesh: every face whose normal faces the camera is visible, so its
/// centroid projects (pinhole) onto a pixel labelled with the mesh, at the centroid's depth.
#[test]
fn projected_face_centroids_of_a_convex_mesh_are_labelled_at_their_depth() {
    let mut ctx = ctx();
    let cam = camera(160, 120);
    // a UV sphere of radius 0.2 with 24 x 12 faces
    let (seg, rings) = (24u32, 12u32);
    let mut positions = Vec::new();
    for r in 0..=rings {
        let th = std::f64::consts::PI * f64::from(r) / f64::from(rings);
        for s in 0..seg {
            let ph = 2.0 * std::f64::consts::PI * f64::from(s) / f64::from(seg);
            positions.push([
                (0.2 * th.sin() * ph.cos()) as f32,
                (0.2 * th.sin() * ph.sin()) as f32,
                (0.2 * th.cos()) as f32,
            ]);
        }
    }
    let mut triangles = Vec::new();
    for r in 0..rings {
        for s in 0..seg {
            let a = r * seg + s;
            let b = r * seg + (s + 1) % seg;
            let c = (r + 1) * seg + s;
            let d = (r + 1) * seg + (s + 1) % seg;
            if r != 0 {
                triangles.push([a, c, b]);
            }
            if r != rings - 1 {
                triangles.push([b, c, d]);
            }
        }
    }
    let mesh = TriangleMesh {
        positions,
        triangles,
    };
    let id = ctx.add_mesh(&mesh, "sphere").unwrap();
    let pose = Isometry3::from_parts(
        Translation3::new(0.1, -0.05, 1.3),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7),
    );
    let f = ctx
        .render_geometry(GeometryJob {
            camera: &cam,
            parts: &[part(id, pose, 3)],
        })
        .unwrap();
    let mut checked = 0;
    for t in &mesh.triangles {
        let p: Vec<Vector3<f64>> = t
            .iter()
            .map(|&i| {
                let v = mesh.positions[i as usize];
                (pose * Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))).coords
            })
            .collect();
        let centroid = (p[0] + p[1] + p[2]) / 3.0;
        let normal = (p[1] - p[0]).cross(&(p[2] - p[0]));
        // clearly facing the camera (not grazing): visible on a convex body
        if normal.normalize().dot(&(-centroid.normalize())) < 0.3 {
            continue;
        }
        let (u, v, z) = cam.project(&Point3::from(centroid)).unwrap();
        let i = (v.round() as u32 * cam.width + u.round() as u32) as usize;
        assert_eq!(
            f.label[i], 3,
            "face centroid at ({u:.1}, {v:.1}) not labelled"
        );
        // the pixel centre is within half a pixel of the centroid: the depth within the face's slope
        assert!(
            (f64::from(f.depth_m[i]) - z).abs() < 0.01,
            "{} vs {z}",
            f.depth_m[i]
        );
        checked += 1;
    }
    assert!(checked > 50, "{checked}");
}

/// A second rasteriser on the CPU: pixel centres inside each projected triangle (inclusive edges),
/// nearest depth wins. Returns the covered mask.
fn cpu_mask(cam: &Camera, mesh: &ropa::robot::visual::SubMesh, pose: &Isometry3<f64>) -> Vec<bool> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut z = vec![f64::INFINITY; w * h];
    for t in &mesh.triangles {
        let q: Vec<(f64, f64, f64)> = t
            .iter()
            .map(|&i| {
                let v = mesh.positions[i as usize];
                let p = pose * Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
                cam.project(&p).unwrap()
            })
            .collect();
        let area = (q[1].0 - q[0].0) * (q[2].1 - q[0].1) - (q[2].0 - q[0].0) * (q[1].1 - q[0].1);
        if area.abs() < 1e-12 {
            continue;
        }
        let lo = |k: usize| {
            q.iter()
                .map(|c| if k == 0 { c.0 } else { c.1 })
                .fold(f64::MAX, f64::min)
        };
        let hi = |k: usize| {
            q.iter()
                .map(|c| if k == 0 { c.0 } else { c.1 })
                .fold(f64::MIN, f64::max)
        };
        let x0 = lo(0).ceil().max(0.0) as i64;
        let x1 = hi(0).floor().min(w as f64 - 1.0) as i64;
        let y0 = lo(1).ceil().max(0.0) as i64;
        let y1 = hi(1).floor().min(h as f64 - 1.0) as i64;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64, y as f64);
                let e = |a: (f64, f64, f64), b: (f64, f64, f64)| {
                    (b.0 - a.0) * (py - a.1) - (b.1 - a.1) * (px - a.0)
                };
                let (e0, e1, e2) = (e(q[1], q[2]), e(q[2], q[0]), e(q[0], q[1]));
                let inside =
                    (e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0) || (e0 <= 0.0 && e1 <= 0.0 && e2 <= 0.0);
                if inside {
                    let d = (e0 * q[0].2 + e1 * q[1].2 + e2 * q[2].2) / (e0 + e1 + e2);
                    let k = y as usize * w + x as usize;
                    if d < z[k] {
                        z[k] = d;
                    }
                }
            }
        }
    }
    z.iter().map(|d| d.is_finite()).collect()
}

/// The ALOHA gripper mesh (9,000 triangles, gym-aloha's STL) drawn by the GPU and by the CPU
/// rasteriser above: the masks differ only on edge pixels the two edge rules split differently.
#[test]
fn a_real_mesh_mask_matches_a_second_rasteriser() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets/robots/viperx300/meshes/vx300s_7_gripper.stl");
    let file =
        ropa::robot::visual::load_mesh_file("gripper_link", "vx300s_7_gripper.stl", &path).unwrap();
    assert!(file.triangle_count() > 5000);
    // the STL is in millimetres: scale the vertices as the URDF does (scale 0.001)
    let part0 = &file.parts[0];
    let scaled = ropa::robot::visual::SubMesh {
        positions: part0
            .positions
            .iter()
            .map(|p| [p[0] * 0.001, p[1] * 0.001, p[2] * 0.001])
            .collect(),
        triangles: part0.triangles.clone(),
        rgba: None,
    };
    let mut ctx = ctx();
    let cam = camera(320, 240);
    let id = ctx
        .add_mesh(
            &TriangleMesh {
                positions: scaled.positions.clone(),
                triangles: scaled.triangles.clone(),
            },
            "gripper",
        )
        .unwrap();
    for (k, rpy) in [(0.4, 0.2, -0.3), (1.6, -0.5, 2.0), (-2.2, 1.1, 0.4)]
        .into_iter()
        .enumerate()
    {
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.25),
            UnitQuaternion::from_euler_angles(rpy.0, rpy.1, rpy.2),
        );
        let gpu = ctx
            .render_geometry(GeometryJob {
                camera: &cam,
                parts: &[part(id, pose, 9)],
            })
            .unwrap()
            .covered();
        let cpu = cpu_mask(&cam, &scaled, &pose);
        let inter = gpu.iter().zip(&cpu).filter(|(a, b)| **a && **b).count();
        let union = gpu.iter().zip(&cpu).filter(|(a, b)| **a || **b).count();
        let iou = inter as f64 / union as f64;
        assert!(union > 2000, "pose {k}: {union} pixels");
        assert!(iou > 0.995, "pose {k}: IoU {iou:.4} ({inter} / {union})");
    }
}

/// The meshed ViperX rig: every link with a visual shows up with its own label, the gripper links are
/// flagged, and the shaded scene draws the meshes in their colours.
#[test]
fn the_meshed_viperx_rig_is_drawn_link_by_link() {
    use ropa::pose::geometry::{frame_of, side_of, RigGeometry};
    use ropa::robot::rig::{RigConfig, Side};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = r#"
[left]
urdf = "assets/robots/viperx300/vx300s_meshes.urdf"
tcp = "tcp"
world_from_base = { xyz = [-0.469, 0.5, 0.0], rpy = [0.0, 0.0, 0.0] }
[right]
urdf = "assets/robots/viperx300/vx300s_meshes.urdf"
tcp = "tcp"
world_from_base = { xyz = [0.469, 0.5, 0.0], rpy = [0.0, 0.0, 3.141592653589793] }
"#;
    let config: RigConfig = toml::from_str(text).unwrap();
    let rig = ropa::robot::rig::Rig::from_config(&config, &root.join("config.toml")).unwrap();
    let mut ctx = ctx();
    let mut cache = ropa::robot::visual::MeshCache::new();
    let geometry = RigGeometry::new(&mut ctx, &rig, &mut cache).unwrap();
    assert!(geometry.triangles() > 50_000, "{}", geometry.triangles());
    // gym-aloha's `top` camera: straight above the table, OpenGL identity → OpenCV flip about x
    let mut cam = Camera::pinhole(
        320,
        240,
        [
            120.0 / 39f64.to_radians().tan(),
            120.0 / 39f64.to_radians().tan(),
            159.5,
            119.5,
        ],
        Isometry3::from_parts(
            Translation3::new(0.0, 0.6, 0.8),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        ),
    );
    cam.far_m = 5.0;
    // gym-aloha's start pose (its keyframe): 0 -0.96 1.16 0 -0.3 0, fingers at 0.024
    let q = vec![0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 0.024];
    let parts = geometry.parts(&rig, [&q, &q]).unwrap();
    let f = ctx
        .render_geometry(GeometryJob {
            camera: &cam,
            parts: &parts,
        })
        .unwrap();
    let mut seen = std::collections::HashSet::new();
    for &l in f.label.iter().filter(|&&l| l != 0) {
        seen.insert((side_of(l).unwrap(), frame_of(l).unwrap()));
    }
    for side in Side::BOTH {
        let n = seen.iter().filter(|(s, _)| *s == side).count();
        assert!(n >= 6, "{side:?}: {n} links in view");
    }
    let grippers = f
        .label
        .iter()
        .filter(|&&l| l != 0 && geometry.is_gripper(l))
        .count();
    assert!(grippers > 100, "{grippers} gripper pixels");
    // the robot depth from above: between the table (0.8 m) and the shoulders' height
    let d: Vec<f32> = f.depth_m.iter().copied().filter(|&d| d > 0.0).collect();
    assert!(d.iter().all(|&d| (0.3..0.81).contains(&d)), "depth range");
    // shaded: the meshes in their colour over a dark background
    let (lights, ambient) = Scene::default_lights();
    let scene = Scene {
        primitives: geometry.primitives(&rig, [&q, &q]).unwrap(),
        lights: lights.into_iter().take(2).collect::<Vec<Light>>(),
        ambient,
        background: [0, 0, 0],
    };
    let shaded = ctx.render_scene(&cam, &scene).unwrap();
    let lit = shaded.rgb.pixels().filter(|p| p.0 != [0, 0, 0]).count();
    let covered = f.label.iter().filter(|&&l| l != 0).count();
    assert!(
        (lit as f64 - covered as f64).abs() < 0.02 * covered as f64,
        "{lit} vs {covered}"
    );
}

/// The meshed UR5 as a ROS description package (`ws/src/ur5_ropa_description/{package.xml,
/// urdf/ur5.urdf, meshes/…}`, mesh URIs `package://ur5_ropa_description/meshes/…`), found through the
/// rig's `package_dirs`: drawn exactly as the shipped model with relative URIs. A mesh missing from
/// the package stops the rig's geometry naming the link and the URI; a URDF without visuals is refused.
#[test]
fn a_ros_description_package_resolves_like_relative_meshes() {
    use ropa::pose::geometry::RigGeometry;
    use ropa::robot::rig::{Rig, RigConfig};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let ws = std::env::temp_dir().join(format!("ropa-ros-ws-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&ws);
    let pkg = ws.join("src/ur5_ropa_description");
    std::fs::create_dir_all(pkg.join("urdf")).unwrap();
    std::fs::write(
        pkg.join("package.xml"),
        "<?xml version=\"1.0\"?>\n<package format=\"3\"><name>ur5_ropa_description</name><version>0.0.0</version></package>\n",
    )
    .unwrap();
    let status = std::process::Command::new("cp")
        .arg("-r")
        .arg(root.join("assets/robots/ur5/meshes"))
        .arg(pkg.join("meshes"))
        .status()
        .unwrap();
    assert!(status.success());
    let urdf = std::fs::read_to_string(root.join("assets/robots/ur5/ur5_meshes.urdf"))
        .unwrap()
        .replace(
            "filename=\"meshes/",
            "filename=\"package://ur5_ropa_description/meshes/",
        );
    assert!(urdf.contains("package://"));
    std::fs::write(pkg.join("urdf/ur5.urdf"), &urdf).unwrap();
    let rig_of = |urdf: &Path, package_dirs: &str| {
        let text = format!(
            "[left]\nurdf = {urdf:?}\ntcp = \"tcp\"\n{package_dirs}\nworld_from_base = {{ xyz = [0.0, 0.45, 0.0], rpy = [0.0, 0.0, -1.5707963267948966] }}\n\
             [right]\nurdf = {urdf:?}\ntcp = \"tcp\"\n{package_dirs}\nworld_from_base = {{ xyz = [0.0, -0.45, 0.0], rpy = [0.0, 0.0, 1.5707963267948966] }}\n"
        );
        let config: RigConfig = toml::from_str(&text).unwrap();
        Rig::from_config(&config, &ws.join("task.toml")).unwrap()
    };
    let shipped = rig_of(&root.join("assets/robots/ur5/ur5_meshes.urdf"), "");
    let ros = rig_of(&pkg.join("urdf/ur5.urdf"), "package_dirs = [\"src\"]");
    let mut ctx = ctx();
    let mut cam = Camera::pinhole(
        96,
        96,
        [90.0, 90.0, 47.5, 47.5],
        Isometry3::from_parts(
            Translation3::new(1.05, 0.0, 0.6),
            UnitQuaternion::face_towards(&Vector3::new(-0.85, 0.0, -0.48), &-Vector3::z()),
        ),
    );
    cam.far_m = 5.0;
    let q = vec![0.0, -1.3, 1.7, -1.9, -1.57, 0.0, 0.04];
    let mut frames = Vec::new();
    for rig in [&shipped, &ros] {
        let geometry =
            RigGeometry::new(&mut ctx, rig, &mut ropa::robot::visual::MeshCache::new()).unwrap();
        let parts = geometry.parts(rig, [&q, &q]).unwrap();
        frames.push(
            ctx.render_geometry(GeometryJob {
                camera: &cam,
                parts: &parts,
            })
            .unwrap(),
        );
    }
    assert!(frames[0].label.iter().filter(|&&l| l != 0).count() > 500);
    assert_eq!(frames[0].label, frames[1].label);
    assert_eq!(frames[0].depth_m, frames[1].depth_m);
    // not found: the package directory is not configured (and ROS_PACKAGE_PATH does not name it)
    let lost = rig_of(&pkg.join("urdf/ur5.urdf"), "package_dirs = [\"elsewhere\"]");
    if std::env::var_os("ROS_PACKAGE_PATH").is_none() {
        let e = RigGeometry::new(&mut ctx, &lost, &mut ropa::robot::visual::MeshCache::new())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ur5_ropa_description") && e.contains("package_dirs"),
            "{e}"
        );
    }
    // a mesh missing from the package: named with its link
    std::fs::remove_file(pkg.join("meshes/ur5/forearm_blue.dae")).unwrap();
    let e = RigGeometry::new(&mut ctx, &ros, &mut ropa::robot::visual::MeshCache::new())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("forearm_link") && e.contains("forearm_blue.dae"),
        "{e}"
    );
    // a URDF without visuals
    let stripped = ws.join("novisual.urdf");
    let text = std::fs::read_to_string(root.join("assets/robots/ur5/ur5.urdf")).unwrap();
    let mut out = String::new();
    let mut skip = false;
    for line in text.lines() {
        if line.trim_start().starts_with("<visual>") {
            skip = true;
        }
        if !skip {
            out.push_str(line);
            out.push('\n');
        }
        if line.trim_start().starts_with("</visual>") {
            skip = false;
        }
    }
    std::fs::write(&stripped, out).unwrap();
    let none = rig_of(&stripped, "");
    let e = RigGeometry::new(&mut ctx, &none, &mut ropa::robot::visual::MeshCache::new())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no <visual>") && e.contains("novisual.urdf"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&ws);
}

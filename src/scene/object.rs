//! The object the grippers hold, carried by the grippers' rigid motion: its pixels found in the
//! source frame (what hides, nearer, a surface the plate saw there at other times; is not robot;
//! and touches a holding gripper), lifted
//! to 3-D with the recorded depth, moved, and drawn again with a z-buffer.
//!
//! # Conventions
//! - Pixel `(x, y)` is the square `[x − ½, x + ½] × [y − ½, y + ½]` around its centre `(u, v) = (x, y)`
//!   (OpenCV); lifting uses the pinhole model without distortion: `p = ((u − cx)/fx, (v − cy)/fy, 1) · z`
//!   with `z` the camera-frame depth.
//! - Each object pixel is moved as a small square facing the source camera at its own depth (a
//!   surfel): its four corners are lifted, moved by `world_from_world' = motion`, projected into the
//!   target camera and rasterised as two triangles, depth interpolated, nearest surface kept. Adjacent
//!   pixels share corners, so a moved surface has no holes.

use nalgebra::{Isometry3, Point3};

use super::plate::Plate;
use crate::camera::Camera;
use crate::episode::{DepthImage, RgbImage};

/// How a held object is told from the rest of the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectParams {
    /// A plate sample saw a farther surface when it lies deeper than the pixel by more than this,
    /// metres.
    pub depth_threshold_m: f32,
    /// A pixel may be the moving object when at least this share of its plate samples saw, there, a
    /// surface farther than it by more than `depth_threshold_m` (what the object now hides; the
    /// static scene, and a spot the object has left, never hide anything).
    pub min_change: f32,
    /// Object pixels lie within this distance of a holding gripper's TCP, metres.
    pub max_distance_m: f64,
    /// Neighbouring object pixels differ in depth by at most this, metres.
    pub depth_jump_m: f32,
    /// A region is the held object when it comes within this many pixels of a holding gripper.
    pub seed_radius_px: u32,
}

impl Default for ObjectParams {
    fn default() -> Self {
        ObjectParams {
            depth_threshold_m: 0.015,
            min_change: 0.25,
            max_distance_m: 0.35,
            depth_jump_m: 0.03,
            seed_radius_px: 3,
        }
    }
}

/// The camera-frame point of pixel centre `(u, v)` at depth `z`.
pub fn lift(camera: &Camera, u: f64, v: f64, z: f64) -> Point3<f64> {
    Point3::new(
        (u - camera.cx) / camera.fx * z,
        (v - camera.cy) / camera.fy * z,
        z,
    )
}

/// The held object's pixels in the source frame (row-major mask).
///
/// `robot` is the source robot's mask (pixels that are robot are never object); `gripper` the
/// pixels of the holding grippers' links; `tcps_in_world` their TCPs. A pixel is a candidate when its
/// recorded depth is valid, it lies within [`ObjectParams::max_distance_m`] of a TCP, and at least
/// [`ObjectParams::min_change`] of the plate's samples there saw a farther surface (or the plate never
/// saw it); the object is every candidate connected (4-way, depth steps ≤
/// [`ObjectParams::depth_jump_m`]) to a candidate within [`ObjectParams::seed_radius_px`] of a gripper
/// pixel.
#[allow(clippy::too_many_arguments)] // the frame, its geometry and the thresholds: all distinct
pub fn held_object(
    camera: &Camera,
    rgb: &RgbImage,
    depth: &DepthImage,
    plate: Option<&Plate>,
    robot: &[bool],
    gripper: &[bool],
    tcps_in_world: &[Point3<f64>],
    params: &ObjectParams,
) -> Vec<bool> {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let n = w * h;
    let mut out = vec![false; n];
    if depth.metres.len() != n || robot.len() != n || gripper.len() != n || tcps_in_world.is_empty()
    {
        return out;
    }
    let tcps: Vec<Point3<f64>> = tcps_in_world
        .iter()
        .map(|p| camera.world_from_camera.inverse_transform_point(p))
        .collect();
    let max2 = params.max_distance_m * params.max_distance_m;
    let candidate: Vec<bool> = (0..n)
        .map(|p| {
            let z = depth.metres[p];
            if robot[p] || !(z.is_finite() && z > 0.0) {
                return false;
            }
            let q = lift(camera, (p % w) as f64, (p / w) as f64, f64::from(z));
            if !tcps.iter().any(|t| (q - t).norm_squared() <= max2) {
                return false;
            }
            match plate {
                Some(pl) if pl.free[p] > 0 => {
                    pl.occluded_share(p, z, params.depth_threshold_m) >= params.min_change
                }
                _ => true,
            }
        })
        .collect();
    let near_gripper = super::dilate(gripper, w, h, params.seed_radius_px as usize);
    let mut stack: Vec<usize> = (0..n)
        .filter(|&p| candidate[p] && near_gripper[p])
        .collect();
    for &p in &stack {
        out[p] = true;
    }
    while let Some(p) = stack.pop() {
        let (x, y) = (p % w, p / w);
        let z = depth.metres[p];
        let mut visit = |q: usize| {
            if !out[q] && candidate[q] && (depth.metres[q] - z).abs() <= params.depth_jump_m {
                out[q] = true;
                stack.push(q);
            }
        };
        if x > 0 {
            visit(p - 1);
        }
        if x + 1 < w {
            visit(p + 1);
        }
        if y > 0 {
            visit(p - w);
        }
        if y + 1 < h {
            visit(p + w);
        }
    }
    out
}

/// A held object drawn at its new place.
#[derive(Debug, Clone, PartialEq)]
pub struct MovedObject {
    /// The object's pixels in the source frame.
    pub source: Vec<bool>,
    /// Where it lands in the target frame.
    pub footprint: Vec<bool>,
    /// Its colour there (row-major RGB; zero outside the footprint).
    pub rgb: Vec<u8>,
    /// Its depth there, metres (camera-frame z; 0.0 outside the footprint).
    pub depth: Vec<f32>,
}

impl MovedObject {
    /// Pixels of the object in the source frame.
    pub fn source_pixels(&self) -> usize {
        self.source.iter().filter(|&&b| b).count()
    }

    /// Pixels it covers in the target frame.
    pub fn target_pixels(&self) -> usize {
        self.footprint.iter().filter(|&&b| b).count()
    }
}

/// Move the object's pixels (`mask`, with the recorded `rgb` and `depth` of camera `source`) by the
/// world-frame rigid `motion` and draw them as `target` sees them (the same camera for a fixed one).
pub fn move_object(
    source: &Camera,
    target: &Camera,
    rgb: &RgbImage,
    depth: &DepthImage,
    mask: &[bool],
    motion: &Isometry3<f64>,
) -> MovedObject {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let (tw, th) = (target.width as usize, target.height as usize);
    let n = w * h;
    let mut out = MovedObject {
        source: mask.to_vec(),
        footprint: vec![false; tw * th],
        rgb: vec![0; 3 * tw * th],
        depth: vec![0.0; tw * th],
    };
    if depth.metres.len() != n || mask.len() != n {
        return out;
    }
    // target camera from source camera: camera'⁻¹ · motion · camera
    let target_from_source = target.world_from_camera.inverse() * motion * source.world_from_camera;
    let src = rgb.as_raw();
    let mut zbuf = vec![f32::INFINITY; tw * th];
    for p in (0..n).filter(|&p| mask[p]) {
        let z = f64::from(depth.metres[p]);
        if !(z.is_finite() && z > 0.0) {
            continue;
        }
        let (x, y) = ((p % w) as f64, (p / w) as f64);
        let mut corners = [(0.0f64, 0.0f64, 0.0f64); 4];
        let mut ok = true;
        for (k, (dx, dy)) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
            .into_iter()
            .enumerate()
        {
            let q = target_from_source * lift(source, x + dx, y + dy, z);
            if q.z <= target.near_m {
                ok = false;
                break;
            }
            corners[k] = (
                target.fx * q.x / q.z + target.cx,
                target.fy * q.y / q.z + target.cy,
                q.z,
            );
        }
        if !ok {
            continue;
        }
        let colour = [src[3 * p], src[3 * p + 1], src[3 * p + 2]];
        for tri in [[0, 1, 2], [0, 2, 3]] {
            raster(
                [corners[tri[0]], corners[tri[1]], corners[tri[2]]],
                (tw, th),
                |q, zq| {
                    if zq < zbuf[q] {
                        zbuf[q] = zq;
                        out.footprint[q] = true;
                        out.depth[q] = zq;
                        out.rgb[3 * q..3 * q + 3].copy_from_slice(&colour);
                    }
                },
            );
        }
    }
    out
}

/// Visit the pixel centres inside a triangle (`(u, v, z)` corners, either winding) with the depth
/// interpolated linearly in screen space: perspective-correct for the camera-facing squares this is
/// called with to within their size. A centre on an edge counts when the edge is a left or top one
/// (the top-left rule), so triangles sharing an edge visit each centre once.
fn raster(t: [(f64, f64, f64); 3], (w, h): (usize, usize), mut visit: impl FnMut(usize, f32)) {
    let area = (t[1].0 - t[0].0) * (t[2].1 - t[0].1) - (t[2].0 - t[0].0) * (t[1].1 - t[0].1);
    if !area.is_finite() || area.abs() < 1e-12 {
        return;
    }
    // counter-clockwise in (u, v) with v down
    let t = if area < 0.0 { [t[0], t[2], t[1]] } else { t };
    let area = area.abs();
    let min_u = t
        .iter()
        .map(|c| c.0)
        .fold(f64::INFINITY, f64::min)
        .ceil()
        .max(0.0);
    let max_u = t
        .iter()
        .map(|c| c.0)
        .fold(f64::NEG_INFINITY, f64::max)
        .floor();
    let min_v = t
        .iter()
        .map(|c| c.1)
        .fold(f64::INFINITY, f64::min)
        .ceil()
        .max(0.0);
    let max_v = t
        .iter()
        .map(|c| c.1)
        .fold(f64::NEG_INFINITY, f64::max)
        .floor();
    if max_u < 0.0 || max_v < 0.0 {
        return;
    }
    let max_u = max_u.min(w as f64 - 1.0);
    let max_v = max_v.min(h as f64 - 1.0);
    let edge = |a: (f64, f64, f64), b: (f64, f64, f64), u: f64, v: f64| {
        (b.0 - a.0) * (v - a.1) - (b.1 - a.1) * (u - a.0)
    };
    // top-left rule for a counter-clockwise triangle in a v-down frame
    let owns = |a: (f64, f64, f64), b: (f64, f64, f64)| {
        let (du, dv) = (b.0 - a.0, b.1 - a.1);
        (dv == 0.0 && du > 0.0) || dv < 0.0
    };
    let mut v = min_v;
    while v <= max_v {
        let mut u = min_u;
        while u <= max_u {
            let w0 = edge(t[1], t[2], u, v);
            let w1 = edge(t[2], t[0], u, v);
            let w2 = edge(t[0], t[1], u, v);
            let inside = |e: f64, a, b| e > 0.0 || (e == 0.0 && owns(a, b));
            if inside(w0, t[1], t[2]) && inside(w1, t[2], t[0]) && inside(w2, t[0], t[1]) {
                let z = (w0 * t[0].2 + w1 * t[1].2 + w2 * t[2].2) / area;
                visit(v as usize * w + u as usize, z as f32);
            }
            u += 1.0;
        }
        v += 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn camera() -> Camera {
        Camera::pinhole(40, 30, [50.0, 50.0, 19.5, 14.5], Isometry3::identity())
    }

    /// A square patch at 1 m moved 0.1 m to the right (camera x) lands 5 px to the right, whole, at
    /// the same depth; moved 0.2 m towards the camera it grows by 1/0.8 and nothing is missing.
    #[test]
    fn moved_patch_lands_where_the_pinhole_model_puts_it() {
        let cam = camera();
        let (w, h) = (40usize, 30usize);
        let mut mask = vec![false; w * h];
        for y in 10..20 {
            for x in 10..20 {
                mask[y * w + x] = true;
            }
        }
        let rgb = RgbImage::from_fn(40, 30, |x, y| image::Rgb([x as u8, y as u8, 9]));
        let depth = DepthImage {
            width: 40,
            height: 30,
            metres: vec![1.0; w * h],
        };
        let shift =
            Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.0), UnitQuaternion::identity());
        let moved = move_object(&cam, &cam, &rgb, &depth, &mask, &shift);
        assert_eq!(moved.source_pixels(), 100);
        assert_eq!(moved.target_pixels(), 100);
        for y in 10..20 {
            for x in 15..25 {
                let q = y * w + x;
                assert!(moved.footprint[q], "{x},{y}");
                assert!((moved.depth[q] - 1.0).abs() < 1e-6);
                // the colour is the source pixel 5 to the left
                assert_eq!(moved.rgb[3 * q], (x - 5) as u8);
            }
        }
        let closer = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.2),
            UnitQuaternion::identity(),
        );
        let moved = move_object(&cam, &cam, &rgb, &depth, &mask, &closer);
        // the patch spans u in [9.5, 19.5] around the centre 19.5, i.e. 10 px; at 0.8 m it spans 12.5 px
        let n = moved.target_pixels();
        assert!((150..=170).contains(&n), "{n} pixels (12.5² = 156)");
        let zs: Vec<f32> = (0..w * h)
            .filter(|&q| moved.footprint[q])
            .map(|q| moved.depth[q])
            .collect();
        assert!(zs.iter().all(|z| (z - 0.8).abs() < 1e-5));
        // no hole: every pixel between the footprint's extremes is covered
        let xs: Vec<usize> = (0..w * h)
            .filter(|&q| moved.footprint[q])
            .map(|q| q % w)
            .collect();
        let ys: Vec<usize> = (0..w * h)
            .filter(|&q| moved.footprint[q])
            .map(|q| q / w)
            .collect();
        let (x0, x1) = (*xs.iter().min().unwrap(), *xs.iter().max().unwrap());
        let (y0, y1) = (*ys.iter().min().unwrap(), *ys.iter().max().unwrap());
        assert_eq!(n, (x1 - x0 + 1) * (y1 - y0 + 1));
        // a rotation about the camera's axis keeps the pixel count within the border's rasterisation
        let turn = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let moved = move_object(&cam, &cam, &rgb, &depth, &mask, &turn);
        let n = moved.target_pixels();
        assert!((90..=110).contains(&n), "{n}");
    }

    /// Two triangles sharing an edge cover each pixel centre once (top-left rule).
    #[test]
    fn shared_edges_are_drawn_once() {
        let mut hits = vec![0u32; 100];
        let quad = [
            (1.0, 1.0, 1.0),
            (7.0, 1.0, 1.0),
            (7.0, 7.0, 1.0),
            (1.0, 7.0, 1.0),
        ];
        for tri in [[0, 1, 2], [0, 2, 3]] {
            raster(
                [quad[tri[0]], quad[tri[1]], quad[tri[2]]],
                (10, 10),
                |q, _| hits[q] += 1,
            );
        }
        assert!(hits.iter().all(|&h| h <= 1));
        assert_eq!(hits.iter().sum::<u32>(), 36, "a 6 x 6 square of centres");
    }

    /// The object grows from the gripper over what stands out from the plate, stops at depth steps
    /// and far from the TCP, and never takes robot pixels.
    #[test]
    fn held_object_is_what_touches_the_gripper() {
        let cam = camera();
        let (w, h) = (40usize, 30usize);
        let n = w * h;
        // background: grey table at 1.2 m; object: red block x 14..22, y 8..16 at 1.0 m;
        // a second red block far away (x 30..36) at 1.0 m; the gripper: x 10..14, y 10..14
        let rgb = RgbImage::from_fn(40, 30, |x, y| {
            if (14..22).contains(&x) && (8..16).contains(&y)
                || (30..36).contains(&x) && (8..16).contains(&y)
            {
                image::Rgb([200, 20, 20])
            } else {
                image::Rgb([100, 100, 100])
            }
        });
        let depth = DepthImage {
            width: 40,
            height: 30,
            metres: (0..n)
                .map(|p| {
                    let (x, y) = (p % w, p / w);
                    if (8..16).contains(&y) && ((14..22).contains(&x) || (30..36).contains(&x)) {
                        1.0
                    } else {
                        1.2
                    }
                })
                .collect(),
        };
        // the plate: the table everywhere in 10 frames (the blocks were elsewhere then)
        let mut b = super::super::PlateBuilder::new(40, 30, 10, true).unwrap();
        let grey = RgbImage::from_pixel(40, 30, image::Rgb([100, 100, 100]));
        let far = DepthImage {
            width: 40,
            height: 30,
            metres: vec![1.2; n],
        };
        for t in 0..10 {
            b.add("t", t, &grey, Some(&far), &vec![false; n]).unwrap();
        }
        let plate = b.finish();
        let robot: Vec<bool> = (0..n)
            .map(|p| (10..14).contains(&(p % w)) && (10..14).contains(&(p / w)))
            .collect();
        let gripper = robot.clone();
        let tcp = cam.world_from_camera * lift(&cam, 12.0, 12.0, 1.0);
        let obj = held_object(
            &cam,
            &rgb,
            &depth,
            Some(&plate),
            &robot,
            &gripper,
            &[tcp],
            &ObjectParams::default(),
        );
        let count = obj.iter().filter(|&&b| b).count();
        assert_eq!(count, 64, "the 8 x 8 block only");
        assert!(!obj[12 * w + 31], "the far block is not held");
        assert!(robot.iter().zip(&obj).all(|(r, o)| !(*r && *o)));
        // without a holding gripper nothing is held
        let none = held_object(
            &cam,
            &rgb,
            &depth,
            Some(&plate),
            &robot,
            &vec![false; n],
            &[tcp],
            &ObjectParams::default(),
        );
        assert!(none.iter().all(|&b| !b));
    }
}

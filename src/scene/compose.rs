//! Composing a replaced state's frame from geometry: what the robot model, the calibration, the
//! recorded depth and the plate determine is computed here; the learned models fill only the rest.
//!
//! Per pixel, in layers:
//! 1. **Scene** — the recorded pixel, except where the source robot stood (its mask dilated by
//!    `robot_dilate_px`) or the held object was: there the plate as the scene is at that step (the
//!    median of the `plate_window` free samples nearest in time; behind the object, of those unlike
//!    the object's pixel), when at least `plate_min_confidence` of them agree. A pixel the plate does not know keeps the recorded one when it lies only
//!    in the dilation ring (the robot's mesh does not cover it: the recording shows what is there);
//!    inside the robot's or the object's own footprint it is unknown (RGB synthesised; depth filled by
//!    the depth model, unless the plate saw it and its depth was never valid: it stays invalid).
//! 2. **Moved object** — the held object where its moved surfels land, nearer than the scene.
//! 3. **Target robot** — the mesh render at the new joints where it is nearer than the scene (an
//!    occluder in front of the robot, e.g. a table edge, stays): depth from the mesh, colour
//!    synthesised.
//!
//! Pixels outside the union of the dilated source robot, the target robot and the object's old and
//! new footprints are therefore the source's bit for bit, in RGB and depth.

use super::object::MovedObject;
use super::plate::Plate;
use crate::episode::{DepthImage, RgbImage};
use crate::render::GeometryFrame;

/// The composition's settings (`[scene]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ComposeParams {
    /// Dilation of the source robot's mask, pixels (covers calibration error and antialiased edges).
    pub robot_dilate_px: u32,
    /// The plate fills a pixel only with at least this confidence.
    pub plate_min_confidence: f32,
    /// A scene surface nearer than the robot by more than this occludes it, metres.
    pub occlusion_margin_m: f32,
    /// Free samples nearest in time the plate's median is taken over.
    pub plate_window: usize,
    /// When two samples agree.
    pub tolerance: super::plate::Tolerance,
}

impl Default for ComposeParams {
    fn default() -> Self {
        ComposeParams {
            robot_dilate_px: 3,
            plate_min_confidence: 0.5,
            occlusion_margin_m: 0.01,
            plate_window: 5,
            tolerance: super::plate::Tolerance {
                rgb: 12,
                depth_m: 0.01,
            },
        }
    }
}

/// Where each pixel of a composed frame came from (pixel counts).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ComposeCounts {
    /// Pixels of the frame.
    pub pixels: usize,
    /// Pixels changed from the source at all (the union of the regions above).
    pub changed: usize,
    /// Colour from the plate (where the source robot or the object was).
    pub plate: usize,
    /// Colour of the moved object.
    pub object: usize,
    /// Colour to be synthesised: the target robot.
    pub robot: usize,
    /// Colour to be synthesised: scene pixels nothing else knows.
    pub unknown: usize,
    /// Depth from the robot's meshes.
    pub depth_mesh: usize,
    /// Depth from the plate.
    pub depth_plate: usize,
    /// Depth of the moved object.
    pub depth_object: usize,
    /// Depth left to the learned depth model.
    pub depth_fill: usize,
    /// Depth filled from the neighbouring scene instead ([`inpaint_depth`]).
    #[serde(default)]
    pub depth_inpainted: usize,
}

/// A composed frame: what geometry knows, and what synthesis must supply.
#[derive(Debug, Clone, PartialEq)]
pub struct Composed {
    /// The frame without the pixels still to synthesise (they hold the source's value).
    pub rgb: RgbImage,
    /// Pixels the RGB synthesis paints (row-major).
    pub synth: Vec<bool>,
    /// The depth where recorded (NaN: invalid, or to be filled).
    pub depth: Option<DepthImage>,
    /// Pixels the learned depth fills (a subset of the NaN ones).
    pub depth_fill: Vec<bool>,
    /// The target robot's pixels (what synthesis must draw as robot).
    pub robot: Vec<bool>,
    /// Pixels that may differ from the source at all.
    pub changed: Vec<bool>,
    /// Where each pixel came from.
    pub counts: ComposeCounts,
}

/// The inputs of one camera of a replaced state.
#[derive(Debug, Clone, Copy)]
pub struct ComposeInput<'a> {
    /// Recorded colour.
    pub rgb: &'a RgbImage,
    /// Recorded depth (`None`: not recorded).
    pub depth: Option<&'a DepthImage>,
    /// The episode's plate for this camera.
    pub plate: Option<&'a Plate>,
    /// The robot at the recorded joints.
    pub source_robot: &'a GeometryFrame,
    /// The robot at the new joints.
    pub target_robot: &'a GeometryFrame,
    /// The held object, moved (contact states).
    pub object: Option<&'a MovedObject>,
    /// The step of the frame (what the plate is asked about).
    pub step: usize,
}

/// Compose one camera of a replaced state (see the module doc).
pub fn compose(input: &ComposeInput<'_>, params: &ComposeParams) -> Composed {
    let (w, h) = input.rgb.dimensions();
    let n = (w as usize) * (h as usize);
    let same = |f: &GeometryFrame| f.label.len() == n;
    let src_exact = if same(input.source_robot) {
        input.source_robot.covered()
    } else {
        vec![false; n]
    };
    let src_robot = super::dilate(
        &src_exact,
        w as usize,
        h as usize,
        params.robot_dilate_px as usize,
    );
    let target = if same(input.target_robot) {
        input.target_robot.covered()
    } else {
        vec![false; n]
    };
    let depth_in = input.depth.filter(|d| d.metres.len() == n);
    let plate = input.plate.filter(|p| p.len() == n);
    let object = input
        .object
        .filter(|o| o.source.len() == n && o.footprint.len() == n);
    let src = input.rgb.as_raw();
    let mut rgb = src.clone();
    let mut depth = depth_in.map(|d| d.metres.clone());
    let mut synth = vec![false; n];
    let mut depth_fill = vec![false; n];
    let mut robot = vec![false; n];
    let mut changed = vec![false; n];
    let mut c = ComposeCounts {
        pixels: n,
        ..ComposeCounts::default()
    };
    for p in 0..n {
        let in_object = object.is_some_and(|o| o.source[p]);
        let removed = src_robot[p] || in_object;
        let moved_here = object.is_some_and(|o| o.footprint[p]);
        if !(removed || moved_here || target[p]) {
            continue;
        }
        changed[p] = true;
        c.changed += 1;
        // 1. the scene: recorded, or the plate where the robot / the object was
        let (mut colour, mut z, mut known, mut depth_known) = (
            [src[3 * p], src[3 * p + 1], src[3 * p + 2]],
            depth_in.map_or(f32::NAN, |d| d.metres[p]),
            true,
            true,
        );
        let mut from_plate = false;
        if removed {
            // behind the object: what is there when the object is not
            let unlike = in_object.then_some((colour, z));
            let bg = plate.and_then(|pl| {
                pl.at(
                    p,
                    input.step,
                    params.plate_window,
                    unlike,
                    &params.tolerance,
                )
            });
            match bg {
                Some(b) if b.agreement >= params.plate_min_confidence => {
                    colour = b.rgb;
                    z = b.depth;
                    from_plate = true;
                }
                _ if !src_exact[p] && !in_object => {
                    // the dilation ring only: the recording shows what is there
                }
                Some(b) => {
                    // seen, but not consistently: the colour is synthesised, the depth is the plate's
                    known = false;
                    z = b.depth;
                    from_plate = true;
                }
                None => {
                    known = false;
                    depth_known = false;
                    z = f32::NAN;
                }
            }
        }
        // 2. the moved object, in front of the scene
        let mut is_object = false;
        if let Some(o) = object.filter(|o| o.footprint[p]) {
            let zo = o.depth[p];
            if !(z.is_finite() && z < zo - params.occlusion_margin_m) {
                colour.copy_from_slice(&o.rgb[3 * p..3 * p + 3]);
                z = zo;
                known = true;
                depth_known = true;
                is_object = true;
            }
        }
        // 3. the target robot, unless the scene is in front of it
        let mut is_robot = false;
        if target[p] {
            let zr = input.target_robot.depth_m[p];
            let occluded = depth_known && z.is_finite() && z < zr - params.occlusion_margin_m;
            if !occluded {
                is_robot = true;
                z = zr;
                depth_known = true;
            }
        }
        robot[p] = is_robot;
        rgb[3 * p..3 * p + 3].copy_from_slice(&colour);
        if is_robot {
            synth[p] = true;
            c.robot += 1;
        } else if !known {
            synth[p] = true;
            c.unknown += 1;
        } else if is_object {
            c.object += 1;
        } else if from_plate {
            c.plate += 1;
        }
        if let Some(d) = depth.as_mut() {
            if is_robot {
                d[p] = z;
                c.depth_mesh += 1;
            } else if is_object {
                d[p] = z;
                c.depth_object += 1;
            } else if depth_known {
                d[p] = z;
                if from_plate {
                    c.depth_plate += 1;
                }
            } else {
                d[p] = f32::NAN;
                depth_fill[p] = true;
                c.depth_fill += 1;
            }
        }
    }
    Composed {
        rgb: RgbImage::from_raw(w, h, rgb).unwrap_or_else(|| input.rgb.clone()),
        synth,
        depth: depth.map(|metres| DepthImage {
            width: w,
            height: h,
            metres,
        }),
        depth_fill,
        robot,
        changed,
        counts: c,
    }
}

/// Fill the depth the composition left unknown from the nearest known scene around it: along 8
/// directions from each such pixel, the first pixel with known depth that is not the target robot
/// (the hidden surface lies behind the robot and continues the scene beside it); the median of the
/// valid depths found (invalid when most of them are invalid). What is filled is counted in
/// `depth_inpainted` and no longer left to the depth model.
pub fn inpaint_depth(composed: &mut Composed, max_distance_px: usize) {
    let Some(depth) = composed.depth.as_mut() else {
        return;
    };
    let (w, h) = (depth.width as i64, depth.height as i64);
    let before = depth.metres.clone();
    let fill = composed.depth_fill.clone();
    let robot = &composed.robot;
    let usable = |q: usize| !fill[q] && !robot[q];
    let mut found: Vec<f32> = Vec::with_capacity(8);
    let mut filled = 0usize;
    let mut done = Vec::new();
    for (p, _) in fill.iter().enumerate().filter(|(_, &f)| f) {
        let (x, y) = ((p as i64) % w, (p as i64) / w);
        found.clear();
        let mut invalid = 0usize;
        for (dx, dy) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            for k in 1..=max_distance_px as i64 {
                let (xx, yy) = (x + dx * k, y + dy * k);
                if xx < 0 || yy < 0 || xx >= w || yy >= h {
                    break;
                }
                let q = (yy * w + xx) as usize;
                if usable(q) {
                    let d = before[q];
                    if d.is_finite() && d > 0.0 {
                        found.push(d);
                    } else {
                        invalid += 1;
                    }
                    break;
                }
            }
        }
        if found.is_empty() && invalid == 0 {
            continue; // nothing known around it: left to the model
        }
        depth.metres[p] = if invalid > found.len() {
            f32::NAN
        } else {
            let mid = (found.len() - 1) / 2;
            *found.select_nth_unstable_by(mid, f32::total_cmp).1
        };
        done.push(p);
        filled += 1;
    }
    for p in done {
        composed.depth_fill[p] = false;
    }
    composed.counts.depth_fill -= filled;
    composed.counts.depth_inpainted += filled;
}

/// Paste the synthesised pixels (`synth`, row-major RGB of the same size) into the composed frame.
pub fn paste_rgb(composed: &Composed, synth: &[u8]) -> RgbImage {
    let mut out = composed.rgb.clone();
    if synth.len() != out.as_raw().len() {
        return out;
    }
    let raw: &mut [u8] = &mut out;
    for (p, &s) in composed.synth.iter().enumerate() {
        if s {
            raw[3 * p..3 * p + 3].copy_from_slice(&synth[3 * p..3 * p + 3]);
        }
    }
    out
}

/// Fill the pixels the composition left to the learned depth (`model`, metres, same size); `None`
/// without recorded depth.
pub fn fill_depth(composed: &Composed, model: Option<&[f32]>) -> Option<DepthImage> {
    let mut out = composed.depth.clone()?;
    if let Some(m) = model.filter(|m| m.len() == out.metres.len()) {
        for (p, &f) in composed.depth_fill.iter().enumerate() {
            if f {
                out.metres[p] = m[p];
            }
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32, robot: impl Fn(usize, usize) -> Option<f32>) -> GeometryFrame {
        let mut g = GeometryFrame::empty(w, h);
        for p in 0..(w * h) as usize {
            if let Some(z) = robot(p % w as usize, p / w as usize) {
                g.label[p] = 1;
                g.depth_m[p] = z;
            }
        }
        g
    }

    /// The source robot at columns 2..4 moves to columns 6..8; the plate knows everything but column
    /// 3 (never free); a "table edge" in front (depth 0.5) covers row 0.
    #[test]
    fn composition_follows_the_masks() {
        let (w, h) = (10u32, 3u32);
        let n = 30usize;
        let rgb = RgbImage::from_fn(w, h, |x, _| image::Rgb([x as u8 * 10, 1, 2]));
        let mut metres = vec![2.0f32; n];
        metres[9] = f32::NAN; // recorded invalid, outside every mask
        metres[..10].fill(0.5); // the table edge in row 0
        let depth = DepthImage {
            width: w,
            height: h,
            metres,
        };
        let source = frame(w, h, |x, y| ((2..4).contains(&x) && y > 0).then_some(1.0));
        let target = frame(w, h, |x, _| (6..8).contains(&x).then_some(1.0));
        // the plate: grey 77 at 2 m in 4 frames, except column 3, which the robot always covered
        let mut b = super::super::PlateBuilder::new(w, h, 4, true).unwrap();
        let grey = RgbImage::from_pixel(w, h, image::Rgb([77, 77, 77]));
        let far = DepthImage {
            width: w,
            height: h,
            metres: vec![2.0; n],
        };
        let covered: Vec<bool> = (0..n).map(|p| p % 10 == 3).collect();
        for t in 0..4 {
            b.add("t", t, &grey, Some(&far), &covered).unwrap();
        }
        let plate = b.finish();
        let params = ComposeParams {
            robot_dilate_px: 0,
            ..ComposeParams::default()
        };
        let out = compose(
            &ComposeInput {
                rgb: &rgb,
                depth: Some(&depth),
                plate: Some(&plate),
                source_robot: &source,
                target_robot: &target,
                object: None,
                step: 2,
            },
            &params,
        );
        let d = out.depth.as_ref().unwrap();
        for y in 0..3usize {
            for x in 0..10usize {
                let p = y * 10 + x;
                let s = &rgb.as_raw()[3 * p..3 * p + 3];
                let o = &out.rgb.as_raw()[3 * p..3 * p + 3];
                match (x, y) {
                    (2, 1..) => {
                        assert_eq!(o, &[77, 77, 77], "plate where the robot stood");
                        assert_eq!(d.metres[p], 2.0);
                        assert!(!out.synth[p]);
                    }
                    (3, 1..) => {
                        assert!(
                            out.synth[p] && out.depth_fill[p] && d.metres[p].is_nan(),
                            "unknown"
                        );
                    }
                    (6..=7, 0) => {
                        assert!(!out.synth[p], "the table edge occludes the robot");
                        assert_eq!(d.metres[p], 0.5);
                    }
                    (6..=7, _) => {
                        assert!(out.synth[p] && out.robot[p]);
                        assert_eq!(d.metres[p], 1.0, "mesh depth");
                    }
                    _ => {
                        assert_eq!(o, s, "outside the masks: the source");
                        assert!(!out.changed[p] && !out.synth[p]);
                        let (a, b) = (d.metres[p], depth.metres[p]);
                        assert!(
                            a == b || (a.is_nan() && b.is_nan()),
                            "depth kept bit for bit"
                        );
                    }
                }
            }
        }
        assert_eq!(out.counts.plate, 2);
        assert_eq!(out.counts.unknown, 2);
        assert_eq!(out.counts.robot, 4);
        assert_eq!(out.counts.depth_fill, 2);
        assert_eq!(out.counts.depth_mesh, 4);
        // inpainting fills the unknown column from its neighbours (the plate's 2 m beside it)
        let mut painted = out.clone();
        inpaint_depth(&mut painted, 16);
        assert_eq!(
            (painted.counts.depth_fill, painted.counts.depth_inpainted),
            (0, 2)
        );
        for y in 1..3 {
            assert_eq!(painted.depth.as_ref().unwrap().metres[y * 10 + 3], 2.0);
        }
        // pasting and filling touch only the masked pixels
        let pasted = paste_rgb(&out, &vec![255u8; 3 * n]);
        let filled = fill_depth(&out, Some(&vec![9.0; n])).unwrap();
        for p in 0..n {
            let is_white = pasted.as_raw()[3 * p] == 255;
            assert_eq!(is_white, out.synth[p]);
            assert_eq!(filled.metres[p] == 9.0, out.depth_fill[p]);
        }
    }
}

//! The robot-free background of one camera, from the episode's own frames: per pixel, the samples of
//! the sampled frames in which the (dilated) robot mask does not cover it (free samples), kept in time
//! order. Pixels the robot covers in every sampled frame are unknown.
//!
//! What the scene behind the robot is *at a step* ([`Plate::at`]): the per-channel median (and the
//! median of the valid depths) of the `window` free samples nearest in time, with the share of them
//! agreeing with that median as its confidence — so a scene that changes during the episode (an object
//! picked up from where it rested) is seen as it is then. What is behind a *moving object* at a step
//! ([`Plate::at`] with `unlike`): the same over the free samples that differ from the object's pixel,
//! i.e. the times the object was elsewhere. [`Plate::change`] says how often a pixel showed something
//! else than it does now (what tells a moving object from the static scene).
//!
//! The summary image ([`Plate::median`], for reports and `ropa scene plate`) is the median of all free
//! samples. Medians are the lower middle sample, so a pixel that never changed keeps its exact value.
//!
//! Memory: `capacity` samples per pixel (3 colour bytes, a depth float, a frame byte), fixed at
//! creation whatever the episode's length: the caller samples at most `capacity` frames.

use super::SceneError;
use crate::episode::{DepthImage, RgbImage};

/// Samples a plate keeps per pixel at most (counts are stored in a byte).
pub const MAX_PLATE_FRAMES: usize = 255;

/// Accumulates the free pixels of sampled frames.
#[derive(Debug, Clone)]
pub struct PlateBuilder {
    width: u32,
    height: u32,
    capacity: usize,
    with_depth: bool,
    steps: Vec<usize>,
    count: Vec<u8>,
    rgb: Vec<u8>,
    depth: Vec<f32>,
    frame: Vec<u8>,
}

/// The background of one camera (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Plate {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The step of each sampled frame, in order.
    pub steps: Vec<usize>,
    /// Free samples per pixel (0: unknown).
    pub free: Vec<u8>,
    capacity: usize,
    with_depth: bool,
    rgb: Vec<u8>,
    depth: Vec<f32>,
    frame: Vec<u8>,
}

/// What a plate says about one pixel at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Background {
    /// Median colour.
    pub rgb: [u8; 3],
    /// Median of the valid depths, metres (NaN: none of the samples had valid depth).
    pub depth: f32,
    /// The share of the samples used that agree with the median.
    pub agreement: f32,
    /// Samples used.
    pub samples: usize,
}

/// How samples are compared: per colour channel and in depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// Per channel.
    pub rgb: u8,
    /// Depth, metres.
    pub depth_m: f32,
}

impl Tolerance {
    fn same(&self, a: &[u8], da: f32, b: &[u8], db: f32) -> bool {
        let colour = (0..3).all(|c| a[c].abs_diff(b[c]) <= self.rgb);
        let depth = !(da.is_finite() && db.is_finite()) || (da - db).abs() <= self.depth_m;
        colour && depth
    }
}

fn lower_median(values: &mut [u8]) -> u8 {
    let mid = (values.len() - 1) / 2;
    *values.select_nth_unstable(mid).1
}

impl Plate {
    /// Pixels.
    pub fn len(&self) -> usize {
        self.free.len()
    }

    /// No pixels.
    pub fn is_empty(&self) -> bool {
        self.free.is_empty()
    }

    /// Frames sampled.
    pub fn frames(&self) -> usize {
        self.steps.len()
    }

    /// Share of pixels never free (unknown).
    pub fn unknown_fraction(&self) -> f64 {
        if self.free.is_empty() {
            return 0.0;
        }
        self.free.iter().filter(|&&c| c == 0).count() as f64 / self.free.len() as f64
    }

    /// The free samples of pixel `p`: (colour, depth, step), in time order.
    fn samples(&self, p: usize) -> impl Iterator<Item = (&[u8], f32, usize)> + '_ {
        let k = self.free[p] as usize;
        let cap = self.capacity;
        (0..k).map(move |i| {
            let slot = p * cap + i;
            (
                &self.rgb[3 * slot..3 * slot + 3],
                if self.with_depth {
                    self.depth[slot]
                } else {
                    f32::NAN
                },
                self.steps[self.frame[slot] as usize],
            )
        })
    }

    /// The background of pixel `p` at `step`: over the `window` free samples nearest in time (all
    /// of them for `window` 0), or with `unlike` only over those that differ from that pixel
    /// (colour, depth) by more than `tolerance` — what is there when the thing seen now is not.
    /// `None` when no sample qualifies.
    pub fn at(
        &self,
        p: usize,
        step: usize,
        window: usize,
        unlike: Option<([u8; 3], f32)>,
        tolerance: &Tolerance,
    ) -> Option<Background> {
        let mut chosen: Vec<(&[u8], f32, usize)> = self
            .samples(p)
            .filter(|(c, d, _)| match &unlike {
                None => true,
                Some((uc, ud)) => !tolerance.same(c, *d, uc, *ud),
            })
            .collect();
        if chosen.is_empty() {
            return None;
        }
        if window > 0 && chosen.len() > window {
            chosen.sort_by_key(|s| (s.2.abs_diff(step), s.2));
            chosen.truncate(window);
        }
        let mut channel: Vec<u8> = Vec::with_capacity(chosen.len());
        let mut rgb = [0u8; 3];
        for (c, out) in rgb.iter_mut().enumerate() {
            channel.clear();
            channel.extend(chosen.iter().map(|s| s.0[c]));
            *out = lower_median(&mut channel);
        }
        let mut depths: Vec<f32> = chosen
            .iter()
            .map(|s| s.1)
            .filter(|d| d.is_finite() && *d > 0.0)
            .collect();
        let depth = if depths.is_empty() {
            f32::NAN
        } else {
            let mid = (depths.len() - 1) / 2;
            *depths.select_nth_unstable_by(mid, f32::total_cmp).1
        };
        let agree = chosen
            .iter()
            .filter(|s| tolerance.same(s.0, s.1, &rgb, depth))
            .count();
        Some(Background {
            rgb,
            depth,
            agreement: agree as f32 / chosen.len() as f32,
            samples: chosen.len(),
        })
    }

    /// The share of pixel `p`'s free samples that differ from `(rgb, depth)` by more than
    /// `tolerance` (0 for a pixel never free).
    pub fn change(&self, p: usize, rgb: [u8; 3], depth: f32, tolerance: &Tolerance) -> f32 {
        let k = self.free[p] as usize;
        if k == 0 {
            return 0.0;
        }
        let differ = self
            .samples(p)
            .filter(|(c, d, _)| !tolerance.same(c, *d, &rgb, depth))
            .count();
        differ as f32 / k as f32
    }

    /// The share of pixel `p`'s free samples with valid depth that lie farther than `depth` by more
    /// than `margin_m`: how often the pixel showed what is now hidden behind something nearer (0 for
    /// a pixel never free, or without depth).
    pub fn occluded_share(&self, p: usize, depth: f32, margin_m: f32) -> f32 {
        if !depth.is_finite() {
            return 0.0;
        }
        let (mut valid, mut behind) = (0usize, 0usize);
        for (_, d, _) in self.samples(p) {
            if d.is_finite() && d > 0.0 {
                valid += 1;
                behind += usize::from(d > depth + margin_m);
            }
        }
        if valid == 0 {
            0.0
        } else {
            behind as f32 / valid as f32
        }
    }

    /// The median of all free samples per pixel (row-major RGB, zero where unknown), its depth
    /// (NaN where unknown or never valid) and the share of free samples agreeing with it.
    pub fn median(&self, tolerance: &Tolerance) -> (Vec<u8>, Vec<f32>, Vec<f32>) {
        let n = self.len();
        let mut rgb = vec![0u8; 3 * n];
        let mut depth = vec![f32::NAN; n];
        let mut agree = vec![0.0f32; n];
        for p in 0..n {
            if let Some(b) = self.at(p, 0, 0, None, tolerance) {
                rgb[3 * p..3 * p + 3].copy_from_slice(&b.rgb);
                depth[p] = b.depth;
                agree[p] = b.agreement;
            }
        }
        (rgb, depth, agree)
    }
}

impl PlateBuilder {
    /// A builder for `width × height` frames keeping up to `capacity` samples per pixel
    /// (1..=[`MAX_PLATE_FRAMES`]), with or without depth.
    pub fn new(
        width: u32,
        height: u32,
        capacity: usize,
        with_depth: bool,
    ) -> Result<Self, SceneError> {
        if capacity == 0 || capacity > MAX_PLATE_FRAMES {
            return Err(SceneError::Input(format!(
                "plate frames = {capacity}: expected 1 to {MAX_PLATE_FRAMES}"
            )));
        }
        let n = (width as usize) * (height as usize);
        Ok(PlateBuilder {
            width,
            height,
            capacity,
            with_depth,
            steps: Vec::with_capacity(capacity),
            count: vec![0; n],
            rgb: vec![0; n * capacity * 3],
            depth: if with_depth {
                vec![f32::NAN; n * capacity]
            } else {
                Vec::new()
            },
            frame: vec![0; n * capacity],
        })
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.steps.len()
    }

    /// Add the frame of `step` (after every earlier one): its colour, its depth (when the builder
    /// keeps depth) and the robot mask (`true` = robot, dilated by the caller); `what` names the
    /// frame in errors.
    pub fn add(
        &mut self,
        what: &str,
        step: usize,
        rgb: &RgbImage,
        depth: Option<&DepthImage>,
        robot: &[bool],
    ) -> Result<(), SceneError> {
        let n = self.count.len();
        if rgb.dimensions() != (self.width, self.height) || robot.len() != n {
            return Err(SceneError::Input(format!(
                "{what}: image {}x{} / mask of {} pixels, the plate is {}x{}",
                rgb.width(),
                rgb.height(),
                robot.len(),
                self.width,
                self.height
            )));
        }
        if self.steps.len() >= self.capacity {
            return Err(SceneError::Input(format!(
                "{what}: the plate holds {} frames already",
                self.capacity
            )));
        }
        if self.steps.last().is_some_and(|&s| s >= step) {
            return Err(SceneError::Input(format!(
                "{what}: step {step} comes after step {:?}",
                self.steps.last()
            )));
        }
        let depth = match (self.with_depth, depth) {
            (true, Some(d)) if d.metres.len() == n => Some(&d.metres),
            (true, _) => {
                return Err(SceneError::Input(format!(
                    "{what}: no depth image of {}x{}",
                    self.width, self.height
                )))
            }
            (false, _) => None,
        };
        let index = self.steps.len() as u8;
        let cap = self.capacity;
        let src = rgb.as_raw();
        for p in 0..n {
            if robot[p] {
                continue;
            }
            let slot = p * cap + self.count[p] as usize;
            self.rgb[3 * slot..3 * slot + 3].copy_from_slice(&src[3 * p..3 * p + 3]);
            if let Some(d) = depth {
                self.depth[slot] = d[p];
            }
            self.frame[slot] = index;
            self.count[p] += 1;
        }
        self.steps.push(step);
        Ok(())
    }

    /// The plate.
    pub fn finish(self) -> Plate {
        Plate {
            width: self.width,
            height: self.height,
            steps: self.steps,
            free: self.count,
            capacity: self.capacity,
            with_depth: self.with_depth,
            rgb: self.rgb,
            depth: self.depth,
            frame: self.frame,
        }
    }
}

/// The steps a plate samples: `count` spread evenly over `steps` (all of them when fewer), in order.
pub fn plate_steps(steps: usize, count: usize) -> Vec<usize> {
    if steps == 0 || count == 0 {
        return Vec::new();
    }
    if steps <= count {
        return (0..steps).collect();
    }
    let mut out: Vec<usize> = (0..count)
        .map(|k| {
            if count == 1 {
                steps / 2
            } else {
                (k * (steps - 1) + (count - 1) / 2) / (count - 1)
            }
        })
        .collect();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| image::Rgb(f(x, y)))
    }

    const TOL: Tolerance = Tolerance {
        rgb: 8,
        depth_m: 0.01,
    };

    /// A moving occluder over a static background: the plate is the background exactly where it was
    /// ever seen, unknown where it never was, and a transient outlier does not move the median.
    #[test]
    fn plate_is_the_median_of_free_samples() {
        let (w, h) = (8u32, 2u32);
        let background = |x: u32, y: u32| [(10 * x) as u8, (20 * y) as u8, 7];
        let mut b = PlateBuilder::new(w, h, 5, true).unwrap();
        for t in 0..5u32 {
            // the "robot" covers columns t and t+1 (column 7 is covered by nothing, column 0 only at t = 0)
            let robot: Vec<bool> = (0..w * h).map(|p| p % w == t || p % w == t + 1).collect();
            // a transient glint at pixel (6, 0) in frame 1
            let img = frame(w, h, |x, y| {
                if t == 1 && x == 6 && y == 0 {
                    [255, 255, 255]
                } else {
                    background(x, y)
                }
            });
            let depth = DepthImage {
                width: w,
                height: h,
                metres: (0..w * h).map(|p| 1.0 + 0.01 * p as f32).collect(),
            };
            b.add("t", 10 * t as usize, &img, Some(&depth), &robot)
                .unwrap();
        }
        let plate = b.finish();
        let (rgb, depth, agree) = plate.median(&TOL);
        for y in 0..h {
            for x in 0..w {
                let p = (y * w + x) as usize;
                assert_eq!(&rgb[3 * p..3 * p + 3], &background(x, y), "pixel {x},{y}");
                assert!((depth[p] - (1.0 + 0.01 * p as f32)).abs() < 1e-7);
            }
        }
        // column 0: covered at t = 0 only: 4 free samples of 5, all agreeing
        assert_eq!(plate.free[0], 4);
        assert!((agree[0] - 1.0).abs() < 1e-6);
        // (6, 0) is never covered: 5 free samples, of which the glint disagrees with the median
        assert_eq!(plate.free[6], 5);
        assert!((agree[6] - 0.8).abs() < 1e-6);
        // the glint changed the pixel once in 5 frames
        assert!((plate.change(6, background(6, 0), 1.06, &TOL) - 0.2).abs() < 1e-6);
        // a pixel covered in every frame is unknown
        let mut b = PlateBuilder::new(2, 1, 3, false).unwrap();
        for t in 0..3 {
            b.add("t", t, &frame(2, 1, |_, _| [1, 2, 3]), None, &[true, false])
                .unwrap();
        }
        let plate = b.finish();
        assert_eq!(plate.free, vec![0, 3]);
        assert!((plate.unknown_fraction() - 0.5).abs() < 1e-12);
        assert!(plate.at(0, 0, 0, None, &TOL).is_none());
        assert!(plate.at(1, 0, 0, None, &TOL).unwrap().depth.is_nan());
    }

    /// A scene that changes: an object rests at a pixel for the first 6 of 10 frames, then is gone.
    /// The global median shows the object; the plate at step 8 shows the table; behind the object
    /// (unlike it) is the table at any step; the pixel changed in 4 of 10 frames.
    #[test]
    fn the_plate_at_a_step_sees_the_scene_as_it_is_then() {
        let table = [100, 100, 100];
        let object = [200, 30, 30];
        let mut b = PlateBuilder::new(1, 1, 10, true).unwrap();
        for t in 0..10usize {
            let (c, z) = if t < 6 { (object, 0.9) } else { (table, 1.0) };
            let d = DepthImage {
                width: 1,
                height: 1,
                metres: vec![z],
            };
            b.add("t", t, &frame(1, 1, |_, _| c), Some(&d), &[false])
                .unwrap();
        }
        let plate = b.finish();
        assert_eq!(plate.median(&TOL).0, object.to_vec());
        let now = plate.at(0, 8, 3, None, &TOL).unwrap();
        assert_eq!(now.rgb, table);
        assert_eq!((now.samples, now.agreement), (3, 1.0));
        let early = plate.at(0, 1, 3, None, &TOL).unwrap();
        assert_eq!(early.rgb, object);
        let behind = plate.at(0, 1, 3, Some((object, 0.9)), &TOL).unwrap();
        assert_eq!(behind.rgb, table);
        assert!((behind.depth - 1.0).abs() < 1e-7);
        assert!((plate.change(0, object, 0.9, &TOL) - 0.4).abs() < 1e-6);
        assert!(plate.at(0, 1, 3, Some(([0, 0, 0], 5.0)), &TOL).is_some());
        // the object (0.9 m) hides the table (1.0 m) that 4 of 10 frames saw; the table hides nothing
        assert!((plate.occluded_share(0, 0.9, 0.015) - 0.4).abs() < 1e-6);
        assert_eq!(plate.occluded_share(0, 1.0, 0.015), 0.0);
    }

    #[test]
    fn plate_checks_sizes_order_and_capacity() {
        let mut b = PlateBuilder::new(2, 2, 1, false).unwrap();
        let e = b
            .add("step 3", 3, &frame(3, 2, |_, _| [0; 3]), None, &[false; 6])
            .unwrap_err()
            .to_string();
        assert!(e.contains("step 3"), "{e}");
        b.add("a", 0, &frame(2, 2, |_, _| [0; 3]), None, &[false; 4])
            .unwrap();
        assert!(b
            .add("b", 1, &frame(2, 2, |_, _| [0; 3]), None, &[false; 4])
            .is_err());
        assert!(PlateBuilder::new(2, 2, 0, false).is_err());
        let mut d = PlateBuilder::new(2, 2, 2, true).unwrap();
        assert!(d
            .add(
                "no depth",
                0,
                &frame(2, 2, |_, _| [0; 3]),
                None,
                &[false; 4]
            )
            .is_err());
        let mut o = PlateBuilder::new(1, 1, 3, false).unwrap();
        o.add("a", 5, &frame(1, 1, |_, _| [0; 3]), None, &[false])
            .unwrap();
        assert!(o
            .add("b", 5, &frame(1, 1, |_, _| [0; 3]), None, &[false])
            .is_err());
    }

    #[test]
    fn plate_steps_spread_over_the_episode() {
        assert_eq!(plate_steps(5, 10), vec![0, 1, 2, 3, 4]);
        assert_eq!(plate_steps(100, 2), vec![0, 99]);
        let s = plate_steps(1000, 24);
        assert_eq!(s.len(), 24);
        assert_eq!((s[0], s[23]), (0, 999));
        assert!(s.windows(2).all(|w| w[1] > w[0]));
        assert_eq!(plate_steps(7, 1), vec![3]);
        assert!(plate_steps(0, 3).is_empty());
    }
}

//! The scene's geometry under the synthesis (the stage between rendering and synthesis): what the
//! robot model, the calibration, the recorded depth and the episode's own frames determine about a
//! replaced state, computed, so that the learned models fill only what geometry cannot know
//! (STYLE.md habit 17).
//!
//! - [`plate`]: the robot-free background plate of a camera, from the episode's frames where the
//!   robot's mesh render does not cover a pixel (median, per-pixel confidence, unknown pixels).
//! - [`object`]: the held object's pixels, lifted with the recorded depth, carried by the grippers'
//!   rigid motion and drawn again with a z-buffer.
//! - [`compose`]: the frame of a replaced state from those layers: the source outside the masks bit
//!   for bit, the plate where the robot stood, the moved object, the robot's mesh depth; what is left
//!   for synthesis, per pixel.
//! - [`config`]: the `[scene]` table.
//!
//! Conventions: images are row-major, pixel `(x, y)` at index `y · width + x`, integer pixel centres
//! (OpenCV); depth is camera-frame z in metres, NaN where invalid; masks are `Vec<bool>` over the
//! pixels. This module knows no task, file or model: it takes images, geometry frames (from
//! [`crate::render`]) and cameras, and may import `render`, `episode` and `camera` only.

pub mod compose;
pub mod config;
pub mod object;
pub mod plate;

pub use compose::{
    compose, fill_depth, inpaint_depth, paste_rgb, ComposeCounts, ComposeInput, ComposeParams,
    Composed,
};
pub use config::{Composite, DepthFill, SceneConfig};
pub use object::{held_object, move_object, MovedObject, ObjectParams};
pub use plate::{plate_steps, Background, Plate, PlateBuilder, Tolerance, MAX_PLATE_FRAMES};

/// Errors of the scene stage; each names the input at fault.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// Inputs that do not fit together (sizes, counts).
    #[error("scene geometry: {0}")]
    Input(String),
}

/// Binary dilation of a row-major `w × h` mask with a `(2r+1)²` square, separably.
pub fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 || m.len() != w * h {
        return m.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        // running count of set pixels in the window
        let row = &m[y * w..(y + 1) * w];
        let mut count = row[..r.min(w)].iter().filter(|&&v| v).count();
        for x in 0..w {
            if x + r < w && row[x + r] {
                count += 1;
            }
            if x > r && row[x - r - 1] {
                count -= 1;
            }
            tmp[y * w + x] = count > 0;
        }
    }
    let mut out = vec![false; w * h];
    for x in 0..w {
        let mut count = (0..r.min(h)).filter(|&y| tmp[y * w + x]).count();
        for y in 0..h {
            if y + r < h && tmp[(y + r) * w + x] {
                count += 1;
            }
            if y > r && tmp[(y - r - 1) * w + x] {
                count -= 1;
            }
            out[y * w + x] = count > 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dilation_grows_a_pixel_into_a_square_clipped_at_the_border() {
        let (w, h) = (5, 4);
        let mut m = vec![false; w * h];
        m[w + 1] = true;
        let d = dilate(&m, w, h, 1);
        let set: Vec<usize> = (0..w * h).filter(|&i| d[i]).collect();
        assert_eq!(set, vec![0, 1, 2, 5, 6, 7, 10, 11, 12]);
        assert_eq!(dilate(&m, w, h, 0), m);
        // against the direct definition on a random mask
        let (w, h, r) = (23usize, 17usize, 3usize);
        let m: Vec<bool> = (0..w * h).map(|i| (i * 7919) % 13 == 0).collect();
        let d = dilate(&m, w, h, r);
        for y in 0..h {
            for x in 0..w {
                let direct = (y.saturating_sub(r)..=(y + r).min(h - 1))
                    .any(|yy| (x.saturating_sub(r)..=(x + r).min(w - 1)).any(|xx| m[yy * w + xx]));
                assert_eq!(d[y * w + x], direct, "{x},{y}");
            }
        }
    }
}

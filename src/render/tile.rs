//! 2×2 multi-view tiling (the paper's four-camera mode, after GENIMA), its inverse, and the skeleton
//! overlay on a source image. Quadrants are numbered row-major: 0 top-left, 1 top-right, 2 bottom-left,
//! 3 bottom-right; a [`TileOrder`] says which view (camera index) each quadrant shows.

use image::{RgbImage, RgbaImage};

use super::{RenderError, Result};

/// Which view goes in each quadrant (row-major); a permutation of `0..4`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileOrder(pub [usize; 4]);

impl Default for TileOrder {
    fn default() -> Self {
        Self([0, 1, 2, 3])
    }
}

impl TileOrder {
    /// Check that the order is a permutation of `0..4`.
    pub fn validate(&self) -> Result<()> {
        let mut seen = [false; 4];
        for &view in &self.0 {
            if view >= 4 || seen[view] {
                return Err(RenderError::Tiling {
                    what: format!("tile order {:?} is not a permutation of 0..4", self.0),
                });
            }
            seen[view] = true;
        }
        Ok(())
    }

    /// Pixel offset of quadrant `q` for tiles of `w`×`h`.
    pub(crate) fn offset(q: usize, w: u32, h: u32) -> (u32, u32) {
        ((q as u32 % 2) * w, (q as u32 / 2) * h)
    }
}

/// Tile four views of one size into a 2W×2H image, quadrant `q` showing `views[order.0[q]]`.
pub fn tile_2x2(views: &[RgbImage], order: TileOrder) -> Result<RgbImage> {
    order.validate()?;
    if views.len() != 4 {
        return Err(RenderError::Tiling {
            what: format!("need 4 views, got {}", views.len()),
        });
    }
    let (w, h) = views[0].dimensions();
    for (i, view) in views.iter().enumerate() {
        if view.dimensions() != (w, h) {
            return Err(RenderError::Tiling {
                what: format!(
                    "view {i} is {}x{}, view 0 is {w}x{h}",
                    view.width(),
                    view.height()
                ),
            });
        }
    }
    let mut out = RgbImage::new(2 * w, 2 * h);
    for (q, &view) in order.0.iter().enumerate() {
        let (x0, y0) = TileOrder::offset(q, w, h);
        image::imageops::replace(&mut out, &views[view], i64::from(x0), i64::from(y0));
    }
    Ok(out)
}

/// Split a 2W×2H tile image back into its four views, indexed by view (the inverse of [`tile_2x2`]).
pub fn untile_2x2(tiled: &RgbImage, order: TileOrder) -> Result<Vec<RgbImage>> {
    order.validate()?;
    let (tw, th) = tiled.dimensions();
    if tw % 2 != 0 || th % 2 != 0 || tw == 0 || th == 0 {
        return Err(RenderError::Tiling {
            what: format!("tile image {tw}x{th} does not split into 2x2 equal views"),
        });
    }
    let (w, h) = (tw / 2, th / 2);
    let mut views = vec![RgbImage::new(w, h); 4];
    for (q, &view) in order.0.iter().enumerate() {
        let (x0, y0) = TileOrder::offset(q, w, h);
        views[view] = image::imageops::crop_imm(tiled, x0, y0, w, h).to_image();
    }
    Ok(views)
}

/// Blend a skeleton over `source`: `out = source·(1 − α·a) + α·a·colour`, where `a` is the skeleton's
/// coverage (the alpha channel of [`super::RenderContext::render_skeleton_rgba`]) and `colour` the
/// skeleton colour recovered from the resolved pixel rendered over `background`.
pub fn overlay(
    skeleton: &RgbaImage,
    background: [u8; 3],
    source: &RgbImage,
    alpha: f64,
) -> Result<RgbImage> {
    if !(0.0..=1.0).contains(&alpha) {
        return Err(RenderError::OverlayAlpha(alpha));
    }
    if skeleton.dimensions() != source.dimensions() {
        return Err(RenderError::OverlaySize {
            got_w: source.width(),
            got_h: source.height(),
            want_w: skeleton.width(),
            want_h: skeleton.height(),
        });
    }
    let mut out = source.clone();
    for (dst, sk) in out.pixels_mut().zip(skeleton.pixels()) {
        let a = f64::from(sk[3]) / 255.0;
        for c in 0..3 {
            // resolved = colour·a + background·(1 − a)  ⇒  colour·a = resolved − background·(1 − a)
            let premultiplied =
                (f64::from(sk[c]) - f64::from(background[c]) * (1.0 - a)).clamp(0.0, 255.0);
            let v = f64::from(dst[c]) * (1.0 - alpha * a) + alpha * premultiplied;
            dst[c] = v.round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_must_be_a_permutation() {
        assert!(TileOrder([0, 1, 1, 3]).validate().is_err());
        assert!(TileOrder([0, 1, 2, 4]).validate().is_err());
        assert!(TileOrder([3, 0, 2, 1]).validate().is_ok());
    }

    #[test]
    fn overlay_keeps_uncovered_pixels_and_blends_covered_ones() {
        let mut sk = RgbaImage::new(2, 1);
        sk.put_pixel(0, 0, image::Rgba([200, 100, 0, 255]));
        let src = RgbImage::from_pixel(2, 1, image::Rgb([10, 20, 30]));
        let out = overlay(&sk, [0, 0, 0], &src, 0.5).unwrap_or_default();
        assert_eq!(out.get_pixel(1, 0).0, [10, 20, 30]);
        assert_eq!(out.get_pixel(0, 0).0, [105, 60, 15]);
        assert!(overlay(&sk, [0, 0, 0], &RgbImage::new(3, 1), 0.5).is_err());
    }
}

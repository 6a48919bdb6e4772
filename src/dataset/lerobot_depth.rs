//! Depth maps as LeRobot ≥ 0.6 stores them: a camera `<cam>`'s depth is the feature
//! `observation.images.<cam>_depth`, shape (H, W, 1), flagged `is_depth_map` in its `info`.
//! - Video mode: each map quantised to a 12-bit code (`video.depth_min`, `video.depth_max`,
//!   `video.shift` in metres, `video.use_log`; defaults 0.01, 10, 3.5, log) and encoded as
//!   `gray12le` HEVC (libx265, lossless on the codes, a keyframe every 2 frames):
//!   `code = clip(rint(4095 · (ln(d + shift) − ln(min + shift)) / (ln(max + shift) − ln(min + shift))), 0, 4095)`
//!   computed in float32 as numpy computes it, and back
//!   `d = clamp(exp(code · scale + ln(min + shift)) − shift, min, max)`.
//! - Image mode: an uncompressed TIFF per frame in the parquet row, float32 metres (`depth_unit`
//!   `"m"`) or uint16 millimetres (`"mm"`).
//!
//! Values outside [min, max] saturate, as in LeRobot (a 0, "no measurement", reads back as `min`).

use std::path::Path;

use super::lerobot::LerobotError;

fn fail<T>(path: &Path, field: &str, what: impl Into<String>) -> Result<T, LerobotError> {
    Err(LerobotError {
        path: path.to_path_buf(),
        field: (!field.is_empty()).then(|| field.to_string()),
        what: what.into(),
    })
}

/// LeRobot's 12-bit depth code range.
pub const QMAX: u16 = 4095;

/// The quantiser of a depth video (`video.depth_min` … of the feature's `info`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantiser {
    pub min_m: f64,
    pub max_m: f64,
    pub shift_m: f64,
    pub log: bool,
}

impl Default for Quantiser {
    fn default() -> Self {
        Quantiser {
            min_m: 0.01,
            max_m: 10.0,
            shift_m: 3.5,
            log: true,
        }
    }
}

impl Quantiser {
    /// The quantiser a feature's `info` names (LeRobot's defaults for what it does not).
    pub fn from_info(info: Option<&serde_json::Value>) -> Quantiser {
        let d = Quantiser::default();
        let get = |k: &str, v: f64| {
            info.and_then(|i| i.get(k))
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(v)
        };
        Quantiser {
            min_m: get("video.depth_min", d.min_m),
            max_m: get("video.depth_max", d.max_m),
            shift_m: get("video.shift", d.shift_m),
            log: info
                .and_then(|i| i.get("video.use_log"))
                .and_then(serde_json::Value::as_bool)
                .unwrap_or(d.log),
        }
    }

    /// Whether the quantiser can be used (min + shift > 0, min < max, all finite).
    pub fn check(&self) -> Result<(), String> {
        let ok = [self.min_m, self.max_m, self.shift_m]
            .iter()
            .all(|x| x.is_finite())
            && self.min_m < self.max_m
            && (!self.log || self.min_m + self.shift_m > 0.0);
        if ok {
            Ok(())
        } else {
            Err(format!(
                "depth_min {} / depth_max {} / shift {}: min < max and min + shift > 0 expected",
                self.min_m, self.max_m, self.shift_m
            ))
        }
    }

    /// The code of a depth in metres (float32 arithmetic, as LeRobot's numpy code does it).
    pub fn code(&self, d_m: f32) -> u16 {
        let (lo, hi, shift) = (self.min_m as f32, self.max_m as f32, self.shift_m as f32);
        let norm = if self.log {
            let log_min = f64::from(lo + shift).ln();
            let log_max = f64::from(hi + shift).ln();
            ((d_m + shift).ln() - log_min as f32) / ((log_max - log_min) as f32)
        } else {
            (d_m - lo) / (hi - lo)
        };
        let x = (norm * f32::from(QMAX)).round_ties_even();
        if x.is_nan() {
            // NaN (no measurement) saturates low, like a 0
            return 0;
        }
        x.clamp(0.0, f32::from(QMAX)) as u16
    }

    /// The depth in metres of a code.
    pub fn metres(&self, code: u16) -> f32 {
        let c = f64::from(code.min(QMAX));
        let d = if self.log {
            let offset = (self.min_m + self.shift_m).ln();
            let scale = ((self.max_m + self.shift_m).ln() - offset) / f64::from(QMAX);
            (c * scale + offset).exp() - self.shift_m
        } else {
            c * (self.max_m - self.min_m) / f64::from(QMAX) + self.min_m
        };
        d.clamp(self.min_m, self.max_m) as f32
    }

    /// The largest error of a depth in [min, max] after a round trip: half the widest step.
    pub fn half_step_m(&self) -> f64 {
        f64::from(self.metres(QMAX) - self.metres(QMAX - 1)) / 2.0
    }
}

/// Whether a feature is a depth map (`info.is_depth_map`, or the older `info."video.is_depth_map"`).
pub fn is_depth_map(info: Option<&serde_json::Value>) -> bool {
    info.is_some_and(|i| {
        ["is_depth_map", "video.is_depth_map"]
            .iter()
            .any(|k| i.get(k).and_then(serde_json::Value::as_bool) == Some(true))
    })
}

/// An image-mode depth frame (TIFF bytes) in metres: float32 as metres, uint16 as millimetres
/// (`unit` overrides: `"m"` or `"mm"`).
pub fn tiff_metres(
    path: &Path,
    key: &str,
    bytes: &[u8],
    unit: Option<&str>,
    (w, h): (u32, u32),
) -> Result<Vec<f32>, LerobotError> {
    use tiff::decoder::{Decoder, DecodingResult, Limits};
    let mut limits = Limits::default();
    limits.decoding_buffer_size = (w as usize * h as usize * 8).max(1 << 16);
    let mut d = Decoder::new(std::io::Cursor::new(bytes))
        .map(|d| d.with_limits(limits))
        .or_else(|e| fail(path, key, format!("depth TIFF: {e}")))?;
    let (tw, th) = d
        .dimensions()
        .or_else(|e| fail(path, key, format!("depth TIFF: {e}")))?;
    if (tw, th) != (w, h) {
        return fail(
            path,
            key,
            format!("depth TIFF {tw}x{th}, the feature is {w}x{h}"),
        );
    }
    let scale = |default: f32| match unit {
        Some("m") => 1.0,
        Some("mm") => 1e-3,
        _ => default,
    };
    let v: Vec<f32> = match d
        .read_image()
        .or_else(|e| fail(path, key, format!("depth TIFF: {e}")))?
    {
        DecodingResult::F32(v) => {
            let s = scale(1.0);
            v.into_iter().map(|x| x * s).collect()
        }
        DecodingResult::U16(v) => {
            let s = scale(1e-3);
            v.into_iter().map(|x| f32::from(x) * s).collect()
        }
        _ => return fail(path, key, "depth TIFF: float32 or uint16 samples expected"),
    };
    if v.len() != (w * h) as usize {
        return fail(
            path,
            key,
            format!("depth TIFF: {} samples for {w}x{h}", v.len()),
        );
    }
    Ok(v)
}

/// A depth frame in metres as an uncompressed float32 TIFF (LeRobot's image mode, `depth_unit` "m").
pub fn tiff_bytes(metres: &[f32], (w, h): (u32, u32)) -> Result<Vec<u8>, String> {
    use tiff::encoder::{colortype, TiffEncoder};
    let mut out = std::io::Cursor::new(Vec::new());
    TiffEncoder::new(&mut out)
        .and_then(|mut e| e.write_image::<colortype::Gray32Float>(w, h, metres))
        .map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_lerobots() {
        let q = Quantiser::default();
        // known answers from lerobot 0.6.2's quantize_depth (float32 input in metres)
        assert_eq!(q.code(0.01), 0);
        assert_eq!(q.code(10.0), 4095);
        assert_eq!(q.code(0.0), 0);
        assert_eq!(q.code(20.0), 4095);
        assert_eq!(q.code(f32::NAN), 0);
        // ln(0.3 + 3.5) − ln 3.51 = 0.07934, over ln 13.5 − ln 3.51 = 1.34713: 241.2 → 241
        assert_eq!(q.code(0.3), 241);
        // lerobot 0.6.2: quantize_depth([0.5, 1, 2]) = [397, 755, 1365]
        assert_eq!([q.code(0.5), q.code(1.0), q.code(2.0)], [397, 755, 1365]);
        // and dequantize_depth([1, 241, 1000, 4094], "m") = [0.011154, 0.29959, 1.3772, 9.9956]
        for (c, m) in [
            (1, 0.011154),
            (241, 0.29959),
            (1000, 1.3772),
            (4094, 9.9956),
        ] {
            assert!(
                (f64::from(q.metres(c)) - m).abs() < 1e-4 * m.max(1.0),
                "code {c}"
            );
        }
        for c in [0, 1, 241, 1000, 4094, 4095] {
            assert_eq!(q.code(q.metres(c)), c, "code {c}");
        }
        // the step is (d + 3.5) · ln(13.5 / 3.51) / 4095: 1.81 mm at 2 m
        let step = q.metres(q.code(2.0) + 1) - q.metres(q.code(2.0));
        assert!((f64::from(step) - 5.5 * 3.2896e-4).abs() < 2e-5, "{step}");
        assert!((q.half_step_m() - 13.5 * 3.2896e-4 / 2.0).abs() < 1e-5);
    }

    #[test]
    fn tiff_frames_round_trip() {
        let d: Vec<f32> = (0..64 * 48).map(|i| 0.3 + i as f32 * 1e-4).collect();
        let bytes = tiff_bytes(&d, (64, 48)).unwrap();
        assert_eq!(
            tiff_metres(Path::new("x"), "k", &bytes, None, (64, 48)).unwrap(),
            d
        );
        assert!(tiff_metres(Path::new("x"), "k", &bytes, None, (64, 64)).is_err());
        assert!(tiff_metres(Path::new("x"), "k", b"II*\0garbage", None, (64, 48)).is_err());
    }
}

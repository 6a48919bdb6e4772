//! The `[scene]` table of a task config: how a replaced state's frame is composed.
//!
//! ```toml
//! [scene]
//! composite = "masks"            # or "whole_frame": the synthesised frame replaces the source (the paper)
//! robot_dilate_px = 3            # dilation of the source robot's mask (calibration error, soft edges)
//! plate_frames = 32              # frames sampled per episode for the robot-free plate (memory: 8 B/px each)
//! plate_window = 5               # the plate at a step: the median of this many free frames nearest in time
//! plate_min_confidence = 0.5     # … used only when this share of them agree
//! plate_rgb_tolerance = 12       # a frame agrees with the median within this per channel …
//! plate_depth_tolerance_m = 0.01 # … and this in depth
//! occlusion_margin_m = 0.01      # a scene surface nearer than the robot by this occludes it
//! depth_fill = "inpaint"         # depth geometry leaves unknown: "inpaint" (from the scene around it)
//!                                # or "model" (the [synth] depth_model; invalid without one)
//! carry_object = true            # in contact states, move the held object with the grippers
//! object_depth_threshold_m = 0.015  # the moving object hides, nearer by this, …
//! object_min_change = 0.25       # … what this share of the plate's frames saw there
//! object_max_distance_m = 0.35   # and lies within this of a holding TCP
//! object_depth_jump_m = 0.03     # neighbouring object pixels differ in depth by at most this
//! object_seed_radius_px = 3      # the object touches a holding gripper within this many pixels
//! ```

use serde::{Deserialize, Serialize};

use super::compose::ComposeParams;
use super::object::ObjectParams;
use super::plate::MAX_PLATE_FRAMES;

/// How a replaced state's frame is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Composite {
    /// By geometry's masks: the source outside the robot and object regions bit for bit, the plate
    /// where the robot stood, the robot's mesh depth; synthesis only where nothing else knows.
    #[default]
    Masks,
    /// The synthesised frame (RGB and, with a depth model, depth) everywhere, as the paper does.
    WholeFrame,
}

/// Who fills the depth that geometry leaves unknown (where the robot stood and no frame of the
/// episode ever saw the scene).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DepthFill {
    /// The nearest known scene around each pixel ([`super::inpaint_depth`]).
    #[default]
    Inpaint,
    /// The learned depth model (`[synth] depth_model`; without one the pixels stay invalid).
    Model,
}

/// The `[scene]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// Masks (default) or the whole frame.
    pub composite: Composite,
    /// Dilation of the source robot's mask, pixels.
    pub robot_dilate_px: u32,
    /// Frames sampled for the plate (1..=255).
    pub plate_frames: usize,
    /// Free frames nearest in time the plate's median is taken over (0: all).
    pub plate_window: usize,
    /// Minimum confidence of a plate pixel.
    pub plate_min_confidence: f32,
    /// Agreement tolerance of the plate's colour, per channel.
    pub plate_rgb_tolerance: u8,
    /// Agreement tolerance of the plate's depth, metres.
    pub plate_depth_tolerance_m: f32,
    /// Occlusion margin, metres.
    pub occlusion_margin_m: f32,
    /// Who fills unknown depth.
    pub depth_fill: DepthFill,
    /// Move the held object in contact states.
    pub carry_object: bool,
    /// See [`ObjectParams::depth_threshold_m`].
    pub object_depth_threshold_m: f32,
    /// See [`ObjectParams::min_change`].
    pub object_min_change: f32,
    /// See [`ObjectParams::max_distance_m`].
    pub object_max_distance_m: f64,
    /// See [`ObjectParams::depth_jump_m`].
    pub object_depth_jump_m: f32,
    /// See [`ObjectParams::seed_radius_px`].
    pub object_seed_radius_px: u32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        let c = ComposeParams::default();
        let o = ObjectParams::default();
        SceneConfig {
            composite: Composite::Masks,
            robot_dilate_px: c.robot_dilate_px,
            plate_frames: 32,
            plate_window: c.plate_window,
            plate_min_confidence: c.plate_min_confidence,
            plate_rgb_tolerance: c.tolerance.rgb,
            plate_depth_tolerance_m: c.tolerance.depth_m,
            occlusion_margin_m: c.occlusion_margin_m,
            depth_fill: DepthFill::Inpaint,
            carry_object: true,
            object_depth_threshold_m: o.depth_threshold_m,
            object_min_change: o.min_change,
            object_max_distance_m: o.max_distance_m,
            object_depth_jump_m: o.depth_jump_m,
            object_seed_radius_px: o.seed_radius_px,
        }
    }
}

impl SceneConfig {
    /// Check every field; the message names the field and the value.
    pub fn validate(&self) -> Result<(), String> {
        if self.robot_dilate_px > 256 {
            return Err(format!(
                "scene.robot_dilate_px = {}: expected 0 to 256",
                self.robot_dilate_px
            ));
        }
        if self.object_seed_radius_px > 256 {
            return Err(format!(
                "scene.object_seed_radius_px = {}: expected 0 to 256",
                self.object_seed_radius_px
            ));
        }
        if !(1..=MAX_PLATE_FRAMES).contains(&self.plate_frames) {
            return Err(format!(
                "scene.plate_frames = {}: expected 1 to {MAX_PLATE_FRAMES}",
                self.plate_frames
            ));
        }
        if self.plate_window > MAX_PLATE_FRAMES {
            return Err(format!(
                "scene.plate_window = {}: expected 0 to {MAX_PLATE_FRAMES}",
                self.plate_window
            ));
        }
        if !(0.0..=1.0).contains(&self.object_min_change) {
            return Err(format!(
                "scene.object_min_change = {}: expected 0 to 1",
                self.object_min_change
            ));
        }
        if !(0.0..=1.0).contains(&self.plate_min_confidence) {
            return Err(format!(
                "scene.plate_min_confidence = {}: expected 0 to 1",
                self.plate_min_confidence
            ));
        }
        for (field, v) in [
            ("plate_depth_tolerance_m", self.plate_depth_tolerance_m),
            ("occlusion_margin_m", self.occlusion_margin_m),
            ("object_depth_threshold_m", self.object_depth_threshold_m),
            ("object_depth_jump_m", self.object_depth_jump_m),
        ] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return Err(format!("scene.{field} = {v}: expected 0 to 10 m"));
            }
        }
        if !(self.object_max_distance_m.is_finite()
            && self.object_max_distance_m > 0.0
            && self.object_max_distance_m <= 10.0)
        {
            return Err(format!(
                "scene.object_max_distance_m = {}: expected > 0 and at most 10 m",
                self.object_max_distance_m
            ));
        }
        Ok(())
    }

    /// The composition's parameters.
    pub fn compose(&self) -> ComposeParams {
        ComposeParams {
            robot_dilate_px: self.robot_dilate_px,
            plate_min_confidence: self.plate_min_confidence,
            occlusion_margin_m: self.occlusion_margin_m,
            plate_window: self.plate_window,
            tolerance: super::plate::Tolerance {
                rgb: self.plate_rgb_tolerance,
                depth_m: self.plate_depth_tolerance_m,
            },
        }
    }

    /// The held object's parameters.
    pub fn object(&self) -> ObjectParams {
        ObjectParams {
            depth_threshold_m: self.object_depth_threshold_m,
            min_change: self.object_min_change,
            max_distance_m: self.object_max_distance_m,
            depth_jump_m: self.object_depth_jump_m,
            seed_radius_px: self.object_seed_radius_px,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_table_parses_and_names_bad_fields() {
        let c: SceneConfig = toml::from_str("").unwrap();
        assert_eq!(c, SceneConfig::default());
        assert_eq!(c.composite, Composite::Masks);
        let c: SceneConfig =
            toml::from_str("composite = \"whole_frame\"\nplate_frames = 8").unwrap();
        assert_eq!(c.composite, Composite::WholeFrame);
        assert_eq!(c.plate_frames, 8);
        let bad: SceneConfig = toml::from_str("plate_frames = 0").unwrap();
        assert!(bad
            .validate()
            .unwrap_err()
            .contains("scene.plate_frames = 0"));
        let bad: SceneConfig = toml::from_str("plate_min_confidence = 1.5").unwrap();
        assert!(bad.validate().unwrap_err().contains("plate_min_confidence"));
        assert!(toml::from_str::<SceneConfig>("composite = \"half\"").is_err());
        assert!(toml::from_str::<SceneConfig>("plate = 3").is_err());
    }
}

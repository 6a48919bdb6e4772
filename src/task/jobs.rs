//! The `[augment]` and `[synth]` tables of a task config (the jobs' own settings).
//!
//! ```toml
//! [augment]
//! frames_in_flight = 64      # steps held between reading and writing (bounds memory)
//! synth_batch = 8            # replaced states per synthesis call
//! on_bad_episode = "skip"    # or "fail"
//! report_states = 6          # replaced states per episode shown in report/index.html, spread over
//!                            # the episode with contact states among them
//!
//! [synth]
//! rgb_model = "../assets/models/demo-rgb"      # a model directory written by ropa train-controlnet
//! depth_model = "../assets/models/demo-depth"  # optional; without it replaced depth is written invalid
//! device = "auto"            # auto | cpu | cuda[:N]
//! scheduler = "ddim"         # or "dpmsolver++"
//! steps = 20
//! guidance_scale = 1.0
//! strength = 1.0             # RGB img2img strength from the source (1: from noise)
//! depth_steps = 20
//! depth_strength = 0.8       # depth img2img strength from the source depth colormap
//! seed = 0
//! batch_size = 8             # frames per denoising batch
//! threads = 0                # CPU threads for torch; 0: the cores other processes leave idle
//! # depth_near_m / depth_far_m: the colormap range (default: the depth model's training range)
//! ```

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// What to do with an episode that cannot be read or processed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum OnBadEpisode {
    /// Report it (path and error), go on with the others, exit 1 at the end.
    #[default]
    Skip,
    /// Stop the run.
    Fail,
}

/// `[augment]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    /// Steps held between reading and writing.
    pub frames_in_flight: usize,
    /// Replaced states per synthesis call.
    pub synth_batch: usize,
    /// Bad episode policy.
    pub on_bad_episode: OnBadEpisode,
    /// Replaced states per episode shown in the report (spread over the episode, contact states among
    /// them when the episode has any).
    pub report_states: usize,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            frames_in_flight: 64,
            synth_batch: 8,
            on_bad_episode: OnBadEpisode::Skip,
            report_states: 6,
        }
    }
}

/// `[synth]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SynthConfig {
    /// RGB model directory (relative to the config file).
    pub rgb_model: Option<PathBuf>,
    /// Depth model directory.
    pub depth_model: Option<PathBuf>,
    /// Torch device.
    pub device: String,
    /// Sampler.
    pub scheduler: String,
    /// RGB denoising steps.
    pub steps: u32,
    /// Classifier-free guidance.
    pub guidance_scale: f64,
    /// RGB img2img strength.
    pub strength: f64,
    /// Depth denoising steps.
    pub depth_steps: u32,
    /// Depth img2img strength.
    pub depth_strength: f64,
    /// Base seed of the synthesis noise.
    pub seed: u64,
    /// Frames per denoising batch.
    pub batch_size: u32,
    /// Moved to `[scene] robot_dilate_px` (kept only to name the move when a config still sets it).
    #[serde(skip_serializing)]
    pub composite_dilate_px: Option<u32>,
    /// CPU threads for torch; 0: `OMP_NUM_THREADS` when set, else the cores that other processes leave
    /// idle (see [`SynthConfig::torch_threads`]).
    pub threads: usize,
    /// Colormap range, metres (default: the depth model's training range).
    pub depth_near_m: Option<f32>,
    /// See `depth_near_m`.
    pub depth_far_m: Option<f32>,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            rgb_model: None,
            depth_model: None,
            device: "auto".into(),
            scheduler: "ddim".into(),
            steps: 20,
            guidance_scale: 1.0,
            strength: 1.0,
            depth_steps: 20,
            depth_strength: 0.8,
            seed: 0,
            batch_size: 8,
            composite_dilate_px: None,
            threads: 0,
            depth_near_m: None,
            depth_far_m: None,
        }
    }
}

impl AugmentConfig {
    /// Check every field; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (field, v, lo, hi) in [
            ("frames_in_flight", self.frames_in_flight, 2, 100_000),
            ("synth_batch", self.synth_batch, 1, 4096),
            ("report_states", self.report_states, 0, 10_000),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(format!("augment.{field} = {v}: expected {lo} to {hi}"));
            }
        }
        Ok(())
    }
}

impl SynthConfig {
    /// Check every field; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !["ddim", "dpmsolver++"].contains(&self.scheduler.as_str()) {
            return Err(format!(
                "synth.scheduler = {:?}: expected ddim or dpmsolver++",
                self.scheduler
            ));
        }
        for (field, v, hi) in [
            ("steps", self.steps, 10_000),
            ("depth_steps", self.depth_steps, 10_000),
            ("batch_size", self.batch_size, 4096),
        ] {
            if !(1..=hi).contains(&v) {
                return Err(format!("synth.{field} = {v}: expected 1 to {hi}"));
            }
        }
        if let Some(px) = self.composite_dilate_px {
            return Err(format!(
                "synth.composite_dilate_px = {px}: moved to [scene] robot_dilate_px (frames are now composed by the robot's mesh masks by default; [scene] composite = \"whole_frame\" replaces the whole frame as the paper does)"
            ));
        }
        for (name, v) in [
            ("strength", self.strength),
            ("depth_strength", self.depth_strength),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!("synth.{name} = {v}: expected 0 < strength <= 1"));
            }
        }
        if !(self.guidance_scale.is_finite() && self.guidance_scale >= 1.0) {
            return Err(format!(
                "synth.guidance_scale = {}: expected >= 1",
                self.guidance_scale
            ));
        }
        if self.batch_size == 0 {
            return Err("synth.batch_size = 0: expected >= 1".into());
        }
        if self.threads > 1024 {
            return Err(format!(
                "synth.threads = {}: expected 0 (auto) to 1024",
                self.threads
            ));
        }
        if let (Some(n), Some(f)) = (self.depth_near_m, self.depth_far_m) {
            if !(n.is_finite() && f.is_finite() && 0.0 <= n && n < f) {
                return Err(format!(
                    "synth.depth_near_m / depth_far_m = {n} / {f}: expected 0 <= near < far"
                ));
            }
        }
        Ok(())
    }
}

impl SynthConfig {
    /// The torch thread count to use: `threads`, or with 0 the cores this process may use minus those
    /// other processes keep busy (the 1-minute load average, rounded), at least 1. On a 2-core machine
    /// an idle box gives 2 and a box where another job runs gives 1: with two threads against a busy
    /// core, OpenMP's spinning threads made synthesis about 10x slower than one thread.
    /// `None` with 0 when `OMP_NUM_THREADS` is set: torch then follows it.
    pub fn torch_threads(&self) -> Option<usize> {
        if self.threads > 0 {
            return Some(self.threads);
        }
        if std::env::var_os("OMP_NUM_THREADS").is_some_and(|v| !v.is_empty()) {
            return None;
        }
        let cores = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        let busy = std::fs::read_to_string("/proc/loadavg")
            .ok()
            .and_then(|t| t.split_whitespace().next()?.parse::<f64>().ok())
            .unwrap_or(0.0);
        let busy = if busy.is_finite() {
            busy.round().max(0.0) as usize
        } else {
            0
        };
        Some(cores.saturating_sub(busy).clamp(1, cores.max(1)))
    }
}

//! The typed records the augment stages hand on and write: one [`StateRecord`] per k-th state (its
//! outcome, contact flags, perturbation, synthesis seeds and depth), one [`EpisodeProvenance`] per
//! episode (`DIR/provenance/<name>.json`). The report and `ropa eval` read these records; nothing
//! parses free text to learn an outcome.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::perturb::{KeepReason, Perturbation};

/// Output format version of `manifest.json` and the provenance files (2: faithful copies, episodes
/// keyed by file name).
pub const AUGMENT_FORMAT_VERSION: u32 = 2;
/// MCAP metadata record with the per-state provenance of an augmented copy.
pub const AUGMENT_RECORD: &str = "ropa.augment";

/// What became of a k-th state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StateOutcome {
    /// Perturbed, solved and synthesised: the augmented copy holds the new state.
    Replaced,
    /// Written as recorded (see the reason).
    Kept,
}

/// What a replaced state's depth holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum DepthOutcome {
    /// Not a replaced state.
    #[default]
    #[serde(rename = "")]
    None,
    /// Synthesised by the depth model.
    Synthesised,
    /// No depth model: written invalid.
    Invalidated,
    /// Composed from geometry: the robot's mesh depth, the plate, the moved object and the recorded
    /// depth; the depth model (when set) filled the pixels none of these knew (`scene` counts them).
    Geometry,
}

impl DepthOutcome {
    fn is_none(&self) -> bool {
        *self == DepthOutcome::None
    }
}

/// A message of the input that the augmented copy holds with new values.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EditedMessage {
    /// Its topic.
    pub topic: String,
    /// Its log time, ns.
    pub log_time_ns: u64,
    /// What was replaced (`positions, velocities, efforts`, `targets`, `image`, `depth`).
    pub fields: String,
}

/// One k-th state in the provenance.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StateRecord {
    /// Step index.
    pub step: usize,
    /// Step log time, ns.
    pub time_ns: u64,
    /// Contact flags, left and right.
    pub contact: [bool; 2],
    /// Replaced or kept.
    pub outcome: StateOutcome,
    /// Why it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<KeepReason>,
    /// Details of the optimiser status (the method of a replaced state; the last failure of a kept one).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub detail: String,
    /// The perturbation (see [`crate::perturb::Perturbation`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perturbation: Option<Perturbation>,
    /// The recorded joint state of the arms' models (full q), left and right.
    pub original_q: [Vec<f64>; 2],
    /// The recorded action of the arms' models (full q), left and right.
    pub original_action: [Vec<f64>; 2],
    /// Synthesis seed per view.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub synthesis_seeds: Vec<u64>,
    /// What the replaced depth holds.
    #[serde(default, skip_serializing_if = "DepthOutcome::is_none")]
    pub depth: DepthOutcome,
    /// Per camera of a state composed by masks: where its pixels came from, and the held object
    /// moved.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scene: Vec<super::geometry::ViewScene>,
    /// The messages of the input written with new values (a replaced state's joint states, actions,
    /// images and depth); every other message of the copy is the input's, byte for byte.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub messages: Vec<EditedMessage>,
    /// A kept state whose last failed attempt was an IK failure (this run's summary only).
    #[serde(skip)]
    pub ik_failed: bool,
}

impl StateRecord {
    /// Was the state replaced?
    pub fn replaced(&self) -> bool {
        self.outcome == StateOutcome::Replaced
    }

    /// In contact (either arm)?
    pub fn in_contact(&self) -> bool {
        self.contact[0] || self.contact[1]
    }
}

/// Provenance of one augmented episode (`DIR/provenance/<name>.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeProvenance {
    /// [`AUGMENT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The input file.
    pub source: PathBuf,
    /// Views synthesised (camera names, or `tiled`).
    pub views: Vec<String>,
    /// Steps in the episode.
    pub steps: usize,
    /// Every k-th state.
    pub states: Vec<StateRecord>,
    /// Recorded model joint vectors per step, left and right (for the report's plots).
    pub trajectory: [Vec<Vec<f64>>; 2],
    /// How each arm's contact was detected (`left`, `right`: torque residuals, or without efforts
    /// the gripper and the tracking error).
    #[serde(default)]
    pub contact_method: std::collections::BTreeMap<String, String>,
}

impl EpisodeProvenance {
    /// Read a provenance file; errors name it.
    pub fn read(path: &std::path::Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// The replaced states.
    pub fn replaced(&self) -> impl Iterator<Item = &StateRecord> {
        self.states.iter().filter(|s| s.replaced())
    }
}

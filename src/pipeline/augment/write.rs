//! The write stage of `ropa augment`: the augmented copy of an episode is the input file copied
//! message for message ([`crate::episode::rewrite`]), with the messages of each replaced state edited
//! in their own encoding — the joint states (new positions, and velocities and efforts carried over
//! by [`crate::perturb::transfer_rates`]), the action targets, the images and the depth. When the
//! episode ends, its provenance, report images, the byte copy of the original and its manifest entry
//! are written.
//!
//! The copy advances after each batch up to the first message of the next k-th state still to be
//! decided, so the edits of a batch are applied as soon as the copy reaches them.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::output::{relative, Manifest, ManifestEpisode};
use super::produce::{Item, Job, Shown};
use super::records::{
    DepthOutcome, EditedMessage, EpisodeProvenance, StateRecord, AUGMENT_FORMAT_VERSION,
    AUGMENT_RECORD,
};
use super::synthesise::Synthesised;
use super::Summary;
use crate::episode::rewrite::{Edit, JointEdit, MessageRef, RewriteOptions, Rewriter};
use crate::episode::{DepthImage, EpisodeMeta, RgbImage, Step, StepMessage, StreamRole};
use crate::perturb::{transfer_rates, Perturbation};
use crate::pipeline::report;
use crate::pipeline::views::Views;
use crate::robot::rig::Side;
use crate::robot::RobotData;
use crate::task::{atomic, Task};

/// What a replaced state's velocities and efforts hold (the provenance says it too).
pub const RATES_POLICY: &str = "velocity: the recorded TCP twist realised at the new joints (J(q~)^+ J(q) dq); \
effort: the recorded torque with the rigid-body part exchanged (tau - RNEA(q, dq, 0) + RNEA(q~, dq~, 0)); \
grippers unchanged";

/// The report images of a shown state, complete (taken when its step is written).
struct ShownState {
    step: usize,
    shown: Shown,
    synthesised: RgbImage,
    depth: DepthImage,
}

/// The episode being written.
pub(super) struct Current {
    /// How each arm's contact was detected (left, right).
    contact_method: [String; 2],
    pub index: usize,
    pub file: PathBuf,
    name: String,
    pub views: Views,
    meta: EpisodeMeta,
    rewriter: Rewriter<atomic::AtomicFile>,
    edits: HashMap<MessageRef, Edit>,
    /// The k-th states not written yet: their step and first message (suffix minimum).
    pending: Vec<(usize, MessageRef)>,
    records: Vec<StateRecord>,
    shown: Vec<ShownState>,
    steps: usize,
    pub goal: String,
}

/// The run's provenance, as the `ropa.augment` record holds it beside the per-state records.
fn provenance(task: &Task, file: &Path) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("format_version".into(), AUGMENT_FORMAT_VERSION.to_string()),
        ("ropa.version".into(), env!("CARGO_PKG_VERSION").into()),
        ("source".into(), file.to_string_lossy().into_owned()),
        ("config".into(), task.text.clone()),
        ("perturb.seed".into(), task.file.perturb.seed.to_string()),
        ("synth.seed".into(), task.file.synth.seed.to_string()),
        (
            "label_mode".into(),
            format!("{:?}", task.file.perturb.label_mode).to_lowercase(),
        ),
        ("rates".into(), RATES_POLICY.into()),
    ])
}

impl Current {
    /// Start the augmented copy of episode `index` (`file`) under `out/augmented/`; `kth` lists
    /// each k-th state's step and first message.
    pub fn start(
        out: &Path,
        index: usize,
        file: PathBuf,
        meta: EpisodeMeta,
        views: Views,
        mut kth: Vec<(usize, MessageRef)>,
        contact_method: [String; 2],
    ) -> anyhow::Result<Current> {
        let name = file
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| format!("episode_{index:04}.mcap"));
        let target = out.join("augmented").join(&name);
        let policy = atomic::Policy {
            overwrite: true,
            inputs: vec![file.clone()],
        };
        let sink = atomic::AtomicFile::create(&target, &policy)
            .with_context(|| format!("creating {}", target.display()))?;
        let rewriter = Rewriter::new(&file, sink, RewriteOptions::default())
            .with_context(|| format!("copying {} into {}", file.display(), target.display()))?;
        // suffix minimum: the first message of any k-th state from here on
        for i in (0..kth.len().saturating_sub(1)).rev() {
            kth[i].1 = kth[i].1.min(kth[i + 1].1);
        }
        Ok(Current {
            contact_method,
            index,
            file,
            name,
            goal: meta.language_goal.clone().unwrap_or_default(),
            views,
            meta,
            rewriter,
            edits: HashMap::new(),
            pending: kth,
            records: Vec::new(),
            shown: Vec::new(),
            steps: 0,
        })
    }

    /// The joint edits and action edits of one arm of a replaced state (no action edits when the labels
    /// keep the recorded targets).
    fn arm_edits(
        &self,
        task: &Task,
        side: Side,
        step: &Step,
        p: &Perturbation,
    ) -> anyhow::Result<(Vec<JointEdit>, Vec<JointEdit>)> {
        let a = usize::from(side == Side::Right);
        let (state, arm_p) = match side {
            Side::Left => (&step.left, &p.left),
            Side::Right => (&step.right, &p.right),
        };
        let map = task.joints.arm(side);
        let arm = self.views.rig.arm(side);
        let q = task.joints.state_q(side, step)?;
        let action = task.joints.action_q(side, step)?;
        let retarget = map.arm_to_q.iter().any(|&i| arm_p.action[i] != action[i]);
        let v = task.joints.spread(side, &state.velocities);
        let e = task.joints.spread(side, &state.efforts);
        let mut data = RobotData::new(&arm.model);
        let (v_new, e_new) =
            transfer_rates(arm, &mut data, &q, &arm_p.q, v.as_deref(), e.as_deref())
                .with_context(|| format!("{} arm: carrying the rates over", side.name()))?;
        let names = &self.meta.arms[a].joints;
        let mut joints = Vec::with_capacity(names.len());
        let mut targets = Vec::with_capacity(names.len());
        for (k, (name, &qi)) in names.iter().zip(&map.arm_to_q).enumerate() {
            joints.push(JointEdit {
                name: name.clone(),
                index: k,
                position: Some(arm_p.q[qi]),
                velocity: v_new.as_ref().map(|v| v[qi]),
                effort: e_new.as_ref().map(|e| e[qi]),
            });
            if retarget {
                targets.push(JointEdit {
                    name: name.clone(),
                    index: k,
                    position: Some(arm_p.action[qi]),
                    velocity: None,
                    effort: None,
                });
            }
        }
        Ok((joints, targets))
    }

    fn add_edit(
        &mut self,
        m: &StepMessage,
        edit: Edit,
        fields: &str,
        rec: &mut StateRecord,
    ) -> anyhow::Result<()> {
        match self.edits.get_mut(&m.message) {
            Some(e) => e
                .merge(edit)
                .map_err(|why| anyhow::anyhow!("{} at {} ns: {why}", m.topic, m.log_time_ns))?,
            None => {
                self.edits.insert(m.message, edit);
                rec.messages.push(EditedMessage {
                    topic: m.topic.clone(),
                    log_time_ns: m.log_time_ns,
                    fields: fields.into(),
                });
            }
        }
        Ok(())
    }

    /// The edits of one replaced state: its joint states, actions, images and depth per camera.
    fn state_edits(
        &mut self,
        task: &Task,
        item: &mut Item,
        job: &Job,
        synth: Synthesised,
    ) -> anyhow::Result<()> {
        let Some((step, messages)) = item.replaced.take() else {
            anyhow::bail!("internal: a synthesis job for a kept state");
        };
        let rec = &mut item.record;
        let p = &job.perturbation;
        let mut per_arm = Vec::with_capacity(2);
        for side in Side::BOTH {
            per_arm.push(self.arm_edits(task, side, &step, p)?);
        }
        let (w, h) = self.views.size();
        let synthesised_depth = synth.depth.is_some();
        let model_depth = synth.depth.map(|d| {
            self.views
                .untile_depth(&d)
                .into_iter()
                .collect::<BTreeMap<usize, DepthImage>>()
        });
        let mut rgb: BTreeMap<usize, RgbImage> =
            self.views.untile(&synth.rgb)?.into_iter().collect();
        let mut dep: BTreeMap<usize, DepthImage> = match &job.scene {
            // composed by masks: the synthesis only where the composition left pixels
            Some(scene) => {
                let mut dep = BTreeMap::new();
                for (c, composed) in &scene.composed {
                    if let Some(img) = rgb.get_mut(c) {
                        *img = crate::scene::paste_rgb(composed, img.as_raw());
                    }
                    let model = model_depth
                        .as_ref()
                        .and_then(|m| m.get(c))
                        .map(|d| d.metres.as_slice());
                    if let Some(d) = crate::scene::fill_depth(composed, model) {
                        dep.insert(*c, d);
                    }
                }
                rec.scene = scene.records.clone();
                dep
            }
            None => model_depth.unwrap_or_else(|| {
                let blank = vec![
                    DepthImage {
                        width: w,
                        height: h,
                        metres: vec![f32::NAN; w as usize * h as usize],
                    };
                    self.views.len()
                ];
                self.views.untile_depth(&blank).into_iter().collect()
            }),
        };
        if let Some(shown) = item.shown.take() {
            let (Some(s), Some(d)) = (rgb.get(&0), dep.get(&0)) else {
                anyhow::bail!("internal: no first camera in the synthesised views");
            };
            self.shown.push(ShownState {
                step: rec.step,
                shown,
                synthesised: s.clone(),
                depth: d.clone(),
            });
        }
        for m in &messages {
            let (edit, fields) = match m.role {
                StreamRole::Joints(a) => (
                    Edit::Joints(per_arm[a].0.clone()),
                    "position, velocity, effort",
                ),
                StreamRole::Action(a) if per_arm[a].1.is_empty() => continue,
                StreamRole::Action(a) => (Edit::Joints(per_arm[a].1.clone()), "position (targets)"),
                StreamRole::Rgb(c) => match rgb.remove(&c) {
                    Some(img) => (Edit::Rgb(img), "image"),
                    None => continue,
                },
                StreamRole::Depth(c) => match dep.remove(&c) {
                    Some(d) => (Edit::Depth(d), "depth"),
                    None => continue,
                },
            };
            self.add_edit(m, edit, fields, rec)?;
        }
        rec.depth = match (&job.scene, synthesised_depth) {
            (Some(_), _) => DepthOutcome::Geometry,
            (None, true) => DepthOutcome::Synthesised,
            (None, false) => DepthOutcome::Invalidated,
        };
        Ok(())
    }

    /// Turn the synthesised images and the new joint states of a batch into edits.
    pub fn assemble(
        &mut self,
        task: &Task,
        items: &mut [Item],
        jobs: Vec<Job>,
        synthesised: Vec<Synthesised>,
    ) -> anyhow::Result<()> {
        for (job, synth) in jobs.into_iter().zip(synthesised) {
            let item = items
                .get_mut(job.item)
                .ok_or_else(|| anyhow::anyhow!("internal: a job without its state"))?;
            self.state_edits(task, item, &job, synth)?;
        }
        Ok(())
    }

    /// Take a batch's records (and report images) and copy the input up to the next undecided state.
    pub fn write(
        &mut self,
        items: Vec<Item>,
        through: usize,
        summary: &mut Summary,
    ) -> anyhow::Result<()> {
        for item in items {
            summary.count(&item.record);
            self.records.push(item.record);
        }
        self.steps = through;
        self.pending.retain(|(t, _)| *t >= through);
        let stop = self.pending.first().map(|p| p.1).unwrap_or(MessageRef::END);
        self.rewriter
            .copy_until(stop, &mut self.edits)
            .with_context(|| format!("writing the augmented copy of {}", self.file.display()))
    }

    /// Finish the copy and write the episode's other outputs and manifest entry.
    pub fn finish(
        mut self,
        task: &Task,
        out: &Path,
        trajectory: [Vec<Vec<f64>>; 2],
        manifest: &mut Manifest,
        summary: &mut Summary,
    ) -> anyhow::Result<()> {
        self.write_report_images(out)?;
        let mut record = provenance(task, &self.file);
        record.insert("states".into(), serde_json::to_string(&self.records)?);
        let method: BTreeMap<String, String> = ["left", "right"]
            .iter()
            .zip(&self.contact_method)
            .map(|(s, m)| (s.to_string(), m.clone()))
            .collect();
        record.insert("contact_method".into(), serde_json::to_string(&method)?);
        self.rewriter.add_metadata(AUGMENT_RECORD, record)?;
        let (file, _) = self
            .rewriter
            .finish(std::mem::take(&mut self.edits))
            .with_context(|| format!("writing the augmented copy of {}", self.file.display()))?;
        file.commit()?;
        let stem = Path::new(&self.name)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let original = out.join("original").join(&self.name);
        atomic::copy(&self.file, &original)?;
        let truth = self.file.with_extension("truth.json");
        if truth.is_file() {
            atomic::copy(&truth, &original.with_extension("truth.json"))?;
        }
        let replaced = self.records.iter().filter(|r| r.replaced()).count();
        let kept = self.records.len() - replaced;
        let prov = EpisodeProvenance {
            format_version: AUGMENT_FORMAT_VERSION,
            source: self.file.clone(),
            views: self.views.view_names(),
            steps: self.steps,
            states: self.records,
            trajectory,
            contact_method: method,
        };
        let prov_path = out.join("provenance").join(format!("{stem}.json"));
        atomic::write(
            &prov_path,
            format!("{}\n", serde_json::to_string_pretty(&prov)?).as_bytes(),
        )?;
        let entry = ManifestEpisode {
            index: self.index,
            source: self.file.clone(),
            source_sha256: super::output::sha256_file(&original)?.1,
            original: relative(out, &original),
            augmented: relative(out, &out.join("augmented").join(&self.name)),
            provenance: relative(out, &prov_path),
            steps: self.steps,
            replaced,
            kept,
        };
        manifest.add_episode(out, entry)?;
        summary.episodes_done += 1;
        summary.steps += self.steps;
        manifest.save(out)
    }

    fn write_report_images(&self, out: &Path) -> anyhow::Result<()> {
        let dir = report::episode_dir(out, &self.file);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        for s in &self.shown {
            let depth = report::depth_colormap(&s.depth);
            let mut images = vec![
                ("original", &s.shown.original),
                ("skeleton", &s.shown.overlay),
                ("synthesised", &s.synthesised),
                ("depth", &depth),
            ];
            if let Some(t) = &s.shown.truth {
                images.push(("true", t));
            }
            report::write_state_images(&dir, s.step, &images)?;
        }
        Ok(())
    }
}

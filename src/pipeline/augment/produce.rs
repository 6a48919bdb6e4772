//! The CPU stages of `ropa augment`, on their own thread, one episode after the other:
//! contact (one joints-only read) → plate (one pass over the sampled frames: the robot-free plate of
//! each fixed camera, [`super::geometry`]) → read (the one full pass over the episode) → perturb
//! (+ IK) for every k-th state → render (target skeletons per view, the robot's meshes at the
//! recorded and the new joints, the held object carried, the composed frame, report images) →
//! batches of k-th states sent to the synthesis thread. Only k-th states travel (the other steps are copied
//! from the input file by the writer); a batch closes after `synth_batch` replaced states or
//! `frames_in_flight / 2` steps, so at most `frames_in_flight` steps' images are held.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::SyncSender;
use std::time::Instant;

use anyhow::Context;
use nalgebra::Rotation3;

use super::geometry::{build_plates, compose_state, GeometryCache, StateScene};
use super::records::{DepthOutcome, StateOutcome, StateRecord};
use crate::episode::rewrite::MessageRef;
use crate::episode::{DepthImage, EpisodeMeta, EpisodeReader, RgbImage, Step, StepMessage};
use crate::perturb::{
    perturb_state, ArmState as PState, Outcome, PerturbFrame, PerturbScratch, Perturbation,
};
use crate::pipeline::contact::{self, ContactsReport};
use crate::pipeline::views::{skeleton_options, Views};
use crate::render::{ArmSkeleton, RenderContext, SkeletonOptions};
use crate::task::jobs::OnBadEpisode;
use crate::task::seed::{episode_key, state_rng, synthesis_seed};
use crate::task::{error_chain, Task, UsageError};

/// Seconds per stage.
pub(super) type Stages = BTreeMap<String, f64>;

fn add(stages: &mut Stages, name: &str, since: Instant) {
    *stages.entry(name.to_string()).or_default() += since.elapsed().as_secs_f64();
}

/// A replaced state on its way to synthesis.
pub(super) struct Job {
    /// Index of its step in the batch.
    pub item: usize,
    /// Synthesis seed of the first view.
    pub seed: u64,
    /// Source RGB per view.
    pub source: Vec<RgbImage>,
    /// Source depth per view.
    pub source_depth: Vec<DepthImage>,
    /// Target skeleton per view.
    pub skeleton: Vec<RgbImage>,
    /// The composed frame per camera (`[scene] composite = "masks"`; `None`: the whole frame is
    /// synthesised).
    pub scene: Option<StateScene>,
    /// The perturbation.
    pub perturbation: Perturbation,
}

/// The report's images of a shown state, made where the renderer is.
pub(super) struct Shown {
    /// The recorded RGB of the episode's first camera.
    pub original: RgbImage,
    /// The target skeleton over it.
    pub overlay: RgbImage,
    /// The true image at the new joints (`ropa demo-data` episodes).
    pub truth: Option<RgbImage>,
}

/// A k-th state on its way to the writer.
pub(super) struct Item {
    /// Its record.
    pub record: StateRecord,
    /// A replaced state's recorded step (its rates are carried over to the new joints) and the
    /// messages it was made of.
    pub replaced: Option<(Step, Vec<StepMessage>)>,
    /// Set for the states the report shows.
    pub shown: Option<Shown>,
}

/// What the producer sends.
pub(super) enum Msg {
    Start {
        index: usize,
        file: PathBuf,
        meta: Box<EpisodeMeta>,
        views: Box<Views>,
        steps: usize,
        /// Per k-th state (in step order): its step and the first of its messages in the file.
        kth: Vec<(usize, MessageRef)>,
        /// How each arm's contact was detected.
        contact_method: [String; 2],
    },
    Batch {
        items: Vec<Item>,
        jobs: Vec<Job>,
        /// Steps read so far.
        through: usize,
    },
    End {
        trajectory: [Vec<Vec<f64>>; 2],
        stages: Stages,
    },
    Failed {
        file: PathBuf,
        error: String,
    },
}

/// The producer: every episode of `files` through the CPU stages into `tx`. `report_states` is the
/// number of replaced states per episode the report shows.
pub(super) fn produce(
    task: &Task,
    files: &[(usize, PathBuf)],
    report_states: usize,
    tx: &SyncSender<Msg>,
) -> anyhow::Result<()> {
    let mut ctx: Option<RenderContext> = None;
    let mut geometry = GeometryCache::default();
    for (index, file) in files {
        let Err(err) = produce_episode(
            task,
            *index,
            file,
            report_states,
            &mut ctx,
            &mut geometry,
            tx,
        ) else {
            continue;
        };
        let failed = Msg::Failed {
            file: file.clone(),
            error: error_chain(&err),
        };
        if tx.send(failed).is_err() || task.file.augment.on_bad_episode == OnBadEpisode::Fail {
            return Ok(()); // the consumer stopped, or the run stops at the first bad episode
        }
    }
    Ok(())
}

/// The per-episode state of the CPU stages.
struct Episode<'a> {
    task: &'a Task,
    /// The episode's key ([`episode_key`]): what its random streams are seeded from.
    key: u64,
    views: Views,
    contacts: ContactsReport,
    frame_rotation: Rotation3<f64>,
    options: SkeletonOptions,
    scratch: PerturbScratch,
    /// The report's picks: per group (contact-free, in contact) the k-th steps still to show, in order.
    picks: [std::collections::VecDeque<usize>; 2],
    /// The scene of a `ropa demo-data` episode (the report shows the true image).
    demo: Option<crate::demo::Truth>,
    /// The rig's meshes (`[scene] composite = "masks"`).
    geometry: Option<&'a crate::pose::geometry::RigGeometry>,
    /// The robot-free plate of each camera (by camera index; `None` for a mounted camera).
    plates: Vec<Option<crate::scene::Plate>>,
    stages: Stages,
}

fn produce_episode(
    task: &Task,
    index: usize,
    file: &Path,
    report_states: usize,
    ctx: &mut Option<RenderContext>,
    geometry: &mut GeometryCache,
    tx: &SyncSender<Msg>,
) -> anyhow::Result<()> {
    let mut stages = Stages::new();
    let t0 = Instant::now();
    let contacts = contact::detect(task, file)?;
    add(&mut stages, "contact", t0);
    let t0 = Instant::now();
    let reader = EpisodeReader::open(file, &task.file.episode)
        .with_context(|| format!("reading {}", file.display()))?;
    let meta = reader.meta().clone();
    let views = Views::of(task, &meta, file)?;
    let steps = reader.report().steps;
    let kth: Vec<(usize, MessageRef)> = (0..steps)
        .filter(|&t| task.file.perturb.is_replaced(t))
        .filter_map(|t| {
            let first = reader.step_messages(t)?.iter().map(|m| m.message).min()?;
            Some((t, first))
        })
        .collect();
    add(&mut stages, "read", t0);
    let start = Msg::Start {
        index,
        file: file.to_path_buf(),
        meta: Box::new(meta.clone()),
        views: Box::new(views.clone()),
        steps,
        kth,
        contact_method: contacts.method.clone(),
    };
    if tx.send(start).is_err() {
        return Ok(());
    }
    if ctx.is_none() {
        *ctx = Some(RenderContext::new().context("starting the renderer")?);
    }
    let Some(ctx) = ctx.as_mut() else {
        anyhow::bail!("no renderer");
    };
    if task.file.perturb.frame == PerturbFrame::Camera && meta.cameras[0].mount.is_some() {
        return Err(UsageError(format!(
            "{}: perturb.frame = \"camera\" turns perturbations into the first camera's frame, and {:?} moves with the {} arm: put a fixed camera first in [[episode.cameras]]",
            file.display(),
            meta.cameras[0].name,
            meta.cameras[0].mount.as_ref().map_or("", |m| m.arm.as_str())
        ))
        .into());
    }
    let frame_rotation = match task.file.perturb.frame {
        PerturbFrame::World => Rotation3::identity(),
        PerturbFrame::Camera => meta.cameras[0]
            .world_from_camera
            .rotation
            .to_rotation_matrix(),
    };
    let scratch = PerturbScratch::new(&views.rig);
    let (geometry, plates) = if task.file.scene.composite == crate::scene::Composite::Masks {
        let t0 = Instant::now();
        let g = geometry.get(ctx, &views.rig)?;
        add(&mut stages, "geometry", t0);
        let plates = build_plates(task, &reader, &views, ctx, g, file, &mut stages)?;
        (Some(g), plates)
    } else {
        (None, Vec::new())
    };
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let contacts_of_views = contacts.clone();
    let mut ep = Episode {
        task,
        key: episode_key(&name),
        scratch,
        views,
        contacts,
        frame_rotation,
        options: skeleton_options(task),
        picks: report_picks(task, steps, &contacts_of_views, report_states),
        demo: crate::demo::Truth::load(file).ok(),
        geometry,
        plates,
        stages,
    };
    let aug = &task.file.augment;
    let mut trajectory: [Vec<Vec<f64>>; 2] = [Vec::new(), Vec::new()];
    let (mut items, mut jobs) = (Vec::new(), Vec::new());
    let mut since = 0usize;
    let mut t_read = Instant::now();
    for (t, step) in reader.steps()?.enumerate() {
        let step = step.with_context(|| format!("reading step {t} of {}", file.display()))?;
        add(&mut ep.stages, "read", t_read);
        let q = task
            .joints
            .state_qs(&step)
            .with_context(|| format!("step {t}"))?;
        trajectory[0].push(q[0].clone());
        trajectory[1].push(q[1].clone());
        if task.file.perturb.is_replaced(t) {
            let messages = reader.step_messages(t).unwrap_or_default();
            let item = ep.state(ctx, t, step, messages, q, items.len(), &mut jobs)?;
            items.push(item);
        }
        since += 1;
        // a batch holds at most half the frames in flight: one is synthesised while the next is prepared
        if jobs.len() >= aug.synth_batch || since >= aug.frames_in_flight / 2 {
            let batch = Msg::Batch {
                items: std::mem::take(&mut items),
                jobs: std::mem::take(&mut jobs),
                through: t + 1,
            };
            since = 0;
            if tx.send(batch).is_err() {
                return Ok(());
            }
        }
        t_read = Instant::now();
    }
    if since > 0 || !items.is_empty() {
        let _ = tx.send(Msg::Batch {
            items,
            jobs,
            through: steps,
        });
    }
    let _ = tx.send(Msg::End {
        trajectory,
        stages: ep.stages,
    });
    Ok(())
}

impl Episode<'_> {
    /// A k-th state through the perturb and render stages: its item, and for a replaced state its
    /// synthesis job (pushed onto `jobs`, pointing at `item`). A state whose messages other steps share
    /// is kept (its messages cannot change without changing those steps).
    #[allow(clippy::too_many_arguments)]
    fn state(
        &mut self,
        ctx: &mut RenderContext,
        t: usize,
        step: Step,
        messages: Vec<StepMessage>,
        q: [Vec<f64>; 2],
        item: usize,
        jobs: &mut Vec<Job>,
    ) -> anyhow::Result<Item> {
        if let Some(m) = messages.iter().find(|m| m.shared) {
            let record = self.kept_shared(t, &step, q, m)?;
            return Ok(Item {
                record,
                replaced: None,
                shown: None,
            });
        }
        let (mut record, outcome) = self.perturb(t, &step, q)?;
        let Outcome::Replaced(p) = outcome else {
            return Ok(Item {
                record,
                replaced: None,
                shown: None,
            });
        };
        let t0 = Instant::now();
        let geometry_before = self.stages.get("geometry").copied().unwrap_or(0.0);
        let arms = self
            .views
            .arm_skeletons([&p.left.q, &p.right.q])
            .with_context(|| format!("step {t}: target skeleton"))?;
        let seed = synthesis_seed(self.task.file.synth.seed, self.key, t);
        record.synthesis_seeds = (0..self.views.len() as u64).map(|v| seed + v).collect();
        record.perturbation = Some((*p).clone());
        jobs.push(self.render(ctx, &step, &record, &arms, item, seed, *p)?);
        let mut shown = None;
        if self.pick(t, record.in_contact()) {
            shown = Some(self.report_images(ctx, &step, &arms, &record)?);
        }
        // the render stage without the scene geometry (timed on its own)
        let geometry_s = self.stages.get("geometry").copied().unwrap_or(0.0) - geometry_before;
        *self.stages.entry("render".into()).or_default() += t0.elapsed().as_secs_f64() - geometry_s;
        // the writer needs the recorded joints only: the images (copied into the job) are dropped
        // here, not held again for every state in flight
        let step = Step {
            cameras: Vec::new(),
            ..step
        };
        Ok(Item {
            record,
            replaced: Some((step, messages)),
            shown,
        })
    }

    /// Is the replaced state at `t` (in contact or not) one of the report's? A pick whose state was
    /// kept passes to the next replaced state of its group.
    fn pick(&mut self, t: usize, contact: bool) -> bool {
        let queue = &mut self.picks[usize::from(contact)];
        if queue.front().is_some_and(|&p| p <= t) {
            while queue.front().is_some_and(|&p| p <= t) {
                queue.pop_front();
            }
            return true;
        }
        false
    }

    /// The record of a k-th state kept because message `m` also belongs to other steps.
    fn kept_shared(
        &self,
        t: usize,
        step: &Step,
        q: [Vec<f64>; 2],
        m: &StepMessage,
    ) -> anyhow::Result<StateRecord> {
        Ok(StateRecord {
            step: t,
            time_ns: step.time_ns,
            contact: self.contacts.at(t),
            outcome: StateOutcome::Kept,
            reason: Some(crate::perturb::KeepReason::SharedMessages),
            detail: format!(
                "{} message at {} ns also belongs to another step (the stream is slower than the reference topic)",
                m.topic, m.log_time_ns
            ),
            perturbation: None,
            original_q: q,
            original_action: self
                .task
                .joints
                .action_qs(step)
                .with_context(|| format!("step {t}"))?,
            synthesis_seeds: Vec::new(),
            depth: DepthOutcome::None,
            scene: Vec::new(),
            messages: Vec::new(),
            ik_failed: false,
        })
    }

    /// The perturb stage of a k-th state: its record and the perturbation outcome.
    fn perturb(
        &mut self,
        t: usize,
        step: &Step,
        q: [Vec<f64>; 2],
    ) -> anyhow::Result<(StateRecord, Outcome)> {
        let t0 = Instant::now();
        let task = self.task;
        let contact = self.contacts.at(t);
        let actions = task
            .joints
            .action_qs(step)
            .with_context(|| format!("step {t}"))?;
        let arm = |i: usize| PState {
            q: q[i].clone(),
            action: actions[i].clone(),
        };
        let pcfg = &task.file.perturb;
        let mut rng = state_rng(pcfg.seed, self.key, t as u64);
        let outcome = perturb_state(
            &self.views.rig,
            &mut self.scratch,
            pcfg,
            &arm(0),
            &arm(1),
            contact[0] || contact[1],
            &self.frame_rotation,
            &mut rng,
        )
        .with_context(|| format!("perturbing step {t}"))?;
        add(&mut self.stages, "perturb", t0);
        let mut record = StateRecord {
            step: t,
            time_ns: step.time_ns,
            contact,
            outcome: StateOutcome::Kept,
            reason: None,
            detail: String::new(),
            perturbation: None,
            original_q: q,
            original_action: actions,
            synthesis_seeds: Vec::new(),
            depth: DepthOutcome::None,
            scene: Vec::new(),
            messages: Vec::new(),
            ik_failed: false,
        };
        match &outcome {
            Outcome::Replaced(p) => {
                record.outcome = StateOutcome::Replaced;
                record.detail = format!("{:?}", p.method).to_lowercase();
            }
            Outcome::Kept {
                reason,
                detail,
                ik_failed,
                ..
            } => {
                record.reason = Some(*reason);
                record.detail = detail.clone();
                record.ik_failed = *ik_failed;
            }
        }
        Ok((record, outcome))
    }

    /// The render stage of a replaced state: target skeletons per view, composite masks, sources.
    #[allow(clippy::too_many_arguments)]
    fn render(
        &mut self,
        ctx: &mut RenderContext,
        step: &Step,
        record: &StateRecord,
        arms: &[ArmSkeleton],
        item: usize,
        seed: u64,
        perturbation: Perturbation,
    ) -> anyhow::Result<Job> {
        let skeleton = self.views.skeletons(ctx, arms, &self.options)?;
        let scene = match self.geometry {
            Some(g) => {
                let t0 = Instant::now();
                let s = compose_state(
                    &self.task.file.scene,
                    ctx,
                    g,
                    &self.views,
                    &self.plates,
                    record.step,
                    step,
                    &record.original_q,
                    &perturbation,
                    record.contact,
                )
                .with_context(|| format!("step {}: scene geometry", record.step))?;
                add(&mut self.stages, "geometry", t0);
                Some(s)
            }
            None => None,
        };
        Ok(Job {
            item,
            seed,
            source: self.views.rgb(step)?,
            source_depth: self.views.depth(step),
            skeleton,
            scene,
            perturbation,
        })
    }

    /// The report's images of a shown state (the episode's first camera).
    fn report_images(
        &self,
        ctx: &mut RenderContext,
        step: &Step,
        arms: &[ArmSkeleton],
        record: &StateRecord,
    ) -> anyhow::Result<Shown> {
        let original = step.cameras[0].rgb.clone();
        let overlay = ctx.render_skeleton_overlay(
            &self.views.render[0],
            arms,
            &self.options,
            &original,
            self.task.file.skeleton.overlay_alpha,
        )?;
        let truth = match (&self.demo, &record.perturbation) {
            (Some(scene), Some(p)) => {
                let frames = scene.render(ctx, record.step, &p.left.q, &p.right.q, true)?;
                frames.into_iter().next().map(|f| f.rgb)
            }
            _ => None,
        };
        Ok(Shown {
            original,
            overlay,
            truth,
        })
    }
}

/// The k-th steps the report shows: `n` spread evenly over the episode, a third of them (at least one)
/// in contact when the episode has contact states, so the report shows the states that matter most
/// (contact comes late in typical episodes). Returned per group: [contact-free, in contact].
fn report_picks(
    task: &Task,
    steps: usize,
    contacts: &ContactsReport,
    n: usize,
) -> [std::collections::VecDeque<usize>; 2] {
    let kth: Vec<usize> = (0..steps)
        .filter(|&t| task.file.perturb.is_replaced(t))
        .collect();
    let (contact, free): (Vec<usize>, Vec<usize>) =
        kth.iter().partition(|&&t| contacts.at(t).contains(&true));
    let in_contact = if contact.is_empty() || n == 0 {
        0
    } else {
        n.div_ceil(3).min(contact.len())
    };
    let spread = |from: &[usize], k: usize| -> std::collections::VecDeque<usize> {
        (0..k.min(from.len()))
            .map(|i| from[i * from.len() / k.min(from.len())])
            .collect()
    };
    let rest = n - in_contact;
    [spread(&free, rest), spread(&contact, in_contact)]
}

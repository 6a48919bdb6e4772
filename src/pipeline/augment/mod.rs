//! `ropa augment`: the main job, a one-way chain of stages that each episode goes through once:
//!
//! 1. [`produce`] (its own thread): contact flags per arm from the torque residuals
//!    ([`crate::pipeline::contact::detect`], a joints-only read), then one pass over the episode:
//!    every k-th state (`[perturb] every_k`, never frame 0) perturbed and solved by IK
//!    ([`crate::perturb::perturb_state`]; a state with no feasible perturbation is kept as recorded),
//!    the skeleton images of the new joint state per view ([`crate::pipeline::views::Views`]: each
//!    camera, or four tiled 2×2), the scene geometry ([`geometry`]: the robot's meshes at the
//!    recorded and the new joints, each fixed camera's robot-free plate, the held object carried,
//!    the frame composed by masks — `[scene]`) and the report's images;
//! 2. [`synthesise`] (the thread holding the Python interpreter): RGB from the source image, the
//!    skeleton and the goal; depth from the source depth colormap, the new RGB and the skeleton (when
//!    `[synth] depth_model` is set, and for a composed frame only when geometry left depth pixels to
//!    fill; otherwise those pixels are written invalid, and the provenance says so); the write
//!    stage pastes the synthesis into the composed frame where the masks say (the target robot,
//!    scene pixels nothing else knows), so every other pixel is the source's or geometry's;
//! 3. [`write`]: the augmented copy of the episode — replaced states carry the synthesised images, the
//!    new joint state and the action labels (`[perturb] label_mode`), every other step is written as
//!    read — then its provenance, report images, the original's byte copy and its manifest entry.
//!
//! Output under `--out DIR`:
//!
//! ```text
//! DIR/original/<name>.mcap          the input episodes, copied byte for byte (+ <name>.truth.json if any)
//! DIR/augmented/<name>.mcap         the augmented copies (MCAP metadata: ropa.provenance, ropa.augment)
//! DIR/provenance/<name>.json        per k-th state: outcome, contact flags, perturbation, IK errors,
//!                                   optimiser status, synthesis seeds; the recorded joint trajectory
//! DIR/report/index.html             the report (see crate::pipeline::report); DIR/report/contact_sheet.png
//! DIR/manifest.json                 every output file with its size and SHA-256; finished episodes
//! DIR/timing.json                   time per stage of the last run (the only file that varies run to run)
//! ```
//!
//! An RLBench / PerAct2 dataset (`[dataset] format = "rlbench"`) is converted first and written back
//! in its own layout afterwards ([`rlbench`]: `DIR/converted/`, `DIR/rlbench/`).
//!
//! Concurrency: the producer runs ahead of synthesis and sends batches of `[augment] synth_batch`
//! replaced states over a bounded channel; at most `[augment] frames_in_flight` steps are held between
//! reading and writing, whatever the episode length. The time the synthesis stage waits for the CPU
//! stages is measured (`synth_wait_s`).
//!
//! Every output file is written atomically ([`crate::task::atomic`]); the manifest is rewritten after
//! each episode, so `--resume` after a crash or kill skips finished episodes and redoes the interrupted
//! one. The same config and seed give byte-identical outputs (everything but `timing.json`):
//! perturbations and synthesis noise are seeded per state ([`crate::task::seed`]).

pub mod aloha;
pub mod convert_out;
mod geometry;
pub mod lerobot;
pub mod output;
mod produce;
pub mod records;
pub mod rlbench;
mod synthesise;
mod write;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::time::Instant;

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::Serialize;

pub use crate::scene::dilate;
pub use geometry::{build_plates, from_run_lengths, run_lengths, ViewScene};
pub use output::{Manifest, ManifestEpisode, ManifestFile};
use produce::{Msg, Stages};
pub use records::{
    DepthOutcome, EpisodeProvenance, StateOutcome, StateRecord, AUGMENT_FORMAT_VERSION,
    AUGMENT_RECORD,
};
use synthesise::Models;
use write::Current;

use crate::task::jobs::OnBadEpisode;
use crate::task::{atomic, DatasetFormat, Task, UsageError};

/// Flags of `ropa augment`.
#[derive(Debug, Clone)]
pub struct AugmentOptions {
    /// Output directory.
    pub out: PathBuf,
    /// Continue an interrupted run in `out`.
    pub resume: bool,
    /// Draw progress bars (stderr).
    pub progress: bool,
    /// Augment only shard `index` of `count` (see [`output::Shard`]).
    pub shard: Option<output::Shard>,
}

/// Counts and stage times of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Summary {
    /// Episodes processed now / skipped as finished (resume) / failed.
    pub episodes_done: usize,
    /// See `episodes_done`.
    pub episodes_skipped: usize,
    /// See `episodes_done`.
    pub episodes_failed: usize,
    /// Steps written (augmented copies).
    pub steps: usize,
    /// k-th states replaced.
    pub replaced: usize,
    /// k-th states kept, by reason.
    pub kept: BTreeMap<String, usize>,
    /// Kept k-th states whose last failed attempt was an IK failure (state or action label).
    pub kept_ik_failed: usize,
    /// k-th states in contact (either arm).
    pub contact_states: usize,
    /// Synthesised frames (views × replaced states).
    pub frames_synthesised: usize,
    /// Seconds per stage.
    pub stages_s: BTreeMap<String, f64>,
    /// Seconds the synthesis stage waited for the CPU stages.
    pub synth_wait_s: f64,
    /// Wall time, s.
    pub wall_s: f64,
    /// Peak resident memory of the process (Linux `VmHWM`), MB.
    pub peak_rss_mb: Option<f64>,
    /// CPU threads torch used.
    pub torch_threads: Option<usize>,
}

/// Peak resident set size of this process in MB (Linux; `None` elsewhere).
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

impl Summary {
    /// Count one written k-th state.
    fn count(&mut self, rec: &StateRecord) {
        if rec.in_contact() {
            self.contact_states += 1;
        }
        match (rec.outcome, rec.reason) {
            (StateOutcome::Replaced, _) => self.replaced += 1,
            (StateOutcome::Kept, reason) => {
                let reason = reason.map(|r| r.name()).unwrap_or_default();
                *self.kept.entry(reason.to_string()).or_default() += 1;
                self.kept_ik_failed += usize::from(rec.ik_failed);
            }
        }
    }

    fn add_stages(&mut self, stages: &Stages) {
        for (k, v) in stages {
            *self.stages_s.entry(k.clone()).or_default() += v;
        }
    }
}

fn bar_style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar())
}

/// The progress bars of a run (hidden with `--no-progress`).
struct Bars {
    episodes: ProgressBar,
    steps: ProgressBar,
}

impl Bars {
    fn new(show: bool, episodes: usize, done: usize) -> Bars {
        let multi = MultiProgress::new();
        if !show {
            multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        let ep = multi.add(ProgressBar::new(episodes as u64));
        ep.set_style(bar_style(
            "episodes {bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}] {msg}",
        ));
        ep.set_position(done as u64);
        let steps = multi.add(ProgressBar::new(0));
        steps.set_style(bar_style(
            "steps    {bar:30} {pos}/{len} [{elapsed_precise} < {eta_precise}] {per_sec}",
        ));
        Bars {
            episodes: ep,
            steps,
        }
    }
}

/// The input episode files, canonicalised; none may lie inside `out`.
fn input_files(task: &Task, out: &std::path::Path) -> anyhow::Result<Vec<PathBuf>> {
    let files: Vec<PathBuf> = task
        .episode_files()?
        .into_iter()
        .map(|f| f.canonicalize().unwrap_or(f))
        .collect();
    let out_canon = out.canonicalize().unwrap_or_else(|_| out.to_path_buf());
    if let Some(f) = files.iter().find(|f| f.starts_with(&out_canon)) {
        return Err(UsageError(format!(
            "input episode {} lies inside --out {}: refusing to overwrite inputs",
            f.display(),
            out.display()
        ))
        .into());
    }
    Ok(files)
}

/// A dataset in another format: its episodes, converted before the stages and written back after.
enum Foreign {
    Rlbench(Vec<rlbench::Source>),
    Aloha(Vec<aloha::Source>),
    Lerobot(Vec<lerobot::Source>),
}

impl Foreign {
    /// Each episode's input path, in order.
    fn paths(&self) -> Vec<PathBuf> {
        match self {
            Foreign::Rlbench(s) => s.iter().map(|s| s.dir.clone()).collect(),
            Foreign::Aloha(s) => s.iter().map(|s| s.file.clone()).collect(),
            Foreign::Lerobot(s) => s.iter().map(lerobot::Source::path).collect(),
        }
    }
}

/// Run the job. Returns the summary; bad episodes (skipped) are listed in the manifest and make
/// the caller exit with 1.
pub fn run(task: &Task, options: &AugmentOptions) -> anyhow::Result<(Summary, Manifest)> {
    let wall = Instant::now();
    let out = options.out.clone();
    // every check that can refuse comes before anything is written or removed
    let written_as = task.file.output.format.unwrap_or(task.format);
    let foreign = match task.format {
        DatasetFormat::Mcap => None,
        DatasetFormat::Rlbench | DatasetFormat::AlohaHdf5 | DatasetFormat::Lerobot => {
            if options.shard.is_some() {
                return Err(UsageError(format!(
                    "--shard / --devices: not yet for [dataset] format = \"{}\" (augment the dataset in one process, or split its episodes into several datasets)",
                    task.format.name()
                ))
                .into());
            }
            Some(match task.format {
                DatasetFormat::Rlbench => Foreign::Rlbench(rlbench::sources(task, &out)?),
                DatasetFormat::Lerobot => Foreign::Lerobot(lerobot::sources(task, &out)?),
                _ => Foreign::Aloha(aloha::sources(task, &out)?),
            })
        }
    };
    let mcap_files = match &foreign {
        None => input_files(task, &out)?,
        Some(_) => Vec::new(),
    };
    output::check_out(&out)?;
    let _lock = output::Lock::take(&out)?;
    // an episode that cannot be converted is a bad episode: reported, skipped, exit 1
    let mut unconverted: Vec<(PathBuf, String)> = Vec::new();
    let all_files = match &foreign {
        None => mcap_files,
        Some(f) => {
            let results = match f {
                Foreign::Rlbench(s) => rlbench::convert(task, &out, s)?,
                Foreign::Aloha(s) => {
                    aloha::convert_into(task, &out.join(rlbench::CONVERTED), s, false)?
                }
                Foreign::Lerobot(s) => {
                    lerobot::convert_into(task, &out.join(rlbench::CONVERTED), s, false)?
                }
            };
            let mut ok = Vec::with_capacity(results.len());
            for (source, result) in f.paths().into_iter().zip(results) {
                match result {
                    Ok(file) => ok.push(file),
                    Err(e) => unconverted.push((source, e)),
                }
            }
            ok
        }
    };
    let inputs: Vec<output::Input> = all_files
        .iter()
        .map(|p| output::Input {
            name: p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            path: p.clone(),
        })
        .collect();
    let (mut manifest, todo) = output::open(task, options, &inputs)?;
    let todo: Vec<(usize, PathBuf)> = match &options.shard {
        Some(s) => todo
            .into_iter()
            .filter(|(i, _)| s.owns(&inputs[*i].name))
            .collect(),
        None => todo,
    };
    // only now, in a directory that is empty or ropa's own and locked: ropa's stale temporaries
    for sub in output::SUBDIRS {
        let d = out.join(sub);
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        atomic::remove_stale_temporaries(&d);
        if sub == "report" {
            if let Ok(entries) = std::fs::read_dir(&d) {
                for e in entries.flatten().filter(|e| e.path().is_dir()) {
                    atomic::remove_stale_temporaries(&e.path());
                }
            }
        }
    }
    atomic::remove_stale_temporaries(&out);
    let mine = match &options.shard {
        Some(s) => inputs.iter().filter(|i| s.owns(&i.name)).count(),
        None => inputs.len(),
    };
    let mut summary = Summary {
        episodes_skipped: mine - todo.len(),
        ..Summary::default()
    };
    for (dir, error) in unconverted {
        eprintln!("error: episode {} skipped: {error}", dir.display());
        manifest.failed.push((dir, error));
        summary.episodes_failed += 1;
    }
    let models = if todo.is_empty() {
        None
    } else {
        let t0 = Instant::now();
        let m = synthesise::load_models(task)?;
        summary.torch_threads = Some(m.threads);
        summary
            .stages_s
            .insert("load_models".into(), t0.elapsed().as_secs_f64());
        Some(m)
    };
    let bars = Bars::new(options.progress, mine, summary.episodes_skipped);
    let aug = &task.file.augment;
    let (tx, rx): (SyncSender<Msg>, Receiver<Msg>) =
        sync_channel((aug.frames_in_flight / aug.synth_batch.max(1)).max(1));
    let report_states = aug.report_states;
    let result = std::thread::scope(|scope| -> anyhow::Result<()> {
        let todo = &todo;
        let producer = scope.spawn(move || {
            let tx = tx; // dropped when the producer ends, so the consumer sees the end
            produce::produce(task, todo, report_states, &tx)
        });
        let consumer = Consumer {
            task,
            out: &out,
            models: models.as_ref(),
            bars: &bars,
        };
        let consumed = consumer.run(&rx, &mut manifest, &mut summary);
        drop(rx);
        let produced = producer
            .join()
            .map_err(|_| anyhow::anyhow!("the reading/rendering thread panicked"))?;
        consumed?;
        produced
    });
    bars.episodes.finish_and_clear();
    bars.steps.finish_and_clear();
    result?;
    manifest.finalise();
    manifest.save(&out)?;
    if written_as != task.format && written_as != DatasetFormat::Mcap {
        // another format than the input's: the MCAP outputs converted
        let t0 = Instant::now();
        convert_out::export(task, &out, written_as, &manifest)?;
        summary.stages_s.insert(
            format!("write_{}", written_as.name().replace('-', "_")),
            t0.elapsed().as_secs_f64(),
        );
    } else if let Some(f) = foreign
        .as_ref()
        .filter(|_| written_as != DatasetFormat::Mcap)
    {
        let t0 = Instant::now();
        let (failed, stage) = match f {
            Foreign::Rlbench(s) => (rlbench::export(task, &out, s, &manifest)?, "write_rlbench"),
            Foreign::Aloha(s) => (aloha::export(task, &out, s, &manifest)?, "write_aloha"),
            Foreign::Lerobot(s) => (lerobot::export(task, &out, s, &manifest)?, "write_lerobot"),
        };
        for (dir, error) in failed {
            eprintln!("error: episode {} not written back: {error}", dir.display());
            manifest.failed.push((dir, error));
            summary.episodes_failed += 1;
        }
        manifest.save(&out)?;
        summary
            .stages_s
            .insert(stage.into(), t0.elapsed().as_secs_f64());
    }
    let t0 = Instant::now();
    crate::pipeline::report::write_report(&out, &manifest)?;
    summary
        .stages_s
        .insert("report".into(), t0.elapsed().as_secs_f64());
    summary.wall_s = wall.elapsed().as_secs_f64();
    summary.peak_rss_mb = peak_rss_mb();
    atomic::write(
        &out.join("timing.json"),
        format!("{}\n", serde_json::to_string_pretty(&summary)?).as_bytes(),
    )?;
    Ok((summary, manifest))
}

/// The synthesis and write stages, on the calling thread.
struct Consumer<'a> {
    task: &'a Task,
    out: &'a std::path::Path,
    models: Option<&'a Models>,
    bars: &'a Bars,
}

impl Consumer<'_> {
    /// Report a failed episode once (stderr, manifest) and count it; `Err` only when the manifest
    /// cannot be saved (the run cannot go on).
    fn fail(
        &self,
        file: PathBuf,
        error: String,
        manifest: &mut Manifest,
        summary: &mut Summary,
    ) -> anyhow::Result<()> {
        eprintln!("error: episode {} skipped: {error}", file.display());
        manifest.failed.push((file, error));
        summary.episodes_failed += 1;
        self.bars.episodes.inc(1);
        manifest.save(self.out)
    }

    fn run(
        &self,
        rx: &Receiver<Msg>,
        manifest: &mut Manifest,
        summary: &mut Summary,
    ) -> anyhow::Result<()> {
        let stop_on_bad = self.task.file.augment.on_bad_episode == OnBadEpisode::Fail;
        let mut cur: Option<Current> = None;
        let mut stages = Stages::new();
        // the episode this side already failed: the producer may still report it
        let mut given_up: Option<PathBuf> = None;
        loop {
            let t_wait = Instant::now();
            let Ok(msg) = rx.recv() else {
                break;
            };
            let waited = t_wait.elapsed().as_secs_f64();
            // a failure inside one episode (reading, synthesis, writing) skips that episode: its
            // half-written copy is dropped (the temporary file removed) and the run goes on
            let failed: Option<(PathBuf, String)> = match msg {
                Msg::Start {
                    index,
                    file,
                    meta,
                    views,
                    steps,
                    kth,
                    contact_method,
                } => {
                    stages.clear();
                    self.bars.steps.set_length(steps as u64);
                    self.bars.steps.set_position(0);
                    let name = file
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    self.bars.episodes.set_message(name);
                    match Current::start(
                        self.out,
                        index,
                        file.clone(),
                        *meta,
                        *views,
                        kth,
                        contact_method,
                    ) {
                        Ok(c) => {
                            cur = Some(c);
                            None
                        }
                        Err(e) => Some((file, crate::task::error_chain(&e))),
                    }
                }
                Msg::Batch {
                    mut items,
                    jobs,
                    through,
                } => {
                    let (Some(c), Some(models)) = (cur.as_mut(), self.models) else {
                        continue; // the episode failed: its remaining batches are dropped
                    };
                    let step = || -> anyhow::Result<()> {
                        if !jobs.is_empty() {
                            summary.synth_wait_s += waited;
                            let views = (c.views.len(), c.views.size());
                            let out = synthesise::synthesise(
                                self.task,
                                models,
                                &jobs,
                                views,
                                &c.goal,
                                &c.file,
                                &mut stages,
                            )?;
                            summary.frames_synthesised += jobs.len() * c.views.len();
                            c.assemble(self.task, &mut items, jobs, out)?;
                        }
                        let t0 = Instant::now();
                        c.write(items, through, summary)?;
                        *stages.entry("write".into()).or_default() += t0.elapsed().as_secs_f64();
                        self.bars.steps.set_position(through as u64);
                        Ok(())
                    };
                    step()
                        .err()
                        .map(|e| (c.file.clone(), crate::task::error_chain(&e)))
                }
                Msg::End {
                    trajectory,
                    stages: cpu,
                } => match cur.take() {
                    None => None,
                    Some(c) => {
                        summary.add_stages(&cpu);
                        summary.add_stages(&stages);
                        let file = c.file.clone();
                        match c.finish(self.task, self.out, trajectory, manifest, summary) {
                            Ok(()) => {
                                self.bars.episodes.inc(1);
                                None
                            }
                            Err(e) => Some((file, crate::task::error_chain(&e))),
                        }
                    }
                },
                Msg::Failed { file, .. } if given_up.as_ref() == Some(&file) => None,
                Msg::Failed { file, error, .. } => Some((file, error)),
            };
            if let Some((file, error)) = failed {
                cur = None;
                given_up = Some(file.clone());
                self.fail(file, error, manifest, summary)?;
                if stop_on_bad {
                    break;
                }
            }
        }
        Ok(())
    }
}

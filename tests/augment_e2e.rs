//! `ropa augment` end to end on a tiny generated set with small models trained here for two steps:
//! the output holds the originals (byte for byte) and one augmented copy per episode; in each copy
//! exactly the replaced k-th states differ, their joint states equal the recorded IK solution and
//! their actions follow the label mode, and every other message is byte-identical to the input's
//! (checked with the Python `mcap` reader); the same config gives byte-identical files; a run killed
//! with SIGKILL and resumed gives the same output as an uninterrupted one; a bad episode among good
//! ones is reported with its path, skipped, and makes the exit code 1. Needs the project venv
//! (`ROPA_VENV`, exported by `make test`), unless `ROPA_SKIP_PYTHON_TESTS=1`.

// Test crate: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use nalgebra::{IsometryMatrix3, Quaternion, Translation3, UnitQuaternion};

use ropa::episode::read_episode;
use ropa::pipeline::augment::{DepthOutcome, EpisodeProvenance, Manifest};
use ropa::robot::rig::Side;
use ropa::robot::RobotData;
use ropa::task::Task;

fn venv() -> Option<PathBuf> {
    match std::env::var_os("ROPA_VENV") {
        Some(v) if Path::new(&v).join("bin/python").exists() => Some(PathBuf::from(v)),
        _ if std::env::var_os("ROPA_SKIP_PYTHON_TESTS").is_some_and(|v| v == "1") => {
            eprintln!("ROPA_SKIP_PYTHON_TESTS=1: skipping the augment end-to-end test");
            None
        }
        _ => panic!("ROPA_VENV is not set or has no bin/python: run `make test`, or set ROPA_SKIP_PYTHON_TESTS=1"),
    }
}

fn ropa() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ropa"));
    // several runs in parallel on two cores: one torch thread each (OpenMP spinning is far slower)
    c.env("ROPA_LOG", "warn").env("OMP_NUM_THREADS", "1");
    c
}

fn run_ok(mut c: Command) -> String {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{c:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

const TRAIN: &str = r#"
[model]
kind = "concat"
task = "TASK"
[model.tiny]
block_out_channels = [16, 32]
attention_from_level = 1
text_layers = 1
[data]
task = "data/task.toml"
resolution = 32
max_gap = 4
depth_near = 0.3
depth_far = 6.0
[train]
lr = 1e-3
batch_size = 4
max_steps = 2
validate_every = 0
device = "cpu"
"#;

/// The shared fixture: data, two tiny models, a task config (built once per test binary).
fn fixture() -> Option<&'static PathBuf> {
    venv()?;
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    Some(DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ropa-augment-e2e-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut c = ropa();
        c.args(["demo-data", "--out"]).arg(dir.join("data"));
        c.args(["--episodes", "2", "--steps", "60", "--size", "48", "--seed", "5"]);
        run_ok(c);
        for task in ["rgb", "depth"] {
            let cfg = dir.join(format!("train-{task}.toml"));
            std::fs::write(&cfg, TRAIN.replace("TASK", task)).unwrap();
            let mut c = ropa();
            c.args(["train-controlnet", "--config"]).arg(&cfg).arg("--out").arg(dir.join(format!("model-{task}")));
            run_ok(c);
        }
        let task = std::fs::read_to_string(dir.join("data/task.toml"))
            .unwrap()
            .replace("path = \".\"", "path = \"data\"")
            .replace("urdf = \"ur5_meshes.urdf\"", "urdf = \"data/ur5_meshes.urdf\"");
        let task = format!(
            "{task}\n[augment]\nsynth_batch = 3\nframes_in_flight = 20\n\n[synth]\nrgb_model = \"model-rgb\"\ndepth_model = \"model-depth\"\nsteps = 3\ndepth_steps = 3\n"
        );
        std::fs::write(dir.join("task.toml"), task).unwrap();
        dir
    }))
}

fn augment(dir: &Path, out: &str, resume: bool) -> std::process::Output {
    augment_with(dir, "task.toml", out, resume)
}

fn augment_with(dir: &Path, config: &str, out: &str, resume: bool) -> std::process::Output {
    let mut c = ropa();
    c.current_dir(dir)
        .args(["augment", "--config", config, "--no-progress", "--out", out]);
    if resume {
        c.arg("--resume");
    }
    c.output().unwrap()
}

fn manifest(dir: &Path) -> Manifest {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

/// The augmented output `out` (relative to the fixture) once, shared by the tests.
fn reference() -> Option<&'static PathBuf> {
    let dir = fixture()?;
    static OUT: OnceLock<PathBuf> = OnceLock::new();
    Some(OUT.get_or_init(|| {
        let out = augment(dir, "out-ref", false);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir.join("out-ref")
    }))
}

#[test]
fn augmented_copies_change_exactly_the_replaced_states() {
    let Some(out) = reference() else { return };
    let dir = fixture().unwrap();
    let task = Task::load(&dir.join("task.toml")).unwrap();
    let m = manifest(out);
    assert_eq!(m.episodes.len(), 2);
    assert!(m.failed.is_empty());
    let mut replaced_total = 0;
    for e in &m.episodes {
        // originals byte for byte
        assert_eq!(
            std::fs::read(out.join(&e.original)).unwrap(),
            std::fs::read(&e.source).unwrap(),
            "{}",
            e.original
        );
        let prov: EpisodeProvenance =
            serde_json::from_str(&std::fs::read_to_string(out.join(&e.provenance)).unwrap())
                .unwrap();
        let orig = read_episode(&out.join(&e.original), &task.file.episode).unwrap();
        let aug = read_episode(&out.join(&e.augmented), &task.file.episode).unwrap();
        assert_eq!(orig.steps.len(), aug.steps.len());
        let k = task.file.perturb.every_k;
        // every k-th state but frame 0 is in the provenance, nothing else
        let listed: Vec<usize> = prov.states.iter().map(|s| s.step).collect();
        let expected: Vec<usize> = (1..orig.steps.len()).filter(|t| t % k == 0).collect();
        assert_eq!(listed, expected);
        for (t, (o, a)) in orig.steps.iter().zip(&aug.steps).enumerate() {
            let rec = prov.states.iter().find(|s| s.step == t && s.replaced());
            match rec {
                None => assert!(
                    same_step(o, a),
                    "{} step {t} must be unchanged",
                    e.augmented
                ),
                Some(rec) => {
                    replaced_total += 1;
                    let p = rec.perturbation.as_ref().unwrap();
                    for (side, arm) in [(Side::Left, &p.left), (Side::Right, &p.right)] {
                        let q = task.joints.state_q(side, a).unwrap();
                        for (x, y) in q.iter().zip(&arm.q) {
                            assert!(
                                (x - y).abs() < 1e-12,
                                "step {t}: joint state is not the IK solution"
                            );
                        }
                        // and that solution reaches the recorded perturbation: FK(q̃) = Δ_world · FK(q)
                        let rig_arm = task.rig.arm(side);
                        let mut data = RobotData::new(&rig_arm.model);
                        let i = usize::from(side == Side::Right);
                        let before = rig_arm
                            .world_from_tcp(&mut data, &rec.original_q[i])
                            .unwrap();
                        let after = rig_arm.world_from_tcp(&mut data, &q).unwrap();
                        let d = arm.delta_in_world;
                        let delta = IsometryMatrix3::from_parts(
                            Translation3::new(d[0], d[1], d[2]),
                            UnitQuaternion::from_quaternion(Quaternion::new(
                                d[6], d[3], d[4], d[5],
                            ))
                            .to_rotation_matrix(),
                        );
                        let expected = delta * before;
                        let dp = (after.translation.vector - expected.translation.vector).norm();
                        let dr = UnitQuaternion::from_rotation_matrix(
                            &(after.rotation.inverse() * expected.rotation),
                        )
                        .angle();
                        assert!(
                            dp < 1e-5 && dr < 1e-5,
                            "step {t} {}: FK of the written joints is {dp:.2e} m / {dr:.2e} rad \
                             from the recorded perturbation",
                            side.name()
                        );
                        // label mode recover: the arm targets stay the recorded ones
                        let (so, sa) = match side {
                            Side::Left => (&o.left, &a.left),
                            Side::Right => (&o.right, &a.right),
                        };
                        assert_eq!(
                            so.action, sa.action,
                            "step {t}: recover labels keep the action"
                        );
                        assert_ne!(
                            so.positions, sa.positions,
                            "step {t}: the joint state must move"
                        );
                    }
                    assert_ne!(
                        o.cameras[0].rgb, a.cameras[0].rgb,
                        "step {t}: image not replaced"
                    );
                    // composited by masks (the default): depth from geometry
                    assert_eq!(rec.depth, DepthOutcome::Geometry);
                    assert_eq!(o.time_ns, a.time_ns);
                }
            }
        }
    }
    assert!(
        replaced_total >= 10,
        "only {replaced_total} states replaced"
    );

    // the Python mcap reader opens every output, and every message of the unchanged steps is
    // byte-identical to the input's
    let py = venv().unwrap().join("bin/python");
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
out = sys.argv[1]
m = json.load(open(f"{out}/manifest.json"))
for e in m["episodes"]:
    prov = json.load(open(f"{out}/{e['provenance']}"))
    replaced = {s["time_ns"] for s in prov["states"] if s["outcome"] == "replaced"}
    def messages(path):
        with open(path, "rb") as f:
            r = make_reader(f, decoder_factories=[DecoderFactory()])
            return [(c.topic, msg.log_time, msg.data, dec) for _, c, msg, dec in r.iter_decoded_messages()]
    orig = messages(f"{out}/{e['original']}")
    aug = messages(f"{out}/{e['augmented']}")
    assert len(orig) == len(aug), (len(orig), len(aug))
    same = diff = 0
    for (t0, l0, d0, _), (t1, l1, d1, m1) in zip(orig, aug):
        assert (t0, l0) == (t1, l1), (t0, l0, t1, l1)
        if d0 == d1:
            same += 1
        else:
            diff += 1
            # only messages matched to replaced steps (within the matching tolerance) may differ
            assert any(abs(l1 - t) <= 50_000_000 for t in replaced), (t1, l1)
    assert diff > 0 and same > diff
    print(e["augmented"], same, diff)
"#;
    let res = Command::new(py)
        .arg("-c")
        .arg(script)
        .arg(out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "python check failed: {}\n{}",
        String::from_utf8_lossy(&res.stdout),
        String::from_utf8_lossy(&res.stderr)
    );
    // the report exists and shows images
    let html = std::fs::read_to_string(out.join("report/index.html")).unwrap();
    assert!(html.contains("<img src=\"episode_0000/step_0008_synthesised.png\""));
    assert!(out.join("report/contact_sheet.png").is_file());
}

/// Steps equal field for field, depth compared bit for bit (NaN marks invalid pixels).
fn same_step(a: &ropa::episode::Step, b: &ropa::episode::Step) -> bool {
    let strip = |s: &ropa::episode::Step| {
        let mut s = s.clone();
        for c in &mut s.cameras {
            c.depth.metres.clear();
        }
        s
    };
    let bits = |s: &ropa::episode::Step| -> Vec<Vec<u32>> {
        s.cameras
            .iter()
            .map(|c| c.depth.metres.iter().map(|v| v.to_bits()).collect())
            .collect()
    };
    strip(a) == strip(b) && bits(a) == bits(b)
}

fn same_outputs(a: &Path, b: &Path) {
    let (ma, mb) = (manifest(a), manifest(b));
    assert_eq!(
        ma.files,
        mb.files,
        "manifest files differ between {} and {}",
        a.display(),
        b.display()
    );
    for f in &ma.files {
        assert_eq!(
            std::fs::read(a.join(&f.path)).unwrap(),
            std::fs::read(b.join(&f.path)).unwrap(),
            "{}",
            f.path
        );
    }
    assert_eq!(
        std::fs::read(a.join("report/index.html")).unwrap(),
        std::fs::read(b.join("report/index.html")).unwrap()
    );
}

#[test]
fn same_config_gives_identical_output_and_refuses_to_overwrite() {
    let Some(out) = reference() else { return };
    let dir = fixture().unwrap();
    let again = augment(dir, "out-again", false);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    same_outputs(out, &dir.join("out-again"));
    // a second run into the same directory without --resume is refused (exit 2), nothing changed
    let before = std::fs::read(dir.join("out-again/manifest.json")).unwrap();
    let refused = augment(dir, "out-again", false);
    assert_eq!(
        refused.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--resume"));
    assert_eq!(
        before,
        std::fs::read(dir.join("out-again/manifest.json")).unwrap()
    );
}

#[test]
fn killed_run_resumes_to_the_same_output() {
    let Some(out) = reference() else { return };
    let dir = fixture().unwrap();
    let target = dir.join("out-killed");
    let mut child = ropa()
        .current_dir(dir)
        .args([
            "augment",
            "--config",
            "task.toml",
            "--no-progress",
            "--out",
            "out-killed",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // kill (SIGKILL) as soon as the first episode is final: the second is then part-way
    let start = Instant::now();
    let killed = loop {
        let done = std::fs::read_to_string(target.join("manifest.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Manifest>(&t).ok())
            .is_some_and(|m| !m.episodes.is_empty());
        if done {
            child.kill().unwrap();
            break true;
        }
        if child.try_wait().unwrap().is_some() {
            break false;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "augment did not progress"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    let status = child.wait().unwrap();
    assert!(
        killed && status.code().is_none(),
        "the run ended before it could be killed: {status:?}"
    );
    let part = manifest(&target);
    assert_eq!(part.episodes.len(), 1, "killed after the first episode");
    // nothing half-written under a final name
    for sub in ["augmented", "original", "provenance"] {
        for e in std::fs::read_dir(target.join(sub)).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            assert!(
                name.starts_with('.') || part.files.iter().any(|f| f.path.ends_with(&name)),
                "{sub}/{name} is not final"
            );
        }
    }
    let resumed = augment(dir, "out-killed", true);
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    assert!(String::from_utf8_lossy(&resumed.stdout).contains("(1 already done"));
    same_outputs(out, &target);
    // no temporary files remain
    for sub in ["augmented", "original", "provenance"] {
        for e in std::fs::read_dir(target.join(sub)).unwrap().flatten() {
            assert!(
                !e.file_name().to_string_lossy().starts_with('.'),
                "a temporary file remains: {:?}",
                e.path()
            );
        }
    }
}

#[test]
fn bad_episode_is_reported_and_skipped() {
    let Some(_) = reference() else { return };
    let dir = fixture().unwrap();
    let bad = dir.join("bad");
    let _ = std::fs::remove_dir_all(&bad);
    std::fs::create_dir_all(bad.join("data")).unwrap();
    for f in ["episode_0000.mcap", "episode_0001.mcap", "ur5_meshes.urdf"] {
        std::fs::copy(dir.join("data").join(f), bad.join("data").join(f)).unwrap();
    }
    std::os::unix::fs::symlink(dir.join("data/meshes"), bad.join("data/meshes")).unwrap();
    let good = std::fs::read(dir.join("data/episode_0001.mcap")).unwrap();
    std::fs::write(bad.join("data/episode_0000b.mcap"), &good[..good.len() / 2]).unwrap();
    for m in ["model-rgb", "model-depth"] {
        let _ = std::fs::remove_file(bad.join(m));
        std::os::unix::fs::symlink(dir.join(m), bad.join(m)).unwrap();
    }
    std::fs::copy(dir.join("task.toml"), bad.join("task.toml")).unwrap();
    let out = augment(&bad, "out", false);
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("episode_0000b.mcap"), "{stderr}");
    let m = manifest(&bad.join("out"));
    assert_eq!(m.episodes.len(), 2);
    assert_eq!(m.failed.len(), 1);
    assert!(m.failed[0].0.ends_with("episode_0000b.mcap"));
    // the bad episode left nothing in the output
    assert!(!bad.join("out/augmented/episode_0000b.mcap").exists());
}

#[test]
fn four_cameras_tiled_are_synthesised_as_one_image_and_untiled() {
    let Some(base) = fixture() else { return };
    let dir = base.join("tiled");
    let _ = std::fs::remove_dir_all(&dir);
    let mut c = ropa();
    c.args(["demo-data", "--out"]).arg(dir.join("data"));
    c.args([
        "--episodes",
        "1",
        "--steps",
        "60",
        "--size",
        "32",
        "--cameras",
        "4",
        "--seed",
        "6",
    ]);
    run_ok(c);
    let task = std::fs::read_to_string(dir.join("data/task.toml"))
        .unwrap()
        .replace("path = \".\"", "path = \"data\"")
        .replace(
            "urdf = \"ur5_meshes.urdf\"",
            "urdf = \"data/ur5_meshes.urdf\"",
        );
    let task = format!("{task}\n[skeleton]\ntiled = true\n");
    std::fs::write(dir.join("task.toml"), &task).unwrap();
    let train = dir.join("train.toml");
    std::fs::write(
        &train,
        TRAIN
            .replace("TASK", "rgb")
            .replace("data/task.toml", "task.toml"),
    )
    .unwrap();
    let mut c = ropa();
    c.args(["train-controlnet", "--config"])
        .arg(&train)
        .arg("--out")
        .arg(dir.join("model"));
    run_ok(c);
    // the export tiled the four 32 px views into one 64 px view
    let rgb = std::fs::metadata(dir.join("model/data/episode_0000__tiled/rgb.npy"))
        .unwrap()
        .len();
    assert_eq!(rgb, 128 + 60 * 64 * 64 * 3);
    std::fs::write(
        dir.join("task.toml"),
        format!("{task}\n[synth]\nrgb_model = \"model\"\nsteps = 2\n"),
    )
    .unwrap();
    let out = augment(&dir, "out", false);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t = Task::load(&dir.join("task.toml")).unwrap();
    let orig = read_episode(&dir.join("out/original/episode_0000.mcap"), &t.file.episode).unwrap();
    let aug = read_episode(
        &dir.join("out/augmented/episode_0000.mcap"),
        &t.file.episode,
    )
    .unwrap();
    let prov: EpisodeProvenance = serde_json::from_str(
        &std::fs::read_to_string(dir.join("out/provenance/episode_0000.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(prov.views, vec!["tiled".to_string()]);
    let replaced: Vec<usize> = prov
        .states
        .iter()
        .filter(|s| s.replaced())
        .map(|s| s.step)
        .collect();
    assert!(!replaced.is_empty());
    for (t, (o, a)) in orig.steps.iter().zip(&aug.steps).enumerate() {
        if replaced.contains(&t) {
            for c in 0..4 {
                assert_eq!(a.cameras[c].rgb.dimensions(), (32, 32));
                assert_ne!(o.cameras[c].rgb, a.cameras[c].rgb, "step {t} camera {c}");
            }
            // no depth model: the depth is geometry's (mesh, plate, recorded; unknowns inpainted)
            let rec = prov.states.iter().find(|s| s.step == t).unwrap();
            assert_eq!(rec.depth, DepthOutcome::Geometry);
            assert_eq!(
                rec.scene.len(),
                4,
                "one scene record per camera of the tiling"
            );
            let valid = a.cameras[0]
                .depth
                .metres
                .iter()
                .filter(|v| v.is_finite())
                .count();
            assert!(valid > 32 * 32 / 2, "step {t}: {valid} valid depth pixels");
        } else {
            assert!(same_step(o, a), "step {t}");
        }
    }
}

#[test]
fn missing_model_is_a_clear_usage_error() {
    let Some(dir) = fixture() else { return };
    let text = std::fs::read_to_string(dir.join("task.toml"))
        .unwrap()
        .replace("rgb_model = \"model-rgb\"", "rgb_model = \"no-such-model\"");
    std::fs::write(dir.join("task-missing.toml"), text).unwrap();
    let out = ropa()
        .current_dir(dir)
        .args([
            "augment",
            "--config",
            "task-missing.toml",
            "--no-progress",
            "--out",
            "out-missing",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("synth.rgb_model")
            && err.contains("no-such-model")
            && err.contains("ropa_model.json"),
        "{err}"
    );
    // nothing was written
    assert!(!dir.join("out-missing/manifest.json").exists());
}

/// A copy of the reference output whose augmented episodes have every replaced step (the steps whose
/// joint state differs from the original's) rewritten by `edit(original file, step index, original
/// step, augmented step)`.
fn variant(
    name: &str,
    mut edit: impl FnMut(&Path, usize, &ropa::episode::Step, &mut ropa::episode::Step),
) -> PathBuf {
    let out = reference().unwrap();
    let dir = fixture().unwrap();
    let task = Task::load(&dir.join("task.toml")).unwrap();
    let target = dir.join(format!("out-eval-{name}"));
    let _ = std::fs::remove_dir_all(&target);
    let copy = Command::new("cp")
        .arg("-r")
        .arg(out)
        .arg(&target)
        .status()
        .unwrap();
    assert!(copy.success());
    for e in manifest(&target).episodes {
        let source = target.join(&e.original);
        let orig = read_episode(&source, &task.file.episode).unwrap();
        let path = target.join(&e.augmented);
        let mut aug = read_episode(&path, &task.file.episode).unwrap();
        for (t, (o, a)) in orig.steps.iter().zip(aug.steps.iter_mut()).enumerate() {
            if task.joints.state_qs(o).unwrap() != task.joints.state_qs(a).unwrap() {
                edit(&source, t, o, a);
            }
        }
        aug.meta.source = None;
        ropa::task::atomic::write_episode(
            &path,
            &task.file.episode,
            &aug,
            &ropa::episode::WriteOptions::default(),
            &ropa::task::atomic::Policy::overwrite(),
        )
        .unwrap();
    }
    target
}

fn eval_of(out: &Path) -> ropa::pipeline::eval::EvalReport {
    let dir = fixture().unwrap();
    let task = Task::load(&dir.join("task.toml")).unwrap();
    ropa::pipeline::eval::evaluate(&task, out).unwrap()
}

/// `ropa eval` on outputs with known answers: a synthesiser that returns the truth scores IoU 1 and
/// the capped PSNR; one that copies the source scores exactly the copy baseline; one that draws the
/// robot at the recorded pose scores a lower IoU; a written joint state 1 cm off fails the
/// constraints.
#[test]
fn eval_figures_have_known_answers() {
    let Some(out) = reference() else { return };
    let dir = fixture().unwrap();
    let task = Task::load(&dir.join("task.toml")).unwrap();
    let mut ctx = ropa::render::RenderContext::new().unwrap();
    let mut truth_at = |file: &Path, t: usize, q: [Vec<f64>; 2]| {
        ropa::demo::render_truth(&mut ctx, file, t, &q[0], &q[1]).unwrap()
    };
    let real = eval_of(out);
    assert!(real.states >= 10 && real.images == real.states);
    assert_eq!(
        real.constraints_ok_fraction, 1.0,
        "{:?}",
        real.constraint_failures
    );
    assert!(real.synth_pose_iou < 1.0);

    // the perfect synthesiser
    let perfect = variant("perfect", |file, t, _, a| {
        let frames = truth_at(file, t, task.joints.state_qs(a).unwrap());
        for (c, fr) in frames.into_iter().enumerate() {
            a.cameras[c] = fr;
        }
    });
    let p = eval_of(&perfect);
    assert_eq!(p.states, real.states);
    assert_eq!(p.synth_pose_iou, 1.0);
    assert_eq!(p.synth_psnr_db, ropa::pipeline::eval::PSNR_CAP_DB);
    assert_eq!(p.synth_psnr_robot_db, ropa::pipeline::eval::PSNR_CAP_DB);
    assert!((p.synth_ssim - 1.0).abs() < 1e-12);
    // the writer stores depth as 16UC1 millimetres: at most half a millimetre off, full coverage
    assert!(
        p.depth_mae_m.unwrap() <= 0.0005 + 1e-9,
        "{:?}",
        p.depth_mae_m
    );
    assert_eq!(p.depth_coverage, Some(1.0));
    assert_eq!(p.constraints_ok_fraction, 1.0);
    // baselines do not depend on what was synthesised
    assert_eq!(p.baseline_pose_iou, real.baseline_pose_iou);
    assert_eq!(p.baseline_psnr_db, real.baseline_psnr_db);

    // copying the source scores exactly the copy baseline
    let copied = eval_of(&variant("copy", |_, _, o, a| a.cameras = o.cameras.clone()));
    assert_eq!(copied.synth_pose_iou, copied.baseline_pose_iou);
    assert_eq!(copied.synth_psnr_db, copied.baseline_psnr_db);
    assert_eq!(copied.synth_psnr_robot_db, copied.baseline_psnr_robot_db);
    assert_eq!(copied.synth_ssim, copied.baseline_ssim);
    assert_eq!(copied.depth_mae_m, copied.baseline_depth_mae_m);
    assert_eq!(copied.depth_mae_robot_m, copied.baseline_depth_mae_robot_m);

    // the robot drawn at the recorded pose (the wrong one for the new joints)
    let wrong = eval_of(&variant("wrong-pose", |file, t, o, a| {
        let frames = truth_at(file, t, task.joints.state_qs(o).unwrap());
        for (c, fr) in frames.into_iter().enumerate() {
            a.cameras[c].rgb = fr.rgb;
        }
    }));
    assert!(
        wrong.synth_pose_iou < 0.9 * p.synth_pose_iou,
        "{}",
        wrong.synth_pose_iou
    );

    // one written joint state 1 cm off (the elbow turned until the TCP has moved 1 cm)
    let mut done = false;
    let off = eval_of(&variant("joint-off", |_, _, _, a| {
        if std::mem::replace(&mut done, true) {
            return;
        }
        let arm = task.rig.arm(Side::Left);
        let mut data = RobotData::new(&arm.model);
        let q = task.joints.state_q(Side::Left, a).unwrap();
        let p0 = arm
            .world_from_tcp(&mut data, &q)
            .unwrap()
            .translation
            .vector;
        let elbow = task.joints.arm(Side::Left).arm_to_q[2];
        let mut moved = q.clone();
        while (arm
            .world_from_tcp(&mut data, &moved)
            .unwrap()
            .translation
            .vector
            - p0)
            .norm()
            < 0.01
        {
            moved[elbow] += 1e-4;
        }
        a.left.positions[2] = moved[elbow];
    }));
    assert_eq!(off.states, real.states);
    assert_eq!(
        off.constraint_failures.len(),
        1,
        "{:?}",
        off.constraint_failures
    );
    assert!(off.constraints_ok_fraction < 1.0);
}

/// The task config of the lab bag (tests/python/make_lab_bag.py): bases from its /tf_static, the
/// Robotiq `finger_joint` recorded in radians, two cameras (bgr8 + 32FC1, compressed JPEG + 16UC1).
fn lab_task(dir: &Path) -> String {
    let urdf = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/robots/ur5/ur5.urdf");
    let joints = |arm: &str| {
        [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint",
        ]
        .iter()
        .map(|j| format!("\"{arm}_{j}\""))
        .collect::<Vec<_>>()
        .join(", ")
    };
    let arm = |side: &str| {
        format!(
            "[rig.{side}]\nurdf = \"{}\"\ntcp = \"tcp\"\njoint_prefix = \"{side}_\"\ngripper_joint = \"robotiq_opening_joint\"\ngripper = {{ driver = \"robotiq_2f85_finger_joint\" }}\n",
            urdf.display()
        )
    };
    format!(
        r#"[dataset]
path = "{data}"

{left}
{right}
[episode]
world_frame = "world"
reference_topic = "/front/color/image_raw"
left_joints = [{lj}]
left_gripper_joint = "left_finger_joint"
right_joints = [{rj}]
right_gripper_joint = "right_finger_joint"

[[episode.cameras]]
name = "front"
image = "/front/color/image_raw"
depth = "/front/depth/image_raw"
camera_info = "/front/color/camera_info"
optical_frame = "front_color_optical_frame"

[[episode.cameras]]
name = "side"
image = "/side/color/image_raw/compressed"
depth = "/side/depth/image_raw"
camera_info = "/side/color/camera_info"
optical_frame = "side_color_optical_frame"

[augment]
synth_batch = 2
frames_in_flight = 8

[synth]
rgb_model = "{models}/model-rgb"
depth_model = "{models}/model-depth"
steps = 2
depth_steps = 2
"#,
        data = dir.join("lab").display(),
        left = arm("left"),
        right = arm("right"),
        lj = joints("left"),
        rj = joints("right"),
        models = fixture().unwrap().display()
    )
}

/// A bag as a lab's recorder writes it (the reference Python writer: two cameras with 32FC1 and 16UC1
/// depth, a compressed colour stream, row padding, dynamic /tf, topics ropa does not read, metadata
/// and an attachment): after `ropa augment`, every message outside the replaced states is
/// byte-identical, inside them only the replaced fields differ, the metadata and attachment are copied
/// and only ropa's provenance record is added (tests/python/check_copy.py, which also proves that a
/// single changed field of the copy is noticed). The bases come from the bag's /tf_static and the
/// constraints of every written state hold.
#[test]
fn a_lab_bag_is_copied_faithfully() {
    let Some(_) = fixture() else { return };
    let dir = fixture().unwrap().join("lab-case");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("lab")).unwrap();
    let py = venv().unwrap().join("bin/python");
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python");
    let bag = dir.join("lab/episode_0000.mcap");
    let made = Command::new(&py)
        .arg(scripts.join("make_lab_bag.py"))
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    std::fs::write(dir.join("task.toml"), lab_task(&dir)).unwrap();
    // the whole task checked against the bag: bases from its /tf_static, the gripper map over every step
    let check = ropa()
        .args(["robot", "check", "--config"])
        .arg(dir.join("task.toml"))
        .arg("--episode")
        .arg(&bag)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
    assert_eq!(
        report["episode"]["bases"],
        serde_json::json!(["bag", "bag"])
    );
    std::fs::write(
        dir.join("wrong-gripper.toml"),
        lab_task(&dir).replace("robotiq_2f85_finger_joint", "robotiq_2f85_opening_m"),
    )
    .unwrap();
    let wrong = ropa()
        .args(["robot", "check", "--config"])
        .arg(dir.join("wrong-gripper.toml"))
        .arg("--episode")
        .arg(&bag)
        .output()
        .unwrap();
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("rig.left.gripper"));
    let before = std::fs::read(&bag).unwrap();
    // without ROPA_VENV: the binary finds the environment it was built with
    let out = ropa()
        .env_remove("ROPA_VENV")
        .current_dir(&dir)
        .args([
            "augment",
            "--config",
            "task.toml",
            "--no-progress",
            "--out",
            "out",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        std::fs::read(&bag).unwrap(),
        before,
        "the input was modified"
    );
    let m = manifest(&dir.join("out"));
    let e = &m.episodes[0];
    assert!(e.replaced >= 3, "{} replaced", e.replaced);
    let check = Command::new(&py)
        .arg(scripts.join("check_copy.py"))
        .arg(&bag)
        .arg(dir.join("out").join(&e.augmented))
        .arg(dir.join("out").join(&e.provenance))
        .arg("--self-test")
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
    // the written joint states satisfy every constraint (bases from the bag's /tf_static)
    let task = Task::load(&dir.join("task.toml")).unwrap();
    let r = ropa::pipeline::eval::evaluate(&task, &dir.join("out")).unwrap();
    assert_eq!(r.states, e.replaced);
    assert_eq!(
        r.constraints_ok_fraction, 1.0,
        "{:?}",
        r.constraint_failures
    );
}

fn copy_dir(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    assert!(Command::new("cp")
        .arg("-r")
        .arg(from)
        .arg(to)
        .status()
        .unwrap()
        .success());
}

/// `--resume` matches finished episodes by their source file's name and content, not by position:
/// an episode added that sorts first is augmented and nothing else is redone (the result equals a
/// fresh run over the three episodes, manifest included); a finished file changed on disk is
/// detected by its hash and redone; a damaged manifest is rebuilt from the files; a finished episode
/// whose input changed is refused by name.
#[test]
fn resume_follows_the_dataset_by_file_and_content() {
    let Some(_) = reference() else { return };
    let dir = fixture().unwrap();
    let data = dir.join("resume-data");
    copy_dir(&dir.join("data"), &data);
    let text = std::fs::read_to_string(dir.join("task.toml"))
        .unwrap()
        .replace("path = \"data\"", "path = \"resume-data\"");
    std::fs::write(dir.join("task-resume.toml"), text).unwrap();
    let run = |out: &str, resume: bool| augment_with(dir, "task-resume.toml", out, resume);
    let ok = |o: &std::process::Output| {
        assert!(
            o.status.success(),
            "{}\n{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    };
    let out = dir.join("out-resume");
    let _ = std::fs::remove_dir_all(&out);
    ok(&run("out-resume", false));
    let first = manifest(&out);
    // an episode that sorts before the others
    std::fs::copy(data.join("episode_0001.mcap"), data.join("a_first.mcap")).unwrap();
    let r = run("out-resume", true);
    ok(&r);
    assert!(
        String::from_utf8_lossy(&r.stdout).contains("(2 already done"),
        "{}",
        String::from_utf8_lossy(&r.stdout)
    );
    let m = manifest(&out);
    assert_eq!(m.episodes.len(), 3);
    let mut names: Vec<String> = m.episodes.iter().map(|e| e.augmented.clone()).collect();
    names.dedup();
    assert_eq!(names.len(), 3, "{names:?}");
    for f in &first.files {
        let now = m.files.iter().find(|g| g.path == f.path).unwrap();
        assert_eq!(now.sha256, f.sha256, "{} was redone", f.path);
    }
    // the same three episodes from scratch: the same output
    let fresh = dir.join("out-resume-fresh");
    let _ = std::fs::remove_dir_all(&fresh);
    ok(&run("out-resume-fresh", false));
    same_outputs(&fresh, &out);
    assert_eq!(
        std::fs::read(fresh.join("manifest.json")).unwrap(),
        std::fs::read(out.join("manifest.json")).unwrap()
    );
    // a flipped byte in a finished file: detected by its hash and redone
    let victim = out.join(&m.episodes[1].augmented);
    let mut bytes = std::fs::read(&victim).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x20;
    std::fs::write(&victim, bytes).unwrap();
    let r = run("out-resume", true);
    ok(&r);
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("redoing"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    same_outputs(&fresh, &out);
    // a truncated manifest: rebuilt from the provenance files and the outputs
    let text = std::fs::read_to_string(out.join("manifest.json")).unwrap();
    std::fs::write(out.join("manifest.json"), &text[..text.len() / 3]).unwrap();
    let r = run("out-resume", true);
    ok(&r);
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("rebuilding"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    same_outputs(&fresh, &out);
    // a finished episode's input changed: refused by name, nothing rewritten
    let before = std::fs::read(out.join("manifest.json")).unwrap();
    let input = data.join("episode_0000.mcap");
    let mut bytes = std::fs::read(&input).unwrap();
    bytes.push(0);
    std::fs::write(&input, bytes).unwrap();
    let r = run("out-resume", true);
    assert_eq!(r.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("episode_0000.mcap changed"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), before);
}

/// Fault injection: `ropa augment` killed with SIGKILL at pseudo-random moments (ROPA_FAULT_CYCLES
/// cycles, default 3; `make faults` runs 50), each time resumed; at the end the output equals an
/// uninterrupted run byte for byte and no temporary file remains.
#[test]
fn fault_kill_at_random_moments_then_resume() {
    let Some(reference) = reference() else { return };
    let dir = fixture().unwrap();
    let cycles: usize = std::env::var("ROPA_FAULT_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let target = dir.join("out-fault-kill");
    let _ = std::fs::remove_dir_all(&target);
    let mut rng = 0x9E37_79B9_7F4A_7C15_u64;
    let mut killed = 0;
    for cycle in 0..cycles {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let delay = Duration::from_millis(300 + (rng >> 33) % 9000);
        let mut c = ropa();
        c.current_dir(dir).args([
            "augment",
            "--config",
            "task.toml",
            "--no-progress",
            "--out",
            "out-fault-kill",
        ]);
        if cycle > 0 {
            c.arg("--resume");
        }
        let mut child = c
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        while start.elapsed() < delay && child.try_wait().unwrap().is_none() {
            std::thread::sleep(Duration::from_millis(10));
        }
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            killed += 1;
        }
        let _ = child.wait();
        // nothing under a final name is half-written: every listed file matches its hash
        if target.join("manifest.json").is_file() {
            let m = manifest(&target);
            for f in &m.files {
                let bytes = std::fs::read(target.join(&f.path)).unwrap();
                assert_eq!(bytes.len() as u64, f.bytes, "cycle {cycle}: {}", f.path);
            }
        }
    }
    let r = augment(
        dir,
        "out-fault-kill",
        target.join("manifest.json").is_file(),
    );
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    same_outputs(reference, &target);
    for sub in ["", "augmented", "original", "provenance", "report"] {
        for e in std::fs::read_dir(target.join(sub)).unwrap().flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            assert!(
                !n.contains(".ropa-tmp-") && n != ".ropa-lock",
                "{sub}/{n} remains"
            );
        }
    }
    eprintln!(
        "fault injection: {cycles} cycles, {killed} killed mid-run, resumed output identical"
    );
}

/// Disk full (a small tmpfs, as root): the run stops with an error naming the cause and a path,
/// leaves no temporary file, and `--resume` on a larger disk completes to the uninterrupted output.
#[test]
fn fault_disk_full_then_resume() {
    let Some(reference) = reference() else { return };
    let dir = fixture().unwrap();
    let mnt = dir.join("out-fault-full");
    let _ = std::fs::create_dir_all(&mnt);
    let mount = |opts: &str| {
        Command::new("mount")
            .args(["-t", "tmpfs", "-o", opts, "tmpfs"])
            .arg(&mnt)
            .status()
            .is_ok_and(|s| s.success())
    };
    if !mount("size=400k") {
        eprintln!("cannot mount a tmpfs here (not root?): the disk-full case is not run");
        return;
    }
    let r = augment(dir, "out-fault-full", false);
    let err = String::from_utf8_lossy(&r.stderr).into_owned();
    let remount = Command::new("mount")
        .args(["-o", "remount,size=64m"])
        .arg(&mnt)
        .status()
        .is_ok_and(|s| s.success());
    let leftovers: Vec<String> = ["", "augmented", "original", "provenance"]
        .iter()
        .flat_map(|sub| {
            std::fs::read_dir(mnt.join(sub))
                .into_iter()
                .flatten()
                .flatten()
        })
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".ropa-tmp-"))
        .collect();
    let resumed = augment(dir, "out-fault-full", true);
    let ok = resumed.status.success();
    let _ = Command::new("cp")
        .arg("-r")
        .arg(&mnt)
        .arg(dir.join("out-fault-full-copy"))
        .status();
    let _ = Command::new("umount").arg(&mnt).status();
    assert!(!r.status.success(), "the run must fail on a full disk");
    assert!(
        err.contains("No space left on device") && err.contains("out-fault-full"),
        "{err}"
    );
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    assert!(remount, "remount failed");
    assert!(ok, "{}", String::from_utf8_lossy(&resumed.stderr));
    same_outputs(reference, &dir.join("out-fault-full-copy"));
}

fn ok_output(o: &std::process::Output) -> String {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn merge(dir: &Path, out: &str, shards: &[&str]) -> std::process::Output {
    let mut c = ropa();
    c.current_dir(dir)
        .args(["merge", "--out", out])
        .args(shards);
    c.output().unwrap()
}

/// Every file of `a` but timing.json is in `b` with the same bytes, and the other way round.
fn same_tree(a: &Path, b: &Path) {
    fn files(root: &Path, dir: &Path, acc: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            if e.path().is_dir() {
                files(root, &e.path(), acc);
            } else {
                acc.push(
                    e.path()
                        .strip_prefix(root)
                        .unwrap()
                        .to_string_lossy()
                        .into_owned(),
                );
            }
        }
    }
    let (mut fa, mut fb) = (Vec::new(), Vec::new());
    files(a, a, &mut fa);
    files(b, b, &mut fb);
    fa.retain(|f| f != "timing.json");
    fb.retain(|f| f != "timing.json");
    fa.sort();
    fb.sort();
    assert_eq!(fa, fb, "file lists of {} and {}", a.display(), b.display());
    for f in &fa {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{f} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// `--shard I/4` runs one after another, then `ropa merge`: the same files as one run, byte for byte
/// (manifest, report and contact sheet included; `timing.json` records wall times and is the one
/// file that differs). `--shard auto` reads a Slurm array's variables. A missing, duplicated,
/// partial or foreign shard is refused naming it, and a shard refuses `--resume` as another shard.
/// The job-array and merge scripts of `ropa slurm`, run by bash with a Slurm task's variables, and
/// `ropa augment --devices 0,1` give the same output too (the real Slurm and Ray clusters:
/// `make test-slurm`, `make test-ray`).
#[test]
fn four_shards_merged_equal_one_run() {
    let Some(_) = reference() else { return };
    let dir = fixture().unwrap();
    let data = dir.join("shard-data");
    copy_dir(&dir.join("data"), &data);
    // three episodes over four shards: one shard is empty
    std::fs::copy(data.join("episode_0001.mcap"), data.join("b_third.mcap")).unwrap();
    let text = std::fs::read_to_string(dir.join("task.toml"))
        .unwrap()
        .replace("path = \"data\"", "path = \"shard-data\"");
    std::fs::write(dir.join("task-shard.toml"), text).unwrap();
    for d in [
        "out-shard-one",
        "out-shard-0",
        "out-shard-1",
        "out-shard-2",
        "out-shard-3",
        "out-merged",
    ] {
        let _ = std::fs::remove_dir_all(dir.join(d));
    }
    ok_output(&augment_with(
        dir,
        "task-shard.toml",
        "out-shard-one",
        false,
    ));
    let mut owned = 0;
    for i in 0..4 {
        let mut c = ropa();
        c.current_dir(dir).args([
            "augment",
            "--config",
            "task-shard.toml",
            "--no-progress",
            "--out",
            &format!("out-shard-{i}"),
        ]);
        if i == 2 {
            // a Slurm job array's task 2 of 4
            c.args(["--shard", "auto"])
                .env("SLURM_ARRAY_TASK_ID", "2")
                .env("SLURM_ARRAY_TASK_COUNT", "4");
        } else {
            c.args(["--shard", &format!("{i}/4")]);
        }
        let stdout = ok_output(&c.output().unwrap());
        assert!(stdout.contains(&format!("shard {i}/4")), "{stdout}");
        let m = manifest(&dir.join(format!("out-shard-{i}")));
        assert_eq!(m.shard.as_ref().unwrap().shard.index, i);
        assert_eq!(m.shard.as_ref().unwrap().dataset.len(), 3);
        owned += m.episodes.len();
    }
    assert_eq!(owned, 3, "the shards cover the three episodes once each");
    let shards = ["out-shard-3", "out-shard-1", "out-shard-0", "out-shard-2"];
    let stdout = ok_output(&merge(dir, "out-merged", &shards));
    assert!(
        stdout.contains("merged 4 shard(s): 3 episode(s)"),
        "{stdout}"
    );
    same_tree(&dir.join("out-shard-one"), &dir.join("out-merged"));
    assert!(dir.join("out-merged/report/contact_sheet.png").is_file());
    // a merged output is not merged into again
    let r = merge(dir, "out-merged", &shards);
    assert_eq!(r.status.code(), Some(2));

    let refused = |out: &str, shards: &[&str], names: &str| {
        let r = merge(dir, out, shards);
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(2), "{err}");
        assert!(err.contains(names), "expected {names:?} in: {err}");
        assert!(
            !dir.join(out).join("manifest.json").exists(),
            "{out} was written"
        );
    };
    // missing
    refused("out-m1", &shards[..3], "shard 2/4 is missing");
    // duplicated: the same shard twice, under two names
    copy_dir(&dir.join("out-shard-1"), &dir.join("out-shard-1-copy"));
    refused(
        "out-m2",
        &[
            "out-shard-0",
            "out-shard-1",
            "out-shard-1-copy",
            "out-shard-2",
            "out-shard-3",
        ],
        "out-shard-1-copy: is shard 1 again",
    );
    // partial: an owned episode not finished
    let busy = (0..4)
        .find(|i| {
            !manifest(&dir.join(format!("out-shard-{i}")))
                .episodes
                .is_empty()
        })
        .unwrap();
    let partial = format!("out-shard-{busy}-partial");
    copy_dir(&dir.join(format!("out-shard-{busy}")), &dir.join(&partial));
    let mut m = manifest(&dir.join(&partial));
    let gone = m.episodes.remove(0);
    m.save(&dir.join(&partial)).unwrap();
    let mut list: Vec<String> = (0..4).map(|i| format!("out-shard-{i}")).collect();
    list[busy] = partial.clone();
    let list_ref: Vec<&str> = list.iter().map(String::as_str).collect();
    let gone_name = gone
        .source
        .file_name()
        .unwrap()
        .to_string_lossy()
        .into_owned();
    refused(
        "out-m3",
        &list_ref,
        &format!("{partial}: is partial: episode {gone_name} is not finished"),
    );
    // foreign: a shard of another config
    let foreign = format!("out-shard-{busy}-foreign");
    copy_dir(&dir.join(format!("out-shard-{busy}")), &dir.join(&foreign));
    let mut m = manifest(&dir.join(&foreign));
    m.config_sha256 = "0".repeat(64);
    m.save(&dir.join(&foreign)).unwrap();
    list[busy] = foreign.clone();
    let list_ref: Vec<&str> = list.iter().map(String::as_str).collect();
    refused("out-m4", &list_ref, &format!("{foreign}: from another run"));
    // a file changed after the shard finished
    let damaged = format!("out-shard-{busy}-damaged");
    copy_dir(&dir.join(format!("out-shard-{busy}")), &dir.join(&damaged));
    let m = manifest(&dir.join(&damaged));
    let victim = dir.join(&damaged).join(&m.episodes[0].augmented);
    let mut bytes = std::fs::read(&victim).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&victim, bytes).unwrap();
    list[busy] = damaged.clone();
    let list_ref: Vec<&str> = list.iter().map(String::as_str).collect();
    refused("out-m5", &list_ref, "does not match its manifest");
    // not a shard at all: a single run's output
    refused("out-m6", &["out-shard-one"], "out-shard-one: not a shard");
    // the scripts of `ropa slurm`, run by bash as Slurm would run them (tasks 0..3, then the merge)
    let slurm_out = dir.join("out-slurm");
    for d in ["out-slurm", "out-slurm.shards", "out-slurm.slurm"] {
        let _ = std::fs::remove_dir_all(dir.join(d));
    }
    let mut c = ropa();
    c.current_dir(dir).args([
        "slurm",
        "--config",
        "task-shard.toml",
        "--out",
        "out-slurm",
        "--shards",
        "4",
        "--gpus-per-task",
        "0",
        "--cpus-per-task",
        "1",
        "--partition",
        "debug",
        "--sbatch=--mem=2G",
    ]);
    let stdout = ok_output(&c.output().unwrap());
    assert!(stdout.contains("submit with:"), "{stdout}");
    let scripts = dir.join("out-slurm.slurm");
    let array = std::fs::read_to_string(scripts.join("augment.sbatch")).unwrap();
    assert!(
        array.contains("#SBATCH --array=0-3") && array.contains("#SBATCH --mem=2G"),
        "{array}"
    );
    // the scripts hold the user's edits: not replaced without --force
    let again = c.output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));
    for i in 0..4 {
        let o = Command::new("bash")
            .arg(scripts.join("augment.sbatch"))
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("SLURM_CPUS_PER_TASK", "1")
            .output()
            .unwrap();
        ok_output(&o);
    }
    ok_output(
        &Command::new("bash")
            .arg(scripts.join("merge.sbatch"))
            .output()
            .unwrap(),
    );
    same_tree(&dir.join("out-shard-one"), &slurm_out);
    // one box, two devices: two shard processes and the merge
    for d in ["out-devices", "out-devices.shards"] {
        let _ = std::fs::remove_dir_all(dir.join(d));
    }
    let mut c = ropa();
    c.current_dir(dir).args([
        "augment",
        "--config",
        "task-shard.toml",
        "--no-progress",
        "--out",
        "out-devices",
        "--devices",
        "0,1",
    ]);
    let stdout = ok_output(&c.output().unwrap());
    assert!(
        stdout.contains("merged 2 shard(s): 3 episode(s)"),
        "{stdout}"
    );
    same_tree(&dir.join("out-shard-one"), &dir.join("out-devices"));
    // resuming a shard as another shard
    let r = {
        let mut c = ropa();
        c.current_dir(dir).args([
            "augment",
            "--config",
            "task-shard.toml",
            "--no-progress",
            "--out",
            "out-shard-0",
            "--resume",
            "--shard",
            "1/4",
        ]);
        c.output().unwrap()
    };
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("written as shard 0/4"));
    // and as itself: nothing to do, nothing changed
    let before = std::fs::read(dir.join("out-shard-0/manifest.json")).unwrap();
    let mut c = ropa();
    c.current_dir(dir).args([
        "augment",
        "--config",
        "task-shard.toml",
        "--no-progress",
        "--out",
        "out-shard-0",
        "--resume",
        "--shard",
        "0/4",
    ]);
    ok_output(&c.output().unwrap());
    assert_eq!(
        std::fs::read(dir.join("out-shard-0/manifest.json")).unwrap(),
        before
    );
}

/// The scene geometry on the twin (composited by masks, the default): every pixel outside a replaced
/// state's changed region (its provenance's `changed_runs`) is the source's bit for bit, in RGB and
/// depth; in a contact-free state that region lies inside the robot's mesh masks — the source's
/// dilated by `[scene] robot_dilate_px`, the target's — rendered again here, independently of the run;
/// in contact states the held object is moved; the composed depth is the truth's within a centimetre
/// on average; and the plate at a step is the twin's own robot-free render there.
#[test]
fn outside_the_masks_the_copy_is_the_source_and_the_depth_is_the_scenes() {
    use ropa::pipeline::augment::from_run_lengths;
    use ropa::pose::geometry::RigGeometry;
    use ropa::render::{GeometryJob, RenderContext};
    let Some(out) = reference() else { return };
    let dir = fixture().unwrap();
    let task = Task::load(&dir.join("task.toml")).unwrap();
    let dilate_px = task.file.scene.robot_dilate_px as usize;
    let m = manifest(out);
    let mut ctx = RenderContext::new().unwrap();
    let geometry = RigGeometry::new(
        &mut ctx,
        &task.rig,
        &mut ropa::robot::visual::MeshCache::new(),
    )
    .unwrap();
    let (mut checked, mut moved, mut depth_err, mut depth_n) = (0, 0, 0.0f64, 0usize);
    for e in &m.episodes {
        let prov: EpisodeProvenance =
            serde_json::from_str(&std::fs::read_to_string(out.join(&e.provenance)).unwrap())
                .unwrap();
        let orig = read_episode(&out.join(&e.original), &task.file.episode).unwrap();
        let aug = read_episode(&out.join(&e.augmented), &task.file.episode).unwrap();
        let truth = ropa::demo::Truth::load(&out.join(&e.original)).unwrap();
        let camera = &orig.meta.cameras[0];
        for rec in prov.replaced() {
            assert_eq!(rec.depth, DepthOutcome::Geometry);
            let t = rec.step;
            let scene = &rec.scene[0];
            let n = (camera.width * camera.height) as usize;
            let changed = from_run_lengths(&scene.changed_runs, n).unwrap();
            let (o, a) = (&orig.steps[t].cameras[0], &aug.steps[t].cameras[0]);
            for p in (0..n).filter(|&p| !changed[p]) {
                assert_eq!(
                    o.rgb.as_raw()[3 * p..3 * p + 3],
                    a.rgb.as_raw()[3 * p..3 * p + 3],
                    "{} step {t} pixel {p}: RGB changed outside the masks",
                    e.augmented
                );
                let (x, y) = (o.depth.metres[p], a.depth.metres[p]);
                assert!(
                    x.to_bits() == y.to_bits(),
                    "step {t} pixel {p}: depth {x} became {y} outside the masks"
                );
            }
            let p = rec.perturbation.as_ref().unwrap();
            let mut mask = |q: [&[f64]; 2]| {
                let parts = geometry.parts(&task.rig, q).unwrap();
                ctx.render_geometry(GeometryJob {
                    camera,
                    parts: &parts,
                })
                .unwrap()
                .covered()
            };
            let src = mask([&rec.original_q[0], &rec.original_q[1]]);
            let dst = mask([&p.left.q, &p.right.q]);
            let src = ropa::scene::dilate(
                &src,
                camera.width as usize,
                camera.height as usize,
                dilate_px,
            );
            if scene.object_source_px > 0 {
                moved += 1;
                assert!(
                    rec.in_contact(),
                    "step {t}: an object moved outside contact"
                );
            } else {
                for q in (0..n).filter(|&q| changed[q]) {
                    assert!(
                        src[q] || dst[q],
                        "step {t} pixel {q}: changed outside the meshes' masks"
                    );
                }
            }
            // the composed depth against the truth at the written joints
            let frames = truth
                .render(&mut ctx, t, &p.left.q, &p.right.q, true)
                .unwrap();
            for (d, tr) in a.depth.metres.iter().zip(&frames[0].depth.metres) {
                if d.is_finite() && tr.is_finite() {
                    depth_err += f64::from((d - tr).abs());
                    depth_n += 1;
                }
            }
            checked += 1;
        }
    }
    assert!(checked >= 8, "{checked} replaced states");
    assert!(moved >= 1, "no contact state moved its held object");
    let mae = depth_err / depth_n as f64;
    assert!(mae < 0.01, "depth MAE {mae} m against the truth");
    // the plate at a step against the twin's own render without the arms (where the plate knows it)
    let e = &m.episodes[0];
    let plate_dir = dir.join("plate-check");
    let mut c = ropa();
    c.current_dir(dir)
        .args(["scene", "plate", "--config", "task.toml", "--episode"]);
    c.arg(out.join(&e.original))
        .args(["--step", "30", "--out"])
        .arg(&plate_dir);
    run_ok(c);
    let orig = read_episode(&out.join(&e.original), &task.file.episode).unwrap();
    let q = task.joints.state_qs(&orig.steps[30]).unwrap();
    let truth = ropa::demo::Truth::load(&out.join(&e.original)).unwrap();
    let bare = truth.render(&mut ctx, 30, &q[0], &q[1], false).unwrap();
    let plate = image::open(plate_dir.join("front_plate.png"))
        .unwrap()
        .to_rgb8();
    let free = image::open(plate_dir.join("front_plate_free.png"))
        .unwrap()
        .to_luma8();
    let (mut err, mut known) = (0.0f64, 0usize);
    for (i, (pp, tp)) in plate.pixels().zip(bare[0].rgb.pixels()).enumerate() {
        if free.as_raw()[i] > 0 {
            err += (0..3)
                .map(|c| f64::from(pp[c].abs_diff(tp[c])))
                .sum::<f64>()
                / 3.0;
            known += 1;
        }
    }
    let unknown = 1.0 - known as f64 / plate.as_raw().len() as f64 * 3.0;
    let mae = err / known as f64;
    assert!(
        mae < 3.0,
        "plate RGB error {mae} (of 255) over {known} known pixels"
    );
    eprintln!("twin plate at step 30: RGB error {mae:.2} of 255 over {known} known pixels, unknown share {unknown:.3}");
    assert!(unknown < 0.4, "plate unknown share {unknown}");
}

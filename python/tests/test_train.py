"""Training: 50 steps lower the loss (both kinds); a resumed run reproduces the uninterrupted one."""

from pathlib import Path

import numpy as np
import pytest

from conftest import train_toml
from ropa_synth.train import ConfigError, parse_config, run


def losses(out: Path) -> np.ndarray:
    rows = (out / "loss.csv").read_text().splitlines()[1:]
    return np.array([float(r.split(",")[1]) for r in rows])


@pytest.mark.parametrize("kind", ["controlnet", "concat"])
def test_fifty_steps_lower_the_loss(tmp_path, dataset_dir, kind):
    cfg = parse_config(train_toml(dataset_dir, kind, extra="robot_weight = 2.0"))
    out = run(cfg, tmp_path / "run", max_steps=50, progress=False)
    loss = losses(out)
    assert len(loss) == 50
    first, last = loss[:10].mean(), loss[-10:].mean()
    print(f"{kind}: mean loss steps 1-10 {first:.4f}, steps 41-50 {last:.4f}")
    assert last < 0.9 * first, (first, last)
    assert (out / "ropa_model.json").is_file()
    trained = "controlnet" if kind == "controlnet" else "unet"
    assert (out / trained / "diffusion_pytorch_model.safetensors").is_file()
    assert (out / trained / "config.json").is_file()


@pytest.mark.parametrize("kind", ["controlnet", "concat"])
def test_resume_gives_the_same_next_losses(tmp_path, dataset_dir, kind):
    toml = train_toml(dataset_dir, kind, extra="checkpoint_every = 3\ngrad_accum = 2")
    whole = run(parse_config(toml), tmp_path / "whole", max_steps=5, progress=False)
    part = run(parse_config(toml), tmp_path / "part", max_steps=3, progress=False)
    assert (part / "checkpoints" / "step_0000003" / "model.safetensors").is_file()
    resumed = run(parse_config(toml), part, max_steps=5, resume=True, progress=False)
    a, b = losses(whole), losses(resumed)
    print(f"{kind}: uninterrupted {a.tolist()}, resumed {b.tolist()}")
    assert len(b) == 5
    np.testing.assert_array_equal(a, b)


def test_validation_images_are_written(tmp_path, dataset_dir):
    toml = train_toml(dataset_dir, "concat", extra="validate_every = 2\nvalidation_steps = 2\nvalidation_frames = 2")
    out = run(parse_config(toml), tmp_path / "val", max_steps=2, progress=False)
    assert (out / "validation" / "step_0000002.png").is_file()


def test_bad_config_fields_are_named(dataset_dir):
    with pytest.raises(ConfigError, match=r"\[train\].lr"):
        parse_config(train_toml(dataset_dir, "concat", extra="lr = -1.0"))
    with pytest.raises(ConfigError, match="unknown field"):
        parse_config(train_toml(dataset_dir, "concat", extra="learning_rate = 1.0"))
    with pytest.raises(ConfigError, match=r"\[train\].batch_size: expected int"):
        parse_config(train_toml(dataset_dir, "concat", extra='batch_size = "8"'))


def test_existing_run_needs_resume(tmp_path, dataset_dir):
    toml = train_toml(dataset_dir, "concat")
    run(parse_config(toml), tmp_path / "r", max_steps=1, progress=False)
    with pytest.raises(ConfigError, match="--resume"):
        run(parse_config(toml), tmp_path / "r", max_steps=2, progress=False)


def test_npy_directory_episodes_train_and_record_the_resolution(tmp_path, dataset_dir):
    """The layout `ropa export-pairs` writes (one directory of .npy files per episode and view, read
    memory-mapped) trains like the .npz files, and the model records its training resolution."""
    from ropa_synth.data import PairDataset

    root = tmp_path / "npy"
    for f in sorted(dataset_dir.glob("*.npz")):
        d = root / f"{f.stem}__front"
        d.mkdir(parents=True)
        with np.load(f) as z:
            for key in ("rgb", "skeleton", "depth"):
                np.save(d / f"{key}.npy", z[key])
            (d / "goal.txt").write_text(str(z["goal"]))
    a = PairDataset(dataset_dir, 16, max_gap=2)
    b = PairDataset(root, 16, max_gap=2)
    assert len(a) == len(b) > 0
    for key in ("source", "target"):
        np.testing.assert_array_equal(a.batch([0, 5])[key], b.batch([0, 5])[key])
    cfg = parse_config(train_toml(dataset_dir, "concat"), data_dir=str(root))
    out = run(cfg, tmp_path / "run", max_steps=2, progress=False)
    from ropa_synth.models import run_training_info

    assert run_training_info(out)["resolution"] == cfg.data.resolution


def test_data_task_needs_the_binary(dataset_dir):
    with pytest.raises(ConfigError, match=r"\[data\].task"):
        parse_config(train_toml(dataset_dir, "concat").replace(f'dir = "{dataset_dir}"', 'task = "task.toml"'))

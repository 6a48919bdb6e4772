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

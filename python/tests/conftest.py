"""Shared fixtures: tiny models and a synthetic dataset. One torch thread: the CI machine has 2 shared cores,
where OpenMP spinning across busy cores is many times slower than one thread."""

import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from ropa_synth.data import make_synthetic_dataset  # noqa: E402

TINY = {"block_out_channels": [8, 16], "cross_attention_dim": 16, "attention_head_dim": 8}
SIZE = 16


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("episodes")
    make_synthetic_dataset(root, episodes=3, steps=6, size=SIZE, seed=0)
    return root


def train_toml(data: Path, kind: str, task: str = "rgb", extra: str = "") -> str:
    """A TRAIN.toml for the tiny models; ``extra`` lines (``key = value``) override [train] defaults."""
    tiny = ", ".join(f"{k} = {v}" for k, v in TINY.items())
    train = {"lr": "2e-3", "batch_size": "4", "checkpoint_every": "1000", "validate_every": "0", "seed": "3"}
    for line in extra.splitlines():
        if line.strip():
            key, value = (part.strip() for part in line.split("=", 1))
            train[key] = value
    train_lines = "\n".join(f"{k} = {v}" for k, v in train.items())
    return f"""
[model]
kind = "{kind}"
task = "{task}"
tiny = {{ {tiny} }}
[data]
dir = "{data}"
resolution = {SIZE}
depth_near = 0.5
depth_far = 2.0
[train]
{train_lines}
"""

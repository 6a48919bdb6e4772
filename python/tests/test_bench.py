"""The benchmark script's code paths run (one step, one image) on the shipped demo models of both tasks."""

from pathlib import Path

import pytest

from ropa_synth.bench import bench
from ropa_synth.models import load_run

MODELS = Path(__file__).resolve().parents[2] / "assets" / "models"


@pytest.mark.parametrize("name", ["demo-rgb", "demo-depth"])
def test_bench_runs_a_shipped_model(name):
    models = load_run(MODELS / name)
    seconds, images_per_s = bench(models, size=64, steps=2, batch=2, scheduler="ddim", repeats=1)
    assert seconds > 0 and images_per_s == pytest.approx(2 / seconds)

"""The typed surface that the Rust bridge (``src/synth``) calls; everything crossing it is numpy or plain data.

* images: ``numpy.ndarray`` uint8, ``N x H x W x 3`` (RGB, C-contiguous);
* depth: ``numpy.ndarray`` float32, ``N x H x W``, metres;
* prompts: ``list[str]``, one per frame;
* settings: a ``dict`` with the fields of ``pipelines.SampleConfig`` (unknown keys are errors).

``load(model)`` returns a ``Synthesiser`` once; its methods run whole batches (``SampleConfig.batch_size``
frames per denoising batch) and return new arrays. ``install_sigint()`` makes Ctrl-C raise
``KeyboardInterrupt`` between Python bytecodes in the embedded interpreter (the Rust bridge calls it once:
an interpreter initialised without signal handlers would otherwise ignore Ctrl-C during a long call).
"""

from __future__ import annotations

import signal
import threading
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ropa_synth.depth import DepthRange
from ropa_synth.models import ModelConfig, SynthModels, build_models, load_run
from ropa_synth.pipelines import SampleConfig, prepare, synthesise_depth, synthesise_rgb


def install_sigint() -> bool:
    """Route SIGINT to ``KeyboardInterrupt`` (main thread only); True when installed."""
    if threading.current_thread() is not threading.main_thread():
        return False
    signal.signal(signal.SIGINT, signal.default_int_handler)
    return True


def sample_config(settings: dict[str, Any] | None) -> SampleConfig:
    settings = dict(settings or {})
    known = {f.name for f in fields(SampleConfig)}
    unknown = set(settings) - known
    if unknown:
        raise ValueError(f"synth settings: unknown field(s) {sorted(unknown)}; known: {sorted(known)}")
    cfg = SampleConfig(**settings)
    cfg.validate()
    return cfg


@dataclass
class Synthesiser:
    """A loaded model on its device."""

    models: SynthModels
    device: str

    @property
    def task(self) -> str:
        return self.models.config.task

    @property
    def kind(self) -> str:
        return self.models.config.kind

    def rgb(self, source: np.ndarray, skeleton: np.ndarray, prompts: list[str], settings: dict[str, Any] | None = None) -> np.ndarray:
        """uint8 ``N x H x W x 3`` target images."""
        return synthesise_rgb(self.models, source, skeleton, list(prompts), sample_config(settings))

    def depth(
        self,
        source_depth: np.ndarray,
        target_rgb: np.ndarray,
        skeleton: np.ndarray,
        prompts: list[str],
        near: float,
        far: float,
        settings: dict[str, Any] | None = None,
    ) -> np.ndarray:
        """float32 ``N x H x W`` target depth in metres."""
        return synthesise_depth(
            self.models, source_depth, target_rgb, skeleton, list(prompts), DepthRange(near, far), sample_config(settings)
        )


def load(model: str | dict[str, Any], device: str | None = None, dtype: str = "auto") -> Synthesiser:
    """``model``: a trained run directory (``ropa_model.json``) or a ``[model]`` table (``ModelConfig`` fields)."""
    if isinstance(model, dict):
        models = build_models(ModelConfig.from_dict(model))
    else:
        models = load_run(Path(model))
    dev = prepare(models, device, dtype)
    return Synthesiser(models, str(dev))


def train(config: str, out: str, max_steps: int | None = None, resume: bool = False) -> str:
    """Run ``ropa_synth.train`` on a TRAIN.toml; returns the output directory."""
    from ropa_synth.train import parse_config, run

    path = Path(config)
    if not path.is_file():
        raise ValueError(f"--config: {path} is not a file")
    cfg = parse_config(path.read_text(), str(path))
    return str(run(cfg, Path(out), max_steps, resume))

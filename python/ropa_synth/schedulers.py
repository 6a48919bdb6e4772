"""Samplers for inference and the noise schedule for training, all diffusers schedulers.

* ``"ddim"``: ``DDIMScheduler`` (the paper's sampler), eta 0 by default (deterministic given the start noise);
* ``"dpmsolver++"``: ``DPMSolverMultistepScheduler`` with ``algorithm_type="dpmsolver++"``, second order;
* training uses ``DDPMScheduler`` for ``add_noise`` and ``get_velocity`` (v-prediction targets).

All three are built from the same schedule config (``SynthModels.scheduler_config``), so a model trained with
one schedule is sampled with the same betas.
"""

from __future__ import annotations

from typing import Any

SCHEDULERS = ("ddim", "dpmsolver++")


def build_scheduler(name: str, config: dict[str, Any]) -> Any:
    """A fresh inference scheduler ``name`` (one of ``SCHEDULERS``) for the schedule ``config``."""
    from diffusers import DDIMScheduler, DPMSolverMultistepScheduler

    if name == "ddim":
        return DDIMScheduler(**config)
    if name == "dpmsolver++":
        keep = {k: v for k, v in config.items() if k not in ("clip_sample", "set_alpha_to_one")}
        return DPMSolverMultistepScheduler(**keep, algorithm_type="dpmsolver++", solver_order=2)
    raise ValueError(f"scheduler: expected one of {SCHEDULERS}, got {name!r}")


def build_training_scheduler(config: dict[str, Any]) -> Any:
    """The DDPM forward process used to noise training targets."""
    from diffusers import DDPMScheduler

    keep = {k: v for k, v in config.items() if k not in ("set_alpha_to_one",)}
    return DDPMScheduler(**keep)

"""The one training script: ``python -m ropa_synth.train --config TRAIN.toml --out DIR [--max-steps N] [--resume]``.

Trains the ControlNet (``kind = "controlnet"``; frozen VAE, UNet and text encoder) or the concat UNet
(``kind = "concat"``; frozen VAE and text encoder) with the DDPM loss of the paper's eq. 2: noise the target
latent ``z_d`` to ``z_{d,n} = sqrt(a_n) z_d + sqrt(1 - a_n) eps`` and regress ``eps`` (or the velocity, with
``model.prediction_type = "v_prediction"``). Optionally the per-pixel loss is weighted towards the robot:
``w = 1 + train.robot_weight * mask``, the mask from ``|target - source|`` (``robot_mask = "difference"``) or
from the target skeleton (``"skeleton"``), at latent resolution; the loss is ``sum(w e^2) / sum(w)``.

Config (TOML), every field checked before any work starts; unknown fields are errors:

    [model]   # ropa_synth.models.ModelConfig: kind, task, pretrained, controlnet, prediction_type, [model.tiny]
    [data]    dir (episodes, see ropa_synth.data; relative to the TRAIN.toml) or task (a ropa task TOML whose
              MCAP episodes `ropa train-controlnet` exports into OUT/data first), resolution, max_gap,
              depth_near, depth_far
    [train]   lr = 1e-5, weight_decay = 1e-2, batch_size = 24, epochs = 150 (the paper's defaults),
              grad_accum, mixed_precision ("no" | "fp16" | "bf16", GPU only), checkpoint_every,
              validate_every, validation_frames, validation_steps, seed, robot_weight, robot_mask,
              max_steps, device, adam_beta1, adam_beta2, adam_eps, max_grad_norm

Outputs in DIR: ``loss.csv`` (step, loss), ``checkpoints/step_NNNNNNN/`` (``model.safetensors``,
``optimizer.safetensors``, ``state.json`` with the step, optimizer hyper-parameters and the torch RNG state),
``validation/step_NNNNNNN.png`` (rows: source | skeleton | target | sample), and the final model written by
``models.save_run`` (``controlnet/`` or ``unet/`` in diffusers layout: ``config.json`` +
``diffusion_pytorch_model.safetensors``, and ``ropa_model.json``). ``--resume`` continues from the newest
checkpoint: the data order and the noise of step ``s`` are drawn from generators seeded with
``(seed, s)``, so a resumed run reproduces the uninterrupted one exactly.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from ropa_synth.data import PairDataset
from ropa_synth.depth import DepthRange
from ropa_synth.models import ModelConfig, SynthModels, build_models, save_run
from ropa_synth.pipelines import SampleConfig, _denoise
from ropa_synth.schedulers import build_training_scheduler


class ConfigError(ValueError):
    """A training argument or config field is invalid; the message names the field and the value."""


@dataclass
class DataConfig:
    dir: str = ""
    task: str = ""
    resolution: int = 512
    max_gap: int = 0
    depth_near: float = 0.0
    depth_far: float = 0.0


@dataclass
class TrainConfig:
    lr: float = 1e-5
    weight_decay: float = 1e-2
    batch_size: int = 24
    epochs: int = 150
    grad_accum: int = 1
    mixed_precision: str = "no"
    checkpoint_every: int = 500
    validate_every: int = 500
    validation_frames: int = 4
    validation_steps: int = 20
    seed: int = 0
    robot_weight: float = 0.0
    robot_mask: str = "difference"
    max_steps: int = 0
    device: str = "auto"
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_eps: float = 1e-8
    max_grad_norm: float = 1.0


@dataclass
class RunConfig:
    model: ModelConfig
    data: DataConfig
    train: TrainConfig = field(default_factory=TrainConfig)


def _fill(cls: Any, table: dict[str, Any], where: str) -> Any:
    known = set(cls.__dataclass_fields__)
    unknown = set(table) - known
    if unknown:
        raise ConfigError(f"[{where}]: unknown field(s) {sorted(unknown)}; known: {sorted(known)}")
    obj = cls()
    for key, value in table.items():
        default = getattr(obj, key)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise ConfigError(f"[{where}].{key}: expected {type(default).__name__}, got {value!r}")
        setattr(obj, key, type(default)(value))
    return obj


def parse_config(text: str, source: str = "config", data_dir: str | None = None) -> RunConfig:
    """Parse and validate a TRAIN.toml; every error names the field and the value received.

    ``source`` is the file (relative ``[data].dir`` resolves against its directory when it exists);
    ``data_dir`` replaces ``[data].dir`` (the export of ``[data].task`` by the ropa binary)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{source}: not valid TOML: {err}") from err
    unknown = set(raw) - {"model", "data", "train"}
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) {sorted(unknown)}; expected [model], [data], [train]")
    try:
        model = ModelConfig.from_dict(raw.get("model", {}))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"[model]: {err}") from err
    data = _fill(DataConfig, raw.get("data", {}), "data")
    if data_dir is not None:
        data.dir = data_dir
    elif data.task and not data.dir:
        raise ConfigError(
            "[data].task: MCAP episodes are exported by the ropa binary (`ropa train-controlnet`, or "
            "`ropa export-pairs` then [data].dir); from Python, set [data].dir"
        )
    elif data.dir and Path(source).is_file() and not Path(data.dir).expanduser().is_absolute():
        data.dir = str(Path(source).parent / data.dir)
    train = _fill(TrainConfig, raw.get("train", {}), "train")
    cfg = RunConfig(model=model, data=data, train=train)
    validate(cfg)
    return cfg


def validate(cfg: RunConfig) -> None:
    d, t = cfg.data, cfg.train
    checks = [
        (bool(d.dir), "[data].dir", d.dir, "a directory of episodes (or [data].task)"),
        (d.resolution >= 8, "[data].resolution", d.resolution, ">= 8"),
        (d.max_gap >= 0, "[data].max_gap", d.max_gap, ">= 0 (0: any two steps)"),
        (t.lr > 0 and math.isfinite(t.lr), "[train].lr", t.lr, "> 0"),
        (t.weight_decay >= 0, "[train].weight_decay", t.weight_decay, ">= 0"),
        (t.batch_size >= 1, "[train].batch_size", t.batch_size, ">= 1"),
        (t.epochs >= 1, "[train].epochs", t.epochs, ">= 1"),
        (t.grad_accum >= 1, "[train].grad_accum", t.grad_accum, ">= 1"),
        (t.mixed_precision in ("no", "fp16", "bf16"), "[train].mixed_precision", t.mixed_precision, "no, fp16 or bf16"),
        (t.checkpoint_every >= 1, "[train].checkpoint_every", t.checkpoint_every, ">= 1"),
        (t.validate_every >= 0, "[train].validate_every", t.validate_every, ">= 0 (0: never)"),
        (t.validation_frames >= 1, "[train].validation_frames", t.validation_frames, ">= 1"),
        (t.validation_steps >= 1, "[train].validation_steps", t.validation_steps, ">= 1"),
        (t.robot_weight >= 0, "[train].robot_weight", t.robot_weight, ">= 0"),
        (t.robot_mask in ("difference", "skeleton"), "[train].robot_mask", t.robot_mask, "difference or skeleton"),
        (t.max_steps >= 0, "[train].max_steps", t.max_steps, ">= 0 (0: epochs decide)"),
        (t.device in ("auto", "cpu", "cuda") or t.device.startswith("cuda:"), "[train].device", t.device, "auto, cpu or cuda[:N]"),
        (0 <= t.adam_beta1 < 1 and 0 <= t.adam_beta2 < 1, "[train].adam_beta1/2", (t.adam_beta1, t.adam_beta2), "in [0, 1)"),
        (t.max_grad_norm >= 0, "[train].max_grad_norm", t.max_grad_norm, ">= 0 (0: no clipping)"),
    ]
    for ok, name, value, expected in checks:
        if not ok:
            raise ConfigError(f"{name}: expected {expected}, got {value!r}")
    if cfg.model.task == "depth":
        try:
            DepthRange(d.depth_near, d.depth_far)
        except ValueError as err:
            raise ConfigError(f"[data].depth_near/depth_far: {err}") from err
    if not Path(d.dir).expanduser().is_dir():
        raise ConfigError(f"[data].dir: {d.dir!r} is not a directory")


def _mask(batch: dict[str, Any], source: torch.Tensor, target: torch.Tensor, how: str) -> torch.Tensor:
    if how == "skeleton":
        skel = torch.from_numpy(batch["conditions"][-1]).permute(0, 3, 1, 2).float() / 255.0
        return (skel.amax(dim=1, keepdim=True) > 0.05).float()
    return ((target - source).abs().amax(dim=1, keepdim=True) > 0.1).float()


class Trainer:
    """State of one training run; ``step()`` does one optimizer step (``grad_accum`` micro-batches)."""

    def __init__(self, cfg: RunConfig, out: Path) -> None:
        self.cfg = cfg
        self.out = out
        t = cfg.train
        if t.device == "auto":
            self.device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        else:
            self.device = torch.device(t.device)
        if t.mixed_precision != "no" and self.device.type != "cuda":
            raise ConfigError(f"[train].mixed_precision: {t.mixed_precision!r} needs a CUDA device, got {self.device}")
        depth_range = DepthRange(cfg.data.depth_near, cfg.data.depth_far) if cfg.model.task == "depth" else None
        self.data = PairDataset(cfg.data.dir, cfg.data.resolution, cfg.model.task, cfg.data.max_gap, depth_range)
        self.models: SynthModels = build_models(cfg.model)
        self.models.to(self.device)
        for m in self.models.modules().values():
            m.requires_grad_(False)
            m.eval()
        self.net = self.models.trainable
        self.net.requires_grad_(True)
        self.net.train()
        self.noise_scheduler = build_training_scheduler(self.models.scheduler_config)
        self.optimizer = torch.optim.AdamW(
            [p for p in self.net.parameters() if p.requires_grad],
            lr=t.lr,
            betas=(t.adam_beta1, t.adam_beta2),
            eps=t.adam_eps,
            weight_decay=t.weight_decay,
        )
        self.scaler = torch.amp.GradScaler("cuda", enabled=t.mixed_precision == "fp16")
        self.autocast_dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(t.mixed_precision)
        self.step_index = 0
        per_step = t.batch_size * t.grad_accum
        self.steps_per_epoch = max(1, len(self.data) // per_step)
        self.total_steps = t.max_steps if t.max_steps > 0 else t.epochs * self.steps_per_epoch

    def _indices(self, step: int, micro: int) -> list[int]:
        """Pair indices of micro-batch ``micro`` of optimizer step ``step``: a seeded permutation per epoch."""
        t = self.cfg.train
        epoch, within = divmod(step, self.steps_per_epoch)
        perm = np.random.default_rng([t.seed, epoch]).permutation(len(self.data))
        start = (within * t.grad_accum + micro) * t.batch_size
        return [int(perm[(start + k) % len(perm)]) for k in range(t.batch_size)]

    def _to_tensor(self, images: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(images).to(self.device).permute(0, 3, 1, 2).float() / 255.0

    def loss(self, batch: dict[str, Any], generator: torch.Generator) -> torch.Tensor:
        m = self.models
        source = self._to_tensor(batch["source"])
        target = self._to_tensor(batch["target"])
        conds = torch.cat([self._to_tensor(c) for c in batch["conditions"]], dim=1)
        with torch.no_grad():
            latents = m.encode_images(target * 2 - 1).float()
            emb = m.encode_prompts(batch["prompts"], self.device)
            cond_latents = None
            if m.config.kind == "concat":
                images = [source] + [self._to_tensor(c) for c in batch["conditions"]] if m.config.task == "depth" else [
                    self._to_tensor(c) for c in batch["conditions"]
                ]
                cond_latents = torch.cat([m.encode_images(x * 2 - 1).float() for x in images], dim=1)
        noise = torch.randn(latents.shape, generator=generator, device="cpu").to(self.device)
        steps = torch.randint(
            0, self.noise_scheduler.config.num_train_timesteps, (latents.shape[0],), generator=generator, device="cpu"
        ).to(self.device)
        noisy = self.noise_scheduler.add_noise(latents, noise, steps)
        if m.config.prediction_type == "v_prediction":
            goal = self.noise_scheduler.get_velocity(latents, noise, steps)
        else:
            goal = noise
        with torch.autocast(self.device.type, dtype=self.autocast_dtype or torch.float32, enabled=self.autocast_dtype is not None):
            if m.config.kind == "controlnet" and m.controlnet is not None:
                down, mid = m.controlnet(noisy, steps, encoder_hidden_states=emb, controlnet_cond=conds, return_dict=False)
                pred = m.unet(
                    noisy, steps, encoder_hidden_states=emb,
                    down_block_additional_residuals=down, mid_block_additional_residual=mid,
                ).sample
            else:
                pred = m.unet(torch.cat([noisy, cond_latents], dim=1), steps, encoder_hidden_states=emb).sample
        err = (pred.float() - goal) ** 2
        t = self.cfg.train
        if t.robot_weight > 0:
            mask = _mask(batch, source, target, t.robot_mask).to(self.device)
            mask = F.interpolate(mask, size=err.shape[-2:], mode="area")
            weight = 1.0 + t.robot_weight * mask
            return (err * weight).sum() / (weight.sum() * err.shape[1])
        return err.mean()

    def step(self) -> float:
        t = self.cfg.train
        generator = torch.Generator().manual_seed(t.seed * 1_000_003 + self.step_index)
        self.optimizer.zero_grad(set_to_none=True)
        total = 0.0
        for micro in range(t.grad_accum):
            batch = self.data.batch(self._indices(self.step_index, micro))
            loss = self.loss(batch, generator) / t.grad_accum
            self.scaler.scale(loss).backward()
            total += float(loss.detach())
        if t.max_grad_norm > 0:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), t.max_grad_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.step_index += 1
        return total

    # --- checkpoints -------------------------------------------------------------------------------------
    def save_checkpoint(self) -> Path:
        from safetensors.torch import save_file

        root = self.out / "checkpoints"
        final = root / f"step_{self.step_index:07d}"
        tmp = root / f".tmp_step_{self.step_index:07d}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        save_file({k: v.detach().contiguous().cpu() for k, v in self.net.state_dict().items()}, str(tmp / "model.safetensors"))
        opt = self.optimizer.state_dict()
        tensors: dict[str, torch.Tensor] = {}
        for pid, state in opt["state"].items():
            for key, value in state.items():
                tensors[f"state.{pid}.{key}"] = torch.as_tensor(value).detach().contiguous().cpu()
        tensors["rng.torch"] = torch.get_rng_state()
        save_file(tensors, str(tmp / "optimizer.safetensors"))
        meta = {
            "step": self.step_index,
            "param_groups": opt["param_groups"],
            "scaler": self.scaler.state_dict(),
            "config": _config_dict(self.cfg),
        }
        (tmp / "state.json").write_text(json.dumps(meta, indent=2))
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
        return final

    def load_checkpoint(self, path: Path) -> None:
        from safetensors.torch import load_file

        meta = json.loads((path / "state.json").read_text())
        saved = meta["config"]
        now = _config_dict(self.cfg)
        for section in ("model", "data"):
            if saved[section] != now[section]:
                raise ConfigError(f"--resume: [{section}] differs from the checkpoint {path}; start a new --out")
        self.net.load_state_dict(load_file(str(path / "model.safetensors")), strict=True)
        tensors = load_file(str(path / "optimizer.safetensors"))
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith("state."):
                _, pid, name = key.split(".", 2)
                state.setdefault(int(pid), {})[name] = value.to(self.device) if name != "step" else value
        self.optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
        if meta.get("scaler"):
            self.scaler.load_state_dict(meta["scaler"])
        torch.set_rng_state(tensors["rng.torch"])
        self.step_index = int(meta["step"])

    # --- validation --------------------------------------------------------------------------------------
    def validate_images(self) -> Path:
        t = self.cfg.train
        n = min(t.validation_frames, len(self.data))
        batch = self.data.batch(list(range(0, len(self.data), max(1, len(self.data) // n)))[:n])
        self.net.eval()
        sample = SampleConfig(steps=t.validation_steps, seed=t.seed, batch_size=n)
        conds = batch["conditions"] if self.models.config.kind == "controlnet" or self.models.config.task == "rgb" else [
            batch["source"]
        ] + batch["conditions"]
        images = _denoise(self.models, conds, batch["source"], batch["prompts"], sample, self.device, None)
        self.net.train()
        rows = [np.concatenate([batch["source"][i], batch["conditions"][-1][i], batch["target"][i], images[i]], axis=1) for i in range(n)]
        path = self.out / "validation" / f"step_{self.step_index:07d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))
        return path


def _config_dict(cfg: RunConfig) -> dict[str, Any]:
    d = asdict(cfg)
    d["train"].pop("max_steps", None)
    return json.loads(json.dumps(d))


def latest_checkpoint(out: Path) -> Path | None:
    found = sorted((out / "checkpoints").glob("step_*")) if (out / "checkpoints").is_dir() else []
    return found[-1] if found else None


def run(cfg: RunConfig, out: Path, max_steps: int | None = None, resume: bool = False, progress: bool = True) -> Path:
    """Train; returns ``out``. ``max_steps`` (total, counting steps before a resume) overrides the config."""
    from tqdm import tqdm

    if max_steps is not None:
        cfg.train.max_steps = max_steps
    out.mkdir(parents=True, exist_ok=True)
    ckpt = latest_checkpoint(out)
    if not resume and (ckpt is not None or (out / "loss.csv").exists()):
        raise ConfigError(f"--out: {out} already holds a run; pass --resume or choose another directory")
    torch.manual_seed(cfg.train.seed)
    trainer = Trainer(cfg, out)
    if resume and ckpt is not None:
        trainer.load_checkpoint(ckpt)
    loss_path = out / "loss.csv"
    rows = loss_path.read_text().splitlines()[1:] if loss_path.exists() else []
    kept = [r for r in rows if int(r.split(",")[0]) <= trainer.step_index]
    loss_path.write_text("step,loss\n" + "".join(r + "\n" for r in kept))
    t = cfg.train
    bar = tqdm(total=trainer.total_steps, initial=trainer.step_index, desc="train", disable=not progress, file=sys.stderr)
    with loss_path.open("a") as log:
        while trainer.step_index < trainer.total_steps:
            loss = trainer.step()
            log.write(f"{trainer.step_index},{loss:.8g}\n")
            log.flush()
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.4f}")
            if trainer.step_index % t.checkpoint_every == 0 or trainer.step_index == trainer.total_steps:
                trainer.save_checkpoint()
            if t.validate_every and trainer.step_index % t.validate_every == 0:
                trainer.validate_images()
    bar.close()
    info: dict[str, Any] = {"resolution": cfg.data.resolution}
    if cfg.model.task == "depth":
        info.update(depth_near=cfg.data.depth_near, depth_far=cfg.data.depth_far)
    save_run(trainer.models, out, info)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ropa_synth.train", description=__doc__.split("\n")[0])
    parser.add_argument("--config", required=True, type=Path, help="TRAIN.toml")
    parser.add_argument("--out", required=True, type=Path, help="output directory")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many optimizer steps in total")
    parser.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--data-dir", default=None, help="replaces [data].dir (e.g. the output of `ropa export-pairs`)")
    args = parser.parse_args(argv)
    if not args.config.is_file():
        parser.error(f"--config: {args.config} is not a file")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps: expected >= 1, got {args.max_steps}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out: {args.out} exists and is not a directory")
    try:
        cfg = parse_config(args.config.read_text(), str(args.config), args.data_dir)
        run(cfg, args.out, args.max_steps, args.resume, progress=not args.no_progress)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

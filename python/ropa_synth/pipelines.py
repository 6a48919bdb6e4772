"""Inference pipelines: one entry point per task, ``synthesise_rgb`` and ``synthesise_depth`` (no training code).

How the inputs enter (paper, Sec. III-A, eq. 1: ``I_d = f(I_s, I_p, g)``; eq. 2 conditions the ControlNet
on ``(z_s, z_pose)``):

* ``kind = "controlnet"``, task RGB: the ControlNet's condition image is the source image and the target
  skeleton image concatenated along channels (6 channels, each in [0, 1], diffusers' convention for
  conditions). The paper encodes both with the SD encoder ``E``; diffusers' ControlNet instead learns its own
  conditioning embedding that downsamples the pixels to latent size (8x for SD 2.1): that embedding plays
  the role of ``E`` here, and is what ``ControlNetModel.from_unet(unet, conditioning_channels=6)`` builds.
  The language goal goes to the text encoder and reaches both UNets by cross-attention. The frozen UNet
  denoises the target latent.
* The source also enters as the img2img start when ``strength < 1`` (``SampleConfig.strength``): sampling
  starts from the source latent noised to step ``strength * T`` instead of pure noise (Fig. 2 of the paper
  feeds the source to the bottom, Stable Diffusion UNet). ``strength = 1`` (default for RGB) ignores it
  there and relies on the ControlNet condition alone.
* Task depth: the ControlNet condition is the synthesised target RGB and the target skeleton (6 channels,
  Sec. III-D); the source depth colormap (``depth.depth_to_colour``) is the img2img start, so ``strength``
  must be < 1 for it to enter (default 0.8), and for ``kind = "concat"`` it is also a third condition.
* ``kind = "concat"``: the condition images are encoded (VAE, or identity in pixel space) and concatenated
  with the noisy latent as UNet input channels; no ControlNet.

Determinism: frame ``i`` of a call draws its start noise from ``torch.Generator(device).manual_seed(seed + i)``,
so the same seed gives the same image on the same device whatever the batch size. DDIM uses eta = 0 and
DPM-Solver++ is deterministic, so no other randomness enters. Precision: fp32 on CPU; fp16 (or bf16) with
PyTorch SDPA attention on CUDA.

This module re-implements no sampler: the schedulers are diffusers'. The loop is written here (instead of
diffusers' ``StableDiffusionControlNetImg2ImgPipeline``) because that pipeline takes only RGB control images,
needs a VAE and has no concat kind; the same loop serves the tiny pixel-space models, SD 2.1 and both kinds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ropa_synth.depth import DepthRange, colour_to_depth, depth_to_colour
from ropa_synth.models import SynthModels
from ropa_synth.schedulers import SCHEDULERS, build_scheduler


@dataclass
class SampleConfig:
    """Sampling settings (the `[synth]` table of a run config)."""

    scheduler: str = "ddim"
    steps: int = 20
    guidance_scale: float = 1.0
    strength: float = 1.0
    seed: int = 0
    batch_size: int = 8
    eta: float = 0.0
    controlnet_scale: float = 1.0
    dtype: str = "auto"  # "auto" (fp32 on CPU, fp16 on CUDA), "fp32", "fp16", "bf16"

    def validate(self) -> None:
        if self.scheduler not in SCHEDULERS:
            raise ValueError(f"synth.scheduler: expected one of {SCHEDULERS}, got {self.scheduler!r}")
        if not 1 <= self.steps <= 1000:
            raise ValueError(f"synth.steps: expected 1..1000, got {self.steps}")
        if not 0.0 < self.strength <= 1.0:
            raise ValueError(f"synth.strength: expected 0 < strength <= 1, got {self.strength}")
        if self.guidance_scale < 1.0:
            raise ValueError(f"synth.guidance_scale: expected >= 1 (1 disables guidance), got {self.guidance_scale}")
        if self.batch_size < 1:
            raise ValueError(f"synth.batch_size: expected >= 1, got {self.batch_size}")
        if self.dtype not in ("auto", "fp32", "fp16", "bf16"):
            raise ValueError(f"synth.dtype: expected auto, fp32, fp16 or bf16, got {self.dtype!r}")
        if not 0.0 <= self.eta <= 1.0:
            raise ValueError(f"synth.eta: expected 0..1, got {self.eta}")


def resolve_dtype(name: str, device: torch.device) -> torch.dtype:
    if name == "auto":
        return torch.float16 if device.type == "cuda" else torch.float32
    return {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}[name]


def prepare(models: SynthModels, device: torch.device | str | None = None, dtype: str = "auto") -> torch.device:
    """Move ``models`` to ``device`` (default: CUDA when available) in inference precision; SDPA on GPU."""
    dev = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")
    models.to(dev, resolve_dtype(dtype, dev))
    for module in models.modules().values():
        module.eval()
        module.requires_grad_(False)
    if dev.type == "cuda":
        from diffusers.models.attention_processor import AttnProcessor2_0

        for module in (models.unet, models.controlnet):
            if module is not None:
                module.set_attn_processor(AttnProcessor2_0())
    return dev


def _check_images(name: str, images: np.ndarray, n: int | None = None, hw: tuple[int, int] | None = None) -> None:
    if not isinstance(images, np.ndarray) or images.dtype != np.uint8 or images.ndim != 4 or images.shape[3] != 3:
        shape = getattr(images, "shape", None)
        dtype = getattr(images, "dtype", type(images).__name__)
        raise ValueError(f"{name}: expected a uint8 array N x H x W x 3, got {dtype} of shape {shape}")
    if n is not None and images.shape[0] != n:
        raise ValueError(f"{name}: expected {n} frames, got {images.shape[0]}")
    if hw is not None and images.shape[1:3] != hw:
        raise ValueError(f"{name}: expected frames of {hw[0]} x {hw[1]}, got {images.shape[1]} x {images.shape[2]}")


def _to_tensor(images: np.ndarray, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """uint8 N x H x W x 3 -> float N x 3 x H x W in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).to(dtype) / 255.0


def _to_uint8(images: torch.Tensor) -> np.ndarray:
    """float N x 3 x H x W in [-1, 1] -> uint8 N x H x W x 3."""
    scaled = ((images.float().clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8)
    return scaled.permute(0, 2, 3, 1).cpu().numpy()


def size_multiple(models: SynthModels) -> int:
    """Frame height and width must be multiples of this (VAE factor times the UNet's downsampling)."""
    return models.vae_factor * 2 ** (len(models.unet.config.block_out_channels) - 1)


def _denoise(
    models: SynthModels,
    conditions: list[np.ndarray],
    init: np.ndarray | None,
    prompts: list[str],
    cfg: SampleConfig,
    device: torch.device,
    progress: Callable[[int, int], None] | None,
) -> np.ndarray:
    cfg.validate()
    n, h, w = conditions[0].shape[:3]
    for i, cond in enumerate(conditions):
        _check_images(f"condition {i}", cond, n, (h, w))
    if len(prompts) != n:
        raise ValueError(f"prompts: expected {n} (one per frame), got {len(prompts)}")
    mult = size_multiple(models)
    if h % mult or w % mult:
        raise ValueError(f"frames: height and width must be multiples of {mult} for this model, got {h} x {w} (use depth.pad_resize)")
    if len(conditions) != models.config.num_condition_images:
        raise ValueError(
            f"conditions: model expects {models.config.num_condition_images} condition images, got {len(conditions)}"
        )
    dtype = next(models.unet.parameters()).dtype
    use_cfg = cfg.guidance_scale > 1.0
    out = np.empty((n, h, w, 3), dtype=np.uint8)
    total_steps = 0
    for start in range(0, n, cfg.batch_size):
        stop = min(n, start + cfg.batch_size)
        b = stop - start
        cond = torch.cat([_to_tensor(c[start:stop], device, dtype) for c in conditions], dim=1)
        emb = models.encode_prompts(prompts[start:stop], device).to(dtype)
        if use_cfg:
            emb = torch.cat([models.encode_prompts([""] * b, device).to(dtype), emb])
        cond_latents = None
        if models.config.kind == "concat":
            cond_latents = torch.cat(
                [models.encode_images(cond[:, 3 * k : 3 * k + 3] * 2 - 1) for k in range(len(conditions))], dim=1
            ).to(dtype)
            if use_cfg:
                cond_latents = torch.cat([cond_latents, cond_latents])
        cond_in = torch.cat([cond, cond]) if use_cfg else cond
        scheduler = build_scheduler(cfg.scheduler, models.scheduler_config)
        scheduler.set_timesteps(cfg.steps, device=device)
        timesteps = scheduler.timesteps
        shape = (models.latent_channels, h // models.vae_factor, w // models.vae_factor)
        generators = [torch.Generator(device=device).manual_seed(cfg.seed + i) for i in range(start, stop)]
        noise = torch.stack([torch.randn(shape, generator=g, device=device, dtype=torch.float32) for g in generators]).to(dtype)
        if init is not None and cfg.strength < 1.0:
            t_start = cfg.steps - max(1, int(round(cfg.steps * cfg.strength)))
            timesteps = timesteps[t_start * scheduler.order :]
            if hasattr(scheduler, "set_begin_index"):
                scheduler.set_begin_index(t_start * scheduler.order)
            init_latents = models.encode_images(_to_tensor(init[start:stop], device, dtype) * 2 - 1).to(dtype)
            latents = scheduler.add_noise(init_latents, noise, timesteps[:1].repeat(b))
        else:
            latents = noise * scheduler.init_noise_sigma
        step_kwargs = {"eta": cfg.eta, "generator": generators[0]} if cfg.scheduler == "ddim" else {}
        for t in timesteps:
            model_in = torch.cat([latents, latents]) if use_cfg else latents
            model_in = scheduler.scale_model_input(model_in, t)
            with torch.no_grad():
                if models.config.kind == "controlnet" and models.controlnet is not None:
                    down, mid = models.controlnet(
                        model_in,
                        t,
                        encoder_hidden_states=emb,
                        controlnet_cond=cond_in,
                        conditioning_scale=cfg.controlnet_scale,
                        return_dict=False,
                    )
                    pred = models.unet(
                        model_in,
                        t,
                        encoder_hidden_states=emb,
                        down_block_additional_residuals=down,
                        mid_block_additional_residual=mid,
                    ).sample
                else:
                    pred = models.unet(torch.cat([model_in, cond_latents], dim=1), t, encoder_hidden_states=emb).sample
            if use_cfg:
                uncond, text = pred.chunk(2)
                pred = uncond + cfg.guidance_scale * (text - uncond)
            latents = scheduler.step(pred, t, latents, **step_kwargs).prev_sample
            total_steps += 1
            if progress is not None:
                progress(total_steps, len(timesteps) * ((n + cfg.batch_size - 1) // cfg.batch_size))
        out[start:stop] = _to_uint8(models.decode_latents(latents))
    return out


def synthesise_rgb(
    models: SynthModels,
    source: np.ndarray,
    skeleton: np.ndarray,
    prompts: list[str],
    cfg: SampleConfig | None = None,
    device: torch.device | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """Target camera images ``N x H x W x 3`` (uint8) of the robot in the skeleton's pose.

    ``source``, ``skeleton``: uint8 ``N x H x W x 3``; ``prompts``: one language goal per frame. ``models`` must
    be a task ``"rgb"`` model already on ``device`` (see ``prepare``).
    """
    cfg = cfg or SampleConfig()
    if models.config.task != "rgb":
        raise ValueError(f"synthesise_rgb: model task is {models.config.task!r}, expected 'rgb'")
    _check_images("source", source)
    _check_images("skeleton", skeleton, source.shape[0], source.shape[1:3])
    dev = device or next(models.unet.parameters()).device
    return _denoise(models, [source, skeleton], source, prompts, cfg, dev, progress)


def synthesise_depth(
    models: SynthModels,
    source_depth: np.ndarray,
    target_rgb: np.ndarray,
    skeleton: np.ndarray,
    prompts: list[str],
    depth_range: DepthRange,
    cfg: SampleConfig | None = None,
    device: torch.device | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """Target metric depth ``N x H x W`` (float32, metres) matching ``target_rgb`` and the skeleton's pose.

    ``source_depth``: float ``N x H x W`` metres, encoded with the invertible colormap (``depth``) and used as
    the img2img start (and as a condition for ``kind = "concat"``); ``target_rgb``, ``skeleton``: uint8
    ``N x H x W x 3`` form the ControlNet's 6-channel condition. The output colour is decoded to metres.
    """
    cfg = cfg or SampleConfig(strength=0.8)
    if models.config.task != "depth":
        raise ValueError(f"synthesise_depth: model task is {models.config.task!r}, expected 'depth'")
    if not isinstance(source_depth, np.ndarray) or source_depth.ndim != 3:
        raise ValueError(f"source_depth: expected a float array N x H x W, got shape {getattr(source_depth, 'shape', None)}")
    colour = depth_to_colour(source_depth, depth_range)
    _check_images("target_rgb", target_rgb, colour.shape[0], colour.shape[1:3])
    _check_images("skeleton", skeleton, colour.shape[0], colour.shape[1:3])
    conditions = [target_rgb, skeleton] if models.config.kind == "controlnet" else [colour, target_rgb, skeleton]
    dev = device or next(models.unet.parameters()).device
    out = _denoise(models, conditions, colour, prompts, cfg, dev, progress)
    return colour_to_depth(out, depth_range)

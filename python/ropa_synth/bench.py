"""Throughput benchmark: ``python -m ropa_synth.bench --preset tiny`` (this CPU) or ``--preset sd21`` (GPU).

* ``tiny``: the small models of the tests (both kinds, both schedulers), images/s on this machine;
* ``--model DIR``: a model directory written by ``ropa train-controlnet`` (e.g. the shipped demo model
  ``assets/models/demo-rgb``) at its training resolution, with the default steps of ``configs/demo.toml``;
* ``sd21``: Stable Diffusion 2.1-sized networks with random weights built from configs (UNet of about 865 M
  parameters: block_out_channels (320, 640, 1280, 1280), cross_attention_dim 1024, attention_head_dim
  (5, 10, 20, 20), linear projections; ControlNet ``from_unet`` with 6 condition channels; SD's VAE; a
  CLIP-H-sized text encoder), 512 x 512, 20 steps, batch 8, fp16 on CUDA. One command on a GPU machine:
  ``python -m ropa_synth.bench --preset sd21``.

Prints one line per configuration: kind, scheduler, size, steps, batch, device, dtype, seconds, images/s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ropa_synth.models import (
    ModelConfig,
    SynthModels,
    TinyConfig,
    _controlnet_from_unet,
    _scheduler_config,
    build_tiny,
    build_tiny_tokenizer,
    load_run,
    run_training_info,
)
from ropa_synth.depth import DepthRange
from ropa_synth.pipelines import SampleConfig, prepare, synthesise_depth, synthesise_rgb


def build_sd21_sized(kind: str = "controlnet") -> SynthModels:
    """SD 2.1-sized UNet, VAE, text encoder (and ControlNet) with random weights (nothing downloaded)."""
    from diffusers import AutoencoderKL, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    cfg = ModelConfig(kind=kind, prediction_type="epsilon")
    unet = UNet2DConditionModel(
        sample_size=64,
        in_channels=4 if kind == "controlnet" else 12,
        out_channels=4,
        block_out_channels=(320, 640, 1280, 1280),
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
        layers_per_block=2,
        cross_attention_dim=1024,
        attention_head_dim=(5, 10, 20, 20),
        use_linear_projection=True,
    )
    vae = AutoencoderKL(
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4,
        block_out_channels=(128, 256, 512, 512),
        layers_per_block=2,
        latent_channels=4,
        sample_size=512,
        scaling_factor=0.18215,
    )
    text = CLIPTextModel(
        CLIPTextConfig(
            vocab_size=49408, hidden_size=1024, intermediate_size=4096, num_hidden_layers=23,
            num_attention_heads=16, max_position_embeddings=77, hidden_act="gelu", projection_dim=512,
        )
    )
    controlnet = _controlnet_from_unet(unet, 8, 2) if kind == "controlnet" else None
    return SynthModels(
        config=cfg, unet=unet, controlnet=controlnet, vae=vae, text_encoder=text,
        tokenize=build_tiny_tokenizer(77), scheduler_config=_scheduler_config(cfg),
        latent_channels=4, vae_factor=8, scaling_factor=0.18215,
    )


def bench(models: SynthModels, size: int, steps: int, batch: int, scheduler: str, repeats: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
    cfg = SampleConfig(scheduler=scheduler, steps=steps, batch_size=batch)
    if models.config.task == "depth":
        # a depth model (task "depth"): source depth colormap + target RGB and skeleton, img2img at 0.8
        depth = rng.uniform(0.5, 2.0, (batch, size, size)).astype(np.float32)
        cfg = SampleConfig(scheduler=scheduler, steps=steps, batch_size=batch, strength=0.8)

        def run(n: int, c: SampleConfig) -> None:
            synthesise_depth(models, depth[:n], img[:n], img[:n], ["lift the ball"] * n, DepthRange(0.3, 5.5), c)
    else:

        def run(n: int, c: SampleConfig) -> None:
            synthesise_rgb(models, img[:n], img[:n], ["lift the ball"] * n, c)

    run(1, SampleConfig(scheduler=scheduler, steps=1, batch_size=1))  # warm-up
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(repeats):
        run(batch, cfg)
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    seconds = (time.perf_counter() - start) / repeats
    return seconds, batch / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", choices=["tiny", "sd21"], default="tiny")
    parser.add_argument("--device", default=None)
    parser.add_argument("--dtype", default="auto", choices=["auto", "fp32", "fp16", "bf16"])
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--batch", type=int, default=None)
    parser.add_argument("--size", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--model", default=None, help="a trained model directory (overrides --preset and --kinds)")
    parser.add_argument("--kinds", default="controlnet,concat")
    parser.add_argument("--schedulers", default="ddim,dpmsolver++")
    args = parser.parse_args()
    kinds = [None] if args.model else args.kinds.split(",")
    for kind in kinds:
        preset = f"model:{args.model}" if args.model else args.preset
        if args.model:
            models = load_run(args.model)
            kind = models.config.kind
            trained = run_training_info(args.model).get("resolution", 64)
            size, steps, batch = args.size or int(trained), args.steps or 20, args.batch or 8
        elif args.preset == "tiny":
            models = build_tiny(ModelConfig(kind=kind, tiny=TinyConfig()))
            size, steps, batch = args.size or 32, args.steps or 20, args.batch or 8
        else:
            models = build_sd21_sized(kind)
            size, steps, batch = args.size or 512, args.steps or 20, args.batch or 8
        dev = prepare(models, args.device, args.dtype)
        dtype = next(models.unet.parameters()).dtype
        for scheduler in args.schedulers.split(","):
            seconds, ips = bench(models, size, steps, batch, scheduler, args.repeats)
            print(
                f"preset={preset} kind={kind} scheduler={scheduler} size={size} steps={steps} batch={batch} "
                f"device={dev} dtype={dtype} threads={torch.get_num_threads()} seconds={seconds:.3f} images_per_s={ips:.3f}",
                flush=True,
            )
        del models
        if torch.cuda.is_available():
            torch.cuda.empty_cache()


if __name__ == "__main__":
    main()

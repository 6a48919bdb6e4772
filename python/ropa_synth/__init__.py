"""ropa_synth: pose-guided robot image synthesis (ROPA, Chen et al. 2025) for the `ropa` binary.

Layout follows diffusers: ``models`` builds networks (Stable Diffusion 2.1 + ControlNet from local
safetensors, or tiny models from configs), ``schedulers`` builds the samplers (DDIM, DPM-Solver++),
``pipelines`` holds the inference entry points (no training code), ``train`` is the one training
script, ``data`` the dataset adapter, ``depth`` the invertible depth colormap and ``api`` the typed
surface that the Rust bridge (``src/synth``) calls.

Nothing is ever downloaded: importing this package sets ``HF_HUB_OFFLINE=1`` before diffusers or
transformers are imported.
"""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")

FORMAT_VERSION = 1

__all__ = ["FORMAT_VERSION"]

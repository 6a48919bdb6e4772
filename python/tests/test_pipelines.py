"""Inference: right sizes, deterministic by seed (both schedulers, both kinds), depth entry point."""

import numpy as np
import pytest

from conftest import SIZE, TINY
from ropa_synth import api


def frames(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8)


@pytest.fixture(scope="module", params=["controlnet", "concat"])
def synth(request):
    return api.load({"kind": request.param, "tiny": dict(TINY)}, device="cpu")


@pytest.mark.parametrize("scheduler", ["ddim", "dpmsolver++"])
def test_rgb_size_and_determinism(synth, scheduler):
    src, skel = frames(3, 1), frames(3, 2)
    prompts = ["lift the ball"] * 3
    settings = {"scheduler": scheduler, "steps": 4, "batch_size": 2, "guidance_scale": 2.0, "seed": 7}
    a = synth.rgb(src, skel, prompts, settings)
    b = synth.rgb(src, skel, prompts, settings)
    assert a.shape == (3, SIZE, SIZE, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    # frame i depends on seed + i only, not on the batch it ran in
    single = synth.rgb(src[2:], skel[2:], prompts[2:], {**settings, "seed": 9, "batch_size": 1})
    np.testing.assert_array_equal(a[2], single[0])
    other = synth.rgb(src, skel, prompts, {**settings, "seed": 8})
    assert not np.array_equal(a, other)


def test_img2img_strength(synth):
    src, skel = frames(2, 3), frames(2, 4)
    out = synth.rgb(src, skel, ["open the drawer"] * 2, {"steps": 4, "strength": 0.5})
    assert out.shape == src.shape


def test_bad_inputs_are_named(synth):
    src = frames(2, 0)
    with pytest.raises(ValueError, match="skeleton"):
        synth.rgb(src, src[:1], ["a", "b"])
    with pytest.raises(ValueError, match="prompts"):
        synth.rgb(src, src, ["a"])
    with pytest.raises(ValueError, match="multiples"):
        synth.rgb(src[:, :9, :9], src[:, :9, :9], ["a", "b"])
    with pytest.raises(ValueError, match="unknown field"):
        synth.rgb(src, src, ["a", "b"], {"stepz": 3})
    with pytest.raises(ValueError, match="source: expected a uint8"):
        synth.rgb(src.astype(np.float32), src, ["a", "b"])


@pytest.mark.parametrize("kind", ["controlnet", "concat"])
def test_depth_entry_point(kind):
    synth = api.load({"kind": kind, "task": "depth", "tiny": dict(TINY)}, device="cpu")
    depth = np.full((2, SIZE, SIZE), 1.0, np.float32)
    out = synth.depth(depth, frames(2, 5), frames(2, 6), ["lift the ball"] * 2, 0.5, 2.0, {"steps": 4, "strength": 0.5})
    again = synth.depth(depth, frames(2, 5), frames(2, 6), ["lift the ball"] * 2, 0.5, 2.0, {"steps": 4, "strength": 0.5})
    assert out.shape == (2, SIZE, SIZE) and out.dtype == np.float32
    assert np.all((out >= 0.5) & (out <= 2.0))
    np.testing.assert_array_equal(out, again)


def test_vae_latent_space_runs():
    synth = api.load({"kind": "controlnet", "tiny": {**TINY, "latent": "vae", "vae_block_out_channels": [8, 16]}}, device="cpu")
    out = synth.rgb(frames(1, 0), frames(1, 1), ["push the box"], {"steps": 2, "scheduler": "dpmsolver++"})
    assert out.shape == (1, SIZE, SIZE, 3)

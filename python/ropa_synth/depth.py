"""Invertible depth colormap and the image geometry (pad to square, resize, and back) shared by the pipelines.

Colormap (metric depth <-> RGB): depth ``d`` in metres is clipped to ``[near, far]`` and mapped to
``s = (d - near) / (far - near)`` in [0, 1], then to a point on a continuous path through the RGB cube:
a Hamiltonian path along 7 cube edges,

    black -> red -> yellow -> green -> cyan -> blue -> magenta -> white,

so ``LEVELS = 7 * 255 + 1 = 1786`` integer colours lie on it, each step changing one channel by one.
Decoding takes the nearest point on the path (a colour that a diffusion model or an interpolating resize
moved off the path is projected back onto it). Non-adjacent edges of the path are at least 255 apart in
colour, so decoding is stable under colour noise well below 127 levels.

Stated bound: an exact round trip (depth -> uint8 colour -> depth) errs by at most half a level,
``(far - near) / (2 * 1785)``, i.e. 0.028 % of the near-far range (well within the 0.5 % target); depths
outside ``[near, far]`` (and NaN, which becomes ``far``) are clipped first. ``tests/test_depth.py`` measures it.

Geometry (opencv): a ``H x W`` camera image is zero-padded at the bottom/right to a square ``S x S``
(``S = max(H, W)``) and resized to the model size; the inverse resizes back to ``S x S`` and crops. Frame
convention: pixel (0, 0) stays the top-left corner, so the padding never shifts the image content.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Path vertices (RGB), one channel changes per edge.
PATH_VERTICES = np.array(
    [
        [0, 0, 0],
        [255, 0, 0],
        [255, 255, 0],
        [0, 255, 0],
        [0, 255, 255],
        [0, 0, 255],
        [255, 0, 255],
        [255, 255, 255],
    ],
    dtype=np.float32,
)
SEGMENTS = len(PATH_VERTICES) - 1
LEVELS = SEGMENTS * 255 + 1


@dataclass(frozen=True)
class DepthRange:
    """The configured metric range of the colormap (metres)."""

    near: float
    far: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.near) and np.isfinite(self.far) and 0 <= self.near < self.far):
            raise ValueError(f"depth range: expected 0 <= near < far, got near={self.near}, far={self.far}")

    @property
    def max_error(self) -> float:
        """Largest error of an exact round trip, in metres (half a colour level)."""
        return (self.far - self.near) / (2 * (LEVELS - 1))


def _colour_table() -> np.ndarray:
    table = np.empty((LEVELS, 3), dtype=np.uint8)
    for seg in range(SEGMENTS):
        a, b = PATH_VERTICES[seg], PATH_VERTICES[seg + 1]
        steps = np.arange(255, dtype=np.float32)[:, None] / 255.0
        table[seg * 255 : seg * 255 + 255] = np.rint(a + steps * (b - a)).astype(np.uint8)
    table[-1] = PATH_VERTICES[-1].astype(np.uint8)
    return table


COLOURS = _colour_table()


def depth_to_colour(depth: np.ndarray, rng: DepthRange) -> np.ndarray:
    """Metric depth ``... x H x W`` (float) -> colours ``... x H x W x 3`` (uint8) on the path."""
    d = np.asarray(depth, dtype=np.float64)
    d = np.where(np.isnan(d), rng.far, d)
    s = (np.clip(d, rng.near, rng.far) - rng.near) / (rng.far - rng.near)
    idx = np.rint(s * (LEVELS - 1)).astype(np.int64)
    return COLOURS[idx]


def colour_to_depth(colour: np.ndarray, rng: DepthRange) -> np.ndarray:
    """Colours ``... x H x W x 3`` (uint8 or float 0..255) -> metric depth (float32), nearest point on the path."""
    c = np.asarray(colour, dtype=np.float32)
    if c.shape[-1] != 3:
        raise ValueError(f"colour_to_depth: expected ... x 3 colours, got shape {c.shape}")
    flat = c.reshape(-1, 3)
    best_d2 = np.full(flat.shape[0], np.inf, dtype=np.float32)
    best_pos = np.zeros(flat.shape[0], dtype=np.float32)
    for seg in range(SEGMENTS):
        a, b = PATH_VERTICES[seg], PATH_VERTICES[seg + 1]
        direction = (b - a) / 255.0
        t = np.clip((flat - a) @ direction / 255.0, 0.0, 1.0)
        p = a + t[:, None] * (b - a)
        d2 = np.sum((flat - p) ** 2, axis=1)
        better = d2 < best_d2
        best_d2 = np.where(better, d2, best_d2)
        best_pos = np.where(better, seg + t, best_pos)
    s = best_pos / SEGMENTS
    depth = rng.near + s * (rng.far - rng.near)
    return depth.reshape(c.shape[:-1]).astype(np.float32)


def pad_resize(images: np.ndarray, size: int, interpolation: int = cv2.INTER_AREA) -> np.ndarray:
    """``N x H x W [x C]`` -> ``N x size x size [x C]``: zero-pad bottom/right to square, then resize (opencv)."""
    if images.ndim not in (3, 4):
        raise ValueError(f"pad_resize: expected N x H x W [x C], got shape {images.shape}")
    n, h, w = images.shape[:3]
    side = max(h, w)
    out = np.empty((n, size, size) + images.shape[3:], dtype=images.dtype)
    for i in range(n):
        padded = cv2.copyMakeBorder(images[i], 0, side - h, 0, side - w, cv2.BORDER_CONSTANT, value=0)
        out[i] = cv2.resize(padded, (size, size), interpolation=interpolation).reshape(out.shape[1:])
    return out


def unpad_resize(images: np.ndarray, height: int, width: int, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """Inverse of ``pad_resize``: ``N x S x S [x C]`` -> ``N x height x width [x C]``."""
    if images.ndim not in (3, 4):
        raise ValueError(f"unpad_resize: expected N x S x S [x C], got shape {images.shape}")
    side = max(height, width)
    n = images.shape[0]
    out = np.empty((n, height, width) + images.shape[3:], dtype=images.dtype)
    for i in range(n):
        full = cv2.resize(images[i], (side, side), interpolation=interpolation)
        out[i] = full[:height, :width].reshape(out.shape[1:])
    return out

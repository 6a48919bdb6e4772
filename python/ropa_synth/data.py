"""Dataset adapter: training pairs from episodes on disk, and a tiny synthetic dataset generator for tests.

On-disk layout (format version 1): a directory of episodes, one per episode and camera (or 2x2 tiling of
four cameras), each either an ``*.npz`` file or a sub-directory of ``.npy`` files (what ``ropa export-pairs``
and ``ropa train-controlnet`` with ``[data] task`` write; memory-mapped when read), with

* ``rgb``: uint8 ``T x H x W x 3`` camera images;
* ``skeleton``: uint8 ``T x H x W x 3`` skeleton images rendered from the joints at each step;
* ``goal``: a 0-d string array (``goal.txt`` in a directory), the language goal;
* optional ``depth``: float32 ``T x H x W`` metric depth, NaN where invalid (needed for task ``"depth"``).

A training pair (paper, Sec. III-A) is: source = image at step ``t``, target = image at ``t' != t`` of the same
episode and camera, skeleton at ``t'``, goal text. Depth pairs use the depth colormaps as source and target and
the target RGB + skeleton as conditions. Pairs are enumerated deterministically (all ordered pairs with
``|t - t'| <= max_gap``), and shuffled by the training loop's seeded generator.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ropa_synth.depth import DepthRange, depth_to_colour, pad_resize


@dataclass
class Episode:
    path: Path
    rgb: np.ndarray
    skeleton: np.ndarray
    goal: str
    depth: np.ndarray | None


def _read_arrays(path: Path) -> tuple[np.ndarray, np.ndarray, str, np.ndarray | None]:
    if path.is_dir():
        for name in ("rgb.npy", "skeleton.npy", "goal.txt"):
            if not (path / name).is_file():
                raise ValueError(f"{path}: missing {name} (expected rgb.npy, skeleton.npy, goal.txt[, depth.npy])")
        rgb = np.load(path / "rgb.npy", mmap_mode="r", allow_pickle=False)
        skel = np.load(path / "skeleton.npy", mmap_mode="r", allow_pickle=False)
        depth = np.load(path / "depth.npy", mmap_mode="r", allow_pickle=False) if (path / "depth.npy").is_file() else None
        return rgb, skel, (path / "goal.txt").read_text(encoding="utf-8").strip(), depth
    with np.load(path, allow_pickle=False) as npz:  # no pickles: npz arrays only
        for key in ("rgb", "skeleton", "goal"):
            if key not in npz:
                raise ValueError(f"{path}: missing array {key!r} (expected rgb, skeleton, goal[, depth])")
        return npz["rgb"], npz["skeleton"], str(npz["goal"]), (npz["depth"] if "depth" in npz else None)


def episode_paths(root: Path) -> list[Path]:
    """The episodes under ``root``: ``*.npz`` files and sub-directories holding ``rgb.npy``, sorted by name."""
    return sorted([p for p in root.glob("*.npz")] + [p for p in root.iterdir() if (p / "rgb.npy").is_file()])


def load_episode(path: Path, size: int) -> Episode:
    """Read one episode (``.npz`` or ``.npy`` directory) and bring its frames to ``size x size`` (opencv pad + resize)."""
    rgb, skel, goal, depth = _read_arrays(path)
    if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[3] != 3:
        raise ValueError(f"{path}: rgb must be uint8 T x H x W x 3, got {rgb.dtype} {rgb.shape}")
    if skel.shape != rgb.shape or skel.dtype != np.uint8:
        raise ValueError(f"{path}: skeleton must match rgb {rgb.shape} uint8, got {skel.dtype} {skel.shape}")
    if depth is not None and depth.shape != rgb.shape[:3]:
        raise ValueError(f"{path}: depth must be T x H x W = {rgb.shape[:3]}, got {depth.shape}")
    if rgb.shape[0] < 2:
        raise ValueError(f"{path}: need at least 2 steps to form pairs, got {rgb.shape[0]}")
    if rgb.shape[1:3] != (size, size):
        rgb, skel = pad_resize(np.asarray(rgb), size), pad_resize(np.asarray(skel), size)
        if depth is not None:
            depth = pad_resize(np.asarray(depth, dtype=np.float32), size, interpolation=cv2.INTER_NEAREST)
    return Episode(path, rgb, skel, goal, depth)


class PairDataset:
    """All (episode, t, t') pairs of a directory of episodes; ``batch(indices)`` returns numpy arrays."""

    def __init__(
        self,
        root: str | Path,
        size: int,
        task: str = "rgb",
        max_gap: int = 0,
        depth_range: DepthRange | None = None,
    ) -> None:
        root = Path(root)
        if not root.is_dir():
            raise ValueError(f"data.dir: {root} is not a directory of episodes")
        files = episode_paths(root)
        if not files:
            raise ValueError(f"data.dir: no episodes in {root} (*.npz files or directories with rgb.npy)")
        if task == "depth" and depth_range is None:
            raise ValueError("data: task 'depth' needs depth_near and depth_far")
        self.task = task
        self.depth_range = depth_range
        self.episodes = [load_episode(f, size) for f in files]
        self.pairs: list[tuple[int, int, int]] = []
        for e, ep in enumerate(self.episodes):
            if task == "depth" and ep.depth is None:
                raise ValueError(f"{ep.path}: task 'depth' needs a depth array")
            steps = ep.rgb.shape[0]
            for t in range(steps):
                for t2 in range(steps):
                    if t != t2 and (max_gap <= 0 or abs(t - t2) <= max_gap):
                        self.pairs.append((e, t, t2))

    def __len__(self) -> int:
        return len(self.pairs)

    def batch(self, indices: list[int]) -> dict[str, object]:
        """``source``, ``target``, ``conditions`` (list of uint8 N x H x W x 3) and ``prompts``."""
        src, tgt, skel, rgb_t, prompts = [], [], [], [], []
        for i in indices:
            e, t, t2 = self.pairs[i]
            ep = self.episodes[e]
            if self.task == "depth" and ep.depth is not None and self.depth_range is not None:
                src.append(depth_to_colour(ep.depth[t], self.depth_range))
                tgt.append(depth_to_colour(ep.depth[t2], self.depth_range))
            else:
                src.append(ep.rgb[t])
                tgt.append(ep.rgb[t2])
            rgb_t.append(ep.rgb[t2])
            skel.append(ep.skeleton[t2])
            prompts.append(ep.goal)
        source, target = np.stack(src), np.stack(tgt)
        if self.task == "depth":
            conditions = [np.stack(rgb_t), np.stack(skel)]
        else:
            conditions = [source, np.stack(skel)]
        return {"source": source, "target": target, "conditions": conditions, "prompts": prompts}


def make_synthetic_dataset(
    root: str | Path, episodes: int = 4, steps: int = 8, size: int = 32, seed: int = 0
) -> list[Path]:
    """Moving coloured discs ("robot") on a static textured background; the skeleton image draws each disc's
    centre and outline on black, so the target's robot pixels are predictable from the skeleton. Depth: a
    plane, with the discs nearer the camera."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    colours = [(230, 40, 40), (40, 200, 60), (60, 80, 230)]
    goals = ["lift the ball with both arms", "push the box to the left", "open the drawer"]
    out = []
    for e in range(episodes):
        background = rng.integers(60, 140, (size // 4, size // 4, 3)).astype(np.uint8)
        background = cv2.resize(background, (size, size), interpolation=cv2.INTER_LINEAR)
        plane = np.tile(np.linspace(1.2, 1.6, size, dtype=np.float32)[:, None], (1, size))
        start = rng.uniform(0.25, 0.75, (2, 2)) * size
        velocity = rng.uniform(-0.06, 0.06, (2, 2)) * size
        radius = max(2, size // 8)
        rgb = np.empty((steps, size, size, 3), np.uint8)
        skel = np.zeros((steps, size, size, 3), np.uint8)
        depth = np.empty((steps, size, size), np.float32)
        for t in range(steps):
            frame = background.copy()
            dmap = plane.copy()
            for k in range(2):
                cx, cy = np.clip(start[k] + velocity[k] * t, radius, size - radius).astype(int)
                cv2.circle(frame, (int(cx), int(cy)), radius, colours[k], -1)
                mask = np.zeros((size, size), np.uint8)
                cv2.circle(mask, (int(cx), int(cy)), radius, 1, -1)
                dmap[mask > 0] = 0.8
                cv2.circle(skel[t], (int(cx), int(cy)), radius, colours[k], 1)
                cv2.circle(skel[t], (int(cx), int(cy)), 1, (255, 255, 255), -1)
            rgb[t] = frame
            depth[t] = dmap
        path = root / f"episode_{e:03d}.npz"
        np.savez(path, rgb=rgb, skeleton=skel, depth=depth, goal=np.array(goals[e % len(goals)]))
        out.append(path)
    return out

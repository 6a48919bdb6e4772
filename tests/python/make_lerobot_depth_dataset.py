"""LeRobot datasets with depth, written and read by LeRobot >= 0.6's own library (0.6.2, built from
its git source by ``scripts/lerobot06-venv.sh``: the registry's newest lerobot, 0.4.4, has no depth).

    python make_lerobot_depth_dataset.py write ROOT --mode video|image
    python make_lerobot_depth_dataset.py dump ROOT OUT_DIR [--frames 0,7,19]

``write`` makes the fixture ``tests/fixtures/lerobot06/{video,image}`` holds (2 episodes x 20 frames
at 10 fps, ALOHA's 14 names ``left_waist`` ... ``right_gripper``): ``observation.state`` (small
joint values), ``action`` (state + 0.01), ``observation.images.top`` (64 x 64 RGB: a gradient and a
moving white square) and ``observation.images.top_depth`` (64 x 64 x 1, ``is_depth_map``: a
horizontal ramp 0.3 m -> 2.0 m with a 12 px square at 0.5 m, float32 metres), by
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize`` at LeRobot's defaults
(depth: 12-bit log-quantised HEVC, lossless on the codes; image mode: TIFF).

``dump`` loads a dataset with ``LeRobotDataset(repo_id, root=ROOT, depth_output_unit="m")`` and
writes, per frame in dataset order (or only ``--frames``), what LeRobot's loader gives:
``state.npy``, ``episode_index.npy``, ``replaced.npy`` (ropa's ``ropa.replaced``, -1 where there is
none), per camera ``<cam>.npy`` (uint8 HWC from the loader's [0, 1] CHW) and, per depth feature,
``<cam>_depth.npy`` (float32 metres, H x W).
"""

import argparse
import json
import os
import shutil
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")
os.environ.setdefault("MKL_NUM_THREADS", "2")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402

H = W = 64
SQUARE = 12
NAMES = [f"{s}_{j}" for s in ("left", "right") for j in
         ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")]


def square(ep, t):
    return (4 + 2 * t + 8 * ep) % (H - SQUARE), (2 + 2 * t + 16 * ep) % (W - SQUARE)


def depth_m(ep, t):
    d = np.broadcast_to(np.linspace(0.3, 2.0, W, dtype=np.float32)[None, :], (H, W)).copy()
    y, x = square(ep, t)
    d[y:y + SQUARE, x:x + SQUARE] = 0.5
    return d[..., None]


def rgb(ep, t):
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack([(xx * 4) % 256, (yy * 4) % 256, np.full_like(xx, (40 * ep + 5 * t) % 256)], -1).astype(np.uint8)
    y, x = square(ep, t)
    img[y:y + SQUARE, x:x + SQUARE] = 255
    return img


def state(ep, t):
    return (0.01 * t + 0.02 * ep + 0.05 * np.arange(14) - 0.3).astype(np.float32)


def write(a):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(a.root)
    if root.exists():
        shutil.rmtree(root)
    kind = "video" if a.mode == "video" else "image"
    cam = {"dtype": kind, "names": ["height", "width", "channels"]}
    features = {
        "observation.state": {"dtype": "float32", "shape": (14,), "names": NAMES},
        "action": {"dtype": "float32", "shape": (14,), "names": NAMES},
        "observation.images.top": {**cam, "shape": (H, W, 3), "info": {"is_depth_map": False}},
        "observation.images.top_depth": {**cam, "shape": (H, W, 1), "info": {"is_depth_map": True}},
    }
    ds = LeRobotDataset.create(repo_id="ropa/depth", fps=10, features=features, root=root,
                               robot_type="aloha", use_videos=a.mode == "video")
    for ep in range(2):
        for t in range(20):
            ds.add_frame({"observation.state": state(ep, t), "action": state(ep, t) + np.float32(0.01),
                          "observation.images.top": rgb(ep, t),
                          "observation.images.top_depth": depth_m(ep, t), "task": "lift the ball"})
        ds.save_episode()
    ds.finalize()
    # LeRobot leaves its empty staging folders behind
    shutil.rmtree(root / "images", ignore_errors=True)


def dump(a):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    ds = LeRobotDataset("ropa/depth", root=a.root, depth_output_unit="m")
    info = json.loads((Path(a.root) / "meta/info.json").read_text())
    frames = [int(x) for x in a.frames.split(",")] if a.frames else range(len(ds))
    rows = [ds[i] for i in frames]
    np.save(out / "state.npy", np.stack([r["observation.state"].numpy() for r in rows]))
    np.save(out / "episode_index.npy", np.array([int(r["episode_index"]) for r in rows]))
    np.save(out / "replaced.npy", np.array([int(r["ropa.replaced"]) if "ropa.replaced" in r else -1 for r in rows]))
    for key, f in info["features"].items():
        if f["dtype"] not in ("image", "video"):
            continue
        name = key.split(".")[-1]
        if f.get("info", {}).get("is_depth_map"):
            np.save(out / f"{name}.npy", np.stack([r[key].numpy()[0] for r in rows]).astype(np.float32))
        else:
            np.save(out / f"{name}.npy",
                    np.stack([(r[key].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8) for r in rows]))
    (out / "info.json").write_text(json.dumps(info))


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("root")
    w.add_argument("--mode", choices=["video", "image"], required=True)
    d = sub.add_parser("dump")
    d.add_argument("root")
    d.add_argument("out")
    d.add_argument("--frames", help="dataset indices, comma-separated (default: all)")
    a = p.parse_args()
    {"write": write, "dump": dump}[a.cmd](a)


if __name__ == "__main__":
    main()

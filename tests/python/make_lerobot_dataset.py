"""LeRobot v3.0 datasets written and read by LeRobot's own library (run in its environment,
``LEROBOT_VENV``, ``make lerobot-venv``), the reference ropa's LeRobot reading is checked against.

    python make_lerobot_dataset.py write ROOT EPISODE.npz [EPISODE.npz ...] [--image-mode]
        [--right-first] [--fps 10] [--task TEXT] [--effort] [--joint-names a,b,...]
    python make_lerobot_dataset.py dump ROOT OUT_DIR
    python make_lerobot_dataset.py act ROOT OUT_DIR     (two steps of LeRobot's ACT training, on CPU)
    python make_lerobot_dataset.py stats ROOT           (the stats a dataset holds, as JSON)

``write`` makes a dataset with ``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` /
``finalize`` from the arrays ``twin_as_aloha.py`` writes (``qpos``, ``action``, ``effort`` (T, 14)
per arm left first, ``images_<cam>`` (T, H, W, 3)): features ``observation.state`` and ``action``
(float32, 14, names ``left_waist`` … ``left_gripper``, ``right_waist`` …; with ``--right-first``
the right arm's values come first, as some datasets have them), ``observation.effort`` with
``--effort``, and ``observation.images.<cam>`` as AV1 video (LeRobot's default) or, with
``--image-mode``, PNG images.

``dump`` loads the dataset with ``LeRobotDataset(repo_id, root=ROOT)`` and writes, per frame in
dataset order, what LeRobot's loader gives: ``state.npy``, ``action.npy``, ``timestamp.npy``,
``episode_index.npy``, ``replaced.npy`` (ropa's ``ropa.replaced`` column, -1 where there is none) and ``<cam>.npy`` (uint8 HWC, from the loader's float CHW in [0, 1]), and
``info.json``, the dataset's own.
"""

import argparse
import json
import os
import shutil

import numpy as np

# a local root only: never the hub (this machine has no network)
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("WANDB_MODE", "disabled")

JOINTS = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"]


def names(right_first, given=None):
    left_first = given.split(",") if given else [f"{side}_{j}" for side in ("left", "right") for j in JOINTS]
    assert len(left_first) == 14, left_first
    return left_first[7:] + left_first[:7] if right_first else left_first


def reorder(v, right_first):
    return np.concatenate([v[:, 7:], v[:, :7]], axis=1) if right_first else v


def write(a):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    episodes = [dict(np.load(p)) for p in a.episodes]
    cams = sorted(k[len("images_") :] for k in episodes[0] if k.startswith("images_"))
    n = names(a.right_first, a.joint_names)
    features = {
        "observation.state": {"dtype": "float32", "shape": (14,), "names": n},
        "action": {"dtype": "float32", "shape": (14,), "names": n},
    }
    if a.effort:
        features["observation.effort"] = {"dtype": "float32", "shape": (14,), "names": n}
    for cam in cams:
        h, w, _ = episodes[0][f"images_{cam}"].shape[1:]
        features[f"observation.images.{cam}"] = {
            "dtype": "image" if a.image_mode else "video",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
    if os.path.exists(a.root):
        shutil.rmtree(a.root)
    ds = LeRobotDataset.create(
        "ropa/fixture", fps=a.fps, features=features, root=a.root, robot_type="ropa_twin", use_videos=not a.image_mode
    )
    for ep in episodes:
        state = reorder(ep["qpos"].astype(np.float32), a.right_first)
        action = reorder(ep["action"].astype(np.float32), a.right_first)
        effort = reorder(ep["effort"].astype(np.float32), a.right_first)
        for t in range(state.shape[0]):
            frame = {"observation.state": state[t], "action": action[t], "task": a.task}
            if a.effort:
                frame["observation.effort"] = effort[t]
            for cam in cams:
                frame[f"observation.images.{cam}"] = ep[f"images_{cam}"][t]
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()


def dump(root, out):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    os.makedirs(out, exist_ok=True)
    ds = LeRobotDataset("ropa/fixture", root=root)
    cams = ds.meta.camera_keys
    cols = {"state": [], "action": [], "timestamp": [], "episode_index": [], "replaced": []}
    frames = {c: [] for c in cams}
    for i in range(len(ds)):
        item = ds[i]
        cols["state"].append(item["observation.state"].numpy())
        cols["action"].append(item["action"].numpy())
        cols["timestamp"].append(float(item["timestamp"]))
        cols["episode_index"].append(int(item["episode_index"]))
        cols["replaced"].append(int(item["ropa.replaced"]) if "ropa.replaced" in item else -1)
        for c in cams:
            img = item[c].numpy()  # float CHW in [0, 1]
            frames[c].append(np.clip(np.round(img.transpose(1, 2, 0) * 255.0), 0, 255).astype(np.uint8))
    for k, v in cols.items():
        np.save(os.path.join(out, f"{k}.npy"), np.array(v))
    for c, v in frames.items():
        np.save(os.path.join(out, f"{c.split('.')[-1]}.npy"), np.stack(v))
    shutil.copy(os.path.join(root, "meta", "info.json"), os.path.join(out, "info.json"))


def stats(root):
    """Prints, as JSON, every episode's ``stats/<feature>/<stat>`` columns of ``meta/episodes`` and
    ``meta/stats.json``, each value flattened to a list, read with pyarrow."""
    import glob

    import pyarrow.parquet as pq

    def flat(v):
        return [x for e in v for x in flat(e)] if isinstance(v, list) else [v]

    episodes = []
    for f in sorted(glob.glob(os.path.join(root, "meta", "episodes", "*", "*.parquet"))):
        for row in pq.read_table(f).to_pylist():
            episodes.append({k: flat(v) for k, v in row.items() if k.startswith("stats/")})
    with open(os.path.join(root, "meta", "stats.json")) as f:
        agg = {k: {s: flat(v) for s, v in st.items()} for k, st in json.load(f).items()}
    print(json.dumps({"episodes": episodes, "stats": agg}))


def act(root, out):
    """Two steps of LeRobot's own ACT training on the dataset (CPU, no pretrained backbone: nothing
    is downloaded); prints the training log's last line."""
    import subprocess
    import sys

    if os.path.exists(out):
        shutil.rmtree(out)
    cmd = [
        sys.executable, "-m", "lerobot.scripts.lerobot_train",
        "--dataset.repo_id=ropa/fixture", f"--dataset.root={root}",
        "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",
        "--steps=2", "--batch_size=2", "--num_workers=0", "--save_checkpoint=false",
        "--eval_freq=0", "--wandb.enable=false", f"--output_dir={out}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    log = r.stdout + r.stderr
    if r.returncode != 0 or "End of training" not in log:
        sys.exit(f"ACT training failed ({r.returncode}):\n{log[-4000:]}")
    print("ACT: End of training")


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("root")
    w.add_argument("episodes", nargs="+")
    w.add_argument("--image-mode", action="store_true")
    w.add_argument("--right-first", action="store_true")
    w.add_argument("--effort", action="store_true")
    w.add_argument("--fps", type=int, default=10)
    w.add_argument("--task", default="lift the ball")
    w.add_argument("--joint-names", help="the 14 names, left arm first (default: ALOHA's left_waist ...)")
    d = sub.add_parser("dump")
    d.add_argument("root")
    d.add_argument("out")
    t = sub.add_parser("act")
    t.add_argument("root")
    t.add_argument("out")
    sub.add_parser("stats").add_argument("root")
    a = p.parse_args()
    if a.cmd == "write":
        write(a)
    elif a.cmd == "stats":
        stats(a.root)
    elif a.cmd == "act":
        act(a.root, a.out)
    else:
        dump(a.root, a.out)


if __name__ == "__main__":
    main()

"""PerAct2 / RLBench bimanual episodes as PerAct2's own tools write them, for ropa's reader tests.

The classes below carry PerAct2's module and class names (``rlbench.demo.Demo``,
``rlbench.backend.observation.BimanualObservation`` and ``UnimanualObservationData``) and their
fields, so the pickles hold exactly the globals and states that PerAct2's dataset generator writes:
an episode folder ``episode<N>/`` with ``low_dim_obs.pkl`` (the ``Demo``, perception data cleared),
``variation_descriptions.pkl``, ``variation_number.pkl`` and ``<camera>_rgb|depth|mask/`` PNG folders,
depth in RLBench's 24-bit packing of (depth - near) / (far - near).

    python make_peract2_episodes.py OUT_DIR [--episodes 2] [--steps 5] [--size 32]
        [--protocol 4] [--legacy-numpy] [--expected expected.json]

    python make_peract2_episodes.py --dump low_dim_obs.pkl

``--dump`` unpickles a record (ropa's output, say) with Python's own pickle into these classes and
prints every field as JSON. ``--legacy-numpy`` writes numpy's globals under the ``numpy.core`` path that numpy 1.x used (the
data PerAct2 published); without it numpy 2's ``numpy._core`` is written. ``--expected`` writes
every pickled field as JSON (floats as written), for the reader's field-by-field comparison.
"""

import argparse
import json
import os
import pickle
import sys
import tempfile
import types

import numpy as np
from PIL import Image

CAMERAS = [
    "over_shoulder_left",
    "over_shoulder_right",
    "overhead",
    "wrist_right",
    "wrist_left",
    "front",
]
DEPTH_SCALE = 2**24 - 1


def define_classes():
    """Modules ``rlbench.demo`` and ``rlbench.backend.observation`` with PerAct2's classes."""
    root = tempfile.mkdtemp(prefix="ropa-rlbench-classes-")
    files = {
        "rlbench/__init__.py": "",
        "rlbench/backend/__init__.py": "",
        "rlbench/demo.py": (
            "class Demo(object):\n"
            "    def __init__(self, observations, random_seed=None):\n"
            "        self._observations = observations\n"
            "        self.random_seed = random_seed\n"
            "        self.variation_number = 0\n"
            "    def __len__(self):\n"
            "        return len(self._observations)\n"
            "    def __getitem__(self, i):\n"
            "        return self._observations[i]\n"
        ),
        "rlbench/backend/observation.py": (
            "from dataclasses import dataclass\n"
            "from typing import Any, Dict\n"
            "import numpy as np\n"
            "@dataclass\n"
            "class Observation:\n"
            "    perception_data: Dict[str, np.ndarray]\n"
            "    task_low_dim_state: np.ndarray\n"
            "    misc: Dict[str, Any]\n"
            "@dataclass\n"
            "class UnimanualObservationData:\n"
            "    joint_velocities: np.ndarray\n"
            "    joint_positions: np.ndarray\n"
            "    joint_forces: np.ndarray\n"
            "    gripper_open: float\n"
            "    gripper_pose: np.ndarray\n"
            "    gripper_matrix: np.ndarray\n"
            "    gripper_joint_positions: np.ndarray\n"
            "    gripper_touch_forces: np.ndarray\n"
            "    ignore_collisions: np.ndarray\n"
            "@dataclass\n"
            "class BimanualObservation(Observation):\n"
            "    right: UnimanualObservationData = None\n"
            "    left: UnimanualObservationData = None\n"
        ),
    }
    for name, text in files.items():
        path = os.path.join(root, name)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as f:
            f.write(text)
    sys.path.insert(0, root)
    import rlbench.backend.observation as observation
    import rlbench.demo as demo

    return demo, observation


class LegacyNumpyPickler(pickle._Pickler):
    """The pure-Python pickler, naming numpy's globals the way numpy 1.x did (``numpy.core``)."""

    def save_global(self, obj, name=None):
        module = getattr(obj, "__module__", "") or ""
        if not module.startswith("numpy._core"):
            return super().save_global(obj, name)
        module = "numpy.core" + module[len("numpy._core"):]
        name = name or obj.__qualname__
        if self.proto >= 4:
            self.save(module)
            self.save(name)
            self.write(pickle.STACK_GLOBAL)
        else:
            self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode())
        self.memoize(obj)


def dump(obj, path, protocol, legacy):
    with open(path, "wb") as f:
        if legacy:
            LegacyNumpyPickler(f, protocol=protocol).dump(obj)
        else:
            pickle.dump(obj, f, protocol=protocol)


def rotation_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quaternion_xyzw(r):
    w = np.sqrt(max(1e-12, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    return np.array(
        [(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w]
    )


def camera_matrix(position, look_at):
    """A CoppeliaSim vision sensor's pose: z forward, with RLBench's negative focal lengths the
    image x runs along -x and y along -y of this frame."""
    z = np.asarray(look_at, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, position
    return m


def intrinsics(size, fov_deg=40.0):
    f = -size / (2.0 * np.tan(np.radians(fov_deg) / 2.0))
    return np.array([[f, 0.0, size / 2.0], [0.0, f, size / 2.0], [0.0, 0.0, 1.0]])


def encode_depth(normalised):
    """RLBench's float_array_to_rgb_image(x, scale_factor=2**24 - 1), written out."""
    scaled = np.floor(normalised * DEPTH_SCALE + 0.5)
    ints = np.clip(scaled, 0, 2**24 - 1).astype(np.uint32)
    rgb = np.zeros(ints.shape + (3,), np.uint8)
    rgb[..., 0] = ints // 65536
    rgb[..., 1] = (ints // 256) % 256
    rgb[..., 2] = ints % 256
    return rgb


def arm_data(observation, rng, t, side):
    q = np.linspace(-0.5, 0.5, 7) + 0.05 * t + (0.1 if side == "left" else -0.1)
    r = rotation_z(0.1 * t)
    pose = np.concatenate([[0.3 + 0.01 * t, 0.2 if side == "left" else -0.2, 1.0], quaternion_xyzw(r)])
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = r, pose[:3]
    opening = 0.04 if t < 3 else 0.01
    return observation.UnimanualObservationData(
        joint_velocities=rng.normal(0, 0.1, 7),
        joint_positions=q,
        joint_forces=rng.normal(0, 5.0, 7),
        gripper_open=1.0 if t < 3 else 0.0,
        gripper_pose=pose,
        gripper_matrix=matrix,
        gripper_joint_positions=np.array([opening, opening]),
        gripper_touch_forces=rng.normal(0, 1.0, 6),
        ignore_collisions=np.array(1.0),
    )


def make_episode(observation, demo, rng, steps, size):
    """The Demo and the images of each step (dict camera -> (rgb, depth metres, near, far))."""
    observations, images = [], []
    for t in range(steps):
        left = arm_data(observation, rng, t, "left")
        right = arm_data(observation, rng, t, "right")
        misc = {}
        frames = {}
        for i, cam in enumerate(CAMERAS):
            if cam.startswith("wrist_"):
                arm = left if cam == "wrist_left" else right
                m = arm.gripper_matrix @ camera_matrix([0.0, 0.0, -0.05], [0.0, 0.0, 1.0])
            else:
                m = camera_matrix([1.2 * np.cos(i), 1.2 * np.sin(i), 1.6], [0.3, 0.0, 0.8])
            near, far = 0.01, 4.5 + 0.5 * i
            misc[f"{cam}_camera_extrinsics"] = m
            misc[f"{cam}_camera_intrinsics"] = intrinsics(size)
            misc[f"{cam}_camera_near"] = near
            misc[f"{cam}_camera_far"] = far
            yy, xx = np.mgrid[0:size, 0:size]
            depth = 0.8 + 0.02 * xx + 0.01 * yy + 0.05 * t + 0.1 * i
            depth[size // 4 : size // 2, size // 4 : size // 2] -= 0.3
            rgb = np.stack([(xx * 7 + t) % 256, (yy * 5 + i * 40) % 256, ((xx + yy) * 3) % 256], -1)
            mask = ((xx // 4 + yy // 4 + i) % 3 * 60).astype(np.uint8)
            frames[cam] = (rgb.astype(np.uint8), depth, near, far, mask)
        misc["variation_index"] = 0
        misc["right_executed_demo_joint_position_action"] = right.joint_positions + 0.01
        misc["left_executed_demo_joint_position_action"] = left.joint_positions + 0.01
        observations.append(
            observation.BimanualObservation(
                perception_data={},
                task_low_dim_state=rng.normal(0, 1, 4),
                misc=misc,
                right=right,
                left=left,
            )
        )
        images.append(frames)
    d = demo.Demo(observations, random_seed=np.random.RandomState(7).get_state())
    d.variation_number = 0
    return d, images


def write_images(episode_dir, images):
    for t, frames in enumerate(images):
        for cam, (rgb, depth, near, far, mask) in frames.items():
            for kind in ("rgb", "depth", "mask"):
                os.makedirs(os.path.join(episode_dir, f"{cam}_{kind}"), exist_ok=True)
            Image.fromarray(rgb).save(os.path.join(episode_dir, f"{cam}_rgb", f"rgb_{t:04d}.png"))
            normalised = (depth - near) / (far - near)
            Image.fromarray(encode_depth(normalised)).save(
                os.path.join(episode_dir, f"{cam}_depth", f"depth_{t:04d}.png")
            )
            Image.fromarray(mask).save(os.path.join(episode_dir, f"{cam}_mask", f"mask_{t:04d}.png"))


def plain(value):
    """A pickled value as JSON: arrays as {dtype, shape, values}, objects as their state."""
    if isinstance(value, np.ndarray):
        return {"dtype": str(value.dtype), "shape": list(value.shape), "values": value.ravel().tolist()}
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, "__dict__"):
        return {"__class__": f"{type(value).__module__}.{type(value).__name__}", **plain(vars(value))}
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out", nargs="?")
    p.add_argument("--dump")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--size", type=int, default=32)
    p.add_argument("--protocol", type=int, default=pickle.DEFAULT_PROTOCOL)
    p.add_argument("--legacy-numpy", action="store_true")
    p.add_argument("--expected")
    a = p.parse_args()
    demo, observation = define_classes()
    if a.dump:
        with open(a.dump, "rb") as f:
            record = pickle.load(f)
        assert isinstance(record, demo.Demo), type(record)
        assert all(isinstance(o, observation.BimanualObservation) for o in record._observations)
        json.dump(plain(record), sys.stdout)
        return
    if not a.out:
        p.error("OUT is required unless --dump is given")
    rng = np.random.default_rng(0)
    episodes_dir = os.path.join(a.out, "bimanual_lift_tray", "all_variations", "episodes")
    expected = {}
    for n in range(a.episodes):
        d, images = make_episode(observation, demo, rng, a.steps, a.size)
        episode_dir = os.path.join(episodes_dir, f"episode{n}")
        os.makedirs(episode_dir, exist_ok=True)
        write_images(episode_dir, images)
        dump(d, os.path.join(episode_dir, "low_dim_obs.pkl"), a.protocol, a.legacy_numpy)
        descriptions = ["lift the tray", "pick up the tray with both hands"]
        dump(descriptions, os.path.join(episode_dir, "variation_descriptions.pkl"), a.protocol, a.legacy_numpy)
        dump(0, os.path.join(episode_dir, "variation_number.pkl"), a.protocol, a.legacy_numpy)
        expected[f"episode{n}"] = {
            "demo": plain(d),
            "descriptions": descriptions,
            "depth": {cam: frame[1].ravel().tolist() for cam, frame in images[0].items()},
        }
    if a.expected:
        with open(a.expected, "w") as f:
            json.dump(expected, f)


if __name__ == "__main__":
    main()

"""`ropa demo-data` output read by the independent `mcap-ros2-support` reader: topics, message
types, counts, image sizes and encodings, joint names, the truth sidecar and the scene record;
`render-truth` writes a PNG and a float32 `.npy` that NumPy loads.

The ropa binary comes from $ROPA_BIN (the Makefile sets it), else target/debug/ropa.
"""
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

ROOT = Path(__file__).resolve().parent.parent.parent
STEPS, SIZE = 60, 32
CAMERAS = ["front", "left", "right", "top"]
UR5 = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
       "wrist_2_joint", "wrist_3_joint"]


def ropa_bin() -> str:
    path = os.environ.get("ROPA_BIN") or str(ROOT / "target" / "debug" / "ropa")
    if not Path(path).exists():
        pytest.skip(f"ropa binary {path} not built")
    return path


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    subprocess.run([ropa_bin(), "demo-data", "--out", str(out), "--episodes", "1", "--steps",
                    str(STEPS), "--cameras", "4", "--size", str(SIZE), "--seed", "3"], check=True)
    return out


def test_topics_counts_and_sizes(demo):
    path = demo / "episode_0000.mcap"
    counts, names = {}, None
    for m in read_ros2_messages(str(path)):
        topic = m.channel.topic
        counts[topic] = counts.get(topic, 0) + 1
        msg = m.ros_msg
        if topic.endswith("/color/image_raw"):
            assert (msg.width, msg.height, msg.encoding) == (SIZE, SIZE, "rgb8")
            assert len(msg.data) == SIZE * SIZE * 3
        elif topic.endswith("/aligned_depth_to_color/image_raw"):
            assert (msg.width, msg.height, msg.encoding) == (SIZE, SIZE, "16UC1")
        elif topic == "/joint_states":
            names = list(msg.name)
            assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 14
    expected = [f"{s}_{j}" for s in ("left", "right") for j in UR5 + ["robotiq_opening_joint"]]
    assert names == expected
    for cam in CAMERAS:
        for t in (f"/{cam}/color/image_raw", f"/{cam}/aligned_depth_to_color/image_raw",
                  f"/{cam}/color/camera_info"):
            assert counts[t] == STEPS, t
    for t in ("/joint_states", "/left/joint_commands", "/right/joint_commands"):
        assert counts[t] == STEPS, t
    assert counts["/tf_static"] == 1

    with open(path, "rb") as f:
        reader = make_reader(f)
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    scene = json.loads(records["ropa.scene"]["scene"])
    assert len(scene["steps"]) == STEPS
    assert [c["name"] for c in scene["cameras"]] == CAMERAS


def test_truth_sidecar(demo):
    truth = json.loads((demo / "episode_0000.truth.json").read_text())
    assert len(truth["contact"]["left"]) == len(truth["contact"]["right"]) == STEPS
    assert set(truth["contact"]["left"]) == {0, 1}
    assert truth["phase"][0] == "approach" and truth["phase"][-1] == "retreat"
    assert len(truth["object_poses"]) == STEPS and len(truth["object_poses"][0]) == 7


def test_render_truth_png_and_npy(demo, tmp_path):
    path = demo / "episode_0000.mcap"
    q = {}
    for m in read_ros2_messages(str(path), topics=["/joint_states"]):
        q = dict(zip(m.ros_msg.name, m.ros_msg.position))
        break
    ql = ",".join(str(q[f"left_{j}"]) for j in UR5)
    qr = ",".join(str(q[f"right_{j}"]) for j in UR5)
    png, npy = tmp_path / "t.png", tmp_path / "t.npy"
    subprocess.run([ropa_bin(), "demo-data", "render-truth", "--episode", str(path), "--step", "0",
                    "--q-left", ql, "--q-right", qr, "--out", str(png), "--depth", str(npy)],
                   check=True)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    depth = np.load(npy)
    assert depth.dtype == np.float32 and depth.shape == (SIZE, SIZE * len(CAMERAS))
    # the recorded front depth (mm) agrees with the re-rendered one (m)
    for m in read_ros2_messages(str(path), topics=["/front/aligned_depth_to_color/image_raw"]):
        mm = np.frombuffer(m.ros_msg.data, np.uint16).reshape(SIZE, SIZE).astype(np.float64)
        break
    front = depth[:, :SIZE].astype(np.float64)
    valid = mm > 0
    assert np.all(np.isnan(front[~valid]))
    assert np.max(np.abs(front[valid] * 1000.0 - mm[valid])) <= 0.51

"""A ropa twin episode (``ropa demo-data``) written as a PerAct2 episode folder by Python's own tools.

    python twin_as_peract2.py TWIN.mcap TASK.toml OUT/<task>/all_variations/episodes/episode0 [--protocol 4]
    python twin_as_peract2.py --check-poses EPISODE_DIR TASK.toml

``--check-poses`` unpickles an episode's record (ropa's output, say) into PerAct2's classes and prints,
as JSON, the largest disagreement over all steps and arms between the recorded ``gripper_pose`` /
``gripper_matrix`` and Pinocchio's world_from_tcp at the recorded joint positions and fingers.

The MCAP is read with the ``mcap_ros2`` reference reader; the folder is written as PerAct2's dataset
generator writes one (see ``make_peract2_episodes.py``, whose PerAct2 classes this uses): per step both
arms' joint positions, velocities and forces (the recorded efforts), the executed joint-position
action (the recorded command), ``gripper_open`` and the two finger positions in the Franka hand's
units (one finger's travel, 0.04 m open, scaled from the 2F-85 opening the twin records), and
``gripper_pose`` / ``gripper_matrix`` = world_from_tcp by Pinocchio's forward kinematics of the
task's URDF at the task's bases. Each camera becomes PyRep's camera: extrinsics = world_from_optical
· diag(-1, -1, 1), intrinsics with negative focal lengths, near 0.01 m and far - near = 2^24 - 1 µm,
so the 24-bit depth code counts micrometres beyond near (the twin's millimetres exactly) and the
twin's missing returns (0 mm) are the far code; RGB and depth PNGs through Pillow, masks all zero.
"""

import argparse
import json
import os
import pickle
import sys
import tomllib

import numpy as np
from mcap_ros2.reader import read_ros2_messages
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from make_peract2_episodes import DEPTH_SCALE, define_classes, encode_depth  # noqa: E402

NEAR_M = 0.01
RANGE_M = DEPTH_SCALE * 1e-6
FINGER_OPEN_M = 0.04
OPENING_OPEN_M = 0.085


def rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion_xyzw(r):
    """The unit quaternion [x, y, z, w] of a rotation matrix, from its largest component (exact near
    half turns too)."""
    t = np.trace(r)
    candidates = [1 + t, 1 + 2 * r[0, 0] - t, 1 + 2 * r[1, 1] - t, 1 + 2 * r[2, 2] - t]
    i = int(np.argmax(candidates))
    s = 2.0 * np.sqrt(candidates[i])
    if i == 0:
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif i == 1:
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif i == 2:
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def quaternion_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class Arm:
    """One arm of the task: its Pinocchio model, base and the episode's joint names."""

    def __init__(self, task_path, task, side):
        import pinocchio as pin

        rig = task["rig"][side]
        urdf = os.path.join(os.path.dirname(task_path), rig["urdf"])
        self.model = pin.buildModelFromUrdf(urdf)
        self.data = self.model.createData()
        self.tcp = self.model.getFrameId(rig.get("tcp", "tcp"))
        base = rig["world_from_base"]
        self.world_from_base = np.eye(4)
        self.world_from_base[:3, :3] = rpy_matrix(*base["rpy"])
        self.world_from_base[:3, 3] = base["xyz"]
        self.joints = task["episode"][f"{side}_joints"]
        self.gripper = task["episode"][f"{side}_gripper_joint"]
        self.prefix = rig.get("joint_prefix", "")

    def world_from_tcp(self, named):
        """named: episode joint name -> position (arm joints and gripper)."""
        import pinocchio as pin

        q = pin.neutral(self.model)
        for j in range(1, self.model.njoints):
            name = self.prefix + self.model.names[j]
            if name in named:
                q[self.model.joints[j].idx_q] = named[name]
        pin.framesForwardKinematics(self.model, self.data, q)
        m = np.eye(4)
        m[:3, :3] = self.data.oMf[self.tcp].rotation
        m[:3, 3] = self.data.oMf[self.tcp].translation
        return self.world_from_base @ m


def read_twin(path, task):
    """Per step (keyed by log time) the messages of each topic."""
    steps = {}
    tf = {}
    goal = None
    for m in read_ros2_messages(path):
        topic = m.channel.topic
        if topic == "/tf_static":
            for tr in m.ros_msg.transforms:
                tf[tr.child_frame_id] = tr
            continue
        if topic == task["episode"]["topics"].get("goal", "/language_goal"):
            goal = m.ros_msg.data
            continue
        steps.setdefault(m.log_time_ns, {})[topic] = m.ros_msg
    return [steps[t] for t in sorted(steps)], tf, goal


def wrist_mount():
    """The wrist_left camera's pose in the left TCP frame (RLBench's axes): 5 cm along y, 8 cm back
    along z, turned 0.3 rad about x."""
    c, s = np.cos(0.3), np.sin(0.3)
    return np.array([[1, 0, 0, 0.0], [0, c, -s, 0.05], [0, s, c, -0.08], [0, 0, 0, 1]])


def check_poses(episode_dir, task_path, task, arms):
    """The worst disagreement, over every step, of the record's gripper poses (and the wrist_left
    camera's extrinsics, when recorded: ``wrist_matrix``) with Pinocchio's forward kinematics of
    the record's own joints."""
    with open(os.path.join(episode_dir, "low_dim_obs.pkl"), "rb") as f:
        record = pickle.load(f)
    worst = {"position_m": 0.0, "rotation_rad": 0.0, "matrix": 0.0, "steps": len(record._observations)}
    for o in record._observations:
        for side, arm in arms.items():
            data = getattr(o, side)
            named = dict(zip(arm.joints, data.joint_positions))
            named[arm.gripper] = data.gripper_joint_positions[0] / FINGER_OPEN_M * OPENING_OPEN_M
            fk = arm.world_from_tcp(named)
            pose = np.asarray(data.gripper_pose)
            r = quaternion_matrix(pose[3:] / np.linalg.norm(pose[3:]))
            d = r.T @ fk[:3, :3]
            axis = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]])
            angle = np.arctan2(np.linalg.norm(axis), np.trace(d) - 1)
            worst["position_m"] = max(worst["position_m"], float(np.linalg.norm(pose[:3] - fk[:3, 3])))
            worst["rotation_rad"] = max(worst["rotation_rad"], float(angle))
            worst["matrix"] = max(worst["matrix"], float(np.abs(np.asarray(data.gripper_matrix) - fk).max()))
            if side == "left" and "wrist_left_camera_extrinsics" in o.misc:
                e = np.asarray(o.misc["wrist_left_camera_extrinsics"])
                w = float(np.abs(e - fk @ wrist_mount()).max())
                worst["wrist_matrix"] = max(worst.get("wrist_matrix", 0.0), w)
    json.dump(worst, sys.stdout)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mcap", nargs="?")
    p.add_argument("task")
    p.add_argument("out", nargs="?")
    p.add_argument("--protocol", type=int, default=4)
    p.add_argument("--check-poses", metavar="EPISODE_DIR")
    p.add_argument(
        "--wrist-camera",
        action="store_true",
        help="also record a wrist_left camera mounted on the left TCP (blank frames)",
    )
    p.add_argument(
        "--tip-offset",
        default="0,0,0",
        help="x,y,z (m): record gripper poses at this point of the TCP frame instead of the TCP",
    )
    a = p.parse_args()
    with open(a.task, "rb") as f:
        task = tomllib.load(f)
    demo_module, observation = define_classes()
    arms = {side: Arm(a.task, task, side) for side in ("left", "right")}
    if a.check_poses:
        check_poses(a.check_poses, a.task, task, arms)
        return
    if not (a.mcap and a.out):
        p.error("TWIN.mcap and OUT are required unless --check-poses is given")
    steps, tf, goal = read_twin(a.mcap, task)
    tip_from_tcp = np.eye(4)
    tip_from_tcp[:3, 3] = [float(x) for x in a.tip_offset.split(",")]
    topics = task["episode"]["topics"]
    cameras = task["episode"]["cameras"]
    os.makedirs(a.out, exist_ok=True)
    observations = []
    for t, msgs in enumerate(steps):
        arm_data = {}
        misc = {"variation_index": 0}
        for side, arm in arms.items():
            state = msgs[topics[f"{side}_joint_states"]]
            index = {n: i for i, n in enumerate(state.name)}
            rows = [index[n] for n in arm.joints]
            named = {n: state.position[i] for n, i in index.items()}
            if side == "left":
                named_left = named
            opening = named[arm.gripper]
            finger = opening / OPENING_OPEN_M * FINGER_OPEN_M
            command = msgs[topics[f"{side}_action"]]
            cmd = {n: v for n, v in zip(command.name, command.position)}
            pose = arm.world_from_tcp(named) @ tip_from_tcp
            arm_data[side] = observation.UnimanualObservationData(
                joint_velocities=np.array([state.velocity[i] for i in rows]),
                joint_positions=np.array([state.position[i] for i in rows]),
                joint_forces=np.array([state.effort[i] for i in rows]),
                gripper_open=cmd[arm.gripper] / OPENING_OPEN_M,
                gripper_pose=np.concatenate([pose[:3, 3], quaternion_xyzw(pose[:3, :3])]),
                gripper_matrix=pose,
                gripper_joint_positions=np.array([finger, finger]),
                gripper_touch_forces=np.zeros(6),
                ignore_collisions=np.array(1.0),
            )
            misc[f"{side}_executed_demo_joint_position_action"] = np.array([cmd[n] for n in arm.joints])
        for cam in cameras:
            name = cam["name"]
            info = msgs[cam["camera_info"]]
            k = np.array(info.k, float).reshape(3, 3)
            k[0, 0], k[1, 1] = -k[0, 0], -k[1, 1]
            tr = tf[cam["optical_frame"]].transform
            world_from_optical = np.eye(4)
            world_from_optical[:3, :3] = quaternion_matrix(
                [tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w]
            )
            world_from_optical[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
            misc[f"{name}_camera_extrinsics"] = world_from_optical @ np.diag([-1.0, -1.0, 1.0, 1.0])
            misc[f"{name}_camera_intrinsics"] = k
            misc[f"{name}_camera_near"] = NEAR_M
            misc[f"{name}_camera_far"] = NEAR_M + RANGE_M
            image = msgs[cam["image"]]
            assert image.encoding == "rgb8", image.encoding
            rgb = np.frombuffer(bytes(image.data), np.uint8).reshape(image.height, image.step)
            rgb = rgb[:, : image.width * 3].reshape(image.height, image.width, 3)
            depth = msgs[cam["depth"]]
            assert depth.encoding == "16UC1", depth.encoding
            order = ">u2" if depth.is_bigendian else "<u2"
            mm = np.frombuffer(bytes(depth.data), order).reshape(depth.height, depth.step // 2)[:, : depth.width]
            for kind in ("rgb", "depth", "mask"):
                os.makedirs(os.path.join(a.out, f"{name}_{kind}"), exist_ok=True)
            Image.fromarray(rgb).save(os.path.join(a.out, f"{name}_rgb", f"rgb_{t:04d}.png"))
            metres = mm.astype(np.float64) * 1e-3
            # 0 mm (no return) as the far code, which RLBench writes where nothing is within the clip range
            normalised = np.where(mm > 0, (metres - NEAR_M) / RANGE_M, 1.0)
            Image.fromarray(encode_depth(normalised)).save(os.path.join(a.out, f"{name}_depth", f"depth_{t:04d}.png"))
            Image.fromarray(np.zeros((image.height, image.width), np.uint8)).save(
                os.path.join(a.out, f"{name}_mask", f"mask_{t:04d}.png")
            )
        if a.wrist_camera:
            misc["wrist_left_camera_extrinsics"] = arms["left"].world_from_tcp(named_left) @ wrist_mount()
            misc["wrist_left_camera_intrinsics"] = k
            misc["wrist_left_camera_near"] = NEAR_M
            misc["wrist_left_camera_far"] = NEAR_M + RANGE_M
            blank = np.zeros((image.height, image.width, 3), np.uint8)
            for kind in ("rgb", "depth", "mask"):
                os.makedirs(os.path.join(a.out, f"wrist_left_{kind}"), exist_ok=True)
                frame = blank[..., 0] if kind == "mask" else blank
                Image.fromarray(frame).save(os.path.join(a.out, f"wrist_left_{kind}", f"{kind}_{t:04d}.png"))
        observations.append(
            observation.BimanualObservation(
                perception_data={},
                task_low_dim_state=np.zeros(0),
                misc=misc,
                right=arm_data["right"],
                left=arm_data["left"],
            )
        )
    d = demo_module.Demo(observations, random_seed=None)
    d.variation_number = 0
    for name, obj in [
        ("low_dim_obs.pkl", d),
        ("variation_descriptions.pkl", [goal or ""]),
        ("variation_number.pkl", 0),
    ]:
        with open(os.path.join(a.out, name), "wb") as f:
            pickle.dump(obj, f, protocol=a.protocol)


if __name__ == "__main__":
    main()

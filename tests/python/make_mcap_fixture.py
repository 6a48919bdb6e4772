#!/usr/bin/env python3
"""Write the small ROS 2 MCAP fixture that ropa's reader is checked against, with the independent
`mcap-ros2-support` writer (message definitions below are written here, not taken from ropa).

Usage: make_mcap_fixture.py OUT.mcap

Content (all values are closed-form so the Rust test recomputes them; see tests/episode_fixture.rs):
  * t0 = 1_700_000_000 s; 10 camera frames at 10 Hz: t_k = t0 + k * 100 ms.
  * /front/color/image_raw: sensor_msgs/Image rgb8 32x24, step 100 (4 padding bytes 0xEE per row),
    pixel (x, y, c) = (7 * x + 11 * y + 50 * c + 3 * k) % 256.
  * /front/aligned_depth_to_color/image_raw: 16UC1 32x24, step 64, little-endian,
    value (x, y) = 0 if (x + y + k) % 9 == 0 else 400 + 10 * x + 100 * y + k (millimetres).
  * /front/color/camera_info: one per frame, fx 500.5 fy 501.25 cx 16.25 cy 12.5, plumb_bob
    d = [0.1, -0.05, 0.001, 0.002, 0.0].
  * /joint_states: both arms in one message at 50 Hz, t = t0 + j * 20 ms - 3 ms (j = 0..50), names
    right arm, right gripper, left arm, left gripper; for joint i of arm a (a = 0 left, 1 right):
    position = 0.01 * j + 0.1 * i + a, velocity = 0.001 * j - 0.01 * i, effort = 2 * i + 0.5 * j - a;
    gripper position = 0.02 * j + 0.3 * a.
  * /left/joint_commands: names empty, positions = arm targets then gripper, at t_k + 1 ms:
    target i = 0.5 + 0.1 * i + 0.01 * k, gripper = 0.04 * k.
  * /right/joint_commands: names right joints + right gripper, at t_k + 2 ms:
    target i = -0.5 - 0.1 * i - 0.01 * k, gripper = 0.05 * k.
  * /tf_static at t0: world -> base_link (translation [0.1, 0.2, 0.3], 90 deg about z),
    base_link -> front_link ([0.5, 0.0, 1.0], identity),
    front_link -> front_color_optical_frame ([0, 0, 0], [-0.5, 0.5, -0.5, 0.5] x y z w).
  * /language_goal: std_msgs/String "fold the towel" at t0.
"""
import math
import sys

from mcap_ros2.writer import Writer

HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
TIME = "int32 sec\nuint32 nanosec\n"
SEP = "=" * 80 + "\n"


def with_header(text: str) -> str:
    return (
        text
        + SEP
        + "MSG: std_msgs/Header\n"
        + HEADER
        + SEP
        + "MSG: builtin_interfaces/Time\n"
        + TIME
    )


IMAGE = with_header(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n"
)
CAMERA_INFO = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
    "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
    "uint32 binning_y\nRegionOfInterest roi\n"
    + SEP
    + "MSG: sensor_msgs/RegionOfInterest\n"
    + "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    + SEP
    + "MSG: std_msgs/Header\n"
    + HEADER
    + SEP
    + "MSG: builtin_interfaces/Time\n"
    + TIME
)
JOINT_STATE = with_header(
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort\n"
)
TF_MESSAGE = (
    "geometry_msgs/TransformStamped[] transforms\n"
    + SEP
    + "MSG: geometry_msgs/TransformStamped\n"
    + "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    + SEP
    + "MSG: geometry_msgs/Transform\n"
    + "Vector3 translation\nQuaternion rotation\n"
    + SEP
    + "MSG: geometry_msgs/Quaternion\n"
    + "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    + SEP
    + "MSG: geometry_msgs/Vector3\n"
    + "float64 x\nfloat64 y\nfloat64 z\n"
    + SEP
    + "MSG: std_msgs/Header\n"
    + HEADER
    + SEP
    + "MSG: builtin_interfaces/Time\n"
    + TIME
)
STRING = "string data\n"

T0 = 1_700_000_000 * 10**9
MS = 10**6
W, H = 32, 24
UR5 = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
]
ARMS = ["left", "right"]


def joints(arm: str) -> list:
    return [f"{arm}_{j}" for j in UR5]


def header(t: int, frame: str = "") -> dict:
    return {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": frame}


def rgb(k: int) -> bytes:
    out = bytearray()
    for y in range(H):
        for x in range(W):
            for c in range(3):
                out.append((7 * x + 11 * y + 50 * c + 3 * k) % 256)
        out += b"\xee" * 4
    return bytes(out)


def depth(k: int) -> bytes:
    out = bytearray()
    for y in range(H):
        for x in range(W):
            v = 0 if (x + y + k) % 9 == 0 else 400 + 10 * x + 100 * y + k
            out += v.to_bytes(2, "little")
    return bytes(out)


def main(path: str) -> None:
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=64 * 1024)
        s_img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
        s_js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE)
        s_str = w.register_msgdef("std_msgs/msg/String", STRING)

        events = []  # (time, order, topic, schema, message)

        def tf(parent, child, t, q):
            return {
                "header": header(T0, parent),
                "child_frame_id": child,
                "transform": {
                    "translation": dict(zip("xyz", t)),
                    "rotation": dict(zip("xyzw", q)),
                },
            }

        s = math.sqrt(0.5)
        events.append(
            (
                T0,
                0,
                "/tf_static",
                s_tf,
                {
                    "transforms": [
                        tf("world", "base_link", [0.1, 0.2, 0.3], [0.0, 0.0, s, s]),
                        tf("base_link", "front_link", [0.5, 0.0, 1.0], [0, 0, 0, 1.0]),
                        tf(
                            "front_link",
                            "front_color_optical_frame",
                            [0.0, 0.0, 0.0],
                            [-0.5, 0.5, -0.5, 0.5],
                        ),
                    ]
                },
            )
        )
        events.append((T0, 1, "/language_goal", s_str, {"data": "fold the towel"}))
        for k in range(10):
            t = T0 + k * 100 * MS
            frame = "front_color_optical_frame"
            events.append(
                (
                    t,
                    2,
                    "/front/color/image_raw",
                    s_img,
                    {
                        "header": header(t, frame),
                        "height": H,
                        "width": W,
                        "encoding": "rgb8",
                        "is_bigendian": 0,
                        "step": 100,
                        "data": rgb(k),
                    },
                )
            )
            events.append(
                (
                    t,
                    3,
                    "/front/aligned_depth_to_color/image_raw",
                    s_img,
                    {
                        "header": header(t, frame),
                        "height": H,
                        "width": W,
                        "encoding": "16UC1",
                        "is_bigendian": 0,
                        "step": 2 * W,
                        "data": depth(k),
                    },
                )
            )
            events.append(
                (
                    t,
                    4,
                    "/front/color/camera_info",
                    s_info,
                    {
                        "header": header(t, frame),
                        "height": H,
                        "width": W,
                        "distortion_model": "plumb_bob",
                        "d": [0.1, -0.05, 0.001, 0.002, 0.0],
                        "k": [500.5, 0.0, 16.25, 0.0, 501.25, 12.5, 0.0, 0.0, 1.0],
                        "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                        "p": [500.5, 0, 16.25, 0, 0, 501.25, 12.5, 0, 0, 0, 1.0, 0],
                        "binning_x": 0,
                        "binning_y": 0,
                        "roi": {
                            "x_offset": 0,
                            "y_offset": 0,
                            "height": 0,
                            "width": 0,
                            "do_rectify": False,
                        },
                    },
                )
            )
            events.append(
                (
                    t + 1 * MS,
                    5,
                    "/left/joint_commands",
                    s_js,
                    {
                        "header": header(t + MS),
                        "name": [],
                        "position": [0.5 + 0.1 * i + 0.01 * k for i in range(6)] + [0.04 * k],
                        "velocity": [],
                        "effort": [],
                    },
                )
            )
            events.append(
                (
                    t + 2 * MS,
                    6,
                    "/right/joint_commands",
                    s_js,
                    {
                        "header": header(t + 2 * MS),
                        "name": joints("right") + ["right_gripper_joint"],
                        "position": [-0.5 - 0.1 * i - 0.01 * k for i in range(6)] + [0.05 * k],
                        "velocity": [],
                        "effort": [],
                    },
                )
            )
        for j in range(51):
            t = T0 + j * 20 * MS - 3 * MS
            names, pos, vel, eff = [], [], [], []
            for a in (1, 0):
                arm = ARMS[a]
                names += joints(arm) + [f"{arm}_gripper_joint"]
                pos += [0.01 * j + 0.1 * i + a for i in range(6)] + [0.02 * j + 0.3 * a]
                vel += [0.001 * j - 0.01 * i for i in range(6)] + [0.0]
                eff += [2 * i + 0.5 * j - a for i in range(6)] + [0.0]
            events.append(
                (
                    t,
                    7,
                    "/joint_states",
                    s_js,
                    {
                        "header": header(t),
                        "name": names,
                        "position": pos,
                        "velocity": vel,
                        "effort": eff,
                    },
                )
            )
        events.sort(key=lambda e: (e[0], e[1]))
        seq = {}
        for t, _, topic, schema, msg in events:
            seq[topic] = seq.get(topic, 0) + 1
            w.write_message(topic, schema, msg, log_time=t, publish_time=t, sequence=seq[topic])
        w.finish()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: make_mcap_fixture.py OUT.mcap")
    main(sys.argv[1])

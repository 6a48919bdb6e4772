#!/usr/bin/env python3
"""Writes the Trossen/Interbotix ViperX 300 6DOF (vx300s, the ALOHA arm) URDFs shipped with ropa.

Run from anywhere:  python3 assets/robots/viperx300/generate.py  [--out DIR]
It (re)writes vx300s.urdf (arm + parallel gripper, with a `tcp` frame), vx300s_arm.urdf (the bare
6-DoF arm up to the gripper mount `ee_arm_link`) and vx300s_meshes.urdf (vx300s.urdf with mesh
visuals, below). A test checks that the committed files equal this script's output. Standard library
only.

Sources:
[IXD]  Interbotix interbotix_ros_manipulators, interbotix_xsarm_descriptions/urdf/vx300s.urdf.xacro
       (commit 41746ab1; aloha_vx300s.urdf.xacro carries the same numbers): joint origins and axes,
       position limits (waist/forearm_roll/wrist_rotate +-(pi - 1e-5); shoulder -106..72 deg, elbow
       -101..92 deg, wrist_angle -107..128 deg), efforts (10, 20, 15, 2, 5, 1 N m; fingers 5 N),
       velocities (pi rad/s; fingers 1 m/s), finger travel 0.021..0.057 m, and every link's mass,
       centre of mass and inertia tensor (with its inertial rpy) exactly as written there.
[TRD]  Trossen Robotics interbotix_xsarms_docs, specifications of the (ALOHA) ViperX-300 6DOF: product of
       exponentials M, whose translation (0.536494, 0, 0.42705) m is the ee_gripper_link at q = 0; gripper
       opening 42..116 mm (= 2 x 0.021 .. 2 x 0.058 m). Its firmware joint-limit table differs from
       [IXD] (shoulder -101..101 deg, wrist angle -107..130 deg); the description's limits are used here.

Differences from [IXD], on purpose:
- The gripper servo horn (`gripper`, a continuous joint carrying gripper_prop_link, 8 g) is FIXED here at
  0: its angle is a non-linear function of the finger position, and it moves no frame anyone targets.
- Interbotix's placeholder inertials of the frame-only links ee_arm_link, fingers_link, ee_gripper_link
  (1 g with 1e-4 kg m^2, more than the wrist's whole inertia) are dropped: those links are massless here.
- The bare arm keeps wrist_rotate and gripper_link (the wrist-rotate body) so that it has 6 DoF; [IXD]
  drops them together with the gripper.
- Link names lose the `<robot_name>/` prefix (base_link, shoulder_link, ...).

Gripper convention: the model's gripper value is ONE FINGER's position, the independent prismatic joint
`left_finger` (0.021 m closed .. 0.057 m open, measured from the gripper centre line along y of
fingers_link; the width between the fingers is twice it), as in [IXD] and ALOHA's recorded puppet
finger positions; `right_finger` mimics it with multiplier -1 (its value is negative, as in [IXD]).
`tcp` coincides with Interbotix's end-effector frame `ee_gripper_link`, between the fingertips,
x = approach, y = finger motion.
Visuals are rough cylinders from each joint to the next (for URDF viewers; ropa draws skeletons).

It also writes vx300s_meshes.urdf: vx300s.urdf with the same links, joints and inertials, whose visuals
are the ALOHA simulation's meshes, meshes/*.stl, vendored unchanged from huggingface/gym-aloha
(gym_aloha/assets, Apache-2.0; meshes/SOURCES.md) and placed exactly as that simulation's MJCF places
them (meshes/vx300s_left.xml, vendored beside them): each mesh's pos and quat (or euler, MuJoCo's
default intrinsic x-y-z sequence, radians) in its MJCF body, whose frame is the link frame of the same
name here (body offsets equal the joint origins above; the gripper bar mesh, on the MJCF gripper_link,
goes to gripper_bar_link, EE_ARM_X further along x), STL in millimetres (scale 0.001), colour MuJoCo's
default geom rgba (the MJCF sets none). tests/python/test_robot_meshes.py checks every vertex against
MuJoCo's compiled model of that MJCF.
"""
import argparse
import math
import pathlib

PI = math.pi
HERE = pathlib.Path(__file__).resolve().parent
PI_OFFSET = 0.00001

# [IXD] name, parent, child, xyz, axis, lower, upper, effort (velocity pi for all)
ARM_JOINTS = [
    ("waist", "base_link", "shoulder_link", (0, 0, 0.079), (0, 0, 1), -PI + PI_OFFSET, PI - PI_OFFSET, 10.0),
    ("shoulder", "shoulder_link", "upper_arm_link", (0, 0, 0.04805), (0, 1, 0), math.radians(-106), math.radians(72), 20.0),
    ("elbow", "upper_arm_link", "upper_forearm_link", (0.05955, 0, 0.3), (0, 1, 0), math.radians(-101), math.radians(92), 15.0),
    ("forearm_roll", "upper_forearm_link", "lower_forearm_link", (0.2, 0, 0), (1, 0, 0), -PI + PI_OFFSET, PI - PI_OFFSET, 2.0),
    ("wrist_angle", "lower_forearm_link", "wrist_link", (0.1, 0, 0), (0, 1, 0), math.radians(-107), math.radians(128), 5.0),
    ("wrist_rotate", "wrist_link", "gripper_link", (0.069744, 0, 0), (1, 0, 0), -PI + PI_OFFSET, PI - PI_OFFSET, 1.0),
]
VELOCITY = PI
EE_ARM_X = 0.042825  # gripper_link -> ee_arm_link
PROP_X = 0.005675  # ee_arm_link -> gripper_prop_link
EE_BAR_X = 0.025875  # gripper_bar_link -> fingers_link
EE_GRIPPER_X = 0.0385  # fingers_link -> ee_gripper_link
FINGER_LOWER, FINGER_UPPER = 0.021, 0.057
FINGER_EFFORT, FINGER_VELOCITY = 5.0, 1.0

# [IXD] link: mass (kg), centre of mass xyz (m), inertial rpy, (ixx, ixy, ixz, iyy, iyz, izz) (kg m^2)
INERTIALS = {
    "base_link": (0.969034, (-0.0534774, -0.000562575, 0.0205961), (0, 0, PI / 2),
                  (0.006024, 4.713e-05, 3.851e-06, 0.0017, -8.415e-05, 0.007162)),
    "shoulder_link": (0.798614, (0.000259233, -3.3552e-06, 0.0116129), (0, 0, PI / 2),
                      (0.0009388, -1e-09, -1.91e-08, 0.001138, 5.9568e-06, 0.001201)),
    "upper_arm_link": (0.792592, (0.0206949, 4e-10, 0.226459), (0, 0, PI / 2),
                       (0.008925, 0.0, 0.0, 0.008937, 0.001201, 0.0009357)),
    "upper_forearm_link": (0.322228, (0.105723, 0.0, 0.0), (0, 0, 0),
                           (0.0001524, -1.883e-05, -8.4064e-06, 0.001342, 1.2564e-06, 0.001441)),
    "lower_forearm_link": (0.414823, (0.0513477, 0.00680462, 0.0), (PI, 0, 0),
                           (0.0001753, -8.528e-05, 0.0, 0.0005269, 0.0, 0.0005911)),
    "wrist_link": (0.115395, (0.046743, -7.6652e-06, 0.010565), (0, 0, PI / 2),
                   (4.631e-05, 1.95e-08, 2.3e-09, 4.514e-05, 4.2002e-06, 5.27e-05)),
    "gripper_link": (0.097666, (0.023001, 0.0, 0.011523), (0, 0, PI / 2),
                     (3.268e-05, 0.0, 0.0, 2.436e-05, 2.785e-07, 2.119e-05)),
    "gripper_prop_link": (0.008009, (0.002378, 2.85e-08, 0.0), (0, 0, PI / 2),
                          (2.0386e-06, 0.0, 6.559e-07, 4.2979e-06, 0.0, 2.3796e-06)),
    "gripper_bar_link": (0.150986, (0.006794, -4.272e-07, -0.000776), (0, 0, PI / 2),
                         (7.895e-05, -1.2e-09, 1.341e-07, 0.0003283, 1.7465e-06, 0.0003095)),
    "left_finger_link": (0.034796, (0.017344, -0.0060692, 0.0), (PI, PI, PI / 2),
                         (2.433e-05, -2.4004e-06, 0.0, 1.255e-05, 0.0, 1.417e-05)),
    "right_finger_link": (0.034796, (0.017344, 0.0060692, 0.0), (0, PI, PI / 2),
                          (2.433e-05, 2.4001e-06, 0.0, 1.255e-05, 0.0, 1.417e-05)),
}


# [ALOHA] gym-aloha vx300s_left.xml: link, mesh file, MJCF body's offset from that link's frame,
# geom pos in the MJCF body, ("quat", w x y z) or ("euler", x y z intrinsic, rad)
QUARTER_Z = ("quat", (0.707107, 0, 0, 0.707107))
MESHES = [
    ("base_link", "vx300s_1_base.stl", (0, 0, 0), (0, 0, 0), QUARTER_Z),
    ("shoulder_link", "vx300s_2_shoulder.stl", (0, 0, 0), (0, 0, -0.003), QUARTER_Z),
    ("upper_arm_link", "vx300s_3_upper_arm.stl", (0, 0, 0), (0, 0, 0), QUARTER_Z),
    ("upper_forearm_link", "vx300s_4_upper_forearm.stl", (0, 0, 0), (0, 0, 0), ("quat", (1, 0, 0, 0))),
    ("lower_forearm_link", "vx300s_5_lower_forearm.stl", (0, 0, 0), (0, 0, 0), ("quat", (0, 1, 0, 0))),
    ("wrist_link", "vx300s_6_wrist.stl", (0, 0, 0), (0, 0, 0), QUARTER_Z),
    ("gripper_link", "vx300s_7_gripper.stl", (0, 0, 0), (-0.02, 0, 0), QUARTER_Z),
    ("gripper_bar_link", "vx300s_9_gripper_bar.stl", (-EE_ARM_X, 0, 0), (-0.020175, 0, 0), QUARTER_Z),
    ("gripper_prop_link", "vx300s_8_gripper_prop.stl", (0, 0, 0), (-0.0685, 0, 0), QUARTER_Z),
    ("left_finger_link", "vx300s_10_custom_finger_left.stl", (0, 0, 0), (0.005, -0.052, 0), ("euler", (3.14, 1.57, 0))),
    ("right_finger_link", "vx300s_10_custom_finger_right.stl", (0, 0, 0), (0.005, 0.052, 0), ("euler", (3.14, 1.57, 0))),
]
MESH_SCALE = 0.001  # [ALOHA] vx300s_dependencies.xml: the STL files are in millimetres
MESH_RGBA = (0.5, 0.5, 0.5, 1.0)  # MuJoCo's default geom rgba: what the ALOHA scene draws


def mat_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def quat_matrix(w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def axis_matrix(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = [[1.0 if r == k else 0.0 for k in range(3)] for r in range(3)]
    m[i][i], m[i][j], m[j][i], m[j][j] = c, -s, s, c
    return m


def snap(angle):
    """An angle within 1e-9 of a multiple of pi/2 is that multiple (normalised 0.707107 quaternions)."""
    quarter = round(angle / (PI / 2))
    return quarter * (PI / 2) + 0.0 if abs(angle - quarter * (PI / 2)) < 1e-9 else angle


def urdf_rpy(rotation):
    """URDF rpy (fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll)) of an MJCF quat or euler."""
    kind, v = rotation
    if kind == "quat":
        m = quat_matrix(*v)
    else:  # MuJoCo's default eulerseq "xyz": intrinsic, R = Rx(a) Ry(b) Rz(c)
        m = mat_mul(mat_mul(axis_matrix(0, v[0]), axis_matrix(1, v[1])), axis_matrix(2, v[2]))
    pitch = math.atan2(-m[2][0], math.hypot(m[0][0], m[1][0]))
    return tuple(snap(a) for a in (math.atan2(m[2][1], m[2][2]), pitch, math.atan2(m[1][0], m[0][0])))


def mesh_visuals(name):
    out = []
    for link_name, file, body, pos, rotation in MESHES:
        if link_name == name:
            xyz = [round(b + p, 12) + 0.0 for b, p in zip(body, pos)]
            out.append(
                f'    <visual>\n      <origin xyz="{fmt(xyz)}" rpy="{fmt(urdf_rpy(rotation))}"/>\n'
                f'      <geometry><mesh filename="meshes/{file}" scale="{fmt([MESH_SCALE] * 3)}"/></geometry>\n'
                f'      <material name="aloha_mujoco_grey"><color rgba="{fmt(MESH_RGBA)}"/></material>\n'
                f'    </visual>\n'
            )
    return "".join(out)


def fmt(values):
    return " ".join(repr(float(v) + 0.0) for v in values)


def inertial(name):
    mass, com, rpy, (ixx, ixy, ixz, iyy, iyz, izz) = INERTIALS[name]
    return (
        f'    <inertial>\n      <origin xyz="{fmt(com)}" rpy="{fmt(rpy)}"/>\n      <mass value="{mass!r}"/>\n'
        f'      <inertia ixx="{ixx!r}" ixy="{ixy!r}" ixz="{ixz!r}" iyy="{iyy!r}" iyz="{iyz!r}" izz="{izz!r}"/>\n'
        f'    </inertial>\n'
    )


def segment_visual(p0, p1, radius):
    """A cylinder from p0 to p1 (link frame), or nothing for a zero-length segment."""
    d = [b - a for a, b in zip(p0, p1)]
    length = math.sqrt(sum(x * x for x in d))
    if length < 1e-9:
        return ""
    mid = [(a + b) / 2 for a, b in zip(p0, p1)]
    pitch = math.acos(max(-1.0, min(1.0, d[2] / length)))
    yaw = math.atan2(d[1], d[0]) if abs(d[0]) + abs(d[1]) > 1e-12 else 0.0
    return (
        f'    <visual>\n      <origin xyz="{fmt(mid)}" rpy="{fmt((0.0, pitch, yaw))}"/>\n'
        f'      <geometry><cylinder radius="{radius!r}" length="{length!r}"/></geometry>\n'
        f'      <material name="interbotix_black"/>\n    </visual>\n'
    )


def link(name, body=""):
    return f'  <link name="{name}">\n{body}  </link>\n' if body else f'  <link name="{name}"/>\n'


def fixed(name, parent, child, xyz=(0, 0, 0)):
    return (
        f'  <joint name="{name}" type="fixed">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{fmt(xyz)}" rpy="0.0 0.0 0.0"/>\n  </joint>\n'
    )


def movable(name, kind, parent, child, xyz, axis, lower, upper, effort, velocity, mimic=None):
    mimic_xml = f'    <mimic joint="{mimic[0]}" multiplier="{mimic[1]!r}" offset="0"/>\n' if mimic else ""
    return (
        f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{fmt(xyz)}" rpy="0.0 0.0 0.0"/>\n    <axis xyz="{fmt(axis)}"/>\n'
        f'    <limit lower="{lower!r}" upper="{upper!r}" effort="{effort!r}" velocity="{velocity!r}"/>\n'
        f'{mimic_xml}  </joint>\n'
    )


def arm_xml(meshed=False):
    # visual segments from each link's origin to the next joint (the upper arm's dog-leg in two parts)
    segments = {
        "base_link": [((0, 0, 0), (0, 0, 0.079), 0.05)],
        "shoulder_link": [((0, 0, 0), (0, 0, 0.04805), 0.04)],
        "upper_arm_link": [((0, 0, 0), (0, 0, 0.3), 0.03), ((0, 0, 0.3), (0.05955, 0, 0.3), 0.03)],
        "upper_forearm_link": [((0, 0, 0), (0.2, 0, 0), 0.025)],
        "lower_forearm_link": [((0, 0, 0), (0.1, 0, 0), 0.025)],
        "wrist_link": [((0, 0, 0), (0.069744, 0, 0), 0.02)],
        "gripper_link": [((0, 0, 0), (EE_ARM_X, 0, 0), 0.025)],
    }
    out = []
    for name in ["base_link"] + [j[2] for j in ARM_JOINTS]:
        visuals = mesh_visuals(name) if meshed else "".join(segment_visual(a, b, r) for a, b, r in segments[name])
        body = inertial(name) + visuals
        out.append(link(name, body))
    for name, parent, child, xyz, axis, lower, upper, effort in ARM_JOINTS:
        out.append(movable(name, "revolute", parent, child, xyz, axis, lower, upper, effort, VELOCITY))
    out.append(link("ee_arm_link"))
    out.append(fixed("ee_arm", "gripper_link", "ee_arm_link", (EE_ARM_X, 0, 0)))
    return "".join(out)


def gripper_xml(meshed=False):
    out = []
    out.append(link("gripper_prop_link", inertial("gripper_prop_link") + (mesh_visuals("gripper_prop_link") if meshed else "")))
    out.append(fixed("gripper", "ee_arm_link", "gripper_prop_link", (PROP_X, 0, 0)))
    bar = inertial("gripper_bar_link") + (mesh_visuals("gripper_bar_link") if meshed else
                                          segment_visual((0.01, -0.06, 0), (0.01, 0.06, 0), 0.012))
    out.append(link("gripper_bar_link", bar))
    out.append(fixed("gripper_bar", "ee_arm_link", "gripper_bar_link"))
    out.append(link("fingers_link"))
    out.append(fixed("ee_bar", "gripper_bar_link", "fingers_link", (EE_BAR_X, 0, 0)))
    for side, name, sign, lower, upper, mimic in (
        ("left", "left_finger", 1, FINGER_LOWER, FINGER_UPPER, None),
        ("right", "right_finger", -1, -FINGER_UPPER, -FINGER_LOWER, ("left_finger", -1.0)),
    ):
        body = inertial(f"{side}_finger_link") + (mesh_visuals(f"{side}_finger_link") if meshed else
                                                  segment_visual((-0.02, sign * 0.005, 0), (EE_GRIPPER_X, sign * 0.005, 0), 0.008))
        out.append(link(f"{side}_finger_link", body))
        out.append(movable(name, "prismatic", "fingers_link", f"{side}_finger_link", (0, 0, 0), (0, 1, 0),
                           lower, upper, FINGER_EFFORT, FINGER_VELOCITY, mimic=mimic))
    out.append(link("ee_gripper_link"))
    out.append(fixed("ee_gripper", "fingers_link", "ee_gripper_link", (EE_GRIPPER_X, 0, 0)))
    out.append(link("tcp"))
    out.append(fixed("ee_gripper_link-tcp", "ee_gripper_link", "tcp"))
    return "".join(out)


HEADER = """<?xml version="1.0"?>
<!-- Generated by assets/robots/viperx300/generate.py: edit that script, not this file. -->
<!-- Trossen/Interbotix ViperX 300 6DOF (vx300s, the ALOHA arm): kinematics, limits, masses, centres of mass and
     inertias from Interbotix's interbotix_xsarm_descriptions vx300s.urdf.xacro; ee_gripper_link at q = 0 is
     the product-of-exponentials M of Trossen's interbotix_xsarms_docs. {extra} -->
<robot name="{name}">
  <material name="interbotix_black"><color rgba="0.1 0.1 0.1 1"/></material>
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=HERE, help="output directory (default: beside this script)")
    out = parser.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    arm = arm_xml()
    bare = HEADER.format(name="vx300s_arm", extra="Bare 6-DoF arm: ee_arm_link is the gripper mount, no gripper bar or fingers.")
    bare += arm + "</robot>\n"
    extra = ("Gripper: left_finger = ONE finger's position in metres from the centre line (0.021 closed .. 0.057 "
             "open; the width between the fingers is twice it); right_finger mimics it (multiplier -1). The servo "
             "horn joint `gripper` is fixed; Interbotix's placeholder inertials of frame-only links are dropped. "
             "tcp = ee_gripper_link, between the fingertips, x along the approach, y along the finger motion.")
    full = HEADER.format(name="vx300s", extra=extra) + arm + gripper_xml() + "</robot>\n"
    meshes = ("Visuals: the ALOHA simulation's meshes (gym-aloha, meshes/SOURCES.md), placed as its MJCF "
              "vx300s_left.xml places them; links, joints and inertials are those of vx300s.urdf.")
    meshed = HEADER.format(name="vx300s", extra=extra + " " + meshes) + arm_xml(meshed=True) + gripper_xml(meshed=True) + "</robot>\n"
    (out / "vx300s_arm.urdf").write_text(bare)
    (out / "vx300s.urdf").write_text(full)
    (out / "vx300s_meshes.urdf").write_text(meshed)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Writes the UR5 (+ Robotiq 2F-85) URDFs shipped with ropa from the published parameters.

Run from anywhere:  python3 assets/robots/ur5/generate.py
It (re)writes ur5.urdf (arm + gripper, what the rigs use), ur5_arm.urdf (the bare arm, for the
published check values) and ur5_meshes.urdf (ur5.urdf with mesh visuals, below). A test checks
that the committed files equal this script's output. Standard library only.

Sources (numbers as collected in shared/reference/NOTES.md):
- Kinematics, limits: ros-industrial `ur_description` (UR5, CB3), joint origins as in its ROS 2 URDF.
- Masses and centres of mass: Universal Robots' published dynamics, as in the ROS 2 `ur_description`.
- Inertias: the customary solid-cylinder approximation Ixx = Iyy = m(3r^2 + l^2)/12, Izz = m r^2/2
  (radius/length per link below; the cylinder axis along the link), as ur_description does.
- Robotiq 2F-85: coupling 0.011 m, finger-pad centre 0.141 m (open) to 0.155 m (closed) from tool0,
  stroke 85 mm, about 0.9 kg (Robotiq 2F-85 instruction manual).

It also writes ur5_meshes.urdf: ur5.urdf with the same links, joints and inertials, whose visuals are
meshes (meshes/SOURCES.md; re-exported by prepare_meshes.py, not run by tests):
- [URD] the UR5 visual meshes of UniversalRobots/Universal_Robots_ROS2_Description (BSD-3-Clause),
  placed as its urdf/ur_macro.xacro places them with config/ur5/{physical,visual}_parameters.yaml
  (shoulder_offset 0.13585, elbow_offset 0.0165, wrist visual offsets -0.093, -0.095, -0.0818): that
  description's link frames are this file's (base_link_inertia = Rz(pi) of base_link, the joint origins
  above), so its visual origins carry over unchanged;
- [R2F] the Robotiq 2F-85 visual meshes of PickNikRobotics/ros2_robotiq_gripper (BSD-3-Clause): the
  adapter (ur_to_robotiq_adapter) on robotiq_coupling and the gripper body on robotiq_base_link, both
  turned by Rz(pi/2) (its fingers close along its x; here along y: ur_to_robotiq's `rotation` = pi/2);
  each finger tip (inner finger + pad, which the real linkage keeps parallel) on its finger-pad link,
  placed so that the pad's contact face (the plane x = -+PAD_FACE_X of the tip frame, centred at
  z = PAD_FACE_Z) is centred on that link's origin; the parts the real linkage swings, posed as the
  source poses them at mid-stroke (opening 42.5 mm): each knuckle on robotiq_base_link, each outer
  finger and inner knuckle on its pad link. APPROXIMATE: this model's pads slide on the chord of the
  real pads' arc (the tips are up to 4.8 mm off the source's at mid-stroke, 0.18 and 0.34 mm at the ends),
  and the swinging parts are exact only at mid-stroke (up to about 25 mm off at the ends of the stroke);
  the figures are in meshes/SOURCES.md and checked by tests/python/test_robot_meshes.py.
Colours are the meshes' own diffuse colours (the source URDF's single LightGrey does not tell the blue
caps from the grey joints).
"""
import math
import pathlib

PI = math.pi
HERE = pathlib.Path(__file__).resolve().parent

# name, parent, child, xyz, rpy, lower, upper, effort
ARM_JOINTS = [
    ("shoulder_pan_joint", "base_link_inertia", "shoulder_link", (0, 0, 0.089159), (0, 0, 0), -2 * PI, 2 * PI, 150.0),
    ("shoulder_lift_joint", "shoulder_link", "upper_arm_link", (0, 0, 0), (PI / 2, 0, 0), -2 * PI, 2 * PI, 150.0),
    ("elbow_joint", "upper_arm_link", "forearm_link", (-0.425, 0, 0), (0, 0, 0), -PI, PI, 150.0),
    ("wrist_1_joint", "forearm_link", "wrist_1_link", (-0.39225, 0, 0.10915), (0, 0, 0), -2 * PI, 2 * PI, 28.0),
    ("wrist_2_joint", "wrist_1_link", "wrist_2_link", (0, -0.09465, 0), (PI / 2, 0, 0), -2 * PI, 2 * PI, 28.0),
    ("wrist_3_joint", "wrist_2_link", "wrist_3_link", (0, 0.0823, 0), (PI / 2, PI, PI), -2 * PI, 2 * PI, 28.0),
]
VELOCITY_LIMIT = PI

# link, mass, centre of mass, inertial rpy (cylinder axis), cylinder radius, cylinder length
ARM_INERTIA = [
    ("base_link_inertia", 4.0, (0, 0, 0), (0, 0, 0), 0.06, 0.05),
    ("shoulder_link", 3.7, (0, -0.00193, -0.02561), (0, 0, 0), 0.06, 0.15),
    ("upper_arm_link", 8.393, (-0.2125, 0, 0.11336), (0, PI / 2, 0), 0.06, 0.425),
    ("forearm_link", 2.33, (-0.24225, 0, 0.0265), (0, PI / 2, 0), 0.06, 0.39225),
    ("wrist_1_link", 1.219, (0, -0.01634, -0.0018), (PI / 2, 0, 0), 0.045, 0.12),
    ("wrist_2_link", 1.219, (0, 0.01634, -0.0018), (PI / 2, 0, 0), 0.045, 0.12),
    ("wrist_3_link", 0.1879, (0, 0, -0.001159), (0, 0, 0), 0.0375, 0.0345),
]

# visual cylinders: link, xyz, rpy, radius, length (a rough shape for the shaded renderer)
ARM_VISUALS = [
    ("base_link_inertia", (0, 0, 0.04), (0, 0, 0), 0.075, 0.08),
    ("shoulder_link", (0, 0, 0), (0, 0, 0), 0.06, 0.14),
    ("upper_arm_link", (-0.2125, 0, 0.136), (0, PI / 2, 0), 0.054, 0.425),
    ("upper_arm_link", (0, 0, 0.136), (0, 0, 0), 0.06, 0.12),
    ("forearm_link", (-0.196, 0, 0.017), (0, PI / 2, 0), 0.04, 0.39225),
    ("forearm_link", (0, 0, 0.017), (0, 0, 0), 0.055, 0.11),
    ("wrist_1_link", (0, 0, 0), (PI / 2, 0, 0), 0.045, 0.11),
    ("wrist_2_link", (0, 0, 0), (PI / 2, 0, 0), 0.045, 0.11),
    ("wrist_3_link", (0, 0, -0.0123), (0, 0, 0), 0.0375, 0.025),
]

# Robotiq 2F-85: one independent joint, `robotiq_opening_joint`, whose value IS the opening between
# the finger pads (0 closed .. 0.085 m open). It moves a massless reference link; the two fingers are
# mimic joints of it. On the real gripper the pads travel on an arc, from 0.155 m (closed) to 0.141 m
# (open) in front of tool0; each finger here slides on the straight line between those two ends, so
# that its displacement for an opening o is (0, +-o/2, -o * 0.014/0.085): length o * FINGER_RATIO.
COUPLING = 0.011
PAD_CLOSED = 0.155
PAD_OPEN = 0.141
STROKE = 0.085
DZ_PER_OPENING = (PAD_CLOSED - PAD_OPEN) / STROKE
FINGER_RATIO = math.sqrt(0.25 + DZ_PER_OPENING**2)
FINGER_AXIS = (0.5 / FINGER_RATIO, -DZ_PER_OPENING / FINGER_RATIO)  # (y, z) components, unit length
TCP_Z = (PAD_CLOSED + PAD_OPEN) / 2  # the pad centre at mid-stroke


# [URD] link, visual origin xyz, rpy, [(mesh file under meshes/, rgba)]
UR5_MESHES = [
    ("base_link_inertia", (0, 0, 0), (0, 0, PI), [
        ("ur5/base_grey.dae", (0.5248, 0.5248, 0.5248, 1)), ("ur5/base_black.dae", (0.064, 0.064, 0.064, 1))]),
    ("shoulder_link", (0, 0, 0), (0, 0, PI), [
        ("ur5/shoulder_blue.dae", (0.3136, 0.4344, 0.512, 1)), ("ur5/shoulder_dark_grey.dae", (0.1784, 0.1784, 0.1784, 1)),
        ("ur5/shoulder_black.dae", (0.064, 0.064, 0.064, 1))]),
    ("upper_arm_link", (0, 0, 0.13585), (PI / 2, 0, -PI / 2), [
        ("ur5/upperarm_blue.dae", (0.2509, 0.3475, 0.4096, 1)), ("ur5/upperarm_dark_grey.dae", (0.1427, 0.1427, 0.1427, 1)),
        ("ur5/upperarm_grey.dae", (0.4198, 0.4198, 0.4198, 1)), ("ur5/upperarm_black.dae", (0.0512, 0.0512, 0.0512, 1))]),
    ("forearm_link", (0, 0, 0.0165), (PI / 2, 0, -PI / 2), [
        ("ur5/forearm_blue.dae", (0.2509, 0.3475, 0.4096, 1)), ("ur5/forearm_dark_grey.dae", (0.1427, 0.1427, 0.1427, 1)),
        ("ur5/forearm_grey.dae", (0.4198, 0.4198, 0.4198, 1))]),
    ("wrist_1_link", (0, 0, -0.093), (PI / 2, 0, 0), [
        ("ur5/wrist1_blue.dae", (0.2509, 0.3475, 0.4096, 1)), ("ur5/wrist1_dark_grey.dae", (0.1427, 0.1427, 0.1427, 1)),
        ("ur5/wrist1_black.dae", (0.0512, 0.0512, 0.0512, 1))]),
    ("wrist_2_link", (0, 0, -0.095), (0, 0, 0), [
        ("ur5/wrist2_blue.dae", (0.2509, 0.3475, 0.4096, 1)), ("ur5/wrist2_dark_grey.dae", (0.1427, 0.1427, 0.1427, 1)),
        ("ur5/wrist2_black.dae", (0.0512, 0.0512, 0.0512, 1))]),
    ("wrist_3_link", (0, 0, -0.0818), (PI / 2, 0, 0), [
        ("ur5/wrist3_dark_grey.dae", (0.215, 0.215, 0.215, 1)), ("ur5/wrist3_black.dae", (0.0996, 0.1034, 0.1086, 1))]),
]
ROBOTIQ_BLACK, ROBOTIQ_GREY = (0.0315, 0.0315, 0.0315, 1), (0.7991, 0.7991, 0.7991, 1)
ROBOTIQ_PARTS = {  # [R2F] source part -> [(mesh file under meshes/, rgba)]
    "adapter": [("robotiq_2f85/ur_to_robotiq_adapter_black.dae", (0.04, 0.04, 0.04, 1)),
                ("robotiq_2f85/ur_to_robotiq_adapter_dark_grey.dae", (0.3, 0.3, 0.3, 1))],
    "base": [("robotiq_2f85/robotiq_base_black.dae", ROBOTIQ_BLACK), ("robotiq_2f85/robotiq_base_grey.dae", ROBOTIQ_GREY)],
}
for _side in ("left", "right"):
    ROBOTIQ_PARTS[f"{_side}_finger_tip"] = [(f"robotiq_2f85/{_side}_finger_tip_black.dae", ROBOTIQ_BLACK),
                                            (f"robotiq_2f85/{_side}_finger_tip_grey.dae", ROBOTIQ_GREY)]
    ROBOTIQ_PARTS[f"{_side}_knuckle"] = [(f"robotiq_2f85/{_side}_knuckle_grey.dae", ROBOTIQ_GREY)]
    ROBOTIQ_PARTS[f"{_side}_finger"] = [(f"robotiq_2f85/{_side}_finger_black.dae", ROBOTIQ_BLACK),
                                        (f"robotiq_2f85/{_side}_finger_grey.dae", ROBOTIQ_GREY)]
    ROBOTIQ_PARTS[f"{_side}_inner_knuckle"] = [(f"robotiq_2f85/{_side}_inner_knuckle_black.dae", ROBOTIQ_BLACK),
                                               (f"robotiq_2f85/{_side}_inner_knuckle_grey.dae", ROBOTIQ_GREY)]
# [R2F] robotiq_2f_85_macro.urdf.xacro, left side (the right one is its mirror image in x): joint origins
# in robotiq_85_base_link (its x = the closing direction); knuckle, inner knuckle and finger tip turn
# about -y by theta, theta and -theta (the tip stays parallel), theta = 0 open.
KNUCKLE = (0.03060114, 0.0, 0.05490452)
KNUCKLE_TO_FINGER = (0.03152616, 0.0, -0.00376347)
FINGER_TO_TIP = (0.00563134, 0.0, 0.04718515)
INNER_KNUCKLE = (0.0127, 0.0, 0.06142)
# measured on the finger-tip mesh (left_finger_tip.dae, tip frame): the rubber pad's contact face is the
# plane x = -PAD_FACE_X (the right tip's x = +PAD_FACE_X), spanning z 0.0130154 .. 0.0510154
PAD_FACE_X = 0.0252586
PAD_FACE_Z = 0.0320154
REFERENCE_OPENING = 0.0425  # the swinging parts are posed as at this opening (mid-stroke)


def fmt(values):
    return " ".join(repr(float(v)) for v in values)


def mat_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def mat_vec(m, v):
    return [sum(m[i][k] * v[k] for k in range(3)) for i in range(3)]


def rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]


ROT_Z_QUARTER = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # source gripper frame -> ours


def matrix_rpy(m):
    """URDF rpy of a rotation matrix (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = math.atan2(-m[2][0], math.hypot(m[0][0], m[1][0]))
    return (math.atan2(m[2][1], m[2][2]), pitch, math.atan2(m[1][0], m[0][0]))


def tip_origin(theta, sign=1):
    """[R2F] finger-tip frame origin in robotiq_85_base_link at knuckle angle theta (sign -1: right)."""
    reach = mat_vec(rot_y(-sign * theta), (sign * (KNUCKLE_TO_FINGER[0] + FINGER_TO_TIP[0]), 0.0,
                                          KNUCKLE_TO_FINGER[2] + FINGER_TO_TIP[2]))
    return [sign * KNUCKLE[0] + reach[0], reach[1], KNUCKLE[2] + reach[2]]


def knuckle_angle(opening):
    """[R2F] the knuckle angle at which the pads' contact faces are `opening` apart (bisection)."""
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = (lo + hi) / 2
        if 2 * (tip_origin(mid)[0] - PAD_FACE_X) > opening:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def swinging_part_poses(sign):
    """{part: ("base" | "pad", xyz, rpy)} of the parts the source's linkage swings, posed as it poses them at
    REFERENCE_OPENING: the knuckle (short, about its pivot on the body) on robotiq_base_link, the outer
    finger and inner knuckle (whose far ends ride with the pad) on the finger-pad link, relative to
    where this model's pad link is at that opening. Axes are those of robotiq_base_link."""
    theta = knuckle_angle(REFERENCE_OPENING)
    r = rot_y(-sign * theta)
    # this model's pad-link origin at REFERENCE_OPENING, in the source's gripper frame (x = closing)
    pad = (sign * REFERENCE_OPENING / 2, 0.0, PAD_CLOSED - COUPLING - REFERENCE_OPENING * DZ_PER_OPENING)
    knuckle = (sign * KNUCKLE[0], 0.0, KNUCKLE[2])
    finger = [a + b for a, b in zip(knuckle, mat_vec(r, (sign * KNUCKLE_TO_FINGER[0], 0.0, KNUCKLE_TO_FINGER[2])))]
    inner = (sign * INNER_KNUCKLE[0], 0.0, INNER_KNUCKLE[2])
    rpy = matrix_rpy(mat_mul(ROT_Z_QUARTER, r))
    out = {}
    for part, origin, on_pad in (("knuckle", knuckle, False), ("finger", finger, True), ("inner_knuckle", inner, True)):
        xyz = mat_vec(ROT_Z_QUARTER, [o - p for o, p in zip(origin, pad)] if on_pad else origin)
        out[part] = ("pad" if on_pad else "base", [round(v, 12) + 0.0 for v in xyz], rpy)
    return out


def cylinder_inertia(mass, radius, length):
    ixx = mass * (3 * radius**2 + length**2) / 12
    return ixx, ixx, mass * radius**2 / 2


def box_inertia(mass, sx, sy, sz):
    return mass * (sy**2 + sz**2) / 12, mass * (sx**2 + sz**2) / 12, mass * (sx**2 + sy**2) / 12


def inertial(mass, com, rpy, diag):
    ixx, iyy, izz = diag
    return (
        f'    <inertial>\n      <origin xyz="{fmt(com)}" rpy="{fmt(rpy)}"/>\n      <mass value="{mass!r}"/>\n'
        f'      <inertia ixx="{ixx:.9g}" ixy="0" ixz="0" iyy="{iyy:.9g}" iyz="0" izz="{izz:.9g}"/>\n    </inertial>\n'
    )


def visual(xyz, rpy, geometry, material):
    return (
        f'    <visual>\n      <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy)}"/>\n      <geometry>{geometry}</geometry>\n'
        f'      <material name="{material}"/>\n    </visual>\n'
    )


def link(name, body=""):
    return f'  <link name="{name}">\n{body}  </link>\n' if body else f'  <link name="{name}"/>\n'


def fixed(name, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0)):
    return (
        f'  <joint name="{name}" type="fixed">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy)}"/>\n  </joint>\n'
    )


def movable(name, kind, parent, child, xyz, rpy, axis, lower, upper, effort, velocity, mimic=None):
    mimic_xml = ""
    if mimic is not None:
        mimic_xml = f'    <mimic joint="{mimic[0]}" multiplier="{mimic[1]!r}" offset="0"/>\n'
    return (
        f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy)}"/>\n    <axis xyz="{fmt(axis)}"/>\n'
        f'    <limit lower="{lower!r}" upper="{upper!r}" effort="{effort!r}" velocity="{velocity!r}"/>\n{mimic_xml}  </joint>\n'
    )


def mesh_visual(xyz, rpy, file, rgba):
    name = file.rsplit("/", 1)[-1].rsplit(".", 1)[0]
    return (
        f'    <visual>\n      <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy)}"/>\n'
        f'      <geometry><mesh filename="meshes/{file}" scale="1.0 1.0 1.0"/></geometry>\n'
        f'      <material name="{name}"><color rgba="{fmt(rgba)}"/></material>\n    </visual>\n'
    )


def arm_xml(meshed=False):
    out = []
    inertias = {name: (m, com, rpy, cylinder_inertia(m, r, l)) for name, m, com, rpy, r, l in ARM_INERTIA}
    visuals = {}
    if meshed:
        for name, xyz, rpy, parts in UR5_MESHES:
            visuals[name] = [mesh_visual(xyz, rpy, file, rgba) for file, rgba in parts]
    else:
        for name, xyz, rpy, r, l in ARM_VISUALS:
            visuals.setdefault(name, []).append(visual(xyz, rpy, f'<cylinder radius="{r}" length="{l}"/>', "ur_grey"))
    out.append(link("base_link"))
    out.append(fixed("base_link-base_link_inertia", "base_link", "base_link_inertia", rpy=(0, 0, PI)))
    names = ["base_link_inertia"] + [j[2] for j in ARM_JOINTS]
    for name in names:
        m, com, rpy, diag = inertias[name]
        out.append(link(name, inertial(m, com, rpy, diag) + "".join(visuals.get(name, []))))
    for name, parent, child, xyz, rpy, lower, upper, effort in ARM_JOINTS:
        out.append(movable(name, "revolute", parent, child, xyz, rpy, (0, 0, 1), lower, upper, effort, VELOCITY_LIMIT))
    out.append(link("flange"))
    out.append(fixed("wrist_3-flange", "wrist_3_link", "flange", rpy=(0, -PI / 2, -PI / 2)))
    out.append(link("tool0"))
    out.append(fixed("flange-tool0", "flange", "tool0", rpy=(PI / 2, 0, PI / 2)))
    return "".join(out)


def robotiq_visuals(part, xyz=(0, 0, 0), rpy=(0, 0, PI / 2)):
    return "".join(mesh_visual(xyz, rpy, file, rgba) for file, rgba in ROBOTIQ_PARTS[part])


def gripper_xml(meshed=False):
    out = []
    body_mass, finger_mass = 0.7, 0.1
    out.append(fixed("tool0-robotiq_coupling", "tool0", "robotiq_coupling"))
    if meshed:
        out.append(link("robotiq_coupling", robotiq_visuals("adapter")))
    else:
        out.append(link("robotiq_coupling", visual((0, 0, COUPLING / 2), (0, 0, 0), f'<cylinder radius="0.0375" length="{COUPLING}"/>', "robotiq_black")))
    out.append(fixed("robotiq_coupling-robotiq_base_link", "robotiq_coupling", "robotiq_base_link", xyz=(0, 0, COUPLING)))
    base_body = inertial(body_mass, (0, 0, 0.05), (0, 0, 0), cylinder_inertia(body_mass, 0.04, 0.1))
    if meshed:
        base_body += robotiq_visuals("base")
        for side, sign in (("left", 1), ("right", -1)):
            for part, (where, xyz, rpy) in swinging_part_poses(sign).items():
                if where == "base":
                    base_body += robotiq_visuals(f"{side}_{part}", xyz=xyz, rpy=rpy)
    else:
        base_body += visual((0, 0, 0.045), (0, 0, 0), '<box size="0.075 0.13 0.09"/>', "robotiq_black")
    out.append(link("robotiq_base_link", base_body))
    out.append(link("robotiq_opening_link"))
    out.append(movable("robotiq_opening_joint", "prismatic", "robotiq_base_link", "robotiq_opening_link",
                       (0, 0, 0), (0, 0, 0), (0, 0, 1), 0.0, STROKE, 235.0, 0.15))
    pad_base = PAD_CLOSED - COUPLING  # closed pad centre, in robotiq_base_link
    ay, az = FINGER_AXIS
    finger_box = '<box size="0.022 0.008 0.038"/>'
    for side, sign in (("left", 1), ("right", -1)):
        body = inertial(finger_mass, (0, 0, 0), (0, 0, 0), box_inertia(finger_mass, 0.022, 0.008, 0.038))
        if meshed:
            # the tip frame sits PAD_FACE_X outwards and PAD_FACE_Z below the contact-face centre
            body += robotiq_visuals(f"{side}_finger_tip", xyz=(0.0, sign * PAD_FACE_X, -PAD_FACE_Z))
            for part, (where, xyz, rpy) in swinging_part_poses(sign).items():
                if where == "pad":
                    body += robotiq_visuals(f"{side}_{part}", xyz=xyz, rpy=rpy)
        else:
            body += visual((0, sign * 0.004, 0), (0, 0, 0), finger_box, "robotiq_grey")
        out.append(link(f"robotiq_{side}_finger_pad", body))
        out.append(movable(f"robotiq_{side}_finger_joint", "prismatic", "robotiq_base_link", f"robotiq_{side}_finger_pad",
                           (0, 0, pad_base), (0, 0, 0), (0, sign * ay, az), 0.0, STROKE * FINGER_RATIO, 235.0, 0.15,
                           mimic=("robotiq_opening_joint", FINGER_RATIO)))
    out.append(link("tcp"))
    out.append(fixed("robotiq_base_link-tcp", "robotiq_base_link", "tcp", xyz=(0, 0, TCP_Z - COUPLING)))
    return "".join(out)


HEADER = """<?xml version="1.0"?>
<!-- Generated by assets/robots/ur5/generate.py: edit that script, not this file. -->
<!-- UR5 (CB3): kinematics and limits from ros-industrial ur_description; masses and centres of mass from
     Universal Robots' published dynamics (ROS 2 ur_description); inertias are solid-cylinder
     approximations. {extra} -->
<robot name="{name}">
  <material name="ur_grey"><color rgba="0.7 0.7 0.72 1"/></material>
  <material name="robotiq_black"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="robotiq_grey"><color rgba="0.45 0.45 0.45 1"/></material>
"""


def main():
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=HERE, help="output directory (default: beside this script)")
    out = parser.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    arm = arm_xml()
    bare = HEADER.format(name="ur5", extra="Bare arm, no gripper.") + arm + "</robot>\n"
    extra = ("Robotiq 2F-85 on tool0 (instruction manual: coupling 0.011 m, pads 0.141-0.155 m from tool0, "
             "85 mm stroke, 0.9 kg). robotiq_opening_joint = opening between the pads in metres; the fingers "
             "are mimic joints; tcp = pad centre at mid-stroke, z along the approach, y along the opening.")
    full = HEADER.format(name="ur5_robotiq_2f85", extra=extra) + arm + gripper_xml() + "</robot>\n"
    meshes = ("Visuals: UR5 meshes of Universal_Robots_ROS2_Description, Robotiq 2F-85 meshes of "
              "ros2_robotiq_gripper (meshes/SOURCES.md; the fingers are approximate); links, joints and "
              "inertials are those of ur5.urdf.")
    meshed = (HEADER.format(name="ur5_robotiq_2f85", extra=extra + " " + meshes) + arm_xml(meshed=True)
              + gripper_xml(meshed=True) + "</robot>\n")
    (out / "ur5_arm.urdf").write_text(bare)
    (out / "ur5.urdf").write_text(full)
    (out / "ur5_meshes.urdf").write_text(meshed)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Writes the UR5 (+ Robotiq 2F-85) URDFs shipped with ropa from the published parameters.

Run from anywhere:  python3 assets/robots/ur5/generate.py
It (re)writes ur5.urdf (arm + gripper, what the rigs use) and ur5_arm.urdf (the bare arm, for the
published check values). A test checks that the committed files equal this script's output.
Standard library only.

Sources (numbers as collected in shared/reference/NOTES.md):
- Kinematics, limits: ros-industrial `ur_description` (UR5, CB3), joint origins as in its ROS 2 URDF.
- Masses and centres of mass: Universal Robots' published dynamics, as in the ROS 2 `ur_description`.
- Inertias: the customary solid-cylinder approximation Ixx = Iyy = m(3r^2 + l^2)/12, Izz = m r^2/2
  (radius/length per link below; the cylinder axis along the link), as ur_description does.
- Robotiq 2F-85: coupling 0.011 m, finger-pad centre 0.141 m (open) to 0.155 m (closed) from tool0,
  stroke 85 mm, about 0.9 kg (Robotiq 2F-85 instruction manual).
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


def fmt(values):
    return " ".join(repr(float(v)) for v in values)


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


def arm_xml():
    out = []
    inertias = {name: (m, com, rpy, cylinder_inertia(m, r, l)) for name, m, com, rpy, r, l in ARM_INERTIA}
    visuals = {}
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


def gripper_xml():
    out = []
    body_mass, finger_mass = 0.7, 0.1
    out.append(fixed("tool0-robotiq_coupling", "tool0", "robotiq_coupling"))
    out.append(link("robotiq_coupling", visual((0, 0, COUPLING / 2), (0, 0, 0), f'<cylinder radius="0.0375" length="{COUPLING}"/>', "robotiq_black")))
    out.append(fixed("robotiq_coupling-robotiq_base_link", "robotiq_coupling", "robotiq_base_link", xyz=(0, 0, COUPLING)))
    base_body = inertial(body_mass, (0, 0, 0.05), (0, 0, 0), cylinder_inertia(body_mass, 0.04, 0.1))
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
    (out / "ur5_arm.urdf").write_text(bare)
    (out / "ur5.urdf").write_text(full)


if __name__ == "__main__":
    main()

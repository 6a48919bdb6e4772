#!/usr/bin/env python3
"""Writes the Franka Emika Panda (7 DoF, + Franka Hand) URDFs shipped with ropa from published parameters.

Run from anywhere:  python3 assets/robots/panda/generate.py  [--out DIR]
It (re)writes panda.urdf (arm + Franka Hand, with a `tcp` frame), panda_arm.urdf (the bare arm up to
the flange `panda_link8`) and panda_meshes.urdf (panda.urdf with mesh visuals, below). A test checks
that the committed files equal this script's output.
Standard library only.

Sources (every number below comes from one of these; nothing is fitted here):
[FCI-DH]  Franka Control Interface documentation, "Robot and interface specifications",
          Denavit-Hartenberg parameters (Craig's / modified convention), frankaemika/docs
          source/control_parameters.rst: a, d, alpha of joints 1-7 and the flange d = 0.107 m.
[FCI-LIM] Same page, "Limits for Panda" (frankaemika/docs source/control-parameters-joint-panda.csv):
          q_min, q_max, dq_max, tau_j_max per joint.
[FCI-EE]  Franka documentation, libfranka "echo_robot_state" example (frankaemika/docs
          source/getting_started.rst): the factory end-effector setting of the Franka Hand,
          F_T_EE = Rz(-pi/4) with a 0.1034 m offset along the flange z (the TCP between the fingertips),
          m_ee = 0.73 kg, F_x_Cee = (-0.01, 0, 0.03) m, I_ee = diag(0.001, 0.0025, 0.0017) kg m^2 (flange frame).
[GAZ19]   C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca, "Dynamic Identification of the
          Franka Emika Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based Optimization",
          IEEE RA-L 4(4), 2019, supplementary material tables VIII-IX, as transcribed by the authors in
          github.com/marcocognetti/FrankaEmikaPandaDynModel matlab/ConvertDynPars2VREP/DynPars2VREP.m:
          masses, centres of mass (link frame) and inertia tensors about the centre of mass (link-frame
          axes) of links 1-7. Link 1's centre-of-mass z (along joint 1) is not identifiable from joint
          torques and is 0 there (franka_description uses -0.04762; it does not change any joint torque).
[FD]      frankaemika/franka_ros franka_description (robots/common/franka_hand.xacro, inertial.yaml):
          finger joints 0.0584 m above the hand frame, 0-0.04 m each, 0.2 m/s, 100 N, the second finger
          mimicking the first; finger mass 0.015 kg and inertia; link 0 (base, not identified by [GAZ19],
          no effect on joint torques) mass 0.629769 kg and its inertia.

Gripper convention: the model's gripper value is ONE FINGER's travel, the independent prismatic joint
`panda_finger_joint1` (0 = closed .. 0.04 m = open; the finger width is twice it), exactly what
franka_gripper publishes; `panda_finger_joint2` mimics it (multiplier 1) along -y of the hand frame.
`tcp` is the point between the fingertips, 0.1034 m from the flange along its z, axes of `panda_hand`
(z = approach, y = finger motion): libfranka's default EE frame [FCI-EE].

URDF joint origins follow from the modified DH table: the frame of link i is
Rx(alpha_i) Tx(a_i) Rz(theta_i) Tz(d_i) in link i-1, i.e. origin xyz = (a, -sin(alpha) d, cos(alpha) d),
rpy = (alpha, 0, 0), then the joint rotates about its z.
Visuals are rough cylinders from each joint to the next (for URDF viewers; ropa draws skeletons).

It also writes panda_meshes.urdf: panda.urdf with the same links, joints and inertials, whose visuals
are the meshes of [FDM] frankarobotics/franka_description (meshes/robot_arms/fer/visual: the Panda,
"FER"; meshes/robot_ee/franka_hand_white/visual; Apache-2.0; re-exported by prepare_meshes.py, not run
by tests: meshes/SOURCES.md). Its link frames are the DH frames above (robots/fer/kinematics.yaml holds
the same origins; hand Rz(-pi/4) on the flange, fingers 0.0584 m above the hand) and its visuals carry
no origin, so they carry over unchanged, but for the right finger: [FDM] turns that finger's frame by
Rz(pi) (finger_joint2 rpy 0 0 pi, axis +y), here the frame keeps the hand's axes and slides along -y,
so its mesh is turned by Rz(pi). Colours are the meshes' own diffuse colours.
"""
import argparse
import math
import pathlib

PI = math.pi
HERE = pathlib.Path(__file__).resolve().parent

# [FCI-DH] modified DH (Craig): a (m), d (m), alpha (rad), per joint 1..7, then the flange (fixed)
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -PI / 2),
    (0.0, 0.316, PI / 2),
    (0.0825, 0.0, PI / 2),
    (-0.0825, 0.384, -PI / 2),
    (0.0, 0.0, PI / 2),
    (0.088, 0.0, PI / 2),
]
FLANGE_DH = (0.0, 0.107, 0.0)

# [FCI-LIM] Limits for Panda: q_min, q_max (rad), dq_max (rad/s), tau_max (N m)
Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
DQ_MAX = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
TAU_MAX = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]

# [GAZ19] links 1..7: mass (kg), centre of mass (m, link frame), inertia about the CoM
# (kg m^2, link-frame axes) as (ixx, ixy, ixz, iyy, iyz, izz)
GAZ19 = [
    (4.970684, (3.875e-03, 2.081e-03, 0.0), (7.0337e-01, -1.3900e-04, 6.7720e-03, 7.0661e-01, 1.9169e-02, 9.1170e-03)),
    (0.646926, (-3.141e-03, -2.872e-02, 3.495e-03), (7.9620e-03, -3.9250e-03, 1.0254e-02, 2.8110e-02, 7.0400e-04, 2.5995e-02)),
    (3.228604, (2.7518e-02, 3.9252e-02, -6.6502e-02), (3.7242e-02, -4.7610e-03, -1.1396e-02, 3.6155e-02, -1.2805e-02, 1.0830e-02)),
    (3.587895, (-5.317e-02, 1.04419e-01, 2.7454e-02), (2.5853e-02, 7.7960e-03, -1.3320e-03, 1.9552e-02, 8.6410e-03, 2.8323e-02)),
    (1.225946, (-1.1953e-02, 4.1065e-02, -3.8437e-02), (3.5549e-02, -2.1170e-03, -4.0370e-03, 2.9474e-02, 2.2900e-04, 8.6270e-03)),
    (1.666555, (6.0149e-02, -1.4117e-02, -1.0517e-02), (1.9640e-03, 1.0900e-04, -1.1580e-03, 4.3540e-03, 3.4100e-04, 5.4330e-03)),
    (7.35522e-01, (1.0517e-02, -4.252e-03, 6.1597e-02), (1.2516e-02, -4.2800e-04, -1.1960e-03, 1.0027e-02, -7.4100e-04, 4.8150e-03)),
]
# [FD] link 0 (base)
LINK0 = (0.629769, (-0.041018, -0.00014, 0.049974), (0.00315, 8.2904e-07, 0.00015, 0.00388, 8.2299e-06, 0.004285))

# [FCI-EE] Franka Hand
HAND_YAW = -PI / 4  # panda_hand = Rz(-pi/4) in the flange frame
HAND_MASS = 0.73
HAND_COM_IN_FLANGE = (-0.01, 0.0, 0.03)
HAND_INERTIA_IN_FLANGE = (0.001, 0.0, 0.0, 0.0025, 0.0, 0.0017)
TCP_Z = 0.1034
# [FD] fingers
FINGER_Z = 0.0584
FINGER_TRAVEL = 0.04
FINGER_VELOCITY = 0.2
FINGER_EFFORT = 100.0
FINGER_MASS = 0.015
FINGER_INERTIA = (2.375e-06, 0.0, 0.0, 2.375e-06, 0.0, 7.5e-07)


# [FDM] link -> [(mesh file under meshes/, rgba)]; every visual origin is the identity (but the right finger's)
MESH_WHITE, MESH_LIGHT, MESH_DARK = (1.0, 1.0, 1.0, 1.0), (0.902, 0.9216, 0.9294, 1.0), (0.251, 0.251, 0.251, 1.0)
MESHES = {
    "panda_link0": [("link0_white.dae", MESH_WHITE), ("link0_light_grey.dae", MESH_LIGHT), ("link0_dark_grey.dae", MESH_DARK)],
    "panda_link1": [("link1_white.dae", MESH_WHITE)],
    "panda_link2": [("link2_white.dae", MESH_WHITE)],
    "panda_link3": [("link3_white.dae", MESH_WHITE), ("link3_dark_grey.dae", MESH_DARK)],
    "panda_link4": [("link4_white.dae", MESH_WHITE), ("link4_dark_grey.dae", MESH_DARK)],
    "panda_link5": [("link5_white.dae", MESH_WHITE), ("link5_dark_grey.dae", (0.25, 0.25, 0.25, 1.0))],
    "panda_link6": [("link6_white.dae", MESH_WHITE), ("link6_dark_grey.dae", MESH_DARK), ("link6_light_grey.dae", MESH_LIGHT),
                    ("link6_blue.dae", (0.0392, 0.5412, 0.7804, 1.0)), ("link6_red.dae", (1.0, 0.0, 0.0, 1.0)),
                    ("link6_green.dae", (0.0, 1.0, 0.0, 1.0))],
    "panda_link7": [("link7_white.dae", MESH_WHITE), ("link7_dark_grey.dae", MESH_DARK), ("link7_light_grey.dae", (0.898, 0.9176, 0.9294, 1.0))],
    "panda_hand": [("hand_white.dae", MESH_WHITE), ("hand_dark_grey.dae", MESH_DARK), ("hand_light_grey.dae", MESH_LIGHT)],
    "panda_leftfinger": [("finger_light_grey.dae", MESH_LIGHT), ("finger_dark_grey.dae", MESH_DARK)],
    "panda_rightfinger": [("finger_light_grey.dae", MESH_LIGHT), ("finger_dark_grey.dae", MESH_DARK)],
}
MESH_RPY = {"panda_rightfinger": (0.0, 0.0, PI)}


def mesh_visuals(link_name):
    rpy = MESH_RPY.get(link_name, (0.0, 0.0, 0.0))
    return "".join(
        f'    <visual>\n      <origin xyz="0.0 0.0 0.0" rpy="{fmt(rpy)}"/>\n'
        f'      <geometry><mesh filename="meshes/{file}" scale="1.0 1.0 1.0"/></geometry>\n'
        f'      <material name="{file[:-4]}"><color rgba="{fmt(rgba)}"/></material>\n    </visual>\n'
        for file, rgba in MESHES[link_name]
    )


def exact_sin_cos(angle):
    """sin and cos, exact (0, +-1) at multiples of pi/2 so that the URDF carries no 1e-17 residues."""
    quarter = angle / (PI / 2)
    if abs(quarter - round(quarter)) < 1e-12:
        return [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)][int(round(quarter)) % 4]
    return math.sin(angle), math.cos(angle)


def dh_origin(a, d, alpha):
    """URDF origin (xyz, rpy) of the modified-DH frame Rx(alpha) Tx(a) Rz(theta) Tz(d), before Rz(theta)."""
    s, c = exact_sin_cos(alpha)
    return (a, -s * d + 0.0, c * d), (alpha, 0.0, 0.0)


def fmt(values):
    return " ".join(repr(float(v) + 0.0) for v in values)


def inertial(mass, com, rpy, inertia):
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    return (
        f'    <inertial>\n      <origin xyz="{fmt(com)}" rpy="{fmt(rpy)}"/>\n      <mass value="{mass!r}"/>\n'
        f'      <inertia ixx="{ixx!r}" ixy="{ixy!r}" ixz="{ixz!r}" iyy="{iyy!r}" iyz="{iyz!r}" izz="{izz!r}"/>\n'
        f'    </inertial>\n'
    )


def segment_visual(p0, p1, radius, material):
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
    mimic_xml = f'    <mimic joint="{mimic}" multiplier="1.0" offset="0"/>\n' if mimic else ""
    return (
        f'  <joint name="{name}" type="{kind}">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy)}"/>\n    <axis xyz="{fmt(axis)}"/>\n'
        f'    <limit lower="{lower!r}" upper="{upper!r}" effort="{effort!r}" velocity="{velocity!r}"/>\n'
        f'{mimic_xml}  </joint>\n'
    )


def rotate_z(v, angle):
    s, c = math.sin(angle), math.cos(angle)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


def arm_xml(meshed=False):
    out = []
    origins = [dh_origin(*row) for row in DH] + [dh_origin(*FLANGE_DH)]
    mass0, com0, inertia0 = LINK0
    body0 = inertial(mass0, com0, (0, 0, 0), inertia0)
    body0 += mesh_visuals("panda_link0") if meshed else segment_visual((0, 0, 0), origins[0][0], 0.07, "panda_white")
    out.append(link("panda_link0", body0))
    for i in range(7):
        mass, com, inertia = GAZ19[i]
        body = inertial(mass, com, (0, 0, 0), inertia)
        if meshed:
            body += mesh_visuals(f"panda_link{i + 1}")
        else:
            body += segment_visual((0, 0, -0.06), (0, 0, 0.06), 0.06, "panda_white")  # joint housing along z
            body += segment_visual((0, 0, 0), origins[i + 1][0], 0.05, "panda_white")  # towards the next joint
        out.append(link(f"panda_link{i + 1}", body))
    for i in range(7):
        xyz, rpy = origins[i]
        out.append(movable(f"panda_joint{i + 1}", "revolute", f"panda_link{i}", f"panda_link{i + 1}", xyz, rpy,
                           (0, 0, 1), Q_MIN[i], Q_MAX[i], TAU_MAX[i], DQ_MAX[i]))
    out.append(link("panda_link8"))
    out.append(fixed("panda_joint8", "panda_link7", "panda_link8", *origins[7]))
    return "".join(out)


def hand_xml(meshed=False):
    out = [fixed("panda_hand_joint", "panda_link8", "panda_hand", rpy=(0, 0, HAND_YAW))]
    # [FCI-EE] gives the hand's centre of mass and inertia in the flange frame: express the centre in the
    # hand frame and keep the inertia axes parallel to the flange (inertial rpy = -HAND_YAW).
    com_in_hand = rotate_z(HAND_COM_IN_FLANGE, -HAND_YAW)
    body = inertial(HAND_MASS, com_in_hand, (0, 0, -HAND_YAW), HAND_INERTIA_IN_FLANGE)
    if meshed:
        body += mesh_visuals("panda_hand")
    else:
        body += segment_visual((0, -0.1, 0.04), (0, 0.1, 0.04), 0.03, "panda_white")
        body += segment_visual((0, 0, 0), (0, 0, 0.04), 0.04, "panda_white")
    out.append(link("panda_hand", body))
    for side, name, sign, mimic in (("left", "panda_finger_joint1", 1, None),
                                    ("right", "panda_finger_joint2", -1, "panda_finger_joint1")):
        finger = inertial(FINGER_MASS, (0, 0, 0), (0, 0, 0), FINGER_INERTIA)
        if meshed:
            finger += mesh_visuals(f"panda_{side}finger")
        else:
            finger += segment_visual((0, sign * 0.008, 0.0), (0, sign * 0.008, 0.054), 0.009, "panda_grey")
        out.append(link(f"panda_{side}finger", finger))
        out.append(movable(name, "prismatic", "panda_hand", f"panda_{side}finger", (0, 0, FINGER_Z), (0, 0, 0),
                           (0, sign, 0), 0.0, FINGER_TRAVEL, FINGER_EFFORT, FINGER_VELOCITY, mimic=mimic))
    out.append(link("tcp"))
    out.append(fixed("panda_hand_tcp_joint", "panda_hand", "tcp", xyz=(0, 0, TCP_Z)))
    return "".join(out)


HEADER = """<?xml version="1.0"?>
<!-- Generated by assets/robots/panda/generate.py: edit that script, not this file. -->
<!-- Franka Emika Panda: kinematics from the modified-DH table of the Franka Control Interface documentation
     (frankaemika/docs control_parameters.rst; flange d = 0.107 m); joint limits from its "Limits for Panda"
     table; link 1-7 masses, centres of mass and inertias from Gaz et al., IEEE RA-L 2019 (identified,
     feasible parameters; authors' transcription in marcocognetti/FrankaEmikaPandaDynModel); link 0 from
     franka_description. {extra} -->
<robot name="{name}">
  <material name="panda_white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="panda_grey"><color rgba="0.3 0.3 0.3 1"/></material>
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=HERE, help="output directory (default: beside this script)")
    out = parser.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    arm = arm_xml()
    bare = HEADER.format(name="panda", extra="Bare arm: panda_link8 is the flange, no hand.") + arm + "</robot>\n"
    extra = ("Franka Hand on the flange, rotated -pi/4 about z; its mass 0.73 kg, centre of mass and inertia are "
             "Franka's factory end-effector setting (libfranka F_T_EE, m_ee, F_x_Cee, I_ee, flange frame). "
             "panda_finger_joint1 = ONE finger's travel in metres (0 closed .. 0.04 open; the width between the "
             "fingers is twice it); panda_finger_joint2 mimics it. Finger joints at 0.0584 m, finger masses "
             "0.015 kg (franka_description). tcp = between the fingertips, 0.1034 m from the flange, "
             "z along the approach, y along the finger motion (libfranka's default EE frame).")
    full = HEADER.format(name="panda_hand", extra=extra) + arm + hand_xml() + "</robot>\n"
    meshes = ("Visuals: the Panda (FER) and Franka Hand meshes of frankarobotics/franka_description "
              "(meshes/SOURCES.md); links, joints and inertials are those of panda.urdf.")
    meshed = (HEADER.format(name="panda_hand", extra=extra + " " + meshes) + arm_xml(meshed=True)
              + hand_xml(meshed=True) + "</robot>\n")
    (out / "panda_arm.urdf").write_text(bare)
    (out / "panda.urdf").write_text(full)
    (out / "panda_meshes.urdf").write_text(meshed)


if __name__ == "__main__":
    main()

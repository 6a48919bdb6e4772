"""The meshed URDFs (assets/robots/*/*_meshes.urdf) put every mesh where its source puts it.

- Kinematics: each meshed URDF equals its primitive URDF in everything but the visuals (the XML with the
  <visual> elements taken out is the same tree), and Pinocchio gives the same frame poses for both at
  random joint states (1e-12).
- ViperX 300s: the ALOHA simulation (gym-aloha's MJCF and STL files, vendored unchanged in
  assets/robots/viperx300/meshes) is compiled by MuJoCo, posed at random joint values, and every vertex
  MuJoCo draws (model.mesh_vert through data.geom_xpos/geom_xmat) is compared with the same mesh file
  placed by Pinocchio's reading of vx300s_meshes.urdf (its visual model: placements, mesh paths, scales)
  at the same joint values, with each arm's base where configs/act-sim.toml puts it: < 0.1 mm.
- UR5 + Robotiq 2F-85 and Panda + Franka Hand: the shipped files are re-exports of the sources' COLLADA
  files (assets/robots/{ur5,panda}/prepare_meshes.py). Their geometry is checked against fingerprints of
  the ORIGINAL files taken with an independent reader (trimesh 5.2.5 + pycollada 0.9.3, scene graph
  applied: triangle count, area, area-weighted centroid, bounding box; below), and their placement
  against the source's own description, transcribed below as a URDF (the xacro expansion of the
  sources' macros with their yaml parameters: joint origins, visual origins), posed by Pinocchio at
  the same joint values: < 0.1 mm. The 2F-85's fingers are approximate (ropa's pads slide on a line,
  the real fingers swing on a four-bar linkage): their figures are bounded, and stated, separately.
"""
import math
import pathlib
import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
ROBOTS = ROOT / "assets/robots"
VX_MESHES = ROBOTS / "viperx300/meshes"


# ---------------------------------------------------------------------------------------------- readers
def read_stl(path):
    """Binary STL -> (n, 3, 3) float64 triangles, in the file's units."""
    data = path.read_bytes()
    n = int.from_bytes(data[80:84], "little")
    assert len(data) == 84 + 50 * n, f"{path}: not a binary STL"
    rec = np.frombuffer(data, dtype=np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")]), count=n, offset=84)
    return rec["v"].astype(np.float64)


COLLADA = "{http://www.collada.org/2005/11/COLLADASchema}"


def read_dae(path):
    """COLLADA -> (n, 3, 3) triangles in metres: <triangles> of every instantiated geometry, with the node
    matrices (only <matrix> is accepted) and the unit applied. Enough for the files ropa ships."""
    root = ET.parse(path).getroot()
    unit = root.find(f"{COLLADA}asset/{COLLADA}unit")
    meter = float(unit.get("meter")) if unit is not None else 1.0
    geoms = {g.get("id"): g for g in root.iter(COLLADA + "geometry")}
    out = []

    def walk(node, world):
        for child in node:
            tag = child.tag[len(COLLADA):]
            if tag == "matrix":
                world = world @ np.array(child.text.split(), float).reshape(4, 4)
            elif tag in ("translate", "rotate", "scale", "lookat", "skew", "instance_node"):
                raise AssertionError(f"{path}: <{tag}> not expected in a shipped file")
        for inst in node.findall(COLLADA + "instance_geometry"):
            mesh = geoms[inst.get("url")[1:]].find(COLLADA + "mesh")
            src = {s.get("id"): np.array(s.find(COLLADA + "float_array").text.split(), float).reshape(-1, 3)
                   for s in mesh.findall(COLLADA + "source")}
            verts = mesh.find(COLLADA + "vertices")
            pos = src[verts.find(COLLADA + "input").get("source")[1:]]
            pos = (np.c_[pos, np.ones(len(pos))] @ world.T)[:, :3] * meter
            assert mesh.find(COLLADA + "polylist") is None
            for tri in mesh.findall(COLLADA + "triangles"):
                inputs = tri.findall(COLLADA + "input")
                stride = max(int(i.get("offset")) for i in inputs) + 1
                off = [int(i.get("offset")) for i in inputs if i.get("semantic") == "VERTEX"][0]
                idx = np.array(tri.find(COLLADA + "p").text.split(), int)[off::stride]
                assert len(idx) == 3 * int(tri.get("count"))
                out.append(pos[idx.reshape(-1, 3)])
        for child in node.findall(COLLADA + "node"):
            walk(child, world)

    url = root.find(f"{COLLADA}scene/{COLLADA}instance_visual_scene").get("url")[1:]
    for scene in root.iter(COLLADA + "visual_scene"):
        if scene.get("id") == url:
            walk(scene, np.eye(4))
    return np.concatenate(out)


def read_mesh(path):
    return read_stl(path) if path.suffix.lower() == ".stl" else read_dae(path)


def unique_vertices(triangles):
    return np.unique(triangles.reshape(-1, 3), axis=0)


def nearest(a, b, chunk=4096):
    """index into b of the nearest point for each point of a (squared distances by a matrix product)."""
    bb = (b * b).sum(1)
    out = np.empty(len(a), dtype=np.int64)
    for i in range(0, len(a), chunk):
        part = a[i:i + chunk]
        out[i:i + chunk] = np.argmin(bb[None, :] - 2 * part @ b.T, axis=1)
    return out


def transform(pose, points):
    return points @ pose[:3, :3].T + pose[:3, 3]


# ----------------------------------------------------------------------------------- pinocchio helpers
def visual_poses(urdf, q_by_joint, base=np.eye(4)):
    """[(link, mesh path, scale, world_from_mesh 4x4)] of every mesh visual of `urdf` at the joint values
    given by name (others 0): Pinocchio's URDF reading (urdfdom) of the visuals."""
    model, _, visual = pin.buildModelsFromUrdf(str(urdf), str(urdf.parent))
    data, vdata = model.createData(), pin.GeometryData(visual)
    q = pin.neutral(model)
    for name, value in q_by_joint.items():
        joint = model.joints[model.getJointId(name)]
        q[joint.idx_q] = value
    pin.updateGeometryPlacements(model, data, visual, vdata, q)
    out = []
    for geom, placement in zip(visual.geometryObjects, vdata.oMg):
        assert geom.meshPath, f"{urdf}: {geom.name} is not a mesh"
        link = model.frames[geom.parentFrame].name
        out.append((link, pathlib.Path(geom.meshPath), np.array(geom.meshScale), base @ placement.homogeneous))
    return out


def rpy_pose(xyz, rpy):
    pose = np.eye(4)
    pose[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
    pose[:3, 3] = xyz
    return pose


# ------------------------------------------------------------------------------------------- kinematics
MESHED = [
    ("viperx300", "vx300s.urdf", "vx300s_meshes.urdf"),
    ("ur5", "ur5.urdf", "ur5_meshes.urdf"),
    ("panda", "panda.urdf", "panda_meshes.urdf"),
]


def without_visuals(path):
    root = ET.parse(path).getroot()
    for link in root.iter("link"):
        for visual in link.findall("visual"):
            link.remove(visual)
    return root


def same_tree(a, b, where="robot"):
    assert a.tag == b.tag and a.attrib == b.attrib, f"{where}: {a.tag} {a.attrib} != {b.tag} {b.attrib}"
    assert (a.text or "").strip() == (b.text or "").strip(), where
    assert len(a) == len(b), f"{where}: {len(a)} != {len(b)} children"
    for x, y in zip(a, b):
        same_tree(x, y, f"{where}/{x.tag}[{x.get('name', '')}]")


@pytest.mark.parametrize("robot, primitive, meshed", MESHED)
def test_meshed_urdf_differs_from_primitive_only_in_visuals(robot, primitive, meshed):
    folder = ROBOTS / robot
    same_tree(without_visuals(folder / primitive), without_visuals(folder / meshed))
    model_a = pin.buildModelFromUrdf(str(folder / primitive))
    model_b = pin.buildModelFromUrdf(str(folder / meshed))
    assert [f.name for f in model_a.frames] == [f.name for f in model_b.frames]
    data_a, data_b = model_a.createData(), model_b.createData()
    rng = np.random.default_rng(11)
    for _ in range(20):
        q = pin.randomConfiguration(model_a)
        for model, data in ((model_a, data_a), (model_b, data_b)):
            pin.forwardKinematics(model, data, q)
            pin.updateFramePlacements(model, data)
        for fa, fb in zip(data_a.oMf, data_b.oMf):
            np.testing.assert_allclose(fa.homogeneous, fb.homogeneous, atol=1e-12)
        v = rng.uniform(-1, 1, model_a.nv)
        np.testing.assert_allclose(pin.rnea(model_a, data_a, q, v, v), pin.rnea(model_b, data_b, q, v, v), atol=1e-12)
    # every visual is a mesh file that exists, named relative to the URDF's folder
    for visual in ET.parse(folder / meshed).getroot().iter("visual"):
        mesh = visual.find("geometry/mesh")
        assert mesh is not None and not mesh.get("filename").startswith(("/", "package:")), mesh
        assert (folder / mesh.get("filename")).is_file(), mesh.get("filename")
        assert visual.find("material/color") is not None


# -------------------------------------------------------------------------------------------- ViperX
VX_JOINTS = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate"]


def aloha_model():
    import mujoco

    main = """<mujoco><include file="vx300s_dependencies.xml"/><worldbody>
      <include file="vx300s_left.xml"/><include file="vx300s_right.xml"/></worldbody></mujoco>"""
    assets = {p.name: p.read_bytes() for p in VX_MESHES.iterdir() if p.suffix in (".stl", ".xml")}
    return mujoco.MjModel.from_xml_string(main, assets)


def act_sim_bases():
    config = tomllib.loads((ROOT / "configs/act-sim.toml").read_text())
    return {side: rpy_pose(config["rig"][side]["world_from_base"]["xyz"], config["rig"][side]["world_from_base"]["rpy"])
            for side in ("left", "right")}


def test_viperx_meshes_match_the_aloha_mujoco_scene():
    import mujoco

    model = aloha_model()
    data = mujoco.MjData(model)
    files = {m.get("name"): m.get("file") for m in ET.parse(VX_MESHES / "vx300s_dependencies.xml").getroot().iter("mesh")}
    bases = act_sim_bases()
    urdf = ROBOTS / "viperx300/vx300s_meshes.urdf"
    cache = {}
    rng = np.random.default_rng(3)
    states = [np.array([0, -0.96, 1.16, 0, -0.3, 0, 0.024])]  # the scene's keyframe
    lo = [model.joint(f"vx300s_left/{j}").range[0] for j in VX_JOINTS + ["left_finger"]]
    hi = [model.joint(f"vx300s_left/{j}").range[1] for j in VX_JOINTS + ["left_finger"]]
    states += [rng.uniform(lo, hi) for _ in range(4)]
    worst, pairs = {"left": 0.0, "right": 0.0}, {}
    for state in states:
        for side in ("left", "right"):
            values = dict(zip(VX_JOINTS + ["left_finger"], state))
            values["right_finger"] = -values["left_finger"]
            for joint, value in values.items():
                data.qpos[model.joint(f"vx300s_{side}/{joint}").qposadr[0]] = value
            mujoco.mj_forward(model, data)
            ropa = {}
            for _, path, scale, pose in visual_poses(urdf, values, bases[side]):
                if path not in cache:
                    cache[path] = unique_vertices(read_stl(path))
                ropa.setdefault(path.name, []).append(transform(pose, cache[path] * scale))
            drawn = {}
            for g in range(model.ngeom):
                if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or not model.geom(g).name.startswith(f"vx300s_{side}/"):
                    continue
                mesh = model.geom_dataid[g]
                verts = model.mesh_vert[model.mesh_vertadr[mesh]:model.mesh_vertadr[mesh] + model.mesh_vertnum[mesh]]
                world = verts.astype(np.float64) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
                drawn.setdefault(files[model.mesh(mesh).name], []).append(world)
                np.testing.assert_allclose(model.geom_rgba[g], [0.5, 0.5, 0.5, 1])
            assert sorted(ropa) == sorted(drawn), side
            for name in drawn:
                assert len(ropa[name]) == len(drawn[name]) == 1, name
                a, b = ropa[name][0], drawn[name][0]
                if (side, name) not in pairs:  # nearest neighbours both ways, once; the same pairs after
                    pairs[side, name] = nearest(a, b), nearest(b, a)
                ab, ba = pairs[side, name]
                distance = max(np.linalg.norm(a - b[ab], axis=1).max(), np.linalg.norm(b - a[ba], axis=1).max())
                assert distance < 1e-4, f"{side} {name}: {distance * 1e3:.4f} mm"
                worst[side] = max(worst[side], distance)
    print(f"ViperX: largest vertex distance to MuJoCo's drawn mesh: left arm {worst['left'] * 1e6:.3f} um, "
          f"right arm {worst['right'] * 1e6:.3f} um")


# ------------------------------------------------------------------------------------ UR5 and Panda
# Fingerprints of the SOURCE files, each as its COLLADA scene draws it (all nodes, transforms and unit
# applied), taken with trimesh 5.2.5 + pycollada 0.9.3 (trimesh.load(file, force="scene",
# process=False), every graph node's geometry moved by its transform): triangles, area (cm^2),
# area-weighted centroid, bounding box (m). Keyed by the shipped files' stem (the parts of one source
# file are `<stem>_<colour>.dae`).
SOURCE_FINGERPRINTS = {
    # UniversalRobots/Universal_Robots_ROS2_Description 2221ec0f, meshes/ur5/visual/<stem>.dae
    "ur5/base": (1932, 467.983965, (-0.0000379, -0.0025287, 0.0104075), (-0.0733658, -0.1100000, 0.0000000), (0.0733659, 0.0733658, 0.0239998)),
    "ur5/forearm": (21028, 1676.278520, (-0.0000003, 0.0033324, 0.2024194), (-0.0579998, -0.0572000, -0.0579997), (0.0579997, 0.0545000, 0.4311800)),
    "ur5/shoulder": (13492, 989.024016, (-0.0000003, 0.0082748, 0.0059822), (-0.0594998, -0.0595000, -0.0652001), (0.0594998, 0.0704998, 0.0685107)),
    "ur5/upperarm": (29436, 3101.404873, (0.0000000, 0.0038155, 0.2124997), (-0.0594997, -0.0652000, -0.0594998), (0.0594998, 0.0685109, 0.4844999)),
    "ur5/wrist1": (14074, 460.750995, (0.0000007, 0.0888182, -0.0068793), (-0.0387499, 0.0475000, -0.0571999), (0.0387499, 0.1323537, 0.0475000)),
    "ur5/wrist2": (14074, 460.750996, (-0.0000006, -0.0068794, 0.0902519), (-0.0387499, -0.0572000, 0.0491500), (0.0387499, 0.0475000, 0.1333999)),
    "ur5/wrist3": (1658, 192.741577, (0.0000000, 0.0644643, 0.0013951), (-0.0375000, 0.0473250, -0.0375000), (0.0375000, 0.0818249, 0.0430000)),
    # PickNikRobotics/ros2_robotiq_gripper 3b6cf8ff, robotiq_description/meshes/visual/2f_85/<stem>.dae
    "robotiq_2f85/left_finger": (2930, 74.075708, (0.0035288, -0.0007979, 0.0200477), (-0.0144979, -0.0143999, -0.0062628), (0.0140803, 0.0128000, 0.0531517)),
    "robotiq_2f85/left_finger_tip": (2618, 58.608167, (-0.0145043, -0.0007992, 0.0175776), (-0.0252586, -0.0143000, -0.0060000), (0.0059772, 0.0127000, 0.0510154)),
    "robotiq_2f85/left_inner_knuckle": (1778, 56.762158, (0.0186745, 0.0001507, 0.0222910), (-0.0059997, -0.0173499, -0.0059677), (0.0431572, 0.0176499, 0.0494181)),
    "robotiq_2f85/left_knuckle": (1216, 24.967665, (0.0150665, 0.0002000, -0.0006648), (-0.0075999, -0.0080500, -0.0097163), (0.0375248, 0.0084500, 0.0102510)),
    "robotiq_2f85/right_finger": (2930, 74.075776, (-0.0035288, -0.0000021, 0.0200477), (-0.0140803, -0.0136000, -0.0062628), (0.0144979, 0.0136000, 0.0531517)),
    "robotiq_2f85/right_finger_tip": (2618, 58.608166, (0.0145043, 0.0000492, 0.0175776), (-0.0059772, -0.0134500, -0.0060000), (0.0252586, 0.0135500, 0.0510154)),
    "robotiq_2f85/right_inner_knuckle": (1778, 56.762200, (-0.0191371, 0.0000507, 0.0218952), (-0.0431572, -0.0174500, -0.0059677), (0.0059997, 0.0175500, 0.0494181)),
    "robotiq_2f85/right_knuckle": (1216, 24.967665, (-0.0150665, 0.0002000, -0.0006648), (-0.0375248, -0.0080500, -0.0097163), (0.0075999, 0.0084500, 0.0102510)),
    "robotiq_2f85/robotiq_base": (29278, 322.240238, (-0.0001397, -0.0001374, 0.0338886), (-0.0424433, -0.0375000, -0.0033394), (0.0424430, 0.0375000, 0.0900000)),
    "robotiq_2f85/ur_to_robotiq_adapter": (2644, 139.201901, (0.0001450, 0.0000008, 0.0053704), (-0.0375000, -0.0375000, -0.0030000), (0.0375000, 0.0375000, 0.0139000)),
    # frankarobotics/franka_description 566ba44a, meshes/robot_arms/fer/visual/<stem>.dae and
    # meshes/robot_ee/franka_hand_white/visual/{hand,finger}.dae
    "finger": (624, 67.919688, (-0.0000007, 0.0122672, 0.0270327), (-0.0105009, -0.0000838, 0.0001333), (0.0105016, 0.0263455, 0.0538999)),
    "hand": (7078, 600.641788, (0.0000361, -0.0031700, 0.0242789), (-0.0315195, -0.1039465, -0.0259458), (0.0315251, 0.1005699, 0.0660000)),
    "link0": (20483, 1382.095462, (-0.0330056, -0.0029280, 0.0478978), (-0.1540856, -0.0945960, 0.0000000), (0.0715443, 0.0945728, 0.1400001)),
    "link1": (12516, 1080.819715, (0.0000033, -0.0300683, -0.0705771), (-0.0550146, -0.1293920, -0.1920000), (0.0550011, 0.0550144, 0.0550024)),
    "link2": (12716, 1087.800660, (0.0000044, -0.0715279, 0.0298753), (-0.0550299, -0.1940002, -0.0550011), (0.0550030, 0.0550240, 0.1293920)),
    "link3": (14233, 1093.657984, (0.0466247, 0.0310422, -0.0343584), (-0.0550134, -0.0550060, -0.1210000), (0.1374981, 0.1110572, 0.0550017)),
    "link4": (14621, 1104.067437, (-0.0363190, 0.0354469, 0.0307470), (-0.1375094, -0.0549997, -0.0549945), (0.0549980, 0.1240000, 0.1110582)),
    "link5": (18327, 1321.894601, (-0.0000715, 0.0543079, -0.1026939), (-0.0550071, -0.0549952, -0.2590000), (0.0549892, 0.1299349, 0.0521987)),
    "link6": (21620, 998.496485, (0.0474875, 0.0036282, 0.0073344), (-0.0479042, -0.0512000, -0.0439896), (0.1320213, 0.0816631, 0.0562536)),
    "link7": (12082, 416.926655, (0.0116432, 0.0117396, 0.0800507), (-0.0440262, -0.0440233, 0.0520000), (0.0813068, 0.0812741, 0.1068000)),
}
COLOURS = r"(white|light_grey|grey|dark_grey|black|red|green|blue)(_2)*"


def stem(path, meshes_dir):
    import re

    rel = path.relative_to(meshes_dir).as_posix()
    match = re.fullmatch(rf"(.*?)_{COLOURS}\.dae", rel)
    assert match, rel
    return match.group(1)


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_reexported_meshes_keep_the_source_geometry(robot):
    """The shipped parts of each source file, together, have the source file's fingerprint."""
    meshes_dir = ROBOTS / robot / "meshes"
    parts = {}
    for path in sorted(meshes_dir.rglob("*.dae")):
        parts.setdefault(stem(path, meshes_dir), []).append(read_dae(path))
    assert sorted(parts) == sorted(k for k in SOURCE_FINGERPRINTS if (k.count("/") == 1) == (robot == "ur5"))
    for name, tris in parts.items():
        t = np.concatenate(tris)
        area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        centroid = (area[:, None] * t.mean(1)).sum(0) / area.sum()
        n, ref_area, ref_centroid, lo, hi = SOURCE_FINGERPRINTS[name]
        assert len(t) == n, name
        assert abs(area.sum() * 1e4 - ref_area) < 1e-4 * ref_area, name
        np.testing.assert_allclose(centroid, ref_centroid, atol=2e-7, err_msg=name)
        np.testing.assert_allclose(t.reshape(-1, 3).min(0), lo, atol=2e-7, err_msg=name)
        np.testing.assert_allclose(t.reshape(-1, 3).max(0), hi, atol=2e-7, err_msg=name)


# The sources' own descriptions, transcribed (xacro expanded by hand): kinematic chains as URDF, and
# each source mesh's visual origin in its link.
# [URD] Universal_Robots_ROS2_Description 2221ec0f urdf/ur_macro.xacro with config/ur5/
#       default_kinematics.yaml (as written there, with its 1e-11 residues), physical_parameters.yaml
#       (shoulder_offset, elbow_offset) and visual_parameters.yaml (wrist visual offsets).
# [R2F] ros2_robotiq_gripper 3b6cf8ff urdf/ur_to_robotiq_adapter.urdf.xacro with rotation = pi/2 (the
#       mount that puts the fingers' motion along tool0's y, as ropa's model has it) and
#       urdf/robotiq_2f_85_macro.urdf.xacro (mimic joints written as plain joints, set below).
def _joint(name, parent, child, xyz="0 0 0", rpy="0 0 0", kind="revolute", axis="0 0 1"):
    limit = '<limit lower="-10" upper="10" effort="1" velocity="1"/>' if kind != "fixed" else ""
    axis_xml = f'<axis xyz="{axis}"/>' if kind != "fixed" else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/>{axis_xml}{limit}</joint><link name="{child}"/>')


UR5_SOURCE = "".join([
    '<robot name="ur5_source"><link name="base_link"/>',
    _joint("base_link-base_link_inertia", "base_link", "base_link_inertia", rpy="0 0 3.141592653589793", kind="fixed"),
    _joint("shoulder_pan_joint", "base_link_inertia", "shoulder_link", xyz="0 0 0.089159"),
    _joint("shoulder_lift_joint", "shoulder_link", "upper_arm_link", rpy="1.570796327 0 0"),
    _joint("elbow_joint", "upper_arm_link", "forearm_link", xyz="-0.425 0 0"),
    _joint("wrist_1_joint", "forearm_link", "wrist_1_link", xyz="-0.39225 0 0.10915"),
    _joint("wrist_2_joint", "wrist_1_link", "wrist_2_link", xyz="0 -0.09465 -1.941303950897609e-11", rpy="1.570796327 0 0"),
    _joint("wrist_3_joint", "wrist_2_link", "wrist_3_link", xyz="0 0.0823 -1.688001216681175e-11",
           rpy="1.570796326589793 3.141592653589793 3.141592653589793"),
    _joint("wrist_3-flange", "wrist_3_link", "flange", rpy="0 -1.5707963267948966 -1.5707963267948966", kind="fixed"),
    _joint("flange-tool0", "flange", "tool0", rpy="1.5707963267948966 0 1.5707963267948966", kind="fixed"),
    _joint("ur_to_robotiq_joint", "tool0", "ur_to_robotiq_link", rpy="0 0 1.5707963267948966", kind="fixed"),
    _joint("gripper_side_joint", "ur_to_robotiq_link", "robotiq_85_base_link", xyz="0 0 0.011", kind="fixed"),
    _joint("left_knuckle", "robotiq_85_base_link", "left_knuckle_link", xyz="0.03060114 0.0 0.05490452", axis="0 -1 0"),
    _joint("right_knuckle", "robotiq_85_base_link", "right_knuckle_link", xyz="-0.03060114 0.0 0.05490452", axis="0 -1 0"),
    _joint("left_finger", "left_knuckle_link", "left_finger_link", xyz="0.03152616 0.0 -0.00376347", kind="fixed"),
    _joint("right_finger", "right_knuckle_link", "right_finger_link", xyz="-0.03152616 0.0 -0.00376347", kind="fixed"),
    _joint("left_inner_knuckle", "robotiq_85_base_link", "left_inner_knuckle_link", xyz="0.0127 0.0 0.06142", axis="0 -1 0"),
    _joint("right_inner_knuckle", "robotiq_85_base_link", "right_inner_knuckle_link", xyz="-0.0127 0.0 0.06142", axis="0 -1 0"),
    _joint("left_finger_tip", "left_finger_link", "left_finger_tip_link", xyz="0.00563134 0.0 0.04718515", axis="0 -1 0"),
    _joint("right_finger_tip", "right_finger_link", "right_finger_tip_link", xyz="-0.00563134 0.0 0.04718515", axis="0 -1 0"),
    "</robot>",
])
HALF_PI = math.pi / 2
UR5_SOURCE_VISUALS = {  # stem -> (source link, xyz, rpy)
    "ur5/base": ("base_link_inertia", (0, 0, 0), (0, 0, math.pi)),
    "ur5/shoulder": ("shoulder_link", (0, 0, 0), (0, 0, math.pi)),
    "ur5/upperarm": ("upper_arm_link", (0, 0, 0.13585), (HALF_PI, 0, -HALF_PI)),
    "ur5/forearm": ("forearm_link", (0, 0, 0.0165), (HALF_PI, 0, -HALF_PI)),
    "ur5/wrist1": ("wrist_1_link", (0, 0, -0.093), (HALF_PI, 0, 0)),
    "ur5/wrist2": ("wrist_2_link", (0, 0, -0.095), (0, 0, 0)),
    "ur5/wrist3": ("wrist_3_link", (0, 0, -0.0818), (HALF_PI, 0, 0)),
    "robotiq_2f85/ur_to_robotiq_adapter": ("ur_to_robotiq_link", (0, 0, 0), (0, 0, 0)),
    "robotiq_2f85/robotiq_base": ("robotiq_85_base_link", (0, 0, 0), (0, 0, 0)),
    **{f"robotiq_2f85/{side}_{part}": (f"{side}_{part}_link", (0, 0, 0), (0, 0, 0))
       for side in ("left", "right") for part in ("knuckle", "finger", "inner_knuckle", "finger_tip")},
}
UR5_FINGER_PARTS = {"left_finger_tip", "right_finger_tip"}
UR5_SWINGING_PARTS = {f"{side}_{part}" for side in ("left", "right") for part in ("knuckle", "finger", "inner_knuckle")}

# [FDM] franka_description 566ba44a robots/fer/fer.urdf.xacro -> robots/common/franka_arm.xacro with
#       robots/fer/kinematics.yaml, end_effectors/common/franka_hand.xacro (rpy_ee 0 0 -pi/4; the
#       second finger mimics the first); every visual origin is the identity.
PANDA_SOURCE = "".join([
    '<robot name="fer_source"><link name="fer_link0"/>',
    _joint("fer_joint1", "fer_link0", "fer_link1", xyz="0 0 0.333"),
    _joint("fer_joint2", "fer_link1", "fer_link2", rpy="-1.570796326794897 0 0"),
    _joint("fer_joint3", "fer_link2", "fer_link3", xyz="0 -0.316 0", rpy="1.570796326794897 0 0"),
    _joint("fer_joint4", "fer_link3", "fer_link4", xyz="0.0825 0 0", rpy="1.570796326794897 0 0"),
    _joint("fer_joint5", "fer_link4", "fer_link5", xyz="-0.0825 0.384 0", rpy="-1.570796326794897 0 0"),
    _joint("fer_joint6", "fer_link5", "fer_link6", rpy="1.570796326794897 0 0"),
    _joint("fer_joint7", "fer_link6", "fer_link7", xyz="0.088 0 0", rpy="1.570796326794897 0 0"),
    _joint("fer_joint8", "fer_link7", "fer_link8", xyz="0 0 0.107", kind="fixed"),
    _joint("fer_hand_joint", "fer_link8", "fer_hand", rpy="0 0 -0.7853981633974483", kind="fixed"),
    _joint("fer_finger_joint1", "fer_hand", "fer_leftfinger", xyz="0 0 0.0584", kind="prismatic", axis="0 1 0"),
    _joint("fer_finger_joint2", "fer_hand", "fer_rightfinger", xyz="0 0 0.0584", rpy="0 0 3.141592653589793",
           kind="prismatic", axis="0 1 0"),
    "</robot>",
])
PANDA_SOURCE_VISUALS = {(f"panda_link{i}", f"link{i}"): (f"fer_link{i}", (0, 0, 0), (0, 0, 0)) for i in range(8)}
PANDA_SOURCE_VISUALS.update({("panda_hand", "hand"): ("fer_hand", (0, 0, 0), (0, 0, 0)),
                             ("panda_leftfinger", "finger"): ("fer_leftfinger", (0, 0, 0), (0, 0, 0)),
                             ("panda_rightfinger", "finger"): ("fer_rightfinger", (0, 0, 0), (0, 0, 0))})


def source_frames(urdf_text, values):
    model = pin.buildModelFromXML(urdf_text)
    data = model.createData()
    q = pin.neutral(model)
    for name, value in values.items():
        q[model.joints[model.getJointId(name)].idx_q] = value
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    return {f.name: data.oMf[i].homogeneous for i, f in enumerate(model.frames)}


def robotiq_source_values(opening, pad_face_x):
    """[R2F] joint values at which the pads' contact faces (the planes x = -+pad_face_x of the finger-tip
    frames) are `opening` apart, by bisection on the source chain itself."""
    def values(theta):
        return {"left_knuckle": theta, "right_knuckle": -theta, "left_inner_knuckle": theta,
                "right_inner_knuckle": -theta, "left_finger_tip": -theta, "right_finger_tip": theta}

    def gap(theta):
        frames = source_frames(UR5_SOURCE, values(theta))
        base_from = np.linalg.inv(frames["robotiq_85_base_link"])
        left = (base_from @ frames["left_finger_tip_link"])[0, 3] - pad_face_x
        right = (base_from @ frames["right_finger_tip_link"])[0, 3] + pad_face_x
        return left - right

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if gap(mid) > opening else (lo, mid)
    return values((lo + hi) / 2)


def test_ur5_meshes_sit_where_the_sources_put_them():
    urdf = ROBOTS / "ur5/ur5_meshes.urdf"
    meshes_dir = ROBOTS / "ur5/meshes"
    root = ET.parse(urdf).getroot()
    ratio = float(root.find("joint[@name='robotiq_left_finger_joint']/mimic").get("multiplier"))
    pad_face_x = -read_dae(meshes_dir / "robotiq_2f85/left_finger_tip_black.dae")[..., 0].min()  # the pad's face
    arm = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    rng = np.random.default_rng(5)
    cache, worst = {}, {"arm and gripper body": 0.0, "finger tips": 0.0, "swinging finger parts": 0.0}
    for opening in [0.0, 0.085, 0.0425] + list(rng.uniform(0, 0.085, 3)):
        values = dict(zip(arm, rng.uniform(-np.pi, np.pi, 6)))
        src = source_frames(UR5_SOURCE, {**values, **robotiq_source_values(opening, pad_face_x)})
        ropa_values = {**values, "robotiq_opening_joint": opening, "robotiq_left_finger_joint": ratio * opening,
                       "robotiq_right_finger_joint": ratio * opening}
        for link, path, scale, pose in visual_poses(urdf, ropa_values):
            name = stem(path, meshes_dir)
            source_link, xyz, rpy = UR5_SOURCE_VISUALS[name]
            source_pose = src[source_link] @ rpy_pose(xyz, rpy)
            if path not in cache:
                cache[path] = unique_vertices(read_dae(path))
            v = cache[path] * scale
            distance = float(np.linalg.norm(transform(pose, v) - transform(source_pose, v), axis=1).max())
            part = name.split("/")[1]
            kind = ("finger tips" if part in UR5_FINGER_PARTS else
                    "swinging finger parts" if part in UR5_SWINGING_PARTS else "arm and gripper body")
            worst[kind] = max(worst[kind], distance)
            if kind == "arm and gripper body":
                assert distance < 1e-7, f"{name} on {link}: {distance * 1e3:.6f} mm"
            # ropa's pads slide on the chord of the real pads' arc: the tips are off by up to its sagitta,
            # 4.81 mm at mid-stroke, and by 0.18 / 0.34 mm at the ends (closed / open)
            elif kind == "finger tips":
                bound = 0.4e-3 if opening in (0.0, 0.085) else 4.9e-3
                assert distance < bound, f"{name}: {distance * 1e3:.3f} mm at opening {opening}"
            else:  # posed as the source poses them at mid-stroke: exact there, up to 24.9 mm off at the ends
                assert distance < (1e-7 if opening == 0.0425 else 0.026), f"{name}: {distance * 1e3:.3f} mm"
    print("UR5 + 2F-85, largest vertex distance to the source's placement: "
          + ", ".join(f"{k} {v * 1e3:.4g} mm" for k, v in worst.items()))


def test_panda_meshes_sit_where_the_source_puts_them():
    urdf = ROBOTS / "panda/panda_meshes.urdf"
    meshes_dir = ROBOTS / "panda/meshes"
    lo = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
    hi = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
    rng = np.random.default_rng(6)
    cache, worst = {}, 0.0
    for _ in range(5):
        q, finger = rng.uniform(lo, hi), rng.uniform(0, 0.04)
        src = source_frames(PANDA_SOURCE, {**{f"fer_joint{i + 1}": v for i, v in enumerate(q)},
                                           "fer_finger_joint1": finger, "fer_finger_joint2": finger})
        ropa_values = {**{f"panda_joint{i + 1}": v for i, v in enumerate(q)},
                       "panda_finger_joint1": finger, "panda_finger_joint2": finger}
        seen = set()
        for link, path, scale, pose in visual_poses(urdf, ropa_values):
            key = (link, stem(path, meshes_dir))
            seen.add(key)
            source_link, xyz, rpy = PANDA_SOURCE_VISUALS[key]
            if path not in cache:
                cache[path] = unique_vertices(read_dae(path))
            v = cache[path] * scale
            distance = float(np.linalg.norm(transform(pose, v) - transform(src[source_link] @ rpy_pose(xyz, rpy), v), axis=1).max())
            assert distance < 1e-7, f"{key}: {distance * 1e3:.6f} mm"
            worst = max(worst, distance)
        assert seen == set(PANDA_SOURCE_VISUALS)
    print(f"Panda + hand, largest vertex distance to the source's placement: {worst * 1e3:.3g} mm")

"""The robot model's reference data stays honest:
- the committed Pinocchio fixtures are what the committed script produces with the pinned Pinocchio;
- the shipped URDFs (primitive and meshed) are what assets/robots/*/generate.py write, and each script
  writes nothing else;
- the Panda URDFs equal an independent product of Franka's modified-DH table (and Franka's documented
  robot-state example), the ViperX 300 URDF equals Trossen's published product of exponentials;
- the `ropa robot` CLI agrees with Pinocchio, called here directly, on random states.
"""
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pinocchio as pin
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
ROPA = os.environ.get("ROPA_BIN", str(ROOT / "target/debug/ropa"))


def test_pinocchio_fixtures_are_reproducible(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "tests/python/make_pinocchio_fixtures.py"), "--out", str(tmp_path)], check=True)
    for committed in sorted((ROOT / "tests/fixtures/pinocchio").glob("*.json")):
        fresh = json.loads((tmp_path / committed.name).read_text())
        old = json.loads(committed.read_text())
        assert fresh["joint_names"] == old["joint_names"]
        assert len(fresh["states"]) == len(old["states"])
        for a, b in zip(fresh["states"], old["states"]):
            np.testing.assert_allclose(a["tau"], b["tau"], rtol=1e-12, atol=1e-12)
            for name in a["frames"]:
                np.testing.assert_allclose(a["frames"][name], b["frames"][name], atol=1e-12)
            for name in a["jacobians"]:
                np.testing.assert_allclose(a["jacobians"][name], b["jacobians"][name], atol=1e-12)


@pytest.mark.parametrize("robot, files", [
    ("ur5", ("ur5.urdf", "ur5_arm.urdf", "ur5_meshes.urdf")),
    ("panda", ("panda.urdf", "panda_arm.urdf", "panda_meshes.urdf")),
    ("viperx300", ("vx300s.urdf", "vx300s_arm.urdf", "vx300s_meshes.urdf")),
])
def test_shipped_urdfs_match_generator(tmp_path, robot, files):
    subprocess.run([sys.executable, str(ROOT / f"assets/robots/{robot}/generate.py"), "--out", str(tmp_path)], check=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files)
    for name in files:
        assert (tmp_path / name).read_text() == (ROOT / f"assets/robots/{robot}" / name).read_text(), name


def pin_frame(urdf, frame, q):
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    full = np.zeros(model.nq)
    full[: len(q)] = q
    pin.forwardKinematics(model, data, full)
    pin.updateFramePlacements(model, data)
    return data.oMf[model.getFrameId(frame)].homogeneous


# Franka Control Interface documentation, "Denavit-Hartenberg parameters" (Craig's convention): a, d, alpha
PANDA_DH = [(0, 0.333, 0), (0, 0, -np.pi / 2), (0, 0.316, np.pi / 2), (0.0825, 0, np.pi / 2),
            (-0.0825, 0.384, -np.pi / 2), (0, 0, np.pi / 2), (0.088, 0, np.pi / 2)]


def modified_dh(a, d, alpha, theta):
    """Craig: Rx(alpha) Tx(a) Rz(theta) Tz(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1]])


def panda_flange_by_dh(q):
    pose = np.eye(4)
    for (a, d, alpha), theta in zip(PANDA_DH, q):
        pose = pose @ modified_dh(a, d, alpha, theta)
    return pose @ modified_dh(0, 0.107, 0, 0)


# libfranka's default F_T_EE for the Franka Hand (column-major in the docs): Rz(-pi/4), 0.1034 m along z
F_T_EE = np.array([[np.sqrt(0.5), np.sqrt(0.5), 0, 0], [-np.sqrt(0.5), np.sqrt(0.5), 0, 0], [0, 0, 1, 0.1034], [0, 0, 0, 1]])


def test_panda_urdf_equals_franka_dh_table():
    """The generated URDF against an independent product of Franka's modified-DH table."""
    # check values (computed by this DH product, written out so that a change of the product shows)
    flange0 = panda_flange_by_dh(np.zeros(7))
    np.testing.assert_allclose(flange0[:3, 3], [0.088, 0, 0.926], atol=1e-12)
    ready = [0, -np.pi / 4, 0, -3 * np.pi / 4, 0, np.pi / 2, np.pi / 4]
    flange_ready = panda_flange_by_dh(ready)
    np.testing.assert_allclose(flange_ready[:3, 3], [0.3068905665929, 0, 0.5902820523028], atol=1e-12)
    np.testing.assert_allclose((flange_ready @ F_T_EE)[:3, :3], np.diag([1, -1, -1]), atol=1e-12)
    for urdf in ("panda_arm.urdf", "panda.urdf"):
        path = ROOT / "assets/robots/panda" / urdf
        for q in [np.zeros(7), ready]:
            np.testing.assert_allclose(pin_frame(path, "panda_link8", q), panda_flange_by_dh(q), atol=1e-12)
        rng = np.random.default_rng(7)
        for _ in range(100):
            q = rng.uniform(-2.9, 2.9, 7)
            np.testing.assert_allclose(pin_frame(path, "panda_link8", q), panda_flange_by_dh(q), atol=1e-12)
            if urdf == "panda.urdf":
                np.testing.assert_allclose(pin_frame(path, "tcp", q), panda_flange_by_dh(q) @ F_T_EE, atol=1e-12)


def test_panda_tcp_equals_franka_robot_state_example():
    """Franka's documented `echo_robot_state` output: O_T_EE (printed with 6 digits) for the printed q."""
    q = [0.0167305, -0.762614, -0.0207622, -2.34352, -0.0305686, 1.53975, 0.753872]
    o_t_ee = np.array([0.998578, 0.0328747, -0.0417381, 0, 0.0335224, -0.999317, 0.0149157, 0, -0.04122, -0.016294,
                       -0.999017, 0, 0.305468, -0.00814133, 0.483198, 1]).reshape(4, 4).T
    tcp = pin_frame(ROOT / "assets/robots/panda/panda.urdf", "tcp", q)
    np.testing.assert_allclose(tcp[:3, 3], o_t_ee[:3, 3], atol=5e-6)
    np.testing.assert_allclose(tcp[:3, :3], o_t_ee[:3, :3], atol=3e-5)


# Trossen interbotix_xsarms_docs, ViperX-300 6DOF: product of exponentials (space frame) of ee_gripper_link
VX300S_M = np.array([[1, 0, 0, 0.536494], [0, 1, 0, 0], [0, 0, 1, 0.42705], [0, 0, 0, 1]])
VX300S_SLIST = np.array([[0, 0, 1, 0, 0, 0], [0, 1, 0, -0.12705, 0, 0], [0, 1, 0, -0.42705, 0, 0.05955],
                         [1, 0, 0, 0, 0.42705, 0], [0, 1, 0, -0.42705, 0, 0.35955], [1, 0, 0, 0, 0.42705, 0]])


def screw_exp(screw, theta):
    w, v = screw[:3], screw[3:]
    wx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    rot = np.eye(3) + np.sin(theta) * wx + (1 - np.cos(theta)) * wx @ wx
    trans = (np.eye(3) * theta + (1 - np.cos(theta)) * wx + (theta - np.sin(theta)) * wx @ wx) @ v
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, trans
    return out


def test_viperx_urdf_equals_trossen_product_of_exponentials():
    rng = np.random.default_rng(8)
    for urdf in ("vx300s.urdf",):
        path = ROOT / "assets/robots/viperx300" / urdf
        np.testing.assert_allclose(pin_frame(path, "ee_gripper_link", np.zeros(6)), VX300S_M, atol=1e-12)
        for _ in range(100):
            q = rng.uniform(-1.8, 1.2, 6)
            pose = np.eye(4)
            for screw, theta in zip(VX300S_SLIST, q):
                pose = pose @ screw_exp(screw, theta)
            np.testing.assert_allclose(pin_frame(path, "ee_gripper_link", q), pose @ VX300S_M, atol=1e-12)
            np.testing.assert_allclose(pin_frame(path, "tcp", q), pose @ VX300S_M, atol=1e-12)


def ropa(*args):
    out = subprocess.run([ROPA, *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


@pytest.mark.parametrize("seed", range(5))
def test_cli_matches_pinocchio_on_bare_ur5(seed):
    urdf = ROOT / "assets/robots/ur5/ur5_arm.urdf"
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3, 3, 6)
    v = rng.uniform(-1, 1, 6)
    a = rng.uniform(-1, 1, 6)
    lst = lambda x: ",".join(repr(float(t)) for t in x)
    fk = ropa("robot", "fk", "--urdf", str(urdf), "--tip", "tool0", f"--q={lst(q)}")
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    ref = data.oMf[model.getFrameId("tool0")]
    np.testing.assert_allclose(fk["matrix"], ref.homogeneous, atol=1e-9)
    tau = ropa("robot", "rnea", "--urdf", str(urdf), f"--q={lst(q)}", f"--v={lst(v)}", f"--a={lst(a)}")["tau"]
    np.testing.assert_allclose(tau, pin.rnea(model, data, q, v, a), rtol=1e-9, atol=1e-9)
    # IK from a seed near q lands back on the Pinocchio pose
    quat = pin.Quaternion(ref.rotation)
    target = [*ref.translation, quat.x, quat.y, quat.z, quat.w]
    seed_q = np.clip(q + rng.uniform(-0.2, 0.2, 6), [-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi], [2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi])
    ik = ropa("robot", "ik", "--urdf", str(urdf), "--tip", "tool0", f"--target={lst(target)}", f"--seed={lst(seed_q)}")
    pin.forwardKinematics(model, data, np.array(ik["q"]))
    pin.updateFramePlacements(model, data)
    reached = data.oMf[model.getFrameId("tool0")]
    assert np.linalg.norm(reached.translation - ref.translation) < 1e-9
    assert np.linalg.norm(pin.log3(reached.rotation @ ref.rotation.T)) < 1e-9

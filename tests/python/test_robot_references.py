"""The robot model's reference data stays honest:
- the committed Pinocchio fixtures are what the committed script produces with the pinned Pinocchio;
- the shipped URDFs are what assets/robots/ur5/generate.py writes;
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


def test_shipped_urdfs_match_generator(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "assets/robots/ur5/generate.py"), "--out", str(tmp_path)], check=True)
    for name in ("ur5.urdf", "ur5_arm.urdf"):
        assert (tmp_path / name).read_text() == (ROOT / "assets/robots/ur5" / name).read_text(), name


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

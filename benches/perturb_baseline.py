"""The peer approach to contact-state perturbation (D-CODA), for the speed ratio of benches/perturb.rs.

One shared translation t = c * m_ub for both TCPs, c in [-1, 1]^3, found by scipy's dual_annealing
over D-CODA's piecewise-constant cost: +10 for each violated condition -- magnitude |t| below m_lb,
IK failure (per arm), TCP too near the table (per arm), TCPs closer than d_eff. Unlike D-CODA as it
ships (its time-out is read from a stale global and fires at the first callback), the search stops
correctly at the first evaluation of cost 0 (and at max_evaluations otherwise).

The rig is the same kind of problem as the Rust bench: two UR5 arms (roboticstoolbox-python's
`rtb.models.DH.UR5()`) at y = +-0.45 m facing each other, TCP 0.15 m past the flange, random joint
states around the same working pose (+-0.4 rad) with both TCPs above the table, the same bounds
(m in [0.05, 0.10] m, table clearance 0.02 m, d_eff 0.04 m, 3000 evaluations at most).
IK is roboticstoolbox's: the C++ `ik_LM` when present, and its Python `ikine_LM`, seeded at the
recorded joints, within joint limits.

Run: `make bench-perturb-baseline` (own cached venv from benches/perturb-requirements.txt), or
`python benches/perturb_baseline.py [--states N] [--ik cpp|python|both]`. Prints ms per state.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import numpy as np
from scipy.optimize import dual_annealing

import roboticstoolbox as rtb
from spatialmath import SE3

M_LB, M_UB = 0.05, 0.10
TABLE_Z, TABLE_CLEARANCE, D_EFF = 0.0, 0.02, 0.04
MAX_EVALUATIONS = 3000
TCP_OFFSET = 0.15
HOME = np.array([0.0, -1.3, 1.7, -1.95, -math.pi / 2, 0.0])


class _Found(Exception):
    """Raised inside the cost at the first feasible point: the correct early stop."""


def make_arm(y: float, yaw: float):
    robot = rtb.models.DH.UR5()
    # the URDF's base_link -> base_link_inertia is Rz(pi); the DH chain starts there
    robot.base = SE3(0.0, y, 0.0) * SE3.Rz(yaw) * SE3.Rz(math.pi)
    robot.tool = SE3.Tz(TCP_OFFSET)
    return robot


def random_states(arms, n: int, rng: np.random.Generator):
    states = []
    while len(states) < n:
        qs = [HOME + rng.uniform(-0.4, 0.4, 6) for _ in arms]
        tcps = [arm.fkine(q) for arm, q in zip(arms, qs)]
        if all(t.t[2] >= TABLE_Z + TABLE_CLEARANCE + 0.02 for t in tcps):
            states.append((qs, tcps))
    return states


def solve(arm, target: SE3, q0: np.ndarray, ik: str) -> bool:
    if ik == "cpp":
        return bool(arm.ik_LM(target, q0=q0, joint_limits=True).success)
    return bool(arm.ikine_LM(target, q0=q0, joint_limits=True).success)


def optimise(arms, state, ik: str, seed: int, rule: str = "norm"):
    qs, tcps = state
    evaluations = 0

    def cost(c: np.ndarray) -> float:
        nonlocal evaluations
        evaluations += 1
        t = np.asarray(c) * M_UB
        total = 0.0
        if rule == "norm":
            if np.linalg.norm(t) < M_LB:
                total += 10.0
        else:  # D-CODA's code: each component below the minimum is a violation
            total += 10.0 * float(np.count_nonzero(np.abs(t) < M_LB))
        moved = []
        for arm, q, tcp in zip(arms, qs, tcps):
            target = SE3(t) * tcp
            moved.append(target.t)
            if target.t[2] < TABLE_Z + TABLE_CLEARANCE:
                total += 10.0
            if not solve(arm, target, q, ik):
                total += 10.0
        if np.linalg.norm(moved[0] - moved[1]) < D_EFF:
            total += 10.0
        if total == 0.0:
            raise _Found(c)
        return total

    try:
        dual_annealing(cost, bounds=[(-1.0, 1.0)] * 3, maxfun=MAX_EVALUATIONS, seed=seed)
        return False, evaluations
    except _Found:
        return True, evaluations


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=60)
    parser.add_argument("--ik", choices=["cpp", "python", "both"], default="both")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument(
        "--magnitude-rule",
        choices=["norm", "component"],
        default="norm",
        help="norm: |t| >= m_lb (ropa's constraint, default); component: every |t_i| >= m_lb (D-CODA's code)",
    )
    args = parser.parse_args()
    if args.states < 1:
        parser.error("--states must be >= 1")
    arms = [make_arm(0.45, -math.pi / 2), make_arm(-0.45, math.pi / 2)]
    has_cpp = hasattr(arms[0], "ik_LM")
    kinds = ["cpp", "python"] if args.ik == "both" else [args.ik]
    if "cpp" in kinds and not has_cpp:
        print("roboticstoolbox has no C++ ik_LM here: skipping it", file=sys.stderr)
        kinds.remove("cpp")
    rng = np.random.default_rng(args.seed)
    states = random_states(arms, args.states, rng)
    print(f"roboticstoolbox {rtb.__version__}, {len(states)} random states of two UR5 arms")
    for ik in kinds:
        times, evals, feasible = [], [], 0
        for i, state in enumerate(states):
            start = time.perf_counter()
            ok, n = optimise(arms, state, ik, seed=args.seed + i, rule=args.magnitude_rule)
            times.append((time.perf_counter() - start) * 1e3)
            evals.append(n)
            feasible += ok
        name = "ik_LM (C++)" if ik == "cpp" else "ikine_LM (Python)"
        name += f", magnitude rule {args.magnitude_rule}"
        print(
            f"dual_annealing + {name}: median {statistics.median(times):.2f} ms/state, "
            f"mean {statistics.fmean(times):.2f} ms/state, median {statistics.median(evals):.0f} "
            f"evaluations, feasible {feasible}/{len(states)}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

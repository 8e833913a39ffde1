"""Model agreement: MuJoCo against the corrected analytic model and against the printed one."""

from __future__ import annotations

import numpy as np

from dar_mujoco import RobotParams, printed
from dar_mujoco.robot.check import MujocoProbe, check_model, format_table, sample_free_states
from dar_mujoco.robot.model import load_model

from .common import write_result


def printed_errors(states: int, seed: int) -> dict[str, dict[str, float]]:
    """Max and median |printed - MuJoCo| for each printed formula that has a MuJoCo counterpart."""
    params = RobotParams()
    probe = MujocoProbe(load_model(params))
    errs: dict[str, list[float]] = {
        "Coriolis (printed)": [],
        "Jacobian (printed, as J^T)": [],
        "eq. 4 x_dd (printed)": [],
        "eq. 5 y_dd (printed)": [],
    }
    for theta, dtheta, u in zip(*sample_free_states(np.random.default_rng(seed), states), strict=True):
        probe.set_state(theta, dtheta, u)
        d, ix = probe.data, probe.ix
        ddtheta = d.qacc[ix.arm_dof]
        tips = probe.tip_accelerations()
        p_acc = printed.payload_acceleration(theta, dtheta, ddtheta, params)
        errs["Coriolis (printed)"].append(
            np.abs(printed.coriolis(theta, dtheta, params) - d.qfrc_bias[ix.arm_dof]).max()
        )
        errs["Jacobian (printed, as J^T)"].append(
            np.abs(printed.jacobian(theta, params).T - probe.tip_jacobians()).max()
        )
        errs["eq. 4 x_dd (printed)"].append(abs(p_acc[0] - tips[0, 0]))
        errs["eq. 5 y_dd (printed)"].append(abs(p_acc[1] - tips[1, 1]))
    return {k: {"max": float(np.max(v)), "median": float(np.median(v))} for k, v in errs.items()}


def run(quick: bool = False) -> str:
    states = 1000 if quick else 10_000
    rows = check_model(states=states, seed=0)
    wrong = printed_errors(states, seed=1)
    write_result(
        "agreement",
        {
            "states": states,
            "corrected": {
                r.quantity: {
                    "max": r.max_error,
                    "median": r.median_error,
                    "tolerance": r.tolerance,
                    "relative": r.relative,
                    "passed": r.passed,
                }
                for r in rows
            },
            "printed": wrong,
        },
    )
    lines = [
        f"### Model agreement ({states} seeded states per row)",
        "",
        "MuJoCo against the corrected model:",
        "",
        format_table(rows),
        "",
        "MuJoCo against the formulas as printed:",
        "",
        "| formula | max abs error | median abs error |",
        "|---|---:|---:|",
    ]
    lines += [f"| {k} | {v['max']:.3g} | {v['median']:.3g} |" for k, v in wrong.items()]
    return "\n".join(lines)

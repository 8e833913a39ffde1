"""Metrics of a run, from its log. Keys others read (keep them): e_max, e_rms,
payload_path_error_max, grasp_hold_fraction, squeeze_min, squeeze_max, chattering_index,
torque_peak, wall_time_s (the loop alone; load_time_s: loading its compiled code), status.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..robot import analytic

if TYPE_CHECKING:
    from .results import RunResult

SETTLE_TIME = 0.5  # s: errors "after 0.5 s" leave out the initial transient
TORQUE_SETTLE = 0.05  # s: the torque peak leaves out the first instants
CARRY = 1  # phase code of the carry


def _seg_distance(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from point (2,) to segments a-b (..., 2)."""
    ab, ap = b - a, point - a
    s = np.clip(np.sum(ap * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(ap - s[..., None] * ab, axis=-1)


def obstacle_clearance(q: np.ndarray, payload: np.ndarray, scenario) -> dict[str, float]:
    """Smallest distance (m) from the obstacle's surface to each link's axis and to the payload."""
    p = scenario.robot
    centre = np.asarray(scenario.reference.obstacle_center, dtype=float)
    radius = scenario.task.obstacle_radius
    bases = p.base_positions
    tips = analytic.tip_positions(q, p)
    out = {}
    for arm in (0, 1):
        a = 2 * arm
        elbow = bases[arm] + p.link_length[a] * np.stack([np.cos(q[:, a]), np.sin(q[:, a])], axis=-1)
        out[f"link{a + 1}"] = float(
            _seg_distance(centre, np.broadcast_to(bases[arm], elbow.shape), elbow).min()
        )
        out[f"link{a + 2}"] = float(_seg_distance(centre, elbow, tips[:, arm]).min())
    ends = analytic.payload_ends(payload, p)
    out["payload"] = float(_seg_distance(centre, ends[:, 1], ends[:, 0]).min())
    return {k: v - radius for k, v in out.items()}


def _per_joint(values: np.ndarray, fn) -> list[float]:
    return [float(v) for v in fn(values)] if values.size else [float("nan")] * 4


def compute_metrics(
    result: RunResult, *, chattering_index: float, wall_time: float, simulated_time: float
) -> dict[str, Any]:
    """The metrics table of one run (JSON-ready)."""
    log, scenario = result.log, result.scenario
    metrics: dict[str, Any] = {
        "status": result.status,
        "reason": result.reason,
        "controller": result.controller,
        "plant": result.plant,
        "scenario": scenario.name,
    }
    metrics["wall_time_s"] = wall_time
    metrics["simulated_time_s"] = simulated_time
    metrics["real_time_factor"] = simulated_time / wall_time if wall_time > 0 else float("inf")
    metrics["chattering_index"] = chattering_index
    if not log:
        return metrics
    t, e = log["t"], log["e"]
    settled, carry = t >= SETTLE_TIME, log["phase"] == CARRY
    rms = lambda x: np.sqrt(np.mean(x**2, axis=0))  # noqa: E731
    amax = lambda x: np.max(np.abs(x), axis=0)  # noqa: E731
    metrics["e_max"] = _per_joint(e[settled], amax)
    metrics["e_rms"] = _per_joint(e[settled], rms)
    metrics["e_max_all"] = _per_joint(e, amax)
    metrics["e_rms_all"] = _per_joint(e, rms)
    metrics["e_max_carry"] = _per_joint(e[carry], amax)
    metrics["e_rms_carry"] = _per_joint(e[carry], rms)

    u = log["u_applied"][t >= TORQUE_SETTLE]
    metrics["torque_peak"] = float(np.abs(u).max()) if u.size else float("nan")
    metrics["torque_rms"] = float(np.sqrt(np.mean(u**2))) if u.size else float("nan")

    centre = np.asarray(scenario.reference.obstacle_center)
    radius = scenario.reference.carry_radius
    payload = log["payload"]
    if carry.any():
        radial = np.abs(np.linalg.norm(payload[carry, :2] - centre, axis=-1) - radius)
        metrics["payload_path_error_max"] = float(radial.max())
        metrics["payload_path_error_rms"] = float(np.sqrt(np.mean(radial**2)))
        tracking = np.linalg.norm(payload[carry, :2] - log["payload_ref"][carry, :2], axis=-1)
        metrics["payload_tracking_error_max"] = float(tracking.max())
        # The grasp is judged from the first control step after activation: at the activation
        # instant the motors still apply the last pre-grasp command, which squeezes nothing.
        held = carry & scenario.grasped_at(t, after=True)
        held = held if held.any() else carry
        normal = log["grasp_force"][held, :, 0]
        mu_req = log["mu_required"][held]
        mu = scenario.robot.friction_coefficient
        holds = np.all((normal > 0) & (mu_req <= mu), axis=1)
        metrics["grasp_hold_fraction"] = float(holds.mean())
        metrics["squeeze_min"] = float(normal.min())
        metrics["squeeze_max"] = float(normal.max())
        metrics["grasp_weight_share_n"] = scenario.robot.payload_weight_share
        with np.errstate(divide="ignore"):
            margin = np.where(mu_req > 0, mu / mu_req, np.inf)
        metrics["friction_margin_min"] = float(margin.min())
        slips = np.flatnonzero(~holds)
        metrics["first_slip_time"] = float(t[held][slips[0]]) if slips.size else None
    else:
        for key in (
            "payload_path_error_max",
            "payload_path_error_rms",
            "payload_tracking_error_max",
            "grasp_hold_fraction",
            "squeeze_min",
            "squeeze_max",
            "friction_margin_min",
        ):
            metrics[key] = float("nan")
        metrics["first_slip_time"] = None
    metrics["grasp_violation_max"] = float(log["grasp_violation"].max())
    metrics["obstacle_clearance"] = obstacle_clearance(log["q"], payload, scenario)
    if "w_norm" in log:
        metrics["w_norm_final"] = float(log["w_norm"][-1])
    return metrics

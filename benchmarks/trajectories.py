"""Trajectory agreement between the plants, timestep convergence, RBFN-DSC's lag, and the ablation.

1. The `paper` scenario under `dsc` and `rbfn-dsc` on the `mujoco`, `analytic` and `paper`
   plants: max joint deviation between plants, payload path deviation, RMS torque difference;
   the same at timesteps 1e-3, 5e-4, 2e-4, 1e-4 s (control period = timestep), each against
   the same plant at 1e-4 s, to show convergence.
2. How far RBFN-DSC lags DSC on the upper links (joints 1 and 3): the time shift that best
   aligns RBFN-DSC's joint angles with DSC's during the carry.
3. Ablation: does the network learn anything? RBFN-DSC with Gamma = 0, 30, 300, 3000 (25
   neurons) and 100, 400 neurons (Gamma = 30) under `paper` and `uncertain`: errors, grasp
   hold, and the network's output W^T h against the model term K it replaces (eq. 35 as
   printed: W^T h stands where DSC has K = tau_F - c - B dq).
"""

from __future__ import annotations

import numpy as np

from dar_mujoco.controllers.base import reference_grasp_force
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.robot import analytic

from .common import write_result

PLANTS = ("mujoco", "analytic", "paper")
CONTROLLERS = ("dsc", "rbfn-dsc")
TIMESTEPS = (1e-3, 5e-4, 2e-4, 1e-4)
COMMON_GRID = 0.01  # s: every log of every timestep has a row at these times
UPPER_LINKS = (0, 2)


def _scenario(base: str, dt: float, duration: float | None, *extra: str):
    """The preset at timestep = control period = dt; its own duration unless one is given."""
    length = [] if duration is None else [f"time.duration={duration}"]
    return with_overrides(
        load_scenario(base), [f"time.timestep={dt}", f"time.control_period={dt}", *length, *extra]
    )


def _on_grid(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The log's rows at the multiples of COMMON_GRID, keyed by grid index."""
    ticks = log["t"] / COMMON_GRID
    keep = np.abs(ticks - np.round(ticks)) < 1e-6
    return {"index": np.round(ticks[keep]).astype(int), **{k: v[keep] for k, v in log.items()}}


def deviation(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Max joint deviation (rad), max payload position deviation (m), RMS torque difference (N m)."""
    ga, gb = _on_grid(a), _on_grid(b)
    common, ia, ib = np.intersect1d(ga["index"], gb["index"], return_indices=True)
    if common.size == 0:
        return {"joint_max": float("nan"), "payload_max": float("nan"), "torque_rms": float("nan")}
    carry = (ga["phase"][ia] >= 1) & (gb["phase"][ib] >= 1)
    payload = np.linalg.norm(ga["payload"][ia, :2] - gb["payload"][ib, :2], axis=-1)
    return {
        "joint_max": float(np.abs(ga["q"][ia] - gb["q"][ib]).max()),
        "payload_max": float(payload[carry].max()) if carry.any() else float("nan"),
        "torque_rms": float(np.sqrt(np.mean((ga["u_cmd"][ia] - gb["u_cmd"][ib]) ** 2))),
    }


def lag(follower: dict[str, np.ndarray], leader: dict[str, np.ndarray], joints=UPPER_LINKS) -> float:
    """The shift tau (s) minimising RMS(q_follower(t) - q_leader(t - tau)) over the carry; > 0: the
    follower is late. Searched on the log's own time step, refined by a parabola through the best."""
    t = leader["t"]
    carry = follower["phase"] == 1
    step = float(t[1] - t[0])
    shifts = np.arange(-50, 51) * step
    cost = []
    for tau in shifts:
        shifted = np.stack([np.interp(t[carry] - tau, t, leader["q"][:, j]) for j in joints], axis=-1)
        cost.append(np.sqrt(np.mean((follower["q"][carry][:, joints] - shifted) ** 2)))
    cost = np.array(cost)
    k = int(np.argmin(cost))
    if 0 < k < cost.size - 1:
        c0, c1, c2 = cost[k - 1 : k + 2]
        denom = c0 - 2 * c1 + c2
        return float(shifts[k] + (0.5 * (c0 - c2) / denom * step if denom > 0 else 0.0))
    return float(shifts[k])


def network_against_model(result) -> dict[str, float]:
    """RMS of W^T h, of the nominal K it replaces, and RMS(W^T h - K) / RMS(K) over the run."""
    log, sc = result.log, result.scenario
    ref = Reference(sc.reference, sc.nominal)(log["t"])
    force = reference_grasp_force(ref, sc.nominal, margin=sc.controller.grasp_margin)
    k = (
        analytic.grasp_torque(log["q"], force, sc.nominal, payload_yaw=ref.payload[..., 2])
        - analytic.coriolis(log["q"], log["dq"], sc.nominal)
        - analytic.damping_torque(log["dq"], sc.nominal)
    )
    out = log["network_output"]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return {"network_rms": rms(out), "k_rms": rms(k), "relative_error": rms(out - k) / max(rms(k), 1e-300)}


def _summary(result) -> dict:
    m = result.metrics
    return {
        "status": result.status,
        "e_max": m.get("e_max"),
        "e_rms": m.get("e_rms"),
        "payload_path_error_max": m.get("payload_path_error_max"),
        "grasp_hold_fraction": m.get("grasp_hold_fraction"),
        "wall_time_s": m.get("wall_time_s"),
    }


def _length(duration: float | None) -> str:
    return "the preset's duration" if duration is None else f"{duration:g} s"


def run(quick: bool = False) -> str:
    duration = 4.0 if quick else None  # None: the presets' own (7 s for `paper`)
    timesteps = (1e-3, 1e-4) if quick else TIMESTEPS
    runs = {}
    for dt in timesteps:
        for ctl in CONTROLLERS:
            for plant in PLANTS:
                runs[ctl, plant, dt] = simulate(_scenario("paper", dt, duration), ctl, plant)
    finest = min(timesteps)

    between = {}
    lines = [
        f"### Trajectory agreement (`paper`, {_length(duration)}, dt = {finest:g} s)",
        "",
        "| controller | plants | max joint deviation (rad) | payload deviation, carry (m) "
        "| RMS torque difference (N m) |",
        "|---|---|---:|---:|---:|",
    ]
    for ctl in CONTROLLERS:
        for a, b in (("mujoco", "analytic"), ("mujoco", "paper"), ("analytic", "paper")):
            dev = deviation(runs[ctl, a, finest].log, runs[ctl, b, finest].log)
            between[f"{ctl}:{a}-{b}"] = dev
            lines.append(
                f"| {ctl} | {a} vs {b} | {dev['joint_max']:.3g} | {dev['payload_max']:.3g} | "
                f"{dev['torque_rms']:.3g} |"
            )

    convergence = {}
    lines += [
        "",
        f"Convergence: each timestep against the same plant at {finest:g} s (max joint deviation, rad; "
        "status when not ok)",
        "",
        "| controller | plant | " + " | ".join(f"dt = {dt:g}" for dt in timesteps) + " |",
        "|---|---|" + "---:|" * len(timesteps),
    ]
    for ctl in CONTROLLERS:
        for plant in PLANTS:
            cells = []
            for dt in timesteps:
                r = runs[ctl, plant, dt]
                dev = deviation(r.log, runs[ctl, plant, finest].log) if r.log else {"joint_max": float("nan")}
                convergence[f"{ctl}:{plant}:{dt:g}"] = {**dev, "status": r.status}
                cells.append(f"{dev['joint_max']:.3g}" + ("" if r.status == "ok" else f" ({r.status})"))
            lines.append(f"| {ctl} | {plant} | " + " | ".join(cells) + " |")

    lags = {p: lag(runs["rbfn-dsc", p, finest].log, runs["dsc", p, finest].log) for p in PLANTS}
    lines += [
        "",
        "RBFN-DSC's lag behind DSC on the upper links (joints 1, 3) during the carry (the paper reports "
        "about 0.05 s): " + ", ".join(f"{p} {v * 1e3:.3g} ms" for p, v in lags.items()),
        "",
        "| controller | plant | e_max after 0.5 s (rad) | payload path error max (m) | grasp hold "
        "| wall (s) |",
        "|---|---|---|---:|---:|---:|",
    ]
    for ctl in CONTROLLERS:
        for plant in PLANTS:
            m = runs[ctl, plant, finest].metrics
            lines.append(
                f"| {ctl} | {plant} | {', '.join(f'{v:.2g}' for v in m['e_max'])} | "
                f"{m.get('payload_path_error_max', float('nan')):.3g} | "
                f"{m.get('grasp_hold_fraction', float('nan')):.4g} | {m['wall_time_s']:.2f} |"
            )

    ablation = {}
    gammas = (0.0, 30.0, 300.0, 3000.0)
    neurons = (25, 100, 400)
    configs = [(g, 25) for g in gammas] + [(30.0, n) for n in neurons if n != 25]
    lines += [
        "",
        f"### Ablation: RBFN-DSC's network (dt = 1e-4 s, {_length(duration)})",
        "",
        "| scenario | Gamma | neurons | max e_max (rad) | max e_rms (rad) | grasp hold | RMS W^T h (N m) "
        "| RMS K (N m) | RMS(W^T h - K)/RMS(K) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for base in ("paper", "uncertain"):
        for gamma, count in configs:
            sc = _scenario(
                base, 1e-4, duration, f"controller.rbf_gamma={gamma}", f"controller.rbf_neurons={count}"
            )
            r = simulate(sc, "rbfn-dsc")
            net = network_against_model(r) if r.log else {}
            ablation[f"{base}:gamma={gamma:g}:neurons={count}"] = {**_summary(r), **net}
            m, nan = r.metrics, float("nan")
            lines.append(
                f"| {base} | {gamma:g} | {count} | {max(m['e_max']):.3g} | {max(m['e_rms']):.3g} | "
                f"{m.get('grasp_hold_fraction', nan):.4g} | {net.get('network_rms', nan):.3g} | "
                f"{net.get('k_rms', nan):.3g} | {net.get('relative_error', nan):.3g} |"
            )

    write_result(
        "trajectories",
        {
            "duration_s": duration,
            "timesteps": list(timesteps),
            "between_plants": between,
            "convergence": convergence,
            "lag_rbfn_behind_dsc_s": lags,
            "runs": {f"{c}:{p}:{dt:g}": _summary(r) for (c, p, dt), r in runs.items()},
            "ablation": ablation,
        },
    )
    return "\n".join(lines)

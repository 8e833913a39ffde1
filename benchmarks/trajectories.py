"""Trajectory agreement between the plants and timestep convergence.

The `paper` scenario under `dsc` and `rbfn-dsc` on the `mujoco`, `analytic` and `paper`
plants: max joint deviation between plants, payload path deviation, RMS torque difference;
the same at timesteps 1e-3, 5e-4, 2e-4, 1e-4 s (control period = timestep), each against the
same plant at 1e-4 s, to show convergence. RBFN-DSC's lag, the grasp's remedies and the
network's ablation are the reproduction benchmark's (benchmarks/reproduction.py).
"""

from __future__ import annotations

import numpy as np

from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides

from .common import write_result

PLANTS = ("mujoco", "analytic", "paper")
CONTROLLERS = ("dsc", "rbfn-dsc")
TIMESTEPS = (1e-3, 5e-4, 2e-4, 1e-4)
COMMON_GRID = 0.01  # s: every log of every timestep has a row at these times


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

    lines += [
        "",
        "| controller | plant | e_max after 0.5 s (rad) | e_max, carry (rad) | payload path error max, "
        "carry (m) | grasp held, carry | wall, loop (s) |",
        "|---|---|---|---|---:|---:|---:|",
    ]
    for ctl in CONTROLLERS:
        for plant in PLANTS:
            m = runs[ctl, plant, finest].metrics
            lines.append(
                f"| {ctl} | {plant} | {', '.join(f'{v:.2g}' for v in m['e_max'])} | "
                f"{', '.join(f'{v:.2g}' for v in m['e_max_carry'])} | "
                f"{m.get('payload_path_error_max', float('nan')):.3g} | "
                f"{m.get('grasp_hold_fraction', float('nan')):.4g} | {m['wall_time_s']:.2f} |"
            )

    write_result(
        "trajectories",
        {
            "duration_s": duration,
            "timesteps": list(timesteps),
            "between_plants": between,
            "convergence": convergence,
            "runs": {f"{c}:{p}:{dt:g}": _summary(r) for (c, p, dt), r in runs.items()},
        },
    )
    return "\n".join(lines)

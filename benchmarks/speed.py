"""Speed: the closed loop against raw MuJoCo stepping of the same protocol, in one process.

The yardstick is a bare Python loop of mj_step on the same model and MjData, with the grasp
welds switched on at the same step as in the run (so both pay for the constraint rows from the
grasp on). Each repeat runs the yardstick and every closed loop back to back; the figures are
medians over the repeats, and the ratios are per repeat, so that machine noise cancels as far
as it can.
"""

from __future__ import annotations

import statistics
import time

import mujoco

from dar_mujoco.plants import MujocoPlant
from dar_mujoco.reference import Reference
from dar_mujoco.runner import initial_state, simulate
from dar_mujoco.scenario import load_scenario, with_overrides

from .common import write_result

CONTROLLERS = ("pd", "dsc", "rbfn-dsc")


def raw_stepping(scenario) -> float:
    """Wall time (s) of the scenario's physics steps as a bare mj_step loop, welds on at the grasp."""
    reference = Reference(scenario.reference, scenario.nominal)
    plant = MujocoPlant(scenario, reference)
    q0, dq0 = initial_state(scenario, reference)
    plant.reset(q0, dq0)
    tm = scenario.time
    steps = tm.control_steps * tm.substeps
    grasp_step = int(round(scenario.grasp_time / tm.timestep))
    m, d = plant.model, plant.data
    start = time.perf_counter()
    for k in range(steps):
        if k == grasp_step:
            plant.grasp()
        mujoco.mj_step(m, d)
    return time.perf_counter() - start


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


def run(quick: bool = False) -> str:
    repeats = 3 if quick else 5
    scenario = load_scenario("paper")
    if quick:
        scenario = with_overrides(scenario, ["time.duration=2.5"])
    duration = scenario.time.duration
    steps = scenario.time.control_steps * scenario.time.substeps
    warm = with_overrides(scenario, ["time.duration=0.01"])
    for name in CONTROLLERS:  # compile (or load) the kernels before timing
        simulate(warm, name)
    raw, loops, ratios = [], {c: [] for c in CONTROLLERS}, {c: [] for c in CONTROLLERS}
    for _ in range(repeats):
        r = raw_stepping(scenario)
        raw.append(r)
        for name in CONTROLLERS:
            wall = simulate(scenario, name).metrics["wall_time_s"]
            loops[name].append(wall)
            ratios[name].append(wall / r)
    analytic_wall = simulate(scenario, "dsc", "analytic").metrics["wall_time_s"]
    mujoco_dsc = _median(loops["dsc"])
    figures = {
        "scenario": "paper",
        "duration_s": duration,
        "physics_steps": steps,
        "repeats": repeats,
        "raw": {"steps_per_s": steps / _median(raw), "wall_s": _median(raw)},
        "closed_loop": {
            name: {
                "steps_per_s": steps / _median(loops[name]),
                "wall_s": _median(loops[name]),
                "ratio_to_raw": _median(ratios[name]),
                "ratio_to_raw_all": ratios[name],
            }
            for name in CONTROLLERS
        },
        "analytic_plant": {
            "steps_per_s": steps / analytic_wall,
            "wall_s": analytic_wall,
            "ratio_to_mujoco_plant": analytic_wall / mujoco_dsc,
        },
        "real_time_factor_dsc": duration / mujoco_dsc,
        "targets": {"dsc": 1.5, "rbfn-dsc": 2.0, "analytic_to_mujoco": 5.0},
    }
    figures["scaling"] = scaling(quick)
    write_result("speed", figures)
    lines = [
        f"### Speed (`paper`, {duration:g} s = {steps} physics steps, median of {repeats} repeats)",
        "",
        "| loop | steps/s | wall (s) | ratio to raw mj_step | target |",
        "|---|---:|---:|---:|---:|",
        f"| raw mj_step, welds on at the grasp | {steps / _median(raw):,.0f} | {_median(raw):.3f} | 1 | |",
    ]
    for name in CONTROLLERS:
        target = figures["targets"].get(name)
        lines.append(
            f"| closed loop, `{name}` | {steps / _median(loops[name]):,.0f} | {_median(loops[name]):.3f} "
            f"| {_median(ratios[name]):.2f} | {'' if target is None else f'<= {target:g}'} |"
        )
    lines += [
        "",
        f"Analytic plant under `dsc`: {steps / analytic_wall:,.0f} steps/s, {analytic_wall:.2f} s, "
        f"{analytic_wall / mujoco_dsc:.1f}x the MuJoCo plant (target < 5x). "
        f"Real-time factor of `paper` under `dsc` on MuJoCo: {duration / mujoco_dsc:.1f}.",
    ]
    sc = figures["scaling"]
    lines += [
        "",
        "Scaling (cost per physics step, ratio to raw stepping of the same run, medians):",
        "",
        "| run | us/step | ratio to raw |",
        "|---|---:|---:|",
    ]
    lines += [
        f"| `dsc`, {k} | {v['us_per_step']:.2f} | {v['ratio_to_raw']:.2f} |" for k, v in sc["length"].items()
    ]
    lines += [
        f"| `rbfn-dsc`, {k} neurons | {v['us_per_step']:.2f} | {v['ratio_to_raw']:.2f} |"
        for k, v in sc["neurons"].items()
    ]
    return "\n".join(lines)


def scaling(quick: bool) -> dict:
    """Cost per step against the episode length (dsc) and the RBF neuron count (rbfn-dsc)."""
    repeats = 2 if quick else 3
    base = load_scenario("paper")
    lengths = (2.5, 5.0) if quick else (2.5, 5.0, 10.0, 20.0)
    out: dict = {"length": {}, "neurons": {}}

    def measure(scenario, name):
        steps = scenario.time.control_steps * scenario.time.substeps
        walls, ratios = [], []
        for _ in range(repeats):
            raw = raw_stepping(scenario)
            wall = simulate(scenario, name).metrics["wall_time_s"]
            walls.append(wall)
            ratios.append(wall / raw)
        return {"us_per_step": _median(walls) / steps * 1e6, "ratio_to_raw": _median(ratios)}

    for length in lengths:
        out["length"][f"{length:g} s"] = measure(with_overrides(base, [f"time.duration={length}"]), "dsc")
    for count in (25, 100, 400):
        sc = with_overrides(base, ["time.duration=2.5", f"controller.rbf_neurons={count}"])
        out["neurons"][str(count)] = measure(sc, "rbfn-dsc")
    return out

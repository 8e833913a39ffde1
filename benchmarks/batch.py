"""Batch throughput: the closed loop over mujoco.batch against Batch.step alone, in one process.

N simulations of `paper` (64 payload masses over 1-3 kg, cycled), stepped through simulate_batch
under `dsc` (each simulation's law, log, checks and physics on the batch's threads), against
mujoco.batch.Batch.step alone on the same models with the controls held, called once per
control step and once for all steps: simulation steps per second, all N together, medians of
repeats, at 1 and 2 threads. The window holds a grasp at its middle (grasp.time), so that half
of it runs with the welds on, as a carry does; the yardstick switches them on at the same step.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from mujoco.batch import Batch

from dar_mujoco.loop.batch import BatchPlant, simulate_batch
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.runner import initial_state
from dar_mujoco.loop.scenario import load_scenario, with_overrides

from .common import write_result

DISTINCT = 64  # payload masses: the N simulations cycle through them, each on its own MjModel
SIM_STEPS = 1_000_000  # control steps of all N together per timed loop (at most 1000 each)


def _scenarios(n: int, duration: float):
    # the welds close mid-reach, where the tips are: a looser limit keeps that grasp from counting as torn
    grasp = [f"grasp.time={duration / 2}", "grasp.violation_limit=1"]
    base = with_overrides(load_scenario("paper"), [f"time.duration={duration}", *grasp])
    masses = np.resize(np.linspace(1.0, 3.0, min(n, DISTINCT)), n)
    return [with_overrides(base, [f"robot.payload_mass={m}"]) for m in masses]  # the plant alone


def bare(scenarios, threads: int) -> tuple[float, float]:
    """Seconds for the scenarios' control steps as mujoco.batch.Batch.step calls alone, on the
    same models from the same state, controls held, the welds switched on (BatchPlant.grasp, as
    the closed loop does) at the grasp step: (one call per control step, as a closed loop must,
    one call for all the steps on each side of the grasp, the physics' own best)."""
    reference = Reference(scenarios[0].reference, scenarios[0].nominal)
    q0 = np.concatenate([initial_state(sc, reference)[0] for sc in scenarios])
    steps, grasp = scenarios[0].time.control_steps, scenarios[0].grasp_step
    out = []
    for per_step in (True, False):
        plant = BatchPlant(scenarios, threads=threads)
        plant.reset(q0, np.zeros_like(q0))
        sub = plant.substeps
        batch = Batch(plant.models[0], len(scenarios), nthread=threads)
        batch.set_models(plant.models)
        batch.state[:] = plant.batch.state
        start = time.perf_counter()
        for k0, k1 in ((0, grasp), (grasp, steps)):
            if k0 == grasp:  # the welds on where the tips are, in this batch's state too
                plant.batch.state[:] = batch.state
                plant.grasp()
                batch.set_models(plant.models)
                batch.state[:] = plant.batch.state
            if per_step:
                for _ in range(k0, k1):
                    batch.step(nstep=sub)
            else:
                batch.step(nstep=(k1 - k0) * sub)
        out.append(time.perf_counter() - start)
    return out[0], out[1]


def _loop_time(scenarios, controller: str, threads: int) -> float:
    """The closed loop's time (s) for the scenarios (each result holds its share of it)."""
    results = simulate_batch(scenarios, controller, threads=threads, keep_logs=False)
    return results[0].metrics["wall_time_s"] * len(scenarios)


def run(quick: bool = False) -> str:
    sizes = (64, 256) if quick else (64, 256, 1024, 4096)
    repeats = 1 if quick else 3
    figures: dict = {"controller": "dsc", "repeats": repeats, "window": "grasp at its middle", "results": {}}
    lines = [
        f"### Batch throughput (`paper`, `dsc`; medians of {repeats} interleaved repeats)",
        "",
        "Simulation steps per second, all N together. The yardstick is `mujoco.batch.Batch.step` "
        "alone on the same models and state: called once per control step (what a loop with a "
        "controller between steps can do), and called once for all the steps (the physics' own "
        "best, each simulation's data staying in cache). Each timed loop is min(1000, 10^6 / N) "
        f"control steps (dt = 1e-4 s); the N simulations cycle through {DISTINCT} payload masses "
        "(1 to 3 kg), each on its own MjModel.",
        "",
        "| N | steps | threads | Batch.step per control step | Batch.step, one call | closed loop | "
        "fraction of per-step | fraction of one call | zero-torque loop, fraction of one call |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    simulate_batch(_scenarios(2, 0.002), "dsc")  # compile before timing
    simulate_batch(_scenarios(2, 0.002), "pd")
    for n in sizes:
        steps = min(1000, SIM_STEPS // n) // (2 if quick else 1)
        scenarios = _scenarios(n, steps * 1e-4)
        # the loop's own cost: `pd` with zero gains commands zero torque, the yardstick's physics
        resting = [with_overrides(sc, ["controller.kp=0", "controller.kd=0"]) for sc in scenarios]
        steps = scenarios[0].time.control_steps
        for threads in (1, 2):
            samples: dict[str, list[float]] = {k: [] for k in ("per_step", "one_call", "loop", "still")}
            for _ in range(repeats):
                per_step, one_call = bare(scenarios, threads)
                loop = _loop_time(scenarios, "dsc", threads)
                still = _loop_time(resting, "pd", threads)
                for key, seconds in (
                    ("per_step", per_step),
                    ("one_call", one_call),
                    ("loop", loop),
                    ("still", still),
                ):
                    samples[key].append(n * steps / seconds)
            rate = {key: statistics.median(values) for key, values in samples.items()}
            cell = {
                "bare_steps_per_s": rate["per_step"],
                "bare_one_call_steps_per_s": rate["one_call"],
                "closed_loop_steps_per_s": rate["loop"],
                "fraction": statistics.median(np.divide(samples["loop"], samples["per_step"])),
                "fraction_of_one_call": statistics.median(np.divide(samples["loop"], samples["one_call"])),
                "zero_torque_loop_steps_per_s": rate["still"],
                "zero_torque_fraction_of_one_call": statistics.median(
                    np.divide(samples["still"], samples["one_call"])
                ),
            }
            cell["control_steps"] = steps
            figures["results"][f"{n}x{threads}"] = cell
            lines.append(
                f"| {n} | {steps} | {threads} | {rate['per_step']:,.0f} | {rate['one_call']:,.0f} "
                f"| {rate['loop']:,.0f} | {cell['fraction']:.2f} | {cell['fraction_of_one_call']:.2f} "
                f"| {cell['zero_torque_fraction_of_one_call']:.2f} |"
            )
    lines += [
        "",
        "The zero-torque loop is `pd` with zero gains: the closed loop's machinery (law, log, checks, "
        "tables) on the yardstick's own physics (motors off), which the `dsc` loop does not share: its "
        "arms move, and the welds' solver works for it. "
        "Target: fraction >= 0.9 at N >= 1024 under `dsc`, against Batch.step with no controller. All "
        "time the stepping only (not building the N models, nor the metrics). The closed loop runs each "
        "simulation's law, log and physics together on the batch's threads (mjb_apply, 512 control steps "
        "a call), so it can beat a Batch.step per control step, which streams every simulation's data "
        "through the cache at every step.",
    ]
    write_result("batch", figures)
    return "\n".join(lines)

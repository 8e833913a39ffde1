"""Batch throughput: the closed loop over mujoco.batch against Batch.step alone, in one process.

N simulations of `paper` (payload masses spread over 1-3 kg), stepped through simulate_batch
under `dsc` (one compiled law call for all N a step, the log, the checks), against a bare loop
of Batch.step on the same BatchPlant with the controls held: simulation steps per second, all
N together, medians of repeats, at 1 and 2 threads.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from dar_mujoco.batch import BatchPlant, simulate_batch
from dar_mujoco.reference import Reference
from dar_mujoco.runner import initial_state
from dar_mujoco.scenario import load_scenario, with_overrides

from .common import write_result


def _scenarios(n: int, duration: float):
    base = with_overrides(load_scenario("paper"), [f"time.duration={duration}"])
    masses = np.linspace(1.0, 3.0, n)
    return [
        with_overrides(base, [f"robot.payload_mass={m}", f"nominal.payload_mass={base.nominal.payload_mass}"])
        for m in masses
    ]


def bare(scenarios, threads: int) -> float:
    """Seconds for the scenarios' control steps as Batch.step calls alone."""
    plant = BatchPlant(scenarios, threads=threads)
    reference = Reference(scenarios[0].reference, scenarios[0].nominal)
    q0 = np.concatenate([initial_state(sc, reference)[0] for sc in scenarios])
    plant.reset(q0, np.zeros_like(q0))
    alive = np.arange(len(scenarios))
    steps = scenarios[0].time.control_steps
    start = time.perf_counter()
    for _ in range(steps):
        plant.advance(alive, None, None)
    return time.perf_counter() - start


def run(quick: bool = False) -> str:
    sizes = (64, 256) if quick else (64, 256, 1024, 4096)
    duration = 0.05 if quick else 0.1
    steps = int(round(duration / 1e-4))
    figures: dict = {"duration_s": duration, "control_steps": steps, "controller": "dsc", "results": {}}
    lines = [
        f"### Batch throughput (`paper`, {steps} control steps, `dsc`; medians of 3 below N = 1024)",
        "",
        "| N | threads | Batch.step alone (steps/s) | closed loop (steps/s) | fraction |",
        "|---:|---:|---:|---:|---:|",
    ]
    simulate_batch(_scenarios(2, 0.002), "dsc")  # compile before timing
    for n in sizes:
        scenarios = _scenarios(n, duration)
        for threads in (1, 2):
            raw, loop, fractions = [], [], []
            repeats = 1 if quick or n >= 1024 else 3
            for _ in range(repeats):
                r = bare(scenarios, threads)
                results = simulate_batch(scenarios, "dsc", threads=threads, keep_logs=False)
                w = results[0].metrics["wall_time_s"] * n  # the loop's time (each result has its share)
                raw.append(n * steps / r)
                loop.append(n * steps / w)
                fractions.append(r / w)
            cell = {
                "bare_steps_per_s": statistics.median(raw),
                "closed_loop_steps_per_s": statistics.median(loop),
                "fraction": statistics.median(fractions),
            }
            figures["results"][f"{n}x{threads}"] = cell
            bare_rate, loop_rate = cell["bare_steps_per_s"], cell["closed_loop_steps_per_s"]
            lines.append(
                f"| {n} | {threads} | {bare_rate:,.0f} | {loop_rate:,.0f} | {cell['fraction']:.2f} |"
            )
    lines += ["", "Target: fraction >= 0.9 at N >= 1024 under `dsc`. Both time the stepping loop only (not "
              "building the N models, nor the metrics)."]  # fmt: skip
    write_result("batch", figures)
    return "\n".join(lines)

"""The Gymnasium environments' throughput: the native vector env against Gymnasium's sync vector
env of the single env, and against the batch closed loop it is built on.

`paper-consistent` under `dsc` as the residual (zero actions), control_steps_per_action = 10:
environment steps per second, all N together, after the reset (building the envs and the
reset are not timed), and the same window of simulation run by simulate_batch (the batch
closed loop alone, no environment) as simulation steps per second. Medians of repeats.
"""

from __future__ import annotations

import os
import statistics
import time

import gymnasium
import numpy as np

from dar_mujoco.gym import ENV_ID
from dar_mujoco.loop.batch import simulate_batch
from dar_mujoco.loop.scenario import load_scenario, with_overrides

from .common import write_result

SCENARIO, RESIDUAL = "paper-consistent", "dsc"
STEPS_PER_ACTION = 10
ENV_STEPS = 200_000  # env steps of all N together per timed window (at most 100 each)


def _window(n: int, quick: bool) -> tuple[int, float]:
    """(env steps timed, the episode's duration in s: a little past them, so none ends)."""
    steps = max(4, min(100, ENV_STEPS // n) // (4 if quick else 1))
    period = load_scenario(SCENARIO).time.control_period
    return steps, (steps + 2) * STEPS_PER_ACTION * period


def _env_rate(n: int, mode: str, steps: int, duration: float, threads: int) -> float:
    """Env steps per second of a vector env (all n together), zero actions."""
    extra = {"threads": threads} if mode == "vector_entry_point" else {}
    env = gymnasium.make_vec(
        ENV_ID, num_envs=n, vectorization_mode=mode, residual=RESIDUAL,
        control_steps_per_action=STEPS_PER_ACTION, overrides={"time.duration": duration}, **extra,
    )  # fmt: skip
    env.reset(seed=0)
    actions = np.zeros((n, 4), np.float32)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(actions)
    seconds = time.perf_counter() - start
    env.close()
    return n * steps / seconds


def _loop_rate(n: int, duration: float, threads: int) -> float:
    """Simulation steps per second of the batch closed loop on the same window."""
    base = with_overrides(load_scenario(SCENARIO), [f"time.duration={duration}"])
    scenarios = [with_overrides(base, [f"seed={i}"]) for i in range(n)]
    results = simulate_batch(scenarios, RESIDUAL, threads=threads, keep_logs=False)
    wall = results[0].metrics["wall_time_s"] * n
    return n * base.time.control_steps / wall


def run(quick: bool = False) -> str:
    sizes = (16, 64) if quick else (64, 1024)
    repeats = 1 if quick else 3
    threads = os.cpu_count() or 1
    figures: dict = {
        "scenario": SCENARIO, "residual": RESIDUAL, "control_steps_per_action": STEPS_PER_ACTION,
        "threads": threads, "repeats": repeats, "results": {},
    }  # fmt: skip
    lines = [
        f"### Gymnasium vector env (`{SCENARIO}`, residual `{RESIDUAL}`, {STEPS_PER_ACTION} control "
        f"steps per action; medians of {repeats})",
        "",
        "Env steps per second, all N together, zero actions; the native vector env "
        f"(`vector_entry_point`, the batch engine on {threads} threads) against "
        '`vectorization_mode="sync"` (N single envs, one after the other), and its simulation '
        "steps per second against the batch closed loop's own (simulate_batch, same window).",
        "",
        "| N | env steps timed | native env steps/s | sync env steps/s | native / sync | "
        "native sim steps/s | batch loop sim steps/s | native / batch loop |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    _env_rate(2, "vector_entry_point", 2, _window(2, True)[1], 1)  # compile before timing
    for n in sizes:
        steps, duration = _window(n, quick)
        samples: dict[str, list[float]] = {"native": [], "sync": [], "loop": []}
        for _ in range(repeats):
            samples["native"].append(_env_rate(n, "vector_entry_point", steps, duration, threads))
            samples["sync"].append(_env_rate(n, "sync", max(2, steps // 10), duration, threads))
            samples["loop"].append(_loop_rate(n, duration, threads))
        rate = {key: statistics.median(values) for key, values in samples.items()}
        sim = rate["native"] * STEPS_PER_ACTION
        cell = {
            "env_steps_timed": steps,
            "native_env_steps_per_s": rate["native"],
            "sync_env_steps_per_s": rate["sync"],
            "native_over_sync": rate["native"] / rate["sync"],
            "native_sim_steps_per_s": sim,
            "batch_loop_sim_steps_per_s": rate["loop"],
            "native_over_batch_loop": sim / rate["loop"],
        }
        figures["results"][str(n)] = cell
        lines.append(
            f"| {n} | {steps} | {rate['native']:,.0f} | {rate['sync']:,.0f} | {cell['native_over_sync']:.1f} "
            f"| {sim:,.0f} | {rate['loop']:,.0f} | {cell['native_over_batch_loop']:.2f} |"
        )
    lines += [
        "",
        "Target: native >= 10x sync at N = 1024 and >= 0.8 of the batch loop's simulation steps per "
        "second. The sync env is timed over a tenth of the native env's steps (at least 2).",
    ]
    write_result("gym", figures)
    return "\n".join(lines)

"""A small residual policy on top of `dsc`, trained by the cross-entropy method (numpy only),
against `dsc` alone on tracking and grasp margin.

The policy is linear in the tracking errors: a = tanh(W [e / E, de / DE, 1]) (4 x 9 weights),
e = q - q_ref, de = dq - dq_ref; the action is a residual torque added to dsc's command
(`residual="dsc"`, torque_scale N m per unit). Each generation's candidates are the envs of one
native vector env (mujoco's batch engine), each on the same seed: one batch per generation.
The zero policy is dsc itself, and the first generation's mean.

    python examples/residual_cem.py                     # the defaults below, a few minutes
    python examples/residual_cem.py --generations 2 --population 8 --set time.duration=0.4

Needs dar-mujoco with the `gym` extra (pip install 'dar-mujoco[gym]').
"""

from __future__ import annotations

import argparse
import json

import gymnasium
import numpy as np

from dar_mujoco.gym import ENV_ID
from dar_mujoco.gym.env import OBSERVATION

E_SCALE, DE_SCALE = 1e-3, 1e-2  # rad, rad/s: the errors' scale in the policy's features
FEATURES = 9  # e (4), de (4), 1
DURATION = "time.duration=2.6"  # s, by default: the reach, the grasp at 2 s and the carry's start
_AT = {name: sum(w for _, w in OBSERVATION[:i]) for i, (name, _) in enumerate(OBSERVATION)}


def features(obs: np.ndarray) -> np.ndarray:
    """(n, FEATURES) from observations (n, obs_size)."""
    q, dq = obs[:, _AT["q"] : _AT["q"] + 4], obs[:, _AT["dq"] : _AT["dq"] + 4]
    q_ref, dq_ref = obs[:, _AT["q_ref"] : _AT["q_ref"] + 4], obs[:, _AT["dq_ref"] : _AT["dq_ref"] + 4]
    e, de = (q - q_ref) / E_SCALE, (dq - dq_ref) / DE_SCALE
    return np.concatenate([np.tanh(e), np.tanh(de), np.ones((len(obs), 1))], axis=1)


def evaluate(weights: np.ndarray, args, seed: int) -> tuple[np.ndarray, list[dict]]:
    """Each candidate's (p, 4, FEATURES) return over one episode of the same seed, and its metrics."""
    p = len(weights)
    env = gymnasium.make_vec(
        ENV_ID, num_envs=p, vectorization_mode="vector_entry_point", scenario=args.scenario, residual="dsc",
        control_steps_per_action=args.steps_per_action, torque_scale=args.torque_scale,
        overrides=dict(_parse(s) for s in args.set),
    )  # fmt: skip
    obs, _ = env.reset(seed=[seed] * p)
    returns, metrics, running = np.zeros(p), [None] * p, np.ones(p, dtype=bool)
    while running.any():
        actions = np.tanh(np.einsum("pjf,pf->pj", weights, features(obs))).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(actions)
        returns += np.where(running, reward, 0.0)
        for i in np.flatnonzero(running & (terminated | truncated)):
            gathered = info["metrics"].items()  # per key, an array over the envs (VectorEnv._add_info)
            metrics[i] = {k: v[i] for k, v in gathered if not k.startswith("_") and not isinstance(v, dict)}
            running[i] = False
    env.close()
    return returns, metrics


def _parse(text: str) -> tuple[str, str]:
    key, _, value = text.partition("=")
    return key, value


def summary(name: str, ret: float, m: dict) -> dict:
    return {
        "policy": name,
        "return": float(ret),
        "status": m["status"],
        "e_rms_carry_max (rad)": float(np.max(m["e_rms_carry"])),
        "e_max_carry_max (rad)": float(np.max(m["e_max_carry"])),
        "friction_margin_min": m["friction_margin_min"],
        "grasp_hold_fraction": m["grasp_hold_fraction"],
    }


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-consistent")
    parser.add_argument("--generations", type=int, default=6)
    parser.add_argument("--population", type=int, default=32)
    parser.add_argument("--elite", type=float, default=0.25, help="fraction kept each generation")
    parser.add_argument("--sigma", type=float, default=0.5, help="the first generation's spread")
    parser.add_argument("--steps-per-action", type=int, default=50)
    parser.add_argument("--torque-scale", type=float, default=5.0, help="N m per unit of action")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], help="FIELD=VALUE, as dar --set")
    parser.add_argument("--out", help="write the comparison as JSON here")
    args = parser.parse_args(argv)
    args.set = [DURATION, *args.set]  # a later --set time.duration wins
    rng = np.random.default_rng(args.seed)
    mean, sigma = np.zeros((4, FEATURES)), np.full((4, FEATURES), args.sigma)
    keep = max(2, round(args.elite * args.population))
    for generation in range(args.generations):
        candidates = mean + sigma * rng.standard_normal((args.population, 4, FEATURES))
        candidates[0] = mean  # the current mean is scored too
        returns, _ = evaluate(candidates, args, args.seed)
        elite = candidates[np.argsort(returns)[-keep:]]
        mean, sigma = elite.mean(axis=0), elite.std(axis=0) + 1e-3
        print(f"generation {generation}: best return {returns.max():.4g}, mean {returns.mean():.4g}")
    returns, metrics = evaluate(np.stack([np.zeros((4, FEATURES)), mean]), args, args.seed)
    rows = [summary("dsc", returns[0], metrics[0]), summary("dsc + CEM residual", returns[1], metrics[1])]
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row.values()) + " |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=2)
    return rows


if __name__ == "__main__":
    main()

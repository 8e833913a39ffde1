"""The native vector environment: N carries stepped as batches of mujoco's batch engine.

`gymnasium.make_vec("dar_mujoco/DualArmCarry-v0", num_envs=N, vectorization_mode="vector_entry_point",
...)` gives a DualArmCarryVectorEnv: the single environment's action, observation, reward and
episode ends (dar_mujoco.gym.env), with the law and physics of all N simulations run on the
batch's threads (dar_mujoco.loop.batch.BatchPlant: the compiled segment of `dar run`), so
env i of a vector env reset with seed s + i steps exactly as a single env reset with seed s + i.

Episodes that start together run as one cohort: one closed loop and one BatchPlant. Autoreset
is Gymnasium's next-step mode (metadata["autoreset_mode"] = NEXT_STEP): the step after an
env's episode ended, it starts a new episode (its action ignored, reward 0, its reset
observation returned). The envs reset at one step form a new cohort; one whose members are
those of a cohort that just ended, on the same robots, reuses its plant. Every episode of one
scenario lasts as long, so truncation brings the whole batch back into one cohort, and only a
terminated episode (diverged, dropped) makes a cohort of its own until then.

Seeds: reset(seed=s) seeds env i with s + i (a list: one seed each); env i's episode then runs
the scenario with that seed, and its later episodes draw their seeds from env i's generator,
as a single env does. `vary` draws each episode's fields from its seed (as the single env).
The scenarios of a cohort must share what a batch shares (loop.batch.shared_key): a vary on
time, reference, nominal or controller fields is refused.

The log: unless `overrides` sets time.log_every, each simulation logs a row per env step (the
metrics accumulated at every control period are unchanged; the geometric ones read the rows).
info: `t` (N,), `q` and `e` (N, 4), the `seed` of the episodes that start, and `metrics`,
`status`, `reason` of those that ended at this step, gathered as Gymnasium's own vector envs
gather the single env's infos (VectorEnv._add_info: arrays with `_key` masks, a dict such as
`metrics` as a dict of such arrays).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..controllers import create
from ..controllers.law import log_width
from ..core.layouts import LOG
from ..loop.scenario import Scenario
from .env import (
    DEFAULT_SCENARIO,
    SEED_BOUND,
    TORQUE_SCALE,
    Carry,
    GymError,
    Uncopyable,
    check_actions,
    make_settings,
    same_plant,
)


class _Cohort:
    """Envs whose episodes started at one step: their Carry, and which env each simulation is."""

    def __init__(self, carry: Carry, members: np.ndarray) -> None:
        self.carry, self.members = carry, members
        self.live = np.ones(len(members), dtype=bool)  # members still in their episode here


class DualArmCarryVectorEnv(Uncopyable, VectorEnv):
    """N carries on mujoco's batch engine; see the module docstring (and README.md)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP, "render_fps": 1000}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | Scenario = DEFAULT_SCENARIO,
        residual: str | None = None,
        control_steps_per_action: int = 1,
        render_mode: str | None = None,
        overrides: Mapping[str, Any] | None = None,
        *,
        vary: Mapping[str, str] | None = None,
        torque_scale: float = TORQUE_SCALE,
        reward_weights: Mapping[str, float] | None = None,
        threads: int | None = None,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise GymError(f"num_envs: expected a whole number >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise GymError(
                f"render_mode {render_mode!r}: the vector environment does not render; "
                "render a single environment (gymnasium.make(..., render_mode='rgb_array'))"
            )
        overrides = dict(overrides or {})
        if "time.log_every" not in overrides:
            overrides["time.log_every"] = control_steps_per_action  # a row per env step
        self.settings = s = make_settings(
            scenario, residual, control_steps_per_action, overrides, vary, torque_scale, reward_weights
        )
        self.num_envs = n = int(num_envs)
        joints = s.joints
        self._log_width = LOG.for_joints(joints).size + log_width(create(s.controller), joints)  # a log row
        whole = isinstance(threads, (int, np.integer)) and not isinstance(threads, bool)
        if threads is not None and not (whole and threads >= 1):  # 2.7 is no thread count, nor "abc"
            raise GymError(f"threads: expected a whole number >= 1, got {threads!r}")
        self.threads = int(threads) if threads is not None else max(1, os.cpu_count() or 1)
        self.render_mode = None
        self.residual = residual
        self.metadata = {**self.metadata, "render_fps": 1.0 / s.step_time}
        self.single_observation_space, self.single_action_space = s.spaces()
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._rngs: list[np.random.Generator] | None = None
        self._cohorts: list[_Cohort] = []
        self._spare: _Cohort | None = None  # the last cohort whose episodes all ended: its plant
        self._started = False
        self._autoreset = np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, s.obs_size))
        self._q, self._e, self._t = np.zeros((n, joints)), np.zeros((n, joints)), np.zeros(n)

    # -- seeds and cohorts ------------------------------------------------------------------------

    def _seeds(self, seed: int | Sequence[int] | None) -> list[int]:
        """Each env's episode seed; (re)seeds the envs' generators when seeds are given."""
        n = self.num_envs
        if seed is None:
            if self._rngs is None:
                self._rngs = [np.random.default_rng() for _ in range(n)]
            return [int(rng.integers(SEED_BOUND)) for rng in self._rngs]
        seeds = [seed + i for i in range(n)] if isinstance(seed, (int, np.integer)) else list(seed)
        if len(seeds) != n or not all(isinstance(x, (int, np.integer)) and x >= 0 for x in seeds):
            raise GymError(f"reset seed: expected an int >= 0 or {n} of them, got {seed!r}")
        self._rngs = [np.random.default_rng(int(x)) for x in seeds]
        return [int(x) for x in seeds]

    def _start(self, members: np.ndarray, seeds: list[int], spare: _Cohort | None = None) -> None:
        """A new cohort of the envs `members` with these episode seeds, its observations in."""
        from ..loop.batch import shared_key
        from ..loop.scenario import check_batch_log

        s = self.settings
        check_batch_log(
            s.base.time, len(members), self._log_width
        )  # the logs' size, before anything is built
        scenarios = [s.scenario(seed) for seed in seeds]
        key = shared_key(scenarios[0])
        if any(shared_key(sc) != key for sc in scenarios[1:]):
            raise GymError(
                "vary: the episodes of one batch must share time, reference, nominal and controller "
                "settings (loop.batch.shared_key); vary the plant's fields (robot.*, disturbance.*, ...)"
            )
        if (
            spare is not None
            and np.array_equal(spare.members, members)
            and all(same_plant(a, b) for a, b in zip(spare.carry.loop.scenarios, scenarios, strict=True))
        ):
            plant, reference = spare.carry.plant, spare.carry.reference
        else:  # a batch, even of one simulation: the same compiled segment
            from ..loop.batch import BatchPlant

            plant, reference = BatchPlant(scenarios, threads=min(self.threads, len(members))), None
        carry = Carry(s, scenarios, plant, reference)
        self._cohorts.append(_Cohort(carry, members))
        self._fill(carry, members, np.arange(len(members)))

    def _fill(self, carry: Carry, members: np.ndarray, local: np.ndarray) -> None:
        obs, q, e = carry.observe()
        self._obs[members], self._q[members], self._e[members] = obs[local], q[local], e[local]
        self._t[members] = carry.t

    # -- the VectorEnv API ------------------------------------------------------------------------

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        seeds = self._seeds(seed)
        old = self._cohorts[0] if len(self._cohorts) == 1 else self._spare
        self._cohorts, self._spare, self._started = [], None, True
        self._autoreset[:] = False
        self._start(np.arange(self.num_envs), seeds, old)
        info = self._state_info()
        info["seed"], info["_seed"] = np.array(seeds, dtype=np.int64), np.ones(self.num_envs, dtype=bool)
        return self._obs.copy(), info

    def _state_info(self) -> dict[str, Any]:
        """info's t, q, e of every env (with Gymnasium's masks, all set)."""
        every = np.ones(self.num_envs, dtype=bool)
        info: dict[str, Any] = {"t": self._t.copy(), "q": self._q.copy(), "e": self._e.copy()}
        info.update({"_t": every, "_q": every.copy(), "_e": every.copy()})
        return info

    def step(self, actions):
        if not self._started:
            raise GymError("step() before reset(): call reset() first")
        n = self.num_envs
        a = check_actions(actions, (n, self.settings.joints))
        reward = np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        ended: dict[int, dict[str, Any]] = {}
        restarting = np.flatnonzero(self._autoreset)
        for cohort in self._cohorts:
            local = np.flatnonzero(cohort.live)
            members = cohort.members[local]
            carry = cohort.carry
            r, term, trunc = carry.step(a[cohort.members])
            reward[members], terminated[members], truncated[members] = r[local], term[local], trunc[local]
            self._fill(carry, members, local)
            for j in local[term[local] | trunc[local]]:
                ended[int(cohort.members[j])] = carry.outcome(int(j))
                cohort.live[j] = False
                carry.loop.active[j] = False  # its simulation is not stepped any more
        seeds = [int(self._rngs[i].integers(SEED_BOUND)) for i in restarting]
        if restarting.size:
            self._start(restarting, seeds, self._spare)
            self._spare = None
        for cohort in self._cohorts:
            if not cohort.live.any():
                self._spare = cohort
        self._cohorts = [c for c in self._cohorts if c.live.any()]
        self._autoreset[:] = terminated | truncated
        info = self._state_info()
        # the new episodes' seeds, as a reset gives them, and the ended episodes' outcomes, as
        # Gymnasium's vector envs gather infos (VectorEnv._add_info: a dict's keys as arrays)
        for i, seed in zip(restarting, seeds, strict=True):
            info = self._add_info(info, {"seed": seed}, int(i))
        for i in sorted(ended):
            info = self._add_info(info, ended[i], i)
        return self._obs.copy(), reward, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self._cohorts, self._spare, self._started = [], None, False

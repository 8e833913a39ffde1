"""The Gymnasium environment of the cooperative carry: one simulation of a scenario through the
closed loop of `dar run`, a given number of control periods per step.

- **Step.** One step is `control_steps_per_action` control periods of the scenario with the
  action held (dar_mujoco.loop.driver.Stepper: the blocks and segments of `dar run`).
- **Action.** Joint torques, a Box [-1, 1]^4 (float32) scaled by `torque_scale` (N m per unit,
  TORQUE_SCALE by default) and clipped to the box; a non-finite action or one of another shape
  is refused (GymError). With `residual=NAME` ("dsc", "rbfn-dsc", "pd") the torque is added to
  that controller's command (the compiled law of `dar run --controller NAME`), before the
  actuator model; with `residual=None` it is the whole command (the law is `pd` with zero gains,
  which commands exactly zero). The torque is io's `residual` slot (dar_mujoco.core.layouts.IO).
- **Observation.** A float64 Box (observation(joints), then CONTACT_OBSERVATION with the contact
  grasp): q (rad), dq (rad/s), one a joint of the robot (4 for planar-2x2), the reference q_ref
  and dq_ref at the next step's time,
  the phase (0 reach, 1 carry, 2 hold), the payload's pose (x, y m, yaw rad), and with
  grasp.model = "contact" the payload's height (m, from the grasp height). Non-finite entries
  (a simulation that diverged) read 0, and each is clipped to +-OBS_BOUND.
- **Reward.** Of the control periods of the step, each accounted by the loop's tally (the
  numbers every metric is read from): reward = -(w_tracking mean(e^2) / TRACKING_SCALE^2 +
  w_action mean(a^2) + w_slip (fraction of grasped periods whose grasp left eq. 6's friction
  cone) + w_failure [terminated]), e = q - q_ref (rad) over joints and periods, a the
  normalised action; weights REWARD_WEIGHTS, any of them changed by `reward_weights`.
- **Episode end.** Truncated at the scenario's duration; terminated when the run diverges (the
  loop's stop reasons) or the contact grasp's payload drops (loop.metrics.drop_event: it hangs
  tally.DROP_DEPTH below the grasp height, or a pad has not touched it for tally.DROP_GAP); the
  run is then ended, with status "dropped" and a reason saying when and why.
- **info.** `t` (s), `q` (4, rad, float64: the plant's state exactly), `e` (q - q_ref); at the
  episode's end `metrics` (the run's metrics.json as a dict), `status` and `reason`.
- **Seeds.** reset(seed=s) runs the scenario with seed s (its sensor-noise streams and the
  controller's generator), so its episode is `dar run SCENARIO --set seed=s`'s run; a reset
  without a seed draws the next scenario seed from the environment's generator. `vary={FIELD:
  SPEC}` (the sweep's specs, dar_mujoco.tools.sweep) draws each episode's perturbed fields
  from its seed: the values of sample 0 of `dar sweep --seed s --samples 1`.
- **Render.** render_mode="rgb_array": the frame (H, W, 3) of the current state through the
  project's off-screen renderer (dar_mujoco.tools.render, EGL or OSMesa chosen by tools.gl),
  with the tip trails of the last second; render_fps is one frame per step.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..core.layouts import IO, JOINTS, TALLY, WINDOWS
from ..errors import DarError
from ..loop.metrics import drop_event, drop_reason
from ..loop.scenario import Scenario, ScenarioError, load_scenario, with_overrides

# the built-in controllers an action can be a residual of (None: the action is the whole
# command); a plugin's compiled law (dar_mujoco.law) can be too, by name or "module:Class"
RESIDUALS = ("dsc", "rbfn-dsc", "pd")
RENDER_MODES = ("rgb_array",)
DEFAULT_SCENARIO = "paper-consistent"
TORQUE_SCALE = 50.0  # N m per unit of action, by default
TRACKING_SCALE = 0.01  # rad: a tracking error of this size costs w_tracking per step
REWARD_WEIGHTS = {"tracking": 1.0, "action": 0.01, "slip": 1.0, "failure": 100.0}
# the observation's entries, in order: (name, width; "J" the robot's joint count)
OBSERVATION_FIELDS = (("q", "J"), ("dq", "J"), ("q_ref", "J"), ("dq_ref", "J"), ("phase", 1), ("payload", 3))


def observation(joints: int) -> tuple[tuple[str, int], ...]:
    """The observation's entries for a robot of `joints` joints, in order: (name, width)."""
    return tuple((name, joints if width == "J" else width) for name, width in OBSERVATION_FIELDS)


OBSERVATION = observation(JOINTS)  # the paper robot's
CONTACT_OBSERVATION = (("payload_z", 1),)
# the observation's bound, each entry: far past any state the carry reaches (rad, rad/s, m);
# a state beyond it (a run diverging) reads as the bound
OBS_BOUND = 1e4
RENDER_SIZE = (480, 360)  # px, the rgb_array frame by default
RENDER_TRAIL_S = 1.0  # s of past states kept for the frame's trails
SEED_BOUND = 2**63  # the scenario seeds an environment's generator draws lie in [0, SEED_BOUND)
# residual=None: `pd` with zero gains commands exactly zero, so the action is the whole command
ZERO_LAW = ("controller.kp=0", "controller.kd=0")
E_ALL = WINDOWS.index("all")


class GymError(DarError):
    """Bad arguments to a Gymnasium environment of the carry, or a call out of order."""


@dataclasses.dataclass(frozen=True)
class Settings:
    """What an environment was made with, checked: the base scenario (overrides applied), the
    controller run under the action, the vary specs, steps per action, torque scale, reward
    weights."""

    base: Scenario
    controller: str
    specs: tuple
    steps_per_action: int
    torque_scale: float
    weights: dict
    contact: bool

    @property
    def joints(self) -> int:
        """The robot's joint count (both arms'): the action's size."""
        return self.base.robot.robot.dof

    @property
    def obs_size(self) -> int:
        fields = observation(self.joints) + (CONTACT_OBSERVATION if self.contact else ())
        return sum(width for _, width in fields)

    @property
    def step_time(self) -> float:
        """Simulated seconds per environment step."""
        return self.steps_per_action * self.base.time.control_period

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        """(observation space, action space) of one simulation."""
        obs = spaces.Box(-OBS_BOUND, OBS_BOUND, (self.obs_size,), np.float64)
        return obs, spaces.Box(-1.0, 1.0, (self.joints,), np.float32)

    def scenario(self, seed: int) -> Scenario:
        """The episode's scenario for a seed: the vary fields drawn from it, and seed = seed."""
        from ..loop.sampling import Samples, drawn_scenario

        values = Samples(self.base, self.specs, 1, seed).values(0) if self.specs else {}
        try:
            return drawn_scenario(self.base, values, seed)
        except ScenarioError as exc:
            raise GymError(f"vary: the draw {values} (seed {seed}) is not a valid scenario: {exc}") from None


def _assignment(key: Any, value: Any) -> str:
    """An overrides entry as the `--set` text it stands for."""
    if not isinstance(key, str):
        raise GymError(f"overrides: keys are field names such as 'time.duration', got {key!r}")
    if isinstance(value, str):
        return f"{key}={value}"  # as --set reads it: TOML, or a bare word
    if isinstance(value, np.generic):
        value = value.item()
    try:
        return f"{key}={json.dumps(value, allow_nan=False)}"
    except (TypeError, ValueError):
        raise GymError(f"overrides {key}: expected a number, bool, string or list, got {value!r}") from None


def _finite(value: Any) -> bool:
    """Whether value is a finite real number (not a bool)."""
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    return number and math.isfinite(value)


def _check_residual(residual: Any) -> None:
    """GymError unless `residual` names a compiled law (a plugin's, by name or "module:Class":
    dar_mujoco.law) that an action can be added to."""
    from ..controllers import available, create
    from ..controllers.law import Law
    from ..controllers.registry import ControllerError

    expected = f"expected None, one of {', '.join(RESIDUALS)} or a compiled law ('module:Class')"
    if not isinstance(residual, str) or (":" not in residual and residual not in available()):
        close = difflib.get_close_matches(residual, RESIDUALS, n=1) if isinstance(residual, str) else []
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise GymError(f"residual: {expected}, got {residual!r}{hint}")
    try:
        law = create(residual)
    except ControllerError as exc:
        raise GymError(f"residual: {exc}") from None
    if not isinstance(law, Law):
        from ..loop.batch import NOT_COMPILED

        raise GymError(f"residual {residual}: the environment runs compiled laws only: {NOT_COMPILED}")


def make_settings(
    scenario: str | Scenario,
    residual: str | None,
    control_steps_per_action: int,
    overrides: Mapping[str, Any] | None,
    vary: Mapping[str, str] | None,
    torque_scale: float,
    reward_weights: Mapping[str, float] | None,
) -> Settings:
    """The checked Settings of an environment (GymError, or ScenarioError for a bad scenario)."""
    from ..loop.sampling import SamplingError, parse_spec

    if residual is not None and residual not in RESIDUALS:
        _check_residual(residual)
    steps = control_steps_per_action
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise GymError(f"control_steps_per_action: expected a whole number >= 1, got {steps!r}")
    if not (_finite(torque_scale) and torque_scale > 0):
        raise GymError(f"torque_scale: expected a number of N m > 0, got {torque_scale!r}")
    weights = dict(REWARD_WEIGHTS)
    if reward_weights is not None and not isinstance(reward_weights, Mapping):
        kind = type(reward_weights).__name__
        raise GymError(f'reward_weights: expected a dict of terms to weights ({{"slip": 5}}), got {kind}')
    for key, value in (reward_weights or {}).items():
        if key not in REWARD_WEIGHTS:
            raise GymError(f"reward_weights: unknown term {key!r} (the terms: {', '.join(REWARD_WEIGHTS)})")
        if not _finite(value):
            raise GymError(f"reward_weights {key}: expected a finite number, got {value!r}")
        weights[key] = float(value)
    if overrides is not None and not isinstance(overrides, Mapping):
        raise GymError(f"overrides: expected a dict of fields to values, got {type(overrides).__name__}")
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    assignments = [_assignment(k, v) for k, v in (overrides or {}).items()]
    base = with_overrides(base, assignments + (list(ZERO_LAW) if residual is None else []))
    if vary is not None and not isinstance(vary, Mapping):
        raise GymError(f"vary: expected a dict of fields to specs, got {type(vary).__name__}")
    specs = []
    for field, spec in (vary or {}).items():
        if field == "seed":
            raise GymError("vary seed: cannot be varied; each episode's seed comes from reset(seed=...)")
        if field == "grasp.model":  # the observation's width and the episode's end depend on it
            raise GymError(
                "vary grasp.model: cannot be varied; it fixes the observation space and when an episode "
                'ends: make one environment per grasp model (overrides={"grasp.model": "contact"})'
            )
        try:
            specs.append(parse_spec(f"{field}={spec}", option="vary"))
        except SamplingError as exc:
            raise GymError(str(exc)) from None
    out = Settings(
        base, residual or "pd", tuple(specs), int(steps), float(torque_scale), weights,
        base.grasp.model == "contact",
    )  # fmt: skip
    out.scenario(0)  # a vary field that is not a field fails here, not at the first reset
    return out


def check_actions(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """An action (or a batch of them) as float64 in [-1, 1]; GymError for another shape, a
    complex or a non-finite entry."""
    if np.iscomplexobj(action):  # float64 would drop the imaginary part with only a warning
        raise GymError(f"action: expected real numbers of shape {shape}, got complex ones")
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise GymError(f"action: expected numbers of shape {shape}, got {type(action).__name__}") from None
    if a.shape != shape:
        raise GymError(f"action: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise GymError("action: every entry must be finite")
    return np.clip(a, -1.0, 1.0)


def backend(render_mode: str | None) -> None:
    """Check render_mode; for "rgb_array" choose the OpenGL backend (before mujoco is imported,
    when it is not yet)."""
    if render_mode is None:
        return
    if render_mode not in RENDER_MODES:
        raise GymError(f"render_mode: expected None or one of {', '.join(RENDER_MODES)}, got {render_mode!r}")
    from ..tools import gl

    gl.select_backend("auto")


def same_plant(a: Scenario, b: Scenario) -> bool:
    """Whether a plant built for a serves b (they differ in the seed alone)."""
    return dataclasses.replace(a, seed=0) == dataclasses.replace(b, seed=0)


class Carry:
    """n episodes stepping together through one closed loop (a Loop and its Stepper) on one
    plant: the mujoco plant for one simulation, a BatchPlant for several. Its arrays are (n, ...)."""

    def __init__(self, settings: Settings, scenarios: Sequence[Scenario], plant=None, reference=None):
        from ..loop.driver import Loop, Stepper
        from ..loop.reference import Reference

        first = scenarios[0]
        self.settings, self.n = settings, len(scenarios)
        self.reference = reference or Reference(first.reference, first.nominal)
        if plant is None:
            plant = make_plant(scenarios, self.reference)
        self.plant = plant
        self.loop = Loop(list(scenarios), settings.controller, self.reference)
        self.stepper = Stepper(self.loop, plant)
        io = IO.for_joints(self.loop.joints)
        self.residual = self.loop.io[:, io.slice("residual")]  # a view: the torque added to the law's
        self.period = first.time.control_period
        self._z = _height_view(plant) if settings.contact else None

    @property
    def t(self) -> float:
        """The time of the next control step, s."""
        return self.stepper.k * self.period

    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observations (n, obs_size), q (n, joints), e (n, joints)) at the current step."""
        q, dq, pose, _ = self.plant.state_views()
        q_ref, dq_ref, phase = self.reference_now()
        n, joints = self.n, self.loop.joints
        parts = [q, dq, np.broadcast_to(q_ref, (n, joints)), np.broadcast_to(dq_ref, (n, joints))]
        parts += [np.full((n, 1), phase), pose]
        if self._z is not None:
            parts.append(self._z().reshape(n, 1))
        obs = np.nan_to_num(np.concatenate(parts, axis=1), nan=0.0, posinf=0.0, neginf=0.0)
        np.clip(obs, -OBS_BOUND, OBS_BOUND, out=obs)
        return obs, q.copy(), q - q_ref

    def reference_now(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(q_ref, dq_ref, phase) at the next step: from the block's tables where it is in them."""
        k, block = self.stepper.k, self.stepper.block
        if block is not None and block.k0 <= k < block.k0 + len(block.times):
            j = k - block.k0
            return block.refs.q[j], block.refs.dq[j], float(block.phases[j])
        ref = self.reference(self.t)
        return ref.q, ref.dq, float(ref.phase)

    def _tally(self) -> tuple[np.ndarray, ...]:
        tally = self.loop.tally
        layout = TALLY.for_joints(self.loop.joints)
        count = layout.view(tally, "count")[:, E_ALL].copy()
        e_sq = layout.view(tally, "e_sq")[:, E_ALL].sum(axis=1)
        grasped = layout.view(tally, "grasp_steps").sum(axis=1)
        held = layout.view(tally, "held").sum(axis=1)
        return count, e_sq, grasped, held

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run one environment step under the actions (n, joints) in [-1, 1] of the simulations
        active; (reward, terminated, truncated) of each (n,)."""
        s, loop = self.settings, self.loop
        self.residual[:] = actions * s.torque_scale
        before = self._tally()
        was_active = loop.active.copy()
        self.stepper.advance(s.steps_per_action)
        after = self._tally()
        count, e_sq, grasped, held = (b - a for a, b in zip(before, after, strict=True))
        periods = np.maximum(count, 1.0)
        drop_time = TALLY.for_joints(loop.joints).view(loop.tally, "drop_time")
        dropped = was_active & (drop_time >= 0.0) if s.contact else None
        if dropped is not None:
            for i in np.flatnonzero(dropped & loop.active):
                event = drop_event(loop.tally[i], loop.scenarios[i])
                self.end(
                    int(i), f"{drop_reason(event)}: episode ended by the environment at t = {self.t:.6g} s"
                )
        # the loop deactivates a simulation that stops early (diverged; dropped, just above),
        # never one that runs to the end
        terminated = was_active & ~loop.active
        truncated = was_active & loop.active & (self.stepper.k >= loop.steps)
        w = s.weights
        cost = w["tracking"] * e_sq / (float(loop.joints) * periods) / TRACKING_SCALE**2
        cost += w["action"] * np.mean(actions**2, axis=1)
        cost += w["slip"] * (grasped - held) / periods
        cost += w["failure"] * terminated
        return np.where(was_active, -cost, 0.0), terminated, truncated

    def end(self, i: int, reason: str) -> None:
        """End simulation i's run at the current step, its payload dropped (the environment ends
        its episode)."""
        loop, k = self.loop, self.stepper.k
        loop.status[i], loop.reason[i], loop.active[i] = "dropped", reason, False
        loop.stop[i] = loop.logged[i] = k

    def outcome(self, i: int) -> dict[str, Any]:
        """The metrics, status and reason of simulation i's run so far (its episode's end)."""
        from ..loop.driver import outcomes

        result = outcomes(self.loop, self.plant.name, keep_logs=False, sims=[i])[0]
        return {"metrics": result.metrics, "status": result.status, "reason": result.reason}


def make_plant(scenarios: Sequence[Scenario], reference, threads: int = 1):
    """The plant of n episodes: the mujoco plant for one, a BatchPlant (threads) for several."""
    if len(scenarios) == 1:
        from ..loop.plants import create_plant

        return create_plant("mujoco", scenarios[0], reference)
    from ..loop.batch import BatchPlant

    return BatchPlant(scenarios, threads=threads)


def _height_view(plant):
    """A function giving the payload's height (n,) of the contact grasp, m."""
    model = plant.model if hasattr(plant, "model") else plant.models[0]
    adr = model.joint("payload_z").qposadr[0]
    if hasattr(plant, "data"):
        return lambda: np.array([plant.data.qpos[adr]])
    import mujoco

    qpos = plant.batch.component(mujoco.mjtState.mjSTATE_QPOS)
    return lambda: qpos[:, adr].copy()


class _Frames:
    """The project's renderer on the live state: a replay (tools.render) whose log is the
    episode's recent states (the trails), the camera framed on the reference's workspace."""

    def __init__(self, carry: Carry, size: tuple[int, int]) -> None:
        from ..tools.render import open_replay

        sc = carry.loop.scenarios[0]
        t = np.linspace(0.0, carry.loop.steps * carry.period, 400)
        ref = carry.reference(t)
        log = {"t": t, "q": ref.q, "payload": ref.payload, "tips": ref.tips, "e": ref.q * 0.0}
        log["phase"] = ref.phase
        if carry.settings.contact:
            log["payload_z"] = np.zeros(len(t))
        self.result = _Shown(sc, carry.loop.name, log)
        self.replay = open_replay(self.result, size=size)
        self.history: list[tuple] = []
        self.keep = max(2, int(round(RENDER_TRAIL_S / carry.settings.step_time)) + 1)

    def frame(self, carry: Carry) -> np.ndarray:
        from ..robot import analytic

        obs, q, e = carry.observe()
        pose = carry.plant.state_views()[2][0].copy()
        z = obs[0, -1] if carry.settings.contact else None
        tips = analytic.tip_positions(q[0], carry.loop.scenarios[0].robot)
        self.history = self.history[-(self.keep - 1) :] + [(carry.t, q[0], pose, tips, e[0], obs[0, 16], z)]
        rep = self.replay
        cols = list(zip(*self.history, strict=True))
        rep.t, rep.q, rep.payload, rep.tips, rep.e = (np.array(c) for c in cols[:5])
        rep.phase = np.array(cols[5]).astype(int)
        if z is not None:
            rep.z = np.array(cols[6])
        rep.t_last = float(rep.t[-1])
        w, h = rep.settings.size
        buf = np.empty((h, w, 3), dtype=np.uint8)
        rep.render(float(rep.t[-1]), buf)
        return np.ascontiguousarray(buf[::-1])

    def close(self) -> None:
        self.replay.close()


@dataclasses.dataclass
class _Shown:
    """What the renderer reads of a run (a RunResult's fields)."""

    scenario: Scenario
    controller: str
    log: dict
    plant: str = "mujoco"
    status: str = "ok"
    metrics: dict = dataclasses.field(default_factory=dict)


class Uncopyable:
    """Copying or pickling refused in one line: the environment's physics lives in MuJoCo's
    C memory (an mjData, an mjBatch), which a copy would share with the original or, once that
    one is closed, read after it was freed."""

    def _refuse(self, *args: Any) -> None:
        raise GymError(
            f"{type(self).__name__} cannot be copied or pickled: its physics lives in MuJoCo's C memory, "
            "which a copy would share; make another with gymnasium.make (the same seed gives the same "
            "episode)"
        )

    __copy__ = __deepcopy__ = __reduce_ex__ = __getstate__ = _refuse


class DualArmCarryEnv(Uncopyable, gym.Env):
    """The carry as a Gymnasium environment; see the module docstring (and README.md)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1000}

    def __init__(
        self,
        scenario: str | Scenario = DEFAULT_SCENARIO,
        residual: str | None = None,
        control_steps_per_action: int = 1,
        render_mode: str | None = None,
        overrides: Mapping[str, Any] | None = None,
        *,
        vary: Mapping[str, str] | None = None,
        torque_scale: float = TORQUE_SCALE,
        reward_weights: Mapping[str, float] | None = None,
        render_size: tuple[int, int] = RENDER_SIZE,
    ) -> None:
        backend(render_mode)
        self.settings = make_settings(
            scenario, residual, control_steps_per_action, overrides, vary, torque_scale, reward_weights
        )
        self.render_mode, self.render_size = render_mode, tuple(render_size)
        self.residual = residual
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.settings.step_time}
        self.observation_space, self.action_space = self.settings.spaces()
        self._carry: Carry | None = None
        self._frames: _Frames | None = None
        self._done = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(SEED_BOUND))
        scenario = self.settings.scenario(int(episode_seed))
        old = self._carry
        if old is not None and same_plant(old.loop.scenarios[0], scenario):
            self._carry = Carry(self.settings, [scenario], old.plant, old.reference)
        else:
            self._carry = Carry(self.settings, [scenario])
        self._done = False
        if self._frames is not None:
            self._frames.history.clear()
        obs, q, e = self._carry.observe()
        return obs[0], {"t": self._carry.t, "q": q[0], "e": e[0], "seed": int(episode_seed)}

    def step(self, action):
        if self._carry is None:
            raise GymError("step() before reset(): call reset() first")
        if self._done:
            raise GymError("step() after the episode ended: call reset() first")
        a = check_actions(action, (self.settings.joints,))
        carry = self._carry
        reward, terminated, truncated = carry.step(a[None])
        obs, q, e = carry.observe()
        info: dict[str, Any] = {"t": carry.t, "q": q[0], "e": e[0]}
        if terminated[0] or truncated[0]:
            self._done = True
            info.update(carry.outcome(0))
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: make the env with render_mode='rgb_array'")
            return None
        if self._carry is None:
            raise GymError("render() before reset(): call reset() first")
        if self._frames is None:
            self._frames = _Frames(self._carry, self.render_size)
        return self._frames.frame(self._carry)

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()
            self._frames = None
        self._carry = None

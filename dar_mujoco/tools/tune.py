"""Gain tuning with Optuna over paired Monte Carlo samples: `dar tune`.

`dar tune SCENARIO --controller NAME --param FIELD=SPEC ... --objective EXPR ... --trials N
--out DIR`. Each trial is the scenario (with --set) and one value of every --param field; it
runs the same --samples draws of the --vary fields, with the same seeds (loop.sampling's
draw_samples, tools.sweep's run_metrics: one batch per trial, since a batch shares the controller's
settings), so trials differ only in their gains. Each objective is aggregated over the draws
(--aggregate), each constraint is an Optuna constraint (Trial.set_constraint: infeasible
trials are kept and marked), and a draw that diverged, dropped the payload or is an invalid
scenario counts against the constraint `failed_draws`. Trial 0 is the scenario's own values of
the --param fields (enqueued): the baseline.

The study lives in --storage (default sqlite:///DIR/study.db), named after what is tuned, so
the same command again continues it to --trials in total, and several processes given one
storage share one study. DIR gets trials.csv, summary.md, best.toml (runnable by dar run and
dar compare), figures/ and tune.json (what was tuned).

SPEC: uniform:a:b, loguniform:a:b (a > 0), int:a:b (whole), choice:x,y,z (TOML values).
EXPR: a results.csv column (e_rms_1, torque_peak, grasp_hold_fraction, ...) or max(KEY) /
mean(KEY) over the joints of a per-joint metric; a constraint is EXPR>=x or EXPR<=x.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import re
import socket
import sys
import threading
import time
import urllib.parse
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers.law import log_width
from ..core.layouts import LOG, PHASES
from ..errors import DarError, short_error
from ..files import WRITE_ERRNOS, cannot_write, process_is_dead, process_record, write_text
from ..loop.metrics import GRASP_KEYS
from ..loop.sampling import Spec, draw_samples
from ..loop.scenario import MAX_LOG_BYTES, Scenario, ScenarioError, log_bytes, to_toml, with_overrides
from . import sweep as sw

SEARCH_KINDS = ("uniform", "loguniform", "int", "choice")
NOT_SEARCH_SPACES = {
    "normal": "normal is a distribution to draw from, not a search space",
    "grid": "grid is a sweep's design, not a search space",
}
AGGREGATES = ("mean", "max", "quantile")
DIRECTIONS = ("minimize", "maximize")
SAMPLERS = ("tpe", "cmaes", "random")
JOINT_REDUCERS = {"max": np.max, "mean": np.mean}
# The per-joint metrics of a results.csv row (KEY_1 .. KEY_<joints>) and of a phase (metrics["phases"]).
JOINT_METRICS = ("e_max", "e_rms", "e_max_carry", "e_rms_carry")
PHASE_KEYS = ("e_max", "e_rms", *GRASP_KEYS, "grasp_margin_min")
FAILED_DRAWS = "failed_draws"  # the constraint every study has: draws diverged, dropped or invalid
STUDY_PREFIX = "dar-tune-"
HEARTBEAT_S = 10  # a worker's heartbeat; a trial silent for GRACE_S is stale, failed and retried
GRACE_S = 60
RETRIES = 3  # times a stale trial is retried
STORAGE_TRIES, STORAGE_RETRY_S = 5, 0.5  # opening a storage another worker is creating
BASELINE_WAIT_S = 5.0  # how long a joiner waits for the creator's trial 0 before queuing it itself
TOP = 10  # summary.md's table of the best trials
HOLDOUT = 200  # fresh draws of the held-out sweep summary.md suggests
WORKER = f"{socket.gethostname()}:{os.getpid()}"  # who ran a trial (trials.csv's worker)
PROCESS = "process"  # a trial's user attribute: its worker as files.process_record, and its number
# results.csv's columns but the per-joint ones (KEY_1 .. KEY_<the robot's joints>: _joint_column)
COLUMNS = tuple(key for key in sw.ROW_METRICS[2:] + sw.CONTACT_METRICS if key not in JOINT_METRICS)


def _joint_column(text: str) -> bool:
    """Whether text is a per-joint metric's column, KEY_J (J from 1)."""
    base, _, joint = text.rpartition("_")
    return base in JOINT_METRICS and joint.isdigit() and int(joint) >= 1


class TuneError(DarError):
    """A study that cannot be set up: a bad --param, --objective, --constraint, or output."""


# -- what is measured ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Measure:
    """One number per draw: a results.csv column, or max/mean over the joints of a per-joint
    metric; read from the phase `phase` where the metric has per-phase values."""

    text: str
    key: str
    reduce: str | None = None
    phase: str | None = None

    def label(self) -> str:
        return f"{self.text} [{self.phase}]" if self.phase else self.text

    def of(self, metrics: dict[str, Any]) -> float:
        """Its value in one run's metrics (NaN where missing)."""
        source, key = metrics, self.key
        if self.phase:
            source = (metrics.get("phases") or {}).get(self.phase) or {}
        if self.reduce:
            values = source.get(key)
            if not isinstance(values, list) or any(_float(v) != _float(v) for v in values):
                return float("nan")
            return float(JOINT_REDUCERS[self.reduce]([_float(v) for v in values]))
        base, _, joint = key.rpartition("_")
        if base in JOINT_METRICS and joint.isdigit():
            values = source.get(base)
            inside = isinstance(values, list) and int(joint) <= len(values)
            return _float(values[int(joint) - 1]) if inside else float("nan")
        return _float(source.get(key))


def _float(value: Any) -> float:
    if value is None or isinstance(value, str):
        return float("nan")
    return float(value)


def parse_measure(text: str, option: str, phase: str | None = None) -> Measure:
    """EXPR: a column of results.csv (COLUMNS) or max(KEY) / mean(KEY) of a per-joint KEY."""
    text = text.strip()
    match = re.fullmatch(r"(\w+)\((\w+)\)", text)
    if match:
        reduce, key = match.groups()
        if reduce not in JOINT_REDUCERS:
            raise TuneError(f"{option} {text!r}: unknown aggregate {reduce!r} over joints; use max or mean")
        if key not in JOINT_METRICS:
            raise TuneError(
                f"{option} {text!r}: {key!r} is not a per-joint metric ({', '.join(JOINT_METRICS)})"
            )
    elif text in JOINT_METRICS:
        raise TuneError(
            f"{option} {text!r}: a per-joint metric; use max({text}), mean({text}) or "
            f"{text}_1 .. {text}_<joints>"
        )
    elif text in COLUMNS or _joint_column(text):
        reduce, key = None, text
    else:
        raise TuneError(
            f"{option} {text!r}: not a column of results.csv; use one of {', '.join(COLUMNS)}, "
            f"KEY_J (joint J of {', '.join(JOINT_METRICS)}) or max(KEY) / mean(KEY) over joints"
        )
    base = key.rpartition("_")[0] if key not in PHASE_KEYS and key[-1:].isdigit() else key
    return Measure(text, key, reduce, phase if phase and base in PHASE_KEYS else None)


@dataclasses.dataclass(frozen=True)
class Constraint:
    """EXPR>=bound or EXPR<=bound, on every draw (its worst draw decides)."""

    text: str
    measure: Measure
    op: str
    bound: float

    def violation(self, values: np.ndarray) -> tuple[float, float]:
        """(the worst draw's value, how far it is past the bound: > 0 infeasible); a draw
        without a value (an invalid scenario, a grasp never on) violates it without bound."""
        finite = values[np.isfinite(values)]
        worst = float("nan") if not finite.size else float(finite.min() if self.op == ">=" else finite.max())
        if finite.size < values.size or not finite.size:
            return worst, math.inf
        return worst, (self.bound - worst) if self.op == ">=" else (worst - self.bound)


def parse_constraint(text: str) -> Constraint:
    match = re.fullmatch(r"\s*([\w()]+)\s*(>=|<=)\s*(\S+)\s*", text)
    try:
        bound = float(match.group(3)) if match else float("nan")
    except ValueError:
        bound = float("nan")
    if not match or not math.isfinite(bound):
        raise TuneError(
            f"--constraint {text!r}: expected METRIC>=x or METRIC<=x, e.g. grasp_hold_fraction>=0.99"
        )
    return Constraint(text.strip(), parse_measure(match.group(1), "--constraint"), match.group(2), bound)


def parse_aggregate(text: str) -> tuple[str, float | None]:
    kind, _, q = text.partition(":")
    if kind not in AGGREGATES or (kind == "quantile") != bool(q):
        raise TuneError(f"--aggregate {text!r}: expected mean, max or quantile:q (0 <= q <= 1)")
    if kind != "quantile":
        return kind, None
    try:
        value = float(q)
    except ValueError:
        value = float("nan")
    if not 0 <= value <= 1:
        raise TuneError(f"--aggregate {text!r}: expected mean, max or quantile:q (0 <= q <= 1)")
    return kind, value


def aggregate(values: np.ndarray, how: tuple[str, float | None]) -> float:
    """The draws' values (the finite ones) in one number; NaN when none is finite."""
    finite = values[np.isfinite(values)]
    if not finite.size:
        return float("nan")
    kind, q = how
    return float(
        finite.mean() if kind == "mean" else finite.max() if kind == "max" else np.quantile(finite, q)
    )


# -- the plan -----------------------------------------------------------------------------


@dataclasses.dataclass
class TunePlan:
    """What a study is: its identity names the study in the storage and marks DIR."""

    base: Scenario
    controller: str
    params: list[Spec]
    objectives: list[Measure]
    directions: list[str]
    constraints: list[Constraint]
    aggregate: tuple[str, float | None]
    specs: list[Spec]
    samples: int
    seed: int
    sampler: str
    phase: str | None = None

    def describe(self) -> dict[str, Any]:
        """What the study searches and how, as tune.json records it (with the base scenario, its
        identity)."""
        return {
            "controller": self.controller,
            "params": [s.describe() for s in self.params],
            "objectives": [m.label() for m in self.objectives],
            "directions": self.directions,
            "constraints": [c.text for c in self.constraints],
            "aggregate": list(self.aggregate),
            "vary": [s.describe() for s in self.specs],
            "samples": self.samples,
            "seed": self.seed,
            "sampler": self.sampler,
        }

    def identity(self) -> str:
        text = json.dumps({"base": to_toml(self.base), **self.describe()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def study_name(self) -> str:
        return STUDY_PREFIX + self.identity()[:16]

    def baseline(self) -> dict[str, Any]:
        """The scenario's own value of each --param field (trial 0); TuneError where it is not
        one value inside the search space."""
        doc = self.base.to_dict()
        out = {}
        for spec in self.params:
            table: Any = doc
            for part in spec.field.split("."):
                table = table.get(part) if isinstance(table, dict) else None
            value = table
            if isinstance(value, list) and value and all(v == value[0] for v in value):
                value = value[0]
            if isinstance(value, list):
                raise TuneError(
                    f"--param {spec.field}: the scenario's value {value} differs per joint, and a search "
                    "space sets one value for all; --set it to one number so trial 0 is the scenario's own"
                )
            if not _inside(spec, value):
                raise TuneError(
                    f"--param {spec.field}: the scenario's own value {value!r} is outside "
                    f"{spec.kind}{list(spec.args)}; trial 0 runs the scenario's own values, so widen "
                    "the space or --set it"
                )
            out[spec.field] = value
        return out


def _inside(spec: Spec, value: Any) -> bool:
    if spec.kind == "choice":
        return value in spec.args
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    if spec.kind == "int" and value != int(value):
        return False
    return spec.args[0] <= value <= spec.args[1]


def check_plan(plan: TunePlan) -> None:
    """Bad input before anything is written: the fields, the baseline, the sampler's reach."""
    from ..controllers import create
    from ..tools.sweep import batch_controller_problem

    if (problem := batch_controller_problem(plan.controller, "--controller")) is not None:
        raise TuneError(problem)
    law = create(plan.controller)
    fields = [s.field for s in plan.params]
    for field in fields:  # a gain the law never reads: every trial would score the same
        section, _, name = field.partition(".")
        name = name.split(".")[0].split("[")[0]
        if section == "controller" and name not in law.reads:
            what = "a plugin's [controller.params]" if name == "params" else name
            raise TuneError(
                f"--param {field}: {plan.controller} never reads {what}, so every trial would score the "
                f"same; it reads {', '.join(law.reads)}"
            )
    if not fields:
        raise TuneError("dar tune: give at least one --param FIELD=SPEC")
    joints = plan.base.robot.robot.dof
    measures = [("--objective", m) for m in plan.objectives] + [
        ("--constraint", c.measure) for c in plan.constraints
    ]
    for option, measure in measures:  # a joint the robot does not have: every trial NaN
        if _joint_column(measure.key) and int(measure.key.rpartition("_")[2]) > joints:
            raise TuneError(
                f"{option} {measure.text!r}: robot {plan.base.robot.robot.name!r} has {joints} joints"
            )
    if len(set(fields)) != len(fields):
        raise TuneError(f"--param: a field is given twice ({', '.join(fields)})")
    both = set(fields) & {s.field for s in plan.specs}
    if both:
        raise TuneError(f"--param and --vary both name {', '.join(sorted(both))}: a field is tuned or drawn")
    if "seed" in fields:
        raise TuneError("--param seed: the draws' seeds come from --seed; seed is not a gain")
    for spec in plan.params:
        low = spec.args[0]
        try:
            with_overrides(plan.base, [f"{spec.field}={json.dumps(low)}"])
        except ScenarioError as exc:
            raise TuneError(f"--param {spec.field}: {exc}") from None
    plan.baseline()
    from ..loop.reference import Reference

    Reference(plan.base.reference, plan.base.nominal)  # the scenario's own reference is valid
    if len(plan.directions) not in (1, len(plan.objectives)):
        raise TuneError(
            f"--direction: give one (for every objective) or one per --objective ({len(plan.objectives)})"
        )
    if plan.sampler not in SAMPLERS:
        raise TuneError(f"--sampler: expected one of {', '.join(SAMPLERS)}, got {plan.sampler!r}")
    if plan.sampler == "cmaes" and len(plan.objectives) > 1:
        raise TuneError("--sampler cmaes: CMA-ES optimises one objective; use tpe or random for several")
    if plan.phase is not None and plan.phase not in PHASES:
        raise TuneError(f"--phase: expected one of {', '.join(PHASES)}, got {plan.phase!r}")
    draw_samples(plan.base, plan.specs, plan.samples, plan.seed)  # --vary and --samples
    joints = plan.base.robot.robot.dof
    size = log_bytes(plan.base.time, plan.samples, LOG.for_joints(joints).size + log_width(law, joints))
    if size > MAX_LOG_BYTES:  # a trial's draws run as one batch, which holds every draw's log
        raise TuneError(
            f"--samples {plan.samples}: a trial runs its draws as one batch, whose logs would take "
            f"{size / 1e9:.3g} GB, more than the {MAX_LOG_BYTES / 1e9:g} GB a batch may log; use fewer "
            f"--samples or log less often (--set time.log_every=N, now {plan.base.time.log_every})"
        )


# -- one trial ------------------------------------------------------------------------------


def evaluate(plan: TunePlan, params: dict[str, Any], threads: int) -> dict[str, Any]:
    """One trial's gains on every draw: {"values": objectives, "constraints": {name: (worst
    draw's value, violation)}, "failed": draws diverged/dropped/invalid, "statuses": counts}."""
    n = plan.samples
    try:
        scenario = with_overrides(plan.base, [f"{f}={json.dumps(v)}" for f, v in params.items()])
        samples = draw_samples(scenario, plan.specs, n, plan.seed)
        runs = sw.run_metrics(samples, plan.controller, threads)
    except DarError as exc:  # gains that make an invalid scenario: every draw fails, the study goes on
        runs = [{"status": "invalid", "reason": str(exc)}] * n
    if any(r.get("status") == "interrupted" for r in runs):  # the batch kept what it ran: not a result
        raise KeyboardInterrupt
    ok = [r.get("status") == "ok" for r in runs]  # not diverged, dropped or invalid
    values = []
    for m in plan.objectives:
        column = np.array([m.of(r) if good else np.nan for r, good in zip(runs, ok, strict=True)])
        values.append(aggregate(column, plan.aggregate))
    constraints = {c.text: c.violation(np.array([c.measure.of(r) for r in runs])) for c in plan.constraints}
    statuses: dict[str, int] = {}
    for r in runs:
        statuses[r.get("status", "?")] = statuses.get(r.get("status", "?"), 0) + 1
    return {"values": values, "constraints": constraints, "failed": n - sum(ok), "statuses": statuses}


# -- the study ------------------------------------------------------------------------------


def _optuna():
    try:
        import optuna
    except ImportError:
        raise TuneError("dar tune: Optuna is not installed; pip install 'dar-mujoco[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # trials.csv says what failed
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    # said once in the README (CMA-ES searches without the constraints; trials are still marked)
    warnings.filterwarnings("ignore", message="Constraints have been set, but CmaEsSampler")
    return optuna


_PASSWORD = re.compile(r"(?P<head>://[^/?#@:]*):(?P<password>[^/?#@]*)@")


def redacted(url: str) -> str:
    """A storage URL as printed and written: its password (user:PASSWORD@host) as ***."""
    return _PASSWORD.sub(lambda m: f"{m['head']}:***@", url)


def _scrubbed(text: str, url: str) -> str:
    """An error message about url without the URL's password, raw or percent-decoded (one of
    fewer than 4 characters is left: it would blank out common letters of the message)."""
    match = _PASSWORD.search(url)
    if match and match["password"]:
        for secret in {match["password"], urllib.parse.unquote(match["password"])}:
            if len(secret) >= 4:
                text = text.replace(secret, "***")
    return text


def _in_memory(url: str) -> bool:
    """Whether an SQLite URL names a database held in this process's memory only."""
    if not url.startswith("sqlite"):
        return False
    from sqlalchemy.engine import make_url

    try:
        parsed = make_url(url)
    except Exception:  # SQLAlchemy's own refusal says more, when the storage is opened
        return False
    return parsed.database in (None, "", ":memory:") or parsed.query.get("mode") == "memory"


def storage_failure(exc: BaseException, url: str) -> TuneError:
    """A storage that failed mid-study (a full disk, a database gone away) as one line; what it
    holds is kept, and the same command continues from there."""
    cause = exc.__cause__ or exc.__context__ or exc
    return TuneError(
        f"--storage {redacted(url)}: cannot write to it ({_scrubbed(short_error(cause), url)}); the "
        "trials it holds are kept: free the space (or restart the database) and run the same command "
        "again to continue"
    )


def _with_driver(url: str) -> str:
    """postgresql://... with the driver the tune extra installs (psycopg, version 3) where the
    one SQLAlchemy picks for a bare postgresql:// (psycopg2) is absent."""
    import importlib.util

    scheme, sep, rest = url.partition("://")
    if scheme in ("postgresql", "postgres") and sep and importlib.util.find_spec("psycopg2") is None:
        if importlib.util.find_spec("psycopg") is not None:
            return f"postgresql+psycopg://{rest}"
    return url


def _storage(optuna, url: str):
    """An RDB URL (sqlite:///, postgresql://, mysql://) with heartbeats, so the trial of a
    worker that died is retried, or journal:PATH (a journal file, for a shared file system).
    Workers that open a new database at once race to create its tables: the loser tries again."""
    if _in_memory(url):
        raise TuneError(
            f"--storage {url}: an in-memory database ends with this process, so the study could not "
            "be continued or shared; give a file (sqlite:///PATH) or leave --storage out"
        )
    driven = _with_driver(url)
    retry = optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=RETRIES)
    for attempt in range(STORAGE_TRIES):
        try:
            if url.startswith("journal:"):
                from optuna.storages.journal import JournalFileBackend

                return optuna.storages.JournalStorage(JournalFileBackend(url[len("journal:") :]))
            return optuna.storages.RDBStorage(
                driven,
                heartbeat_interval=HEARTBEAT_S,
                grace_period=GRACE_S,
                heartbeat_stale_trial_callback=retry,
            )
        except Exception as exc:  # the driver's or SQLAlchemy's own: one line naming the URL
            import sqlalchemy.exc

            racing = isinstance(exc, sqlalchemy.exc.IntegrityError | sqlalchemy.exc.OperationalError)
            if not racing or attempt == STORAGE_TRIES - 1:
                raise TuneError(
                    f"--storage {redacted(url)}: cannot open it ({_scrubbed(short_error(exc), url)})"
                ) from None
            time.sleep(STORAGE_RETRY_S)
    raise AssertionError("unreachable")


def _sampler(optuna, plan: TunePlan, seed: int):
    if plan.sampler == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise TuneError(
                "--sampler cmaes: the cmaes package is missing; pip install 'dar-mujoco[tune]'"
            ) from None
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    if plan.sampler == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.TPESampler(seed=seed)


def _suggest(trial, spec: Spec) -> Any:
    a = spec.args
    if spec.kind == "choice":
        return trial.suggest_categorical(spec.field, list(a))
    if spec.kind == "int":
        return trial.suggest_int(spec.field, a[0], a[1])
    return trial.suggest_float(spec.field, a[0], a[1], log=spec.kind == "loguniform")


def _prepare(out: Path, plan: TunePlan, storage: str) -> None:
    """DIR for this study: new, or this study's own (continued); another study's is refused."""
    marker = out / "tune.json"
    if out.exists() and not out.is_dir():
        raise TuneError(f"--out {out}: exists and is not a directory")
    if marker.exists():
        if not sw.marks(marker, plan.identity()):
            raise TuneError(f"--out {out}: holds another study (other arguments); use another --out")
    elif out.exists() and any(p.name != "study.db" for p in out.iterdir()):
        raise TuneError(f"--out {out}: exists and is not a study directory; use another --out")
    out.mkdir(parents=True, exist_ok=True)
    from .. import __version__

    record = {
        "identity": plan.identity(),
        "study": plan.study_name,
        "storage": redacted(storage),
        "dar_mujoco": __version__,
        **plan.describe(),
    }
    write_text(marker, json.dumps(record, indent=2) + "\n")
    write_text(out / "base_scenario.toml", to_toml(plan.base))


def tune(
    plan: TunePlan,
    out: Path,
    *,
    trials: int,
    storage: str | None = None,
    threads: int = 1,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """Run (or continue) the study to `trials` complete trials; returns the rows of trials.csv."""
    out = Path(out)
    if trials < 1:
        raise TuneError(f"--trials: must be >= 1, got {trials}")
    if threads < 1:
        raise TuneError(f"--threads: must be >= 1, got {threads}")
    check_plan(plan)
    optuna = _optuna()
    # the path quoted, so that "?", "%" or "#" in --out stay in the file's name (SQLAlchemy unquotes it)
    url = storage or f"sqlite:///{urllib.parse.quote(str(out / 'study.db'))}"
    store = _storage(optuna, url) if storage else None  # a bad URL before DIR is made
    _prepare(out, plan, url)
    store = store or _storage(optuna, url)
    hook = threading.excepthook
    threading.excepthook = functools.partial(_quiet_storage_threads, hook)
    try:
        return _optimize(optuna, plan, out, store, trials=trials, threads=threads, progress=progress)
    except Exception as exc:
        if _storage_failed(exc):  # a full disk, a database gone away
            raise storage_failure(exc, url) from None
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:  # the report's files
            raise TuneError(
                f"{cannot_write(out, exc)}; the study keeps its trials: free the space and run the same "
                "command again to write them"
            ) from None
        raise
    finally:
        threading.excepthook = hook
        engine = getattr(store, "engine", None)
        if engine is not None:  # its connections closed: the study's file is no longer held open
            engine.dispose()


def _storage_failed(exc: BaseException) -> bool:
    """Whether the storage failed under exc (Optuna wraps the database's errors in
    StorageInternalError, and its trial bookkeeping may raise again while handling one)."""
    from optuna.exceptions import StorageInternalError
    from sqlalchemy.exc import DBAPIError

    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, StorageInternalError | DBAPIError):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _quiet_storage_threads(hook, args) -> None:
    """threading.excepthook while a study runs: a storage failure in Optuna's heartbeat thread
    is left to the main thread, which meets it too and says it in one line."""
    if args.exc_value is not None and _storage_failed(args.exc_value):
        return
    hook(args)


def _open_study(optuna, plan: TunePlan, store):
    """The study, created or loaded, with trial 0 (the baseline) queued exactly once.

    The worker that creates the study seeds its sampler with --seed and queues trial 0. One
    that finds it made but empty waits BASELINE_WAIT_S for the creator's trial 0; if none comes
    (the creator was killed in between), it adopts the study: --seed and trial 0 are its own.
    Any other joiner samples with a seed of its own."""
    directions = plan.directions * (len(plan.objectives) if len(plan.directions) == 1 else 1)
    try:
        study = optuna.create_study(
            storage=store, study_name=plan.study_name, sampler=_sampler(optuna, plan, plan.seed),
            directions=directions,
        )  # fmt: skip
    except optuna.exceptions.DuplicatedStudyError:
        study_id = store.get_study_id_from_name(plan.study_name)
        deadline = time.monotonic() + BASELINE_WAIT_S
        while not (existing := len(store.get_all_trials(study_id, deepcopy=False))):
            if time.monotonic() > deadline:
                break
            time.sleep(0.1)
        own = plan.seed if not existing else None
        if own is None:
            own = int(np.random.SeedSequence([plan.seed, existing, os.getpid()]).generate_state(1)[0])
        sampler = _sampler(optuna, plan, own)
        study = optuna.load_study(study_name=plan.study_name, storage=store, sampler=sampler)
        if existing:
            return study, directions
    study.enqueue_trial(plan.baseline(), user_attrs={"baseline": True})
    return study, directions


def _optimize(optuna, plan: TunePlan, out: Path, store, *, trials: int, threads: int, progress: bool):
    study, directions = _open_study(optuna, plan, store)
    complete = (optuna.trial.TrialState.COMPLETE,)

    current: list[int] = []  # the trial this process runs (retried if Ctrl-C stops it)
    counted = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.RUNNING)

    def objective(trial):
        current[:] = [trial.number]
        trial.set_user_attr("worker", WORKER)
        trial.set_user_attr(PROCESS, {**process_record(), "trial": trial.number})
        _retry_dead(optuna, study)
        # --trials in all: this trial runs only if the complete trials and the running ones
        # numbered up to it (its own included) are not more; else another worker's is the last
        ahead = study.get_trials(deepcopy=False, states=counted)
        if sum(t.state == counted[0] or t.number <= trial.number for t in ahead) > trials:
            trial.set_user_attr("skipped", f"--trials {trials} reached by the trials complete or running")
            study.stop()
            raise optuna.TrialPruned()
        params = {spec.field: _suggest(trial, spec) for spec in plan.params}
        start = time.perf_counter()
        result = evaluate(plan, params, threads)
        trial.set_user_attr("wall_time_s", time.perf_counter() - start)
        trial.set_user_attr(FAILED_DRAWS, result["failed"])
        trial.set_user_attr("statuses", result["statuses"])
        trial.set_constraint(FAILED_DRAWS, float(result["failed"]))
        for name, (worst, violation) in result["constraints"].items():
            trial.set_user_attr(f"constraint:{name}", None if math.isnan(worst) else worst)
            trial.set_constraint(name, violation)
        worst = [math.inf if d == "minimize" else -math.inf for d in directions]
        values = [w if math.isnan(v) else v for v, w in zip(result["values"], worst, strict=True)]
        return values[0] if len(values) == 1 else values

    _retry_dead(optuna, study)
    done = len(study.get_trials(deepcopy=False, states=complete))
    bar = _bar(trials, done, progress)

    def tick(study, trial):
        if bar is not None:
            bar.n = len(study.get_trials(deepcopy=False, states=complete))
            best = _best(_rows(study, plan), plan)
            if best:
                bar.set_postfix_str(
                    f"best {best[0]['number']}: " + ", ".join(f"{v:.4g}" for v in _values(best[0], plan))
                )
            bar.refresh()

    try:
        if trials > done:
            study.optimize(
                objective,
                n_trials=trials - done,
                callbacks=[optuna.study.MaxTrialsCallback(trials, states=counted), tick],
                gc_after_trial=False,
            )
    except KeyboardInterrupt:
        _retry_interrupted(study, current)
        raise
    finally:
        if bar is not None:
            bar.close()
        in_flight = sys.exc_info()[1]
        try:
            rows = _rows(study, plan)
            report(plan, rows, out, study)
        except Exception:
            if in_flight is None:
                raise
            # the failure in flight (a storage gone, a disk full) says what went wrong first
    return rows


def _retry(study, t) -> None:
    """Trial t queued again with its parameters (and its baseline mark), as retry_of t."""
    attrs = {k: v for k, v in t.user_attrs.items() if k == "baseline"} | {"retry_of": t.number}
    study.enqueue_trial(t.params, user_attrs=attrs)


def _retry_interrupted(study, current: list[int]) -> None:
    """The trial a Ctrl-C stopped (Optuna marks it failed) queued again with its parameters, so
    the next run of the command does it first."""
    for t in study.get_trials(deepcopy=False):
        if t.number in current and not t.values:
            _retry(study, t)


def _retry_dead(optuna, study) -> None:
    """The running trials whose worker is provably dead (killed on this machine: its pid and
    start time, files.process_is_dead) failed and queued again with their parameters at once,
    any storage; a dead worker elsewhere is found by the RDB storages' heartbeat (GRACE_S)."""
    running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for t in running:
        record = t.user_attrs.get(PROCESS)
        if not isinstance(record, dict) or record.get("trial") != t.number or not process_is_dead(record):
            continue
        try:  # only the worker that fails it queues it again
            failed = study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
        if failed:
            _retry(study, t)


def _bar(total: int, done: int, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total, initial=done, desc="tune", unit="trial", disable=None, leave=False, file=sys.stderr
    )


# -- the report -----------------------------------------------------------------------------


def _rows(study, plan: TunePlan) -> list[dict[str, Any]]:
    """trials.csv: every trial in number order."""
    rows = []
    names = [m.label() for m in plan.objectives]
    for t in study.get_trials(deepcopy=False):
        constraints = t.constraints
        row: dict[str, Any] = {
            "number": t.number,
            "state": t.state.name.lower(),
            "baseline": bool(t.user_attrs.get("baseline", False)),
            "feasible": bool(constraints) and all(v <= 0 for v in constraints.values()),
        }
        row.update({spec.field: t.params.get(spec.field, "") for spec in plan.params})
        values = t.values or [""] * len(names)
        row.update(dict(zip(names, values, strict=True)))
        row[FAILED_DRAWS] = t.user_attrs.get(FAILED_DRAWS, "")
        row["draws"] = " ".join(f"{k}:{v}" for k, v in sorted(t.user_attrs.get("statuses", {}).items()))
        for c in plan.constraints:
            row[f"worst:{c.text}"] = t.user_attrs.get(f"constraint:{c.text}", "")
            row[f"violation:{c.text}"] = constraints.get(c.text, "")
        row["retry_of"] = t.user_attrs.get("retry_of", t.system_attrs.get("failed_trial", ""))
        row["wall_time_s"] = t.user_attrs.get("wall_time_s", "")
        rows.append(row)
    return rows


def _values(row: dict[str, Any], plan: TunePlan) -> list[float]:
    return [float(row[m.label()]) for m in plan.objectives]


def _signs(plan: TunePlan) -> list[float]:
    directions = plan.directions * (len(plan.objectives) if len(plan.directions) == 1 else 1)
    return [1.0 if d == "minimize" else -1.0 for d in directions]


def _best(rows: list[dict[str, Any]], plan: TunePlan) -> list[dict[str, Any]]:
    """The feasible complete trials, best first (one objective), or the Pareto front ordered by
    the first objective (several)."""
    signs = _signs(plan)
    feasible = [r for r in rows if r["state"] == "complete" and r["feasible"]]
    keyed = [(np.array(_values(r, plan)) * signs, r) for r in feasible]
    if len(signs) > 1:
        keyed = [(k, r) for k, r in keyed if not any(np.all(o <= k) and np.any(o < k) for o, _ in keyed)]
    keyed.sort(key=lambda kr: (tuple(kr[0]), kr[1]["number"]))
    return [r for _, r in keyed]


def _excess(row: dict[str, Any], plan: TunePlan) -> float:
    """How far a trial is from feasible: its failed draws plus its positive violations (as
    Optuna's TPE ranks infeasible trials)."""
    violations = [_number(row.get(f"violation:{c.text}", "")) for c in plan.constraints]
    return _number(row[FAILED_DRAWS]) + sum(v for v in violations if v > 0)


def _number(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.inf


def _scenario_of(plan: TunePlan, row: dict[str, Any], name: str) -> Scenario:
    assignments = [f"{s.field}={json.dumps(row[s.field])}" for s in plan.params]
    assignments += [f"name={json.dumps(name)}"]
    return with_overrides(plan.base, assignments)


def report(plan: TunePlan, rows: list[dict[str, Any]], out: Path, study) -> None:
    """trials.csv, summary.md, best.toml (and pareto/TRIAL.toml for several objectives), figures/."""
    write_text(out / "trials.csv", sw.csv_text(rows))
    best = _best(rows, plan)
    if best:
        scenario = _scenario_of(plan, best[0], f"{plan.base.name}-tuned")
        header = (
            f"# dar tune: trial {best[0]['number']} of {plan.study_name}; "
            f"dar run best.toml --controller {plan.controller}\n"
        )
        write_text(out / "best.toml", header + to_toml(scenario))
        if len(plan.objectives) > 1:
            (out / "pareto").mkdir(exist_ok=True)
            for r in best:
                sc = _scenario_of(plan, r, f"{plan.base.name}-trial-{r['number']}")
                write_text(out / "pareto" / f"trial-{r['number']}.toml", to_toml(sc))
    write_text(out / "summary.md", summary_markdown(plan, rows, out))
    _figures(study, plan, out)


def _spec_text(spec: Spec) -> str:
    """FIELD=SPEC as --vary reads it back."""
    if spec.kind == "choice":
        return f"{spec.field}=choice:{','.join(json.dumps(v) for v in spec.args)}"
    return f"{spec.field}={spec.kind}:{':'.join(str(a) for a in spec.args)}"


def _cell(value: Any) -> str:
    if value is None or value == "":
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_markdown(plan: TunePlan, rows: list[dict[str, Any]], out: Path) -> str:
    """Baseline against best, the top TOP (or the Pareto front), the states."""
    names = [m.label() for m in plan.objectives]
    constraints = [FAILED_DRAWS] + [f"worst:{c.text}" for c in plan.constraints]
    head = ["trial", *[s.field for s in plan.params], *names, *constraints, "feasible"]

    def line(r):
        cells = [r["number"], *[r[s.field] for s in plan.params], *[r[n] for n in names]]
        cells += [r[c] for c in constraints] + ["yes" if r["feasible"] else "no"]
        return "| " + " | ".join(_cell(c) for c in cells) + " |"

    table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    how = plan.aggregate[0] + (f" {plan.aggregate[1]:g}" if plan.aggregate[1] is not None else "")
    directions = plan.directions * (len(names) if len(plan.directions) == 1 else 1)
    complete = [r for r in rows if r["state"] == "complete"]
    lines = [
        f"# Tune {plan.controller} on {plan.base.name}: {len(complete)} trials, "
        f"{plan.samples} paired samples, seed {plan.seed}, sampler {plan.sampler}",
        "",
        "Objectives ("
        + how
        + " over the samples): "
        + ", ".join(f"{n} ({d})" for n, d in zip(names, directions, strict=True)),
        "Constraints (every sample): "
        + ", ".join(
            [f"{FAILED_DRAWS} == 0 (diverged, dropped or invalid)"] + [c.text for c in plan.constraints]
        ),
    ]
    if plan.specs:
        lines.append("Varied: " + ", ".join(f"`{s.field}` {s.kind}{list(s.args)}" for s in plan.specs))
    baseline = [r for r in rows if r["baseline"] and r["state"] == "complete"]
    best = _best(rows, plan)
    lines += ["", "## Baseline and best", "", *table]
    lines += [line(r).replace("| ", "| baseline ", 1) for r in baseline[:1]]
    if best:
        lines += [line(best[0]).replace("| ", "| best ", 1)]
        lines += ["", f"`dar run {out / 'best.toml'} --controller {plan.controller}` runs the best."]
        if plan.specs:
            vary = " ".join(f"--vary '{_spec_text(s)}'" for s in plan.specs)
            lines += ["", "Held out on fresh draws (another seed), the best and the baseline:", ""]
            lines += [
                f"    dar sweep {out / name}.toml --controllers {plan.controller} {vary} --samples {HOLDOUT} "
                f"--seed {plan.seed + 1} --out {out / 'holdout'}-{name}"
                for name in ("best", "base_scenario")
            ]
    else:
        closest = sorted(complete, key=lambda r: (_excess(r, plan), r["number"]))[:1]
        lines += [line(r).replace("| ", "| closest ", 1) for r in closest]
        lines += ["", "No feasible trial yet: no best.toml (closest: the smallest sum of violations)."]
    if len(names) == 1:
        lines += ["", f"## Top {TOP} feasible", "", *table, *[line(r) for r in best[:TOP]]]
    else:
        lines += [
            "",
            f"## Pareto front ({len(best)} trials, pareto/trial-N.toml)",
            "",
            *table,
            *[line(r) for r in best],
        ]
    states: dict[str, int] = {}
    for r in rows:
        states[r["state"]] = states.get(r["state"], 0) + 1
    infeasible = sum(r["state"] == "complete" and not r["feasible"] for r in rows)
    lines += [
        "",
        "Trials by state: "
        + ", ".join(f"{k} {v}" for k, v in sorted(states.items()))
        + f"; infeasible {infeasible}",
    ]
    return "\n".join(lines) + "\n"


def _figures(study, plan: TunePlan, out: Path) -> None:
    """figures/: optimisation history, parameter importances, objective against each parameter
    (slice), and for several objectives the Pareto front; each objective its own, from Optuna's
    matplotlib visualisations. A figure Optuna cannot draw (too few trials) is skipped with a note."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    optuna = _optuna()
    vis = optuna.visualization.matplotlib
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    if not study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        return
    names = [m.label() for m in plan.objectives]
    several = len(names) > 1
    jobs = []
    for i, name in enumerate(names):
        target = (
            {"target": (lambda t, i=i: t.values[i]), "target_name": name}
            if several
            else {"target_name": name}
        )
        suffix = f"_{i + 1}" if several else ""
        jobs += [
            (
                f"optimization_history{suffix}",
                lambda target=target: vis.plot_optimization_history(study, **target),
            ),
            (f"param_importances{suffix}", lambda target=target: vis.plot_param_importances(study, **target)),
            (f"slice{suffix}", lambda target=target: vis.plot_slice(study, **target)),
        ]
    if several and len(names) <= 3:
        jobs.append(("pareto_front", lambda: vis.plot_pareto_front(study, target_names=names)))
    for name, draw in jobs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                ax = draw()
            except Exception as exc:  # Optuna's (too few trials, an infinite objective): the study stands
                print(f"dar: note: figures/{name}.png not drawn ({short_error(exc)})", file=sys.stderr)
                continue
            axes = np.atleast_1d(ax)
            fig = axes.flat[0].figure
            fig.set_size_inches(max(6, 3 * axes.size), 4)
            fig.savefig(folder / f"{name}.png", dpi=100, bbox_inches="tight")
            plt.close(fig)

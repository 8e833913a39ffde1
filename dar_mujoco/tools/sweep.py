"""Monte Carlo sweeps: N perturbed plants, every listed controller on each, as batches in chunks.

`dar sweep [SCENARIO] --vary FIELD=SPEC ... --samples N --controllers dsc,rbfn-dsc --seed S
--out DIR`. Each --vary draws N values of one scenario field (SPEC below); sample i is the base
scenario with those values and its own seed, and every controller runs on the same samples
(paired). Samples are cut into chunks of --chunk; a chunk is one or more batches
(dar_mujoco.loop.batch.simulate_batch) whose rows go to DIR/chunks/ atomically, so a sweep that was
interrupted (Ctrl-C: no row of the chunk it stopped is written) continues where it stopped
when run again with the same --out, and ends with the table an uninterrupted run gives. The
samples' values are drawn up front as arrays; each sample's Scenario is built when its chunk
runs (Samples). The engine `local` runs chunks here; `ray` makes them Ray
tasks (retried on failure) on a cluster, with the same table.

SPEC: the sampling language of dar_mujoco.loop.sampling (uniform, normal, loguniform, grid,
choice). Varying robot.* changes the plant alone, as --set does; vary nominal.* for the
controllers' belief.
A draw that makes an invalid scenario (a negative mass, say) is a row with status "invalid".
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import shutil
import socket
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DarError
from ..files import WRITE_ERRNOS, atomic, cannot_write, long_name, temporary_folder, write_text
from ..loop.sampling import Sample, Samples, Spec, draw_samples
from ..loop.scenario import Scenario, to_toml

LOCK_FILE = ".dar-sweep.lock"  # in a sweep folder: held (flock) by the sweep running into it
# Seconds --engine ray waits to reach a cluster's --address before giving up (--connect-timeout).
CONNECT_TIMEOUT_S = 30.0
# The Ray Client's port, for an --address ray://HOST without one (Ray's default).
RAY_CLIENT_PORT = 10001
# The metrics of a row, with per-joint lists spread into one column per joint.
# Windows and units: dar_mujoco.loop.metrics (e_max, e_rms after 0.5 s; *_carry, the grasp's keys
# over the carry; grasp_margin_min over the whole grasp).
ROW_METRICS = (
    "status", "reason", "e_max", "e_rms", "e_max_carry", "e_rms_carry", "payload_path_error_max",
    "payload_path_error_rms", "grasp_hold_fraction", "squeeze_min", "squeeze_max", "friction_margin_min",
    "grasp_margin_min", "mu_required_max", "first_slip_time", "grasp_violation_max", "torque_peak",
    "torque_rms", "chattering_index", "simulated_time_s",
)  # fmt: skip
# The contact grasp's, in its rows only (a weld sweep's table is unchanged).
CONTACT_METRICS = ("payload_dropped", "drop_time", "payload_drop_max", "slip_max")
# The summary's metrics, carry first (their labels: metrics.LABELS).
SUMMARY_METRICS = (
    "e_max_carry", "e_rms_carry", "grasp_hold_fraction", "friction_margin_min", "e_max",
    "payload_path_error_max", "torque_peak",
)  # fmt: skip


class SweepError(DarError):
    """A sweep that cannot be set up: a bad --vary, an output that belongs to another sweep."""


def batch_controller_problem(name: str, option: str) -> str | None:
    """Why a sweep (or dar tune) cannot run controller `name` (None when it can): the batch
    engine runs compiled laws (dar_mujoco.law: the built-ins, and plugins by name or
    MODULE:CLASS written on it), not a Python controller, which runs with dar run or dar compare."""
    from ..controllers import create
    from ..controllers.law import Law
    from ..controllers.registry import ControllerError
    from ..loop.batch import NOT_COMPILED

    if not name:
        return f"{option}: none given"
    try:
        controller = create(name)
    except ControllerError as exc:
        return f"{option}: {exc}"
    if isinstance(controller, Law):
        return None
    return f"{option}: {name}: sweeps and dar tune run compiled laws only: {NOT_COMPILED}"


def run_chunk(samples: Sequence[Sample], controller: str, threads: int) -> list[dict[str, Any]]:
    """The rows of one controller on some samples: batches of samples that can share one."""
    return [
        _row(s, controller, m)
        for s, m in zip(samples, run_metrics(samples, controller, threads), strict=True)
    ]


def run_metrics(samples: Sequence[Sample], controller: str, threads: int) -> list[dict[str, Any]]:
    """The metrics of one controller on each sample (an invalid one's: its status and reason),
    as batches of the samples that can share one."""
    from ..loop.batch import shared_key, simulate_batch

    samples = list(samples)  # a Samples view builds each sample when asked: build each once
    out: dict[int, dict[str, Any]] = {}
    groups: dict[tuple, list[Sample]] = {}
    for s in samples:
        if s.scenario is None:
            out[s.index] = {"status": "invalid", "reason": s.error}
        else:
            groups.setdefault(shared_key(s.scenario), []).append(s)
    for group in groups.values():
        results = simulate_batch([s.scenario for s in group], controller, threads=threads, keep_logs=False)
        if any(r.status == "interrupted" for r in results):  # Ctrl-C: the chunk is not done
            raise KeyboardInterrupt
        for s, r in zip(group, results, strict=True):
            out[s.index] = r.metrics
    return [out[s.index] for s in samples]


def _row(sample: Sample, controller: str, metrics: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "sample": sample.index,
        **sample.values,
        "controller": controller,
        "seed": sample.seed,
    }
    for key in ROW_METRICS + tuple(k for k in CONTACT_METRICS if k in metrics):
        value = metrics.get(key, "")
        if isinstance(value, list):
            row.update({f"{key}_{j + 1}": v for j, v in enumerate(value)})
        else:
            row[key] = "" if value is None else value
    return row


# -- on disk -------------------------------------------------------------------------------


def csv_text(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as CSV text: the columns in the order they first appear, a line per row."""
    buffer = io.StringIO()
    columns = list(dict.fromkeys(k for row in rows for k in row))
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@dataclasses.dataclass
class SweepPlan:
    """What a sweep is: enough to recognise its output directory when it is run again."""

    base: Scenario
    specs: list[Spec]
    samples: int
    controllers: list[str]
    seed: int
    chunk: int

    def identity(self) -> str:
        text = json.dumps(
            {
                "base": to_toml(self.base),
                "vary": [s.describe() for s in self.specs],
                "samples": self.samples,
                "controllers": self.controllers,
                "seed": self.seed,
                "chunk": self.chunk,
            },
            sort_keys=True,
        )
        return hashlib.sha256(text.encode()).hexdigest()


def sweep(
    plan: SweepPlan,
    out: Path,
    *,
    engine: str = "local",
    address: str | None = None,
    threads: int = 1,
    force: bool = False,
    progress: bool = False,
    keep: str | None = None,
    connect_timeout: float = CONNECT_TIMEOUT_S,
    on_start: Callable[[int, int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run (or continue) a sweep into out; returns the rows of results.csv. keep: --keep-logs.

    Bad input is refused (SweepError) before any work, a Ray cluster is connected to (within
    connect_timeout seconds) before anything is written, and on_start(runs, done, chunks) is
    called once the work is known. A KeyboardInterrupt (Ctrl-C; SIGTERM in the CLI) ends the
    sweep with the chunks finished so far on disk and none of the chunk it stopped."""
    out = Path(out)
    problem = long_name(out)
    if problem:
        raise SweepError(f"--out {out}: cannot write here ({problem})")
    check_keep(keep, plan.samples)  # bad input before any work
    if plan.chunk < 1:
        raise SweepError(f"--chunk: must be >= 1, got {plan.chunk}")
    if engine not in ("local", "ray"):
        raise SweepError(f"--engine: expected local or ray, got {engine!r}")
    if not (connect_timeout > 0 and math.isfinite(connect_timeout)):
        raise SweepError(f"--connect-timeout: must be a finite number of seconds > 0, got {connect_timeout}")
    samples = draw_samples(plan.base, plan.specs, plan.samples, plan.seed)
    with contextlib.ExitStack() as held:  # the lock on out, released as the sweep ends
        _check_out(out, plan, force)
        locked = out.is_dir()  # a folder new to this sweep is locked once made
        if locked:
            held.enter_context(_locked(out))
            _check_out(out, plan, force)  # again, now that no other sweep can change it
        ray = _connect_ray(address, connect_timeout, plan.controllers) if engine == "ray" else None
        try:
            out.mkdir(parents=True, exist_ok=True)
            if not locked:
                held.enter_context(_locked(out))
            chunks_dir = _prepare(out, plan, force)
            starts = range(0, plan.samples, plan.chunk)
            finished = set(os.listdir(chunks_dir))  # one listing: a million-sample sweep has 10^5 chunks
            jobs = [
                (name, start, min(start + plan.chunk, plan.samples), controller)
                for controller in plan.controllers
                for start in starts
                if (name := _chunk_name(controller, start)) not in finished
            ]
            total = len(plan.controllers) * plan.samples
            done = total - sum(stop - start for _, start, stop, _ in jobs)
            if on_start is not None:
                on_start(total, done, len(jobs))
            bar = _bar(total, done, progress)
            try:
                if engine == "ray":
                    _run_ray(ray, samples, chunks_dir, jobs, threads, bar)
                else:
                    for name, start, stop, controller in jobs:
                        write_text(
                            chunks_dir / name, csv_text(run_chunk(samples[start:stop], controller, threads))
                        )
                        if bar is not None:
                            bar.update(stop - start)
            finally:
                if bar is not None:
                    bar.close()
            rows = []
            for controller in plan.controllers:
                for start in starts:
                    rows += _read_csv(chunks_dir / _chunk_name(controller, start))
            write_text(out / "results.csv", csv_text(rows))
            _write_parquet(out, rows)
            write_text(out / "summary.md", summary_markdown(rows, plan))
            _figures(out, rows, plan)
            keep_logs(plan, rows, out, keep)
        except OSError as exc:  # a disk full: one line, and every file complete or absent (atomic)
            if exc.errno not in WRITE_ERRNOS:
                raise
            raise SweepError(cannot_write(out, exc)) from None
    return rows


@contextlib.contextmanager
def _locked(out: Path):
    """An exclusive lock on the sweep folder out for this sweep: fcntl.flock on out/LOCK_FILE,
    which says who holds it, removed as the sweep ends (and the lock released by the system
    when its process ends however it ends). SweepError when another sweep holds it: a second
    sweep into a running one's folder, with --force or not, would mix its draws into the
    other's table. A lock taken on a file another sweep removed meanwhile is taken again."""
    try:
        import fcntl
    except ImportError:  # no flock (not a POSIX system): unlocked, as before
        yield
        return
    path = out / LOCK_FILE
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise SweepError(f"--out {out}: cannot write here ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise SweepError(
                f"--out {out}: another dar sweep is running into it ({holder}); wait for it to end or "
                "use another --out (--force does not stop a running sweep)"
            ) from None
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)  # the file was removed by the sweep that held it: lock the new one
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)  # still held: no other sweep has it
        os.close(fd)


def _chunk_name(controller: str, start: int) -> str:
    """The file in chunks/ of one controller's chunk that starts at sample `start`."""
    return f"{controller}.{start:07d}.csv"


def load_sweep(folder: Path | str):
    """A finished sweep's results.csv as a pandas DataFrame (one row per sample and controller:
    the drawn fields, controller, seed, every metric, per-joint ones as KEY_1 .. KEY_<joints>, and the
    status), what was swept (sweep.json: samples, controllers, seed, vary) in df.attrs["sweep"].
    SweepError when `folder` holds no finished sweep. Needs pandas (the `analysis` extra)."""
    from ..loop.results import _pandas

    pd = _pandas()
    folder = Path(folder)
    table, marker = folder / "results.csv", folder / "sweep.json"
    if not table.is_file() or not marker.is_file():
        missing = ", ".join(p.name for p in (marker, table) if not p.is_file())
        raise SweepError(f"{folder}: not a finished sweep directory (no {missing})")
    try:
        df = pd.read_csv(table)
        plan = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise SweepError(f"{folder}: corrupt sweep directory ({type(exc).__name__}: {exc})") from None
    df.attrs["sweep"] = {k: v for k, v in plan.items() if k != "identity"}
    return df


def parse_keep(text: str | None) -> tuple[int, int, list[int]]:
    """--keep-logs worst:K,best:K,ids:I,J,...: (worst K, best K, sample ids) per controller."""
    worst, best, ids, in_ids = 0, 0, [], False
    for token in [t.strip() for t in (text or "").split(",") if t.strip()]:
        kind, sep, value = token.partition(":")
        try:
            if sep and kind in ("worst", "best"):
                number, in_ids = int(value), False
                if number < 0:
                    raise ValueError
                worst, best = (number, best) if kind == "worst" else (worst, number)
            elif sep and kind == "ids":
                ids.append(int(value))
                in_ids = True
            elif not sep and in_ids:
                ids.append(int(kind))
            else:
                raise ValueError
        except ValueError:
            raise SweepError(
                f"--keep-logs: cannot read {token!r}; expected worst:K, best:K or ids:I,J,... "
                "(e.g. worst:5,best:1,ids:3,7)"
            ) from None
    return worst, best, ids


def check_keep(text: str | None, samples: int) -> tuple[int, int, list[int]]:
    """parse_keep, and the sample ids in 0..samples - 1 (SweepError otherwise)."""
    worst, best, ids = parse_keep(text)
    bad = [i for i in ids if not 0 <= i < samples]
    if bad:
        raise SweepError(f"--keep-logs: sample ids {bad} are not in 0..{samples - 1}")
    return worst, best, ids


def keep_logs(plan: SweepPlan, rows: list[dict[str, str]], out: Path, keep: str | None) -> list[Path]:
    """Full run directories (out/logs/CONTROLLER/sample-I) of the runs asked for: the worst and
    best by the worst joint's e_max, and given sample ids. Each is the sample run alone, which
    gives bit for bit the batch's run (dar_mujoco.loop.batch), so only these pay for a whole log."""
    from ..loop.runner import simulate
    from .experiments import write_run

    worst, best, ids = check_keep(keep, plan.samples)
    if not (worst or best or ids):
        return []
    samples = draw_samples(plan.base, plan.specs, plan.samples, plan.seed)
    written = []
    for controller in plan.controllers:
        ranked = sorted(
            (r for r in rows if r["controller"] == controller and r["status"] == "ok"),
            key=lambda r: -_metric(r, "e_max"),
        )
        chosen = [int(r["sample"]) for r in ranked[:worst]] + [int(r["sample"]) for r in ranked[::-1][:best]]
        for index in dict.fromkeys(chosen + ids):
            sample = samples[index]
            folder = out / "logs" / controller / f"sample-{index}"
            if folder.exists() or sample.scenario is None:
                continue
            folder.parent.mkdir(parents=True, exist_ok=True)  # atomic's temporary goes beside it
            with atomic(folder) as tmp:
                write_run(simulate(sample.scenario, controller, "mujoco"), tmp)
            written.append(folder)
    return written


def marks(marker: Path, identity: str) -> bool:
    """Whether the marker file (a sweep's sweep.json, a study's tune.json) records this identity;
    False for an unreadable or malformed one."""
    try:
        return json.loads(marker.read_text()).get("identity") == identity
    except (OSError, ValueError, AttributeError):
        return False


def _check_out(out: Path, plan: SweepPlan, force: bool) -> bool:
    """Whether out holds this sweep already (to be continued); SweepError when it cannot be this
    sweep's: a file, another sweep's or another folder (unless force). Writes nothing."""
    marker = out / "sweep.json"
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: exists and is not a directory")
    if marker.exists():
        same = marks(marker, plan.identity())
        if not same and not force:
            raise SweepError(
                f"--out {out}: holds another sweep (other arguments); use --force to start afresh"
            )
        return same
    if out.exists() and any(p.name != LOCK_FILE for p in out.iterdir()) and not force:
        raise SweepError(f"--out {out}: exists and is not a sweep directory; use --force or another --out")
    return False


def _prepare(out: Path, plan: SweepPlan, force: bool) -> Path:
    """out/ and out/chunks/ for this sweep: a new directory, this sweep's own (continued), or
    another sweep's (refused unless force, which starts it afresh)."""
    marker = out / "sweep.json"
    identity = plan.identity()
    if marker.exists() and not _check_out(out, plan, force):
        for old in (out / "chunks").glob("*.csv"):
            old.unlink()
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    from .. import __version__

    write_text(
        marker,
        json.dumps(
            {
                "identity": identity,
                "dar_mujoco": __version__,
                "samples": plan.samples,
                "controllers": plan.controllers,
                "seed": plan.seed,
                "chunk": plan.chunk,
                "vary": [s.describe() for s in plan.specs],
            },
            indent=2,
        )
        + "\n",
    )
    write_text(out / "base_scenario.toml", to_toml(plan.base))
    return out / "chunks"


def _bar(total: int, done: int, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc="sweep", unit="run", disable=None, leave=False)


def _ray():
    try:
        import ray
    except ImportError:
        raise SweepError(
            "--engine ray: Ray is not installed; pip install 'dar-mujoco[ray]' (or pip install ray)"
        ) from None
    return ray


def _address_endpoint(address: str) -> tuple[str, int] | None:
    """(host, port) that --address names (ray://HOST[:PORT], HOST:PORT), None for auto/local."""
    text = address.removeprefix("ray://")
    if text in ("auto", "local") or not text:
        return None
    host, sep, port = text.rpartition(":")
    if not sep:  # ray://HOST: the Ray Client's port
        return text, RAY_CLIENT_PORT
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        raise SweepError(f"--address {address}: expected ray://HOST:PORT, HOST:PORT or auto") from None


def plugin_modules(controllers) -> list:
    """The modules of the MODULE:CLASS controllers that are not installed packages (a file or a
    folder beside the user): what Ray's workers need shipped (runtime_env py_modules) to import
    them, on any node."""
    import importlib
    import sysconfig

    installed = {Path(sysconfig.get_paths()[key]).resolve() for key in ("purelib", "platlib")}
    out = []
    for spec in controllers:
        if ":" not in spec:
            continue
        top = importlib.import_module(spec.partition(":")[0].split(".")[0])
        where = getattr(top, "__file__", None) or next(iter(getattr(top, "__path__", [])), None)
        if where is None or any(p in Path(where).resolve().parents for p in installed):
            continue
        if top not in out:
            out.append(top)
    return out


def _connect_ray(address: str | None, timeout: float, controllers=()):
    """Ray, initialised here (a local instance when address is None) or connected to address
    within timeout seconds, with the plugins' modules shipped to its workers (plugin_modules);
    SweepError in one line when it cannot be. SIGTERM keeps the handler it had (ray.init
    installs its own, which exits without saying "interrupted")."""
    import signal
    import socket
    import threading

    ray = _ray()
    if ray.is_initialized():
        return ray
    where = f"--address {address}" if address else "--engine ray"
    endpoint = _address_endpoint(address) if address else None
    if address == "auto":  # the cluster `ray start` recorded here, if any: checked as the others
        try:
            from ray._private.services import canonicalize_bootstrap_address_or_die as find
        except ImportError:  # another Ray: ray.init finds it (within the timeout all the same)
            find = None
        if find is not None:
            try:
                endpoint = _address_endpoint(find("auto"))
            except (ConnectionError, ValueError) as exc:
                raise SweepError(f"{where}: cannot connect to Ray ({type(exc).__name__}: {exc})") from None
    if endpoint is not None:  # nothing listening: say so now (Ray itself retries for minutes)
        try:
            socket.create_connection(endpoint, timeout=timeout).close()
        except OSError as exc:
            why = f"no answer in {timeout:g} s" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
            raise SweepError(
                f"{where}: cannot reach a Ray cluster at {endpoint[0]}:{endpoint[1]} ({why}); "
                "is it started (ray start --head)?"
            ) from None
    main = threading.current_thread() is threading.main_thread()
    sigterm = signal.getsignal(signal.SIGTERM) if main else None
    wait = os.environ.get("RAY_gcs_server_port_wait_time_s")
    if address is not None:  # Ray's own tries to reach the GCS end about when the wait does
        os.environ["RAY_gcs_server_port_wait_time_s"] = wait or str(max(1, math.ceil(timeout)))
    try:
        modules = plugin_modules(controllers)
        env = {"runtime_env": {"py_modules": modules}} if modules else {}
        if address is None:  # a local instance: started here, however long that takes
            ray.init(address=None, include_dashboard=False, log_to_driver=False, **env)
        else:
            _init_within(ray, address, timeout, where, env)
    except KeyboardInterrupt:
        raise
    except SweepError:
        raise
    except Exception as exc:
        text = " ".join(str(exc).split())
        short = text if len(text) <= 200 else text[:200] + "..."
        raise SweepError(f"{where}: cannot connect to Ray ({type(exc).__name__}: {short})") from None
    finally:
        if wait is None:
            os.environ.pop("RAY_gcs_server_port_wait_time_s", None)
        if main and sigterm is not None:
            signal.signal(signal.SIGTERM, sigterm)
    return ray


def _init_within(ray, address: str, timeout: float, where: str, env: dict) -> None:
    """ray.init(address) on a thread of its own, waited for timeout seconds: a port that answers
    but is no Ray cluster's keeps Ray retrying for minutes. Ray's warnings while it tries are
    kept back (the error says what failed)."""
    import logging
    import threading
    import warnings

    failure: list[BaseException] = []
    client = address.startswith("ray://")

    def connect() -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:  # Ray Client passes keyword arguments on to the server, saying so in a log line
                options = {} if client else {"include_dashboard": False, "log_to_driver": False}
                ray.init(address=address, **options, **env)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                failure.append(exc)

    quiet = logging.getLogger("ray._private.worker")  # "SIGTERM handler is not set ...": as wanted
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    thread = threading.Thread(target=connect, name="dar-ray-connect", daemon=True)
    try:
        thread.start()
        thread.join(timeout)
    finally:
        quiet.setLevel(level)
    if thread.is_alive():
        raise SweepError(
            f"{where}: Ray did not connect within {timeout:g} s; is it a Ray head's address "
            "(ray://HEAD:10001 for Ray Client, HEAD:6379 on a node)? A slow cluster may need a "
            "longer --connect-timeout"
        )
    if failure:
        raise failure[0]


def _ray_chunk(samples: Samples, start: int, stop: int, controller: str, threads: int):
    """A Ray task: run_chunk on samples[start:stop], built on the worker."""
    return run_chunk(samples[start:stop], controller, threads)


def _run_ray(ray, samples: Samples, chunks_dir: Path, jobs, threads: int, bar) -> None:
    task = ray.remote(max_retries=3, retry_exceptions=False)(_ray_chunk)
    shared = ray.put(samples)  # the draws once in the object store, not once a task
    pending = {
        task.remote(shared, start, stop, controller, threads): (chunks_dir / name, stop - start)
        for name, start, stop, controller in jobs
    }
    # On Ctrl-C the tasks left are not cancelled here (ray.cancel racing a task that just ended
    # aborts Ray 2.61's core worker at exit): they end with this driver, as a Ray job's do.
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        path, count = pending.pop(done[0])
        try:
            rows = ray.get(done[0])
        except (ray.exceptions.TaskCancelledError, ray.exceptions.RayTaskError) as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(exc, ray.exceptions.TaskCancelledError) or isinstance(cause, KeyboardInterrupt):
                raise KeyboardInterrupt from None  # interrupted on its worker: not done
            raise
        write_text(path, csv_text(rows))
        if bar is not None:
            bar.update(count)


def _write_parquet(out: Path, rows: list[dict[str, Any]]) -> None:
    try:
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
    except ImportError:
        return
    table = pacsv.read_csv(str(out / "results.csv"))
    with atomic(out / "results.parquet") as tmp:
        pq.write_table(pa.table(table), str(tmp))


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return float("nan")


def _is_joint_column(column: str, key: str) -> bool:
    """Whether column is per-joint metric key's KEY_J (J from 1)."""
    base, _, joint = column.rpartition("_")
    return base == key and joint.isdigit()


def _metric(row: dict[str, str], key: str) -> float:
    """One number per row: per-joint metrics by their worst joint."""
    if key in row:
        return _number(row[key])
    joints = [_number(value) for column, value in row.items() if _is_joint_column(column, key)]
    return max(joints) if joints and all(math.isfinite(v) for v in joints) else float("nan")


def _dropped(row: dict[str, str]) -> bool:
    """Whether a row's run dropped its payload (the contact grasp; its CSV text "True")."""
    return str(row.get("payload_dropped", "")) == "True"


def _legend(ax) -> None:
    """A legend of the labelled curves, where there are any (none: no legend, rather than
    matplotlib's warning), at a fixed place: finding the "best" one is slow with many points."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right")


def _drop_figures(folder: Path, rows: list[dict[str, str]], plan: SweepPlan, plt) -> None:
    """figures/drop_probability_vs_FIELD.png: per controller, the share of runs (status ok,
    dropped or diverged) that dropped the payload, in bins of each varied field (its values for
    choice)."""
    from ..loop.scenario import field_label

    for spec in plan.specs:
        fig, ax = plt.subplots(figsize=(6, 4))
        for controller in plan.controllers:
            ran = ("ok", "dropped", "diverged")
            mine = [r for r in rows if r["controller"] == controller and r["status"] in ran]
            if not mine:
                continue
            x = np.array([_number(r[spec.field]) for r in mine])
            dropped = np.array([_dropped(r) for r in mine], dtype=float)
            if spec.kind == "choice" or np.unique(x).size <= 10:
                centres = np.unique(x)
                share = np.array([dropped[x == c].mean() for c in centres])
            else:
                edges = np.linspace(x.min(), x.max(), 9)
                which = np.clip(np.digitize(x, edges) - 1, 0, len(edges) - 2)
                centres = (edges[:-1] + edges[1:]) / 2
                share = np.array(
                    [dropped[which == b].mean() if np.any(which == b) else np.nan for b in range(8)]
                )
            ax.plot(centres, share, "o-", label=controller)
        ax.set_xlabel(field_label(spec.field))
        ax.set_ylabel("share of runs that dropped the payload")
        ax.set_title(f"Payload dropped against {spec.field} ({plan.samples} samples)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        _legend(ax)
        fig.tight_layout()
        _save(fig, folder / f"drop_probability_vs_{spec.field.replace('.', '_')}.png", plt)


def summary_markdown(rows: list[dict[str, str]], plan: SweepPlan) -> str:
    """Per-controller quantiles (median, 90th, 99th, worst) and failure / slip counts."""
    from ..loop.metrics import LABELS, LOW_IS_BAD

    lines = [
        f"# Sweep: {plan.samples} samples x {len(plan.controllers)} controllers, seed {plan.seed}",
        "",
        "Varied: " + ", ".join(f"`{s.field}` {s.kind}{list(s.args)}" for s in plan.specs),
        "",
        "| controller | metric | median | 90th | 99th | worst |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for controller in plan.controllers:
        mine = [r for r in rows if r["controller"] == controller and r["status"] == "ok"]
        for key in SUMMARY_METRICS:
            values = np.array([_metric(r, key) for r in mine])
            values = values[np.isfinite(values)]
            if not values.size:
                continue
            low = key in LOW_IS_BAD
            worst = values.min() if low else values.max()
            q = (10, 1) if low else (90, 99)
            label = f"{key}: {LABELS[key]}" + (", worst joint" if key.startswith("e_") else "")
            lines.append(
                f"| {controller} | {label} | {np.median(values):.4g} | {np.percentile(values, q[0]):.4g} | "
                f"{np.percentile(values, q[1]):.4g} | {worst:.4g} |"
            )
    contact = any("payload_dropped" in r for r in rows)
    # a plugin law's own failures: counted where there are any (the built-ins' runs have none)
    faulty = any(r["status"] == "controller_error" for r in rows)
    lines += [
        "",
        "| controller | ok |"
        + (" dropped |" if contact else "")
        + " diverged |"
        + (" controller error |" if faulty else "")
        + " interrupted | invalid | grasp slipped |",
        "|---|---:|"
        + ("---:|" if contact else "")
        + "---:|"
        + ("---:|" if faulty else "")
        + "---:|---:|---:|",
    ]
    for controller in plan.controllers:
        mine = [r for r in rows if r["controller"] == controller]
        statuses = [r["status"] for r in mine]
        count = statuses.count
        slipped = sum(r["status"] == "ok" and r.get("first_slip_time", "") not in ("", None) for r in mine)
        dropped = f" {count('dropped')} |" if contact else ""
        fault = f" {count('controller_error')} |" if faulty else ""
        ran = f"| {controller} | {count('ok')} |{dropped} {count('diverged')} |{fault}"
        lines.append(f"{ran} {count('interrupted')} | {count('invalid')} | {slipped} |")
    lines += [
        "",
        "For grasp_hold_fraction and friction_margin_min the 90th and 99th columns are the 10th and 1st "
        "percentiles (low is bad).",
    ]
    return "\n".join(lines) + "\n"


FIGURE_DPI = 100  # the sweep's PNG figures


def _save(fig, path: Path, plt) -> None:
    """fig as the PNG `path` (in _figures' temporary folder); the figure is closed."""
    try:
        fig.savefig(path, dpi=FIGURE_DPI, format="png")
    finally:
        plt.close(fig)


def _figures(out: Path, rows: list[dict[str, str]], plan: SweepPlan) -> None:
    """figures/: each metric's distribution per controller, and each metric against each field;
    drawn into a temporary folder beside it, then each renamed in, so each is whole or absent."""
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    tmp = temporary_folder(folder)
    from .figures import any_text

    try:
        with any_text():
            _draw(tmp, rows, plan)
        for path in sorted(tmp.glob("*.png")):
            os.replace(path, folder / path.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _draw(folder: Path, rows: list[dict[str, str]], plan: SweepPlan) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..loop.metrics import LABELS
    from ..loop.scenario import field_label

    for key in SUMMARY_METRICS:
        fig, ax = plt.subplots(figsize=(6, 4))
        for controller in plan.controllers:
            values = np.array(
                [_metric(r, key) for r in rows if r["controller"] == controller and r["status"] == "ok"]
            )
            values = values[np.isfinite(values)]
            if values.size:
                ax.hist(values, bins=min(40, max(5, values.size // 4)), alpha=0.5, label=controller)
        if not ax.has_data():  # e.g. a carry metric of runs that end before the grasp
            ax.text(0.5, 0.5, "no run has a value", ha="center", va="center", transform=ax.transAxes)
        label = LABELS[key] + (", worst joint" if key.startswith("e_") else "")
        ax.set_xlabel(label)
        ax.set_ylabel("runs (status ok)")
        ax.set_title(f"Distribution of {key} ({plan.samples} samples)")
        _legend(ax)
        fig.tight_layout()
        _save(fig, folder / f"distribution_{key}.png", plt)
        for spec in plan.specs:
            fig, ax = plt.subplots(figsize=(6, 4))
            for controller in plan.controllers:
                mine = [r for r in rows if r["controller"] == controller and r["status"] == "ok"]
                x = [_number(r[spec.field]) for r in mine]
                ax.plot(x, [_metric(r, key) for r in mine], ".", alpha=0.6, label=controller)
            ax.set_xlabel(field_label(spec.field))
            ax.set_ylabel(label)
            ax.set_title(f"{key} against {spec.field}")
            _legend(ax)
            fig.tight_layout()
            _save(fig, folder / f"{key}_vs_{spec.field.replace('.', '_')}.png", plt)
    if any("payload_dropped" in r for r in rows):
        _drop_figures(folder, rows, plan, plt)

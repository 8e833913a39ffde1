"""Monte Carlo sweeps: N perturbed plants, every listed controller on each, as batches in chunks.

`dar sweep [SCENARIO] --vary FIELD=SPEC ... --samples N --controllers dsc,rbfn-dsc --seed S
--out DIR`. Each --vary draws N values of one scenario field (SPEC below); sample i is the base
scenario with those values and its own seed, and every controller runs on the same samples
(paired). Samples are cut into chunks of --chunk; a chunk is one or more batches
(dar_mujoco.loop.batch.simulate_batch) whose rows go to DIR/chunks/ atomically, so a sweep that was
interrupted continues where it stopped when run again with the same --out, and ends with the
table an uninterrupted run gives. The engine `local` runs chunks here; `ray` makes them Ray
tasks (retried on failure) on a cluster, with the same table.

SPEC: uniform:a:b, normal:mu:sigma, loguniform:a:b (a, b > 0), grid:a:b:n (n values from a to
b, given to the samples in turn), choice:x,y,z (TOML values). Varying robot.* changes the
plant alone, as --set does (dar_mujoco.loop.scenario.with_overrides); vary nominal.* for the
controllers' belief.
A draw that makes an invalid scenario (a negative mass, say) is a row with status "invalid".
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DarError
from ..files import atomic, write_text
from ..loop.scenario import Scenario, ScenarioError, to_toml, with_overrides

SPEC_KINDS = ("uniform", "normal", "loguniform", "grid", "choice")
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


@dataclasses.dataclass(frozen=True)
class Spec:
    """How one field is drawn."""

    field: str
    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator, n: int) -> list[Any]:
        """n values (floats, or the choice's values)."""
        a = self.args
        if self.kind == "uniform":
            return rng.uniform(a[0], a[1], n).tolist()
        if self.kind == "normal":
            return rng.normal(a[0], a[1], n).tolist()
        if self.kind == "loguniform":
            return np.exp(rng.uniform(math.log(a[0]), math.log(a[1]), n)).tolist()
        if self.kind == "grid":
            values = np.linspace(a[0], a[1], int(a[2]))
            return [float(values[i % values.size]) for i in range(n)]
        if self.kind == "int":
            return rng.integers(a[0], a[1] + 1, n).tolist()
        picks = rng.integers(0, len(a), n)
        return [a[int(i)] for i in picks]


def parse_vary(text: str) -> Spec:
    """FIELD=SPEC, e.g. robot.payload_mass=uniform:1:3; SweepError naming what is wrong."""
    return parse_spec(text)


def parse_spec(
    text: str,
    option: str = "--vary",
    kinds: Sequence[str] = SPEC_KINDS,
    refused: dict[str, str] | None = None,
) -> Spec:
    """FIELD=SPEC of one of `kinds` (`int:a:b` among them: whole a <= b), the errors naming
    `option`; a kind in `refused` gets its line (why it is not accepted here)."""
    field, sep, spec = text.partition("=")
    field, spec = field.strip(), spec.strip()
    if not sep or not field or not spec:
        raise SweepError(f"{option} {text!r}: expected FIELD=SPEC, e.g. robot.payload_mass=uniform:1.5:3")
    kind, _, rest = spec.partition(":")
    if refused and kind in refused:
        raise SweepError(f"{option} {field}: {refused[kind]}; use one of {', '.join(kinds)}")
    if kind not in kinds:
        raise SweepError(f"{option} {field}: unknown distribution {kind!r}; use one of {', '.join(kinds)}")
    if kind == "choice":
        try:
            values = tomllib.loads(f"v = [{rest}]")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise SweepError(f"{option} {field}: cannot read choice:{rest} ({exc})") from None
        if not values:
            raise SweepError(f"{option} {field}: choice needs at least one value")
        return Spec(field, kind, tuple(values))
    parts = rest.split(":")
    want = 3 if kind == "grid" else 2
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) != want or not all(math.isfinite(x) for x in numbers):
        shape = {"grid": "grid:a:b:n", "normal": "normal:mu:sigma"}.get(kind, f"{kind}:a:b")
        raise SweepError(f"{option} {field}: expected {shape} with finite numbers, got {spec!r}")
    if kind in ("uniform", "loguniform") and not numbers[0] < numbers[1]:
        raise SweepError(f"{option} {field}: {kind} needs a < b, got {spec!r}")
    if kind == "loguniform" and numbers[0] <= 0:
        raise SweepError(f"{option} {field}: loguniform needs a > 0, got {spec!r}")
    if kind == "normal" and numbers[1] < 0:
        raise SweepError(f"{option} {field}: normal needs sigma >= 0, got {spec!r}")
    if kind == "grid" and (numbers[2] < 1 or numbers[2] != int(numbers[2])):
        raise SweepError(f"{option} {field}: grid needs a whole n >= 1, got {spec!r}")
    if kind == "int":
        if not all(x == int(x) for x in numbers) or not numbers[0] <= numbers[1]:
            raise SweepError(f"{option} {field}: int needs whole numbers a <= b, got {spec!r}")
        return Spec(field, kind, tuple(int(x) for x in numbers))
    return Spec(field, kind, tuple(numbers))


@dataclasses.dataclass(frozen=True)
class Sample:
    """One perturbed plant: its index, drawn values and seed; scenario None when invalid."""

    index: int
    values: dict[str, Any]
    seed: int
    scenario: Scenario | None
    error: str = ""


def draw_samples(base: Scenario, specs: Sequence[Spec], samples: int, seed: int) -> list[Sample]:
    """The sweep's samples: each field drawn in turn from one generator seeded by `seed`, and a
    seed per sample spawned from it. The same arguments give the same samples."""
    if samples < 1:
        raise SweepError(f"--samples: must be >= 1, got {samples}")
    fields = [s.field for s in specs]
    if len(set(fields)) != len(fields):
        raise SweepError(f"--vary: a field is given twice ({', '.join(fields)})")
    if "seed" in fields:  # each sample's seed is spawned from --seed: a drawn one would be lost
        raise SweepError(
            "--vary seed: cannot be varied; every sample gets its own seed spawned from --seed "
            "(results.csv's seed column), so give --seed to draw other seeds"
        )
    rng = np.random.default_rng(seed)
    columns = {s.field: s.draw(rng, samples) for s in specs}
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(samples)]
    out = []
    for i in range(samples):
        values = {f: columns[f][i] for f in fields}
        # robot.* perturbs the plant alone (the controllers keep their belief), as --set does
        assignments = [f"{f}={json.dumps(v)}" for f, v in values.items()]
        assignments.append(f"seed={seeds[i]}")
        try:
            scenario = with_overrides(base, assignments)
            out.append(Sample(i, values, seeds[i], scenario))
        except ScenarioError as exc:
            out.append(Sample(i, values, seeds[i], None, str(exc)))
    if all(s.scenario is None for s in out):  # an unknown field, or a distribution with no valid draw
        raise SweepError(f"--vary: every sample is an invalid scenario, e.g. sample 0: {out[0].error}")
    return out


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

    out: dict[int, dict[str, Any]] = {}
    groups: dict[tuple, list[Sample]] = {}
    for s in samples:
        if s.scenario is None:
            out[s.index] = {"status": "invalid", "reason": s.error}
        else:
            groups.setdefault(shared_key(s.scenario), []).append(s)
    for group in groups.values():
        results = simulate_batch([s.scenario for s in group], controller, threads=threads, keep_logs=False)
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


def _csv_text(rows: Sequence[dict[str, Any]]) -> str:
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
                "vary": [[s.field, s.kind, list(s.args)] for s in self.specs],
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
) -> list[dict[str, Any]]:
    """Run (or continue) a sweep into out; returns the rows of results.csv. keep: --keep-logs."""
    out = Path(out)
    parse_keep(keep)  # bad input before any work
    if plan.chunk < 1:
        raise SweepError(f"--chunk: must be >= 1, got {plan.chunk}")
    if engine not in ("local", "ray"):
        raise SweepError(f"--engine: expected local or ray, got {engine!r}")
    ray = _ray() if engine == "ray" else None  # before anything is written
    samples = draw_samples(plan.base, plan.specs, plan.samples, plan.seed)
    chunks_dir = _prepare(out, plan, force)
    jobs = []
    for controller in plan.controllers:
        for start in range(0, plan.samples, plan.chunk):
            path = chunks_dir / f"{controller}.{start:07d}.csv"
            if not path.exists():
                jobs.append((path, samples[start : start + plan.chunk], controller))
    bar = _bar(
        len(plan.controllers) * plan.samples,
        plan.samples * len(plan.controllers) - sum(len(j[1]) for j in jobs),
        progress,
    )
    try:
        if engine == "ray":
            _run_ray(ray, jobs, threads, address, bar)
        else:
            for path, chunk, controller in jobs:
                write_text(path, _csv_text(run_chunk(chunk, controller, threads)))
                if bar is not None:
                    bar.update(len(chunk))
    finally:
        if bar is not None:
            bar.close()
    rows = []
    for controller in plan.controllers:
        for start in range(0, plan.samples, plan.chunk):
            rows += _read_csv(chunks_dir / f"{controller}.{start:07d}.csv")
    write_text(out / "results.csv", _csv_text(rows))
    _write_parquet(out, rows)
    write_text(out / "summary.md", summary_markdown(rows, plan))
    _figures(out, rows, plan)
    keep_logs(plan, rows, out, keep)
    return rows


def load_sweep(folder: Path | str):
    """A finished sweep's results.csv as a pandas DataFrame (one row per sample and controller:
    the drawn fields, controller, seed, every metric, per-joint ones as KEY_1 .. KEY_4, and the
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


def keep_logs(plan: SweepPlan, rows: list[dict[str, str]], out: Path, keep: str | None) -> list[Path]:
    """Full run directories (out/logs/CONTROLLER/sample-I) of the runs asked for: the worst and
    best by the worst joint's e_max, and given sample ids. Each is the sample run alone, which
    gives bit for bit the batch's run (dar_mujoco.loop.batch), so only these pay for a whole log."""
    from ..loop.runner import simulate
    from .experiments import write_run

    worst, best, ids = parse_keep(keep)
    if not (worst or best or ids):
        return []
    bad = [i for i in ids if not 0 <= i < plan.samples]
    if bad:
        raise SweepError(f"--keep-logs: sample ids {bad} are not in 0..{plan.samples - 1}")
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
            with atomic(folder) as tmp:
                write_run(simulate(sample.scenario, controller, "mujoco"), tmp)
            written.append(folder)
    return written


def _prepare(out: Path, plan: SweepPlan, force: bool) -> Path:
    """out/ and out/chunks/ for this sweep: a new directory, this sweep's own (continued), or
    another sweep's (refused unless force, which starts it afresh)."""
    marker = out / "sweep.json"
    identity = plan.identity()
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: exists and is not a directory")
    if marker.exists():
        try:
            same = json.loads(marker.read_text()).get("identity") == identity
        except (OSError, ValueError, AttributeError):
            same = False
        if not same and not force:
            raise SweepError(
                f"--out {out}: holds another sweep (other arguments); use --force to start afresh"
            )
        if not same:
            for old in (out / "chunks").glob("*.csv"):
                old.unlink()
    elif out.exists() and any(out.iterdir()) and not force:
        raise SweepError(f"--out {out}: exists and is not a sweep directory; use --force or another --out")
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
                "vary": [[s.field, s.kind, list(s.args)] for s in plan.specs],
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


def _run_ray(ray, jobs, threads: int, address: str | None, bar) -> None:
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    task = ray.remote(max_retries=3, retry_exceptions=False)(run_chunk)
    pending = {
        task.remote(chunk, controller, threads): (path, len(chunk)) for path, chunk, controller in jobs
    }
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        path, count = pending.pop(done[0])
        write_text(path, _csv_text(ray.get(done[0])))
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


def _metric(row: dict[str, str], key: str) -> float:
    """One number per row: per-joint metrics by their worst joint."""
    if key in row:
        return _number(row[key])
    joints = [_number(row[f"{key}_{j}"]) for j in range(1, 5) if f"{key}_{j}" in row]
    return max(joints) if joints and all(math.isfinite(v) for v in joints) else float("nan")


def _dropped(row: dict[str, str]) -> bool:
    """Whether a row's run dropped its payload (the contact grasp; its CSV text "True")."""
    return str(row.get("payload_dropped", "")) == "True"


def _drop_figures(folder: Path, rows: list[dict[str, str]], plan: SweepPlan, plt) -> None:
    """figures/drop_probability_vs_FIELD.png: per controller, the share of runs (status ok or
    diverged) that dropped the payload, in bins of each varied field (its values for choice)."""
    from ..loop.scenario import field_label

    for spec in plan.specs:
        fig, ax = plt.subplots(figsize=(6, 4))
        for controller in plan.controllers:
            mine = [r for r in rows if r["controller"] == controller and r["status"] in ("ok", "diverged")]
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
        ax.legend()
        fig.tight_layout()
        fig.savefig(folder / f"drop_probability_vs_{spec.field.replace('.', '_')}.png", dpi=100)
        plt.close(fig)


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
    lines += [
        "",
        "| controller | ok | diverged | interrupted | invalid | grasp slipped |"
        + (" payload dropped |" if contact else ""),
        "|---|---:|---:|---:|---:|---:|" + ("---:|" if contact else ""),
    ]
    for controller in plan.controllers:
        mine = [r for r in rows if r["controller"] == controller]
        statuses = [r["status"] for r in mine]
        count = statuses.count
        slipped = sum(r["status"] == "ok" and r.get("first_slip_time", "") not in ("", None) for r in mine)
        dropped = f" {sum(_dropped(r) for r in mine)} |" if contact else ""
        lines.append(
            f"| {controller} | {count('ok')} | {count('diverged')} | {count('interrupted')} | "
            f"{count('invalid')} | {slipped} |{dropped}"
        )
    lines += [
        "",
        "For grasp_hold_fraction and friction_margin_min the 90th and 99th columns are the 10th and 1st "
        "percentiles (low is bad).",
    ]
    return "\n".join(lines) + "\n"


def _figures(out: Path, rows: list[dict[str, str]], plan: SweepPlan) -> None:
    """figures/: each metric's distribution per controller, and each metric against each field."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..loop.metrics import LABELS
    from ..loop.scenario import field_label

    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    for key in SUMMARY_METRICS:
        fig, ax = plt.subplots(figsize=(6, 4))
        for controller in plan.controllers:
            values = np.array(
                [_metric(r, key) for r in rows if r["controller"] == controller and r["status"] == "ok"]
            )
            values = values[np.isfinite(values)]
            if values.size:
                ax.hist(values, bins=min(40, max(5, values.size // 4)), alpha=0.5, label=controller)
        label = LABELS[key] + (", worst joint" if key.startswith("e_") else "")
        ax.set_xlabel(label)
        ax.set_ylabel("runs (status ok)")
        ax.set_title(f"Distribution of {key} ({plan.samples} samples)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(folder / f"distribution_{key}.png", dpi=100)
        plt.close(fig)
        for spec in plan.specs:
            fig, ax = plt.subplots(figsize=(6, 4))
            for controller in plan.controllers:
                mine = [r for r in rows if r["controller"] == controller and r["status"] == "ok"]
                x = [_number(r[spec.field]) for r in mine]
                ax.plot(x, [_metric(r, key) for r in mine], ".", alpha=0.6, label=controller)
            ax.set_xlabel(field_label(spec.field))
            ax.set_ylabel(label)
            ax.set_title(f"{key} against {spec.field}")
            ax.legend()
            fig.tight_layout()
            fig.savefig(folder / f"{key}_vs_{spec.field.replace('.', '_')}.png", dpi=100)
            plt.close(fig)
    if any("payload_dropped" in r for r in rows):
        _drop_figures(folder, rows, plan, plt)

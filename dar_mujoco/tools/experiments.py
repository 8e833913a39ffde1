"""Runs on disk: `run` (one controller) and `compare` (several, same scenario and plant).

A run directory holds scenario.toml (fully resolved), log.npz, metrics.json, summary.md and
figures/*.png. It is written in a temporary folder beside the target and renamed into place,
so a run directory is either complete or absent; an existing one is replaced only with
force=True.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from ..errors import DarError
from ..loop.results import RunDirError, RunResult, safe_name, summary_markdown, write_files
from ..loop.runner import simulate
from ..loop.scenario import Scenario


def check_output(out: Path, force: bool) -> None:
    """RunDirError unless `out` may be (re)written: before any work is done for it."""
    out = Path(out)
    target, cwd = out.resolve(), Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        raise RunDirError(f"{out}: is the current directory or holds it; give a new folder for the run")
    if out.exists() or out.is_symlink():
        if not force:
            raise RunDirError(f"{out}: already exists (use --force to replace it)")
        if not out.is_dir():
            raise RunDirError(
                f"{out}: already exists and is not a directory (--force replaces directories only)"
            )
        return
    check_writable(out)


def check_writable(out: Path) -> None:
    """RunDirError unless the folder `out` is or can be made: a directory where it exists, the
    nearest folder above it that exists a writable directory (its parents are made)."""
    out = Path(out)
    target = out.resolve()
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: already exists and is not a directory")
    ancestor = next(p for p in (target, *target.parents) if p.exists())
    if not ancestor.is_dir():
        raise RunDirError(f"{out}: cannot write here ({ancestor} is not a directory)")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise RunDirError(f"{out}: cannot write here ({ancestor} is not writable)")


def check_inputs(controllers: list[str], plant: str, out: Path, force: bool) -> None:
    """Everything about a run's or comparison's inputs that can fail before simulating."""
    from ..controllers.registry import names
    from ..loop.plants import plant_class

    if not controllers or len(set(controllers)) != len(controllers):
        raise DarError(
            f"compare: give each controller once ({', '.join(controllers)!r} lists one twice or none)"
        )
    names(controllers)  # each can be made, and no two share a display name (their folders)
    plant_class(plant)
    check_output(out, force)


def _prepare(out: Path) -> Path:
    """A fresh temporary directory beside `out` (checked by check_inputs)."""
    out = Path(out)
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    except OSError as exc:
        raise RunDirError(f"{out}: cannot write here ({exc.strerror})") from None
    # mkdtemp makes the folder private (0700); a run directory gets a plain mkdir's mode.
    umask = os.umask(0)
    os.umask(umask)
    try:
        tmp.chmod(0o777 & ~umask)
    except OSError:  # a file system without modes: the folder stays as mkdtemp made it
        pass
    return tmp


def _commit(tmp: Path, out: Path) -> None:
    out = Path(out)
    if out.exists():
        old = out.with_name(f".{out.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:  # Ctrl-C or SIGTERM between the two renames: put the old one back
            os.replace(old, out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def write_run(result: RunResult, folder: Path, *, figures: bool = True) -> None:
    """The run's files (results.write_files) and, with figures, its figures into `folder`."""
    write_files(result, folder)
    if figures and result.log:
        from .figures import write_figures

        write_figures([result], folder / "figures")


def run(
    scenario: Scenario,
    controller: str,
    plant: str,
    out: Path,
    *,
    force: bool = False,
    progress: bool = False,
    figures: bool = True,
) -> RunResult:
    """Simulate and write the run directory `out` atomically."""
    check_inputs([controller], plant, out, force)
    tmp = _prepare(out)
    try:
        result = simulate(scenario, controller, plant, progress=progress)
        write_run(result, tmp, figures=figures)
        _commit(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def compare(
    scenario: Scenario,
    controllers: list[str],
    plant: str,
    out: Path,
    *,
    force: bool = False,
    progress: bool = False,
    figures: bool = True,
) -> list[RunResult]:
    """One run per controller in out/<name>/ (the controller's display name, its class's
    `name` where it has one), overlay figures and a metrics table."""
    check_inputs(controllers, plant, out, force)
    tmp = _prepare(out)
    try:
        results = []
        for name in controllers:
            result = simulate(scenario, name, plant, progress=progress)
            write_run(result, tmp / safe_name(result.controller), figures=figures)
            results.append(result)
            if result.status == "interrupted":  # Ctrl-C stops the comparison, not just this run
                break
        (tmp / "summary.md").write_text(summary_markdown(results))
        (tmp / "metrics.csv").write_text(metrics_csv(results))
        if figures and any(r.log for r in results):
            from .figures import write_figures

            write_figures(results, tmp / "figures")
        _commit(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return results


def metrics_csv(results: list[RunResult]) -> str:
    """One row per run; per-joint metrics spread over columns KEY_1..KEY_4."""
    rows = []
    for r in results:
        row: dict[str, Any] = {"controller": r.controller, "plant": r.plant}
        for key, value in r.metrics.items():
            if isinstance(value, (list, tuple)):
                row.update({f"{key}_{i + 1}": v for i, v in enumerate(value)})
            elif isinstance(value, dict):
                row.update({f"{key}_{k}": v for k, v in value.items()})
            else:
                row[key] = value
        rows.append(row)
    fields = list(dict.fromkeys(k for row in rows for k in row))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()

"""Runs on disk: `run` (one controller) and `compare` (several, same scenario and plant).

A run directory holds scenario.toml (fully resolved), log.npz, metrics.json, summary.md and
figures/*.png. It is written in a temporary folder beside the target (files.temporary_folder)
and renamed into place, so a run directory is either complete or absent; an existing one is
replaced only with force=True, and of two runs racing to one new folder exactly one is written.
An interrupt while a finished run is written keeps the run, without its figures; a second one
aborts.
"""

from __future__ import annotations

import csv
import errno
import io
import os
import shutil
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..errors import DarError
from ..files import cannot_write, hidden_prefix, long_name, release, temporary_folder, unique_hidden
from ..loop.logstore import ScratchError
from ..loop.results import RunDirError, RunResult, safe_name, summary_markdown, write_files
from ..loop.runner import simulate
from ..loop.scenario import Scenario


def check_output(out: Path, force: bool) -> None:
    """RunDirError unless `out` may be (re)written: before any work is done for it."""
    out = Path(out)
    problem = long_name(out)
    if problem:
        raise RunDirError(f"{out}: cannot write here ({problem})")
    target, cwd = out.resolve(), Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        raise RunDirError(f"{out}: is the current directory or holds it; give a new folder for the run")
    if out.exists() or out.is_symlink():
        if not force:
            raise RunDirError(f"{out}: already exists (use --force to replace it)")
        if out.is_symlink():
            raise RunDirError(
                f"{out}: is a symbolic link (to {os.readlink(out)}); --force replaces directories only "
                "(give the folder it points to)"
            )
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
    problem = long_name(out)
    if problem:
        raise RunDirError(f"{out}: cannot write here ({problem})")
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


def _identity(path: Path) -> tuple[int, int] | None:
    """The (device, inode) of what is at `path` (not following a link), None when nothing is."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


def _prepare(out: Path) -> Path:
    """A fresh temporary directory beside `out` (checked by check_inputs), after removing the
    ones that dead dar processes left for the same `out` (files.clean_stale)."""
    out = Path(out)
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return temporary_folder(parent / out.name)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise RunDirError(cannot_write(out, exc)) from None
        raise RunDirError(f"{out}: cannot write here ({exc.strerror})") from None


def _commit(tmp: Path, out: Path, replaces: tuple[int, int] | None = None) -> None:
    """Rename `tmp` to `out`, which must be absent (or, with `replaces`, still the directory
    --force found there: its (device, inode)). Another run that wrote `out` meanwhile wins: a
    RunDirError, nothing of this run kept and nothing of the other's changed."""
    out = Path(out)
    release(tmp)
    old = None
    if replaces is not None:
        old = unique_hidden(out, "old")
        try:
            os.replace(out, old)
        except FileNotFoundError:  # gone meanwhile (another --force run moved it aside)
            old = None
        else:
            if _identity(old) != replaces:  # another run's directory came in meanwhile: put it back
                os.replace(old, out)
                raise RunDirError(f"{out}: {LOST_RACE}")
    try:
        os.replace(tmp, out)  # fails where out is (again) a non-empty directory, a file or a link
    except BaseException as exc:
        if old is not None:
            try:
                os.replace(old, out)  # Ctrl-C or SIGTERM between the two renames: the old one back
            except OSError:  # another run's directory is there: the old one was to go anyway
                shutil.rmtree(old, ignore_errors=True)
        if isinstance(exc, OSError) and exc.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR):
            raise RunDirError(f"{out}: {LOST_RACE if replaces else EXISTS}") from None
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


EXISTS = "already exists (use --force to replace it)"
LOST_RACE = "already exists (another run wrote it while this one ran; this one is not written)"
INTERRUPTED_WRITING = (
    "dar: interrupted while writing: finishing {out}, skipping the figures not drawn yet (interrupt "
    "again to abort: then nothing is written)"
)


class InterruptedWhileWriting(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) came while finished runs were written: they were written all the same,
    without the figures not yet drawn. `results`: the runs, as run or compare return them;
    `figures_skipped`: whether a figure was left out."""

    def __init__(self, results: list[RunResult], out: Path, figures_skipped: bool) -> None:
        super().__init__(f"{out}: written (interrupted while writing)")
        self.results, self.out, self.figures_skipped = results, out, figures_skipped


class _SkipFigures(BaseException):
    """The first interrupt while figures are drawn (not an Exception: nothing catches it)."""


class _Finishing:
    """Interrupts (SIGINT, and SIGTERM where the CLI made it one) while finished runs are
    written: the first finishes the files a run directory needs and skips the figures (it stops
    one being drawn), the second aborts (KeyboardInterrupt: nothing is written)."""

    def __init__(self, out: Path) -> None:
        self.out, self.signals, self.skipped, self._drawing = out, 0, False, False

    def _handler(self, signum, frame) -> None:
        self.signals += 1
        if self.signals > 1:
            raise KeyboardInterrupt
        print(INTERRUPTED_WRITING.format(out=self.out), file=sys.stderr, flush=True)
        if self._drawing:
            raise _SkipFigures

    @contextmanager
    def guard(self) -> Iterator[None]:
        """Interrupts handled as above inside the block (in the main thread; elsewhere none come)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        sigs = [signal.SIGINT]
        if signal.getsignal(signal.SIGTERM) is signal.default_int_handler:
            sigs.append(signal.SIGTERM)
        old = {s: signal.signal(s, self._handler) for s in sigs}
        try:
            yield
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)

    def figures(self, draw, folder: Path) -> None:
        """draw() (figures into folder/figures) unless interrupted already; an interrupt while
        it draws ends it, and what it had written there goes (a temporary folder of ours)."""
        if self.signals:
            self.skipped = True
            return
        self._drawing = True
        try:
            draw()
        except _SkipFigures:
            self.skipped = True
            for path in (folder / "figures", *folder.glob(hidden_prefix("figures", 0) + "*")):
                shutil.rmtree(path, ignore_errors=True)
        finally:
            self._drawing = False

    def done(self, results: list[RunResult]) -> None:
        if self.signals:
            raise InterruptedWhileWriting(results, self.out, self.skipped)


@contextmanager
def _write_errors(out: Path) -> Iterator[None]:
    """An OSError while a run directory is written (a disk full) as its one-line RunDirError."""
    try:
        yield
    except OSError as exc:
        raise RunDirError(cannot_write(out, exc)) from None


def _simulate(
    scenario: Scenario, controller: str, plant: str, out: Path, tmp: Path, progress: bool
) -> RunResult:
    """runner.simulate, a long run's log kept in `tmp` (out's staging folder, on out's disk):
    where there is no room for it, a RunDirError naming `out`, before the run. The working
    directory is the user's again afterwards, whatever a plugin's code did to it (os.chdir), so
    that `out` is written where the user named it."""
    cwd = os.getcwd()
    try:
        return simulate(scenario, controller, plant, progress=progress, scratch_dir=tmp)
    except ScratchError as exc:
        raise RunDirError(f"{out}: {exc.why}") from None
    finally:
        if os.getcwd() != cwd:
            os.chdir(cwd)


def write_run(
    result: RunResult, folder: Path, *, figures: bool = True, finishing: _Finishing | None = None
) -> None:
    """The run's files (results.write_files) and, with figures, its figures into `folder`."""
    write_files(result, folder)
    if figures and result.log:
        from .figures import write_figures

        if finishing is None:
            write_figures([result], folder / "figures")
        else:
            finishing.figures(lambda: write_figures([result], folder / "figures"), folder)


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
    """Simulate and write the run directory `out` atomically. An interrupt while the finished
    run is written: it is written without figures, then InterruptedWhileWriting (a
    KeyboardInterrupt holding the result); a second one: KeyboardInterrupt, nothing written."""
    check_inputs([controller], plant, out, force)
    replaces = _identity(out) if force else None
    tmp = _prepare(out)
    finishing = _Finishing(out)
    try:
        result = _simulate(scenario, controller, plant, out, tmp, progress)
        with finishing.guard(), _write_errors(out):
            write_run(result, tmp, figures=figures, finishing=finishing)
            _commit(tmp, out, replaces)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    finishing.done([result])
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
    `name` where it has one), overlay figures and a metrics table. An interrupt while a run
    is written stops the comparison there: the runs so far are written, without the figures
    not yet drawn (then InterruptedWhileWriting, as run)."""
    check_inputs(controllers, plant, out, force)
    replaces = _identity(out) if force else None
    tmp = _prepare(out)
    finishing = _Finishing(out)
    try:
        results = []
        for name in controllers:
            result = _simulate(scenario, name, plant, out, tmp, progress)
            results.append(result)
            with finishing.guard(), _write_errors(out):
                write_run(result, tmp / safe_name(result.controller), figures=figures, finishing=finishing)
            if result.status == "interrupted" or finishing.signals:  # Ctrl-C stops the comparison
                break
        with finishing.guard(), _write_errors(out):
            (tmp / "summary.md").write_text(summary_markdown(results))
            (tmp / "metrics.csv").write_text(metrics_csv(results))
            if figures and any(r.log for r in results):
                from .figures import write_figures

                finishing.figures(lambda: write_figures(results, tmp / "figures"), tmp)
            _commit(tmp, out, replaces)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    finishing.done(results)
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

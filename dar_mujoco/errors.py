"""One exception family for the library: the CLI turns each into a one-line message."""

from __future__ import annotations


class DarError(Exception):
    """Base of every error dar-mujoco raises on purpose (bad input, bad model, bad state)."""

    exit_code = 2
    details = ""  # printed before the one line where there is more to show (a plugin's traceback)


class ParamsError(DarError, ValueError):
    """A physical parameter is missing, non-finite or out of range; the message names it."""


class ModelError(DarError):
    """The MJCF model is missing, malformed, or lacks a name the testbed relies on."""


class KinematicsError(DarError, ValueError):
    """A Cartesian point is out of reach or at a singularity of an arm."""


def user_traceback(exc: BaseException) -> str:
    """The traceback of an exception raised in the user's own code (a plugin), as Python prints
    it, less the frames of dar_mujoco and of the import machinery that led to that code."""
    import traceback
    from pathlib import Path

    ours = str(Path(__file__).resolve().parent)
    report = traceback.TracebackException.from_exception(exc)
    report.stack = traceback.StackSummary.from_list(
        [
            f
            for f in report.stack
            if not f.filename.startswith((ours, "<frozen")) and "importlib" not in f.filename
        ]
    )
    return "".join(report.format())


def short_error(
    exc: BaseException, *, named: bool = True, limit: int | None = 200, first_line: bool = False
) -> str:
    """An exception in one line: its message (only its first line with first_line) with
    whitespace runs collapsed and cut to `limit` characters (None: whole), after its type when
    named (the type alone when there is no message)."""
    message = str(exc).strip()
    if first_line:
        message = message.splitlines()[0] if message else ""
    text = " ".join(message.split())[:limit]
    if not named:
        return text or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__

"""One exception family for the library: the CLI turns each into a one-line message."""

from __future__ import annotations


class DarError(Exception):
    """Base of every error dar-mujoco raises on purpose (bad input, bad model, bad state)."""

    exit_code = 2


class ParamsError(DarError, ValueError):
    """A physical parameter is missing, non-finite or out of range; the message names it."""


class ModelError(DarError):
    """The MJCF model is missing, malformed, or lacks a name the testbed relies on."""


class KinematicsError(DarError, ValueError):
    """A Cartesian point is out of reach or at a singularity of an arm."""


def short_error(exc: BaseException, limit: int = 200) -> str:
    """An exception in one line: its type, then its message with whitespace runs collapsed and
    cut to `limit` characters (the type alone when there is no message)."""
    text = " ".join(str(exc).split())[:limit]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__

"""What every benchmark result records: versions and the machine."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

import dar_mujoco
from dar_mujoco.files import write_text

RESULTS = Path(__file__).resolve().parent / "results"  # the committed results of full runs
QUICK_RESULTS = Path("runs") / "bench-quick"  # a --quick run's, unless --out says otherwise
_out = [RESULTS]  # where this run writes (set_out)


def set_out(folder: Path) -> None:
    """Where this run's results go: RESULTS for a full run, QUICK_RESULTS for a quick one."""
    _out[0] = Path(folder)


def out() -> Path:
    """The folder this run writes its results to."""
    return _out[0]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def environment() -> dict[str, Any]:
    return {
        "dar_mujoco": dar_mujoco.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
    }


def write_result(name: str, figures: dict[str, Any]) -> Path:
    """out()/NAME.json with the figures and the environment, written atomically."""
    out().mkdir(parents=True, exist_ok=True)
    path = out() / f"{name}.json"
    write_text(
        path, json.dumps({"benchmark": name, "environment": environment(), **figures}, indent=2) + "\n"
    )
    return path

"""The tools on top of the loop: run directories (experiments), metrics, figures, Monte Carlo
sweeps, video (render, gl) and the `dar` command (cli).

Importing the tools gives matplotlib a writable configuration and cache folder where the
user's own (~/.config/matplotlib, ~/.cache/matplotlib) cannot be written, a read-only HOME for
one: MPLCONFIGDIR becomes a folder of this user's under the temporary directory, kept between
runs (its font cache saves each run a second). matplotlib would otherwise make a new temporary
folder at every import and say so in two lines on stderr. A set MPLCONFIGDIR is left alone.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK | os.X_OK)


def _matplotlib_folders() -> None:
    if "MPLCONFIGDIR" in os.environ or "matplotlib" in sys.modules:
        return
    home = Path.home()
    config = Path(os.environ.get("XDG_CONFIG_HOME") or home / ".config") / "matplotlib"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or home / ".cache") / "matplotlib"
    if _writable(config) and _writable(cache):
        return
    own = Path(tempfile.gettempdir()) / f"dar-mujoco-matplotlib-{os.getuid()}"
    try:
        own.mkdir(mode=0o700, exist_ok=True)
        mine = own.stat().st_uid == os.getuid() and _writable(own)
    except OSError:
        mine = False
    os.environ["MPLCONFIGDIR"] = str(own if mine else tempfile.mkdtemp(prefix="dar-mujoco-matplotlib-"))


_matplotlib_folders()

"""Choose MuJoCo's OpenGL backend (EGL or OSMesa) before anything imports mujoco.

MuJoCo reads the environment variable MUJOCO_GL once, when `mujoco` is first imported, and a
process cannot switch afterwards. So the choice is made here, in a module that never imports
mujoco itself:

- `select_backend("egl" | "osmesa" | "auto")` sets MUJOCO_GL for this process and returns the
  backend. "auto" tries EGL, then OSMesa (MUJOCO_GL's backend first when the environment
  already names one). Each candidate is tried first in a short subprocess
  (a 64x64 Renderer on an empty model, about 1 s) so that a backend whose libraries are
  missing gives one clear error instead of a failed import; the result is cached for the
  process.
- When mujoco is already imported, its backend is fixed: select_backend returns it when it
  is the one asked for (or "auto" was asked and it is EGL or OSMesa), and raises
  GLMismatchError otherwise. `dar_mujoco.tools.render` then renders in a fresh subprocess.

The `dar` command calls select_backend first thing for `render` and for `run` / `compare`
with `--video`, before it imports anything that imports mujoco (dar_mujoco.robot.model, plants,
experiments, check). Leave PYOPENGL_PLATFORM unset: MuJoCo sets it to match MUJOCO_GL.
"""

from __future__ import annotations

import os
import subprocess
import sys

from ..errors import DarError

BACKENDS = ("egl", "osmesa")
CHOICES = ("auto", *BACKENDS)
#: Debian packages each backend needs (Mesa's software rasteriser, llvmpipe, included).
PACKAGES = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0"),
    "osmesa": ("libosmesa6",),
}
_PROBE_TIMEOUT_S = 60.0
_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
with mujoco.Renderer(model, 64, 64) as renderer:
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
print("dar-gl-ok", mujoco.GLContext.__module__)
"""

_probed: dict[str, str | None] = {}  # backend -> None when it works, else why not (one line)
_chosen: str | None = None


class GLError(DarError):
    """No usable OpenGL backend, or a backend that cannot be used in this process."""


class GLMismatchError(GLError):
    """mujoco is already imported in this process with another backend (or none)."""


def imported_backend() -> str | None:
    """The backend mujoco was imported with: "egl", "osmesa", another name, or None if not imported.

    Read from the GLContext class that mujoco picked at import (its module is mujoco.egl or
    mujoco.osmesa); "none" when mujoco found no usable one.
    """
    mj = sys.modules.get("mujoco")
    if mj is None:
        return None
    context = getattr(mj, "GLContext", None)
    module = getattr(context, "__module__", "") or ""
    for name in ("egl", "osmesa", "glfw", "cgl"):
        if module == f"mujoco.{name}":
            return name
    return "none"


def chosen_backend() -> str | None:
    """What select_backend chose in this process (None before the first call)."""
    return _chosen


def probe(backend: str) -> str | None:
    """Try `backend` in a subprocess: None when it renders, else the reason (one line). Cached."""
    if backend not in _probed:
        env = dict(os.environ, MUJOCO_GL=backend)
        try:
            out = subprocess.run(
                [sys.executable, "-c", _PROBE],
                env=env,
                capture_output=True,
                text=True,
                timeout=_PROBE_TIMEOUT_S,
            )
        except subprocess.TimeoutExpired:
            _probed[backend] = f"no answer in {_PROBE_TIMEOUT_S:.0f} s"
        except OSError as exc:
            _probed[backend] = f"cannot start {sys.executable} ({exc.strerror})"
        else:
            if out.returncode == 0 and f"dar-gl-ok mujoco.{backend}" in out.stdout:
                _probed[backend] = None
            else:
                lines = [line.strip() for line in (out.stderr or out.stdout).splitlines() if line.strip()]
                _probed[backend] = lines[-1][:200] if lines else f"exit status {out.returncode}"
    return _probed[backend]


def install_hint(backends: tuple[str, ...] = BACKENDS) -> str:
    """'apt-get install ...' for the given backends, as one phrase."""
    return "; ".join(f"{b.upper()}: apt-get install {' '.join(PACKAGES[b])}" for b in backends)


def _pyopengl_hint() -> str:
    value = os.environ.get("PYOPENGL_PLATFORM")
    return f" (and unset PYOPENGL_PLATFORM={value}: MuJoCo sets it itself)" if value else ""


def select_backend(gl: str = "auto") -> str:
    """Set MUJOCO_GL for this process to a working backend and return it ("egl" or "osmesa").

    gl: "egl", "osmesa" or "auto" (EGL, else OSMesa). Raises GLError naming the Debian
    packages to install when the backend does not work (for "auto": when neither does), and
    GLMismatchError when mujoco is already imported with another backend.
    """
    global _chosen
    if gl not in CHOICES:
        raise GLError(f"--gl: expected one of {', '.join(CHOICES)}, got {gl!r}")
    current = imported_backend()
    if current is not None:
        if current in BACKENDS and gl in ("auto", current):
            _chosen = current
            return current
        raise GLMismatchError(
            f"mujoco is already imported in this process with MUJOCO_GL={current}, so --gl {gl} "
            "cannot take effect: call dar_mujoco.tools.gl.select_backend() before anything imports mujoco, "
            "or set MUJOCO_GL in the environment"
        )
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    if gl != "auto":
        candidates: tuple[str, ...] = (gl,)
    elif env in BACKENDS:  # a backend already asked for in the environment goes first
        candidates = (env, *(b for b in BACKENDS if b != env))
    else:
        candidates = BACKENDS
    reasons = {}
    for backend in candidates:
        reason = probe(backend)
        if reason is None:
            os.environ["MUJOCO_GL"] = backend
            _chosen = backend
            return backend
        reasons[backend] = reason
    tried = "; ".join(f"{b.upper()} failed: {r}" for b, r in reasons.items())
    raise GLError(
        f"no OpenGL backend for off-screen rendering ({tried}); install the Debian packages "
        f"({install_hint(candidates)}){_pyopengl_hint()}"
    )

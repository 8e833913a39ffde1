"""Off-screen video of a run: a replay of its logged states through MuJoCo's renderer.

`render_run(run_dir)` turns a run directory into an MP4 (H.264 through imageio-ffmpeg) or,
when the output ends in `.gif`, a GIF; `render_compare(run_dirs, out)` tiles several runs side
by side, time-synchronised; `render_still(run_dir, t)` gives one frame as an array (and a PNG).

What is seen is what was logged: frame i puts the log sample nearest t = t0 + i * speed / fps
(s) into an MjData (arm joint angles `q` and payload pose `payload` of log.npz; mj_kinematics),
so the video's clock is the log's and speed < 1 is slow motion. The camera keeps its
orientation and moves so that the run's workspace fills the frame (frame_camera). Drawn in:
the reference paths (the tips' reach, dashed, and the payload's semicircle, painted onto the
table's texture, under the robot), fading trails of the logged tip paths (the last TRAIL_S
seconds) and a marker on each grasp point while the welds are active (t >= the scenario's
grasp time), both drawn over the rendered frame at their projections through the camera; the
obstacle is the model's (its radius the scenario's). Text on each frame: time, phase,
controller and plant, the current max |e| (rad); a legend of the colours where it fits.
`panel=True` puts a plot of the joint errors |e_i(t)| (log scale, with a moving time cursor)
beside the scene; in a video of several runs, a strip of the same under each scene (without
the panel), on one y range for all runs.

Frames stream to ffmpeg one by one from a small pool of reused buffers, through a writer
thread that overlaps encoding with rendering: memory stays flat however long the run. The
video is written to a temporary file beside the target and renamed into place, so a failure
or Ctrl-C leaves no partial file.

OpenGL: `gl` is "auto" (EGL, else OSMesa), "egl" or "osmesa"; see dar_mujoco.tools.gl. This module
imports mujoco only inside its functions, after the backend is chosen, so importing it never
fixes the backend. When mujoco is already imported in this process with another backend (or
none), the video is rendered by a fresh `python -m dar_mujoco render` subprocess instead.

Default quality (DEFAULT_SHADOWS, DEFAULT_MULTISAMPLES): no shadows and no multisampling,
chosen for software rendering (llvmpipe), where 4x multisampling costs about 2x and shadows
about 2x again; see benchmarks/render.py and the README's "Rendering" section.
"""

from __future__ import annotations

import dataclasses
import math
import os
import queue
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from ..core.layouts import ARMS
from ..errors import DarError
from ..files import atomic, hidden_prefix, long_name
from ..loop.results import compare_run_dirs, expand_run_dirs  # noqa: F401 (render's names too)
from . import gl as _gl

DEFAULT_FPS = 30.0
DEFAULT_SIZE = (1280, 720)
DEFAULT_CAMERA = "auto"  # overview, or oblique for a contact grasp's run (a fall is seen)
AUTO_CAMERAS = {"weld": "overview", "contact": "oblique"}
DEFAULT_SHADOWS = False
DEFAULT_MULTISAMPLES = 0
MULTISAMPLE_CHOICES = (0, 2, 4, 8)
MAX_SIDE = 4096  # px, per tile
MAX_FPS = 240.0
MIN_FPS = 1.0  # a slower video is a slide show; ffmpeg cannot take rates near 0
MAX_SPEED = 1000.0  # run seconds per video second
# The most frames a video may have: 9.3 h at 30 fps, hours of rendering (a 7 s run at 30 fps
# has 211); checked before the frame times are allocated, so that a tiny --speed (or a log on
# an absurd clock) is refused in one line.
MAX_FRAMES = 10**6
TRAIL_S = 1.0  # s of logged tip path drawn behind each tip
TRAIL_SEGMENTS = 24  # segments per tip trail
PHASES = ("reach", "carry", "hold")
# the columns a replay reads, each row's shape (J: the run's robot's joint count)
LOG_KEYS = {"t": (), "q": ("J",), "payload": (3,), "tips": (ARMS, 2), "e": ("J",), "phase": ()}
VIDEO_SUFFIXES = (".mp4", ".gif")
# One encoder thread and nearest-neighbour chroma: the least CPU per frame (the renderer needs
# the cores; about 2 ms a 640x480 frame here). Files stay small: flat graphics compress well.
_X264_PARAMS = ["-preset", "ultrafast", "-crf", "20", "-threads", "1", "-sws_flags", "neighbor"]
# GIF: one palette for the whole video, made from GIF_PALETTE_FRAMES frames spread over it and
# rendered first (the video streams, so a palette of every frame would need them all at once),
# with ordered dithering redone only where a frame changed: unchanged pixels stay the same
# colour, and the GIF encoder stores only what changed.
_GIF_PALETTEGEN = "palettegen=max_colors=256:stats_mode=full"
_GIF_FILTER = "paletteuse=dither=bayer:bayer_scale=4:diff_mode=rectangle"
GIF_PALETTE_FRAMES = 8
GIF_MIN_FPS = 2.0  # --max-mb lowers a GIF's frame rate down to this, no further
_GIF_FIT = 0.95  # --max-mb aims this fraction of the budget below it (sizes are not quite linear)
_WRITER_DEPTH = 3  # frames queued for the encoder (bounded: memory stays flat)
_ENCODER_NICENESS = 19  # ffmpeg's scheduling priority (Unix nice): it runs on what the renderer leaves

# Colours (rgba, 0..1) of what is drawn into the scene.
_REACH_RGBA = ((0.04, 0.12, 0.40, 1.0), (0.42, 0.12, 0.02, 1.0))
_CARRY_RGBA = (0.02, 0.28, 0.07, 1.0)
_TRAIL_RGB = ((0.02, 0.08, 0.32), (0.36, 0.08, 0.0))
_WELD_RGB = (1.0, 0.80, 0.05)
_TRAIL_Z = 0.025  # m: trails and weld markers lie above the links (drawn over them)
_PATH_WIDTH = 0.006  # m, half width of the painted reference paths
_TRAIL_WIDTH = 0.007  # m, half width of the trails
_WELD_RADIUS = 0.03  # m, of the weld markers
_TEXELS_PER_M = 400.0  # most texels per m of the painted table (reference paths)
_MAX_TEXTURE = 4096  # texels, per side
LEGEND_MAX = 0.3  # of the scene's width and height: the most a legend may take (else none is drawn)
_LEGEND_WHITE = 191  # of 255: the white in the legend's box (3/4 white over 1/4 scene)
LEGEND_FONT_DIVISOR = 45  # the legend's font: the scene's height / this, px (at least 10)
ERROR_FLOOR = 1e-9  # rad: the error plots' floor (|e| = 0 has no logarithm)
ERROR_RANGE_QUANTILE = 0.01  # of the nonzero |e|: the bottom of a comparison's shared error range
STRIP_FRACTION = 0.2  # of a tile's height: the error strip under each scene in a video of several runs
FRAME_MARGIN = 0.04  # of the frame's width (height), left clear on each side of the framed workspace
WORKSPACE_PAD = 0.06  # m, added around the workspace's points (the bases' radius, the widest geom)
WORKSPACE_SAMPLES = 400  # logged states sampled for the arms' reach over a run


def contact_pose(model, log) -> tuple[int, np.ndarray] | None:
    """The contact grasp's logged payload height and tilt as the model's joints take them: the
    qpos address of payload_z (payload_roll and payload_pitch follow it) and their values (rows,
    3), m and rad (a log written before the payload could tilt: zero tilt); None for the weld
    grasp. data.qpos[adr : adr + 3] = values[k] poses row k."""
    if "payload_z" not in log:
        return None
    z = np.asarray(log["payload_z"], dtype=float)
    tilt = np.asarray(log["payload_tilt"], dtype=float) if "payload_tilt" in log else np.zeros((len(z), 2))
    return int(model.joint("payload_z").qposadr[0]), np.column_stack([z, tilt])


def grasp_state(result, t: float) -> str:
    """The payload at run time t (s): "grasped" (held), "dropped" (from the contact grasp's
    drop on) or "" (before the grasp)."""
    drop = result.metrics.get("drop_time") if result.metrics.get("payload_dropped") else None
    if drop is not None and t >= float(drop):
        return "dropped"
    return "grasped" if result.scenario.grasped_at(t) else ""


def phase_label(result, phase: int, t: float) -> str:
    """The labels' phase of a run at run time t (s) in reference phase `phase` (a PHASES code):
    "carry, grasped" while held, "carry, dropped" from the contact grasp's drop on, "reach"
    before the grasp."""
    name = PHASES[phase] if 0 <= phase < len(PHASES) else str(phase)
    state = grasp_state(result, t)
    return f"{name}, {state}" if state else name


class RenderError(DarError):
    """Bad video settings, an unusable run directory, or a video that could not be written."""


def parse_size(text: str) -> tuple[int, int]:
    """'WIDTHxHEIGHT' (pixels) -> (width, height); RenderError when malformed."""
    w, sep, h = str(text).lower().partition("x")
    try:
        if not sep:
            raise ValueError
        size = (int(w), int(h))
    except ValueError:
        raise RenderError(f"--size: expected WIDTHxHEIGHT in pixels, e.g. 1280x720, got {text!r}") from None
    return size


@dataclass(frozen=True)
class VideoSettings:
    """How a video looks: fps (frames per video second), size (width, height) px of one run's
    scene (in a video of several runs, its scene and error strip), speed (run seconds per video
    second), camera (a camera of the model, or "auto": overview, oblique for the contact
    grasp), panel (the error plot beside the scene), shadows, multisamples (off-screen MSAA
    samples)."""

    fps: float = DEFAULT_FPS
    size: tuple[int, int] = DEFAULT_SIZE
    speed: float = 1.0
    camera: str = DEFAULT_CAMERA
    panel: bool = False
    shadows: bool = DEFAULT_SHADOWS
    multisamples: int = DEFAULT_MULTISAMPLES

    def __post_init__(self) -> None:
        size = parse_size(self.size) if isinstance(self.size, str) else self.size
        try:
            w, h = (int(v) for v in size)
        except (TypeError, ValueError):
            raise RenderError(f"--size: expected (width, height) in pixels, got {self.size!r}") from None
        if not (16 <= w <= MAX_SIDE and 16 <= h <= MAX_SIDE) or w % 2 or h % 2:
            raise RenderError(
                f"--size: width and height must be even numbers of pixels from 16 to {MAX_SIDE} "
                f"(H.264 needs even sizes), got {w}x{h}"
            )
        object.__setattr__(self, "size", (w, h))
        for name, bottom, top in (("fps", MIN_FPS, MAX_FPS), ("speed", 0.0, MAX_SPEED)):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise RenderError(f"--{name}: expected a number, got {value!r}") from None
            if not (math.isfinite(value) and (value >= bottom if bottom else value > 0) and value <= top):
                least = f">= {bottom:g}" if bottom else "> 0"
                raise RenderError(f"--{name}: must be {least} and <= {top:g}, got {value!r}")
            object.__setattr__(self, name, value)
        if self.multisamples not in MULTISAMPLE_CHOICES:
            choices = ", ".join(map(str, MULTISAMPLE_CHOICES))
            raise RenderError(f"--msaa: expected one of {choices}, got {self.multisamples!r}")
        if not isinstance(self.camera, str) or not self.camera:
            raise RenderError(f"--camera: expected a camera name, got {self.camera!r}")

    @property
    def panel_width(self) -> int:
        """Width (px, even) of the error panel: 0.8 of the scene's height."""
        return 2 * round(0.4 * self.size[1]) if self.panel else 0

    @property
    def tile_width(self) -> int:
        """Width (px) of one run's tile: the scene plus its panel."""
        return self.size[0] + self.panel_width


def video_settings(video: dict) -> VideoSettings:
    """VideoSettings from keywords; RenderError naming the fields for a keyword that is not one."""
    known = [f.name for f in dataclasses.fields(VideoSettings)]
    unknown = [key for key in video if key not in known]
    if unknown:
        raise RenderError(f"unknown video setting {unknown[0]!r} (the settings: {', '.join(known)})")
    return VideoSettings(**video)


def frame_times(t_log: np.ndarray, fps: float, speed: float, t_end: float | None = None) -> np.ndarray:
    """Run times (s) of the video's frames: t0 + i * speed / fps up to t_end (the log's last time);
    RenderError when they would be more than MAX_FRAMES (before any is allocated)."""
    t0 = float(t_log[0])
    end = float(t_log[-1]) if t_end is None else float(t_end)
    step = speed / fps
    frames = (end - t0) / step + 1
    if not frames <= MAX_FRAMES:  # nan (a log on an absurd clock) too
        raise RenderError(
            f"the video would have {frames:.3g} frames ({end - t0:.6g} s of run at --speed {speed:g}, "
            f"--fps {fps:g}), more than the {MAX_FRAMES:,} a video may have; raise --speed or lower --fps"
        )
    n = int(math.floor((end - t0) / step + 1e-9)) + 1
    return t0 + np.arange(max(n, 1)) * step


def nearest_samples(t_log: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the log sample nearest each time (times past the log's end give its last sample)."""
    right = np.clip(np.searchsorted(t_log, times), 0, len(t_log) - 1)
    left = np.clip(right - 1, 0, len(t_log) - 1)
    return np.where(np.abs(t_log[left] - times) <= np.abs(t_log[right] - times), left, right)


# ----------------------------------------------------------------------------- run directories


def default_output(run_dirs: Sequence[Path | str]) -> Path:
    """video.mp4 inside a run directory; compare.mp4 inside a compare directory."""
    if len(run_dirs) != 1:
        raise RenderError("several run directories: give --out FILE for the tiled video")
    d = Path(run_dirs[0])
    return d / ("video.mp4" if (d / "log.npz").exists() or not d.is_dir() else "compare.mp4")


def _check_output(out: Path) -> Path:
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise RenderError(f"--out {out}: expected a file ending in .mp4 or .gif")
    problem = long_name(out)
    if problem:
        raise RenderError(f"--out {out}: cannot write here ({problem})")
    if not out.parent.is_dir():
        raise RenderError(f"--out {out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise RenderError(f"--out {out}: is a directory")
    if not os.access(out.parent, os.W_OK):  # a read-only file system, or no permission
        raise RenderError(f"--out {out}: cannot write in {out.parent} (read-only or not writable)")
    return out


def _load_log(folder: Path):
    """RunResult of a run directory with a log fit for replay; RenderError (RunDirError) otherwise."""
    from ..loop.results import load_run

    result = load_run(folder)
    log = result.log
    n, joints = len(log.get("t", ())), result.scenario.robot.robot.dof
    shapes = {key: tuple(joints if d == "J" else d for d in shape) for key, shape in LOG_KEYS.items()}
    bad = [
        key
        for key, shape in shapes.items()
        if key not in log or log[key].shape != (n, *shape) or not np.issubdtype(log[key].dtype, np.number)
    ]
    if n == 0 or bad:
        what = f"lacks or misshapes {', '.join(bad)}" if bad else "holds no samples"
        raise RenderError(f"{folder}: log.npz {what}; nothing to replay")
    if not np.all(np.diff(log["t"]) > 0):
        raise RenderError(f"{folder}: log.npz times are not increasing")
    return result


# ----------------------------------------------------------------------------- drawing


class _TextBox:
    """Lines of text, white on a darkened box, blended into frames stored bottom row first.

    The glyphs of a monospaced font are drawn once into an atlas; a frame's text is one gather
    from it and a few passes over the box (about 0.2 ms at 640x480, a fraction of what MuJoCo's
    own overlay costs on llvmpipe).
    """

    def __init__(self, height_px: int, chars: int) -> None:
        from PIL import Image, ImageDraw

        font = _mono_font(max(10, height_px // 30))
        ascent, descent = font.getmetrics()
        self.cell = (ascent + descent + 2, int(math.ceil(font.getlength("M"))))
        self.chars = chars
        self.pad = max(3, height_px // 120)
        glyphs = [chr(c) for c in range(32, 127)]
        atlas = np.zeros((len(glyphs), *self.cell), dtype=np.uint8)
        for i, g in enumerate(glyphs):
            image = Image.new("L", self.cell[::-1])
            ImageDraw.Draw(image).text((0, 1), g, fill=255, font=font)
            atlas[i] = np.asarray(image)
        self._atlas = atlas[:, ::-1]  # bottom row first, like the frames
        self._codes = np.full(256, ord("?") - 32, dtype=np.intp)
        self._codes[32:127] = np.arange(95)

    def blend(self, frame: np.ndarray, lines: Sequence[str]) -> None:
        """The lines at the top left of frame (H, W, 3), bottom row first."""
        text = "".join(line[: self.chars].ljust(self.chars) for line in lines)
        codes = self._codes[np.frombuffer(text.encode("ascii", "replace"), dtype=np.uint8)]
        n, (ch, cw) = len(lines), self.cell
        # Lines top to bottom in the picture are bottom to top in the buffer.
        glyphs = self._atlas[codes.reshape(n, self.chars)[::-1]]
        alpha = glyphs.transpose(0, 2, 1, 3).reshape(n * ch, self.chars * cw)
        pad = self.pad
        h = min(n * ch + 2 * pad, frame.shape[0])
        w = min(self.chars * cw + 2 * pad, frame.shape[1])
        box = frame[frame.shape[0] - h :, :w]  # the top left of the picture
        np.right_shift(box, 1, out=box)  # the box: half the scene behind it
        top, bottom = h - pad, max(0, h - pad - n * ch)
        inner = box[bottom:top, pad : min(w, pad + self.chars * cw)]
        a = alpha[alpha.shape[0] - inner.shape[0] :, : inner.shape[1], None].astype(np.uint16)
        dark = inner.astype(np.uint16)
        inner[:] = dark + ((255 - dark) * a + 127) // 255  # white over the box, by the glyphs' alpha


def _mono_font(px: int):
    """The monospaced TrueType font of the frames' text, px pixels high."""
    from matplotlib import font_manager
    from PIL import ImageFont

    return ImageFont.truetype(
        font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans Mono")), px
    )


class _Legend:
    """What the drawn colours mean, in a light box at the top right of the scene.

    Static: drawn once (Pillow) into a per-pixel scale and offset, so a frame's legend is one
    multiply and add over the box (bottom row first, like the frames). `fits` is False when the
    box would take more than LEGEND_MAX of the scene's width or height (small frames: no legend).
    """

    def __init__(self, width: int, height: int, obstacle_rgb, obstacle_radius: float) -> None:
        from PIL import Image, ImageDraw

        font = _mono_font(max(10, height // LEGEND_FONT_DIVISOR))
        ascent, descent = font.getmetrics()
        line = ascent + descent + 2
        swatch = int(math.ceil(font.getlength("MMM")))
        pad = max(3, height // 120)
        entries = (
            ("reach, arm 1 (ref.)", [_REACH_RGBA[0]], "dash"),
            ("reach, arm 2 (ref.)", [_REACH_RGBA[1]], "dash"),
            ("payload path (ref.)", [_CARRY_RGBA], "dash"),
            (f"tip trails (last {TRAIL_S:g} s)", _TRAIL_RGB, "line"),
            ("grasp points, grasped", [_WELD_RGB], "dot"),
            (f"obstacle, r = {1000 * obstacle_radius:.0f} mm", [obstacle_rgb], "dot"),
        )
        text_w = max(int(math.ceil(font.getlength(label))) for label, _, _ in entries)
        w, h = 3 * pad + swatch + text_w, 2 * pad + line * len(entries)
        self.fits = w <= LEGEND_MAX * width and h <= LEGEND_MAX * height
        self.box = (h, w)
        image = Image.new("RGBA", (w, h), (0, 0, 0, 0))
        draw = ImageDraw.Draw(image)
        stroke = max(2, line // 6)
        for i, (label, colours, kind) in enumerate(entries):
            y = pad + i * line + line // 2
            fills = [tuple(int(round(255 * c)) for c in rgb[:3]) + (255,) for rgb in colours]
            if kind == "dot":
                r = line // 3
                draw.ellipse((pad + swatch // 2 - r, y - r, pad + swatch // 2 + r, y + r), fill=fills[0])
            else:
                parts = 3 if kind == "dash" else len(fills)
                step = swatch / (2 * parts - 1 if kind == "dash" else parts)
                for j in range(parts):
                    x0 = pad + j * step * (2 if kind == "dash" else 1)
                    draw.line((x0, y, x0 + step, y), fill=fills[j % len(fills)], width=stroke)
            draw.text((2 * pad + swatch, pad + i * line + 1), label, fill=(20, 20, 20, 255), font=font)
        rgba = np.asarray(image, dtype=np.float32)[::-1] / 255.0  # bottom row first
        alpha = rgba[:, :, 3:]
        # A light box (the swatches are dark colours): a quarter of the scene behind it, the rest
        # white (scene >> 2, + _LEGEND_WHITE); over it the swatches and text, blended by their
        # alpha: (scene * scale >> 8) + offset at the pixels they touch (a fifth of the box).
        self._ink = np.nonzero(alpha[:, :, 0] > 0)
        self._at: tuple[int, int] | None = None
        a = alpha[self._ink]
        white = _LEGEND_WHITE / 255.0
        scale = np.broadcast_to(np.round(256 * 0.25 * (1 - a)), (len(a), 3))
        self._scale = scale.ravel().astype(np.uint16)  # per byte, as the frame's gathered bytes
        offset = np.round(255 * (white * (1 - a) + rgba[self._ink][:, :3] * a))
        self._offset = offset.ravel().astype(np.uint16)

    def blend(self, frame: np.ndarray) -> None:
        """The legend at the top right of frame (H, W, 3) (C-contiguous), bottom row first."""
        h, w = self.box
        fh, fw = frame.shape[:2]
        if self._at != (fh, fw):  # the ink's bytes as indices into the flat frame (fast to gather)
            self._at = (fh, fw)
            pixel = (fh - h + self._ink[0]) * fw + (fw - w + self._ink[1])
            self._flat = (pixel[:, None] * 3 + np.arange(3)).ravel()
        flat = frame.reshape(-1)  # a view: the frame is contiguous
        ink = ((np.take(flat, self._flat) * self._scale >> 8) + self._offset).astype(np.uint8)
        region = frame[fh - h :, fw - w :]
        np.right_shift(region, 2, out=region)
        region += _LEGEND_WHITE
        flat[self._flat] = ink


def error_range(errors: Sequence[np.ndarray]) -> tuple[float, float]:
    """A y range (rad) for log plots of the joint errors of several runs, shared so that they
    compare: whole decades from the ERROR_RANGE_QUANTILE quantile of the nonzero |e| (a sign
    change dips to ~0 on a log scale) to the largest |e|, and no lower than ERROR_FLOOR."""
    values = np.concatenate([np.abs(np.asarray(e, dtype=float)).ravel() for e in errors])
    values = values[np.isfinite(values) & (values > 0)]
    if values.size == 0:
        return ERROR_FLOOR, 10 * ERROR_FLOOR
    lo = max(float(np.quantile(values, ERROR_RANGE_QUANTILE)), ERROR_FLOOR)
    hi = max(float(values.max()), 10 * lo)
    return 10.0 ** math.floor(math.log10(lo)), 10.0 ** math.ceil(math.log10(hi))


class _ErrorPanel:
    """|e_i(t)| of the whole run (log scale), drawn once; each frame copies it and adds a cursor.

    Two layouts: the panel beside the scene (title, axis labels, legend) and the strip under it
    in a video of several runs (strip=True: ticks and a legend only, sized by the tile's height
    `scale_height`). ylim: the y range (rad), shared by the runs of a comparison (error_range);
    None: matplotlib's.
    """

    def __init__(
        self,
        t: np.ndarray,
        e: np.ndarray,
        width: int,
        height: int,
        t_end: float,
        *,
        ylim: tuple[float, float] | None = None,
        strip: bool = False,
        scale_height: int | None = None,
    ) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 100
        fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
        FigureCanvasAgg(fig)
        pt = max(0.6, (scale_height or height) / 600)  # font sizes scale with the frame, pt
        if strip:  # margins in pixels: tick labels left and below
            left, bottom, top, right = 56 * pt, 20 * pt, 5 * pt, 10 * pt
            rect = (left / width, bottom / height, 1 - (left + right) / width, 1 - (top + bottom) / height)
            ax = fig.add_axes(tuple(max(v, 0.01) for v in rect))
        else:
            ax = fig.add_axes((0.2, 0.1, 0.75, 0.82))
        abs_e = np.maximum(np.abs(e), ERROR_FLOOR)
        for i in range(e.shape[1]):
            ax.semilogy(t, abs_e[:, i], lw=1.0, label=f"$|e_{i + 1}|$")
        ax.set_xlim(float(t[0]), max(float(t_end), float(t[0]) + 1e-6))
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.tick_params(labelsize=8 * pt)
        ax.grid(True, which="major", alpha=0.3)
        if strip:
            ax.text(0.005, 0.95, "joint errors (rad)", transform=ax.transAxes, fontsize=7 * pt, va="top")
            ax.legend(fontsize=7 * pt, loc="upper right", ncol=4, handlelength=1.0, columnspacing=0.8)
        else:
            ax.set_xlabel("t (s)", fontsize=9 * pt)
            ax.set_ylabel("joint error (rad)", fontsize=9 * pt)
            ax.set_title("joint errors", fontsize=10 * pt)
            ax.legend(fontsize=7 * pt, loc="lower left", ncol=4, handlelength=1.0, columnspacing=0.8)
        fig.canvas.draw()
        # Bottom row first, like the frames read back from OpenGL (see _Offscreen).
        rgb = np.asarray(fig.canvas.buffer_rgba())[:, :, :3]
        self.background = np.full((height, width, 3), 255, dtype=np.uint8)
        hh, ww = min(height, rgb.shape[0]), min(width, rgb.shape[1])  # Agg may round the size
        self.background[-hh:, :ww] = rgb[:hh, :ww][::-1]
        x0, y0, x1, y1 = ax.get_window_extent().extents  # display pixels, origin bottom-left
        self._rows = (max(int(math.ceil(y0)), 0), max(int(y1), int(math.ceil(y0)) + 1))
        self._x = ax.transData.transform(np.column_stack([t, np.ones_like(t)]))[:, 0]
        self._t = t

    def draw(self, out: np.ndarray, t: float) -> None:
        """The panel at run time t (s) into out (height, width, 3), bottom row first."""
        np.copyto(out, self.background)
        x = int(round(float(np.interp(t, self._t, self._x))))
        x = min(max(x, 1), out.shape[1] - 2)
        out[self._rows[0] : self._rows[1], x - 1 : x + 1] = (200, 30, 30)


def strip_height(tile_height: int) -> int:
    """Height (px, even) of the error strip under a scene in a tile of that height."""
    return 2 * round(STRIP_FRACTION * tile_height / 2)


def _even(points: np.ndarray, n: int) -> np.ndarray:
    """n + 1 points spaced evenly along the polyline (m, 2) by arc length (even dashes)."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    if arc[-1] <= 0:
        return points[[0, -1]]
    s = np.linspace(0.0, arc[-1], n + 1)
    return np.column_stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])])


def _view_extent(model, data, camera: int, aspect: float, z: float) -> np.ndarray | None:
    """(x0, y0, x1, y1) m of the plane z that the camera sees at this aspect (W / H); None when
    a corner of the view misses the plane (a camera that sees the horizon)."""
    pos = data.cam_xpos[camera]
    rot = data.cam_xmat[camera].reshape(3, 3)
    tan_y = math.tan(math.radians(float(model.cam_fovy[camera])) / 2)
    hits = []
    for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        ray = rot @ np.array([sx * tan_y * aspect, sy * tan_y, -1.0])  # the camera looks along -z
        if ray[2] >= -1e-9 or (z - pos[2]) / ray[2] <= 0:
            return None
        hits.append(pos + ray * (z - pos[2]) / ray[2])
    hits = np.array(hits)
    return np.array([hits[:, 0].min(), hits[:, 1].min(), hits[:, 0].max(), hits[:, 1].max()])


def _paint_table(spec, model, data, camera: int, size: tuple[int, int], paths, shadows: bool) -> None:
    """Extend the table to the edges of the view and paint the reference paths onto its texture.

    The table keeps its checker (same squares, same place); the paths are drawn into the
    texture, so they cost nothing per frame and lie under the robot. paths: (points (n, 2) m,
    rgba, dashed) triples. A table that is not a textured plane is left alone (paths unpainted).
    """
    import mujoco

    table = spec.geom("table")
    material = spec.material(table.material) if table is not None and table.material else None
    if table is None or table.type != mujoco.mjtGeom.mjGEOM_PLANE or material is None:
        return
    texture = spec.texture(material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB])
    if texture is None:
        return
    centre = np.array(table.pos[:2], dtype=float)
    half0 = np.array(table.size[:2], dtype=float)
    half = half0.copy()
    pixels_x, pixels_y = size
    view = _view_extent(model, data, camera, pixels_x / pixels_y, float(table.pos[2]))
    if view is not None:
        need = np.maximum(np.abs(view[:2] - centre), np.abs(view[2:] - centre)) * 1.02
        half = np.minimum(np.maximum(half0, need), 10 * half0)
    # Slightly under one texel per pixel: denser textures need mipmapped minification, slower
    # on llvmpipe.
    ppm = _TEXELS_PER_M if view is None else 0.9 * pixels_x / (view[2] - view[0])
    ppm = min(max(ppm, 50.0), _TEXELS_PER_M, _MAX_TEXTURE / (2 * half[0]), _MAX_TEXTURE / (2 * half[1]))
    nx, ny = (max(2, int(round(2 * h * ppm))) for h in half)
    # Texel centres in world coordinates: column j from -x to +x, row i from +y to -y.
    x = centre[0] - half[0] + (np.arange(nx) + 0.5) * (2 * half[0] / nx)
    y = centre[1] + half[1] - (np.arange(ny) + 0.5) * (2 * half[1] / ny)
    rgb1 = np.round(np.asarray(texture.rgb1) * 255).astype(np.uint8)
    rgb2 = np.round(np.asarray(texture.rgb2) * 255).astype(np.uint8)
    if texture.builtin == mujoco.mjtBuiltin.mjBUILTIN_CHECKER:
        square = half0 / np.asarray(material.texrepeat, dtype=float)  # the original's squares, m
        ix = np.floor((x - (centre[0] - half0[0])) / square[0]).astype(int)
        iy = np.floor((centre[1] + half0[1] - y) / square[1]).astype(int)
        odd = (ix[None, :] + iy[:, None]) % 2 == 1
        image = np.where(odd[:, :, None], rgb1, rgb2).astype(np.uint8)
    else:
        image = np.broadcast_to(rgb1, (ny, nx, 3)).copy()
    brush = _Brush(max(1.0, _PATH_WIDTH * ppm))
    for points, rgba, dashed in paths:
        cols = (points[:, 0] - (centre[0] - half[0])) / (2 * half[0]) * nx
        rows = (centre[1] + half[1] - points[:, 1]) / (2 * half[1]) * ny
        pix = np.column_stack([cols, rows])
        for j in range(len(pix) - 1):
            if not (dashed and j % 2):
                brush.polyline(image, pix[j : j + 2], rgba[:3], np.ones(1))
    texture.builtin = mujoco.mjtBuiltin.mjBUILTIN_NONE
    texture.width, texture.height, texture.nchannel = nx, ny, 3
    texture.data = image.tobytes()
    material.texrepeat = [1.0, 1.0]
    material.texuniform = False
    # A plane's third size is the grid it is drawn as. With directional lights and no shadows a
    # coarse grid gives the same pixels (tested) for less vertex work on llvmpipe (about 15 %).
    table.size = [half[0], half[1], table.size[2] if shadows else float(max(half))]


def project(model, data, camera: int, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pixel coordinates (n, 2) of world points (n, 3) m seen by a camera in a (W, H) frame: x
    from the left edge, y from the bottom edge, in pixels (pixel (row r, column c) of a frame
    stored bottom row first covers [c, c + 1) x [r, r + 1)). Needs mj_kinematics and
    mj_camlight for data's state. Cameras defined by fovy (perspective or orthographic), as the
    bundled model's are; a camera given by sensor size and focal length is not handled."""
    import mujoco

    w, h = size
    rot = data.cam_xmat[camera].reshape(3, 3)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):  # a diverged state: nan, not drawn
        local = (np.asarray(points, dtype=float) - data.cam_xpos[camera]) @ rot  # camera frame
        fovy = float(model.cam_fovy[camera])
        if model.cam_projection[camera] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            scale = np.full(len(local), h / fovy)  # fovy is the view's height, m
        else:
            scale = (h / 2) / math.tan(math.radians(fovy) / 2) / -local[:, 2]  # looking along -z
        return np.column_stack([w / 2 + local[:, 0] * scale, h / 2 + local[:, 1] * scale])


def pixels_per_metre(model, data, camera: int, size: tuple[int, int], z: float) -> float:
    """Pixels per metre, at the frame's centre, of the horizontal plane at height z (m)."""
    centre = data.cam_xpos[camera].copy()
    down = data.cam_xmat[camera].reshape(3, 3)[:, 2]
    if abs(down[2]) > 1e-9:
        centre = centre + down * (z - centre[2]) / down[2]
    ends = project(model, data, camera, np.array([centre, centre + [1.0, 0.0, 0.0]]), size)
    return float(np.hypot(*(ends[1] - ends[0])))


def _reference_paths(scenario) -> list:
    """The reference paths painted on the table: (points (n, 2) m, rgba, dashed) triples, the tips'
    reach (one per arm) and the payload's semicircle."""
    from ..loop.reference import Reference

    ref = Reference(scenario.reference, scenario.nominal)
    rs = scenario.reference
    reach = ref(np.linspace(0.0, rs.grasp_time, 400)).tips
    carry = ref(np.linspace(rs.grasp_time, rs.carry_end, 400)).payload[:, :2]
    paths = [(_even(reach[:, k], 40), _REACH_RGBA[k], True) for k in range(2)]
    paths.append((_even(carry, 48), _CARRY_RGBA, True))
    return paths


def workspace_box(result, model) -> np.ndarray:
    """Corners (8, 3) m of the box a video frames: every body and site of the run's model over
    the logged states (up to WORKSPACE_SAMPLES of them, evenly spread), the obstacle at its
    radius and the reference paths, widened by WORKSPACE_PAD on each side. model: the run's
    model (load_model or load_spec of its scenario)."""
    import mujoco

    from ..robot.model import Indices

    log = result.log
    data = mujoco.MjData(model)
    ix = Indices(model, result.scenario.robot.robot)
    held = contact_pose(model, log)
    # the states a diverged run logged as inf or nan frame nothing (they would make the camera nan)
    finite = np.flatnonzero(np.isfinite(log["q"]).all(axis=1) & np.isfinite(log["payload"]).all(axis=1))
    picks = np.unique(np.linspace(0, len(finite) - 1, min(len(finite), WORKSPACE_SAMPLES)).round())
    points = []
    for k in finite[picks.astype(int)] if len(finite) else ():
        data.qpos[ix.arm_qpos] = log["q"][k]
        data.qpos[ix.payload_qpos] = log["payload"][k]
        if held is not None:
            data.qpos[held[0] : held[0] + 3] = held[1][k]
        mujoco.mj_kinematics(model, data)
        points += [data.xpos[1:].copy(), data.site_xpos.copy()]
    obstacle = model.geom("obstacle")
    centre, radius = data.geom_xpos[obstacle.id], float(model.geom_size[obstacle.id][0])
    points.append(centre + np.array([[-radius, -radius, 0.0], [radius, radius, 0.0]]))
    for path, _, _ in _reference_paths(result.scenario):
        points.append(np.column_stack([path, np.zeros(len(path))]))
    points = np.vstack(points)
    lo, hi = points.min(axis=0) - WORKSPACE_PAD, points.max(axis=0) + WORKSPACE_PAD
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def framed_camera(
    model, data, camera: int, points: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, float]:
    """World position (3,) m and fovy (degrees) for a camera, its orientation kept, that frame the
    points (n, 3) m in a (W, H) frame: centred, the tighter axis filled to within FRAME_MARGIN of
    the frame on each side, the other axis with more room. A perspective camera moves along and
    across its axis (fovy kept); an orthographic one moves across it and changes fovy (the
    view's height, m). Needs mj_camlight for data's state (the camera's orientation)."""
    import mujoco

    w, h = size
    rot = data.cam_xmat[camera].reshape(3, 3)  # columns: the camera's right, up and back axes
    local = np.asarray(points, dtype=float) @ rot  # coordinates along those axes
    fill = 1.0 - 2.0 * FRAME_MARGIN
    fovy = float(model.cam_fovy[camera])
    if model.cam_projection[camera] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
        lo, hi = local.min(axis=0), local.max(axis=0)
        across = (lo[:2] + hi[:2]) / 2
        height = max(hi[1] - lo[1], (hi[0] - lo[0]) * h / w) / fill
        depth = float(data.cam_xpos[camera] @ rot[:, 2])
        return rot @ np.array([across[0], across[1], depth]), float(height)
    # A point (X, Z) (Z along the view) is in the frame when |X - cx| <= a (Z - cz) with
    # a = fill * tan(half the field of view): cx - a cz >= max(X - a Z) = A and
    # cx + a cz <= min(X + a Z) = B, so the nearest camera has cx = (A + B) / 2, cz = (B - A) / 2a.
    ahead = -local[:, 2]
    tan_y = math.tan(math.radians(fovy) / 2) * fill
    centre, near = [], []
    for axis, a in ((0, tan_y * w / h), (1, tan_y)):
        lo_, hi_ = np.max(local[:, axis] - a * ahead), np.min(local[:, axis] + a * ahead)
        centre.append((lo_ + hi_) / 2)
        near.append((hi_ - lo_) / (2 * a))
    return rot @ np.array([centre[0], centre[1], -min(near)]), fovy


def frame_camera(model, result, camera: int, size: tuple[int, int]) -> bool:
    """Move a camera of model (cam_pos, cam_fovy; its orientation kept) so that the run's
    workspace (workspace_box) fills a (W, H) frame (framed_camera). Only a fixed camera of the
    world body is moved; False (model untouched) for one that rides on a body or tracks one."""
    import mujoco

    if model.cam_bodyid[camera] != 0 or model.cam_mode[camera] != mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        return False
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    pos, fovy = framed_camera(model, data, camera, workspace_box(result, model), size)
    model.cam_pos[camera] = pos
    model.cam_fovy[camera] = fovy
    return True


FAR_PX = 1e5  # a trail point further off the frame than this (px) is not drawn (a diverged state)


def _drawable(points: np.ndarray) -> np.ndarray:
    """Which points (m, 2) px can be drawn: finite and within FAR_PX (not a diverged state)."""
    return np.isfinite(points).all(axis=1) & (np.abs(points) < FAR_PX).all(axis=1)


class _Brush:
    """Anti-aliased round strokes of a given radius (px) painted onto RGB frames with numpy."""

    def __init__(self, radius: float) -> None:
        self.radius = float(radius)
        self._reach = reach = int(math.ceil(self.radius + 1))
        dy, dx = np.mgrid[-reach : reach + 1, -reach : reach + 1]
        self._dx, self._dy = dx.ravel(), dy.ravel()

    def _paint(self, frame: np.ndarray, centres: np.ndarray, alpha: np.ndarray, rgb) -> None:
        """Discs at centres (m, 2) px with opacity alpha (m,), the strongest cover per pixel wins."""
        h, w = frame.shape[:2]
        reach = self._reach
        near = _drawable(centres)
        if not near.all():  # a diverged run's inf, nan or far-off states: nothing to paint there
            centres, alpha = centres[near], np.asarray(alpha)[near]
            if not len(centres):
                return
        x0, y0 = (max(int(v) - reach, 0) for v in np.floor(centres.min(axis=0)))
        x1, y1 = (int(v) + reach + 1 for v in np.floor(centres.max(axis=0)))
        x1, y1 = min(x1, w), min(y1, h)
        if x0 >= x1 or y0 >= y1:
            return
        cx = np.floor(centres[:, :1]).astype(np.intp) + self._dx
        cy = np.floor(centres[:, 1:]).astype(np.intp) + self._dy
        dist = np.hypot(cx + 0.5 - centres[:, :1], cy + 0.5 - centres[:, 1:])
        cover = np.clip(self.radius + 0.5 - dist, 0.0, 1.0) * alpha[:, None]
        keep = (cover > 0.0) & (cx >= x0) & (cx < x1) & (cy >= y0) & (cy < y1)
        best = np.zeros((y1 - y0, x1 - x0))  # the stroke's bounding box only
        np.maximum.at(best, (cy[keep] - y0, cx[keep] - x0), cover[keep])
        mask = best > 0.0
        region = frame[y0:y1, x0:x1]
        old = region[mask].astype(np.float32)
        a = best[mask][:, None]
        region[mask] = (old + (np.asarray(rgb, dtype=np.float32) * 255.0 - old) * a + 0.5).astype(np.uint8)

    def polyline(self, frame: np.ndarray, points: np.ndarray, rgb, alpha: np.ndarray) -> None:
        """A stroke through points (n, 2) px; segment j with opacity alpha[j]. A segment with an
        end that is not finite or lies FAR_PX away (a diverged run's state) is left out."""
        alpha = np.asarray(alpha, dtype=float)
        near = _drawable(points)
        good = np.flatnonzero(near[:-1] & near[1:])  # the segments whose both ends are drawable
        if not len(good):
            return
        start, seg = points[good], points[good + 1] - points[good]
        steps = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / 0.8).astype(int))
        which = np.repeat(np.arange(len(seg)), steps)
        frac = (np.arange(len(which)) - np.repeat(np.cumsum(steps) - steps, steps)) / steps[which]
        centres = start[which] + seg[which] * frac[:, None]
        centres = np.vstack([centres, points[good[-1] + 1 : good[-1] + 2]])
        ends = alpha[good]
        self._paint(frame, centres, np.append(ends[which], alpha[-1] if near.all() else ends[-1]), rgb)

    def dot(self, frame: np.ndarray, centre: np.ndarray, rgb) -> None:
        """A filled disc at centre (2,) px."""
        self._paint(frame, np.asarray(centre, dtype=float)[None, :], np.ones(1), rgb)


class _Replay:
    """One run replayed: its model (camera framing the workspace, table painted with the
    reference paths), MjData, off-screen renderer, trails, markers, text, legend, panel and strip.

    strip: the error strip under the scene (a video of several runs): the scene then takes the
    top of the tile's height and the strip the rest (strip_height). ylim: the y range (rad) of
    the panel and strip, shared across the runs of a comparison; None: the run's own.
    """

    def __init__(
        self,
        result,
        settings: VideoSettings,
        t_end: float,
        *,
        strip: bool = False,
        ylim: tuple[float, float] | None = None,
    ) -> None:
        import mujoco

        from ..loop.plants import scenario_spec
        from ..robot.model import Indices

        self.result, self.settings, self.mj = result, settings, mujoco
        scenario = result.scenario
        log = result.log
        self.t, self.q, self.payload = log["t"], log["q"], log["payload"]
        self.tips, self.e, self.phase = log["tips"], log["e"], log["phase"]
        self.scenario = scenario
        self.t_last = float(self.t[-1])

        # The model rendered is the run's, with its table extended to the frame's edges and the
        # reference paths painted on it (a texture: nothing to draw per frame).
        spec = scenario_spec(scenario)
        model = spec.compile()
        cameras = [model.camera(i).name for i in range(model.ncam)]
        camera = AUTO_CAMERAS[scenario.grasp.model] if settings.camera == "auto" else settings.camera
        if camera not in cameras:
            names = ", ".join(cameras) or "none"
            raise RenderError(f"--camera: unknown camera {camera!r} (the model has: {names}, or auto)")
        w, tile_h = settings.size
        self.strip_h = strip_height(tile_h) if strip else 0
        h = tile_h - self.strip_h  # the scene's height
        self.camera = model.camera(camera).id
        drop = result.metrics.get("drop_time") if result.metrics.get("payload_dropped") else None
        self.drop_time = None if drop is None else float(drop)
        if frame_camera(model, result, self.camera, (w, h)):  # the workspace fills the frame
            spec.camera(camera).pos = model.cam_pos[self.camera].tolist()
            spec.camera(camera).fovy = float(model.cam_fovy[self.camera])
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        self.paths = _reference_paths(scenario)
        _paint_table(spec, model, data, self.camera, (w, h), self.paths, settings.shadows)
        model = spec.compile()
        self.model = model
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), w)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), h)
        model.vis.quality.offsamples = settings.multisamples
        self.data = mujoco.MjData(model)
        self.ix = Indices(model, scenario.robot.robot)
        self.held = contact_pose(model, log)  # the contact grasp's payload height and tilt
        label = f"{result.controller} on {result.plant}"
        self.label = label if len(label) <= 40 else label[:37] + "..."
        ended = f"phase: {result.status} at {self.t_last:.3f} s" if result.status != "ok" else ""
        dropped = "payload dropped at t = 0.000 s" if self.drop_time is not None else ""
        self.text = _TextBox(h, max(22, len(self.label), len(ended), len(dropped)))
        obstacle = model.geom("obstacle")
        material = model.geom_matid[obstacle.id]
        rgb = (model.mat_rgba[material] if material >= 0 else model.geom_rgba[obstacle.id])[:3]
        # The obstacle is the model's geom, whose radius load_spec set from the scenario's task.
        legend = _Legend(w, h, rgb, float(model.geom_size[obstacle.id][0]))
        self.legend = legend if legend.fits else None
        self.frame = np.empty((h, w, 3), dtype=np.uint8)
        self.panel = None
        if settings.panel:
            self.panel = _ErrorPanel(self.t, self.e, settings.panel_width, tile_h, t_end, ylim=ylim)
        self.strip = None
        if self.strip_h:
            self.strip = _ErrorPanel(
                self.t, self.e, w, self.strip_h, t_end, ylim=ylim, strip=True, scale_height=tile_h
            )
        self._trail_alpha = np.linspace(0.05, 1.0, TRAIL_SEGMENTS)
        self.size = (w, h)
        px_per_m = pixels_per_metre(model, data, self.camera, self.size, _TRAIL_Z)  # same camera
        self.brush = _Brush(max(1.0, _TRAIL_WIDTH * px_per_m))
        self.weld_brush = _Brush(max(2.0, _WELD_RADIUS * px_per_m))
        self.view = _Offscreen(model, self.camera, w, h, shadows=settings.shadows)  # last: close() frees it

    def close(self) -> None:
        self.view.close()

    def _decorate(self, k: int, t: float, frame: np.ndarray) -> None:
        """Fading tip trails and weld markers for log sample k, into frame (bottom row first).

        Drawn on the rendered frame at their projected positions (they lie above everything
        else in the scene, so nothing would hide them): on llvmpipe this costs a fraction of
        drawing them as scene geoms (each geom is a draw call of tens of microseconds).
        """
        cam = self.camera
        lo = int(np.searchsorted(self.t, self.t[k] - TRAIL_S))
        if k > lo:
            idx = np.unique(np.linspace(lo, k, TRAIL_SEGMENTS + 1).round().astype(int))
            alpha = self._trail_alpha[-(len(idx) - 1) :]
            for arm in range(2):
                world = np.column_stack([self.tips[idx, arm], np.full(len(idx), _TRAIL_Z)])
                self.brush.polyline(
                    frame, project(self.model, self.data, cam, world, self.size), _TRAIL_RGB[arm], alpha
                )
        if grasp_state(self.result, t) == "grasped":  # the markers go with a dropped payload
            world = self.data.site_xpos[self.ix.tip_sites].copy()
            world[:, 2] = _TRAIL_Z
            for px in project(self.model, self.data, cam, world, self.size):
                self.weld_brush.dot(frame, px, _WELD_RGB)

    def render(self, t: float, out: np.ndarray) -> None:
        """The tile (scene, then panel) at run time t (s) into out (H, tile_width, 3), bottom row
        first (as OpenGL reads it; the encoder flips it)."""
        mj = self.mj
        k = int(nearest_samples(self.t, np.array([t]))[0])
        self.data.qpos[self.ix.arm_qpos] = self.q[k]
        self.data.qpos[self.ix.payload_qpos] = self.payload[k]
        if self.held is not None:
            self.data.qpos[self.held[0] : self.held[0] + 3] = self.held[1][k]
        mj.mj_kinematics(self.model, self.data)
        mj.mj_camlight(self.model, self.data)
        self.view.update(self.data)
        state = phase_label(self.result, int(self.phase[k]), t)
        if t > self.t_last + 1e-9 and self.result.status != "ok":
            state = f"{self.result.status} at {self.t_last:.3f} s"
        speed = f" (x{self.settings.speed:g})" if self.settings.speed != 1 else ""
        lines = (
            f"t = {t:.3f} s{speed}",
            f"phase: {state}",
            self.label,
            f"max|e| = {float(np.abs(self.e[k]).max()):.2e} rad",
        )
        if self.drop_time is not None and t >= self.drop_time:
            lines += (f"payload dropped at t = {self.drop_time:.3f} s",)
        w = self.settings.size[0]
        scene = out[self.strip_h :, :w]  # the top of the picture (bottom row first)
        direct = scene.flags.c_contiguous
        target = scene if direct else self.frame
        self.view.draw(target)
        self._decorate(k, t, target)
        self.text.blend(target, lines)
        if self.legend is not None:
            self.legend.blend(target)
        if not direct:
            scene[:] = target
        if self.panel is not None:
            self.panel.draw(out[:, w:], t)
        if self.strip is not None:
            self.strip.draw(out[: self.strip_h, :w], t)


class _Offscreen:
    """MuJoCo's off-screen renderer, used directly (mujoco.Renderer does the same, plus a flip).

    The frame is read back bottom row first and left so: the encoder flips it (ffmpeg's vflip
    only changes a stride), which saves two copies of every frame.
    """

    def __init__(self, model, camera: int, width: int, height: int, *, shadows: bool) -> None:
        import mujoco

        self.mj, self.model = mujoco, model
        self.gl = None
        self.context = None
        try:
            self.gl = mujoco.GLContext(width, height)
            self.gl.make_current()
            self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        except (ImportError, RuntimeError, OSError, AttributeError, ValueError, mujoco.FatalError) as exc:
            self.close()
            raise RenderError(
                f"cannot create a {width}x{height} off-screen OpenGL context with "
                f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({' '.join(str(exc).split())[:160]}); "
                f"{_gl.install_hint()}"
            ) from None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + 1000)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = camera
        self.rect = mujoco.MjrRect(0, 0, width, height)

    def update(self, data) -> None:
        """The scene of data's state (geoms of the model; user geoms may follow)."""
        mj = self.mj
        everything = mj.mjtCatBit.mjCAT_ALL
        mj.mjv_updateScene(self.model, data, self.option, None, self.camera, everything, self.scene)

    def draw(self, out: np.ndarray) -> None:
        """Render the scene into out (H, W, 3) uint8, bottom row first."""
        mj = self.mj
        self.gl.make_current()
        mj.mjr_render(self.rect, self.scene, self.context)
        mj.mjr_readPixels(out, None, self.rect, self.context)

    def close(self) -> None:
        if self.context is not None and self.gl is not None:
            with self.gl.as_current():
                self.context.free()
        self.context = None
        if self.gl is not None:
            self.gl.free()
        self.gl = None


# ----------------------------------------------------------------------------- encoding


def _ffmpeg_cmd() -> list[str]:
    import imageio_ffmpeg

    return [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-hide_banner", "-loglevel", "error"]


def _raw_input(width: int, height: int, rate) -> list[str]:
    """ffmpeg's command up to its first input: raw RGB frames of that size on stdin."""
    return [
        *_ffmpeg_cmd(),
        "-f",
        "rawvideo",
        "-pix_fmt",
        "rgb24",
        "-s",
        f"{width}x{height}",
        "-r",
        str(rate),
        "-i",
        "-",
    ]


def _run_ffmpeg(cmd: list[str], stdin: bytes | None = None) -> None:
    """Run ffmpeg to the end; RenderError with its last line when it fails."""
    try:
        done = subprocess.run(cmd, input=stdin, capture_output=True)
    except OSError as exc:
        raise RenderError(f"cannot start ffmpeg ({exc.strerror or exc})") from None
    if done.returncode != 0:
        lines = [ln.strip() for ln in done.stderr.decode(errors="replace").splitlines() if ln.strip()]
        raise RenderError(f"ffmpeg failed: {lines[-1][:200] if lines else f'exit status {done.returncode}'}")


def _gif_palette(frames: Sequence[np.ndarray], path: Path) -> Path:
    """A PNG palette (256 colours) of frames (H, W, 3) uint8, at path."""
    h, w = frames[0].shape[:2]
    cmd = [*_raw_input(w, h, 1), "-vf", _GIF_PALETTEGEN, "-frames:v", "1", "-update", "1", str(path)]
    _run_ffmpeg(cmd, b"".join(np.ascontiguousarray(f).tobytes() for f in frames))
    return path


_FIT_INFIX = ".fit"  # _fit_gif's trial beside the GIF: .NAME.fit.gif


def _fit_gif(path: Path, palette: Path, fps: float, max_mb: float, stats: dict | None) -> None:
    """Re-encode the GIF at path in place at lower frame rates until it takes at most max_mb
    (10^6 bytes): each try keeps every k-th frame in time (GIF delays are whole centiseconds, so
    the rates tried are 100 / k fps), k chosen from the size measured; the colours are the
    palette's already, so nothing is dithered again. RenderError when it does not fit at
    GIF_MIN_FPS."""
    budget = max_mb * 1e6
    size = path.stat().st_size
    rate = fps
    trial = path.with_name(path.stem + _FIT_INFIX + path.suffix)
    try:
        slowest = math.floor(100.0 / GIF_MIN_FPS)  # cs: the longest delay tried
        while size > budget:
            if 100.0 / rate >= slowest:
                raise RenderError(
                    f"--max-mb {max_mb:g}: the GIF takes {size / 1e6:.3g} MB even at {rate:.3g} fps (the "
                    "lowest rate --max-mb tries); give a smaller --size, a larger --speed or --max-mb"
                )
            wanted = math.ceil(100.0 / (rate * budget / size * _GIF_FIT))
            cs = min(max(wanted, math.floor(100.0 / rate) + 1), slowest)
            rate = 100.0 / cs
            filters = f"[0:v]fps=100/{cs}[v];[v][1:v]paletteuse=dither=none:diff_mode=rectangle"
            cmd = [*_ffmpeg_cmd(), "-i", str(path), "-i", str(palette), "-filter_complex", filters]
            _run_ffmpeg([*cmd, "-c:v", "gif", "-an", str(trial)])
            size = trial.stat().st_size
        if rate != fps:
            os.replace(trial, path)
    finally:
        trial.unlink(missing_ok=True)
    if stats is not None:
        stats["gif_fps"] = rate


class _Writer:
    """Frames (H, W, 3) uint8, bottom row first, piped to ffmpeg (imageio-ffmpeg's bundled binary)
    from a pool of reused buffers by a writer thread, so that encoding overlaps rendering."""

    def __init__(self, path: Path, width: int, height: int, fps: float, palette: Path | None = None) -> None:
        if path.suffix.lower() == ".gif":  # palette: a PNG of the GIF's colours (_gif_palette)
            filters = "[0:v]vflip[v];[v][1:v]" + _GIF_FILTER
            codec = ["-i", str(palette), "-filter_complex", filters, "-c:v", "gif"]
        else:
            codec = ["-vf", "vflip", "-c:v", "libx264", "-pix_fmt", "yuv420p", *_X264_PARAMS]
        rate = Fraction(fps).limit_denominator(1001)
        cmd = [*_raw_input(width, height, rate), *codec, "-an", str(path)]
        self._log = tempfile.TemporaryFile()
        try:
            self._proc = subprocess.Popen(
                cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._log
            )
        except OSError as exc:
            self._log.close()
            raise RenderError(f"cannot start ffmpeg ({exc.strerror or exc})") from None
        if hasattr(os, "setpriority"):
            # The encoder only takes the CPU the renderer leaves: a rasteriser thread of llvmpipe
            # that loses its core stalls the whole frame.
            try:
                os.setpriority(os.PRIO_PROCESS, self._proc.pid, _ENCODER_NICENESS)
            except OSError:
                pass
        self._free: queue.Queue[np.ndarray] = queue.Queue()
        self._full: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=_WRITER_DEPTH)
        for _ in range(_WRITER_DEPTH + 2):
            self._free.put(np.empty((height, width, 3), dtype=np.uint8))
        self.error: BaseException | None = None
        self.frames = 0
        self._thread = threading.Thread(target=self._loop, name="dar-video-writer", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            buf = self._full.get()
            if buf is None:
                return
            if self.error is None:
                try:
                    self._proc.stdin.write(memoryview(buf).cast("B"))
                    self.frames += 1
                except Exception as exc:  # noqa: BLE001 - any failure must reach the main thread
                    self.error = exc
            self._free.put(buf)

    def _ffmpeg_says(self) -> str:
        self._log.seek(0)
        lines = [ln.strip() for ln in self._log.read().decode(errors="replace").splitlines() if ln.strip()]
        return lines[-1][:200] if lines else f"exit status {self._proc.returncode}"

    def _check(self) -> None:
        if self.error is not None:
            self._proc.poll()
            raise RenderError(f"ffmpeg failed: {self._ffmpeg_says()}")

    def buffer(self) -> np.ndarray:
        """A free frame buffer to fill."""
        self._check()
        return self._free.get()

    def submit(self, buf: np.ndarray) -> None:
        """Queue a filled buffer for encoding (blocks while the encoder is behind)."""
        self._full.put(buf)

    def close(self) -> None:
        """Encode what is queued and finish the file; RenderError when ffmpeg failed."""
        self._full.put(None)
        self._thread.join()
        try:
            self._proc.stdin.close()
        except OSError as exc:
            self.error = self.error or exc
        if self._proc.wait() != 0 and self.error is None:
            self.error = RuntimeError("ffmpeg")
        try:
            self._check()
        finally:
            self._log.close()

    def abort(self) -> None:
        """Stop ffmpeg without finishing the file (the caller deletes it)."""
        self.error = self.error or RuntimeError("aborted")
        self._proc.kill()
        self._full.put(None)
        self._thread.join()
        self._proc.wait()
        self._log.close()


# ----------------------------------------------------------------------------- public API


def _in_process(gl: str) -> bool:
    """Select the backend; False when mujoco is already imported with another one."""
    try:
        _gl.select_backend(gl)
    except _gl.GLMismatchError:
        return False
    return True


def _check_max_mb(max_mb, gif: bool) -> float | None:
    """--max-mb as a number (MB), or None; RenderError for a bad one or a video that is not a GIF."""
    if max_mb is None:
        return None
    if not gif:
        raise RenderError(
            "--max-mb: for a .gif FILE only (an MP4's size follows from --size, --fps and --speed)"
        )
    try:
        value = float(max_mb)
    except (TypeError, ValueError):
        raise RenderError(f"--max-mb: expected a number of MB, got {max_mb!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise RenderError(f"--max-mb: must be > 0, got {max_mb!r}")
    return value


def _subprocess_render(
    run_dirs: Sequence[Path], out: Path, s: VideoSettings, gl: str, on_start, max_mb: float | None
) -> Path:
    """The same video by `python -m dar_mujoco render` in a fresh process (its own MUJOCO_GL)."""
    args = [sys.executable, "-m", "dar_mujoco", "render", *map(str, run_dirs), "--out", str(out)]
    args += ["--fps", repr(s.fps), "--size", f"{s.size[0]}x{s.size[1]}", "--speed", repr(s.speed)]
    args += ["--camera", s.camera, "--gl", gl, "--msaa", str(s.multisamples)]
    args += ["--panel"] * s.panel + ["--shadows"] * s.shadows
    args += [] if max_mb is None else ["--max-mb", repr(max_mb)]
    env = dict(os.environ)
    env.pop("MUJOCO_GL", None)
    if env.get("PYOPENGL_PLATFORM", "").lower() == (_gl.imported_backend() or ""):
        env.pop("PYOPENGL_PLATFORM")  # set by mujoco's own import here, not by the user
    package_root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH", "")) if p)
    done = subprocess.run(args, env=env, capture_output=True, text=True)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    if done.returncode != 0:
        last = lines[-1] if lines else f"exit status {done.returncode}"
        raise RenderError(last.removeprefix("dar: error: "))
    for line in lines:
        said = line.startswith("dar: rendering with ") and len(line.split()) > 3
        if said and on_start is not None:
            on_start(line.split()[3].lower())
        else:
            print(line, file=sys.stderr)
    return out


def _open_replays(results, s: VideoSettings, t_end: float, replays: list) -> list:
    """A _Replay per run, appended to replays (so that the caller closes what was opened). With
    several runs the panels and strips share one error range, and each scene has the error
    strip under it unless the panel is beside it."""
    several = len(results) > 1
    ylim = error_range([r.log["e"] for r in results]) if several else None
    for r in results:
        replays.append(_Replay(r, s, t_end, strip=several and not s.panel, ylim=ylim))
    return replays


def _render_row(replays: Sequence[_Replay], t: float, buf: np.ndarray, tile_width: int) -> None:
    """The tiles of every run at run time t (s), side by side, into buf (bottom row first)."""
    for j, rep in enumerate(replays):
        rep.render(t, buf[:, j * tile_width : (j + 1) * tile_width])


def render_compare(
    run_dirs: Sequence[Path | str],
    out: Path | str | None = None,
    *,
    gl: str = "auto",
    stats: dict | None = None,
    on_start: Callable[[str], None] | None = None,
    max_mb: float | None = None,
    **video,
) -> Path:
    """One video of several runs side by side (each tile `size`), on one clock; returns its path.

    run_dirs: run directories, or a `dar compare` directory (its runs, in order). A run that
    ended early holds its last frame, marked with its status. out: .mp4 or .gif (default:
    compare.mp4 in a compare directory, video.mp4 in a run directory). stats: a dict to fill
    with "frames", "backend", "setup_s" (loading, models, renderers) and "frames_s" (the frame
    loop, encoding included, s). on_start: called with the backend's name ("egl", "osmesa")
    once the runs are read and rendering starts. max_mb: a GIF's size budget, MB (10^6 bytes):
    a GIF over it is re-encoded at lower frame rates until it fits (stats gets "gif_fps", the
    rate it plays at). Raises RenderError (or RunDirError, GLError:
    all DarError) with a one-line message. video: any field of VideoSettings (fps, size, speed,
    camera, panel, shadows, multisamples), its default where not given.
    """
    s = video_settings(video)
    dirs = expand_run_dirs(run_dirs)
    out = _check_output(Path(out) if out is not None else default_output(run_dirs))
    gif = out.suffix.lower() == ".gif"
    max_mb = _check_max_mb(max_mb, gif)
    if not _in_process(gl):
        return _subprocess_render(dirs, out, s, gl, on_start, max_mb)  # stats stay unfilled
    start = time.perf_counter()
    results = [_load_log(d) for d in dirs]
    t0 = min(float(r.log["t"][0]) for r in results)
    t_end = max(float(r.log["t"][-1]) for r in results)
    times = frame_times(np.array([t0, t_end]), s.fps, s.speed)
    replays: list[_Replay] = []
    tmp: Path | None = None
    writer: _Writer | None = None
    scratch = tempfile.TemporaryDirectory(prefix="dar-video-") if gif else None
    try:
        _open_replays(results, s, t_end, replays)
        # A hidden name beside the target, ending like it (ffmpeg picks the format by suffix).
        tag = f"{os.getpid()}.{secrets.token_hex(4)}{out.suffix}"
        tmp = out.with_name(hidden_prefix(out.stem, len(os.fsencode(tag)) + len(_FIT_INFIX)) + tag)
        tw = s.tile_width
        size = (tw * len(replays), s.size[1])
        palette = None
        if scratch is not None:
            samples = []
            for i in np.unique(np.linspace(0, len(times) - 1, GIF_PALETTE_FRAMES).round().astype(int)):
                samples.append(np.empty((size[1], size[0], 3), dtype=np.uint8))
                _render_row(replays, float(times[i]), samples[-1], tw)
            palette = _gif_palette(samples, Path(scratch.name) / "palette.png")
            del samples
        writer = _Writer(tmp, *size, s.fps, palette)
        if on_start is not None:
            on_start(_gl.chosen_backend() or gl)
        loop = time.perf_counter()
        for t in times:
            buf = writer.buffer()
            _render_row(replays, float(t), buf, tw)
            writer.submit(buf)
        writer.close()
        writer = None
        if max_mb is not None:
            _fit_gif(tmp, palette, s.fps, max_mb, stats)
        done = time.perf_counter()
        os.replace(tmp, out)
        tmp = None
        if stats is not None:
            stats.update(
                frames=len(times), backend=_gl.chosen_backend(), setup_s=loop - start, frames_s=done - loop
            )
    except OSError as exc:
        raise RenderError(f"{out}: cannot write the video ({exc.strerror or exc})") from None
    finally:
        if writer is not None:
            writer.abort()
        if tmp is not None:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:  # a file system that refuses even that (read-only) holds no temporary
                pass
        if scratch is not None:
            scratch.cleanup()
        for rep in replays:
            rep.close()
    return out


def render_run(
    run_dir: Path | str,
    out: Path | str | None = None,
    *,
    gl: str = "auto",
    stats: dict | None = None,
    on_start: Callable[[str], None] | None = None,
    max_mb: float | None = None,
    **video,
) -> Path:
    """The video of one run directory (default RUN_DIR/video.mp4; .gif for a GIF); returns its path.

    gl: "auto", "egl" or "osmesa"; video: any field of VideoSettings (fps: frames per video
    second; size: (width, height) px or "WxH"; speed: run seconds per video second, 0.5 = slow
    motion; camera: a camera of the model; panel: the joint-error plot beside the scene;
    shadows, multisamples: quality, defaults chosen for software rendering); max_mb: a GIF's
    size budget (render_compare). Raises a DarError with a one-line message.
    """
    return render_compare([run_dir], out, gl=gl, stats=stats, on_start=on_start, max_mb=max_mb, **video)


def open_replay(result, t_end: float | None = None, **video) -> _Replay:
    """The renderer of one run (a RunResult, or an object with its scenario, controller, plant,
    status, metrics and log fields), for frames of its state at any time: `replay.render(t, out)`
    into out (H, W, 3) bottom row first; `replay.close()` frees it. Its log arrays (t, q, payload,
    tips, e, phase) may be replaced between frames (the Gymnasium environment draws its live
    state so). Needs mujoco imported with an off-screen backend (tools.gl)."""
    t_log = result.log["t"]
    return _Replay(result, video_settings(video), float(t_log[-1]) if t_end is None else t_end)


def render_still(
    run_dir: Path | str | Sequence[Path | str],
    t: float,
    out: Path | str | None = None,
    *,
    gl: str = "auto",
    **video,
) -> np.ndarray:
    """The frame (H, W, 3) uint8 of a run at run time t (s), as a video would show it; a PNG too
    when `out` is given (video: fields of VideoSettings, as render_run). run_dir: a run
    directory, or several (or a compare directory): the frame of their tiled video, as
    render_compare makes it. Needs mujoco importable with the chosen backend in this process."""
    s = video_settings(video)
    many = not isinstance(run_dir, (str, Path))
    dirs = expand_run_dirs(run_dir if many else [run_dir])
    _gl.select_backend(gl)
    results = [_load_log(d) for d in dirs]
    replays: list[_Replay] = []
    try:
        _open_replays(results, s, max(float(r.log["t"][-1]) for r in results), replays)
        bottom_up = np.empty((s.size[1], s.tile_width * len(replays), 3), dtype=np.uint8)
        _render_row(replays, float(t), bottom_up, s.tile_width)
    finally:
        for rep in replays:
            rep.close()
    frame = np.ascontiguousarray(bottom_up[::-1])
    if out is not None:
        from PIL import Image

        out = Path(out)
        try:
            with atomic(out) as tmp:
                Image.fromarray(frame).save(tmp, format="PNG", optimize=True)
        except OSError as exc:
            raise RenderError(f"{out}: cannot write the image ({exc.strerror or exc})") from None
    return frame

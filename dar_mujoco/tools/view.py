"""A web viewer of runs: the MJCF scene replaying a run's log in the browser, live or exported.

`serve(run_dirs)` (`dar view RUN_DIR ...`) starts a viser server on 127.0.0.1 (unless told
otherwise) that shows each run as the video does (dar_mujoco.tools.render): the run's model
posed from the logged `q` and `payload` (the obstacle at the scenario's radius), the reference
paths, the tip trails of the last render.TRAIL_S seconds, a marker on each grasp point while the
welds are on, and beside it a panel of the joint errors |e_i| (log scale) and the grasp margin
mu / mu_required with a cursor at the current time. Several runs stand side by side, each in
its colour (figures.run_colours), the panels on one error range (render.error_range). The GUI
has play / pause, a speed and a time slider whose step is the finest logged interval, so any
logged step can be reached.

`export(run_dirs, out)` (`dar view RUN_DIR --export DIR`) records the same scene, posed at
EXPORT_FPS frames per run second, with viser's scene serializer into DIR/recording.viser, beside
viser's built client page (one self-contained HTML file: no request leaves the machine), so any
static file server plays it; viser's playback bar gives play / pause, speed and the time slider.
The folder is written as a hidden temporary folder and renamed into place.

The MuJoCo geometry comes from mjviser's conversions (a trimesh per body from the model's
geoms, colours and meshes); the scene, its updates and the recording are viser's own API, so
that each run has its own scene subtree and several runs sit side by side.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..errors import DarError
from ..files import atomic, long_name
from ..loop.results import expand_run_dirs

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
EXPORT_FPS = 30.0  # frames recorded per run second in an export (the slider's step there)
LIVE_FPS = 30.0  # the live viewer's updates per wall-clock second while playing
SPEEDS = ("0.1", "0.25", "0.5", "1", "2", "4")  # run seconds per wall-clock second
RUN_GAP = 0.3  # m between the workspaces of runs side by side
PANEL_PX = (960, 600)  # width, height of the error and grasp-margin panel's image
MARGIN_CLIP = 3.0  # the grasp-margin axis' upper edge (mu / mu_required; 1 is the cone)
PATH_Z = 0.002  # m above the table: the reference paths
TRAIL_THICKNESS = 0.008  # m, of the tip trails
PATH_THICKNESS = 0.006  # m, of the reference paths
CURSOR_WIDTH = 0.006  # m, of the panels' time cursor
CURSOR_RGB = (200, 30, 30)  # the panels' time cursor, as the video's
MARKER_RADIUS = 0.018  # m, of the grasp markers
GEOM_GROUPS_SHOWN = 3  # geom groups 0, 1, 2 are drawn (MuJoCo's viewer shows these by default)
TABLE_CELL, TABLE_SECTION = 0.1, 0.5  # m: the table grid's lines
TABLE_RGB = (238, 238, 232)
LABEL_Z = 0.05  # m: a run's label floats this high over its workspace's far edge
LABEL_HEIGHT = 0.025  # of a run's workspace width: the height of its label's text
CAMERA_DISTANCE = 0.7  # of the scene's extent: the camera's height (viser's field of view is wide)
SCREEN_ASPECT = 1.6  # width / height of the browser's view that the camera frames the runs for
EXPORT_PAGE = "viewer.html"  # viser's client page, in an export
EXPORT_RECORDING = "recording.viser"
_INDEX = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<meta http-equiv="refresh" content="0; url={page}?playbackPath={recording}">
<script>location.replace("{page}?playbackPath={recording}" + location.hash);</script>
</head><body><a href="{page}?playbackPath={recording}">{title}</a></body></html>
"""


def index_page(title: str) -> str:
    """An export's index.html: the runs' title (from their names: escaped, so that a scenario's
    or controller's name cannot put markup or a script into a page meant to be published) and
    the player's address."""
    import html

    return _INDEX.format(
        title=html.escape(f"dar view: {title}"), page=EXPORT_PAGE, recording=EXPORT_RECORDING
    )


class ViewError(DarError):
    """Bad viewer settings, an unusable run directory, or an export that could not be written."""


def _viser():
    """viser, or a one-line ViewError saying how to install it."""
    try:
        import mjviser.conversions  # noqa: F401
        import viser
    except ImportError as exc:
        raise ViewError(
            f"dar view needs viser and mjviser ({exc.name} is missing): pip install 'dar-mujoco[view]'"
        ) from None
    import rich

    # viser prints a banner and "Server stopped" through rich's console (nothing else in dar uses
    # it); dar view says in its own one line where to point a browser.
    rich.get_console().quiet = True
    return viser


def client_page() -> Path:
    """viser's built client: one HTML file holding the whole web page (scripts, styles, fonts)."""
    import viser

    return Path(viser.__file__).parent / "client" / "build" / "index.html"


def _rgb255(colour) -> tuple[int, int, int]:
    from matplotlib.colors import to_rgb

    return tuple(int(round(255 * c)) for c in to_rgb(colour))


def grasp_margin(result) -> np.ndarray:
    """mu / mu_required of each grasp at each logged step (n, 2), nan before the grasp; 0 where
    the squeeze pulls: analytic.friction_margin of the logged grasp forces and, for the contact
    grasp, of the pads' measured vertical loads (what mu_required is computed from)."""
    from ..robot import analytic

    log = result.log
    if "grasp_force" not in log:  # a log of an older version: no margin to show
        return np.full((len(log["t"]), 2), np.nan)
    forces = np.asarray(log["grasp_force"], dtype=float).reshape(-1, 4)
    vertical = np.asarray(log["pad_force"])[..., 2] if "pad_force" in log else None
    margin = analytic.friction_margin(forces, result.scenario.robot, vertical)
    margin[~result.scenario.grasped_at(log["t"])] = np.nan
    return margin


class _Panel:
    """The run's |e_i(t)| (log scale, shared y range) over its grasp margin, as an image, and
    where a time falls on it (fraction of the image's width)."""

    def __init__(self, result, colour, title: str, t_end: float, ylim) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from .render import ERROR_FLOOR

        log = result.log
        t = log["t"]
        w, h = PANEL_PX
        fig = Figure(figsize=(w / 100, h / 100), dpi=100, facecolor="white")
        FigureCanvasAgg(fig)
        top = fig.add_axes((0.11, 0.42, 0.86, 0.5))
        bottom = fig.add_axes((0.11, 0.1, 0.86, 0.24), sharex=top)
        abs_e = np.maximum(np.abs(log["e"]), ERROR_FLOOR)
        for i in range(abs_e.shape[1]):
            top.semilogy(t, abs_e[:, i], lw=1.0, label=f"$|e_{i + 1}|$")
        top.set_ylim(*ylim)
        top.set_ylabel("joint error (rad)")
        top.set_title(title, color=colour, fontsize=12)
        top.legend(loc="upper right", ncol=4, fontsize=9)
        margin = np.clip(grasp_margin(result), 0.0, MARGIN_CLIP)
        for k in range(margin.shape[1]):
            bottom.plot(t, margin[:, k], lw=1.0, label=f"grasp {k + 1}")
        bottom.axhline(1.0, color="k", lw=0.8, ls="--")
        bottom.set_ylim(0.0, MARGIN_CLIP)
        bottom.set_ylabel("grasp margin")
        bottom.set_xlabel("t (s); grasp margin mu / mu_required, 1 = the friction cone")
        bottom.legend(loc="upper right", ncol=2, fontsize=9)
        top.set_xlim(float(t[0]), max(float(t_end), float(t[0]) + 1e-6))
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
        fig.canvas.draw()
        self.image = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
        x0, x1 = top.get_xlim()
        box = top.get_position()
        self._fx, self._t = (box.x0, box.x1), (x0, x1)
        self.rows = (bottom.get_position().y0, top.get_position().y1)  # fractions of the height, from below

    def fraction(self, t: float) -> float:
        """Where time t (s) falls across the image (0 left edge, 1 right edge)."""
        (f0, f1), (t0, t1) = self._fx, self._t
        return f0 + (f1 - f0) * (min(max(t, t0), t1) - t0) / (t1 - t0)


class _RunScene:
    """One run in the viser scene, under /run{i}: its model's bodies (mjviser's meshes), the
    table, reference paths, trails, grasp markers, a label and the panel with its cursor."""

    def __init__(self, server, result, index: int, origin, box, colour, title: str, t_end: float, ylim):
        import mujoco
        from mjviser.conversions import group_geoms_by_visual_compat, is_fixed_body, merge_geoms

        from ..loop.plants import scenario_spec
        from ..robot.model import Indices
        from .render import _TRAIL_Z, TRAIL_S, TRAIL_SEGMENTS, _reference_paths, contact_pose, nearest_samples

        self.mj, self.result, self.scenario = mujoco, result, result.scenario
        self._nearest, self._trail_s, self._segments = nearest_samples, TRAIL_S, TRAIL_SEGMENTS
        self._trail_z = _TRAIL_Z  # m: trails and markers above the links, as in the video
        log = result.log
        self.t, self.q, self.payload, self.tips, self.e = (
            log["t"],
            log["q"],
            log["payload"],
            log["tips"],
            log["e"],
        )
        self.phase = log["phase"]
        s = self.scenario
        self.model = scenario_spec(s).compile()
        self.data = mujoco.MjData(self.model)
        self.ix = Indices(self.model, s.robot.robot)
        self.held = contact_pose(self.model, log)  # the contact grasp's payload height and tilt
        self.server, self.root = server, f"/run{index}"
        self.title, self.k = title, -1
        sc = server.scene
        sc.add_frame(self.root, show_axes=False, position=origin)
        model = self.model
        mujoco.mj_kinematics(model, self.data)
        lo, hi = box
        table = model.geom("table")
        table_z = float(model.geom_pos[table.id][2])
        size = hi - lo
        middle = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, table_z)
        sc.add_grid(
            f"{self.root}/table", float(size[0]), float(size[1]), position=middle, cell_size=TABLE_CELL,
            section_size=TABLE_SECTION, plane_color=TABLE_RGB, plane_opacity=1.0, shadow_opacity=0.0,
        )  # fmt: skip
        # The bodies: one mesh per body and texture group (mjviser), the table plane left out
        # (the grid above stands for it), as mjviser leaves out geoms hidden by alpha or group.
        self.bodies = []
        by_body: dict[int, list[int]] = {}
        for g in range(model.ngeom):
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE or model.geom_rgba[g, 3] == 0:
                continue
            if model.geom_group[g] >= GEOM_GROUPS_SHOWN:
                continue
            by_body.setdefault(int(model.geom_bodyid[g]), []).append(g)
        for body, geoms in by_body.items():
            for j, ids in enumerate(group_geoms_by_visual_compat(model, geoms)):
                name = f"{self.root}/{model.body(body).name or 'world'}/{j}"
                handle = sc.add_mesh_trimesh(
                    name, merge_geoms(model, ids), position=self.data.xpos[body], wxyz=self.data.xquat[body]
                )
                if not is_fixed_body(model, body):
                    self.bodies.append((body, handle))
        rgb = _rgb255(colour)
        for i, (points, rgba, dashed) in enumerate(_reference_paths(s)):
            seg = np.stack([points[:-1], points[1:]], axis=1)[:: 2 if dashed else 1]
            seg = np.concatenate([seg, np.full((*seg.shape[:2], 1), table_z + PATH_Z)], axis=2)
            sc.add_line_segments(
                f"{self.root}/reference/{i}",
                seg,
                tuple(int(255 * c) for c in rgba[:3]),
                thickness=PATH_THICKNESS,
            )
        self._trail = np.zeros((2 * TRAIL_SEGMENTS, 2, 3))
        self.trail = sc.add_line_segments(f"{self.root}/trails", self._trail, rgb, thickness=TRAIL_THICKNESS)
        from .render import _WELD_RGB

        weld = tuple(int(255 * c) for c in _WELD_RGB)
        self.markers = [
            sc.add_icosphere(f"{self.root}/grasp/{k}", MARKER_RADIUS, weld, visible=False) for k in range(2)
        ]
        self.label = sc.add_label(
            f"{self.root}/label", title, position=(lo[0], hi[1], LABEL_Z), anchor="bottom-left",
            font_size_mode="scene", font_scene_height=LABEL_HEIGHT * float(hi[0] - lo[0]),
        )  # fmt: skip
        # The panel: below the workspace, as wide as it, facing up (the camera looks down).
        self.panel = _Panel(result, colour, title, t_end, ylim)
        width = float(size[0])
        height = width * PANEL_PX[1] / PANEL_PX[0]
        self.panel_at = (lo[0], lo[1] - RUN_GAP / 2 - height, table_z + PATH_Z)
        self.panel_size = (width, height)
        centre = (lo[0] + width / 2, self.panel_at[1] + height / 2, self.panel_at[2])
        # viser lays an image's first row along +y: flip it, so that it reads seen from above.
        sc.add_image(
            f"{self.root}/panel", self.panel.image[::-1], width, height, position=centre, format="png"
        )
        f0, f1 = self.panel.rows
        self.cursor_y = self.panel_at[1] + height * (f0 + f1) / 2
        self.cursor = sc.add_box(
            f"{self.root}/cursor", CURSOR_RGB, (CURSOR_WIDTH, height * (f1 - f0), PATH_Z),
            position=(self._cursor_x(float(self.t[0])), self.cursor_y, self.panel_at[2] + PATH_Z),
        )  # fmt: skip

    def _cursor_x(self, t: float) -> float:
        return self.panel_at[0] + self.panel_size[0] * self.panel.fraction(t)

    def show(self, t: float) -> None:
        """Pose the scene at run time t (s): the log sample nearest it."""
        from .render import grasp_state, phase_label

        k = int(self._nearest(self.t, np.array([t]))[0])
        self.cursor.position = (self._cursor_x(t), self.cursor_y, self.panel_at[2] + PATH_Z)
        if k == self.k:
            return
        self.k = k
        mj, model, data = self.mj, self.model, self.data
        data.qpos[self.ix.arm_qpos] = self.q[k]
        data.qpos[self.ix.payload_qpos] = self.payload[k]
        if self.held is not None:
            data.qpos[self.held[0] : self.held[0] + 3] = self.held[1][k]
        mj.mj_kinematics(model, data)
        for body, handle in self.bodies:
            handle.position = data.xpos[body]
            handle.wxyz = data.xquat[body]
        lo = int(np.searchsorted(self.t, self.t[k] - self._trail_s))
        idx = np.linspace(lo, k, self._segments + 1).round().astype(int)
        for arm in range(2):
            pts = self.tips[idx, arm]
            rows = slice(arm * self._segments, (arm + 1) * self._segments)
            self._trail[rows, 0, :2], self._trail[rows, 1, :2] = pts[:-1], pts[1:]
        self._trail[:, :, 2] = self._trail_z
        self.trail.points = self._trail
        grasped = grasp_state(self.result, float(self.t[k])) == "grasped"  # not once dropped
        for marker, site in zip(self.markers, self.ix.tip_sites, strict=True):
            if grasped:
                marker.position = (*data.site_xpos[site][:2], self._trail_z)
            marker.visible = grasped
        state = phase_label(self.result, int(self.phase[k]), float(self.t[k]))
        self.label.text = (
            f"{self.title}   t = {self.t[k]:.3f} s   {state}   "
            f"max|e| = {float(np.abs(self.e[k]).max()):.2e} rad"
        )


class _Scene:
    """Every run's _RunScene side by side along x, and the camera that looks at them all."""

    def __init__(self, server, results) -> None:
        from ..loop.plants import scenario_spec
        from .figures import run_colours, run_labels
        from .render import error_range, workspace_box

        self.t0 = min(float(r.log["t"][0]) for r in results)
        self.t_end = max(float(r.log["t"][-1]) for r in results)
        steps = [np.diff(r.log["t"]) for r in results if len(r.log["t"]) > 1]
        self.step = float(min(s.min() for s in steps)) if steps else 1e-3
        ylim = error_range([r.log["e"] for r in results])
        server.scene.set_up_direction("+z")
        self.runs: list[_RunScene] = []
        x = 0.0
        top = bottom = 0.0
        for i, (r, colour, label) in enumerate(
            zip(results, run_colours(len(results)), run_labels(results), strict=True)
        ):
            s = r.scenario
            box = workspace_box(r, scenario_spec(s).compile())
            lo, hi = box.min(axis=0), box.max(axis=0)
            origin = (x - lo[0], 0.0, 0.0)
            title = f"{label} on {r.plant}"
            self.runs.append(_RunScene(server, r, i, origin, (lo, hi), colour, title, self.t_end, ylim))
            x += float(hi[0] - lo[0]) + RUN_GAP
            top = max(top, float(hi[1]))
            bottom = min(bottom, float(self.runs[-1].panel_at[1]))
        width = x - RUN_GAP
        centre = np.array([width / 2, (top + bottom) / 2, 0.0])
        extent = max(width / SCREEN_ASPECT, top - bottom)
        # The camera a live viewer's browser starts with (viser's player of a recording keeps its own).
        server.initial_camera.look_at = tuple(centre)
        server.initial_camera.position = tuple(
            centre + CAMERA_DISTANCE * extent * np.array([0.0, -1 / 3, 1.0])
        )
        server.initial_camera.up = (0.0, 0.0, 1.0)

    def show(self, t: float) -> None:
        for run in self.runs:
            run.show(t)


def _load(run_dirs: Sequence[Path | str]):
    """The runs of run_dirs (compare directories expanded), each checked fit for replay."""
    from .render import _load_log

    return [_load_log(d) for d in expand_run_dirs(run_dirs)]


def export(run_dirs: Sequence[Path | str], out: Path | str, *, stats: dict | None = None) -> Path:
    """A static folder that plays the runs offline: out/index.html (which opens the player),
    out/viewer.html (viser's client page) and out/recording.viser (the scene at EXPORT_FPS
    frames per run second). Written as a hidden temporary folder beside out and renamed into
    place; an existing out is refused. stats: filled with "frames" and "bytes" (the folder's)."""
    viser = _viser()
    out = Path(out)
    problem = long_name(out)
    if problem:
        raise ViewError(f"--export {out}: cannot write here ({problem})")
    if out.exists() or out.is_symlink():
        raise ViewError(f"--export {out}: already exists (give a new folder)")
    if not out.absolute().parent.is_dir():
        raise ViewError(f"--export {out}: the folder {out.absolute().parent} does not exist")
    results = _load(run_dirs)
    server = viser.ViserServer(host=DEFAULT_HOST, port=0, verbose=False)
    try:
        scene = _Scene(server, results)
        from .render import frame_times

        times = frame_times(np.array([scene.t0, scene.t_end]), EXPORT_FPS, 1.0)
        scene.show(float(times[0]))
        recorder = server.get_scene_serializer()
        for t in times:
            scene.show(float(t))
            recorder.insert_sleep(1.0 / EXPORT_FPS)
        data = recorder.serialize()
    finally:
        server.stop()
    title = " | ".join(r.title for r in scene.runs)
    try:
        with atomic(out) as tmp:
            tmp.mkdir()
            shutil.copyfile(client_page(), tmp / EXPORT_PAGE)
            (tmp / EXPORT_RECORDING).write_bytes(data)
            page = index_page(title)
            (tmp / "index.html").write_text(page, encoding="utf-8")
    except OSError as exc:
        from ..files import cannot_write

        raise ViewError(cannot_write(out, exc)) from None
    if stats is not None:
        stats.update(frames=len(times), bytes=sum(p.stat().st_size for p in out.iterdir()))
    return out


class _Player:
    """The live viewer's controls: play / pause, speed, and the time slider that poses the scene."""

    def __init__(self, server, scene: _Scene) -> None:
        self.scene, self.playing, self._stop = scene, False, threading.Event()
        gui = server.gui
        with gui.add_folder("Playback"):
            self.button = gui.add_button("Play")
            self.speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1")
            self.slider = gui.add_slider(
                "Time (s)", min=scene.t0, max=scene.t_end, step=scene.step, initial_value=scene.t0
            )
        self.slider.on_update(lambda _: scene.show(float(self.slider.value)))
        self.button.on_click(lambda _: self.toggle())
        scene.show(scene.t0)
        self._thread = threading.Thread(target=self._loop, name="dar-view-player", daemon=True)
        self._thread.start()

    def toggle(self) -> None:
        self.playing = not self.playing
        if self.playing and self.slider.value >= self.scene.t_end:
            self.slider.value = self.scene.t0
        self.button.label = "Pause" if self.playing else "Play"

    def _loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(1.0 / LIVE_FPS):
            now = time.monotonic()
            if self.playing:
                t = min(float(self.slider.value) + (now - last) * float(self.speed.value), self.scene.t_end)
                self.slider.value = t
                if t >= self.scene.t_end:
                    self.toggle()
            last = now

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def serve(
    run_dirs: Sequence[Path | str],
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    browser: bool = True,
    on_ready: Callable[[str], None] | None = None,
) -> None:
    """Serve the runs' viewer until Ctrl-C (KeyboardInterrupt) or SIGTERM; on_ready gets the
    address to open once the server listens (default: one line on stderr)."""
    viser = _viser()
    if not (isinstance(port, int) and 0 <= port < 65536):
        raise ViewError(f"--port: expected a port number from 0 (any free one) to 65535, got {port!r}")
    port = _free_port(host, port)
    results = _load(run_dirs)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    player = None
    try:
        scene = _Scene(server, results)
        player = _Player(server, scene)
        shown = DEFAULT_HOST if host in ("0.0.0.0", "") else host  # every interface: this machine too
        url = f"http://{'[' + shown + ']' if ':' in shown else shown}:{server.get_port()}/"
        (on_ready or _say_ready)(url)
        if browser:
            import webbrowser

            webbrowser.open(url)
        while True:
            time.sleep(3600)
    finally:
        if player is not None:
            player.stop()
        server.stop()


def _free_port(host: str, port: int) -> int:
    """The port to serve on: `port`, or where it is taken the next free one above it (viser's
    own search, done here so that it ends: past 65535 viser's thread raised and the viewer hung
    serving nothing); 0 stays 0 (any free one). ViewError where the server cannot listen at
    host at all (viser retries forever on an address that is not this machine's)."""
    import errno
    import socket

    first = port
    while True:
        try:
            family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
            with socket.socket(family, kind, proto) as probe:
                probe.bind(address)
            return port
        except OSError as exc:
            if getattr(exc, "errno", None) != errno.EADDRINUSE:
                why = exc.strerror or str(exc)
                raise ViewError(f"--host {host} --port {first}: cannot listen there ({why})") from None
        if port == 65535:
            raise ViewError(
                f"--port {first}: taken, and no port above it is free; give another --port (0: any free one)"
            )
        port += 1


def _say_ready(url: str) -> None:
    print(f"dar: view: open {url} in a browser (Ctrl-C stops the viewer)", file=sys.stderr, flush=True)


def view_command(folder: Path | str) -> str:
    """The `dar view` command of a run or compare directory, quoted for a shell."""
    import shlex

    return f"dar view {shlex.quote(str(folder))}"


__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "EXPORT_FPS", "ViewError", "export", "serve", "view_command"]

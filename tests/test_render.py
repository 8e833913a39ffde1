"""Off-screen video (dar_mujoco.tools.render, dar_mujoco.tools.gl, `dar render`), on EGL and on OSMesa.

MUJOCO_GL is read once per process, at mujoco's import, and this process imported mujoco in
conftest: every rendering check runs in a fresh subprocess. Pixel checks look at colours in
regions found by projecting the logged state through the camera (its orientation from the
model, its position and fovy as the video frames the run: render.frame_camera), never at
hashes: Mesa builds differ by a pixel.
"""

import colorsys
import json
import math
import subprocess
import sys

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from dar_mujoco.errors import DarError
from dar_mujoco.loop.results import RunResult
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.tools import gl
from dar_mujoco.tools.experiments import write_run
from dar_mujoco.tools.render import (
    FRAME_MARGIN,
    RenderError,
    VideoSettings,
    error_range,
    frame_times,
    grasp_state,
    nearest_samples,
    parse_size,
    phase_label,
    strip_height,
)

BACKENDS = ("egl", "osmesa")
DURATION = 2.5  # s: the reach, the grasp at 2 s and the start of the carry
STILL = (480, 360)  # px
VIDEO = dict(size=(320, 240), fps=20.0, speed=2.0)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A short run of paper-consistent (coarse step: only the log matters here)."""
    scenario = with_overrides(
        load_scenario("paper-consistent"),
        [f"time.duration={DURATION}", "time.timestep=5e-4", "time.control_period=5e-4", "time.log_every=2"],
    )
    result = simulate(scenario, "dsc", "mujoco")
    assert result.status == "ok", result.reason
    folder = tmp_path_factory.mktemp("render") / "run"
    write_run(result, folder, figures=False)
    return folder


# Runs in a subprocess: selects the backend before mujoco is imported, renders, and reports
# what the checks need as JSON (pixels at projected points, frame shapes, files).
PROBE = r"""
import json, math, sys
from pathlib import Path
from dar_mujoco.tools import gl

backend = gl.select_backend(sys.argv[1])
import mujoco
import numpy as np
from dar_mujoco.loop.results import load_run
from dar_mujoco.robot.model import Indices, load_model
from dar_mujoco.tools.render import frame_camera, render_compare, render_run, render_still

run_dir, out = Path(sys.argv[2]), Path(sys.argv[3])
W, H = json.loads(sys.argv[4])
video = json.loads(sys.argv[5])
result = load_run(run_dir)
model = load_model(result.scenario.robot, result.scenario.task)
data = mujoco.MjData(model)
ix = Indices(model)
cam = model.camera("overview").id
assert frame_camera(model, result, cam, (W, H))  # as the video frames the run at this size


def pixel(world):
    # World point -> (row, column) of the picture: the camera looks along its -z axis, with
    # fovy the vertical field of view and square pixels.
    rot = data.cam_xmat[cam].reshape(3, 3)
    x, y, z = (np.asarray(world, dtype=float) - data.cam_xpos[cam]) @ rot
    f = (H / 2) / math.tan(math.radians(model.cam_fovy[cam]) / 2)
    return int(math.floor(H / 2 - f * y / -z)), int(math.floor(W / 2 + f * x / -z))


def rgba(geom):
    mat = model.geom_matid[model.geom(geom).id]
    return (model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[model.geom(geom).id]).tolist()


report = {"backend": backend, "imported": gl.imported_backend(), "stills": {}}
report["rgba"] = {g: rgba(g) for g in ("payload", "arm1_link1", "arm2_link1", "obstacle")}
for t in (0.5, 2.4):
    frame = render_still(run_dir, t, size=(W, H), gl=backend)
    k = int(np.argmin(np.abs(result.log["t"] - t)))
    data.qpos[ix.arm_qpos] = result.log["q"][k]
    data.qpos[ix.payload_qpos] = result.log["payload"][k]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    xp = lambda name: data.xpos[model.body(name).id]
    tip = lambda i: data.site_xpos[ix.tip_sites[i]]
    top = np.array([0.0, 0.0, 0.02])
    points = {
        "payload": xp("payload") + top,
        "arm1_link1": (xp("arm1_link1") + xp("arm1_link2")) / 2 + top,
        "arm1_link2": (xp("arm1_link2") * 0.6 + tip(0) * 0.4) + top,
        "arm2_link1": (xp("arm2_link1") + xp("arm2_link2")) / 2 + top,
        "arm2_link2": (xp("arm2_link2") * 0.6 + tip(1) * 0.4) + top,
        "tip1": tip(0) + [0, 0, 0.025],
        "tip2": tip(1) + [0, 0, 0.025],
        "obstacle": data.geom_xpos[model.geom("obstacle").id] + [0, 0, 0.04],
    }
    for i, p in enumerate([(1.8, -0.3), (-1.8, -0.3), (1.8, 2.0), (0.0, -0.45)]):
        points[f"background{i}"] = np.array([p[0], p[1], -0.08])
    report["stills"][str(t)] = {
        "shape": list(frame.shape),
        "pixels": {name: frame[pixel(p)].tolist() for name, p in points.items()},
    }
plain = render_still(run_dir, 2.4, size=video["size"], gl=backend)
panel = render_still(run_dir, 2.4, size=video["size"], gl=backend, panel=True)
right = panel[:, video["size"][0]:].astype(int)
report["panel"] = {
    "shape": list(panel.shape),
    "scene_diff": float(np.abs(panel[:, : video["size"][0]].astype(int) - plain).mean()),
    "ink": float((right.sum(axis=2) < 600).mean()),
    "cursor": int(((right[:, :, 0] > 150) & (right[:, :, 1] < 90) & (right[:, :, 2] < 90)).sum()),
}
report["mp4"] = str(render_run(run_dir, out / "video.mp4", gl=backend, **video))
tiled = render_compare([run_dir, run_dir], out / "tiled.mp4", gl=backend, size=(160, 120), fps=10)
report["tiled"] = str(tiled)
report["gif"] = str(render_run(run_dir, out / "video.gif", gl=backend, size=(160, 120), fps=10))
report["files"] = sorted(p.name for p in out.iterdir())
print(json.dumps(report))
"""


def hue_sat(rgb) -> tuple[float, float]:
    """Hue (degrees) and saturation (0..1) of an RGB colour (0..255 or 0..1)."""
    rgb = np.asarray(rgb[:3], dtype=float)
    if rgb.max() > 1:
        rgb = rgb / 255
    h, _, s = colorsys.rgb_to_hls(*rgb)
    return 360 * h, s


WELD = (1.0, 0.8, 0.05)


def hue_gap(a, b) -> float:
    """Difference of hue (degrees, 0..180) between two colours."""
    return abs((hue_sat(a)[0] - hue_sat(b)[0] + 180) % 360 - 180)


def same_colour(pixel, rgba, palette=(), tol_deg=30.0) -> bool:
    """The pixel is a saturated colour of rgba's hue, nearer to it than to any colour of the
    palette (lighting changes brightness and saturation, and shifts hue a little)."""
    if hue_sat(pixel)[1] <= 0.25 or hue_gap(pixel, rgba) >= tol_deg:
        return False
    return all(hue_gap(pixel, rgba) < hue_gap(pixel, other) for other in palette if other != rgba)


def decode(path):
    """(meta, frames) of an MP4 through imageio-ffmpeg."""
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(b, dtype=np.uint8).reshape(h, w, 3) for b in reader]
    return meta, frames


@pytest.fixture(scope="module", params=BACKENDS)
def rendered(request, run_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp(f"out-{request.param}")
    args = [request.param, str(run_dir), str(out), json.dumps(STILL), json.dumps(VIDEO)]
    done = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    return request.param, report, out


def test_the_backend_asked_for_is_the_one_used(rendered):
    backend, report, _ = rendered
    assert report["backend"] == backend and report["imported"] == backend


def test_a_frame_shows_arms_and_payload_where_the_log_says(rendered):
    _, report, _ = rendered
    rgba = report["rgba"]
    palette = list(rgba.values())  # the model's colours (lit orange comes near the welds' yellow)
    for t, still in report["stills"].items():
        assert still["shape"] == [STILL[1], STILL[0], 3]
        px = still["pixels"]
        assert same_colour(px["payload"], rgba["payload"], palette), (t, px["payload"])
        for link in ("arm1_link1", "arm1_link2"):
            assert same_colour(px[link], rgba["arm1_link1"], palette), (t, link, px[link])
        for link in ("arm2_link1", "arm2_link2"):
            assert same_colour(px[link], rgba["arm2_link1"], palette), (t, link, px[link])
        assert same_colour(px["obstacle"], rgba["obstacle"], palette), (t, px["obstacle"])
        for name in (k for k in px if k.startswith("background")):
            assert not any(same_colour(px[name], c) for c in rgba.values()), (t, name, px[name])
            assert hue_sat(px[name])[1] < 0.15, (t, name, px[name])


def test_welds_are_drawn_only_while_grasped(rendered):
    _, report, _ = rendered
    palette = [*report["rgba"].values(), WELD]
    before, during = report["stills"]["0.5"]["pixels"], report["stills"]["2.4"]["pixels"]
    for tip in ("tip1", "tip2"):
        assert same_colour(during[tip], WELD, palette), during[tip]
        assert not same_colour(before[tip], WELD), before[tip]


def test_a_video_decodes_with_the_expected_frames_size_and_duration(rendered, run_dir):
    _, report, out = rendered
    t_log = np.load(run_dir / "log.npz")["t"]
    expected = len(frame_times(t_log, VIDEO["fps"], VIDEO["speed"]))
    assert expected == math.floor(t_log[-1] * VIDEO["fps"] / VIDEO["speed"] + 1e-9) + 1
    meta, frames = decode(report["mp4"])
    assert meta["codec"] == "h264" and meta["fps"] == VIDEO["fps"]
    assert meta["size"] == VIDEO["size"] and frames[0].shape == (240, 320, 3)
    assert len(frames) == expected
    assert meta["duration"] == pytest.approx(expected / VIDEO["fps"], abs=1 / VIDEO["fps"])
    # frames differ (the arms move) and are not blank
    assert frames[0].std() > 10 and np.abs(frames[-1].astype(int) - frames[0]).mean() > 0.5
    # written atomically: nothing but the finished videos in the folder
    assert report["files"] == ["tiled.mp4", "video.gif", "video.mp4"]


def test_compare_tiles_runs_side_by_side_and_gif_works(rendered, run_dir):
    _, report, _ = rendered
    t_log = np.load(run_dir / "log.npz")["t"]
    meta, frames = decode(report["tiled"])
    assert meta["size"] == (320, 120) and len(frames) == len(frame_times(t_log, 10, 1))
    left, right = frames[5][:, :160].astype(int), frames[5][:, 160:].astype(int)
    assert np.abs(left - right).mean() < 3  # the same run twice, on one clock
    gif = iio.imread(report["gif"], index=None)
    assert gif.shape[0] == len(frame_times(t_log, 10, 1)) and gif.shape[1:3] == (120, 160)


def test_panel_puts_the_error_plot_beside_the_scene(rendered):
    _, report, _ = rendered
    panel = report["panel"]
    w, h = VIDEO["size"]
    assert panel["shape"] == [h, w + VideoSettings(size=(w, h), panel=True).panel_width, 3]
    assert panel["scene_diff"] < 1.0  # the scene is untouched
    assert panel["ink"] > 0.03  # axes, curves, labels
    assert panel["cursor"] > h // 3  # the red time cursor


# The scene alone (no text, legend or trails: they are drawn over it) at a few times, for each
# camera at two aspect ratios: the bounding box of what is not the table, over those times.
FRAMING = r"""
import json, sys
from pathlib import Path
from dar_mujoco.tools import gl

gl.select_backend(sys.argv[1])
import mujoco
import numpy as np
from dar_mujoco.tools.render import VideoSettings, _load_log, _Replay, pixels_per_metre, project, render_still

result = _load_log(Path(sys.argv[2]))
t_end = float(result.log["t"][-1])


def scene(rep, t):
    w, h = rep.size
    buf = np.empty((h, w, 3), dtype=np.uint8)
    rep.render(t, buf)  # puts the state of t into the scene
    rep.view.draw(buf)  # the scene alone, bottom row first
    return buf[::-1].astype(int)


report = {"boxes": {}}
for camera in ("overview", "oblique"):
    for w, h in json.loads(sys.argv[3]):
        rep = _Replay(result, VideoSettings(size=(w, h), camera=camera), t_end)
        try:
            thing = np.zeros((h, w), dtype=bool)
            for t in np.linspace(0.0, t_end, 6):
                rgb = scene(rep, float(t))
                # the table is a light grey checker; links, paths, payload, obstacle are coloured,
                # bases and joints dark
                thing |= (rgb.max(axis=2) - rgb.min(axis=2) > 40) | (rgb.max(axis=2) < 120)
        finally:
            rep.close()
        rows, cols = np.nonzero(thing)
        box = [cols.min(), rows.min(), cols.max(), rows.max()]
        report["boxes"][f"{camera} {w}x{h}"] = [int(v) for v in box]
# The obstacle, seen from above: its red area against the radius the scenario gives.
rep = _Replay(result, VideoSettings(size=(640, 360)), t_end)
try:
    rgb = scene(rep, 0.5)
    centre = rep.data.geom_xpos[rep.model.geom("obstacle").id]
    px = project(rep.model, rep.data, rep.camera, centre[None] + [0, 0, 0.04], rep.size)[0]
    c, r = int(px[0]), rep.size[1] - 1 - int(px[1])
    window = rgb[r - 20 : r + 21, c - 20 : c + 21]
    red = window[:, :, 0] - window[:, :, 1:].max(axis=2) > 80  # the obstacle's red, lit or shaded
    report["obstacle_px"] = int(red.sum())
    report["px_per_m"] = pixels_per_metre(rep.model, rep.data, rep.camera, rep.size, 0.04)
finally:
    rep.close()
# The legend: the top right corner of a still, beside the bare scene's.
report["legend"] = {}
for w, h in ((640, 480), (320, 240)):
    rep = _Replay(result, VideoSettings(size=(w, h)), t_end)
    try:
        bare = scene(rep, 0.5)
    finally:
        rep.close()
    still = render_still(Path(sys.argv[2]), 0.5, size=(w, h)).astype(int)
    corner = (slice(0, int(0.3 * h)), slice(int(0.7 * w), w))
    report["legend"][f"{w}x{h}"] = {"still": still[corner].tolist(), "bare": bare[corner].tolist()}
print(json.dumps(report))
"""
FRAMING_SIZES = [(320, 180), (180, 320)]


@pytest.fixture(scope="module")
def framing(run_dir):
    args = ["egl", str(run_dir), json.dumps(FRAMING_SIZES)]
    done = subprocess.run([sys.executable, "-c", FRAMING, *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("camera", ["overview", "oblique"])
@pytest.mark.parametrize("size", FRAMING_SIZES)
def test_the_camera_frames_the_workspace_at_any_aspect(framing, camera, size):
    """What is drawn spans most of the frame on its tighter axis and stays clear of the edges."""
    w, h = size
    x0, y0, x1, y1 = framing["boxes"][f"{camera} {w}x{h}"]
    assert x0 >= 2 and y0 >= 2 and x1 <= w - 3 and y1 <= h - 3, (x0, y0, x1, y1)
    assert max((x1 - x0 + 1) / w, (y1 - y0 + 1) / h) > 0.8, (x0, y0, x1, y1)


def test_the_obstacle_is_drawn_at_the_scenario_s_radius(framing, run_dir):
    radius = load_scenario(run_dir / "scenario.toml").task.obstacle_radius
    drawn = math.sqrt(framing["obstacle_px"] / math.pi)  # px, from the red area seen from above
    assert drawn == pytest.approx(radius * framing["px_per_m"], rel=0.25)


def test_a_legend_names_the_drawn_colours_where_it_fits(framing):
    """At 640x480 the top right corner holds each colour drawn over the scene (the reference
    paths, the trails, the grasp markers, the obstacle) that the bare scene's corner lacks; at
    320x240 there is no room and the corner is the scene's."""
    from dar_mujoco.tools import render

    big, small = framing["legend"]["640x480"], framing["legend"]["320x240"]
    colours = [*render._REACH_RGBA, render._CARRY_RGBA, *render._TRAIL_RGB, render._WELD_RGB]

    def has(pixels, rgb):
        pixels = np.asarray(pixels, dtype=float).reshape(-1, 3)
        return bool((np.abs(pixels - 255 * np.asarray(rgb[:3])).max(axis=1) < 25).any())

    for rgb in colours:
        assert has(big["still"], rgb) and not has(big["bare"], rgb), rgb
    assert np.abs(np.array(small["still"]) - np.array(small["bare"])).mean() < 1


# --------------------------------------------------------------------------- without a GL context


@pytest.mark.parametrize("camera", ["overview", "oblique"])
@pytest.mark.parametrize("size", [(1280, 720), (640, 480), (480, 640), (160, 120)])
def test_framed_camera_holds_the_workspace_within_the_margin(run_dir, camera, size):
    import mujoco

    from dar_mujoco.loop.results import load_run
    from dar_mujoco.robot.model import load_model
    from dar_mujoco.tools.render import frame_camera, project, workspace_box

    result = load_run(run_dir)
    model = load_model(result.scenario.robot, result.scenario.task)
    cam = model.camera(camera).id
    before = model.cam_pos[cam].copy()
    assert frame_camera(model, result, cam, size)
    assert not np.allclose(model.cam_pos[cam], before)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    px = project(model, data, cam, workspace_box(result, model), size) / np.array(size)
    lo, hi = px.min(axis=0), px.max(axis=0)
    assert np.all(lo >= FRAME_MARGIN - 1e-9) and np.all(hi <= 1 - FRAME_MARGIN + 1e-9), (lo, hi)
    assert np.max(hi - lo) == pytest.approx(1 - 2 * FRAME_MARGIN)  # the tighter axis is filled
    assert np.allclose((lo + hi)[np.argmax(hi - lo)], 1.0)  # and centred


def test_error_range_is_whole_decades_holding_every_run():
    a = np.array([[1e-6, 3e-5], [2e-4, 0.0]])
    b = np.array([[5e-7, 2e-2], [1e-5, 4e-6]])
    lo, hi = error_range([a, b])
    assert (lo, hi) == (error_range([b, a])) and hi == pytest.approx(0.1)
    assert lo <= 5e-7 * 1.01 and math.log10(lo) == pytest.approx(round(math.log10(lo)))
    assert error_range([np.zeros((3, 4))])[0] > 0  # all zero: still a log range


def test_frame_clock_is_the_logs():
    t_log = np.arange(0, 1.0, 0.001)
    times = frame_times(t_log, 30, 0.5)
    assert times[1] - times[0] == pytest.approx(0.5 / 30) and times[-1] <= t_log[-1] + 1e-12
    idx = nearest_samples(t_log, times)
    assert np.abs(t_log[idx] - times).max() <= 0.0005 + 1e-12


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(size=(321, 240)), "even numbers"),
        (dict(size=(8, 8)), "from 16"),
        (dict(fps=0), "--fps: must be >= 1 and <= 240"),
        (dict(fps=1e-9), "--fps: must be >= 1 and <= 240, got 1e-09"),
        (dict(fps=float("nan")), "--fps"),
        (dict(speed=-1), "--speed: must be > 0"),
        (dict(multisamples=3), "--msaa"),
    ],
)
def test_bad_settings_are_one_line_errors(kwargs, message):
    with pytest.raises(RenderError, match=message) as err:
        VideoSettings(**kwargs)
    assert "\n" not in str(err.value)


def test_parse_size():
    assert parse_size("1280x720") == (1280, 720)
    for bad in ("1280", "x720", "axb", "12x"):
        with pytest.raises(RenderError, match="WIDTHxHEIGHT"):
            parse_size(bad)


def test_gl_refuses_a_backend_once_mujoco_is_imported_with_another():
    assert "mujoco" in sys.modules  # conftest imported it
    current = gl.imported_backend()
    other = next(b for b in BACKENDS if b != current)
    with pytest.raises(gl.GLMismatchError, match="already imported"):
        gl.select_backend(other)
    with pytest.raises(gl.GLError, match="expected one of auto, egl, osmesa"):
        gl.select_backend("vulkan")


def test_gl_names_the_packages_when_no_backend_works(monkeypatch):
    monkeypatch.setattr(gl, "imported_backend", lambda: None)
    monkeypatch.setattr(gl, "probe", lambda backend: f"{backend} library not found")
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    with pytest.raises(gl.GLError) as err:
        gl.select_backend("auto")
    message = str(err.value)
    assert "\n" not in message and isinstance(err.value, DarError)
    for package in ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0", "libosmesa6"):
        assert package in message


def test_render_run_from_a_process_that_imported_mujoco_uses_a_subprocess(run_dir, tmp_path):
    from dar_mujoco.tools.render import render_run

    out = render_run(run_dir, tmp_path / "v.mp4", gl="osmesa", size=(160, 120), fps=10)
    meta, frames = decode(out)
    assert meta["size"] == (160, 120) and len(frames) > 1


# --------------------------------------------------------------------------- the command line


def dar(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "dar_mujoco", *args], capture_output=True, text=True, cwd=cwd
    )


def one_line_error(out, message):
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and "Traceback" not in out.stderr and message in lines[0], out.stderr


def test_render_a_missing_directory(tmp_path):
    one_line_error(dar("render", str(tmp_path / "nope")), "not a run directory")


def test_render_a_corrupt_directory(run_dir, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("scenario.toml", "metrics.json"):
        (bad / name).write_bytes((run_dir / name).read_bytes())
    (bad / "log.npz").write_bytes((run_dir / "log.npz").read_bytes()[:500])  # truncated
    one_line_error(dar("render", str(bad), "--gl", "osmesa"), "corrupt run directory")
    assert sorted(p.name for p in bad.iterdir()) == ["log.npz", "metrics.json", "scenario.toml"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size", "640by480"], "--size: expected WIDTHxHEIGHT"),
        (["--size", "641x480"], "even numbers"),
        (["--fps", "0"], "--fps: must be >= 1 and <= 240, got 0.0"),
        (["--fps", "1e-9"], "--fps: must be >= 1 and <= 240, got 1e-09"),
        (
            ["--speed", "1e-12"],
            "the video would have 7.5e+13 frames (2.499 s of run at --speed 1e-12, --fps 30), more than the "
            "1,000,000 a video may have; raise --speed or lower --fps",
        ),
        (["--speed", "fast"], "invalid float value"),
        (["--gl", "vulkan"], "--gl: expected one of auto, egl, osmesa"),
        (
            ["--camera", "top", "--gl", "osmesa"],
            "unknown camera 'top' (the model has: overview, oblique, or auto)",
        ),
        (["--out", "v.avi"], "expected a file ending in .mp4 or .gif"),
        (["--max-mb", "5"], "--max-mb: for a .gif FILE only"),
        (["--out", "v.gif", "--max-mb", "0"], "--max-mb: must be > 0"),
    ],
)
def test_render_bad_options(run_dir, args, message):
    one_line_error(dar("render", str(run_dir), *args), message)


def test_a_video_of_too_many_frames_is_refused_before_its_times_are_allocated():
    from dar_mujoco.tools.render import MAX_FRAMES

    t_log = np.array([0.0, 7.0])
    assert len(frame_times(t_log, 30, 7.0 * 30 / (MAX_FRAMES - 1))) == MAX_FRAMES  # the most there may be
    for fps, speed, t in ((30, 1e-12, t_log), (30, 1, t_log * 1e12), (30, 1, np.array([0.0, np.inf]))):
        with pytest.raises(RenderError, match="more than the 1,000,000 a video may have"):
            frame_times(t, fps, speed)


def test_render_a_log_on_an_absurd_clock(run_dir, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    for name in ("scenario.toml", "metrics.json"):
        (folder / name).write_bytes((run_dir / name).read_bytes())
    log = dict(np.load(run_dir / "log.npz"))
    np.savez(folder / "log.npz", **{**log, "t": log["t"] * 1e12})
    one_line_error(dar("render", str(folder), "--size", "160x120"), "frames (")
    assert sorted(p.name for p in folder.iterdir()) == ["log.npz", "metrics.json", "scenario.toml"]


def test_run_with_video(tmp_path):
    out = dar(
        "run",
        "paper-consistent",
        "--set",
        "time.duration=0.3",
        "--set",
        "time.timestep=1e-3",
        "--set",
        "time.control_period=1e-3",
        "--out",
        str(tmp_path / "r"),
        "--video",
        "--gl",
        "egl",
    )
    assert out.returncode == 0, out.stderr
    assert "dar: rendering with EGL (--gl egl)" in out.stderr
    meta, frames = decode(tmp_path / "r" / "video.mp4")
    assert meta["size"] == (1280, 720) and len(frames) == 9  # 0.3 s at 30 fps


def test_a_contact_run_s_video_says_when_the_payload_dropped(tmp_path):
    """The printed law drops the payload about 45 ms after the grasp (a free fall of 1 cm); its
    video (the oblique camera by default) says so from the drop on: the text box grows by a
    line, and its phase reads "carry, dropped" (render.phase_label)."""
    fast = ["time.timestep=5e-4", "time.control_period=5e-4", "time.duration=2.2", "grasp.model=contact"]
    sets = [a for f in fast for a in ("--set", f)]
    run = dar("run", "paper-consistent", "--controller", "rbfn-dsc", *sets, "--out", str(tmp_path / "r"))
    assert run.returncode == 4, run.stderr  # it ran to its end and dropped the payload
    assert json.loads((tmp_path / "r" / "metrics.json").read_text())["payload_dropped"]
    out = dar(
        "render",
        str(tmp_path / "r"),
        "--out",
        str(tmp_path / "v.mp4"),
        "--size",
        "320x240",
        "--fps",
        "10",
        "--gl",
        "osmesa",
    )
    assert out.returncode == 0, out.stderr
    meta, frames = decode(tmp_path / "v.mp4")
    assert meta["size"] == (320, 240) and len(frames) == 22
    # the text box (darkened, top left) is taller once the payload has dropped
    dark = lambda frame: int((np.median(frame[:, :40].astype(int).sum(axis=2), axis=1) < 450).sum())  # noqa: E731
    assert dark(frames[-1]) > dark(frames[5])
    result = RunResult.load(tmp_path / "r")
    drop = result.metrics["drop_time"]
    assert phase_label(result, 1, drop - 0.01) == "carry, grasped"
    assert phase_label(result, 1, drop) == "carry, dropped" and phase_label(result, 0, 1.0) == "reach"
    assert grasp_state(result, drop) == "dropped"  # and the grasp markers go (they mark "grasped")


def scaled_run(run_dir, folder, factor):
    """A copy of run_dir whose logged joint errors are factor times the run's."""
    folder.mkdir()
    for name in ("scenario.toml", "metrics.json"):
        (folder / name).write_bytes((run_dir / name).read_bytes())
    log = dict(np.load(run_dir / "log.npz"))
    log["e"] = log["e"] * factor
    np.savez(folder / "log.npz", **log)
    return folder


def test_compare_video_has_an_error_strip_per_run_on_a_shared_range(run_dir, tmp_path):
    """Two runs, the second with errors 1000 times the first's: under each scene a strip of
    |e_i(t)|, on one y range (the second's curves sit three decades higher), with a time cursor."""
    big = scaled_run(run_dir, tmp_path / "big", 1000.0)
    w, h = 400, 300
    out = dar("render", str(run_dir), str(big), "--out", str(tmp_path / "c.mp4"), "--size", f"{w}x{h}")
    assert out.returncode == 0, out.stderr
    meta, frames = decode(tmp_path / "c.mp4")
    assert meta["size"] == (2 * w, h)  # each tile is --size: the scene above, the strip below
    sh = strip_height(h)

    def strip(frame, j):
        return frame[h - sh :, j * w : (j + 1) * w].astype(int)

    def red(frame, j):
        s = strip(frame, j)
        return s[:, :, 0] - s[:, :, 1:].max(axis=2) > 70  # H.264's halved chroma dims a thin red line

    def cursor(frame, other, j):  # the red column of frame that the other frame lacks: the cursor
        only = (red(frame, j) & ~red(other, j)).sum(axis=0)
        return int(only.argmax()), int(only.max())

    def ink_row(frame, j):  # mean row of the curves' coloured pixels (the cursor left out)
        s = strip(frame, j)
        coloured = s.max(axis=2) - s.min(axis=2) > 60
        col, _ = cursor(frame, frames[len(frames) // 4], j)
        coloured[:, max(col - 2, 0) : col + 3] = False
        return np.nonzero(coloured)[0].mean()

    first, last = frames[len(frames) // 4], frames[-1]
    for j in range(2):
        assert strip(last, j).mean() > 180  # a white plot
        (x0, n0), (x1, n1) = cursor(first, last, j), cursor(last, first, j)
        assert min(n0, n1) > sh // 2 and x1 > x0 + w // 3, (x0, n0, x1, n1)
    assert cursor(last, first, 0)[0] == pytest.approx(cursor(last, first, 1)[0], abs=2)  # one clock
    # one y range: the curves of the run with 1000x the errors are higher in its strip
    assert ink_row(last, 0) - ink_row(last, 1) > 0.15 * sh
    # and the scenes above are the same run's
    assert np.abs(last[: h - sh, :w].astype(int) - last[: h - sh, w:]).mean() < 3


def gif_frames(path):
    """The delays (ms) of a GIF's frames."""
    from PIL import Image

    delays = []
    with Image.open(path) as im:
        for i in range(im.n_frames):
            im.seek(i)
            delays.append(im.info["duration"])
    return delays


def test_max_mb_lowers_a_gif_s_frame_rate_until_it_fits(run_dir, tmp_path):
    args = ["render", str(run_dir), "--size", "160x120", "--fps", "20", "--gl", "egl"]
    full = dar(*args, "--out", str(tmp_path / "full.gif"))
    assert full.returncode == 0, full.stderr
    size = (tmp_path / "full.gif").stat().st_size
    budget = 0.6 * size / 1e6  # sizes fall more slowly than frame rates: 1/3 of the frames take 0.4 to 0.6
    fit = dar(*args, "--out", str(tmp_path / "fit.gif"), "--max-mb", f"{budget:.6f}")
    assert fit.returncode == 0, fit.stderr
    assert "--max-mb" in fit.stderr and "fps to fit" in fit.stderr
    assert (tmp_path / "fit.gif").stat().st_size <= budget * 1e6
    full_delays, fit_delays = gif_frames(tmp_path / "full.gif"), gif_frames(tmp_path / "fit.gif")
    assert len(fit_delays) < 0.6 * len(full_delays)
    assert sum(fit_delays) == pytest.approx(sum(full_delays), abs=max(fit_delays))  # the run's clock
    # a budget no frame rate meets: one line, and nothing left in the folder
    tiny = dar(*args, "--out", str(tmp_path / "tiny.gif"), "--max-mb", "0.0001")
    lines = tiny.stderr.strip().splitlines()  # the backend's line, then the error's
    assert tiny.returncode == 2 and "Traceback" not in tiny.stderr and len(lines) == 2, tiny.stderr
    assert lines[-1].startswith("dar: error: --max-mb 0.0001: the GIF takes"), tiny.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.gif", "full.gif"]


def test_an_unknown_video_setting_is_refused_in_one_line(tmp_path):
    from dar_mujoco.tools.render import RenderError, render_run

    with pytest.raises(RenderError, match=r"unknown video setting 'colour' \(the settings: fps, size"):
        render_run(tmp_path, colour="red")


def test_a_video_onto_a_read_only_file_system_is_one_line(tmp_path, read_only_disk):
    fast = [
        "time.timestep=1e-3",
        "time.control_period=1e-3",
        "controller.filter_tau=1e-3",
        "time.duration=0.1",
    ]
    run = dar(
        "run", "paper-consistent", *[a for f in fast for a in ("--set", f)], "--out", str(tmp_path / "r")
    )
    assert run.returncode == 0, run.stderr
    out = dar("render", str(tmp_path / "r"), "--out", str(read_only_disk / "v.gif"), "--size", "160x120")
    assert out.returncode == 2 and len(out.stderr.splitlines()) == 1, out.stderr
    assert "cannot write in" in out.stderr and "read-only or not writable" in out.stderr

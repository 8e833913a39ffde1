"""Video throughput: the render pipeline against bare mujoco.Renderer.render, in one process.

bare: `update_scene` + `render` of the plain model (a carry-phase state, fixed), nothing else.
pipeline: `dar_mujoco.tools.render.render_run`'s frame loop: the replay of the log into MjData,
reference paths and fading trails, weld markers, the text overlay, and H.264 encoding, timed
from the first frame to the finished file (setup excluded). Both at the same size and quality
settings, interleaved, repeated; the figures are medians. The pipeline should keep at least
80 % of the bare renderer's frames per second (`pipeline_fraction`).

Also measured, bare and pipeline at 640x480: the three quality settings quoted in the issue
(shadows with 4x multisampling, 4x multisampling alone, neither; the last is the default).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.robot.model import Indices, load_model
from dar_mujoco.tools import gl
from dar_mujoco.tools.experiments import write_run
from dar_mujoco.tools.render import DEFAULT_MULTISAMPLES, DEFAULT_SHADOWS, DEFAULT_SIZE, render_run

from .common import write_result

REQUIRED_FRACTION = 0.8
SETTINGS = {  # name: (shadows, multisamples)
    "shadows, 4x MSAA": (True, 4),
    "no shadows, 4x MSAA": (False, 4),
    "no shadows, no MSAA": (False, 0),
}


def make_run(folder: Path, duration: float) -> Path:
    """A run directory of the paper-consistent protocol (coarse step: only the log is replayed)."""
    scenario = with_overrides(
        load_scenario("paper-consistent"),
        [f"time.duration={duration}", "time.timestep=5e-4", "time.control_period=5e-4", "time.log_every=2"],
    )
    result = simulate(scenario, "dsc", "mujoco")
    write_run(result, folder, figures=False)
    return folder


def bare_fps(
    run_dir: Path, size: tuple[int, int], shadows: bool, multisamples: int, frames: int, scene: bool = False
) -> float:
    """Frames per second of update_scene + render alone on the run's model, fixed state.

    scene: render the pipeline's own model instead (the table extended and painted with the
    reference paths, drawn as a coarse grid), to show what the scene itself costs.
    """
    from dar_mujoco.loop.results import load_run

    result = load_run(run_dir)
    if scene:
        from dar_mujoco.tools.render import VideoSettings, _Replay  # benchmark only: the pipeline's model

        replay = _Replay(result, VideoSettings(size=size, shadows=shadows, multisamples=multisamples), 1.0)
        model = replay.model
        replay.close()
    else:
        from dar_mujoco.tools.render import frame_camera

        model = load_model(result.scenario.robot, result.scenario.task)
        frame_camera(model, result, model.camera("overview").id, size)  # the view the pipeline renders
    model.vis.quality.offsamples = multisamples
    data = mujoco.MjData(model)
    ix = Indices(model)
    k = int(np.searchsorted(result.log["t"], result.scenario.grasp_time + 1.0))  # carrying
    k = min(k, len(result.log["t"]) - 1)
    data.qpos[ix.arm_qpos] = result.log["q"][k]
    data.qpos[ix.payload_qpos] = result.log["payload"][k]
    mujoco.mj_forward(model, data)
    w, h = size
    buf = np.empty((h, w, 3), dtype=np.uint8)
    with mujoco.Renderer(model, h, w) as renderer:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        for _ in range(3):
            renderer.update_scene(data, camera="overview")
            renderer.render(out=buf)
        start = time.perf_counter()
        for _ in range(frames):
            renderer.update_scene(data, camera="overview")
            renderer.render(out=buf)
        return frames / (time.perf_counter() - start)


def pipeline_fps(run_dir: Path, out: Path, size, shadows: bool, multisamples: int, speed: float) -> float:
    """Frames per second of render_run's frame loop, encoding to H.264 included."""
    stats: dict = {}
    render_run(
        run_dir,
        out,
        size=size,
        speed=speed,
        shadows=shadows,
        multisamples=multisamples,
        gl=gl.chosen_backend(),
        stats=stats,
    )
    return stats["frames"] / stats["frames_s"]


def _pair(run_dir, out, size, shadows, multisamples, speed, repeats):
    """Medians of interleaved pipeline and bare measurements, and of their ratios."""
    bare, pipe, scene = [], [], []
    for _ in range(repeats):
        p = pipeline_fps(run_dir, out, size, shadows, multisamples, speed)
        frames = max(30, int(p * 2))  # about as long as a pipeline repeat
        bare.append(bare_fps(run_dir, size, shadows, multisamples, frames))
        scene.append(bare_fps(run_dir, size, shadows, multisamples, frames, scene=True))
        pipe.append(p)
    return {
        "bare_fps": statistics.median(bare),
        "pipeline_fps": statistics.median(pipe),
        "fraction": statistics.median(p / b for p, b in zip(pipe, bare, strict=True)),
        "bare_scene_fps": statistics.median(scene),
        "bare_fps_all": bare,
        "pipeline_fps_all": pipe,
        "bare_scene_fps_all": scene,
    }


def _table(rows: dict, head: str) -> list[str]:
    lines = [
        f"| {head} | bare render | pipeline | fraction | bare, pipeline's scene |",
        "|---|---:|---:|---:|---:|",
    ]
    for k, v in rows.items():
        lines.append(
            f"| {k} | {v['bare_fps']:.1f} | {v['pipeline_fps']:.1f} | {v['fraction']:.2f} | "
            f"{v['bare_scene_fps']:.1f} |"
        )
    return lines


def run(quick: bool = False) -> str:
    backend = gl.select_backend("auto")
    repeats = 2 if quick else 5
    duration = 3.0 if quick else 7.0
    speed = 2.0 if quick else 1.0  # frames per repeat: duration * 30 / speed
    with tempfile.TemporaryDirectory(prefix="dar-bench-render-") as tmp:
        run_dir = make_run(Path(tmp) / "run", duration)
        out = Path(tmp) / "video.mp4"
        default = {
            f"{w}x{h}": _pair(run_dir, out, (w, h), DEFAULT_SHADOWS, DEFAULT_MULTISAMPLES, speed, repeats)
            for w, h in ((640, 480), DEFAULT_SIZE)
        }
        settings = {
            name: _pair(run_dir, out, (640, 480), shadows, ms, speed, max(1, repeats // 2))
            for name, (shadows, ms) in SETTINGS.items()
        }
    fraction = min(v["fraction"] for v in default.values())
    write_result(
        "render",
        {
            "backend": backend,
            "repeats": repeats,
            "frames_per_repeat": int(round(duration * 30 / speed)) + 1,
            "default_settings": {"shadows": DEFAULT_SHADOWS, "multisamples": DEFAULT_MULTISAMPLES},
            "default": default,
            "settings_640x480": settings,
            "pipeline_fraction": fraction,
            "required_fraction": REQUIRED_FRACTION,
            "passed": fraction >= REQUIRED_FRACTION,
        },
    )
    lines = [
        f"### Video throughput ({backend.upper()}, medians of {repeats} repeats; frames per second)",
        "",
        f"Default quality (shadows {'on' if DEFAULT_SHADOWS else 'off'}, "
        f"{f'{DEFAULT_MULTISAMPLES}x' if DEFAULT_MULTISAMPLES else 'no'} multisampling); "
        "pipeline = replay, drawing, text, H.264:",
        "",
        *_table(default, "size"),
        "",
        f"pipeline_fraction = {fraction:.2f} (required >= {REQUIRED_FRACTION}): "
        + ("ok" if fraction >= REQUIRED_FRACTION else "BELOW"),
        "",
        "Quality settings at 640x480:",
        "",
        *_table(settings, "setting"),
        "",
        "bare render: mujoco.Renderer.render of the model as shipped, one fixed state. bare, "
        "pipeline's scene: the same on the model the pipeline renders (table extended to the frame "
        "and painted with the reference paths, drawn as a coarse grid: the same pixels when there "
        "are no shadows). Timings on a shared 2-core machine vary by 30 % and more; the fractions "
        "are medians of paired runs.",
    ]
    return "\n".join(lines)

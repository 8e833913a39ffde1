"""The figures (dar_mujoco.tools.figures) and the `dar figures` command, through a real subprocess."""

import os
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_hex
from PIL import Image

from dar_mujoco.loop.results import RunResult
from dar_mujoco.loop.uncertainty import Disturbance
from dar_mujoco.tools import figures as F

# Short runs that include the grasp (at the reference's grasp time, 2 s) and a payload-sine
# disturbance from t = 2 s on; the second differs in scenario and plant.
SHORT = [
    "--set", "time.timestep=1e-3", "--set", "time.control_period=1e-3", "--set", "time.duration=2.2",
    "--set", "controller.filter_tau=1e-3",
]  # fmt: skip
SINE = ["--set", "disturbance.kind=sine", "--set", "disturbance.start=0.2", "--set", "disturbance.end=2"]
PUSH = ["--set", "disturbance.kind=payload-sine", "--set", "disturbance.start=2.05"]


def dar(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "dar_mujoco", *args], capture_output=True, text=True, cwd=cwd
    )


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """A compare directory of one run (dsc) and a run of another scenario on another plant."""
    root = tmp_path_factory.mktemp("figs")
    one = dar("compare", "paper-consistent", "--controllers", "dsc", "--out", "c", "--no-video",
              *SHORT, *SINE, cwd=root)  # fmt: skip
    two = dar("run", "uncertain", "--controller", "rbfn-dsc", "--plant", "analytic", "--out", "r2",
              *SHORT, *PUSH, cwd=root)  # fmt: skip
    assert one.returncode == 0 and two.returncode == 0, one.stderr + two.stderr
    return root


def _results(root):
    return [RunResult.load(root / "c" / "dsc"), RunResult.load(root / "r2")]


LONG_ROWS = 20_000  # logged rows of a long run (a 2e4 s run at the defaults logs 2e7)
BEST = 0  # matplotlib's code of loc="best": placed by searching the data, slow (and it warns) on many points


def _long(result: RunResult, rows: int) -> RunResult:
    """result's log repeated to `rows` rows on a clock that goes on at its logging period."""
    reps = -(-rows // len(result.log["t"]))
    log = {key: np.concatenate([value] * reps)[:rows] for key, value in result.log.items()}
    log["t"] = np.arange(rows) * float(np.diff(result.log["t"][:2])[0])
    return RunResult(result.scenario, result.controller, result.plant, log, result.metrics, result.status)


def test_the_figures_of_a_long_run_put_legends_at_fixed_places_and_warn_of_nothing(two_runs, tmp_path):
    runs = [_long(r, LONG_ROWS) for r in _results(two_runs)]
    assert runs[0].log["t"][-1] > 100  # minutes of log: well past the grasp and the carry
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning (loc="best" is slow, no labelled artists) fails
        figures = F.draw_figures(runs)
        try:
            for name, fig in figures.items():
                fig.savefig(tmp_path / f"{name}.png", dpi=40)
                legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
                assert legends, name
                assert all(legend._get_loc() != BEST for legend in legends), name
        finally:
            for fig in figures.values():
                plt.close(fig)


def test_dar_figures_overlays_runs_into_valid_png_pdf_and_svg(two_runs):
    out = dar("figures", "c", "r2", "--out", "figs", "--format", "pdf,svg,png", "--style", "paper",
              "--dpi", "150", cwd=two_runs)  # fmt: skip
    assert out.returncode == 0, out.stderr
    names = {"disturbance", "joints", "errors", "tip_paths", "torques", "grasp_forces", "w_norm"}
    written = sorted(p.name for p in (two_runs / "figs").iterdir())
    assert written == sorted(f"{n}.{ext}" for n in names for ext in ("pdf", "svg", "png"))
    for name in names:
        assert (two_runs / "figs" / f"{name}.pdf").read_bytes().startswith(b"%PDF")
        assert ET.parse(two_runs / "figs" / f"{name}.svg").getroot().tag.endswith("svg")
        with Image.open(two_runs / "figs" / f"{name}.png") as png:
            assert png.format == "PNG" and png.info["dpi"] == pytest.approx((150, 150), abs=0.05)
    assert not [p for p in two_runs.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_the_run_directories_figures_are_pngs_at_the_default_dpi(two_runs):
    for folder in (
        two_runs / "c" / "figures",
        two_runs / "c" / "dsc" / "figures",
        two_runs / "r2" / "figures",
    ):
        for name in ("disturbance", "joints", "errors", "tip_paths", "torques", "grasp_forces"):
            with Image.open(folder / f"{name}.png") as png:
                assert png.info["dpi"] == pytest.approx((F.DEFAULT_DPI,) * 2, abs=0.05), folder
    assert (two_runs / "r2" / "figures" / "w_norm.png").is_file()
    assert not (two_runs / "c" / "dsc" / "figures" / "w_norm.png").exists()  # dsc has no network


def _run_lines(fig, labels):
    """Every Line2D of the figure (its axes and insets) drawn for a run: label -> colours."""
    found = {label: set() for label in labels}
    for ax in fig.get_axes():
        for line in ax.get_lines():
            for label in labels:
                text = line.get_label()
                if (
                    text == label
                    or text.endswith(f": {label}")
                    or text.startswith((f"{label}, ", f"{label}: "))
                ):
                    found[label].add(to_hex(line.get_color()))
    return found


def test_each_run_has_one_colour_in_every_figure_and_labels_name_what_differs(two_runs):
    results = _results(two_runs)
    labels = F.run_labels(results)
    assert labels == ["dsc (paper-consistent, mujoco)", "rbfn-dsc (uncertain, analytic)"]
    colours = dict(zip(labels, F.run_colours(2), strict=True))
    figures = F.draw_figures(results, "paper")
    try:
        assert set(figures) == set(F.FIGURES)
        for name, fig in figures.items():
            found = _run_lines(fig, labels)
            for label in labels:
                if name == "w_norm" and label.startswith("dsc"):
                    assert not found[label]
                    continue
                assert found[label] == {to_hex(colours[label])}, (name, label, found)
            legend_texts = [t.get_text() for legend in fig.legends for t in legend.get_texts()]
            assert any(labels[-1] in text for text in legend_texts), name
    finally:
        for fig in figures.values():
            plt.close(fig)


def test_labels_are_the_controller_alone_where_scenario_and_plant_agree(two_runs):
    dsc = RunResult.load(two_runs / "c" / "dsc")
    assert F.run_labels([dsc]) == ["dsc"]
    assert F.run_labels([dsc, dsc]) == ["dsc #1", "dsc #2"]


def test_tip_paths_label_both_arms_and_draw_the_obstacle_at_its_radius_under_the_expected(two_runs):
    results = _results(two_runs)
    (fig,) = F.draw_figures(results, names=["tip_paths"]).values()
    try:
        texts = [t.get_text() for t in fig.legends[0].get_texts()]
        for arm in (1, 2):
            assert any(t.startswith(f"arm {arm}: dsc") for t in texts)
            assert any(t.startswith(f"arm {arm} (") and "expected" in t for t in texts)
        panels = [ax for ax in fig.get_axes() if ax.get_lines()]
        assert len(panels) == 3  # (a) expected, one per run
        for ax in panels[1:]:
            actual = [
                ln
                for ln in ax.get_lines()
                if ln.get_label().startswith("arm") and "expected" not in ln.get_label()
            ]
            expected = [ln for ln in ax.get_lines() if "expected" in ln.get_label()]
            assert len(actual) == 2 and len(expected) == 2
            assert min(ln.get_zorder() for ln in expected) > max(ln.get_zorder() for ln in actual)
            (circle,) = ax.patches
            assert circle.get_radius() == results[0].scenario.task.obstacle_radius
            assert to_hex(circle.get_facecolor()) not in {to_hex(c) for c in F.run_colours(2)}
    finally:
        plt.close(fig)


def test_the_disturbance_figure_draws_what_the_loop_applied(two_runs):
    results = _results(two_runs)
    (fig,) = F.draw_figures(results, names=["disturbance"]).values()
    try:
        lines = {ln.get_label(): ln for ax in fig.get_axes() for ln in ax.get_lines()}
        sine = lines["dsc (paper-consistent, mujoco): every joint"]
        dsc = results[0]
        assert np.array_equal(sine.get_ydata(), dsc.log["disturbance"][:, 0])
        assert np.abs(sine.get_ydata()).max() > 0.5 * dsc.scenario.disturbance.amplitude
        push = lines["rbfn-dsc (uncertain, analytic): payload F_y"]
        _, payload = Disturbance(results[1].scenario.disturbance, 1).tables(results[1].log["t"])
        assert np.array_equal(push.get_ydata(), payload[:, 0, 1]) and np.abs(push.get_ydata()).max() > 0
    finally:
        plt.close(fig)


def test_torques_draw_the_carry_on_its_own_axes_and_chattering_as_a_band(two_runs):
    results = _results(two_runs)
    (fig,) = F.draw_figures(results, names=["torques"]).values()
    try:
        axes = fig.get_axes()
        assert len(axes) == 8 and axes[-1].get_xlabel() and axes[-2].get_xlabel()
        grasp = results[0].scenario.grasp_time
        for left, right in zip(axes[0::2], axes[1::2], strict=True):
            assert right.get_xlim()[0] == pytest.approx(grasp)
            assert np.ptp(right.get_ylim()) <= np.ptp(left.get_ylim())
    finally:
        plt.close(fig)


def test_the_friction_required_is_drawn_only_from_the_grasp_on_and_never_at_its_clip(two_runs):
    results = _results(two_runs)
    (fig,) = F.draw_figures(results, names=["grasp_forces"]).values()
    try:
        _, mu_axes = fig.get_axes()
        grasp = min(r.scenario.grasp_time for r in results)
        drawn = [ln for ln in mu_axes.get_lines() if ", grasp " in ln.get_label()]
        assert drawn
        for line in drawn:
            x, y = (np.asarray(v, dtype=float) for v in line.get_data())
            assert x.min() >= grasp - 1e-9
            assert not np.any(y[np.isfinite(y)] == F.MU_CLIP)
        assert mu_axes.get_xlim()[0] == pytest.approx(grasp)
    finally:
        plt.close(fig)


@pytest.mark.parametrize(
    "args, message",
    [
        (["c", "--format", "png,gif"], "--format: gif is not one of png, pdf, svg"),
        (["c", "--dpi", "0"], "--dpi: must be from 10 to 1200, got 0"),
        (["c", "--dpi", "5"], "--dpi: must be from 10 to 1200, got 5"),
        (["c", "--dpi", "many"], "argument --dpi: invalid int value"),
        (["c", "--style", "poster"], "--style: 'poster' is not one of screen, paper"),
        (["nowhere"], "nowhere: not a run directory (it does not exist)"),
        (["c/dsc/log.npz"], "not a run directory (it is not a directory)"),
        (["c/dsc", "c/dsc/figures"], "incomplete run directory"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(args, message, two_runs):
    before = sorted(p.relative_to(two_runs) for p in two_runs.rglob("*"))
    out = dar("figures", *args, "--out", "bad", cwd=two_runs)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert sorted(p.relative_to(two_runs) for p in two_runs.rglob("*")) == before


def test_a_corrupt_run_directory_is_refused_before_anything_is_written(two_runs, tmp_path):
    import shutil

    shutil.copytree(two_runs / "r2", tmp_path / "r2")
    (tmp_path / "r2" / "log.npz").write_bytes(b"not a zip")
    out = dar("figures", str(two_runs / "c"), str(tmp_path / "r2"), "--out", "o", cwd=tmp_path)
    assert out.returncode == 2 and "corrupt run directory (log.npz" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_write_figures_replaces_its_own_files_and_keeps_the_others(two_runs, tmp_path):
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "mine.txt").write_text("keep")
    (folder / "joints.svg").write_text("old")
    paths = F.write_figures(_results(two_runs)[:1], folder, F.FigureSettings(("svg",)))
    assert sorted(p.name for p in folder.iterdir()) == sorted(["mine.txt", *(p.name for p in paths)])
    assert (folder / "mine.txt").read_text() == "keep" and (folder / "joints.svg").read_text() != "old"


def test_a_long_line_is_drawn_through_each_bins_extremes():
    rng = np.random.default_rng(3)
    n = 2 * F.THIN_BINS + 12_345
    t = np.arange(n) * 1e-4
    y = np.cumsum(rng.normal(size=n))
    y[777] = np.nan  # left out, as the line leaves it out
    y[4321] = 1e6  # a spike: kept
    tt, yy = F._thin(t, y)
    assert len(tt) <= 2 * F.THIN_BINS + 1 and tt[-1] == t[-1]
    assert np.all(np.diff(tt) > 0) and np.isin(tt, t).all()  # logged rows, in time order
    width = -(-n // F.THIN_BINS)
    for k in range(0, -(-n // width), 97):  # the bins that hold rows
        rows = slice(k * width, min((k + 1) * width, n))
        inside = (tt >= t[rows][0]) & (tt <= t[rows][-1])
        assert np.nanmax(y[rows]) == yy[inside].max() and np.nanmin(y[rows]) == yy[inside].min()
    assert 1e6 in yy
    short = np.arange(2 * F.THIN_BINS, dtype=float)
    assert F._thin(short, short)[0] is short  # the 7 s runs' lines are drawn whole
    path = np.stack([np.cos(t), np.sin(t)], axis=1)
    thinned = F._thin_path(path)
    assert len(thinned) <= 2 * F.THIN_BINS + 1 and (thinned[[0, -1]] == path[[0, -1]]).all()


NAMED = """
from dar_mujoco.controllers.pd import PdController


class Named(PdController):
    name = {name!r}
"""


@pytest.mark.parametrize(
    "name", ["控制器", "pd 🚀", "a\x00b\x07"], ids=["CJK", "emoji", "control characters"]
)
def test_a_controller_named_in_any_script_draws_its_figures_without_a_warning(name, tmp_path):
    """A name whose characters the fonts lack is drawn with boxes there (or by an installed
    fallback font), without matplotlib's warning per glyph and figure on stderr."""
    (tmp_path / "named_law.py").write_text(NAMED.format(name=name))
    done = dar("run", "paper-consistent", "--controller", "named_law:Named", "--out", "r", *SHORT,
               "--set", "time.duration=0.3", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert (tmp_path / "r" / "figures" / "joints.png").is_file()
    # the table, printed and in summary.md, shows the name with its control characters escaped
    for text in (done.stdout, (tmp_path / "r" / "summary.md").read_text()):
        assert all(c.isprintable() for line in text.splitlines() for c in line)
        assert name.encode("unicode_escape").decode() in text or name in text


def test_a_read_only_home_gives_matplotlib_a_folder_without_a_word(read_only_disk, tmp_path):
    env = {
        k: v for k, v in os.environ.items() if k not in ("MPLCONFIGDIR", "XDG_CONFIG_HOME", "XDG_CACHE_HOME")
    }
    done = subprocess.run(
        [sys.executable, "-m", "dar_mujoco", "run", "paper-consistent", "--controller", "pd", "--out", "r",
         *SHORT, "--set", "time.duration=0.3"],
        capture_output=True, text=True, cwd=tmp_path, env={**env, "HOME": str(read_only_disk)},
    )  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert (tmp_path / "r" / "figures" / "joints.png").is_file()


def test_the_joint_figures_draw_a_panel_a_joint_of_any_robot():
    """planar-3x3's run: its six joints in a row an arm (three across), and six torque rows."""
    from dar_mujoco.loop.runner import simulate
    from dar_mujoco.loop.scenario import load_scenario, with_overrides

    scenario = with_overrides(load_scenario("planar-3x3-carry"), ["time.duration=2.2"])
    result = simulate(scenario, "dsc")
    figures = F.draw_figures([result], names=["joints", "errors", "torques"])
    for name in ("joints", "errors"):
        panels = [ax for ax in figures[name].axes if ax.get_title(loc="left").startswith("(")]
        assert [ax.get_title(loc="left") for ax in panels][-1].endswith(r"$\theta_{6}$"), name
        assert len(panels) == 6, name
    assert len(figures["torques"].axes) == 12
    for fig in figures.values():
        plt.close(fig)

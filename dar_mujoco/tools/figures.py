"""Figures like the paper's (Fig. 6 joints, Fig. 7 errors, Fig. 8 tip paths) and more."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures go to files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..loop.results import RunResult  # noqa: E402

JOINTS = ("theta1", "theta2", "theta3", "theta4")


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _grid(title: str):
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    fig.suptitle(title)
    return fig, axes.ravel()


def _joint_figure(results: list[RunResult], key: str, title: str, path: Path, *, reference: bool) -> None:
    fig, axes = _grid(title)
    for i, ax in enumerate(axes):
        if reference:
            log = results[0].log
            ax.plot(log["t"], log["q_ref"][:, i], "k--", lw=1.2, label="reference")
        for r in results:
            ax.plot(r.log["t"], r.log[key][:, i], lw=1.0, label=r.controller)
        ax.set_title(f"({'abcd'[i]}) {JOINTS[i]}")
        ax.set_ylabel("rad")
        ax.grid(alpha=0.3)
    for ax in axes[2:]:
        ax.set_xlabel("t (s)")
    axes[0].legend(fontsize=8)
    _save(fig, path)


ERROR_FLOOR = 1e-9  # rad: the errors figure's lower edge (an error of exactly 0 has no log)


def _errors(results: list[RunResult], path: Path) -> None:
    """|e| per joint on a log scale, the phases' boundaries marked."""
    fig, axes = _grid("Joint errors |theta - theta_ref| (Fig. 7), log scale")
    spec = results[0].scenario.reference
    for i, ax in enumerate(axes):
        for r in results:
            ax.semilogy(
                r.log["t"], np.maximum(np.abs(r.log["e"][:, i]), ERROR_FLOOR), lw=0.8, label=r.controller
            )
        for edge in (spec.grasp_time, spec.carry_end):
            ax.axvline(edge, color="0.5", lw=0.8, ls=":")
        ax.set_title(f"({'abcd'[i]}) {JOINTS[i]}")
        ax.set_ylabel("|e| (rad)")
        ax.grid(alpha=0.3, which="both")
    for ax in axes[2:]:
        ax.set_xlabel("t (s)  (dotted: grasp, end of carry)")
    axes[0].legend(fontsize=8)
    _save(fig, path)


def _tip_paths(results: list[RunResult], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 6))
    first = results[0]
    log, ref = first.log, first.scenario.reference
    for arm in (0, 1):
        ax.plot(
            log["tips_ref"][:, arm, 0],
            log["tips_ref"][:, arm, 1],
            "k--",
            lw=1.2,
            label="expected" if arm == 0 else None,
        )
    for r in results:
        for arm in (0, 1):
            ax.plot(
                r.log["tips"][:, arm, 0],
                r.log["tips"][:, arm, 1],
                lw=1.0,
                label=f"{r.controller}" if arm == 0 else None,
            )
    centre = ref.obstacle_center
    ax.add_patch(plt.Circle(centre, first.scenario.task.obstacle_radius, color="tab:red", label="obstacle"))
    phi = np.linspace(-np.pi, 0, 200)
    ax.plot(
        centre[0] + ref.carry_radius * np.cos(phi),
        centre[1] + ref.carry_radius * np.sin(phi),
        ":",
        color="tab:green",
        label="payload path",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Tip paths (Fig. 8)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def _torques(results: list[RunResult], path: Path) -> None:
    fig, axes = _grid("Joint torques (applied)")
    for i, ax in enumerate(axes):
        for r in results:
            ax.plot(r.log["t"], r.log["u_applied"][:, i], lw=0.6, label=r.controller)
        ax.set_title(f"u{i + 1}")
        ax.set_ylabel("N m")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    _save(fig, path)


MU_CLIP = 2.0  # the required-friction panel's upper edge


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where mask is true."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _grasp(results: list[RunResult], path: Path) -> None:
    """Squeeze and required friction of each grasp from the grasp on: each logged interval's
    envelope (every step in it) shaded, the logged step drawn, and the intervals in which the
    cone of eq. 6 did not hold at some step shaded along the time axis."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    mu = results[0].scenario.robot.friction_coefficient
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for n, r in enumerate(results):
        log, sc = r.log, r.scenario
        on = sc.grasped_at(log["t"])
        if not on.any():
            continue
        t = log["t"][on]
        squeeze = log.get("squeeze_envelope", np.repeat(log["grasp_force"][..., :1], 2, axis=-1))[on]
        needed = log.get("mu_required_envelope", np.repeat(log["mu_required"][..., None], 2, axis=-1))[on]
        for k in (0, 1):
            colour = colours[(2 * n + k) % len(colours)]
            label = f"{r.controller} grasp {k + 1}"
            ax1.fill_between(t, squeeze[:, k, 0], squeeze[:, k, 1], color=colour, alpha=0.25, lw=0)
            ax1.plot(t, log["grasp_force"][on, k, 0], lw=0.6, color=colour, label=label)
            ax2.fill_between(
                t, np.minimum(needed[:, k, 0], MU_CLIP), np.minimum(needed[:, k, 1], MU_CLIP),
                color=colour, alpha=0.25, lw=0,
            )  # fmt: skip
            ax2.plot(t, np.minimum(log["mu_required"][on, k], MU_CLIP), lw=0.6, color=colour, label=label)
        # an interval fails when some step in it needs mu or more (or pulls: required = inf)
        fails = (needed[:, :, 1] >= mu).any(axis=1)
        for a, b in _spans(fails):
            end = t[b] if b < len(t) else t[-1]
            ax2.axvspan(t[a], end, color=colours[(2 * n) % len(colours)], alpha=0.08, lw=0)
    ax1.axhline(0.0, color="k", lw=0.6)
    ax2.axhline(mu, color="k", ls="--", label=f"mu = {mu}")
    ax1.set_ylabel("squeeze F (N); < 0: the grasp pulls")
    ax2.set_ylabel(f"mu required (clipped at {MU_CLIP:g})")
    ax2.set_xlabel("t (s); bands: every step of each logged interval; shaded: the cone did not hold")
    ax1.set_title("Grasp forces against the friction cone (eq. 6), from the grasp on")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    _save(fig, path)


def _w_norm(results: list[RunResult], path: Path) -> bool:
    with_w = [r for r in results if "w_norm" in r.log]
    if not with_w:
        return False
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in with_w:
        ax.plot(r.log["t"], r.log["w_norm"], label=r.controller)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("||W_hat||_F")
    ax.set_title("RBF network weights")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)
    return True


def _all(results: list[RunResult], folder: Path) -> list[Path]:
    folder = Path(folder)
    _joint_figure(results, "q", "Joint angles (Fig. 6)", folder / "joints.png", reference=True)
    _errors(results, folder / "errors.png")
    _tip_paths(results, folder / "tip_paths.png")
    _torques(results, folder / "torques.png")
    _grasp(results, folder / "grasp_forces.png")
    names = ["joints", "errors", "tip_paths", "torques", "grasp_forces"]
    if _w_norm(results, folder / "w_norm.png"):
        names.append("w_norm")
    return [folder / f"{n}.png" for n in names]


def run_figures(result: RunResult, folder: Path) -> list[Path]:
    """Figures of one run into folder/*.png."""
    return _all([result], folder)


def compare_figures(results: list[RunResult], folder: Path) -> list[Path]:
    """The same figures with the controllers overlaid on shared axes."""
    return _all([r for r in results if r.log], folder)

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


def _grasp(results: list[RunResult], path: Path) -> None:
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for r in results:
        for k in (0, 1):
            ax1.plot(
                r.log["t"], r.log["grasp_force"][:, k, 0], lw=0.8, label=f"{r.controller} squeeze {k + 1}"
            )
            ax2.plot(
                r.log["t"],
                np.minimum(r.log["mu_required"][:, k], 2.0),
                lw=0.8,
                label=f"{r.controller} grasp {k + 1}",
            )
    mu = results[0].scenario.robot.friction_coefficient
    ax2.axhline(mu, color="k", ls="--", label=f"mu = {mu}")
    ax1.set_ylabel("squeeze N (N)")
    ax2.set_ylabel("mu required (clipped at 2)")
    ax2.set_xlabel("t (s)")
    ax1.set_title("Grasp forces against the friction cone (eq. 6)")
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
    _joint_figure(results, "e", "Joint errors (Fig. 7)", folder / "errors.png", reference=False)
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

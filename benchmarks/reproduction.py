"""The paper's claims, measured: the lag on the links it names, the grasp's remedies one by one
(also behind a motor with a finite bandwidth), and the conditions of the network's finding.

1. Lag. The paper: RBFN-DSC "performed well in the lower links (Fig. 6a, 6c) and
   insignificantly degraded in the upper links (Fig. 6b, 6d), approximately 0.05 s behind".
   The upper links are joints 2 and 4 (the forearms); their error is largest in the reach,
   from the printed theta(0). Per plant: each controller's settle times on joints 2 and 4 to
   0.1, 0.01 and 0.001 rad (metrics' settle_time, every control step) and RBFN-DSC's delay
   behind DSC, and the time shift that best aligns RBFN-DSC's joints 2 and 4 with DSC's over
   the reach. Before the grasp every plant is the same two free arms.
2. The grasp's remedies, one factor at a time: switching (sign, sat, tanh; boundary layer as
   in `grasp-aware`) x grasp margin (1, 1.3) x squeeze projection (off, on) x, for RBFN-DSC,
   the nominal grasp feed-forward (off, on), on `paper-consistent` and the mujoco plant: grasp
   held (fraction of the carry's steps), friction margin min, e_max over the carry, chattering.
3. The same behind an actuator of bandwidth 2 kHz and 500 Hz (a first-order lag), since the
   period-2 cycle of sign(s) at 5 kHz is partly an artefact of discretising sign.
4. The network's finding ("the network adds little") and its conditions: RBFN-DSC with
   Gamma = 0, 30, 300, 3000, RBF width 0.3, 1, 3, normalised or plain Gaussians.
"""

from __future__ import annotations

import itertools

import numpy as np

from dar_mujoco.controllers.base import reference_grasp_force
from dar_mujoco.loop.reference import Reference
from dar_mujoco.loop.runner import simulate
from dar_mujoco.loop.scenario import load_scenario, with_overrides
from dar_mujoco.robot import analytic

from .common import write_result

PLANTS = ("mujoco", "analytic", "paper")
UPPER = (1, 3)  # joints 2 and 4, the forearms: Fig. 6b and 6d
THRESHOLDS = ("0.1", "0.01", "0.001")
SWITCHING = ("sign", "sat", "tanh")
BOUNDARY_LAYER = 0.5  # rad/s, grasp-aware's: (c2 / phi) dt = 0.0244
MARGINS = (1.0, 1.3)
BANDWIDTHS = (0.0, 2000.0, 500.0)  # Hz; 0: ideal
GAMMAS = (0.0, 30.0, 300.0, 3000.0)
WIDTHS = (0.3, 1.0, 3.0)
SHIFT_RANGE = 0.2  # s: the largest shift searched


def best_shift(follower: dict, leader: dict, joints=UPPER, window: slice | None = None) -> float:
    """The shift tau (s) minimising RMS(q_follower(t) - q_leader(t - tau)) on the joints over the
    rows `window` of the follower's log; > 0: the follower is late. Searched on the log's step
    up to SHIFT_RANGE, refined by a parabola through the best three."""
    t = leader["t"]
    step = float(t[1] - t[0])
    rows = np.arange(len(follower["t"]))[window if window is not None else slice(None)]
    shifts = np.arange(-round(SHIFT_RANGE / step), round(SHIFT_RANGE / step) + 1) * step
    cost = np.array(
        [
            np.sqrt(
                np.mean(
                    [
                        (follower["q"][rows, j] - np.interp(follower["t"][rows] - tau, t, leader["q"][:, j]))
                        ** 2
                        for j in joints
                    ]
                )
            )
            for tau in shifts
        ]
    )
    k = int(np.argmin(cost))
    if 0 < k < cost.size - 1:
        c0, c1, c2 = cost[k - 1 : k + 2]
        denom = c0 - 2 * c1 + c2
        return float(shifts[k] + (0.5 * (c0 - c2) / denom * step if denom > 0 else 0.0))
    return float(shifts[k])


def network_against_model(result) -> dict[str, float]:
    """RMS of W^T h, of the nominal K it replaces, and RMS(W^T h - K) / RMS(K) over the run."""
    log, sc = result.log, result.scenario
    ref = Reference(sc.reference, sc.nominal)(log["t"])
    force = reference_grasp_force(ref, sc.nominal, margin=sc.controller.grasp_margin)
    k = (
        analytic.grasp_torque(log["q"], force, sc.nominal, payload_yaw=ref.payload[..., 2])
        - analytic.coriolis(log["q"], log["dq"], sc.nominal)
        - analytic.damping_torque(log["dq"], sc.nominal)
    )
    out = log["network_output"]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return {"network_rms": rms(out), "k_rms": rms(k), "relative_error": rms(out - k) / max(rms(k), 1e-300)}


def _ms(value) -> str:
    return "not settled" if value is None else f"{value * 1e3:.3g}"


def lag_section(quick: bool) -> tuple[list[str], dict]:
    reach = load_scenario("paper").reference.grasp_time
    sc = with_overrides(load_scenario("paper"), [f"time.duration={reach}"])
    lines = [
        f"### RBFN-DSC's lag on the upper links (joints 2, 4), `paper`, the reach (0 to {reach:g} s)",
        "",
        "Settle time: the last time |e_j| exceeded the threshold (ms), every control step. Before "
        "the grasp each plant is the same two free arms, so the plants agree by construction: "
        "this is the controllers' difference, not MuJoCo's against the equations'.",
        "",
        "| plant | joint | "
        + " | ".join(f"DSC to {h} rad | RBFN-DSC to {h} rad | delay" for h in THRESHOLDS)
        + " | best-fit shift (ms) |",
        "|---|---|" + "---:|---:|---:|" * len(THRESHOLDS) + "---:|",
    ]
    figures = {}
    for plant in PLANTS[:1] if quick else PLANTS:
        dsc, rbfn = simulate(sc, "dsc", plant), simulate(sc, "rbfn-dsc", plant)
        shift = best_shift(rbfn.log, dsc.log)
        figures[plant] = {"best_fit_shift_s": shift, "settle_time": {}}
        for j in UPPER:
            cells = []
            for h in THRESHOLDS:
                a, b = dsc.metrics["settle_time"][h][j], rbfn.metrics["settle_time"][h][j]
                delay = None if a is None or b is None else b - a
                figures[plant]["settle_time"][f"joint{j + 1}:{h}"] = {"dsc": a, "rbfn-dsc": b, "delay": delay}
                cells.append(f"{_ms(a)} | {_ms(b)} | {_ms(delay)}")
            lines.append(f"| {plant} | {j + 1} | " + " | ".join(cells) + f" | {shift * 1e3:.3g} |")
    return lines, figures


def _cells(controller: str):
    """The factorial's cells: (switching, margin, projection, feed-forward or None)."""
    feedforward = (False, True) if controller == "rbfn-dsc" else (None,)
    return itertools.product(SWITCHING, MARGINS, (False, True), feedforward)


def _grasp_run(controller: str, cell, bandwidth: float, duration: float | None):
    switching, margin, projection, feedforward = cell
    sets = [
        f"controller.switching={switching}",
        f"controller.boundary_layer={BOUNDARY_LAYER}",
        f"controller.grasp_margin={margin}",
        f"controller.squeeze_projection={str(projection).lower()}",
        f"actuator.bandwidth_hz={bandwidth}",
    ]
    if feedforward is not None:
        sets.append(f"controller.rbfn_grasp_feedforward={str(feedforward).lower()}")
    if duration is not None:
        sets.append(f"time.duration={duration}")
    r = simulate(with_overrides(load_scenario("paper-consistent"), sets), controller, "mujoco")
    m, nan = r.metrics, float("nan")
    return {
        "status": r.status,
        "grasp_hold_fraction": m.get("grasp_hold_fraction", nan),
        "friction_margin_min": m.get("friction_margin_min", nan),
        "e_max_carry": max(m.get("e_max_carry", [nan])),
        "chattering_index": m.get("chattering_index", nan),
    }


def _cell_text(row: dict) -> str:
    text = (
        f"{row['grasp_hold_fraction']:.4f} | {row['friction_margin_min']:.3g} | "
        f"{row['e_max_carry']:.2g} | {row['chattering_index']:.3g}"
    )
    return text if row["status"] == "ok" else text + f" ({row['status']})"


def grasp_section(quick: bool) -> tuple[list[str], dict]:
    duration = 4.0 if quick else None
    bandwidths = BANDWIDTHS[:2] if quick else BANDWIDTHS
    figures: dict = {}
    lines = []
    for bandwidth in bandwidths:
        name = "an ideal actuator" if bandwidth == 0 else f"an actuator of bandwidth {bandwidth:g} Hz"
        lines += [
            "",
            f"### The grasp's remedies one by one, {name} (`paper-consistent`, mujoco)",
            "",
            "Per cell: grasp held (fraction of the carry's control steps), friction margin min "
            "(mu / mu_required over the carry, < 1 slips), e_max over the carry (rad, worst joint), "
            "chattering (mean |u_k - u_k-1|, N m). sat and tanh with boundary layer "
            f"{BOUNDARY_LAYER} rad/s.",
            "",
            "| controller | switching | margin | projection | feed-forward | held | margin min | "
            "e_max carry | chattering |",
            "|---|---|---:|---|---|---:|---:|---:|---:|",
        ]
        for controller in ("dsc", "rbfn-dsc"):
            for cell in _cells(controller):
                row = _grasp_run(controller, cell, bandwidth, duration)
                switching, margin, projection, feedforward = cell
                key = f"{bandwidth:g}Hz:{controller}:{switching}:{margin:g}:{projection}:{feedforward}"
                figures[key] = row
                ff = "-" if feedforward is None else ("on" if feedforward else "off")
                lines.append(
                    f"| {controller} | {switching} | {margin:g} | {'on' if projection else 'off'} | {ff} | "
                    + _cell_text(row)
                    + " |"
                )
    return lines, figures


def network_section(quick: bool) -> tuple[list[str], dict]:
    duration = 4.0 if quick else None
    lines = [
        "",
        "### The network's finding and its conditions (RBFN-DSC, 25 neurons, mujoco)",
        "",
        "e_max after 0.5 s on joint 2 (the issue's figure, rad), max e_max over the carry (rad), "
        "grasp held, RMS of the network's output W^T h against the model term K it stands for.",
        "",
        "| scenario | Gamma | width | Gaussians | e_max theta2 after 0.5 s | e_max carry | held | "
        "RMS W^T h (N m) | RMS(W^T h - K)/RMS(K) |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    figures = {}
    configs = [(0.0, 1.0, True)] + [
        (g, w, norm) for g in GAMMAS[1:] for w in WIDTHS for norm in (True, False)
    ]
    if quick:
        configs = configs[:5]
    for base in ("paper-consistent",) if quick else ("paper-consistent", "uncertain"):
        for gamma, width, normalised in configs:
            sets = [
                f"controller.rbf_gamma={gamma}",
                f"controller.rbf_width={width}",
                f"controller.rbf_normalized={str(normalised).lower()}",
            ] + ([] if duration is None else [f"time.duration={duration}"])
            r = simulate(with_overrides(load_scenario(base), sets), "rbfn-dsc", "mujoco")
            m, nan = r.metrics, float("nan")
            net = network_against_model(r) if r.log else {}
            row = {
                "status": r.status,
                "e_max_theta2": m.get("e_max", [nan] * 4)[1],
                "e_max_carry": max(m.get("e_max_carry", [nan])),
                "grasp_hold_fraction": m.get("grasp_hold_fraction", nan),
                **net,
            }
            figures[f"{base}:gamma={gamma:g}:width={width:g}:normalised={normalised}"] = row
            kind = "normalised" if normalised else "plain"
            lines.append(
                f"| {base} | {gamma:g} | {width:g} | {kind} | {row['e_max_theta2']:.3g} | "
                f"{row['e_max_carry']:.3g} | {row['grasp_hold_fraction']:.4f} | "
                f"{net.get('network_rms', nan):.3g} | {net.get('relative_error', nan):.3g} |"
                + ("" if r.status == "ok" else f" ({r.status})")
            )
    return lines, figures


def run(quick: bool = False) -> str:
    lag_lines, lag = lag_section(quick)
    grasp_lines, grasp = grasp_section(quick)
    network_lines, network = network_section(quick)
    write_result("reproduction", {"lag": lag, "grasp": grasp, "network": network, "quick": quick})
    return "\n".join(lag_lines + grasp_lines + network_lines)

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
3. The same behind an actuator of bandwidth 2 kHz and 500 Hz (a first-order lag whose mean
   torque over each physics step is applied), since the period-2 cycle of sign(s) at 10 kHz is
   partly an artefact of discretising sign; and, to show the lag's model converged, the same
   cells with the physics at SUBSTEPS steps a control period.
3b. How much a held fraction under sign(s) means: each cell of 3 run on SENSITIVITY_DRAWS
   initial states theta(0) = IK of the reach start + U(-SENSITIVITY_EPS, SENSITIVITY_EPS) rad
   per joint (seeded), its median and range.
4. The network's finding ("the network adds little") and its conditions: RBFN-DSC with
   Gamma = 0, 30, 300, 3000, RBF width 0.3, 1, 3, normalised or plain Gaussians.
5. The Lyapunov argument of eq. 34/35 with the M-weighted surface (dar_mujoco.loop.stability):
   along each preset's dsc and rbfn-dsc runs, logged at every step, the share of steps whose
   remaining rate -s^T M (C2 sw(s) + C3 s) + s^T Mdot s / 2 is <= 0, and where the argument's
   two conditions hold: the switching term s^T M C2 sw(s) >= 0 for every s (an arm's m22 and
   m11 at least |m12|: its elbow between 90 and 270 degrees) and the dominance margin
   lambda_min(sym(M C3) - Mdot / 2) > 0 (up to an elbow rate, per elbow angle).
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
SUBSTEPS = 10  # physics steps a control period, for the lag's convergence check
SENSITIVITY_DRAWS, SENSITIVITY_EPS, SENSITIVITY_SEED = 32, 1e-12, 0  # rad: tiny perturbations of theta(0)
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


def _grasp_sets(cell, bandwidth: float, duration: float | None) -> list[str]:
    """The --set assignments of a factorial cell behind an actuator of this bandwidth (Hz)."""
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
    return sets


def _grasp_row(r) -> dict:
    m, nan = r.metrics, float("nan")
    return {
        "status": r.status,
        "grasp_hold_fraction": m.get("grasp_hold_fraction", nan),
        "friction_margin_min": m.get("friction_margin_min", nan),
        "e_max_carry": max(m.get("e_max_carry", [nan])),
        "chattering_index": m.get("chattering_index", nan),
    }


def _grasp_run(controller: str, cell, bandwidth: float, duration: float | None, extra=()):
    sets = _grasp_sets(cell, bandwidth, duration) + list(extra)
    return _grasp_row(simulate(with_overrides(load_scenario("paper-consistent"), sets), controller, "mujoco"))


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


# the cells the bandwidth checks run: the printed law, and grasp-aware's four remedies
CHECKED_CELLS = {
    "dsc": (("sign", 1.0, False, None), ("sat", 1.3, True, None)),
    "rbfn-dsc": (("sign", 1.0, False, False), ("sat", 1.3, True, True)),
}


def _cell_name(cell) -> str:
    switching, margin, projection, feedforward = cell
    ff = "" if feedforward is None else f", feed-forward {'on' if feedforward else 'off'}"
    return f"{switching}, margin {margin:g}, projection {'on' if projection else 'off'}{ff}"


def convergence_section(quick: bool) -> tuple[list[str], dict]:
    """The lagged cells with the physics at SUBSTEPS steps a control period (the lag resolved
    at each): what the lag's model leaves to the time step."""
    duration = 4.0 if quick else None
    period = load_scenario("paper-consistent").time.control_period
    lines = [
        "",
        f"### The lag's model converged: the same cells at {SUBSTEPS} physics steps a control period",
        "",
        f"Control period {period:g} s; the physics at {period:g} s (1 step, the factorial above) and at "
        f"{period / SUBSTEPS:g} s ({SUBSTEPS} steps, the lag's mean torque over each). Per cell: held, "
        "margin min, e_max carry, chattering, as above.",
        "",
        f"| controller | cell | bandwidth (Hz) | 1 physics step | {SUBSTEPS} physics steps |",
        "|---|---|---:|---|---|",
    ]
    figures: dict = {}
    for bandwidth in BANDWIDTHS[1:2] if quick else BANDWIDTHS[1:]:
        for controller, cells in CHECKED_CELLS.items():
            for cell in cells:
                rows = [
                    _grasp_run(controller, cell, bandwidth, duration, [f"time.timestep={period / sub:.12g}"])
                    for sub in (1, SUBSTEPS)
                ]
                key = f"{bandwidth:g}Hz:{controller}:{_cell_name(cell)}"
                figures[key] = {"1": rows[0], str(SUBSTEPS): rows[1]}
                lines.append(
                    f"| {controller} | {_cell_name(cell)} | {bandwidth:g} | {_cell_text(rows[0])} | "
                    f"{_cell_text(rows[1])} |"
                )
    return lines, figures


def sensitivity_section(quick: bool) -> tuple[list[str], dict]:
    """The printed law's held fraction and chattering over tiny perturbations of theta(0): a
    cycle of sign(s) is chaotic, so one run's figure to three digits is one draw."""
    from dar_mujoco.loop.batch import simulate_batch

    duration = 4.0 if quick else None
    draws = 4 if quick else SENSITIVITY_DRAWS
    base = load_scenario("paper-consistent")
    q0 = Reference(base.reference, base.nominal)(0.0).q
    rng = np.random.default_rng(SENSITIVITY_SEED)
    starts = q0 + rng.uniform(-SENSITIVITY_EPS, SENSITIVITY_EPS, (draws, q0.size))
    lines = [
        "",
        f"### How much one held fraction means: {draws} draws of theta(0) within "
        f"{SENSITIVITY_EPS:g} rad (`paper-consistent`, sign(s), mujoco)",
        "",
        f"theta(0) = IK of the reach start + U(-{SENSITIVITY_EPS:g}, {SENSITIVITY_EPS:g}) rad per joint "
        f"(numpy seed {SENSITIVITY_SEED}); each cell is the median [min, max] over the draws. Under sign(s) "
        "the closed loop settles into a chaotic cycle, so these ranges, not one run's digits, are the "
        "result.",
        "",
        "| controller | bandwidth (Hz) | held, carry | chattering (N m) | margin min |",
        "|---|---:|---|---|---|",
    ]
    figures: dict = {}
    for bandwidth in BANDWIDTHS[:2] if quick else BANDWIDTHS:
        for controller, cells in CHECKED_CELLS.items():
            sets = _grasp_sets(cells[0], bandwidth, duration)
            scenarios = [
                with_overrides(base, [*sets, f"initial.theta={[float(v) for v in q]}"]) for q in starts
            ]
            rows = [_grasp_row(r) for r in simulate_batch(scenarios, controller, threads=2, keep_logs=False)]
            keys = ("grasp_hold_fraction", "chattering_index", "friction_margin_min")
            stats = {
                key: [float(np.median(v)), float(np.min(v)), float(np.max(v))]
                for key in keys
                for v in [np.array([row[key] for row in rows])]
            }
            figures[f"{bandwidth:g}Hz:{controller}"] = stats
            cells_text = [f"{m:.3g} [{lo:.3g}, {hi:.3g}]" for m, lo, hi in (stats[k] for k in keys)]
            lines.append(f"| {controller} | {bandwidth:g} | " + " | ".join(cells_text) + " |")
    return lines, figures


ELBOW_DEGREES = tuple(range(0, 360, 30))
RATE_LIMIT = 2000.0  # rad/s: the largest elbow rate searched for the dominance margin


def _elbow_region(params, c3) -> list[tuple[int, bool, float]]:
    """Per elbow angle (degrees, both arms alike): whether s^T M C2 sign(s) >= 0 for every s
    (each arm's m11 and m22 at least |m12|), and the largest elbow rate (rad/s, either sign,
    up to RATE_LIMIT) at which the dominance margin stays positive."""
    from dar_mujoco.loop.stability import dominance

    rates = np.linspace(0.0, RATE_LIMIT, 20001)
    out = []
    for deg in ELBOW_DEGREES:
        q = np.zeros((rates.size, 4))
        q[:, 1] = q[:, 3] = np.radians(deg)
        m = analytic.mass_matrix(q[0], params)
        definite = all(m[a, a] >= abs(m[a, b]) and m[b, b] >= abs(m[a, b]) for a, b in ((0, 1), (2, 3)))
        limit = RATE_LIMIT
        for sign in (1.0, -1.0):
            dq = np.zeros_like(q)
            dq[:, 1] = dq[:, 3] = sign * rates
            bad = np.flatnonzero(dominance(q, dq, params, c3) <= 0)
            if bad.size:
                limit = min(limit, float(rates[bad[0] - 1]))
        out.append((deg, definite, limit))
    return out


def stability_section(quick: bool) -> tuple[list[str], dict]:
    from dar_mujoco.loop.stability import surface_rates

    duration = 2.5 if quick else None
    lines = [
        "",
        "### The M-weighted Lyapunov function along the runs (mujoco, every step logged)",
        "",
        "rate = -s^T M (C2 sw(s) + C3 s) + s^T Mdot s / 2 (W): what is left of V_dot once eq. 34's "
        "update has cancelled the cross term, less the network's error s^T eps "
        "(dar_mujoco.loop.stability); switching = s^T M C2 sw(s); "
        "dominance = lambda_min(sym(M C3) - Mdot/2) (kg m^2/s).",
        "",
        "| scenario | controller | steps with rate <= 0 | switching >= 0 | dominance min | elbows (deg) | "
        "max elbow rate (rad/s) | max joint rate (rad/s) |",
        "|---|---|---:|---:|---:|---|---:|---:|",
    ]
    figures: dict = {"runs": {}, "region": {}}
    for base in ("paper",) if quick else ("paper", "paper-consistent", "uncertain"):
        for controller in ("dsc", "rbfn-dsc"):
            sets = ["time.log_every=1"] + ([] if duration is None else [f"time.duration={duration}"])
            r = simulate(with_overrides(load_scenario(base), sets), controller, "mujoco")
            x = surface_rates(r)
            elbows = np.degrees(np.mod(r.log["q"][:, [1, 3]], 2 * np.pi))
            row = {
                "status": r.status,
                "rate_nonpositive": float(np.mean(x["rate"] <= 0)),
                "switching_nonnegative": float(np.mean(x["switching"] >= 0)),
                "dominance_min": float(x["dominance"].min()),
                "elbow_range_deg": [float(elbows.min()), float(elbows.max())],
                "elbow_rate_max": float(np.abs(r.log["dq"][:, [1, 3]]).max()),
                "joint_rate_max": float(np.abs(r.log["dq"]).max()),
            }
            figures["runs"][f"{base}:{controller}"] = row
            lines.append(
                f"| {base} | {controller} | {row['rate_nonpositive']:.4f} | "
                f"{row['switching_nonnegative']:.4f} | "
                f"{row['dominance_min']:.3g} | {elbows.min():.0f} to {elbows.max():.0f} | "
                f"{row['elbow_rate_max']:.3g} | {row['joint_rate_max']:.3g} |"
            )
    params, c3 = load_scenario("paper").nominal, np.asarray(load_scenario("paper").controller.c3)
    lines += [
        "",
        "Where the argument's conditions hold (Table 1's arms and c3): per elbow angle, whether the "
        "switching term is non-negative for every s, and the largest elbow rate at which the dominance "
        f"margin stays positive (searched to {RATE_LIMIT:g} rad/s).",
        "",
        "| elbow (deg) | switching term >= 0 for all s | dominance up to elbow rate (rad/s) |",
        "|---:|---|---:|",
    ]
    for deg, definite, limit in _elbow_region(params, c3):
        figures["region"][str(deg)] = {"switching_definite": definite, "rate_limit": limit}
        shown = f">= {RATE_LIMIT:g}" if limit >= RATE_LIMIT else f"{limit:.4g}"
        lines.append(f"| {deg} | {'yes' if definite else 'no'} | {shown} |")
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
    convergence_lines, convergence = convergence_section(quick)
    sensitivity_lines, sensitivity = sensitivity_section(quick)
    network_lines, network = network_section(quick)
    stability_lines, stability = stability_section(quick)
    figures = {"lag": lag, "grasp": grasp, "convergence": convergence, "sensitivity": sensitivity}
    write_result("reproduction", {**figures, "network": network, "stability": stability, "quick": quick})
    sections = lag_lines + grasp_lines + convergence_lines + sensitivity_lines + network_lines
    return "\n".join(sections + stability_lines)

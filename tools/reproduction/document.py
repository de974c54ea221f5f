"""Write ``docs/reproduction.md``: the sections, the verdict texts and the page.

The page's fixed prose lives in ``template.md`` beside this module; :func:`render` fills its
``{{placeholders}}`` with the sections built here from the numbers of
:mod:`tools.reproduction.analysis` and the outcomes of :mod:`tools.reproduction.rules`.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tools.reproduction.analysis import (
    BEYOND_SCENARIOS,
    CONTROLLERS,
    PAPER_SCENARIOS,
    ROOT,
    SWEEP_SCENARIOS,
    ScenarioResult,
    dob_mpc_closed_loop_poles,
    far_segment,
    impc_closed_loop_poles,
    rest_offset_per_unit_d,
    rms_du,
    run_scenario,
    segment_stats,
    sweep_controllers,
)
from tools.reproduction.figures import Figures, write_figures
from tools.reproduction.rules import (
    AXES,
    D_REL_TOL,
    EXCLUDE_AFTER_JUMP_S,
    MARGIN,
    MAX_LAG_S,
    SETTLED_TAIL_S,
    SIGNIFICANT_FRACTION,
    SWEEP_BANDWIDTHS_RAD_S,
    TRACKING_BOUND,
    Verdict,
    claim1_outcome,
    claim2_outcome,
    claim3_outcome,
    compare,
    input_equivalent_errors,
    tracks,
)
from trms_sim.figures.runs import display_name
from trms_sim.trajectory import Trajectory

COMMAND = "python -m tools.reproduction"
"""The command that regenerates the document."""


# ------------------------------------------------------------------ formatting
def _g(v: Any, fmt: str = "{:.4g}") -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and not math.isfinite(v):
        return "n/a"
    return fmt.format(v)


ROUNDOFF_RAD = 1e-12
"""A settled error below this [rad] is round-off, not an offset: the page says so rather than
print digits that move with the BLAS and numpy in use (the IMPC's is ~1e-16)."""


def _settled(v: Any) -> str:
    """Format a settled error [rad]: '{:.2e}', or '< 1e-12' (round-off) in magnitude."""
    if isinstance(v, float | int) and math.isfinite(v) and abs(v) < ROUNDOFF_RAD:
        return f"< {ROUNDOFF_RAD:.0e}"
    return _g(v, "{:.2e}")


def _pct(v: Any) -> str:
    return _g(None if v is None else 100.0 * v, "{:.1f} %")


def _us(v: Any) -> str:
    return _g(None if v is None else 1e6 * v, "{:.1f}")


def _poles(ps: Sequence[complex]) -> str:
    seen: list[str] = []
    for s in sorted(ps, key=lambda c: (round(-c.real, 6), -abs(c.imag))):
        if s.imag < -1e-9:
            continue
        txt = f"{s.real:.1f} ± {abs(s.imag):.1f}j" if abs(s.imag) > 1e-6 else f"{s.real:.1f}"
        if txt not in seen:
            seen.append(txt)
    return ", ".join(seen)


def _ratio_text(a: float, b: float) -> str:
    return f"{a / b:.2f}" if b and math.isfinite(a) and math.isfinite(b) else "n/a"


# ------------------------------------------------------------------ document sections
def _img(md_dir: Path, path: Path, alt: str) -> str:
    rel = path.relative_to(md_dir) if path.is_relative_to(md_dir) else path
    return f"![{alt}]({rel.as_posix()})"


def _figure_links(md_dir: Path, pngs: Sequence[Path], caption: str) -> str:
    imgs = "\n\n".join(_img(md_dir, p, p.stem) for p in pngs)
    svgs = ", ".join(
        f"[{p.stem}.svg]({p.with_suffix('.svg').relative_to(md_dir).as_posix()})" for p in pngs
    )
    return f"{imgs}\n\n*{caption}* (vector: {svgs})"


def _table1() -> str:
    from tools.docgen import markdown_table
    from trms_sim.params import PAPER_WEIGHTS as W
    from trms_sim.params import TABLE1 as T

    def diag(v: Sequence[float]) -> str:
        return "diag(" + ", ".join(f"{x:g}" for x in v) + ")"

    rows = [
        ["Mass", "M", f"{T.M:g} kg"],
        ["Center-of-mass distance", "l_c", f"{T.l_c:g} m"],
        ["Tail rotor distance", "l_t", f"{T.l_t:g} m"],
        ["Moment of inertia", "J", f"{T.J:g} kg·m²"],
        ["Gravity", "g", f"{T.g:g} m/s²"],
        ["Pitch viscous friction", "b_1", f"{T.b1:g} N·m·s/rad"],
        ["Yaw viscous friction", "b_2", f"{T.b2:g} N·m·s/rad"],
        ["Sampling time", "T_s", f"{T.Ts:g} s"],
        ["Prediction horizon", "N", f"{W.N}"],
        ["Output weighting", "Q", diag(W.Q)],
        ["Terminal weighting (DOB-MPC only)", "P", diag(W.P)],
        ["Input weighting (IMPC: on Δu, DOB-MPC: on u)", "R", diag(W.R)],
        ["Input constraints", "u_min, u_max", f"[{T.u_min:g}, {T.u_max:g}] N"],
    ]
    return markdown_table(["Parameter", "Symbol", "Value"], rows)


def _describe_reference(comp: Any) -> str:
    if comp is None:
        return "0"
    p = comp.parameters
    if comp.type == "step_schedule":
        parts = [f"{p.initial_rad:.4g} rad"]
        parts += [f"{v:.4g} rad at {t:g} s" for t, v in zip(p.times_s, p.values_rad, strict=True)]
        return ", then ".join(parts)
    if comp.type == "sinusoid":
        w = p.angular_frequency_rad_s or 2 * math.pi * p.frequency_hz
        return (
            f"{p.amplitude_rad:g}·sin({w:g}·t + {p.phase_rad / math.pi:.4g}π) "
            f"+ {p.offset_rad:g} rad"
        )
    return f"{comp.type} {comp.parameters.model_dump()}"


def _describe_plant(exp: Any) -> str:
    bits = []
    mm = exp.plant.mismatch
    changed = {k: v for k, v in mm.model_dump().items() if v != 1.0 and v != (1.0, 1.0)}
    if changed:
        bits.append("mismatch " + ", ".join(f"{k} = {v}" for k, v in changed.items()))
    sensors = []
    for label in ("x1", "x2", "x3", "x4", "F1", "F2"):
        s = getattr(exp.plant.measurement, label)
        if s is not None:
            sensors.append(
                f"{label}: noise σ {s.noise_std:g}, bias {s.bias:g}, resolution {s.resolution:.4g}"
            )
    if sensors:
        bits.append("sensors " + "; ".join(sensors))
    for d in exp.disturbances:
        params = ", ".join(
            f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
            for k, v in d.parameters.model_dump().items()
            if v is not None
        )
        bits.append(f"{d.type} torque on `{d.joint}` ({params})")
    return "; ".join(bits) if bits else "none (the nominal Table 1 plant, perfect sensors)"


def _scenario_table(results: Sequence[ScenarioResult]) -> str:
    from tools.docgen import markdown_table

    rows = []
    for sr in results:
        e = sr.exp
        rows.append(
            [
                f"`{sr.name}`",
                f"`experiments/{sr.name}.toml`",
                _describe_reference(e.references.x1),
                _describe_reference(e.references.x2),
                f"{e.run.duration_s:g} s",
                f"x = ({e.plant.initial_angles_rad[0]:g}, {e.plant.initial_angles_rad[1]:g}, "
                f"{e.plant.initial_rates_rad_s[0]:g}, {e.plant.initial_rates_rad_s[1]:g}), "
                f"seed {e.run.seed}",
                _describe_plant(e),
                sr.window_text,
            ]
        )
    return markdown_table(
        ["scenario", "config", "r1", "r2", "length", "initial state", "extras", "verdict window"],
        rows,
    )


def _diag(v: Sequence[float]) -> str:
    return "diag(" + ", ".join(f"{x:g}" for x in v) + ")"


def _controller_setup() -> str:
    from controllers.dob_mpc import DOBMPCParams
    from controllers.impc import IMPCParams
    from trms_sim.controller import registry

    reg = registry()
    ip = reg["impc"].Params()
    dp = reg["dob_mpc"].Params()
    # The registry's impc and dob_mpc are this project's controllers (the entry points).
    assert isinstance(ip, IMPCParams) and isinstance(dp, DOBMPCParams)
    from trms_sim.params import TABLE1

    pole = math.exp(-dp.observer_bandwidth_rad_s * TABLE1.Ts)
    lines = [
        "Both controllers are built from the paper's nominal model, eq. (3) as printed "
        "(`trms_sim.model.nominal_model`, see [model.md](model.md)), at T_s, with their "
        "registry defaults (`trms list`), which are Table 1:",
        "",
        f"- **IMPC** (`impc`, section 2.2, [impc.md](impc.md)): state source "
        f'`state_source = "{ip.state_source}"` (the measured angles and rates: the paper\'s '
        f'full state x_k), QP solver `solver = "{ip.solver}"`, N = {ip.horizon_steps}, '
        f"Q = {_diag(ip.q_weights)}, R = {_diag(ip.r_weights)} on Δu, "
        f"bounds ±{TABLE1.u_max:g} N inside the QP.",
        f"- **DOB-MPC** (`dob_mpc`, section 3, [dob_mpc.md](dob_mpc.md)): "
        f'`variant = "{dp.variant}"` (eq. 7 as printed, cost on the absolute u), observer '
        f'`observer = "{dp.observer}"` with `observer_bandwidth_rad_s = '
        f"{dp.observer_bandwidth_rad_s:g}` (every ESO pole at exp(−w_o T_s) = {pole:.5f}; "
        f'the paper gives no gains), `observer_form = "{dp.observer_form}"`, driven by the '
        f"measured angles only; N = {dp.horizon_steps}, Q = {_diag(dp.q_weights)}, "
        f"R = {_diag(dp.r_weights)} on u, P = {_diag(dp.p_weights)}; corrected DP gains; "
        f"the input saturated after the law, as in the paper.",
        "- **DOB-MPC (offset-free)** (`dob_mpc_offset_free`, not in the paper): the same with "
        '`variant = "offset_free"` (target calculation, cost on u − u_ss), added as a third '
        "`[[controllers]]` entry to every scenario.",
    ]
    return "\n".join(lines)


def _rules_text() -> str:
    return "\n".join(
        [
            f"- *better / worse / similar*: DOB-MPC's error metric is lower than the IMPC's by "
            f"more than {MARGIN:.0%} / higher by more than {MARGIN:.0%} / neither "
            "(`compare`).",
            "- **Claim 1** (step scenario) holds if DOB-MPC is *better* in RMSE on x1, in RMSE on "
            "x2, and in the IAE of x2 over the reference segment whose x2 setpoint is farthest "
            "from the point the controllers are linearised at: x_d's x2 = π/16 for the paper's "
            "controllers, the design point's x2 for the plant-mode ones on the rig (x1 does not "
            "enter the dynamics, so only x2 moves the operating point); partly holds if one or "
            "two of the three pass; does not hold if none does.",
            f"- **Claim 2** (both scenarios) holds if on each axis of each scenario the ESO's "
            f"estimate tracks that axis's own true disturbance: RMSE(d̂_i − d_i) ≤ "
            f"{D_REL_TOL:.0%} of RMS(d_i), leaving out {EXCLUDE_AFTER_JUMP_S * 1000:g} ms after "
            "t = 0 (the observer starts at d̂ = 0) and after every reference jump; partly holds "
            "if some of the four cases pass; does not hold if none does. Judged per axis: an "
            "estimate that is identically zero has an error equal to RMS(d_i) and fails, "
            "however small d_i is beside the other axis (the former rule, each axis's error in "
            "input units against the input-equivalent d of both axes together, "
            "`input_equivalent_errors`, passed a zero estimate of the small d1 on the paper "
            "plant; it is still in the d table, marked as not the rule). On the rig the "
            "plant-mode DOB-MPC estimates the d of its own model (the rig's linearisation at its "
            "trim), so its truth is that model's: d = a − (A δx + B δu) on the angular "
            "accelerations (`design_disturbance`), not eq. (3)'s.",
            f"- **Claim 3** (circle scenario) holds if DOB-MPC is *better* in RMSE on x1 and on "
            f"x2 and the IMPC's error is significant (its RMSE above {SIGNIFICANT_FRACTION:.0%} "
            "of the reference amplitude on at least one axis); partly holds if DOB-MPC is "
            "*better* on one or both axes but not all of that holds; does not hold if DOB-MPC is "
            "*better* on neither axis. The IMPC's significance is reported on its own and never "
            'earns "partly holds" alone.',
            f"- *Tracks*: a run tracks its scenario when it does not diverge and each angle's "
            f"RMSE over the whole run is at most {TRACKING_BOUND:g} × the RMSE of holding the "
            "initial angles (doing nothing) on that scenario (`rmse_vs_hold` of metrics.json; "
            "`TRACKING_BOUND`). A tune's trial is *feasible* only when all its runs track (the "
            "tune files state the bound as a `[[constraints.metric]]`), not merely when none "
            "diverged. A diverged run's metrics are over the part before it diverged: they are "
            "shown as *diverged*, never as numbers beside whole runs, and a diverged trial "
            "never enters a tune's best or median.",
            "- Tracking verdicts use the verdict window of the scenario table (they leave out "
            "the settling from our chosen initial state). The same rule, all of its parts, is "
            "applied again to the full-run metrics; the verdict says where that outcome differs.",
            "- Every verdict names the weights it holds at: *at the paper's weights* (Table 1), "
            "*tuned* (each controller tuned with the same objective and trial budget) or "
            "*matched speed* (the DOB-MPC's R chosen so its slowest poles equal the IMPC's); "
            'see "The fair comparison" below.',
        ]
    )


def _metric_rows(sr: ScenarioResult, labels: Sequence[str]) -> list[list[str]]:
    """Return the scenario's metrics table, one row per metric, one column per controller.

    A diverged run's metrics are over the part before it diverged: not comparable with a
    whole run's, so they are shown as *diverged* (its compute times stay numbers).
    """
    ms = [sr.metrics[k] for k in labels]
    unit = sr.traj(labels[0]).input_unit  # one scenario, one plant: N, or V on the rig
    rows: list[list[str]] = [
        ["status", *[m["status"] for m in ms]],
        *_tracking_rows(ms, [sr.windowed[k] for k in labels]),
        *_input_rows(ms, unit),
        *_estimate_rows([sr.dstats.get(k) for k in labels]),
    ]
    du = [rms_du(sr.traj(k)) for k in labels]
    for i in (0, 1):
        rows.append([f"rms Δu{i + 1} per step [{unit}]", *[_g(d[i], "{:.3g}") for d in du]])
    for a in AXES:
        rows.append(
            [
                f"RMSE / holding still {a}, full run [1]",
                *[_g((m.get("rmse_vs_hold") or {}).get(a), "{:.3g}") for m in ms],
            ]
        )
    rows.append(
        [
            f"tracks (≤ {TRACKING_BOUND:g} × holding still, both axes)",
            *["yes" if tracks(m.get("rmse_vs_hold") or {}, m["status"]) else "no" for m in ms],
        ]
    )
    for j, m in enumerate(ms, start=1):
        if m["status"] != "ok":
            for row in rows[1:]:
                row[j] = "diverged" if not row[0].startswith("tracks") else "no"
    rows.append(["compute p50 [µs]", *[_us(m["compute_time_s"]["p50"]) for m in ms]])
    rows.append(["compute p99 [µs]", *[_us(m["compute_time_s"]["p99"]) for m in ms]])
    rows.append(["deadline misses (> T_s)", *[str(m["deadline_misses"]) for m in ms]])
    return rows


def _tracking_rows(ms: Sequence[dict[str, Any]], win: Sequence[dict[str, Any]]) -> list[list[str]]:
    """Return the rows of the errors: RMSE, IAE, max |e| (full run, verdict window), steps."""
    rows: list[list[str]] = []
    for a in AXES:
        rows.append([f"RMSE {a}, full run [rad]", *[_g(m["rmse"][a]) for m in ms]])
    for a in AXES:
        rows.append([f"RMSE {a}, verdict window [rad]", *[_g(w["rmse"][a]) for w in win]])
    for a in AXES:
        rows.append([f"IAE {a}, full run [rad·s]", *[_g(m["iae"][a]) for m in ms]])
    for a in AXES:
        rows.append([f"max \\|e\\| {a}, full run [rad]", *[_g(m["max_abs_error"][a]) for m in ms]])
    for a in AXES:
        rows.append(
            [f"max \\|e\\| {a}, verdict window [rad]", *[_g(w["max_abs_error"][a]) for w in win]]
        )
    if not any(m.get("overshoot_percent", {}).get("x1") is not None for m in ms):
        return rows  # no steps in the scenario
    for a in AXES:
        rows.append(
            [
                f"overshoot {a} (worst step) [%]",
                *[_g(m["overshoot_percent"][a], "{:.3g}") for m in ms],
            ]
        )
    for a in AXES:
        rows.append(
            [
                f"settling 2 % {a} (worst step) [s]",
                *[_g(m["settling_time_2pct_s"][a], "{:.3g}") for m in ms],
            ]
        )
    return rows


def _input_rows(ms: Sequence[dict[str, Any]], unit: str) -> list[list[str]]:
    """Return the rows of the inputs: saturation and control energy (``unit``: N or V)."""
    rows: list[list[str]] = []
    for u in ("u1", "u2"):
        rows.append(
            [f"saturated {u} [% of steps]", *[_pct(m["saturation_fraction"][u]) for m in ms]]
        )
    for u in ("u1", "u2"):
        rows.append([f"control energy {u} [{unit}²·s]", *[_g(m["control_energy"][u]) for m in ms]])
    return rows


def _estimate_rows(ds: Sequence[dict[str, Any] | None]) -> list[list[str]]:
    """Return the rows of the disturbance estimate's errors ("–" where there is none)."""
    rows: list[list[str]] = []
    for i in (1, 2):
        rows.append(
            [
                f"d RMSE d{i}, all samples [rad/s²]",
                *[_g(d[f"d{i}"]["rmse"]) if d else "–" for d in ds],
            ]
        )
    for i in (1, 2):
        rows.append(
            [
                f"d RMSE / RMS(d) d{i}, transients out [1]",
                *[_g(d[f"d{i}"]["rel_excl"], "{:.3g}") if d else "–" for d in ds],
            ]
        )
    return rows


def _metrics_table(sr: ScenarioResult, labels: Sequence[str]) -> str:
    from tools.docgen import markdown_table
    from trms_sim.figures.runs import display_name

    return markdown_table(["metric", *[display_name(k) for k in labels]], _metric_rows(sr, labels))


# ------------------------------------------------------------------ verdicts
def _window_rmse_text(sr: ScenarioResult, parts: dict[str, Any]) -> str:
    """Return the verdict window's RMSE comparison, DOB-MPC against IMPC, as a sentence."""
    wi, wd = sr.windowed["impc"], sr.windowed["dob_mpc"]
    axes = [
        f"RMSE {a} DOB-MPC {_g(wd['rmse'][a])} rad vs IMPC {_g(wi['rmse'][a])} rad (ratio "
        f"{_ratio_text(wd['rmse'][a], wi['rmse'][a])}: *{parts[a]}*)"
        for a in AXES
    ]
    return f"Over {sr.window_text}: " + "; ".join(axes) + "."


def _full_run_text(outcome: str, window_outcome: str, parts: Mapping[str, Any], run: str) -> str:
    """Return the full run's outcome under the whole rule, and whether it differs."""
    shown = ", ".join(
        f"{k} *{v}*" if isinstance(v, str) else f"IMPC's error {'' if v else 'not '}significant"
        for k, v in parts.items()
    )
    same = outcome == window_outcome
    return f"Over {run}, the whole rule again: **{outcome}** ({shown}); " + (
        "the same outcome as in the window."
        if same
        else f"**not** the outcome of the window ({window_outcome})."
    )


def claim1_parts(step: ScenarioResult, full_run: bool = False) -> tuple[str, dict[str, str]]:
    """Apply claim 1's rule to a step run: the verdict window's RMSE, or the full run's.

    The far-segment IAE is a quantity of one reference segment, the same in both.
    """
    fi, fd, _ = far_segment(step)
    # A diverged run's segment IAE is over a truncated segment: not comparable, so NaN.
    far_d = fd["iae"] if step.metrics["dob_mpc"]["status"] == "ok" else float("nan")
    far_i = fi["iae"] if step.metrics["impc"]["status"] == "ok" else float("nan")
    if full_run:
        rd = {a: _finite_or_nan(step.metrics["dob_mpc"], "rmse", a) for a in AXES}
        ri = {a: _finite_or_nan(step.metrics["impc"], "rmse", a) for a in AXES}
    else:
        rd, ri = step.windowed["dob_mpc"]["rmse"], step.windowed["impc"]["rmse"]
    return claim1_outcome(rd, ri, far_d, far_i)


def _finite_or_nan(m: Mapping[str, Any], metric: str, axis: str) -> float:
    v = (m.get(metric) or {}).get(axis) if m.get("status") == "ok" else None
    return float("nan") if v is None else float(v)


def circle_amplitude(circle: ScenarioResult) -> float:
    """Return the circle's reference amplitude [rad] (the largest sinusoid's)."""
    amplitude: float = max(
        c.parameters.amplitude_rad
        for c in (circle.exp.references.x1, circle.exp.references.x2)
        if c is not None and c.type == "sinusoid"
    )
    return amplitude


def claim3_parts(circle: ScenarioResult, full_run: bool = False) -> tuple[str, dict[str, Any]]:
    """Apply claim 3's rule to a circle run: the verdict window's RMSE, or the full run's."""
    if full_run:
        rd = {a: _finite_or_nan(circle.metrics["dob_mpc"], "rmse", a) for a in AXES}
        ri = {a: _finite_or_nan(circle.metrics["impc"], "rmse", a) for a in AXES}
    else:
        rd, ri = circle.windowed["dob_mpc"]["rmse"], circle.windowed["impc"]["rmse"]
    return claim3_outcome(rd, ri, circle_amplitude(circle))


def claim2_cases(
    results: Mapping[str, ScenarioResult],
) -> tuple[dict[str, float], dict[str, float], dict[str, float]]:
    """Return claim 2's numbers per case ``<stem>/d<i>``, transients out.

    Returns:
        (RMSE(d̂_i − d_i) [rad/s²], RMS(d_i) [rad/s²], the former joint input-equivalent
        measure :func:`input_equivalent_errors` [1], shown beside the rule, paper plant only).
        NaN for a scenario whose DOB-MPC has no d statistics or diverged.
    """
    from trms_sim.model import nominal_model

    nom = nominal_model()
    b = {"d1": float(nom.B[2, 0]), "d2": float(nom.B[3, 1])}
    err: dict[str, float] = {}
    rms: dict[str, float] = {}
    joint: dict[str, float] = {}
    for stem, sr in results.items():
        ds = sr.dstats.get("dob_mpc")
        if ds is None or sr.metrics["dob_mpc"]["status"] != "ok":
            for d in (err, rms, joint):
                d.update({f"{stem}/d{i}": float("nan") for i in (1, 2)})
            continue
        e = {a: ds[a]["rmse_excl"] for a in ("d1", "d2")}
        r = {a: ds[a]["rms_d_excl"] for a in ("d1", "d2")}
        err.update({f"{stem}/{a}": v for a, v in e.items()})
        rms.update({f"{stem}/{a}": v for a, v in r.items()})
        joint.update({f"{stem}/{a}": v for a, v in input_equivalent_errors(e, r, b).items()})
    return err, rms, joint


def _rel(err: Mapping[str, float], rms: Mapping[str, float]) -> dict[str, float]:
    return {k: (e / rms[k] if rms[k] > 0 else float("nan")) for k, e in err.items()}


def verdict_claim1(step: ScenarioResult) -> Verdict:
    """Judge claim 1 on the step scenario (see :func:`claim1_outcome`)."""
    fi, fd, dist = far_segment(step)
    outcome, parts = claim1_parts(step)
    full_outcome, full_parts = claim1_parts(step, full_run=True)
    ev = [
        _window_rmse_text(step, parts),
        f"Farthest from x_d: the x2 segment from t = {fi['t_s']:g} s at r2 = {fi['level']:.4g} "
        f"rad, {dist:.3f} rad from x_d's x2 = π/16. IAE of x2 there: DOB-MPC {_g(fd['iae'])} "
        f"vs IMPC {_g(fi['iae'])} rad·s (ratio {_ratio_text(fd['iae'], fi['iae'])}: "
        f"*{parts['far']}*); overshoot DOB-MPC {fd['overshoot']:.3g} % vs IMPC "
        f"{fi['overshoot']:.3g} %; settled error (mean r − x over the last "
        f"{SETTLED_TAIL_S:g} s) DOB-MPC {_settled(fd['settled_error'])} vs IMPC "
        f"{_settled(fi['settled_error'])} rad.",
        _full_run_text(full_outcome, outcome, full_parts, "the full run"),
    ]
    return Verdict(
        "1",
        "The proposed DOB-MPC achieves improved tracking performance, whereas the conventional "
        "IMPC struggles to follow the reference when the operating point deviates "
        "significantly from the linearization point of the system.",
        outcome,
        "DOB-MPC *better* in RMSE x1, RMSE x2, and IAE x2 on the segment farthest from x_d.",
        ev,
    )


def verdict_claim2(results: Mapping[str, ScenarioResult]) -> tuple[Verdict, str]:
    """Judge claim 2 on both paper scenarios (see :func:`claim2_outcome`); also a table."""
    paper = {stem: results[stem] for stem in PAPER_SCENARIOS}
    err, rms, joint = claim2_cases(paper)
    rel = _rel(err, rms)
    outcome, ok = claim2_outcome(err, rms)
    passed = [k for k, v in ok.items() if v]
    failed = [k for k, v in ok.items() if not v]
    ev = [
        "Per-axis relative error with transients out (the rule's measure, RMSE(d̂_i − d_i) / "
        "RMS(d_i)): "
        + ", ".join(f"{k} {_g(rel[k], '{:.3g}')}" for k in rel)
        + f" (threshold {D_REL_TOL:g}).",
        ("Passing: " + ", ".join(passed) + ". " if passed else "No case passes. ")
        + ("Failing: " + ", ".join(failed) + "." if failed else "No case fails."),
    ]
    # The joint measure is already relative: against a unit scale the per-case test is v <= tol.
    joint_outcome, _ = claim2_outcome(joint, {k: 1.0 for k in joint})
    ev.append(
        "The former rule (each axis's error in input units against the input-equivalent d of "
        "both axes together: "
        + ", ".join(f"{k} {_g(v, '{:.3g}')}" for k, v in joint.items())
        + f") would give **{joint_outcome}**"
        + (
            ": the same outcome."
            if joint_outcome == outcome
            else f", not {outcome}: it scales the small d1 by d2's size, so it would pass even "
            "an estimate of d1 that is identically zero; the rule is per axis."
        )
    )
    ev.extend(_claim2_context(results))
    v = Verdict(
        "2",
        "The estimated disturbances are shown in Fig. 3, where the ESO successfully "
        "reconstructs the lumped disturbance (and, Fig. 5, the DOB accurately reconstructs the "
        "lumped disturbances).",
        outcome,
        f"RMSE(d̂_i − d_i) ≤ {D_REL_TOL:g} × RMS(d_i) on each axis of each scenario, transients "
        "out.",
        ev,
    )
    return v, _claim2_table(results, joint)


def _claim2_context(results: Mapping[str, ScenarioResult]) -> list[str]:
    """Return claim 2's evidence on the size of d1 against d2 and on the lag of d̂ behind d."""
    small = []
    for stem in PAPER_SCENARIOS:
        ds = results[stem].dstats["dob_mpc"]
        if ds["d2"]["rms_d"] > 0:
            small.append(f"{stem} d1 has RMS {ds['d1']['rms_d'] / ds['d2']['rms_d']:.2%} of d2's")
    ev = ["Size of d1 against d2: " + "; ".join(small) + "."]
    lag_explains = []
    for stem in PAPER_SCENARIOS:
        ds = results[stem].dstats["dob_mpc"]
        for i in (1, 2):
            s = ds[f"d{i}"]
            if s["rmse_lagged"] < 0.5 * s["rmse_excl"]:
                lag_explains.append(
                    f"{stem} d{i} (a delay of {s['lag_s'] * 1000:.0f} ms cuts the RMSE from "
                    f"{_g(s['rmse_excl'])} to {_g(s['rmse_lagged'])} rad/s²)"
                )
    if lag_explains:
        ev.append(
            "Where the error is mostly a delay of d̂ behind d (a pure shift halves it or "
            "better): " + "; ".join(lag_explains) + "."
        )
    return ev


def _claim2_table(results: Mapping[str, ScenarioResult], joint: Mapping[str, float]) -> str:
    """Return claim 2's table: the DOB-MPC's d̂ errors per scenario and axis."""
    from tools.docgen import markdown_table

    rows = []
    for stem in PAPER_SCENARIOS:
        ds = results[stem].dstats["dob_mpc"]
        for i in (1, 2):
            s = ds[f"d{i}"]
            rows.append(
                [
                    f"{stem} d{i}",
                    _g(s["rms_d"]),
                    _g(s["rmse"]),
                    _g(s["rel"], "{:.3g}"),
                    _g(s["rmse_excl"]),
                    _g(s["rel_excl"], "{:.3g}"),
                    _g(joint[f"{stem}/d{i}"], "{:.3g}"),
                    _g(s["peak"]),
                    _g(s["peak_excl"]),
                    f"{s['lag_s'] * 1000:.0f}"
                    + (" (search bound)" if s["lag_s"] >= MAX_LAG_S - 1e-9 else ""),
                    _g(s["rmse_lagged"]),
                ]
            )
    return markdown_table(
        [
            "case",
            "RMS d [rad/s²]",
            "RMSE all [rad/s²]",
            "rel. all",
            "RMSE transients out",
            "rel. transients out",
            "input-equivalent, transients out (former rule, not the rule)",
            "peak \\|err\\| all",
            "peak \\|err\\| transients out",
            "best lag [ms]",
            "RMSE at best lag",
        ],
        rows,
    )


def verdict_claim3(circle: ScenarioResult) -> Verdict:
    """Judge claim 3 on the circle scenario (see :func:`claim3_outcome`)."""
    wi = circle.windowed["impc"]
    amp = circle_amplitude(circle)
    outcome, parts = claim3_parts(circle)
    full_outcome, full_parts = claim3_parts(circle, full_run=True)
    thr = SIGNIFICANT_FRACTION * amp
    ev = [
        _window_rmse_text(circle, parts),
        f"Apart from the comparison, the IMPC's error is "
        f"{'significant' if parts['significant'] else 'not significant'}: "
        f"its RMSE is {_g(wi['rmse']['x1'])} (x1) and {_g(wi['rmse']['x2'])} (x2) rad against "
        f"the threshold {SIGNIFICANT_FRACTION:.0%} × {amp:g} rad = {thr:.4g} rad; its largest "
        f"|e| in the window is {_g(wi['max_abs_error']['x1'])} (x1), "
        f"{_g(wi['max_abs_error']['x2'])} (x2) rad.",
        _full_run_text(
            full_outcome,
            outcome,
            full_parts,
            f"the full run (which includes the start from rest at x1 = 0 while r1(0) = "
            f"{amp:g} rad)",
        ),
    ]
    return Verdict(
        "3",
        "The proposed DOB-MPC successfully follows the time-varying circular reference. On the "
        "other hand, the conventional IMPC struggles to follow the reference, resulting in a "
        "significant tracking error.",
        outcome,
        "DOB-MPC *better* in RMSE x1 and x2, and the IMPC's RMSE significant on some axis; the "
        "significance alone earns nothing.",
        ev,
    )


def judge(step: ScenarioResult, circle: ScenarioResult) -> dict[str, str]:
    """Return the outcome of claims 1, 2 and 3 on one (step, circle) pair, with divergences.

    Each value is the outcome (``holds`` / ``partly holds`` / ``does not hold``), followed by
    which controllers diverged in which run when any did (a diverged run's RMSE is NaN, the
    larger error under :func:`compare`).
    """
    try:
        o1, _ = claim1_parts(step)
    except (IndexError, ValueError):
        # A run that diverged before the far segment has no such segment: its IAE is NaN.
        ri, rd = step.windowed["impc"]["rmse"], step.windowed["dob_mpc"]["rmse"]
        o1, _ = claim1_outcome(rd, ri, float("nan"), float("nan"))
    err, rms, _ = claim2_cases({step.name: step, circle.name: circle})
    o2, _ = claim2_outcome(err, rms)
    o3, _ = claim3_parts(circle)
    out = {"1": o1, "2": o2, "3": o3}
    notes = []
    for sr in (step, circle):
        bad = [display_name(k) for k in ("impc", "dob_mpc") if sr.metrics[k]["status"] != "ok"]
        if bad:
            notes.append(f"{' and '.join(bad)} diverged in `{sr.name}`")
    if notes:
        for k, claim_runs in (("1", (step,)), ("2", (step, circle)), ("3", (circle,))):
            mine = [n for n in notes if any(f"`{r.name}`" in n for r in claim_runs)]
            if mine:
                out[k] += " (" + "; ".join(mine) + ")"
    return out


def _summary_table(
    v1: Verdict,
    v2: Verdict,
    v3: Verdict,
    results: Mapping[str, ScenarioResult],
    study: Mapping[str, Any] | None = None,
) -> str:
    from tools.docgen import markdown_table

    def ratios(sr: ScenarioResult, lab: str = "dob_mpc") -> str:
        w = sr.windowed
        return ", ".join(
            f"RMSE {a} {_ratio_text(w[lab]['rmse'][a], w['impc']['rmse'][a])}× IMPC's "
            f"({compare(w[lab]['rmse'][a], w['impc']['rmse'][a])})"
            for a in AXES
        )

    step, circle = results["paper_step"], results["paper_circle"]
    fi, fd, _ = far_segment(step)
    err, rms, _ = claim2_cases({s: results[s] for s in PAPER_SCENARIOS})
    rel = _rel(err, rms)
    sets = list((study or {}).get("judged", []))
    extra_head = [_set_name(title, plant, form) for title, plant, _, form in sets]

    def row(claim: str, outcome: str, evidence: str) -> list[str]:
        return [claim, f"**{outcome}**", *(f"**{j[claim[0]]}**" for _, _, j, _ in sets), evidence]

    rows = [
        row(
            "1 (steps)",
            v1.outcome,
            ratios(step) + f"; far-segment IAE x2 {_ratio_text(fd['iae'], fi['iae'])}× IMPC's",
        ),
        row(
            "2 (ESO reconstructs d)",
            v2.outcome,
            "per-axis relative d error, transients out: "
            + ", ".join(f"{k} {_g(v, '{:.3g}')}" for k, v in rel.items()),
        ),
        row("3 (circle)", v3.outcome, ratios(circle)),
    ]
    for stem in (s for s in BEYOND_SCENARIOS if s in results):  # all of them on the page
        sr = results[stem]
        text = ratios(sr)
        if stem == "noisy_sensors":
            du = {k: rms_du(sr.traj(k)) for k in ("impc", "dob_mpc")}
            miss = sr.metrics["impc"]["deadline_misses"]
            steps = sr.metrics["impc"]["control_steps"]
            text += (
                f"; input chatter rms Δu per step IMPC {du['impc'][0]:.3g} / {du['impc'][1]:.3g} N "
                f"against DOB-MPC {du['dob_mpc'][0]:.3g} / {du['dob_mpc'][1]:.3g} N; "
                f"IMPC calls over T_s: {miss} of {steps} (wall clock, this machine)"
            )
        rows.append([f"beyond: `{stem}`", "(no claim)", *("" for _ in sets), text])
    head = ["claim", "at the paper's weights, paper plant", *extra_head]
    return markdown_table([*head, "DOB-MPC against IMPC, at the paper's weights"], rows)


_PLANT_NAMES = {"ideal": "paper plant", "rig": "rig"}


def _set_name(title: str, plant: str, form: str = "paper") -> str:
    """How a weight set is named in the tables: its title, plant and controller form."""
    if plant == "rig" and form == "plant":
        return f"plant-mode, {title}, rig"
    return f"{title}, {_PLANT_NAMES[plant]}"


def _param_text(p: Mapping[str, Any] | None, controller: str) -> str:
    if p is None:
        return "none (no feasible trial)"
    if controller == "lqi" or p.get("nominal") == "plant":
        shown = {k: v for k, v in sorted(p.items()) if k != "nominal"}
        body = ", ".join(f"{k} = {v}" for k, v in shown.items()) or "the defaults"
        return ("" if controller == "lqi" else "nominal = plant, ") + body
    r = p.get("r_weights", [50.0, 10.0])
    txt = f"R = diag({_g(r[0])}, {_g(r[1])})" + (" on Δu" if controller == "impc" else " on u")
    if controller == "dob_mpc":
        txt += f", w_o = {_g(p.get('observer_bandwidth_rad_s', 40.0))} rad/s"
    return txt


def _defaults_cell(t: Mapping[str, Any]) -> str:
    """Return the cell of a tune's trial 0: its objective when feasible, else its status.

    A diverged trial's objective is over truncated runs: it is never shown as a number.
    """
    status = t.get("defaults_status")
    if status is None:  # a record without the status: say only what its counts make certain
        c = t.get("status_counts") or {}
        if not c.get("ok", 0):
            return "*infeasible* (objective not comparable)"
        if c.get("infeasible") or c.get("failed"):
            return "not recorded"
        status = "ok"
    if status == "ok":
        return _g(t.get("defaults_objective"))
    return f"*{status}* (objective not comparable)"


def _feasible_if_of(name: str) -> str:
    """Return a tune's feasibility from its file, for a record that does not state it."""
    from tools.reproduction.study import feasible_if

    return feasible_if(name) if (ROOT / "experiments" / "tune" / f"{name}.toml").is_file() else "–"


def _trial_counts(t: Mapping[str, Any]) -> str:
    c = t.get("status_counts") or {}
    div = t.get("diverged_trials")
    oob = t.get("out_of_bound_trials")
    if div is None or oob is None:
        return f"{c.get('ok', 0)} / {c.get('infeasible', 0)} (not split) / {c.get('failed', 0)}"
    return f"{c.get('ok', 0)} / {oob} / {div} / {c.get('failed', 0)}"


def _tune_row(
    name: str, t: Mapping[str, Any], ctrl: str, plant: str, from_file: bool = False
) -> list[str]:
    """Return one tune's row of the tune tables.

    Without ``feasible_if`` in its record, ``from_file`` reads it from the tune file (a record
    written by another tool from that file); otherwise the record predates the tracking bound,
    and its trials were feasible when no run diverged.
    """
    return [
        f"`experiments/tune/{name}.toml`",
        display_name(ctrl),
        _PLANT_NAMES[plant],
        _param_text(t.get("parameters"), ctrl),
        t.get("feasible_if")
        or (_feasible_if_of(name) if from_file else "no run diverges (recorded before the bound)"),
        _g(t.get("best_objective")),
        _g(t.get("feasible_median_objective")),
        _defaults_cell(t),
        _trial_counts(t),
    ]


_TUNE_HEAD = [
    "tune file",
    "controller",
    "plant",
    "tuned parameters",
    "feasible if",
    "objective, best feasible [1]",
    "objective, median of feasible [1]",
    "paper's / shipped weights (trial 0)",
    "trials feasible / out of bound / diverged / failed",
]


def _run_row(name: str, sr: ScenarioResult, labels: Sequence[str]) -> list[str]:
    """One run of the study: per controller, status, window RMSE and its ratio to holding."""
    cells = [name, f"`{sr.name}`"]
    for a in AXES:
        vals = []
        for k in labels:
            m = sr.metrics[k]
            vals.append("diverged" if m["status"] != "ok" else _g(sr.windowed[k]["rmse"][a]))
        cmp = compare(sr.windowed["dob_mpc"]["rmse"][a], sr.windowed["impc"]["rmse"][a])
        cells.append(" / ".join(vals) + f" ({cmp})")
    ok = [tracks(sr.metrics[k].get("rmse_vs_hold") or {}, sr.metrics[k]["status"]) for k in labels]
    cells.append(" / ".join("yes" if v else "no" for v in ok))
    return cells


def fair_study_section(study: Mapping[str, Any]) -> str:
    """Return the section "The fair comparison" (Markdown) from :func:`run_study`'s result."""
    from tools.docgen import markdown_table
    from tools.reproduction.study import RIG_CONTROLLERS, TUNES

    tuned, matched = study["tuned"], study["matched"]
    tune_table = markdown_table(
        _TUNE_HEAD,
        [_tune_row(name, tuned["tunes"][name], c, p) for (c, p), name in TUNES.items()],
    )
    vrows = [
        [_set_name(title, plant, form), *(j[k] for k in ("1", "2", "3"))]
        for title, plant, j, form in study["judged_all"]
    ]
    verdicts = markdown_table(["weights", "claim 1", "claim 2", "claim 3"], vrows)
    infeasible = [name for name in TUNES.values() if tuned["tunes"][name]["parameters"] is None]
    rig = study.get("rig") or {}
    out = [
        *_fair_intro(tuned, matched, rig),
        verdicts,
        "",
        "The tunes (trial run time: the summed wall-clock time of the trials' runs on the "
        "machine that ran them, "
        + ", ".join(
            f"{n} {_g(tuned['tunes'][n].get('trials_wall_time_s', float('nan')), '{:.0f}')} s"
            for n in TUNES.values()
        )
        + "); a diverged trial's objective is over truncated runs, so it enters neither the best "
        "nor the median and is counted apart:",
        "",
        tune_table,
        "",
    ]
    rig_tunes = [(c, rig[c]) for c in RIG_CONTROLLERS if c in rig and rig[c].record is not None]
    if rig_tunes:
        out += [
            "The rig tunes of the plant-mode controllers, from their record:",
            "",
            markdown_table(
                _TUNE_HEAD,
                [_tune_row(str(w.tune), w.record or {}, c, "rig", True) for c, w in rig_tunes],
            ),
            "",
        ]
    if infeasible:
        out += [
            "No trial of "
            + ", ".join(f"`{n}`" for n in infeasible)
            + " was feasible, so there are no tuned weights to judge there: the verdict row "
            "says so.",
            "",
        ]
    out += ["The runs behind the verdicts (verdict windows as in the scenario table):", ""]
    out += [_fair_runs_table(study)]
    return "\n".join(out)


def _fair_runs_table(study: Mapping[str, Any]) -> str:
    """Return the table of the runs behind the fair comparison's verdicts."""
    from tools.docgen import markdown_table

    mrows = []
    for title, plant, (step, circle), params, form in study["runs"]:
        labels = ["impc", "dob_mpc", *(["lqi"] if "lqi" in step.metrics else [])]
        for sr in (step, circle):
            row = _run_row(_set_name(title, plant, form), sr, labels)
            mrows.append(
                [
                    row[0],
                    row[1],
                    "; ".join(
                        f"{display_name(k)}: {_param_text(pp, k)}"
                        for k, pp in zip(labels, params, strict=False)
                    ),
                    *row[2:],
                ]
            )
    return markdown_table(
        [
            "weights",
            "run",
            "parameters",
            "RMSE x1 (window) [rad], IMPC / DOB-MPC [/ LQI] (DOB-MPC vs IMPC)",
            "RMSE x2 (window) [rad], likewise",
            "tracks (whole run), likewise",
        ],
        mrows,
    )


def _fair_intro(
    tuned: Mapping[str, Any], matched: Mapping[str, Any], rig: Mapping[str, Any]
) -> list[str]:
    """Return the fair comparison's opening: how each set of weights was chosen."""
    from tools.reproduction.study import RIG_CONTROLLERS

    tg, ach = matched["target"], matched["achieved"]
    return [
        "## The fair comparison: the same claims at other weights",
        "",
        "The paper's weights do not make equally fast loops (disagreement 1 below), so each "
        "claim is judged again at weights chosen by the same criterion for both controllers:",
        "",
        f"- **Tuned** (equal budgets): each controller tuned by `trms tune` "
        f"([tuning.md](tuning.md)) with the same objective (RMSE x1 + RMSE x2 over the whole run "
        f"of both scenarios, weight 1/rad), the same constraints (no divergence, and both runs "
        f"tracking: RMSE ≤ {TRACKING_BOUND:g} × holding still on each angle) and the same "
        f"budget of **{tuned['trials']} trials** ({tuned['workers']} Dask workers; trial 0 is the "
        "paper's weights, then TPE: optuna's 10 random start-up trials, then its model). A "
        "larger `--trials` with `--resume` refines a tune from where it stopped. The IMPC "
        "searches R "
        "(on Δu) in [0.05, 5000] × [0.01, 1000], the DOB-MPC R (on u) in the same ranges and "
        "w_o in [5, 200] rad/s; Q and P stay at the paper's. The tuned parameters are kept in "
        "`docs/data/tuned.json`; the tunes' folders are under `runs/reproduction/tune/`, and a "
        "re-run resumes them.",
        "- **Matched speed**: the IMPC at the paper's weights, the DOB-MPC's R chosen "
        "(bisection on log R_ii, `matched_speed_r`) so that the slowest pole of each axis of "
        "its nominal loop G − H K_x equals the IMPC's: R = diag("
        f"{_g(matched['r_weights'][0])}, {_g(matched['r_weights'][1])}) on u, slowest |Re s| "
        f"{ach[1]:.2f} / {ach[2]:.2f} rad/s against the IMPC's {tg[1]:.2f} / {tg[2]:.2f} "
        "(axis 1 / axis 2).",
        "- **The real rig** (`experiments/rig_step.toml`, `rig_circle.toml`, "
        "[model.md](model.md)): the paper's controllers as printed (eq. (3): four states, "
        "thrust inputs, 1 ms period) at the paper's weights, which do not fly it; and the "
        "controllers that do, the IMPC and the DOB-MPC designed on the rig's own linearisation "
        '(`nominal = "plant"`, [impc.md](impc.md), [dob_mpc.md](dob_mpc.md)), judged by the '
        "same rules, with the LQI ([lqi.md](lqi.md)) beside them as a baseline (no claim is "
        "about it). Their weights:",
        "",
        *[f"  - {display_name(c)}: {rig[c].source}." for c in RIG_CONTROLLERS if c in rig],
        "",
        "Verdicts, by the rules above:",
        "",
    ]


def _rig_figures(study: Mapping[str, Any], figs: Figures, fig: Callable[[str, str], str]) -> str:
    """Return the plant-mode rig runs' tracking figures, when they were drawn."""
    out: list[str] = []
    for title, plant, pair, _params, form in study["runs"]:
        if plant != "rig" or form != "plant":
            continue
        if not out:
            out += [
                "### The real rig: the controllers that fly it",
                "",
                "The runs behind the rig's plant-mode verdicts, with the LQI beside them. Inputs "
                "are the control voltages [V]; the d rows are the DOB-MPC's estimate against "
                "its own model's truth (`design_disturbance`).",
                "",
            ]
        for sr in pair:
            if f"{sr.name}_tracking" in figs.paths:
                out += [
                    fig(
                        f"{sr.name}_tracking",
                        f"`{sr.name}`: the real rig, plant-mode controllers ({title}) and the "
                        "LQI: x1 with r1, u1, x2 with r2, u2 (inputs in volts).",
                    ),
                    "",
                ]
            out += [_metrics_table(sr, ["impc", "dob_mpc", "lqi"]), ""]
    return "\n".join(out)


def _verdict_md(v: Verdict) -> str:
    lines = [f"### Claim {v.claim}: **{v.outcome}**", "", f"> {v.quote}", "", f"Rule: {v.rule}", ""]
    lines += [f"- {e}" for e in v.evidence]
    return "\n".join(lines)


# ------------------------------------------------------------------ disagreements
def _slowest(ps: Sequence[complex]) -> float:
    return min(-p.real for p in ps) if ps else float("nan")


def _disagreement_weights(step: ScenarioResult) -> str:
    from trms_sim.controller import make
    from trms_sim.model import nominal_model
    from trms_sim.params import TABLE1

    nom = nominal_model(TABLE1)
    pi = impc_closed_loop_poles(make("impc", nom, {}), nom)
    pd = dob_mpc_closed_loop_poles(make("dob_mpc", nom, {}), nom)
    poles = _poles_table(pi, pd)
    mi, md = step.metrics["impc"], step.metrics["dob_mpc"]
    meas = _step_measured_table(mi, md)
    r1 = _slowest(pi[1]) / _slowest(pd[1])
    r2 = _slowest(pi[2]) / _slowest(pd[2])
    s_i, s_d = mi["settling_time_2pct_s"]["x1"], md["settling_time_2pct_s"]["x1"]
    faster = r1 > 1.0
    consistent = s_i is not None and s_d is not None and ((s_i < s_d) == faster)
    sentence = (
        f"On the nominal model the IMPC's slowest axis-1 pole is {r1:.1f}× "
        f"{'faster' if faster else 'slower'} than the DOB-MPC's, and on axis 2 {r2:.1f}× "
        f"{'faster' if r2 > 1 else 'slower'}. "
        + (
            "The measured x1 settling times order the same way."
            if consistent
            else "The measured x1 settling times do not order the same way."
        )
    )
    return "\n\n".join(
        [
            'The paper compares the controllers "under identical conditions, including … '
            'penalty matrices". But eq. (5) weights the input *increment* Δu_k with R, and '
            "eq. (7) the *absolute* input u_k (including the thrust that holds the beam up), so "
            "the same R need not give loops of the same speed. The two loops, linearised on the "
            "nominal model they "
            "were designed on (the IMPC's unconstrained first move; the DOB-MPC's state "
            "feedback), have these poles (`impc_closed_loop_poles`, "
            "`dob_mpc_closed_loop_poles`):",
            poles,
            sentence,
            meas,
        ]
    )


def _disagreement_model(step: ScenarioResult) -> str:
    from trms_sim.model import OPERATING_POINT, nominal_model
    from trms_sim.plant import Plant

    nom = nominal_model()
    plant = Plant()
    A, B = plant.linearize(OPERATING_POINT, np.zeros(2))
    setpoints = sorted({float(v) for v in np.unique(step.traj("impc").r[:, 1])})
    jac, wrong_sign = _jacobian_table(nom, plant, A, B, setpoints)
    dtrue = step.traj("dob_mpc").d_true
    ratio = nom.A[3, 1] / A[3, 1]
    seg_i = segment_stats(step.traj("impc"), 1)
    seg_d = segment_stats(step.traj("dob_mpc"), 1)
    seg = _segment_table(seg_i, seg_d)
    near = min(range(len(seg_i)), key=lambda k: abs(seg_i[k]["level"] - OPERATING_POINT[1]))
    far = max(range(len(seg_i)), key=lambda k: abs(seg_i[k]["level"] - OPERATING_POINT[1]))
    return "\n\n".join(
        [
            "Errata 5 and 6 of [model.md](model.md): the nominal A, B of eq. (3) are not the "
            "Jacobian of the plant at x_d. Computed here from `nominal_model()` and the MuJoCo "
            "plant:",
            jac,
            f"The paper's A[4,2] is {ratio:.2f}× the plant's at x_d"
            + (
                ", and of the opposite sign at the setpoint(s) x2 = "
                + ", ".join(f"{x:.4g}" for x in wrong_sign)
                + " rad. "
                if wrong_sign
                else ". "
            )
            + "The constant part of gravity is not in the model "
            "at all, so it is in d: in the step run (DOB-MPC) the true d2 spans "
            f"[{np.nanmin(dtrue[:, 1]):.4g}, {np.nanmax(dtrue[:, 1]):.4g}] rad/s² and d1 "
            f"[{np.nanmin(dtrue[:, 0]):.4g}, {np.nanmax(dtrue[:, 0]):.4g}] rad/s². The IMPC "
            "handles the same model error with its embedded integrator (eq. 4 works on Δx and "
            "y, so a constant model error at a setpoint is removed), and the paper's "
            '"struggles far from x_d" can be checked segment by segment on x2 (the segments '
            "differ in step size as well as in distance, so the per-radian IAE is indicative "
            "only):",
            seg,
            f"IMPC's x2 IAE per radian of step is {_g(seg_i[near]['iae_per_rad'])} s on the "
            f"segment nearest x_d (r2 = {seg_i[near]['level']:.4g} rad) and "
            f"{_g(seg_i[far]['iae_per_rad'])} s on the farthest (r2 = "
            f"{seg_i[far]['level']:.4g} rad), "
            f"{_ratio_text(seg_i[far]['iae_per_rad'], seg_i[near]['iae_per_rad'])}× as much "
            f"(DOB-MPC: {_ratio_text(seg_d[far]['iae_per_rad'], seg_d[near]['iae_per_rad'])}×); "
            "its largest settled error over the segments is "
            f"{_settled(max(abs(s['settled_error']) for s in seg_i))} rad.",
        ]
    )


def _poles_table(pi: Mapping[int, Sequence[complex]], pd: Mapping[int, Sequence[complex]]) -> str:
    """Return the table of both loops' poles per axis (IMPC ``pi``, DOB-MPC ``pd``)."""
    from tools.docgen import markdown_table

    rows = [
        [
            f"axis {a} (x{a}, u{a})",
            _poles(pi[a]),
            _poles(pd[a]),
            f"{_slowest(pi[a]):.2f}",
            f"{_slowest(pd[a]):.2f}",
        ]
        for a in (1, 2)
    ]
    poles = markdown_table(
        [
            "axis",
            "IMPC loop poles [rad/s]",
            "DOB-MPC G − H K_x poles [rad/s]",
            "IMPC slowest \\|Re s\\|",
            "DOB-MPC slowest \\|Re s\\|",
        ],
        rows,
    )
    return poles


def _step_measured_table(mi: Mapping[str, Any], md: Mapping[str, Any]) -> str:
    """Return the step scenario's measured speed and effort, IMPC ``mi`` and DOB-MPC ``md``."""
    from tools.docgen import markdown_table

    return markdown_table(
        ["step scenario, measured", "IMPC", "DOB-MPC"],
        [
            [
                "settling 2 % x1, worst step [s]",
                _g(mi["settling_time_2pct_s"]["x1"], "{:.3g}"),
                _g(md["settling_time_2pct_s"]["x1"], "{:.3g}"),
            ],
            [
                "settling 2 % x2, worst step [s]",
                _g(mi["settling_time_2pct_s"]["x2"], "{:.3g}"),
                _g(md["settling_time_2pct_s"]["x2"], "{:.3g}"),
            ],
            [
                "control energy u1 [N²·s]",
                _g(mi["control_energy"]["u1"]),
                _g(md["control_energy"]["u1"]),
            ],
            [
                "saturated u1 [% of steps]",
                _pct(mi["saturation_fraction"]["u1"]),
                _pct(md["saturation_fraction"]["u1"]),
            ],
        ],
    )


def _jacobian_table(
    nom: Any, plant: Any, A: np.ndarray, B: np.ndarray, setpoints: Sequence[float]
) -> tuple[str, list[float]]:
    """Return the table of eq. (3)'s A, B against the plant's Jacobian A, B at x_d and more.

    Also the setpoints x2 [rad] where ∂ẋ4/∂x2 has the opposite sign to eq. (3)'s.
    """
    from tools.docgen import markdown_table
    from trms_sim.model import OPERATING_POINT

    rows = [
        ["A[4,2] = ∂ẋ4/∂x2 [1/s²]", f"{nom.A[3, 1]:.5g}", f"{A[3, 1]:.5g}"],
        ["A[3,3] [1/s]", f"{nom.A[2, 2]:.5g}", f"{A[2, 2]:.5g}"],
        ["A[4,4] [1/s]", f"{nom.A[3, 3]:.5g}", f"{A[3, 3]:.5g}"],
        ["B[3,1] [rad/(s²·N)]", f"{nom.B[2, 0]:.5g}", f"{B[2, 0]:.5g}"],
        ["B[4,2] [rad/(s²·N)]", f"{nom.B[3, 1]:.5g}", f"{B[3, 1]:.5g}"],
    ]
    wrong_sign = []
    for x2 in setpoints:
        As, _ = plant.linearize([OPERATING_POINT[0], x2, 0.0, 0.0], np.zeros(2))
        if As[3, 1] * nom.A[3, 1] < -1e-12:
            wrong_sign.append(x2)
        rows.append(
            [f"∂ẋ4/∂x2 at the setpoint x2 = {x2:.4g} rad", f"{nom.A[3, 1]:.5g}", f"{As[3, 1]:.5g}"]
        )
    jac = markdown_table(
        ["entry", "paper nominal (eq. 3)", "MuJoCo plant (`Plant.linearize`)"], rows
    )
    return jac, wrong_sign


def _segment_table(seg_i: Sequence[Mapping[str, Any]], seg_d: Sequence[Mapping[str, Any]]) -> str:
    """Return the table of the x2 step segments, IMPC ``seg_i`` beside DOB-MPC ``seg_d``."""
    from tools.docgen import markdown_table
    from trms_sim.figures.runs import display_name
    from trms_sim.model import OPERATING_POINT

    seg_rows = []
    for si, sd in zip(seg_i, seg_d, strict=True):
        seg_rows.append(
            [
                f"{si['t_s']:g}",
                f"{si['level']:.4g}",
                f"{abs(si['level'] - OPERATING_POINT[1]):.3f}",
                f"{si['step']:.4g}",
                _g(si["iae_per_rad"]),
                _g(sd["iae_per_rad"]),
                f"{si['overshoot']:.3g}",
                f"{sd['overshoot']:.3g}",
                _settled(si["settled_error"]),
                _settled(sd["settled_error"]),
                f"{si['saturated_ms']:.0f}",
                f"{sd['saturated_ms']:.0f}",
            ]
        )
    return markdown_table(
        [
            "x2 segment from [s]",
            "r2 [rad]",
            "\\|r2 − π/16\\| [rad]",
            "step [rad]",
            f"IAE/\\|step\\| {display_name('impc')} [s]",
            f"IAE/\\|step\\| {display_name('dob_mpc')} [s]",
            "overshoot IMPC [%]",
            "overshoot DOB-MPC [%]",
            "settled r − x IMPC [rad]",
            "settled r − x DOB-MPC [rad]",
            "u2 at a limit IMPC [ms]",
            "u2 at a limit DOB-MPC [ms]",
        ],
        seg_rows,
    )


def _disagreement_u_penalty(results: Mapping[str, ScenarioResult]) -> str:
    from controllers.dob_mpc import DOBMPC
    from tools.docgen import markdown_table
    from trms_sim.controller import make
    from trms_sim.model import nominal_model

    nom = nominal_model()
    paper = make("dob_mpc", nom, {})
    of = make("dob_mpc", nom, {"variant": "offset_free"})
    # The registry's dob_mpc is this project's DOB-MPC (its entry point).
    assert isinstance(paper, DOBMPC) and isinstance(of, DOBMPC)
    off_p, off_o = rest_offset_per_unit_d(paper, nom), rest_offset_per_unit_d(of, nom)
    # u = … − K_d d cancels d exactly on the nominal model when K_d = B_ii⁻¹ (B_d = I there).
    full = 1.0 / np.array([nom.B[2, 0], nom.B[3, 1]])
    closed = markdown_table(
        [
            "axis",
            "rest r − y per unit d, paper [rad per rad/s²]",
            "same, offset-free",
            "K_d paper [N per rad/s²]",
            "K_d offset-free",
            "full compensation 1/B_ii",
        ],
        [
            [
                f"{i + 1}",
                f"{off_p[i]:.3g}",
                f"{0.0 if abs(off_o[i]) < 1e-12 else off_o[i]:.2g}",
                f"{paper.K_d[i, i]:.4g}",
                f"{of.K_d[i, i]:.4g}",
                f"{full[i]:.4g}",
            ]
            for i in range(2)
        ],
    )
    rows = []
    for stem in ("paper_step", "gust", "mismatch"):
        sr = results[stem]
        cells = [f"`{stem}`"]
        for lab in CONTROLLERS:
            tr = sr.traj(lab)
            worst = [max(abs(s["settled_error"]) for s in segment_stats(tr, ax)) for ax in (0, 1)]
            cells.append(f"{_settled(worst[0])} / {_settled(worst[1])}")
        for a in AXES:
            o = compare(
                sr.windowed["dob_mpc_offset_free"]["rmse"][a], sr.windowed["dob_mpc"]["rmse"][a]
            )
            cells.append(o)
        rows.append(cells)
    measured = markdown_table(
        [
            "scenario",
            "IMPC worst settled \\|r − x\\| x1 / x2 [rad]",
            "DOB-MPC",
            "DOB-MPC (offset-free)",
            "offset-free vs paper, RMSE x1",
            "offset-free vs paper, RMSE x2",
        ],
        rows,
    )
    of_zero = bool(np.all(np.abs(off_o) < 1e-9))
    return "\n\n".join(
        [
            "Eq. (7) penalises ‖u‖_R, not ‖u − u_ss‖_R, so even with a perfect d̂ the "
            "paper's DOB-MPC rests off the reference under a constant d "
            "(`rest_offset_per_unit_d`, the closed-form rest point on the nominal model): "
            f"{abs(off_p[0]):.3g} rad of x1 and {abs(off_p[1]):.3g} rad of x2 per rad/s² of d"
            + (
                ", while the offset-free variant rests on the reference:"
                if of_zero
                else "; the offset-free variant does not remove it on the nominal model:"
            ),
            closed,
            "Measured: the settled error (mean r − x over the last "
            f"{SETTLED_TAIL_S:g} s of each reference segment, worst segment) and the "
            "variants' RMSE compared with the same rule (offset-free against paper):",
            measured,
        ]
    )


def _disagreement_saturation(step: ScenarioResult, sweep: ScenarioResult) -> str:
    fi, fd, _ = far_segment(step)
    over = [
        sweep.metrics[f"dob_mpc_wo{w:g}"]["overshoot_percent"]["x2"] for w in SWEEP_BANDWIDTHS_RAD_S
    ]
    lo, hi = min(over), max(over)
    default = step.metrics["dob_mpc"]["overshoot_percent"]["x2"]
    flat = (hi - lo) <= 0.25 * max(abs(default), 1e-12)
    return (
        'The paper says the DOB-MPC "includes actuator saturation in the control action": '
        "its law is computed without the bounds and clipped, while the IMPC's QP plans with "
        f"them. On the x2 step farthest from x_d (t = {fi['t_s']:g} s) u2 sits at a limit for "
        f"{fd['saturated_ms']:.0f} ms under DOB-MPC and {fi['saturated_ms']:.0f} ms under "
        f"IMPC, and the x2 overshoot there is {fd['overshoot']:.3g} % against "
        f"{fi['overshoot']:.3g} %. Across the observer sweep (w_o = "
        f"{SWEEP_BANDWIDTHS_RAD_S[0]:g}–{SWEEP_BANDWIDTHS_RAD_S[-1]:g} rad/s) DOB-MPC's worst "
        f"x2 overshoot stays within {lo:.3g}–{hi:.3g} % "
        + (
            "(within 25 % of the default's), so a faster d̂ does not remove it: it is not the "
            "observer's lag. The longer saturation of the clipped law is consistent with it "
            "being the cause, but this comparison alone does not prove it."
            if flat
            else "(more than 25 % of the default's spread), so the observer speed does change it."
        )
    )


def _sweep_table(sr: ScenarioResult, impc: ScenarioResult) -> str:
    from tools.docgen import markdown_table

    steps = any(
        c is not None and c.type == "step_schedule"
        for c in (sr.exp.references.x1, sr.exp.references.x2)
    )
    rows = []

    def du(tr: Trajectory, i: int) -> float:
        return rms_du(tr)[i]

    for w in SWEEP_BANDWIDTHS_RAD_S:
        k = f"dob_mpc_wo{w:g}"
        tr, m, ds = sr.traj(k), sr.metrics[k], sr.dstats[k]
        row = [f"{w:g}", _g(sr.windowed[k]["rmse"]["x1"]), _g(sr.windowed[k]["rmse"]["x2"])]
        if steps:
            row.append(_g(m["overshoot_percent"]["x2"], "{:.3g}"))
        row += [
            _g(ds["d1"]["rel_excl"], "{:.3g}"),
            _g(ds["d2"]["rel_excl"], "{:.3g}"),
            f"{ds['d1']['lag_s'] * 1000:.0f} / {ds['d2']['lag_s'] * 1000:.0f}",
            f"{du(tr, 0):.3g} / {du(tr, 1):.3g}",
            m["status"],
        ]
        rows.append(row)
    ti = impc.traj("impc")
    row = ["IMPC", _g(impc.windowed["impc"]["rmse"]["x1"]), _g(impc.windowed["impc"]["rmse"]["x2"])]
    if steps:
        row.append(_g(impc.metrics["impc"]["overshoot_percent"]["x2"], "{:.3g}"))
    row += ["–", "–", "–", f"{du(ti, 0):.3g} / {du(ti, 1):.3g}", impc.metrics["impc"]["status"]]
    rows.append(row)
    head = ["w_o [rad/s]", "RMSE x1 (window) [rad]", "RMSE x2 (window) [rad]"]
    if steps:
        head.append("overshoot x2 [%]")
    head += [
        "rel. d1 err",
        "rel. d2 err",
        "best lag d1 / d2 [ms]",
        "rms Δu per step u1 / u2 [N]",
        "status",
    ]
    return markdown_table(head, rows)


def _sweep_summary(
    sweeps: Mapping[str, ScenarioResult], results: Mapping[str, ScenarioResult]
) -> str:
    lines = []
    for stem, sr in sweeps.items():
        impc = results[stem].windowed["impc"]["rmse"]
        labels = [f"dob_mpc_wo{w:g}" for w in SWEEP_BANDWIDTHS_RAD_S]
        best = {a: min(labels, key=lambda k: sr.windowed[k]["rmse"][a]) for a in AXES}
        wins = [
            k
            for k in labels
            if all(compare(sr.windowed[k]["rmse"][a], impc[a]) == "better" for a in AXES)
        ]
        best_d = {i: min(labels, key=lambda k: sr.dstats[k][f"d{i}"]["rel_excl"]) for i in (1, 2)}
        passes_d = [
            k for k in labels if all(sr.dstats[k][f"d{i}"]["rel_excl"] <= D_REL_TOL for i in (1, 2))
        ]
        lines.append(
            f"- `{stem}`: lowest RMSE x1 at w_o = {best['x1'][len('dob_mpc_wo') :]} rad/s "
            f"({_g(sr.windowed[best['x1']]['rmse']['x1'])} rad; IMPC {_g(impc['x1'])}), "
            f"lowest RMSE x2 at w_o = {best['x2'][len('dob_mpc_wo') :]} rad/s "
            f"({_g(sr.windowed[best['x2']]['rmse']['x2'])} rad; IMPC {_g(impc['x2'])}); "
            + "across w_o RMSE x1 spans "
            + "–".join(_g(f(sr.windowed[k]["rmse"]["x1"] for k in labels)) for f in (min, max))
            + " rad and RMSE x2 "
            + "–".join(_g(f(sr.windowed[k]["rmse"]["x2"] for k in labels)) for f in (min, max))
            + " rad. "
            + (
                "DOB-MPC is *better* than the IMPC on both axes at w_o = "
                + ", ".join(k[len("dob_mpc_wo") :] for k in wins)
                + " rad/s. "
                if wins
                else "At no swept w_o is DOB-MPC *better* than the IMPC on both axes. "
            )
            + "Lowest relative d error: d1 at w_o = "
            + f"{best_d[1][len('dob_mpc_wo') :]} rad/s "
            + f"({_g(sr.dstats[best_d[1]]['d1']['rel_excl'], '{:.3g}')}), d2 at w_o = "
            + f"{best_d[2][len('dob_mpc_wo') :]} rad/s "
            + f"({_g(sr.dstats[best_d[2]]['d2']['rel_excl'], '{:.3g}')}). "
            + (
                "The d-reconstruction rule passes on both axes at w_o = "
                + ", ".join(k[len("dob_mpc_wo") :] for k in passes_d)
                + " rad/s."
                if passes_d
                else "At no swept w_o does the d-reconstruction rule pass on both axes."
            )
        )
    return "\n".join(lines)


# ------------------------------------------------------------------ beyond the paper
def _comparison_sentence(sr: ScenarioResult) -> str:
    from trms_sim.figures.runs import display_name

    parts = []
    for lab in ("dob_mpc", "dob_mpc_offset_free"):
        cmp = {
            a: compare(sr.windowed[lab]["rmse"][a], sr.windowed["impc"]["rmse"][a]) for a in AXES
        }
        parts.append(
            f"{display_name(lab)} against IMPC over {sr.window_text}: RMSE x1 "
            f"{_g(sr.windowed[lab]['rmse']['x1'])} vs {_g(sr.windowed['impc']['rmse']['x1'])} "
            f"rad (*{cmp['x1']}*), RMSE x2 {_g(sr.windowed[lab]['rmse']['x2'])} vs "
            f"{_g(sr.windowed['impc']['rmse']['x2'])} rad (*{cmp['x2']}*)."
        )
    du = {k: rms_du(sr.traj(k)) for k in CONTROLLERS}
    parts.append(
        "Input chatter, rms Δu per step (u1 / u2): "
        + ", ".join(f"{display_name(k)} {du[k][0]:.3g} / {du[k][1]:.3g} N" for k in CONTROLLERS)
        + "."
    )
    misses = {k: sr.metrics[k]["deadline_misses"] for k in CONTROLLERS}
    if any(misses.values()):
        parts.append(
            "Controller calls longer than T_s: "
            + ", ".join(
                f"{display_name(k)} {misses[k]} (p99 {_us(sr.metrics[k]['compute_time_s']['p99'])}"
                " µs)"
                for k in CONTROLLERS
            )
            + "."
        )
    diverged = [k for k in CONTROLLERS if sr.metrics[k]["status"] != "ok"]
    if diverged:
        parts.append(
            "Diverged: " + "; ".join(f"{k}: {sr.metrics[k]['failure']}" for k in diverged) + "."
        )
    return " ".join(parts)


def _offset_free_summary(results: Mapping[str, ScenarioResult]) -> str:
    from tools.docgen import markdown_table

    rows = []
    for stem, sr in results.items():
        w = sr.windowed
        row = [f"`{stem}`"]
        for a in AXES:
            row += [
                _g(w["impc"]["rmse"][a]),
                _g(w["dob_mpc"]["rmse"][a]),
                _g(w["dob_mpc_offset_free"]["rmse"][a]),
                compare(w["dob_mpc_offset_free"]["rmse"][a], w["dob_mpc"]["rmse"][a]),
            ]
        rows.append(row)
    head = ["scenario"]
    for a in AXES:
        head += [f"RMSE {a} IMPC", f"{a} DOB-MPC", f"{a} offset-free", f"{a}: offset-free vs paper"]
    return markdown_table(head, rows)


TEMPLATE = Path(__file__).with_name("template.md")
"""The page's fixed prose, with ``{{name}}`` placeholders for the generated sections."""
_PLACEHOLDER = re.compile(r"\{\{(\w+)\}\}")


def render(template: str, values: Mapping[str, str]) -> str:
    """Fill every ``{{name}}`` of ``template`` with ``values[name]``.

    Raises:
        KeyError: a placeholder has no value, or a value has no placeholder (a section that
            would silently be lost).
    """
    names = set(_PLACEHOLDER.findall(template))
    missing, unused = names - set(values), set(values) - names
    if missing or unused:
        raise KeyError(f"template placeholders missing {sorted(missing)}, unused {sorted(unused)}")
    return _PLACEHOLDER.sub(lambda m: values[m.group(1)].rstrip("\n"), template)


def _beyond_sections(results: Mapping[str, ScenarioResult], fig: Callable[[str, str], str]) -> str:
    titles = {
        "gust": "(1) External gusts",
        "mismatch": "(2) Plant/model mismatch",
        "noisy_sensors": "(3) Sensor noise and quantisation",
    }
    out: list[str] = []
    for stem in BEYOND_SCENARIOS:
        sr = results[stem]
        out += [
            f"### {titles[stem]}: `{stem}`",
            "",
            sr.exp.description,
            "",
            fig(f"{stem}_tracking", f"{stem}: x1 with r1, u1, x2 with r2, u2."),
            "",
            fig(f"{stem}_disturbance", f"{stem}: true and estimated d1, d2."),
            "",
            _metrics_table(sr, CONTROLLERS),
            "",
            _comparison_sentence(sr),
            "",
        ]
    return "\n".join(out)


def build_document(
    results: Mapping[str, ScenarioResult],
    sweeps: Mapping[str, ScenarioResult],
    figs: Figures,
    doc_path: Path,
    runs_dir: Path,
    study: Mapping[str, Any] | None = None,
) -> str:
    """Return the text of ``docs/reproduction.md`` (``template.md`` filled in).

    Args:
        results: the main run of each scenario, by stem.
        sweeps: the observer-bandwidth sweep of each swept scenario, by stem.
        figs: the figures written (:func:`tools.reproduction.figures.write_figures`).
        doc_path: where the page goes (figure links are relative to it).
        runs_dir: the runs folder (named in the page).
        study: the fair study's results (:func:`run_study`); None leaves its section out.
    """
    import functools
    import os

    fig = functools.partial(_figure_block, figs, doc_path.parent)
    step, circle = results["paper_step"], results["paper_circle"]
    v1 = verdict_claim1(step)
    v2, d_table = verdict_claim2(results)
    v3 = verdict_claim3(circle)
    try:
        runs_txt = Path(os.path.relpath(runs_dir, ROOT)).as_posix()
    except ValueError:
        runs_txt = str(runs_dir)
    values = {
        "command": COMMAND,
        "runs_dir": runs_txt,
        "summary_table": _summary_table(v1, v2, v3, results, study),
        "table1": _table1(),
        "scenario_table": _scenario_table(
            [results[s] for s in (*PAPER_SCENARIOS, *BEYOND_SCENARIOS)]
        ),
        "controller_setup": _controller_setup(),
        "rules_text": _rules_text(),
        **_paper_figures(fig),
        "metrics_paper_step": _metrics_table(step, CONTROLLERS),
        "metrics_paper_circle": _metrics_table(circle, CONTROLLERS),
        "exclude_ms": f"{EXCLUDE_AFTER_JUMP_S * 1000:g}",
        "max_lag_ms": f"{MAX_LAG_S * 1000:g}",
        "d_table": d_table,
        "verdict_1": _verdict_md(v1),
        "verdict_2": _verdict_md(v2),
        "verdict_3": _verdict_md(v3),
        "fair_study": fair_study_section(study) if study else "",
        "rig_figures": _rig_figures(study, figs, fig) if study else "",
        "disagreement_weights": _disagreement_weights(step),
        "disagreement_model": _disagreement_model(step),
        "disagreement_u_penalty": _disagreement_u_penalty(results),
        "disagreement_saturation": _disagreement_saturation(step, sweeps["paper_step"]),
        "sweep_summary": _sweep_summary(sweeps, results),
        "beyond_scenarios": _beyond_sections(results, fig),
        "sweep_bandwidths": ", ".join(f"{w:g}" for w in SWEEP_BANDWIDTHS_RAD_S),
        "sweep_tables": "\n\n".join(
            f"`{stem}`:\n\n{_sweep_table(sr, results[stem])}" for stem, sr in sweeps.items()
        ),
        "offset_free_summary": _offset_free_summary(results),
    }
    text = render(TEMPLATE.read_text(), values)
    # An empty section leaves a run of blank lines: collapse them, as the page never has two.
    text = re.sub(r"\n{3,}", "\n\n", text)
    return text.rstrip() + "\n"


def _figure_block(figs: Figures, md_dir: Path, name: str, caption: str) -> str:
    """Return the Markdown of figure ``name``: its PNGs, the caption, links to the SVGs.

    Links are relative to ``md_dir``, the folder of the page.
    """
    import os

    pngs = figs.paths[name]
    imgs = "\n\n".join(f"![{p.stem}]({Path(os.path.relpath(p, md_dir)).as_posix()})" for p in pngs)
    svgs = ", ".join(
        f"[{p.stem}.svg]({Path(os.path.relpath(p.with_suffix('.svg'), md_dir)).as_posix()})"
        for p in pngs
    )
    return f"{imgs}\n\n*{caption}* (vector: {svgs})"


def _paper_figures(fig: Callable[[str, str], str]) -> dict[str, str]:
    """Return the template's values of the paper's figures and of the w_o sweep's."""
    return {
        "fig_paper_step_tracking": fig(
            "paper_step_tracking", "Fig. 2 equivalent: x1 with r1, u1, x2 with r2, u2."
        ),
        "fig_paper_step_disturbance": fig(
            "paper_step_disturbance", "Fig. 3 equivalent: true and estimated d1, d2."
        ),
        "fig_paper_step_disturbance_zoom": fig(
            "paper_step_disturbance_zoom",
            "Zoom on the x2 step farthest from x_d: the lag of d̂ behind d.",
        ),
        "fig_paper_circle_tracking": fig(
            "paper_circle_tracking", "Fig. 4 equivalent: x1 with r1, u1, x2 with r2, u2."
        ),
        "fig_paper_circle_disturbance": fig(
            "paper_circle_disturbance", "Fig. 5 equivalent: true and estimated d1, d2."
        ),
        "fig_wo_sweep": fig(
            "wo_sweep", "Tracking RMSE and relative d error against w_o (IMPC dotted)."
        ),
    }


def run_study(
    results: Mapping[str, ScenarioResult],
    tuned: Mapping[str, Any],
    matched: Mapping[str, Any],
    out: Path,
    *,
    rig: Mapping[str, Any] | None = None,
    reuse: bool = False,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the fair study's closed loops and judge every claim at every weight set.

    Args:
        results: the main runs (the paper's weights on the paper's plant).
        tuned: the tuned parameters (:func:`tools.reproduction.study.run_tunes`).
        matched: the matched-speed R (:func:`tools.reproduction.study.matched_speed_r`).
        out: the runs folder; the study's runs go to ``<out>/<set>_<scenario>/``.
        rig: the rig's plant-mode weights (:func:`tools.reproduction.study.rig_weights`; read
            from its record when None).
        reuse: analyse run folders already there (see :func:`run_scenario`).
        log: where progress lines go.

    Returns:
        ``tuned``, ``matched``, ``rig``; ``runs``: (title, plant, (step, circle), parameters
        per controller, form) per weight set that has parameters; ``judged``: (title, plant,
        outcomes, form) per weight set beyond the paper's weights on the paper's plant;
        ``judged_all``: the same with that one first.
    """
    from tools.reproduction.study import PLANTS, rig_weights, weight_sets

    rig = rig_weights() if rig is None else rig
    judged_all = [
        (
            "at the paper's weights",
            "ideal",
            judge(results["paper_step"], results["paper_circle"]),
            "paper",
        )
    ]
    runs = []
    for ws in weight_sets(tuned, matched, rig):
        if ws.impc is None or ws.dob_mpc is None:
            # A claim compares the two controllers: without one's tuned weights, no verdict.
            missing = [n for n, p in (("IMPC", ws.impc), ("DOB-MPC", ws.dob_mpc)) if p is None]
            none = f"no tuned weights: no {' and no '.join(missing)} trial was feasible"
            judged_all.append((ws.title, ws.plant, {k: none for k in ("1", "2", "3")}, ws.form))
            continue
        ctrls = ws.controllers()
        step_stem, circle_stem = PLANTS[ws.plant]
        pair = tuple(
            run_scenario(
                stem, out, controllers=ctrls, name=f"{ws.key}_{stem}", reuse=reuse, log=log
            )
            for stem in (step_stem, circle_stem)
        )
        params = (ws.impc, ws.dob_mpc, *(() if ws.lqi is None else (ws.lqi,)))
        runs.append((ws.title, ws.plant, pair, params, ws.form))
        judged_all.append((ws.title, ws.plant, judge(*pair), ws.form))
    return {
        "tuned": tuned,
        "matched": matched,
        "rig": rig,
        "runs": runs,
        "judged": judged_all[1:],
        "judged_all": judged_all,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the experiments, write the figures and ``docs/reproduction.md``; return 0."""
    ap = argparse.ArgumentParser(prog=COMMAND, description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out",
        type=Path,
        default=ROOT / "runs" / "reproduction",
        help="runs folder (default: runs/reproduction)",
    )
    ap.add_argument(
        "--doc", type=Path, default=ROOT / "docs" / "reproduction.md", help="the document to write"
    )
    ap.add_argument(
        "--img", type=Path, default=ROOT / "docs" / "img" / "reproduction", help="the figure folder"
    )
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="analyse the run folders already in --out instead of running them again",
    )
    ap.add_argument(
        "--tuned",
        type=Path,
        default=None,
        help="take the tuned parameters from this JSON record (e.g. docs/data/tuned.json) "
        "instead of running (or resuming) the tunes",
    )
    ap.add_argument(
        "--rig-tuned",
        type=Path,
        default=None,
        help="the record of the plant-mode rig tunes (default docs/data/tuned_rig.json); a "
        "controller without a feasible tune there runs at the shipped weights, and the page "
        "says so",
    )
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    print(f"running scenarios into {args.out}")
    results = {
        s: run_scenario(s, args.out, reuse=args.reuse)
        for s in (*PAPER_SCENARIOS, *BEYOND_SCENARIOS)
    }
    print("running the observer-bandwidth sweep")
    sweeps = {
        s: run_scenario(
            s, args.out, controllers=sweep_controllers(), name=f"wo_sweep_{s}", reuse=args.reuse
        )
        for s in SWEEP_SCENARIOS
    }
    from tools.reproduction.study import TUNED_JSON, load_tuned, matched_speed_r, run_tunes

    if args.tuned is not None:
        tuned = load_tuned(args.tuned)
    else:
        print("tuning (equal budgets)")
        tuned = run_tunes(args.out)
        TUNED_JSON.parent.mkdir(parents=True, exist_ok=True)
        TUNED_JSON.write_text(json.dumps(tuned, indent=2, sort_keys=True) + "\n")
    print("matching the slowest poles")
    matched = matched_speed_r()
    print("running the fair study")
    from tools.reproduction.study import RIG_TUNED_JSON, rig_weights

    rig = rig_weights(args.rig_tuned or RIG_TUNED_JSON)
    for ctrl, w in rig.items():
        print(f"  rig {ctrl}: {w.source}")
    study = run_study(results, tuned, matched, args.out, rig=rig, reuse=args.reuse)
    print(f"writing figures into {args.img}")
    figs = write_figures(results, sweeps, args.img, study=study)
    text = build_document(
        results, sweeps, figs, args.doc.resolve(), args.out.resolve(), study=study
    )
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(text)
    print(f"wrote {args.doc} ({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

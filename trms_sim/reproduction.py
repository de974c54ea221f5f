"""Generate ``docs/reproduction.md``: the paper's scenarios and more, run, plotted, judged.

Usage::

    python -m trms_sim.reproduction [--out runs/reproduction] [--doc docs/reproduction.md]
                                    [--img docs/img/reproduction]

It runs every experiment it needs with :func:`trms_sim.experiment.run_experiment` into the runs
folder (``<out>/<experiment>/``), builds the figures from the saved ``.npz`` files with
:mod:`trms_sim.report`, computes the tables and the verdicts, and writes the whole document.
Every number in the document comes from this module; the verdicts are computed by the rules
below (:func:`claim1_outcome`, :func:`claim2_outcome`, :func:`claim3_outcome`), whose
thresholds are module constants printed in the document.

Nothing here tunes the plant, the references or the controllers: the paper's scenarios run as
shipped in ``experiments/``, the controllers with their defaults (Table 1); the only extra
controller is the offset-free DOB-MPC variant, and the only swept parameter is the observer
bandwidth, which the paper does not give.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trms_sim.trajectory import Trajectory

__all__ = [
    "COMMAND",
    "MARGIN",
    "D_REL_TOL",
    "SIGNIFICANT_FRACTION",
    "EXCLUDE_AFTER_JUMP_S",
    "SWEEP_BANDWIDTHS_RAD_S",
    "compare",
    "claim1_outcome",
    "claim2_outcome",
    "claim3_outcome",
    "Verdict",
    "reference_jumps",
    "window_tracking",
    "disturbance_stats",
    "segment_stats",
    "impc_closed_loop_poles",
    "dob_mpc_closed_loop_poles",
    "rest_offset_per_unit_d",
    "main",
]

COMMAND = "python -m trms_sim.reproduction"
"""The command that regenerates the document."""
ROOT = Path(__file__).resolve().parent.parent
EXPERIMENTS = ROOT / "experiments"

# ------------------------------------------------------------------ decision rules
MARGIN = 0.10
"""A controller is "better" on a metric when its value is lower by more than this fraction."""
D_REL_TOL = 0.10
"""The ESO "reconstructs" d on an axis when RMSE(d̂ − d) / RMS(d) is at most this."""
SIGNIFICANT_FRACTION = 0.05
"""A tracking error is "significant" when its RMSE exceeds this fraction of the amplitude."""
EXCLUDE_AFTER_JUMP_S = 0.1
"""Samples left out of the "excluding transients" d statistics after t = 0 and each jump [s]."""
JUMP_RAD = 0.01
"""A reference jump: a change of more than this within one physics step [rad]."""
MAX_LAG_S = 0.3
"""The largest delay searched when fitting the lag of d̂ behind d [s]."""
SETTLED_TAIL_S = 0.5
"""The last part of each reference segment over which the settled error is averaged [s]."""
SWEEP_BANDWIDTHS_RAD_S = (5.0, 10.0, 20.0, 40.0, 80.0, 160.0)
"""The observer bandwidths w_o of the sweep [rad/s]."""

PAPER_SCENARIOS = ("paper_step", "paper_circle")
BEYOND_SCENARIOS = ("gust", "mismatch", "noisy_sensors")
SWEEP_SCENARIOS = ("paper_step", "paper_circle", "noisy_sensors")
OFFSET_FREE = {
    "type": "dob_mpc",
    "label": "dob_mpc_offset_free",
    "parameters": {"variant": "offset_free"},
}
CONTROLLERS = ("impc", "dob_mpc", "dob_mpc_offset_free")
AXES = ("x1", "x2")


def compare(dob: float, impc: float, margin: float = MARGIN) -> str:
    """Compare a DOB-MPC error metric with the IMPC's (lower is better, same unit).

    Returns:
        ``"better"`` if ``dob < (1 − margin)·impc``, ``"worse"`` if ``dob > (1 + margin)·impc``,
        else ``"similar"``. Non-finite values (a diverged run) count as the larger error.
    """
    if not math.isfinite(dob) and not math.isfinite(impc):
        return "similar"
    if not math.isfinite(dob):
        return "worse"
    if not math.isfinite(impc):
        return "better"
    if dob < (1.0 - margin) * impc:
        return "better"
    if dob > (1.0 + margin) * impc:
        return "worse"
    return "similar"


def _combine(parts_ok: Sequence[bool]) -> str:
    if all(parts_ok):
        return "holds"
    if any(parts_ok):
        return "partly holds"
    return "does not hold"


def claim1_outcome(
    rmse_dob: Mapping[str, float],
    rmse_impc: Mapping[str, float],
    far_iae_dob: float,
    far_iae_impc: float,
    margin: float = MARGIN,
) -> tuple[str, dict[str, str]]:
    """Apply the rule of claim 1 (step scenario).

    Claim: "DOB-MPC achieves improved tracking performance, whereas the conventional IMPC
    struggles … when the operating point deviates significantly from the linearization point".
    The test has three parts: DOB-MPC is ``better`` (:func:`compare`) in RMSE [rad] on x1, on
    x2, and in IAE of x2 [rad·s] over the reference segment farthest from x_d. It **holds** if
    all three pass, **partly holds** if some do, **does not hold** if none does.

    Returns:
        The outcome and the comparison per part (``x1``, ``x2``, ``far``).
    """
    parts = {a: compare(rmse_dob[a], rmse_impc[a], margin) for a in AXES}
    parts["far"] = compare(far_iae_dob, far_iae_impc, margin)
    return _combine([v == "better" for v in parts.values()]), parts


def claim2_outcome(
    rel_errors: Mapping[str, float], tol: float = D_REL_TOL
) -> tuple[str, dict[str, bool]]:
    """Apply the rule of claim 2 ("the ESO successfully reconstructs the lumped disturbance").

    Args:
        rel_errors: per case (e.g. ``"paper_step/d1"``), RMSE(d̂ − d) / RMS(d) [1] with the
            transients after t = 0 and each reference jump left out.
        tol: the largest relative error that counts as reconstructed.

    Returns:
        **holds** if every case is ``<= tol``, **partly holds** if some are, **does not hold**
        if none is; and the pass/fail per case.
    """
    ok = {k: bool(math.isfinite(v) and v <= tol) for k, v in rel_errors.items()}
    return _combine(list(ok.values())), ok


def claim3_outcome(
    rmse_dob: Mapping[str, float],
    rmse_impc: Mapping[str, float],
    amplitude_rad: float,
    margin: float = MARGIN,
    significant: float = SIGNIFICANT_FRACTION,
) -> tuple[str, dict[str, str | bool]]:
    """Apply the rule of claim 3 (circle scenario).

    Claim: "the conventional IMPC struggles to follow the reference, resulting in a
    significant tracking error" (and DOB-MPC follows it). Three parts: DOB-MPC is ``better``
    in RMSE [rad] on x1 and on x2, and the IMPC's error is significant, i.e. its RMSE exceeds
    ``significant · amplitude_rad`` on at least one axis. **holds** if all three pass,
    **partly holds** if some do, **does not hold** if none does.
    """
    parts: dict[str, str | bool] = {a: compare(rmse_dob[a], rmse_impc[a], margin) for a in AXES}
    parts["significant"] = any(rmse_impc[a] > significant * amplitude_rad for a in AXES)
    oks = [parts[a] == "better" for a in AXES] + [bool(parts["significant"])]
    return _combine(oks), parts


@dataclass
class Verdict:
    """One claim's verdict: the outcome, the rule as stated, and the evidence sentences."""

    claim: str
    quote: str
    outcome: str
    rule: str
    evidence: list[str] = field(default_factory=list)


# ------------------------------------------------------------------ analysis of trajectories
def reference_jumps(tr: Trajectory, jump_rad: float = JUMP_RAD) -> list[float]:
    """Return the times [s] at which either reference jumps by more than ``jump_rad`` [rad]."""
    if tr.n < 2:
        return []
    big = np.any(np.abs(np.diff(tr.r, axis=0)) > jump_rad, axis=1)
    return [float(t) for t in tr.t[1:][big]]


def rms_du(tr: Trajectory) -> list[float]:
    """Return the RMS of the input change per physics step, (u1, u2) [N]: input chatter."""
    if tr.n < 2:
        return [float("nan"), float("nan")]
    return [float(np.sqrt(np.mean(np.diff(tr.u_applied[:, i]) ** 2))) for i in range(2)]


def window_tracking(tr: Trajectory, t0: float) -> dict[str, dict[str, float]]:
    """Return RMSE [rad], IAE [rad·s] and max |e| [rad] per output over t >= t0 [s].

    A run that diverged before ``t0`` (or has no sample there) gives NaN.
    """
    m = tr.t >= t0 - 1e-12
    e = tr.r[m] - tr.x[m, :2]
    out: dict[str, dict[str, float]] = {"rmse": {}, "iae": {}, "max_abs_error": {}}
    for i, a in enumerate(AXES):
        ei = e[:, i]
        ok = len(ei) > 0 and tr.status == "ok"
        out["rmse"][a] = float(np.sqrt(np.mean(ei**2))) if ok else float("nan")
        out["iae"][a] = float(np.sum(np.abs(ei)) * tr.dt) if ok else float("nan")
        out["max_abs_error"][a] = float(np.max(np.abs(ei))) if ok else float("nan")
    return out


def _transient_mask(t: np.ndarray, jumps: Sequence[float], exclude_s: float) -> np.ndarray:
    keep = np.ones(len(t), dtype=bool)
    for tj in [0.0, *jumps]:
        keep &= ~((t >= tj - 1e-12) & (t < tj + exclude_s - 1e-12))
    return keep


def disturbance_stats(
    tr: Trajectory,
    exclude_s: float = EXCLUDE_AFTER_JUMP_S,
    max_lag_s: float = MAX_LAG_S,
) -> dict[str, dict[str, float]] | None:
    """Compare a controller's d̂ with the plant's true d, per axis, at the control instants.

    Returns None for a controller without d̂. Otherwise, per axis ``d1``, ``d2``:
    ``rms_d`` (RMS of the true d) [rad/s²]; ``rmse`` and ``rel`` (RMSE of d̂ − d and its ratio
    to ``rms_d``) over all samples; ``rmse_excl``, ``rel_excl`` and ``peak_excl`` (largest
    |d̂ − d|) with ``exclude_s`` [s] after t = 0 and after each reference jump left out;
    ``peak`` over all samples; ``lag_s``, the delay τ in [0, ``max_lag_s``] minimising
    RMSE(d̂(t) − d(t − τ)) over the kept samples, and ``rmse_lagged``, that minimum (how much of
    the error a pure delay explains).
    """
    d_hat = tr.d_hat
    if d_hat is None or len(d_hat) == 0:
        return None
    t = tr.t_ctrl
    d = tr.d_true[tr.ctrl_index]
    finite = np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(d_hat), axis=1)
    keep = _transient_mask(t, reference_jumps(tr), exclude_s) & finite
    period = tr.control_period_s
    max_lag = int(round(max_lag_s / period))
    out: dict[str, dict[str, float]] = {}
    for i in range(2):
        di, hi = d[:, i], d_hat[:, i]
        err = hi - di
        rms_all = float(np.sqrt(np.mean(di[finite] ** 2)))
        rms_k = float(np.sqrt(np.mean(di[keep] ** 2))) if keep.any() else float("nan")
        rmse = float(np.sqrt(np.mean(err[finite] ** 2)))
        rmse_k = float(np.sqrt(np.mean(err[keep] ** 2))) if keep.any() else float("nan")
        best_lag, best = 0, float("inf")
        for lag in range(0, min(max_lag, len(di) - 1) + 1):
            sel = keep[lag:]
            if not sel.any():
                break
            e = hi[lag:][sel] - di[: len(di) - lag][sel]
            v = float(np.mean(e**2))
            if v < best:
                best_lag, best = lag, v
        out[f"d{i + 1}"] = {
            "rms_d": rms_all,
            "rmse": rmse,
            "rel": rmse / rms_all if rms_all > 0 else float("nan"),
            "rmse_excl": rmse_k,
            "rel_excl": rmse_k / rms_k if rms_k > 0 else float("nan"),
            "peak": float(np.max(np.abs(err[finite]))),
            "peak_excl": float(np.max(np.abs(err[keep]))) if keep.any() else float("nan"),
            "lag_s": best_lag * period,
            "rmse_lagged": math.sqrt(best) if math.isfinite(best) else float("nan"),
        }
    return out


def segment_stats(tr: Trajectory, axis: int, settled_tail_s: float = SETTLED_TAIL_S):
    """Return per reference segment of one output (piecewise-constant references only).

    Each row: ``t_s`` (start) [s], ``level`` and ``step`` (the new value and the jump) [rad],
    ``iae`` over the segment [rad·s], ``iae_per_rad`` = iae/|step| [s], ``overshoot`` [%],
    ``settled_error`` (mean r − x over the segment's last ``settled_tail_s``) [rad],
    ``saturated_ms``: time the input of the same axis (u1 for x1, u2 for x2) spent at a
    limit during the segment [ms].
    """
    from trms_sim.params import TABLE1

    u = tr.u_cmd[:, axis]
    at_limit = (u >= TABLE1.u_max - 1e-9) | (u <= TABLE1.u_min + 1e-9)
    r, x = tr.r[:, axis], tr.x[:, axis]
    jumps = np.flatnonzero(np.abs(np.diff(r)) > JUMP_RAD) + 1
    bounds = list(jumps) + [len(r)]
    rows = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        level, step = float(r[a]), float(r[a] - r[a - 1])
        e = r[a:b] - x[a:b]
        tail = max(1, int(round(settled_tail_s / tr.dt)))
        over = max(0.0, float(np.max((x[a:b] - level) * np.sign(step)))) / abs(step) * 100
        iae = float(np.sum(np.abs(e)) * tr.dt)
        rows.append(
            {
                "t_s": float(tr.t[a]),
                "level": level,
                "step": step,
                "iae": iae,
                "iae_per_rad": iae / abs(step),
                "overshoot": over,
                "settled_error": float(np.mean(e[-tail:])),
                "saturated_ms": float(np.sum(at_limit[a:b]) * tr.dt * 1000.0),
            }
        )
    return rows


# ------------------------------------------------------------------ linear analysis
def _axis_of(v: np.ndarray, axis1_idx: Sequence[int]) -> int:
    w = np.abs(v) ** 2
    a1 = float(np.sum(w[list(axis1_idx)]))
    return 1 if a1 > float(np.sum(w)) - a1 else 2


def impc_closed_loop_poles(ctrl: Any, nominal: Any) -> dict[int, list[complex]]:
    """Return the continuous-equivalent poles s = ln(z)/Ts [rad/s] of the IMPC's loop, by axis.

    The IMPC's unconstrained receding-horizon law (the first move of its condensed QP gain,
    u_k = K0 [r; x_k − x_{k−1}; y_k; u_{k−1}]) closed around the nominal model (eq. 3) it was
    designed on; the loop state is (x_k, x_{k−1}, u_{k−1}). Poles at z = 0 (the Δx delay) are
    dropped; each pole is assigned to the axis whose states dominate its eigenvector.
    """
    n, m, p = nominal.n, nominal.m, nominal.p
    K0 = ctrl.qp.K_theta[:m]
    Kdx, Ky, Ku = K0[:, p : p + n], K0[:, p + n : 2 * p + n], K0[:, 2 * p + n :]
    G, H, C = nominal.G, nominal.H, nominal.C
    Kx = Kdx + Ky @ C
    A = np.block(
        [
            [G + H @ Kx, -H @ Kdx, H @ Ku],
            [np.eye(n), np.zeros((n, n)), np.zeros((n, m))],
            [Kx, -Kdx, Ku],
        ]
    )
    z, V = np.linalg.eig(A)
    out: dict[int, list[complex]] = {1: [], 2: []}
    axis1 = [0, 2, n, n + 2, 2 * n]  # x1, x3 (now and before) and u1
    for zi, v in zip(z, V.T, strict=True):
        if abs(zi) < 1e-9:
            continue
        out[_axis_of(v, axis1)].append(complex(np.log(complex(zi)) / nominal.Ts))
    return out


def dob_mpc_closed_loop_poles(ctrl: Any, nominal: Any) -> dict[int, list[complex]]:
    """Return the poles s = ln(z)/Ts [rad/s] of G − H K_x (the DOB-MPC's state loop), by axis."""
    z, V = np.linalg.eig(nominal.G - nominal.H @ ctrl.K_x)
    out: dict[int, list[complex]] = {1: [], 2: []}
    for zi, v in zip(z, V.T, strict=True):
        out[_axis_of(v, [0, 2])].append(complex(np.log(complex(zi)) / nominal.Ts))
    return out


def rest_offset_per_unit_d(ctrl: Any, nominal: Any) -> np.ndarray:
    """Return the rest error r − y [rad] per unit constant d [rad/s²] on each axis (r = 0).

    With a converged observer (x̂ = x, d̂ = d) and no saturation, the DOB-MPC's loop on the
    nominal model rests at x* = (I − G + H K_x)⁻¹ (−H K_d + B_dd) d; the result is −C x* for
    d = e_1 and d = e_2 (entry i: axis i).
    """
    G, H, C, B_dd = nominal.G, nominal.H, nominal.C, nominal.B_dd
    n = G.shape[0]
    X = np.linalg.solve(np.eye(n) - G + H @ ctrl.K_x, -H @ ctrl.K_d + B_dd)
    return np.diag(-(C @ X))


# ------------------------------------------------------------------ formatting
def _g(v: Any, fmt: str = "{:.4g}") -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and not math.isfinite(v):
        return "n/a"
    return fmt.format(v)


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


# ------------------------------------------------------------------ running
@dataclass
class ScenarioResult:
    """One experiment as run and re-read from disk, with the derived statistics.

    Attributes:
        name: experiment (folder) name.
        exp: the validated experiment.
        run: the saved run folder, loaded back (the figures and statistics use this).
        metrics: ``metrics.json``'s per-controller metrics.
        window_t0: start of the evaluation window [s]; window_text describes it.
        windowed: per controller, :func:`window_tracking` over the window.
        dstats: per estimating controller, :func:`disturbance_stats`.
    """

    name: str
    exp: Any
    run: Any
    metrics: dict[str, Any]
    window_t0: float
    window_text: str
    windowed: dict[str, dict[str, dict[str, float]]]
    dstats: dict[str, dict[str, dict[str, float]]]

    def traj(self, label: str) -> Trajectory:
        """Return the saved trajectory of a controller."""
        return self.run.trajectories[label]


def _sinusoid_period(comp: Any) -> float | None:
    if comp is None or comp.type != "sinusoid":
        return None
    p = comp.parameters
    w = p.angular_frequency_rad_s or 2.0 * math.pi * p.frequency_hz
    return 2.0 * math.pi / w


def evaluation_window(exp: Any) -> tuple[float, str]:
    """Return the start [s] of the window the verdicts use, and its description.

    Piecewise-constant references: from the first reference step on (before it both
    controllers only settle from the initial state, which is our choice, not the paper's).
    Sinusoids: the last full period (steady tracking, past the start-up from rest).
    """
    refs = [c for c in (exp.references.x1, exp.references.x2) if c is not None]
    if refs and all(c.type == "step_schedule" for c in refs):
        t0 = min(min(c.parameters.times_s) for c in refs)
        return float(t0), f"t ≥ {t0:g} s (from the first reference step)"
    periods = [p for c in refs if (p := _sinusoid_period(c)) is not None]
    if periods:
        period = max(periods)
        t0 = max(0.0, exp.run.duration_s - period)
        return t0, f"t ≥ {t0:.2f} s (the last full lap, 2π/ω = {period:.2f} s)"
    return 0.0, "the whole run"


def load_scenario(
    stem: str,
    *,
    controllers: list[dict[str, Any]] | None = None,
    name: str | None = None,
    add_offset_free: bool = True,
) -> tuple[Any, dict[str, Any]]:
    """Load ``experiments/<stem>.toml`` with recording off, by default adding offset-free DOB-MPC.

    The offset-free variant is a third ``[[controllers]]`` entry, label ``dob_mpc_offset_free``.

    Args:
        stem: the shipped experiment's file stem.
        controllers: replace the config's controllers with these ``[[controllers]]`` tables.
        name: the experiment (output folder) name; the stem by default.
        add_offset_free: append the offset-free variant (ignored when ``controllers`` is given).

    Returns:
        The validated experiment and the resolved mapping saved beside the run.
    """
    from trms_sim.config import apply_overrides, parse_experiment, read_toml

    path = EXPERIMENTS / f"{stem}.toml"
    data = apply_overrides(read_toml(path), ["recording.enabled=false"], str(path))
    data["name"] = name or stem
    if controllers is not None:
        data["controllers"] = controllers
    elif add_offset_free:
        data["controllers"] = [*data["controllers"], dict(OFFSET_FREE)]
    return parse_experiment(data, str(path)), data


def run_scenario(
    stem: str,
    runs_dir: Path,
    *,
    controllers: list[dict[str, Any]] | None = None,
    name: str | None = None,
    log: Callable[[str], None] = print,
) -> ScenarioResult:
    """Run one experiment into ``runs_dir`` and re-read it from disk for the analysis."""
    from trms_sim.experiment import run_experiment
    from trms_sim.report import load_run

    exp, data = load_scenario(stem, controllers=controllers, name=name)
    t0 = time.perf_counter()
    result = run_experiment(exp, data, runs_dir, base_dir=EXPERIMENTS, record=False)
    log(
        f"  ran {exp.name}: {', '.join(result.trajectories)} "
        f"({time.perf_counter() - t0:.1f} s wall)"
    )
    run = load_run(result.out_dir)
    w0, wtext = evaluation_window(exp)
    windowed = {k: window_tracking(tr, w0) for k, tr in run.trajectories.items()}
    dstats = {
        k: s for k, tr in run.trajectories.items() if (s := disturbance_stats(tr)) is not None
    }
    return ScenarioResult(
        exp.name, exp, run, result.metrics["controllers"], w0, wtext, windowed, dstats
    )


def _sweep_controllers() -> list[dict[str, Any]]:
    return [
        {
            "type": "dob_mpc",
            "label": f"dob_mpc_wo{w:g}",
            "parameters": {"observer_bandwidth_rad_s": w},
        }
        for w in SWEEP_BANDWIDTHS_RAD_S
    ]


# ------------------------------------------------------------------ figures
def sweep_figure(sweeps: Mapping[str, ScenarioResult], impc: Mapping[str, ScenarioResult]) -> Any:
    """Plot tracking RMSE [rad] and relative d-RMSE [1] against w_o [rad/s], per scenario.

    The IMPC's RMSE over the same window is drawn as a horizontal line for reference.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 6.5), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True)
    w = np.asarray(SWEEP_BANDWIDTHS_RAD_S)
    colors = {"paper_step": "tab:red", "paper_circle": "tab:blue", "noisy_sensors": "tab:green"}
    for stem, sr in sweeps.items():
        c = colors.get(stem, "k")
        labels = [f"dob_mpc_wo{v:g}" for v in SWEEP_BANDWIDTHS_RAD_S]
        for i, a in enumerate(AXES):
            ax = axes[0, i]
            ax.loglog(w, [sr.windowed[k]["rmse"][a] for k in labels], "o-", color=c, label=stem)
            ref = impc[stem].windowed["impc"]["rmse"][a]
            ax.axhline(ref, color=c, ls=":", lw=1.2, label=f"IMPC, {stem}")
            ax.set_ylabel(f"RMSE $x_{i + 1}$ [rad], verdict window")
            ax = axes[1, i]
            ax.loglog(
                w,
                [sr.dstats[k][f"d{i + 1}"]["rel_excl"] for k in labels],
                "o-",
                color=c,
                label=stem,
            )
            ax.set_ylabel(f"RMSE($\\hat d_{i + 1} - d_{i + 1}$) / RMS($d_{i + 1}$) [1]")
    for ax in axes.flat:
        ax.grid(True, which="both", lw=0.4, alpha=0.5)
    for ax in axes[1]:
        ax.axhline(
            D_REL_TOL, color="0.4", ls="--", lw=1.0, label=f"claim-2 threshold {D_REL_TOL:g}"
        )
        ax.set_xlabel("observer bandwidth $\\omega_o$ [rad/s]")
    axes[0, 0].legend(fontsize=7, ncol=2)
    axes[1, 0].legend(fontsize=7)
    fig.suptitle(
        "DOB-MPC observer-bandwidth sweep: tracking (top) and d estimation (bottom, transients "
        f"of {EXCLUDE_AFTER_JUMP_S * 1000:g} ms after t = 0 and each jump left out)",
        fontsize=9,
    )
    return fig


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
    from trms_sim.docgen import markdown_table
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
    from trms_sim.docgen import markdown_table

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
    from controllers.base import registry

    reg = registry()
    ip = reg["impc"].Params()
    dp = reg["dob_mpc"].Params()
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
            "from x_d's x2 = π/16 (x1 does not enter the dynamics, so only x2 moves the "
            "operating point); partly holds if one or two of the three pass; does not hold if "
            "none does.",
            f"- **Claim 2** (both scenarios) holds if RMSE(d̂ − d) / RMS(d) ≤ {D_REL_TOL:g} on "
            f"each axis of each scenario, leaving out {EXCLUDE_AFTER_JUMP_S * 1000:g} ms after "
            "t = 0 (the observer starts at d̂ = 0) and after every reference jump; partly holds "
            "if some of the four cases pass; does not hold if none does.",
            f"- **Claim 3** (circle scenario) holds if DOB-MPC is *better* in RMSE on x1 and on "
            f"x2 and the IMPC's error is significant (its RMSE above {SIGNIFICANT_FRACTION:.0%} "
            "of the reference amplitude on at least one axis); partly holds if one or two of "
            "the three pass; does not hold if none does.",
            "- Tracking verdicts use the verdict window of the scenario table (they leave out "
            "the settling from our chosen initial state); the full-run numbers are in the "
            "tables and are checked for the same outcome.",
        ]
    )


def _metric_rows(sr: ScenarioResult, labels: Sequence[str]) -> list[list[str]]:
    ms = [sr.metrics[k] for k in labels]
    win = [sr.windowed[k] for k in labels]
    ds = [sr.dstats.get(k) for k in labels]
    steps = any(m.get("overshoot_percent", {}).get("x1") is not None for m in ms)
    rows: list[list[str]] = [["status", *[m["status"] for m in ms]]]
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
    if steps:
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
    for u in ("u1", "u2"):
        rows.append(
            [f"saturated {u} [% of steps]", *[_pct(m["saturation_fraction"][u]) for m in ms]]
        )
    for u in ("u1", "u2"):
        rows.append([f"control energy {u} [N²·s]", *[_g(m["control_energy"][u]) for m in ms]])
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
    du = [rms_du(sr.traj(k)) for k in labels]
    for i in (0, 1):
        rows.append([f"rms Δu{i + 1} per step [N]", *[_g(d[i], "{:.3g}") for d in du]])
    rows.append(["compute p50 [µs]", *[_us(m["compute_time_s"]["p50"]) for m in ms]])
    rows.append(["compute p99 [µs]", *[_us(m["compute_time_s"]["p99"]) for m in ms]])
    rows.append(["deadline misses (> T_s)", *[str(m["deadline_misses"]) for m in ms]])
    return rows


def _metrics_table(sr: ScenarioResult, labels: Sequence[str]) -> str:
    from trms_sim.docgen import markdown_table
    from trms_sim.report import display_name

    return markdown_table(["metric", *[display_name(k) for k in labels]], _metric_rows(sr, labels))


# ------------------------------------------------------------------ verdicts
def _far_segment(step: ScenarioResult) -> tuple[dict[str, Any], dict[str, Any], float]:
    """Return the x2 segment farthest from x_d (IMPC row, DOB-MPC row) and its distance [rad]."""
    from trms_sim.model import OPERATING_POINT

    seg_i = segment_stats(step.traj("impc"), 1)
    seg_d = segment_stats(step.traj("dob_mpc"), 1)
    dist = [abs(r["level"] - OPERATING_POINT[1]) for r in seg_i]
    k = int(np.argmax(dist))
    return seg_i[k], seg_d[k], dist[k]


def _window_rmse_text(sr: ScenarioResult, parts: dict[str, Any]) -> str:
    """Return the verdict window's RMSE comparison, DOB-MPC against IMPC, as a sentence."""
    wi, wd = sr.windowed["impc"], sr.windowed["dob_mpc"]
    axes = [
        f"RMSE {a} DOB-MPC {_g(wd['rmse'][a])} rad vs IMPC {_g(wi['rmse'][a])} rad (ratio "
        f"{_ratio_text(wd['rmse'][a], wi['rmse'][a])}: *{parts[a]}*)"
        for a in AXES
    ]
    return f"Over {sr.window_text}: " + "; ".join(axes) + "."


def _full_run_text(sr: ScenarioResult, parts: dict[str, Any], run_text: str) -> str:
    """Return the full run's RMSE comparison and whether it agrees with the window's."""
    full = {
        a: compare(sr.metrics["dob_mpc"]["rmse"][a], sr.metrics["impc"]["rmse"][a]) for a in AXES
    }
    same = all(full[a] == parts[a] for a in AXES)
    return f"Over {run_text} the RMSE comparison gives x1 *{full['x1']}*, x2 *{full['x2']}*: " + (
        "the same as in the window." if same else "**not** the same as in the window."
    )


def verdict_claim1(step: ScenarioResult) -> Verdict:
    """Judge claim 1 on the step scenario (see :func:`claim1_outcome`)."""
    wi, wd = step.windowed["impc"], step.windowed["dob_mpc"]
    fi, fd, dist = _far_segment(step)
    outcome, parts = claim1_outcome(wd["rmse"], wi["rmse"], fd["iae"], fi["iae"])
    ev = [
        _window_rmse_text(step, parts),
        f"Farthest from x_d: the x2 segment from t = {fi['t_s']:g} s at r2 = {fi['level']:.4g} "
        f"rad, {dist:.3f} rad from x_d's x2 = π/16. IAE of x2 there: DOB-MPC {_g(fd['iae'])} "
        f"vs IMPC {_g(fi['iae'])} rad·s (ratio {_ratio_text(fd['iae'], fi['iae'])}: "
        f"*{parts['far']}*); overshoot DOB-MPC {fd['overshoot']:.3g} % vs IMPC "
        f"{fi['overshoot']:.3g} %; settled error (mean r − x over the last "
        f"{SETTLED_TAIL_S:g} s) DOB-MPC {_g(fd['settled_error'], '{:.2e}')} vs IMPC "
        f"{_g(fi['settled_error'], '{:.2e}')} rad.",
        _full_run_text(step, parts, "the full run"),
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
    from trms_sim.docgen import markdown_table

    rel = {}
    rows = []
    for stem in PAPER_SCENARIOS:
        ds = results[stem].dstats["dob_mpc"]
        for i in (1, 2):
            s = ds[f"d{i}"]
            rel[f"{stem}/d{i}"] = s["rel_excl"]
            rows.append(
                [
                    f"{stem} d{i}",
                    _g(s["rms_d"]),
                    _g(s["rmse"]),
                    _g(s["rel"], "{:.3g}"),
                    _g(s["rmse_excl"]),
                    _g(s["rel_excl"], "{:.3g}"),
                    _g(s["peak"]),
                    _g(s["peak_excl"]),
                    f"{s['lag_s'] * 1000:.0f}"
                    + (" (search bound)" if s["lag_s"] >= MAX_LAG_S - 1e-9 else ""),
                    _g(s["rmse_lagged"]),
                ]
            )
    outcome, ok = claim2_outcome(rel)
    passed = [k for k, v in ok.items() if v]
    failed = [k for k, v in ok.items() if not v]
    ev = [
        "Relative error with transients out: "
        + ", ".join(f"{k} {_g(rel[k], '{:.3g}')}" for k in rel)
        + f" (threshold {D_REL_TOL:g}).",
        ("Passing: " + ", ".join(passed) + ". " if passed else "No case passes. ")
        + ("Failing: " + ", ".join(failed) + "." if failed else "No case fails."),
    ]
    small = []
    for stem in PAPER_SCENARIOS:
        ds = results[stem].dstats["dob_mpc"]
        for i, j in ((1, 2), (2, 1)):
            if not ok[f"{stem}/d{i}"] and ds[f"d{j}"]["rms_d"] > 0:
                frac = ds[f"d{i}"]["rms_d"] / ds[f"d{j}"]["rms_d"]
                small.append(f"{stem} d{i} has RMS {frac:.2%} of d{j}'s")
    if small:
        ev.append("Size of the failing signals: " + "; ".join(small) + ".")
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
    table = markdown_table(
        [
            "case",
            "RMS d [rad/s²]",
            "RMSE all [rad/s²]",
            "rel. all",
            "RMSE transients out",
            "rel. transients out",
            "peak \\|err\\| all",
            "peak \\|err\\| transients out",
            "best lag [ms]",
            "RMSE at best lag",
        ],
        rows,
    )
    v = Verdict(
        "2",
        "The estimated disturbances are shown in Fig. 3, where the ESO successfully "
        "reconstructs the lumped disturbance (and, Fig. 5, the DOB accurately reconstructs the "
        "lumped disturbances).",
        outcome,
        f"RMSE(d̂ − d) / RMS(d) ≤ {D_REL_TOL:g} per axis and scenario, transients out.",
        ev,
    )
    return v, table


def verdict_claim3(circle: ScenarioResult) -> Verdict:
    """Judge claim 3 on the circle scenario (see :func:`claim3_outcome`)."""
    wi, wd = circle.windowed["impc"], circle.windowed["dob_mpc"]
    amp = max(
        c.parameters.amplitude_rad
        for c in (circle.exp.references.x1, circle.exp.references.x2)
        if c is not None and c.type == "sinusoid"
    )
    outcome, parts = claim3_outcome(wd["rmse"], wi["rmse"], amp)
    thr = SIGNIFICANT_FRACTION * amp
    ev = [
        _window_rmse_text(circle, parts),
        f"IMPC's error is {'significant' if parts['significant'] else 'not significant'}: "
        f"its RMSE is {_g(wi['rmse']['x1'])} (x1) and {_g(wi['rmse']['x2'])} (x2) rad against "
        f"the threshold {SIGNIFICANT_FRACTION:.0%} × {amp:g} rad = {thr:.4g} rad; its largest "
        f"|e| in the window is {_g(wi['max_abs_error']['x1'])} (x1), "
        f"{_g(wi['max_abs_error']['x2'])} (x2) rad.",
        _full_run_text(
            circle,
            parts,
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
        "DOB-MPC *better* in RMSE x1 and x2, and the IMPC's RMSE significant on some axis.",
        ev,
    )


def _summary_table(
    v1: Verdict, v2: Verdict, v3: Verdict, results: Mapping[str, ScenarioResult]
) -> str:
    from trms_sim.docgen import markdown_table

    def ratios(sr: ScenarioResult, lab: str = "dob_mpc") -> str:
        w = sr.windowed
        return ", ".join(
            f"RMSE {a} {_ratio_text(w[lab]['rmse'][a], w['impc']['rmse'][a])}× IMPC's "
            f"({compare(w[lab]['rmse'][a], w['impc']['rmse'][a])})"
            for a in AXES
        )

    step, circle = results["paper_step"], results["paper_circle"]
    fi, fd, _ = _far_segment(step)
    rel = [
        f"{s}/d{i} {_g(results[s].dstats['dob_mpc'][f'd{i}']['rel_excl'], '{:.3g}')}"
        for s in PAPER_SCENARIOS
        for i in (1, 2)
    ]
    rows = [
        [
            "1 (steps)",
            f"**{v1.outcome}**",
            ratios(step) + f"; far-segment IAE x2 {_ratio_text(fd['iae'], fi['iae'])}× IMPC's",
        ],
        [
            "2 (ESO reconstructs d)",
            f"**{v2.outcome}**",
            "relative d error, transients out: " + ", ".join(rel),
        ],
        ["3 (circle)", f"**{v3.outcome}**", ratios(circle)],
    ]
    for stem in BEYOND_SCENARIOS:
        rows.append([f"beyond: `{stem}`", "(no claim)", ratios(results[stem])])
    return markdown_table(["claim", "on this plant", "DOB-MPC against IMPC"], rows)


def _verdict_md(v: Verdict) -> str:
    lines = [f"### Claim {v.claim}: **{v.outcome}**", "", f"> {v.quote}", "", f"Rule: {v.rule}", ""]
    lines += [f"- {e}" for e in v.evidence]
    return "\n".join(lines)


# ------------------------------------------------------------------ disagreements
def _slowest(ps: Sequence[complex]) -> float:
    return min(-p.real for p in ps) if ps else float("nan")


def _disagreement_weights(step: ScenarioResult) -> str:
    from controllers.base import make
    from trms_sim.docgen import markdown_table
    from trms_sim.model import nominal_model
    from trms_sim.params import TABLE1

    nom = nominal_model(TABLE1)
    pi = impc_closed_loop_poles(make("impc", nom, {}), nom)
    pd = dob_mpc_closed_loop_poles(make("dob_mpc", nom, {}), nom)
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
    mi, md = step.metrics["impc"], step.metrics["dob_mpc"]
    meas = markdown_table(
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
    from trms_sim.docgen import markdown_table
    from trms_sim.model import OPERATING_POINT, nominal_model
    from trms_sim.plant import Plant
    from trms_sim.report import display_name

    nom = nominal_model()
    plant = Plant()
    A, B = plant.linearize(OPERATING_POINT, np.zeros(2))
    rows = [
        ["A[4,2] = ∂ẋ4/∂x2 [1/s²]", f"{nom.A[3, 1]:.5g}", f"{A[3, 1]:.5g}"],
        ["A[3,3] [1/s]", f"{nom.A[2, 2]:.5g}", f"{A[2, 2]:.5g}"],
        ["A[4,4] [1/s]", f"{nom.A[3, 3]:.5g}", f"{A[3, 3]:.5g}"],
        ["B[3,1] [rad/(s²·N)]", f"{nom.B[2, 0]:.5g}", f"{B[2, 0]:.5g}"],
        ["B[4,2] [rad/(s²·N)]", f"{nom.B[3, 1]:.5g}", f"{B[3, 1]:.5g}"],
    ]
    tr = step.traj("impc")
    setpoints = sorted({float(v) for v in np.unique(tr.r[:, 1])})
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
    dtrue = step.traj("dob_mpc").d_true
    ratio = nom.A[3, 1] / A[3, 1]
    seg_i = segment_stats(step.traj("impc"), 1)
    seg_d = segment_stats(step.traj("dob_mpc"), 1)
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
                _g(si["settled_error"], "{:.2e}"),
                _g(sd["settled_error"], "{:.2e}"),
                f"{si['saturated_ms']:.0f}",
                f"{sd['saturated_ms']:.0f}",
            ]
        )
    seg = markdown_table(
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
            f"{max(abs(s['settled_error']) for s in seg_i):.2e} rad.",
        ]
    )


def _disagreement_u_penalty(results: Mapping[str, ScenarioResult]) -> str:
    from controllers.base import make
    from trms_sim.docgen import markdown_table
    from trms_sim.model import nominal_model

    nom = nominal_model()
    paper = make("dob_mpc", nom, {})
    of = make("dob_mpc", nom, {"variant": "offset_free"})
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
            cells.append(f"{worst[0]:.2e} / {worst[1]:.2e}")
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
    fi, fd, _ = _far_segment(step)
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
    from trms_sim.docgen import markdown_table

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


def _sweep_summary(sweeps: Mapping[str, ScenarioResult], results: Mapping[str, ScenarioResult]):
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
        best_d = {
            i: min(labels, key=lambda k, i=i: sr.dstats[k][f"d{i}"]["rel_excl"]) for i in (1, 2)
        }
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
    from trms_sim.report import display_name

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
    from trms_sim.docgen import markdown_table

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


# ------------------------------------------------------------------ the document
@dataclass
class Figures:
    """PNG paths of the figures written, by name (each has an SVG beside it)."""

    paths: dict[str, list[Path]] = field(default_factory=dict)

    def add(self, name: str, written: Sequence[Path]) -> None:
        """Record the PNG of a figure written by :func:`trms_sim.report.save_figure`."""
        self.paths[name] = [p for p in written if p.suffix == ".png"]


def write_figures(
    results: Mapping[str, ScenarioResult],
    sweeps: Mapping[str, ScenarioResult],
    img_dir: Path,
) -> Figures:
    """Build every figure of the document from the saved runs into ``img_dir`` (PNG + SVG)."""
    from trms_sim.report import disturbance_figure, save_figure, tracking_figure

    img_dir.mkdir(parents=True, exist_ok=True)
    for old in list(img_dir.glob("*.png")) + list(img_dir.glob("*.svg")):
        old.unlink()  # the folder is this generator's; stale figures must not linger
    figs = Figures()
    pair = ("impc", "dob_mpc")
    for stem in PAPER_SCENARIOS:
        run = results[stem].run
        figs.add(
            f"{stem}_tracking",
            save_figure(tracking_figure(run, pair), img_dir / f"{stem}_tracking"),
        )
        figs.add(
            f"{stem}_disturbance",
            save_figure(disturbance_figure(run, pair), img_dir / f"{stem}_disturbance"),
        )
    fi, _, _ = _far_segment(results["paper_step"])
    t0 = fi["t_s"]
    figs.add(
        "paper_step_disturbance_zoom",
        save_figure(
            disturbance_figure(
                results["paper_step"].run,
                pair,
                t_range=(t0 - 0.1, t0 + 0.6),
                title=f"paper_step: d around the x2 step at t = {t0:g} s (zoom of Fig. 3 layout)",
            ),
            img_dir / "paper_step_disturbance_zoom",
        ),
    )
    for stem in BEYOND_SCENARIOS:
        run = results[stem].run
        figs.add(
            f"{stem}_tracking", save_figure(tracking_figure(run), img_dir / f"{stem}_tracking")
        )
        figs.add(
            f"{stem}_disturbance",
            save_figure(disturbance_figure(run), img_dir / f"{stem}_disturbance"),
        )
    figs.add("wo_sweep", save_figure(sweep_figure(sweeps, results), img_dir / "wo_sweep"))
    return figs


def build_document(
    results: Mapping[str, ScenarioResult],
    sweeps: Mapping[str, ScenarioResult],
    figs: Figures,
    doc_path: Path,
    runs_dir: Path,
) -> str:
    """Return the text of ``docs/reproduction.md``."""
    import os

    md_dir = doc_path.parent

    def fig(name: str, caption: str) -> str:
        pngs = figs.paths[name]
        imgs = "\n\n".join(
            f"![{p.stem}]({Path(os.path.relpath(p, md_dir)).as_posix()})" for p in pngs
        )
        svgs = ", ".join(
            f"[{p.stem}.svg]({Path(os.path.relpath(p.with_suffix('.svg'), md_dir)).as_posix()})"
            for p in pngs
        )
        return f"{imgs}\n\n*{caption}* (vector: {svgs})"

    step, circle = results["paper_step"], results["paper_circle"]
    v1 = verdict_claim1(step)
    v2, d_table = verdict_claim2(results)
    v3 = verdict_claim3(circle)
    try:
        runs_txt = Path(os.path.relpath(runs_dir, ROOT)).as_posix()
    except ValueError:
        runs_txt = str(runs_dir)
    out = [
        "# Reproducing the paper: figures, metrics and a verdict on each claim",
        "",
        f"> **Generated** by `{COMMAND}` (paths default to the repository; it runs every "
        f"experiment below into `{runs_txt}/` with `run_experiment`, builds the figures from "
        "the saved `.npz` files with `trms_sim.report`, and writes this file and "
        "`docs/img/reproduction/`). Every number, table, figure and verdict here is produced "
        "by that command; do not edit by hand. Compute times are wall-clock on the machine "
        "that ran it and vary between runs.",
        "",
        "Summary (rules, numbers and causes below):",
        "",
        _summary_table(v1, v2, v3, results),
        "",
        "## Setup",
        "",
        "### Table 1 (from `trms_sim.params.TABLE1` and `PAPER_WEIGHTS`)",
        "",
        _table1(),
        "",
        "### Scenarios",
        "",
        "The paper gives neither the simulation lengths nor the initial state; ours are in "
        "the configs (at rest, x = 0). The plant is the MuJoCo model of "
        "[model.md](model.md), simulated at 1 kHz; the controllers run every physics step.",
        "",
        _scenario_table([results[s] for s in (*PAPER_SCENARIOS, *BEYOND_SCENARIOS)]),
        "",
        "### Controllers",
        "",
        _controller_setup(),
        "",
        "### Decision rules",
        "",
        _rules_text(),
        "",
        "## Results",
        "",
        "### Scenario 1: steps (Fig. 2, Fig. 3)",
        "",
        fig("paper_step_tracking", "Fig. 2 equivalent: x1 with r1, u1, x2 with r2, u2."),
        "",
        fig("paper_step_disturbance", "Fig. 3 equivalent: true and estimated d1, d2."),
        "",
        fig(
            "paper_step_disturbance_zoom",
            "Zoom on the x2 step farthest from x_d: the lag of d̂ behind d.",
        ),
        "",
        _metrics_table(step, CONTROLLERS),
        "",
        "### Scenario 2: circle (Fig. 4, Fig. 5)",
        "",
        fig("paper_circle_tracking", "Fig. 4 equivalent: x1 with r1, u1, x2 with r2, u2."),
        "",
        fig("paper_circle_disturbance", "Fig. 5 equivalent: true and estimated d1, d2."),
        "",
        _metrics_table(circle, CONTROLLERS),
        "",
        "The figures show IMPC and DOB-MPC (the paper's pair); the tables add the offset-free "
        "variant. d statistics of the DOB-MPC in detail (at the control instants; "
        f'"transients out" leaves out {EXCLUDE_AFTER_JUMP_S * 1000:g} ms after t = 0 and '
        "after every reference jump; the best lag is the delay τ ≤ "
        f"{MAX_LAG_S * 1000:g} ms minimising RMSE(d̂(t) − d(t − τ)) over the kept samples):",
        "",
        d_table,
        "",
        "## Verdict",
        "",
        _verdict_md(v1),
        "",
        _verdict_md(v2),
        "",
        _verdict_md(v3),
        "",
        "## Disagreements with the paper, and what the testbed shows about why",
        "",
        "### 1. The same weights do not make the same controller",
        "",
        _disagreement_weights(step),
        "",
        "### 2. The nominal model is far from the plant (the errata)",
        "",
        _disagreement_model(step),
        "",
        "### 3. The absolute-u penalty (paper variant vs offset-free variant)",
        "",
        _disagreement_u_penalty(results),
        "",
        "### 4. Clipping versus constrained planning",
        "",
        _disagreement_saturation(step, sweeps["paper_step"]),
        "",
        "### 5. The observer gains (the paper gives none)",
        "",
        "The paper does not give L_x, L_d. Our default is a bandwidth design; the sweep in "
        '"Beyond the paper (4)" shows what w_o changes:',
        "",
        _sweep_summary(sweeps, results),
        "",
        "## Beyond the paper",
        "",
        "The same comparison, all three controllers, on the shipped extra scenarios (the "
        "scenario table above gives their disturbances, mismatch and sensors).",
        "",
    ]
    titles = {
        "gust": "(1) External gusts",
        "mismatch": "(2) Plant/model mismatch",
        "noisy_sensors": "(3) Sensor noise and quantisation",
    }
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
    out += [
        "### (4) Observer-bandwidth sweep",
        "",
        "The DOB-MPC (paper variant) with every ESO pole at exp(−w_o T_s), w_o ∈ {"
        + ", ".join(f"{w:g}" for w in SWEEP_BANDWIDTHS_RAD_S)
        + "} rad/s, nothing else changed; one run folder per scenario (`wo_sweep_<scenario>`). "
        "The IMPC row is the IMPC of the scenario's main run. rms Δu per step measures input "
        "chatter.",
        "",
        fig("wo_sweep", "Tracking RMSE and relative d error against w_o (IMPC dotted)."),
        "",
    ]
    for stem, sr in sweeps.items():
        out += [f"`{stem}`:", "", _sweep_table(sr, results[stem]), ""]
    out += [
        "### (5) The offset-free DOB-MPC variant",
        "",
        "RMSE over each scenario's verdict window [rad]; the last column of each axis compares "
        "the offset-free variant with the paper variant by the same rule.",
        "",
        _offset_free_summary(results),
        "",
    ]
    return "\n".join(out).rstrip() + "\n"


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
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    print(f"running scenarios into {args.out}")
    results = {s: run_scenario(s, args.out) for s in (*PAPER_SCENARIOS, *BEYOND_SCENARIOS)}
    print("running the observer-bandwidth sweep")
    sweeps = {
        s: run_scenario(s, args.out, controllers=_sweep_controllers(), name=f"wo_sweep_{s}")
        for s in SWEEP_SCENARIOS
    }
    print(f"writing figures into {args.img}")
    figs = write_figures(results, sweeps, args.img)
    text = build_document(results, sweeps, figs, args.doc.resolve(), args.out.resolve())
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(text)
    print(f"wrote {args.doc} ({time.perf_counter() - t_start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

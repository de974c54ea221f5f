"""The analysis behind ``docs/reproduction.md``: running the scenarios and computing the numbers.

Trajectory statistics (windows, d reconstruction, reference segments), the linear analysis of
the two loops (poles, rest offsets) and :func:`run_scenario`, which runs a shipped experiment
with :func:`trms_sim.experiment.run_experiment` and re-reads it from disk.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tools.reproduction.rules import (
    AXES,
    EXCLUDE_AFTER_JUMP_S,
    JUMP_RAD,
    MAX_LAG_S,
    SETTLED_TAIL_S,
    SWEEP_BANDWIDTHS_RAD_S,
)
from trms_sim.trajectory import Trajectory

if TYPE_CHECKING:
    from trms_sim.figures.runs import RunSet

ROOT = Path(__file__).resolve().parent.parent.parent
EXPERIMENTS = ROOT / "experiments"
PAPER_SCENARIOS = ("paper_step", "paper_circle")
BEYOND_SCENARIOS = ("gust", "mismatch", "noisy_sensors")
SWEEP_SCENARIOS = ("paper_step", "paper_circle", "noisy_sensors")
OFFSET_FREE = {
    "type": "dob_mpc",
    "label": "dob_mpc_offset_free",
    "parameters": {"variant": "offset_free"},
}
CONTROLLERS = ("impc", "dob_mpc", "dob_mpc_offset_free")


# ------------------------------------------------------------------ analysis of trajectories
def reference_jumps(tr: Trajectory, jump_rad: float = JUMP_RAD) -> list[float]:
    """Return the times [s] at which either reference jumps by more than ``jump_rad`` [rad]."""
    if tr.n < 2:
        return []
    big = np.any(np.abs(np.diff(tr.r, axis=0)) > jump_rad, axis=1)
    return [float(t) for t in tr.t[1:][big]]


def rms_du(tr: Trajectory) -> list[float]:
    """Return the RMS of the input change per physics step, (u1, u2) [N, V on the rig]: chatter."""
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
    d_true: np.ndarray | None = None,
) -> dict[str, dict[str, float]] | None:
    """Compare a controller's d̂ with the plant's true d, per axis, at the control instants.

    Returns None for a controller without d̂. Otherwise, per axis ``d1``, ``d2``:
    ``rms_d`` (RMS of the true d) [rad/s²] and ``rms_d_excl`` (the same, transients out);
    ``rmse`` and ``rel`` (RMSE of d̂ − d and its ratio
    to ``rms_d``) over all samples; ``rmse_excl``, ``rel_excl`` and ``peak_excl`` (largest
    |d̂ − d|) with ``exclude_s`` [s] after t = 0 and after each reference jump left out;
    ``peak`` over all samples; ``lag_s``, the delay τ in [0, ``max_lag_s``] minimising
    RMSE(d̂(t) − d(t − τ)) over the kept samples, and ``rmse_lagged``, that minimum (how much of
    the error a pure delay explains).

    ``d_true`` (physics rate, shape (n, 2)) replaces the trajectory's own truth, which is the
    d of the paper's eq. (3): a controller designed on another model estimates that model's d
    (:func:`design_disturbance`).
    """
    d_hat = tr.d_hat
    if d_hat is None or len(d_hat) == 0:
        return None
    t = tr.t_ctrl
    d = (tr.d_true if d_true is None else d_true)[tr.ctrl_index]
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
            "rms_d_excl": rms_k,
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


def design_point_rad(ctrl_type: str, params: Mapping[str, Any]) -> tuple[float, float] | None:
    """Return a plant-mode controller's ``design_point_rad`` [rad], None for the paper form."""
    from trms_sim.controller import registry

    p = registry()[ctrl_type].Params(**params)
    if ctrl_type != "lqi" and getattr(p, "nominal", "paper") != "plant":
        return None
    dp = getattr(p, "design_point_rad")  # every plant-mode Params has it  # noqa: B009
    return float(dp[0]), float(dp[1])


def design_disturbance(
    tr: Trajectory, exp: Any, design_point: Sequence[float], base_dir: Path | None = None
) -> np.ndarray:
    """Return the true lumped d of a plant-mode design, on the physics grid [rad/s²].

    A controller with ``nominal = "plant"`` models the plant as δẋ = A δx + B δu + B_d d about
    its trim (x*, u*) at ``design_point`` (:mod:`controllers.plant_model`), with d on the two
    angular accelerations. Its true d is what that model misses: d = a − (A δx + B δu)[2:4],
    with a = (v_{k+1} − v_k)/h the angular accelerations the integrator took over each step
    (as :attr:`trms_sim.plant.Plant.true_disturbance` for eq. (3)), δx the state (with the
    rotor speeds on the rig) less x*, δu the applied input less u*. Computed here from the
    saved trajectory and the experiment's design model (:func:`trms_sim.design.design_model`),
    independently of the controller's own arrays. At a control period of k > 1 physics steps
    each entry is the mean of that d over the k steps ending there (the held value the
    discrete design can represent). The last step (no v_{k+1}) is NaN.
    """
    from trms_sim.design import design_model

    design = design_model(exp, base_dir or EXPERIMENTS)
    x_s, u_s = design.trim(np.asarray(design_point, dtype=float))
    A, B = design.linearize(x_s, u_s)
    if len(x_s) == 4:
        X = tr.x
    else:
        assert tr.rotor_speed is not None  # a design with rotor states runs on the rig
        X = np.hstack([tr.x, tr.rotor_speed])
    dX = X - x_s
    dU = tr.u_applied - u_s
    d = np.full((tr.n, 2), np.nan)
    a = np.diff(tr.x[:, 2:4], axis=0) / tr.dt
    d[:-1] = a - dX[:-1] @ A[2:4].T - dU[:-1] @ B[2:4].T
    # The design's d is one value per control period (held over it, the ZOH of B_dd): its
    # truth at a control instant is the mean over the period before it, the part a sampled
    # estimator can represent (the physics-rate d also carries friction and rotor ripple
    # far above the control rate's Nyquist frequency).
    k = max(1, int(round(tr.control_period_s / tr.dt)))
    if k > 1:
        c = np.nancumsum(np.vstack([np.zeros((1, 2)), d]), axis=0)
        mean = np.full_like(d, np.nan)
        mean[k - 1 :] = (c[k:] - c[:-k]) / k
        mean[-1] = np.nan  # its window holds the NaN of the last step
        d = mean
    return d


def segment_stats(
    tr: Trajectory, axis: int, settled_tail_s: float = SETTLED_TAIL_S
) -> list[dict[str, float]]:
    """Return per reference segment of one output (piecewise-constant references only).

    Each row: ``t_s`` (start) [s], ``level`` and ``step`` (the new value and the jump) [rad],
    ``iae`` over the segment [rad·s], ``iae_per_rad`` = iae/|step| [s], ``overshoot`` [%],
    ``settled_error`` (mean r − x over the segment's last ``settled_tail_s``) [rad],
    ``saturated_ms``: time the input of the same axis (u1 for x1, u2 for x2) spent at a
    limit during the segment [ms] (the run's own limits: ±15 N on the paper's plant, ±2.5 V
    on the rig).
    """
    from trms_sim.figures.runs import input_range

    (lo, hi), _ = input_range(tr)
    u = tr.u_cmd[:, axis]
    at_limit = (u >= hi[axis] - 1e-9) | (u <= lo[axis] + 1e-9)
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
    run: RunSet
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
    w: float = p.angular_frequency_rad_s or 2.0 * math.pi * p.frequency_hz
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
    overrides: Sequence[str] = (),
) -> tuple[Any, dict[str, Any]]:
    """Load ``experiments/<stem>.toml`` with recording off, by default adding offset-free DOB-MPC.

    The offset-free variant is a third ``[[controllers]]`` entry, label ``dob_mpc_offset_free``.

    Args:
        stem: the shipped experiment's file stem.
        controllers: replace the config's controllers with these ``[[controllers]]`` tables.
        name: the experiment (output folder) name; the stem by default.
        add_offset_free: append the offset-free variant (ignored when ``controllers`` is given).
        overrides: further ``key=value`` overrides (``trms run --set``).

    Returns:
        The validated experiment and the resolved mapping saved beside the run.
    """
    from trms_sim.config import apply_overrides, parse_experiment, read_toml

    path = EXPERIMENTS / f"{stem}.toml"
    data = apply_overrides(read_toml(path), ["recording.enabled=false", *overrides], str(path))
    data["name"] = name or stem
    if controllers is not None:
        data["controllers"] = controllers
    elif add_offset_free:
        data["controllers"] = [*data["controllers"], dict(OFFSET_FREE)]
    return parse_experiment(data, str(path)), data


def analyse_run(exp: Any, out_dir: Path, metrics: Mapping[str, Any]) -> ScenarioResult:
    """Load a saved run folder of ``exp`` and compute the statistics the page uses.

    Args:
        exp: the validated experiment that was run.
        out_dir: its run folder (``<out>/<name>/``, with the ``.npz`` files).
        metrics: ``metrics.json``'s mapping of that run.
    """
    from trms_sim.figures.runs import load_run

    run = load_run(out_dir)
    w0, wtext = evaluation_window(exp)
    windowed = {k: window_tracking(tr, w0) for k, tr in run.trajectories.items()}
    dstats = {}
    for cc in exp.controllers:
        tr = run.trajectories.get(cc.name)
        if tr is None or tr.d_hat is None:
            continue
        dp = design_point_rad(cc.type, cc.parameters)
        truth = None if dp is None else design_disturbance(tr, exp, dp)
        if (st := disturbance_stats(tr, d_true=truth)) is not None:
            dstats[cc.name] = st
    return ScenarioResult(exp.name, exp, run, metrics["controllers"], w0, wtext, windowed, dstats)


def run_scenario(
    stem: str,
    runs_dir: Path,
    *,
    controllers: list[dict[str, Any]] | None = None,
    name: str | None = None,
    overrides: Sequence[str] = (),
    reuse: bool = False,
    log: Callable[[str], None] = print,
) -> ScenarioResult:
    """Run one experiment into ``runs_dir`` and re-read it from disk for the analysis.

    Args:
        stem: the shipped experiment's file stem.
        runs_dir: the runs folder; the run goes to ``<runs_dir>/<name>/``.
        controllers: replace the config's controllers with these ``[[controllers]]`` tables.
        name: the run's name (default: the stem).
        overrides: ``key=value`` overrides of the experiment, as ``trms run --set``.
        reuse: analyse the run folder already in ``runs_dir`` when it holds this experiment's
            controllers, instead of running it again (it is not checked to be current: for
            re-rendering the page's text only).
        log: where the progress line goes.
    """
    import json

    from trms_sim.experiment import run_experiment

    exp, data = load_scenario(stem, controllers=controllers, name=name, overrides=overrides)
    old = runs_dir / exp.name / "metrics.json"
    if reuse and old.exists():
        metrics = json.loads(old.read_text())
        if set(metrics["controllers"]) == {c.label or c.type for c in exp.controllers}:
            log(f"  reused {exp.name}")
            return analyse_run(exp, runs_dir / exp.name, metrics)
    t0 = time.perf_counter()
    result = run_experiment(exp, data, runs_dir, base_dir=EXPERIMENTS, record=False)
    log(
        f"  ran {exp.name}: {', '.join(result.trajectories)} "
        f"({time.perf_counter() - t0:.1f} s wall)"
    )
    assert result.out_dir is not None  # run_experiment writes one: it was given runs_dir
    return analyse_run(exp, result.out_dir, result.metrics)


def sweep_controllers() -> list[dict[str, Any]]:
    """Return the ``[[controllers]]`` tables of the observer-bandwidth sweep (one per w_o)."""
    return [
        {
            "type": "dob_mpc",
            "label": f"dob_mpc_wo{w:g}",
            "parameters": {"observer_bandwidth_rad_s": w},
        }
        for w in SWEEP_BANDWIDTHS_RAD_S
    ]


def linearisation_x2(sr: ScenarioResult) -> float:
    """Return the x2 [rad] the run's DOB-MPC is linearised at: x_d's, or its design point."""
    from trms_sim.model import OPERATING_POINT

    cc = next(c for c in sr.exp.controllers if c.name == "dob_mpc")
    dp = design_point_rad(cc.type, cc.parameters)
    return float(OPERATING_POINT[1]) if dp is None else dp[1]


def far_segment(step: ScenarioResult) -> tuple[dict[str, Any], dict[str, Any], float]:
    """Return the x2 segment farthest from the linearisation point (IMPC row, DOB-MPC row).

    The point is x_d's x2 = π/16 for the paper's controllers, the design point's x2 for the
    plant-mode ones (:func:`linearisation_x2`); the third value is the distance [rad].
    """
    x2_lin = linearisation_x2(step)
    seg_i = segment_stats(step.traj("impc"), 1)
    seg_d = segment_stats(step.traj("dob_mpc"), 1)
    dist = [abs(r["level"] - x2_lin) for r in seg_i]
    k = int(np.argmax(dist))
    return seg_i[k], seg_d[k], dist[k]

"""Metrics: pure functions of a :class:`~trms_sim.trajectory.Trajectory`.

Tracking errors are e = r − x for the outputs x1, x2 [rad], on the physics grid (the
plant's truth, not the measurement). Integrals are rectangle sums with the physics step dt.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trms_sim.trajectory import Trajectory

__all__ = [
    "tracking_metrics",
    "step_metrics",
    "input_metrics",
    "compute_metrics",
    "metrics",
    "METRIC_UNITS",
    "metric_units",
]

METRIC_UNITS: dict[str, str] = {
    "duration_s": "s",
    "rmse": "rad",
    "iae": "rad·s",
    "ise": "rad²·s",
    "itae": "rad·s²",
    "max_abs_error": "rad",
    "rmse_vs_hold": "1",
    "overshoot_percent": "%",
    "settling_time_2pct_s": "s",
    "control_energy": "N²·s",
    "total_variation": "N",
    "saturation_fraction": "1",
    "d_rmse": "rad/s²",
    "compute_time_s": "s",
    "deadline_s": "s",
    "deadline_misses": "1",
    "control_steps": "1",
    "solver_fallbacks": "1",
}
"""The unit of each metric of :func:`metrics`, by its group (``rmse`` for ``rmse.x1``), for a
plant whose input is a thrust [N] (the paper's); :func:`metric_units` gives them for any input
unit (V on the rig). The exported tables carry them (:mod:`trms_sim.tables`)."""

_INPUT_METRICS = {"control_energy": "{}²·s", "total_variation": "{}"}
"""The metrics whose unit is the input's: their unit with ``{}`` for the input's."""


def metric_units(input_unit: str = "N") -> dict[str, str]:
    """Return :data:`METRIC_UNITS` for a plant whose input u is in ``input_unit``.

    ``control_energy`` is in (input unit)²·s and ``total_variation`` in the input unit:
    V²·s and V on the rig driven by its control voltages, N²·s and N on the paper's plant.
    """
    out = dict(METRIC_UNITS)
    out.update({k: f.format(input_unit) for k, f in _INPUT_METRICS.items()})
    return out


OUTPUTS = ("x1", "x2")
INPUTS = ("u1", "u2")


def tracking_metrics(traj: Trajectory) -> dict[str, dict[str, float]]:
    """Return RMSE, IAE, ISE, ITAE and max |e| per output (rad, rad·s, rad²·s, rad·s², rad).

    Also ``rmse_vs_hold`` [1]: the RMSE over the RMSE of holding the initial angles, r − x(0)
    over the same samples (what doing nothing scores on this reference); below 1 the
    controller beats holding still, and issue 23's "tracks" is at most 0.5. NaN when the
    reference never leaves x(0) on that axis.
    """
    e = traj.r - traj.x[:, :2]
    dt = traj.dt
    t = traj.t
    out: dict[str, dict[str, float]] = {
        k: {} for k in ("rmse", "iae", "ise", "itae", "max_abs_error", "rmse_vs_hold")
    }
    hold = traj.r - traj.x[:1, :2] if len(e) else e
    for i, name in enumerate(OUTPUTS):
        ei = e[:, i]
        out["rmse"][name] = float(np.sqrt(np.mean(ei**2))) if len(ei) else float("nan")
        out["iae"][name] = float(np.sum(np.abs(ei)) * dt)
        out["ise"][name] = float(np.sum(ei**2) * dt)
        out["itae"][name] = float(np.sum(t * np.abs(ei)) * dt)
        out["max_abs_error"][name] = float(np.max(np.abs(ei))) if len(ei) else float("nan")
        h = float(np.sqrt(np.mean(hold[:, i] ** 2))) if len(ei) else 0.0
        out["rmse_vs_hold"][name] = out["rmse"][name] / h if h > 0 else float("nan")
    return out


def _steps(r: np.ndarray, tol: float = 1e-9) -> list[tuple[int, int]]:
    """Return (start, end) index ranges over which r holds still after a jump."""
    jumps = np.flatnonzero(np.abs(np.diff(r)) > tol) + 1
    if len(jumps) == 0:
        return []
    ends = list(jumps[1:]) + [len(r)]
    segs = []
    for a, b in zip(jumps, ends, strict=True):
        if b - a > 1 and np.all(np.abs(r[a:b] - r[a]) <= tol):
            segs.append((int(a), int(b)))
    return segs


def step_metrics(traj: Trajectory, band: float = 0.02) -> dict[str, dict[str, Any]]:
    """Return overshoot [%] and settling time [s] into ±band of each reference step, per output.

    Only references that are piecewise constant are measured (None otherwise). For each jump
    of size Δ from level a to level b: overshoot = max(0, max over the segment of
    (x − b)·sign(Δ)) / |Δ| · 100; settling time = time after the jump until x stays within
    band·|Δ| of b to the segment's end (None if it never settles). The worst over the steps is
    reported, and each step's values under ``per_step``.
    """
    out: dict[str, dict[str, Any]] = {"overshoot_percent": {}, "settling_time_2pct_s": {}}
    per_step: dict[str, list[dict[str, float | None]]] = {}
    for i, name in enumerate(OUTPUTS):
        r, x = traj.r[:, i], traj.x[:, i]
        segs = _steps(r)
        changes = np.flatnonzero(np.abs(np.diff(r)) > 1e-9)
        piecewise_constant = len(segs) > 0 and len(changes) == len(segs)
        if not piecewise_constant:
            out["overshoot_percent"][name] = None
            out["settling_time_2pct_s"][name] = None
            continue
        rows = []
        for a, b in segs:
            before, level = r[a - 1], r[a]
            delta = level - before
            seg = x[a:b]
            over = max(0.0, float(np.max((seg - level) * np.sign(delta)))) / abs(delta) * 100
            outside = np.flatnonzero(np.abs(seg - level) > band * abs(delta))
            if len(outside) == 0:
                settle: float | None = 0.0
            elif outside[-1] == len(seg) - 1:
                settle = None  # still outside the band when the segment ends
            else:
                settle = float((outside[-1] + 1) * traj.dt)
            rows.append({"t_s": float(traj.t[a]), "overshoot_percent": over, "settling_s": settle})
        per_step[name] = rows
        out["overshoot_percent"][name] = max(r_["overshoot_percent"] for r_ in rows)
        settles = [r_["settling_s"] for r_ in rows]
        out["settling_time_2pct_s"][name] = None if None in settles else max(settles)
    out["per_step"] = per_step
    return out


def input_metrics(
    traj: Trajectory, u_min: np.ndarray, u_max: np.ndarray, tol: float = 1e-9
) -> dict[str, dict[str, float]]:
    """Return control energy ∫u² dt [u²·s], total variation Σ|Δu| [u], saturation fraction.

    In the plant's input unit u (:attr:`Trajectory.input_unit`: N on the paper's plant, V on
    the rig).

    The saturation fraction is the share of physics steps at which the command reached a
    limit (within ``tol``).
    """
    u = traj.u_applied
    uc = traj.u_cmd
    out: dict[str, dict[str, float]] = {
        "control_energy": {},
        "total_variation": {},
        "saturation_fraction": {},
    }
    for i, name in enumerate(INPUTS):
        out["control_energy"][name] = float(np.sum(u[:, i] ** 2) * traj.dt)
        out["total_variation"][name] = float(np.sum(np.abs(np.diff(u[:, i]))))
        sat = (uc[:, i] >= u_max[i] - tol) | (uc[:, i] <= u_min[i] + tol)
        out["saturation_fraction"][name] = float(np.mean(sat)) if len(sat) else float("nan")
    return out


def disturbance_metrics(traj: Trajectory) -> dict[str, dict[str, float]] | None:
    """Return the RMSE of the controller's d̂ against the plant's true d at control instants.

    d̂ is the trajectory's column read through the StateEstimator protocol; None when the
    controller reports no disturbance estimate.
    """
    d_hat = traj.d_hat
    if d_hat is None:
        return None
    d_true = traj.d_true[traj.ctrl_index]
    ok = np.all(np.isfinite(d_true), axis=1) & np.all(np.isfinite(d_hat), axis=1)
    err = d_hat[ok] - d_true[ok]
    return {
        "d_rmse": {
            f"d{i + 1}": float(np.sqrt(np.mean(err[:, i] ** 2))) if len(err) else float("nan")
            for i in range(2)
        }
    }


def compute_metrics(traj: Trajectory) -> dict[str, Any]:
    """Return compute time p50, p99, max [s] and deadline misses against the control period."""
    ct = traj.compute_time_s[np.isfinite(traj.compute_time_s)]
    if len(ct) == 0:
        stats = {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    else:
        p50, p99 = np.percentile(ct, [50, 99])
        stats = {"p50": float(p50), "p99": float(p99), "max": float(ct.max())}
    # A controller slower than the loop's calls (it holds its input between updates) has its
    # own period as its deadline; counting its updates against the 1 ms loop would call every
    # update of a 50 ms MPC late.
    deadline_s = max(traj.control_period_s, traj.meta.get("controller_update_period_s") or 0.0)
    return {
        "compute_time_s": stats,
        "deadline_s": float(deadline_s),
        "deadline_misses": int(np.sum(ct > deadline_s)),
        "control_steps": int(len(ct)),
    }


def metrics(traj: Trajectory, u_min: np.ndarray, u_max: np.ndarray) -> dict[str, Any]:
    """All metrics of one run, in the ``metrics.json`` shape for one controller.

    Saturation is judged against the plant's own input range when the run recorded it
    (``meta["input_limits"]``, every engine run: ±2.5 V on the rig); ``u_min``, ``u_max`` [N]
    are the fallback for a trajectory saved without it. ``input_unit`` names the unit of u
    (:attr:`Trajectory.input_unit`), that of ``control_energy`` and ``total_variation``
    (:func:`metric_units`).
    """
    lim = traj.meta.get("input_limits")
    if lim is not None:
        u_min, u_max = np.asarray(lim[0], dtype=float), np.asarray(lim[1], dtype=float)
    out: dict[str, Any] = {"status": traj.status, "failure": traj.failure}
    out["input_unit"] = traj.input_unit
    if traj.meta.get("traceback"):  # a controller that raised: where, kept with the result
        out["traceback"] = traj.meta["traceback"]
    out["duration_s"] = float(traj.n * traj.dt)
    out.update(tracking_metrics(traj))
    out.update(step_metrics(traj))
    out.update(input_metrics(traj, u_min, u_max))
    dist = disturbance_metrics(traj)
    if dist is not None:
        out.update(dist)
    out.update(compute_metrics(traj))
    # Read through the controller's declaration: a count of failed solves, if it has one.
    for fld in traj.telemetry_fields:
        if fld.name == "solver/fallbacks" and fld.unit == "1" and len(traj.telemetry[fld.name]):
            out["solver_fallbacks"] = int(np.nanmax(traj.telemetry[fld.name]))
    return out

"""The IMPC's QP paths side by side: DAQP vs OSQP, shortcut on/off, per-rotor split on/off.

Every variant *replays* the measurements of one reference run (the default IMPC, DAQP, on the
step scenario through :func:`~trms_sim.loop.run_closed_loop`): each variant is reset and fed
the same ``(t, y, r)`` sequence, so all variants solve the same QPs (up to the 1e-9 N by which
their own previous inputs may differ) and their first moves can be compared step by step
against the reference. Timing is ``perf_counter`` around ``controller.step``, as in the loop.

The solver-only time comes from a replay whose backends' inner solver objects are wrapped by a
timing proxy (``update`` and ``solve`` of ``daqp.Model`` and ``osqp.OSQP``: every call into the
library per step): the rest of a step (θ, K θ, the feasibility test, the shift of the bounds,
the cold-start guess, the projection) is the difference.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from benchmarks.common import Log, Settings, load, median_of, per_step_stats
from controllers.impc import IMPC
from trms_sim.config import Experiment
from trms_sim.controller import make
from trms_sim.experiment import build_controller, build_plant, build_references
from trms_sim.loop import run_closed_loop
from trms_sim.model import nominal_model
from trms_sim.params import TABLE1
from trms_sim.trajectory import Trajectory

AGREE_N = 1e-6
"""First moves of two variants agree when they differ by at most this [N]."""


def reference_run(exp: Experiment) -> Trajectory:
    """Run the experiment's default IMPC through ``run_closed_loop``: the replay's source."""
    cc = next(c for c in exp.controllers if c.type == "impc")
    plant = build_plant(exp)
    ctrl = build_controller(exp, cc)
    x0 = np.array([*exp.plant.initial_angles_rad, *exp.plant.initial_rates_rad_s])
    traj = run_closed_loop(
        plant,
        ctrl,
        build_references(exp),
        exp.run.duration_s,
        x0=x0,
        control_period_steps=exp.control_period_steps,
    )
    if traj.status != "ok":
        raise RuntimeError(f"reference IMPC run diverged: {traj.failure}")
    return traj


def make_impc(exp: Experiment, **params: Any) -> IMPC:
    """Build the experiment's IMPC with some parameters overridden."""
    cc = next(c for c in exp.controllers if c.type == "impc")
    period_s = exp.control_period_steps * exp.plant.timestep_s
    return make("impc", nominal_model(TABLE1, Ts=period_s), {**cc.parameters, **params})  # type: ignore[return-value]


class _TimedSolver:
    """Delegates to a solver object; accumulates the wall time in its ``update`` and ``solve``.

    Both are the library's work: a DAQP ``update`` with a new working set refactorises it.
    """

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.elapsed = 0.0

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        out = self._inner.solve(*args, **kwargs)
        self.elapsed += time.perf_counter() - t0
        return out

    def update(self, *args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        out = self._inner.update(*args, **kwargs)
        self.elapsed += time.perf_counter() - t0
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


def _wrap_solvers(ctrl: IMPC) -> list[_TimedSolver]:
    proxies = []
    for backend in ctrl.solver.backends:
        attr = "_model" if hasattr(backend, "_model") else "_solver"
        proxy = _TimedSolver(getattr(backend, attr))
        setattr(backend, attr, proxy)
        proxies.append(proxy)
    return proxies


def replay(ctrl: IMPC, traj: Trajectory, *, solver_time: bool = False) -> dict[str, np.ndarray]:
    """Feed the reference run's measurements to ``ctrl``; return u, times and solver facts.

    Returns arrays over the control calls: ``u`` (m, 2) [N], ``time_s``, ``shortcut`` (1 where
    no solver ran), ``iterations``, ``fallbacks`` (cumulative), ``theta`` (m, 10) and, with
    ``solver_time``, ``solver_s``: the time inside the solver library's own ``solve``.
    """
    proxies = _wrap_solvers(ctrl) if solver_time else []
    m = len(traj.ctrl_index)
    u = np.empty((m, 2))
    ts = np.empty(m)
    sc = np.empty(m)
    it = np.empty(m)
    fb = np.empty(m)
    ab = np.empty(m)
    st = np.zeros(m)
    theta = np.empty((m, len(ctrl.theta)))
    ctrl.reset(traj.y[0])
    perf = time.perf_counter
    t, r, y, idx = traj.t, traj.r, traj.y, traj.ctrl_index
    step, telemetry = ctrl.step, ctrl.telemetry
    for j in range(m):
        k = idx[j]
        for p in proxies:
            p.elapsed = 0.0
        t0 = perf()
        u[j] = step(t[k], y[j], r[k])
        ts[j] = perf() - t0
        tel = telemetry()
        sc[j] = tel["solver/used_shortcut"]
        it[j] = tel["solver/iterations"]
        fb[j] = tel["solver/fallbacks"]
        ab[j] = tel["solver/active_bounds"]
        theta[j] = ctrl._theta  # read in place; the property would copy per step
        if proxies:
            st[j] = sum(p.elapsed for p in proxies)
    out = {
        "u": u,
        "time_s": ts,
        "shortcut": sc,
        "iterations": it,
        "fallbacks": fb,
        "active_bounds": ab,
        "theta": theta,
    }
    if solver_time:
        out["solver_s"] = st
    return out


def variants(osqp_eps: float) -> dict[str, dict[str, Any]]:
    """Return the compared IMPC variants by label: solver x shortcut x split, and for DAQP
    with the shortcut, the saturated shortcut off."""
    out = {}
    for solver in ("daqp", "osqp"):
        for shortcut in (True, False):
            for split in (True, False):
                label = (
                    f"{solver}{'' if shortcut else ' no-shortcut'}{'' if split else ' no-split'}"
                )
                params: dict[str, Any] = {
                    "solver": solver,
                    "unconstrained_shortcut": shortcut,
                    "split_qp": split,
                }
                if solver == "osqp":
                    params |= {"osqp_eps_abs": osqp_eps, "osqp_eps_rel": osqp_eps}
                out[label] = params
                if solver == "daqp" and shortcut:
                    # The unconstrained shortcut alone: DAQP solves the saturated plans too.
                    out[label.replace("daqp", "daqp no-saturated")] = params | {
                        "saturated_shortcut": False
                    }
    return out


def _agreement(res: dict[str, np.ndarray], u_ref: np.ndarray) -> float:
    return float(np.max(np.abs(res["u"] - u_ref)))


def calibrate_osqp(
    exp: Experiment, traj: Trajectory, tolerances: tuple[float, ...], log: Log
) -> dict[str, Any]:
    """Find the loosest OSQP tolerance whose first moves match DAQP's to AGREE_N on every step.

    Checked with the shortcut off (OSQP solves every step) and on, both with the split.
    """
    u_ref = traj.u_cmd[traj.ctrl_index]
    tried = []
    for eps in tolerances:
        worst = 0.0
        for shortcut in (False, True):
            ctrl = make_impc(
                exp,
                solver="osqp",
                osqp_eps_abs=eps,
                osqp_eps_rel=eps,
                unconstrained_shortcut=shortcut,
            )
            worst = max(worst, _agreement(replay(ctrl, traj), u_ref))
        tried.append({"eps": eps, "max_abs_diff_N": worst})
        log(f"OSQP eps {eps:g}: max |u - u_daqp| = {worst:.2e} N")
        if worst <= AGREE_N:
            return {"eps": eps, "tried": tried, "agrees": True}
    return {"eps": tolerances[-1], "tried": tried, "agrees": False}


def run_solvers(settings: Settings, log: Log) -> tuple[dict[str, Any], dict[str, Any]]:
    """Compare the variants on replays of the step scenario; return (section, replay data).

    The replay data (the reference run, its θ sequence and the default variant's per-step
    time, median over the repeats) feed the peers' comparison.
    """
    exp = load("paper_step", settings.scenarios["paper_step"])
    traj = reference_run(exp)
    u_ref = traj.u_cmd[traj.ctrl_index]
    cal = calibrate_osqp(exp, traj, settings.osqp_tolerances, log)
    var = variants(cal["eps"])
    if settings.solver_variants is not None:
        var = {k: v for k, v in var.items() if k in settings.solver_variants}
    raw: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in var}
    for rep in range(settings.repeats):
        log(f"solver variants, repeat {rep + 1}/{settings.repeats}")
        for label, params in var.items():
            raw[label].append(replay(make_impc(exp, **params), traj))
    section: dict[str, Any] = {
        "scenario": exp.name,
        "duration_s": exp.run.duration_s,
        "osqp_calibration": cal,
        "variants": {},
    }
    for label, runs in raw.items():
        solved = [r["time_s"][r["shortcut"] == 0] for r in runs]
        section["variants"][label] = {
            "params": var[label],
            "all_steps": median_of([per_step_stats(r["time_s"]) for r in runs]),
            "solver_steps": median_of([per_step_stats(s) for s in solved if len(s)])
            if any(len(s) for s in solved)
            else {"n": 0},
            "solver_step_fraction": float(np.mean(runs[0]["shortcut"] == 0)),
            "iterations_mean_on_solver_steps": float(
                np.mean(runs[0]["iterations"][runs[0]["shortcut"] == 0])
            )
            if np.any(runs[0]["shortcut"] == 0)
            else 0.0,
            "iterations_max": float(runs[0]["iterations"].max()),
            "fallbacks": int(runs[0]["fallbacks"][-1]),
            "max_abs_diff_vs_daqp_N": max(_agreement(r, u_ref) for r in runs),
        }
    section["solver_only"] = solver_only(exp, traj, settings, log)
    ref = raw["daqp"]
    data = {
        "exp": exp,
        "traj": traj,
        "theta": ref[0]["theta"],
        "u": ref[0]["u"],
        "shortcut": ref[0]["shortcut"],
        "active_bounds": ref[0]["active_bounds"],
        "time_s": np.median(np.stack([r["time_s"] for r in ref]), axis=0),
    }
    return section, data


def solver_only(exp: Experiment, traj: Trajectory, settings: Settings, log: Log) -> dict[str, Any]:
    """Split the per-step time of DAQP steps into the solver's own time and the rest.

    For the default (split, n = 100 per rotor) and the unsplit QP (n = 200), shortcut on; the
    split QP without the saturated shortcut (DAQP also on the plans at their bounds); and the
    split QP with the shortcut off (DAQP every step).
    """
    cases = {
        "daqp (split, n=100 per block)": {},
        "daqp no-split (n=200)": {"split_qp": False},
        "daqp no-saturated (split)": {"saturated_shortcut": False},
        "daqp no-shortcut (split)": {"unconstrained_shortcut": False},
    }
    out = {}
    for label, params in cases.items():
        per_rep = []
        for rep in range(settings.repeats):
            log(f"solver-only time: {label}, repeat {rep + 1}/{settings.repeats}")
            res = replay(make_impc(exp, **params), traj, solver_time=True)
            mask = res["shortcut"] == 0
            if not mask.any():
                continue
            total, solver = res["time_s"][mask], res["solver_s"][mask]
            iters = res["iterations"][mask]
            w = int(np.argmax(total[1:])) + 1 if len(total) > 1 else 0  # the first call apart
            per_rep.append(
                {
                    "steps": int(mask.sum()),
                    "step_p50_us": float(np.percentile(total, 50) * 1e6),
                    "step_p99_us": float(np.percentile(total, 99) * 1e6),
                    "solver_p50_us": float(np.percentile(solver, 50) * 1e6),
                    "solver_p99_us": float(np.percentile(solver, 99) * 1e6),
                    "rest_p50_us": float(np.percentile(total - solver, 50) * 1e6),
                    "rest_p99_us": float(np.percentile(total - solver, 99) * 1e6),
                    "solver_share_of_time": float(solver.sum() / total.sum()),
                    # The slowest solver step after the first: what bounds the max.
                    "worst_step_us": float(total[w] * 1e6),
                    "worst_step_solver_us": float(solver[w] * 1e6),
                    "worst_step_iterations": float(iters[w]),
                    "iterations_p50": float(np.percentile(iters, 50)),
                    # Bounds active in the solved plans: a dual active-set iteration works on
                    # the working set, so its size sets the cost.
                    "active_bounds_p50": float(np.percentile(res["active_bounds"][mask], 50)),
                    "iterations_p99": float(np.percentile(iters, 99)),
                    # The cost of one DAQP iteration (its solves are mostly 1-5 iterations).
                    "solver_us_per_iteration_median": float(
                        np.median(solver[iters > 0] / iters[iters > 0]) * 1e6
                    )
                    if np.any(iters > 0)
                    else 0.0,
                }
            )
        out[label] = median_of(per_rep) if per_rep else {"steps": 0}
    return out

"""How the controllers' cost grows with the horizon N.

Per N: the IMPC's construction (condensing, the gains, the split, the QP backends' set-up),
its per-step compute on the first seconds of the step scenario, and its memory; the DOB-MPC's
gain precomputation (``dp_gains``, the corrected DP recursion) and its per-step compute, which
does not depend on N (the gains fold into two fixed-size products).

Memory, two views: ``tracemalloc`` in this process (what Python and numpy allocate while the
controller is built, peak and retained), and the resident-set growth of a fresh subprocess that
builds it (:mod:`benchmarks.probe`), which also counts the QP libraries' own C allocations.
"""

from __future__ import annotations

import gc
import time
import tracemalloc
from typing import Any

import numpy as np

from benchmarks.common import Log, Settings, load, median_of, per_step_stats
from benchmarks.probe import run_probes
from controllers.dob_mpc import dp_gains
from trms_sim.config import Experiment
from trms_sim.controller import NominalModel, make
from trms_sim.experiment import build_plant, build_references
from trms_sim.loop import run_closed_loop
from trms_sim.model import nominal_model
from trms_sim.params import PAPER_WEIGHTS, TABLE1


def _segment(settings: Settings) -> list[str]:
    ov = list(settings.scenarios["paper_step"])
    ov = [o for o in ov if not o.startswith("run.duration_s=")]
    return [*ov, f"run.duration_s={settings.scaling_segment_s!r}"]


def _build_time(key: str, nom: NominalModel, params: dict[str, Any]) -> float:
    gc.collect()
    t0 = time.perf_counter()
    make(key, nom, params)
    return time.perf_counter() - t0


def _memory(key: str, nom: NominalModel, params: dict[str, Any]) -> dict[str, float]:
    gc.collect()
    tracemalloc.start()
    ctrl = make(key, nom, params)
    retained, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del ctrl
    return {"tracemalloc_peak_MiB": peak / 2**20, "tracemalloc_retained_MiB": retained / 2**20}


def _steps(exp: Experiment, key: str, params: dict[str, Any]) -> dict[str, Any]:
    nom = nominal_model(TABLE1, Ts=exp.control_period_steps * exp.plant.timestep_s)
    ctrl = make(key, nom, params)
    plant = build_plant(exp)
    traj = run_closed_loop(
        plant,
        ctrl,
        build_references(exp),
        exp.run.duration_s,
        control_period_steps=exp.control_period_steps,
    )
    if traj.status != "ok":
        raise RuntimeError(f"scaling run {key} {params} diverged: {traj.failure}")
    stats = per_step_stats(traj.compute_time_s)
    if "solver/used_shortcut" in traj.telemetry:
        stats["shortcut_fraction"] = float(np.mean(traj.telemetry["solver/used_shortcut"]))
    return stats


def run_scaling(settings: Settings, log: Log) -> dict[str, Any]:
    """Return, per N, the IMPC's set-up, per-step time and memory, and the DOB-MPC's."""
    exp = load("paper_step", _segment(settings))
    nom = nominal_model(TABLE1, Ts=exp.control_period_steps * exp.plant.timestep_s)
    W = PAPER_WEIGHTS
    Q, R, P = (np.diag(np.asarray(w, dtype=float)) for w in (W.Q, W.R, W.P))
    rows: list[dict[str, Any]] = []
    for N in settings.horizons:
        params = {"horizon_steps": N}
        build, gains, dob_build, impc_steps, dob_steps = [], [], [], [], []
        for rep in range(settings.repeats):
            log(f"scaling: N = {N}, repeat {rep + 1}/{settings.repeats}")
            build.append(_build_time("impc", nom, params))
            gc.collect()
            t0 = time.perf_counter()
            dp_gains(nom.G, nom.H, nom.C, nom.B_dd, Q, R, P, N)
            gains.append(time.perf_counter() - t0)
            dob_build.append(_build_time("dob_mpc", nom, params))
            impc_steps.append(_steps(exp, "impc", params))
            dob_steps.append(_steps(exp, "dob_mpc", params))
        rows.append(
            {
                "N": N,
                "qp_variables": N * nom.m,
                "impc_setup_s": float(np.median(build)),
                "impc_memory": _memory("impc", nom, params),
                "impc_per_step": median_of(impc_steps),
                "dob_dp_gains_s": float(np.median(gains)),
                "dob_setup_s": float(np.median(dob_build)),
                "dob_per_step": median_of(dob_steps),
            }
        )
    argvs = [["build", "--horizon", str(N)] for N in settings.horizons]
    for row, probe in zip(rows, run_probes(argvs, shared=settings.shared_probes), strict=True):
        row["impc_memory"] |= probe
    return {"segment_s": exp.run.duration_s, "scenario": exp.name, "rows": rows}

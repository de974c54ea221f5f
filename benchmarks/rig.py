"""The real rig's budgets: each rig controller at its own control period, and a whole
``trms_rig`` run against a ``trms`` run of the same length with the same controller.

Issue 22 asks that a run on the laboratory rig (``plant.model = "trms_rig"``) cost at most
twice a run on the paper's plant (``trms``) of the same length with the same controller;
issue 23 asks for each rig controller's compute per update at its own control period.

The controllers are those of the shipped rig scenarios (``rig_step``, ``rig_circle``) that are
designed on the running plant: every ``lqi`` (one at its defaults when the scenario lists
none) and every controller with ``nominal = "plant"``; the shipped files list exactly these
(``impc``, ``dob_mpc``, ``lqi``). A paper-form controller a modified file lists would be left
out: it is not designed for the rig and diverges on it, so it has no run of the scenario's
length to compare.

Each controller flies the scenario twice per repeat, back to back: on ``trms_rig`` as the file
says, and on ``trms`` with the same references, initial state, length and controller entry
(designed, like every such controller, on that plant's own linearisation). A run is timed as
``trms run`` spends it without recording: the set-up (the plant and the controller's design)
and the closed loop, apart. The loop calls the controller every physics step; the controller
updates once per its ``control_period_s`` and holds its input in between, so its compute at
its control period is that of the update calls (every ``decimation``-th, the first included).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from benchmarks.common import (
    Log,
    Settings,
    host_speed_us,
    load,
    median_of,
    per_step_stats,
    timed,
)
from benchmarks.layers import closed_loop
from trms_sim.config import ControllerConfig, Experiment
from trms_sim.controller import Controller
from trms_sim.experiment import build_controller

PLANTS = ("trms_rig", "trms")
"""The two plants of every comparison: the rig as its scenario says, then the paper's."""


def rig_controllers(exp: Experiment) -> list[ControllerConfig]:
    """Return the controllers of a rig scenario designed on the running plant, in file order.

    Every ``lqi`` and every controller with ``parameters.nominal = "plant"``; an ``lqi`` at its
    defaults goes first when the file lists none (issue 23 names it among the rig's).
    """
    out = [c for c in exp.controllers if c.type == "lqi" or c.parameters.get("nominal") == "plant"]
    if not any(c.type == "lqi" for c in out):
        out.insert(0, ControllerConfig(type="lqi"))
    return out


def on_trms(exp: Experiment) -> Experiment:
    """Return ``exp`` on the paper's plant (``trms``, no rig section), all else the same."""
    plant = exp.plant.model_copy(update={"model": "trms", "rig": None})
    return exp.model_copy(update={"plant": plant})


def update_every(controller: Controller) -> int:
    """Return the loop calls per update of ``controller`` (its ``decimation``; 1 if none).

    The LQI keeps it as ``decimation``, the plant-designed IMPC and DOB-MPC on their trim.
    """
    k = getattr(controller, "decimation", None)
    if k is None:
        trim = getattr(controller, "trim", None)
        k = getattr(trim, "decimation", None) if trim is not None else None
    return int(k or 1)


def _one_run(exp: Experiment, cc: ControllerConfig) -> dict[str, Any]:
    """Build the plant and controller (timed), then time the closed loop; its update stats."""
    t0 = time.perf_counter()
    controller = build_controller(exp, cc)
    go = closed_loop(exp, controller)  # builds the plant and the references
    setup = time.perf_counter() - t0
    every = update_every(controller)
    period_s = every * exp.control_period_steps * exp.plant.timestep_s
    host = host_speed_us()
    traj, wall, cpu = timed(go)
    if traj.status != "ok":
        raise RuntimeError(
            f"{exp.name}/{cc.name} on {exp.plant.model}: the benchmark run diverged: {traj.failure}"
        )
    ct = np.asarray(traj.compute_time_s, dtype=float)
    stats = per_step_stats(ct[::every], deadline_s=period_s)
    stats["host_matvec_us"] = host
    return {
        "setup_s": setup,
        "wall_s": wall,
        "cpu_s": cpu,
        "controller_s": float(np.nansum(ct)),  # every call, the holding ones included
        "control_period_s": period_s,
        "update_every": every,
        "updates": stats,
    }


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        key: float(np.median([r[key] for r in runs]))
        for key in ("setup_s", "wall_s", "cpu_s", "controller_s")
    }
    out["wall_runs_s"] = [r["wall_s"] for r in runs]
    out["control_period_s"] = runs[0]["control_period_s"]
    out["update_every"] = runs[0]["update_every"]
    out["updates"] = median_of([r["updates"] for r in runs])
    return out


def run_rig(settings: Settings, log: Log) -> dict[str, Any]:
    """Time every rig controller on ``trms_rig`` and on ``trms``, repeats interleaved.

    Returns ``{"scenarios": {scenario: {"simulated_s", "steps", "controllers": {name: {
    "trms_rig": {...}, "trms": {...}, "wall_ratio", "total_ratio", "period_fraction": {...}}}}}}``
    where ``wall_ratio`` is the closed loop's (rig over trms), ``total_ratio`` that of set-up
    plus loop, and ``period_fraction`` the update's p50, p99 and max after the first over the
    control period, on the rig.
    """
    exps = {name: load(name, ov) for name, ov in settings.rig_scenarios.items()}
    ccs = {name: rig_controllers(exp) for name, exp in exps.items()}
    raw: dict[str, dict[str, dict[str, list[dict[str, Any]]]]] = {
        s: {c.name: {p: [] for p in PLANTS} for c in ccs[s]} for s in exps
    }
    # The first build of a controller type in a process pays its lazy imports (the LQI's
    # python-control: a second or more), which `trms run` pays once among its imports and
    # which are no part of either plant's run: one untimed build per type keeps them out.
    warm: dict[str, tuple[Experiment, ControllerConfig]] = {}
    for name, exp in exps.items():
        for cc in ccs[name]:
            warm.setdefault(cc.type, (on_trms(exp), cc))
    for exp, cc in warm.values():
        build_controller(exp, cc)
    for rep in range(settings.repeats):
        for name, exp in exps.items():
            log(f"rig: {name}, repeat {rep + 1}/{settings.repeats}")
            variants = {"trms_rig": exp, "trms": on_trms(exp)}
            for cc in ccs[name]:
                for plant in PLANTS:
                    raw[name][cc.name][plant].append(_one_run(variants[plant], cc))
    out: dict[str, Any] = {}
    for name, exp in exps.items():
        ctrls: dict[str, Any] = {}
        for cc in ccs[name]:
            rig, trms = (_summary(raw[name][cc.name][p]) for p in PLANTS)
            u, period_us = rig["updates"], rig["control_period_s"] * 1e6
            ctrls[cc.name] = {
                "type": cc.type,
                "trms_rig": rig,
                "trms": trms,
                "wall_ratio": rig["wall_s"] / trms["wall_s"],
                "total_ratio": (rig["setup_s"] + rig["wall_s"])
                / (trms["setup_s"] + trms["wall_s"]),
                "period_fraction": {
                    "p50": u["p50_us"] / period_us,
                    "p99": u["p99_us"] / period_us,
                    "max_after_first": u["max_after_first_us"] / period_us,
                },
            }
        out[name] = {
            "simulated_s": exp.run.duration_s,
            "steps": int(round(exp.run.duration_s / exp.plant.timestep_s)),
            "controllers": ctrls,
        }
    return {"scenarios": out}

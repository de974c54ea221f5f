"""The closed loop, layer by layer, and the controllers' per-step compute on the real plant.

Layers, each a whole run of the same simulated length on the same MuJoCo model:

1. ``bare``: raw ``mujoco.mj_step2``/``mj_step1`` in a Python loop that copies the sensor data
   and writes the controls every step: the physics with the least Python around it;
   ``floor``: the least any Python closed loop does per step: the state read into Python
   floats and kept, a controller called (u = 0), its input written into MuJoCo, the split
   step; no checks, no trajectory arrays. What a Python loop cannot go below;
2. ``plant``: the :class:`~trms_sim.plant.Plant` API, ``measure()`` then ``step(u)``;
   ``rig_plant`` is the same on the rig model (``models/trms_rig.xml``, every effect of
   ``[plant.rig]`` at its default: rotor dynamics, ω|ω| thrust and drag, cable, friction);
3. ``loop_zero``: :func:`~trms_sim.loop.run_closed_loop` with a controller that returns 0
   (trajectory buffers, divergence checks, telemetry, the disturbance bookkeeping);
4. ``<controller>``: the same with each real controller;
5. ``<controller>+record``: the same with a Rerun :class:`~trms_sim.recording.Recorder`
   writing an ``.rrd`` file (construction and final flush included), and the controller's
   plans stored and recorded at ``recording.prediction_rate_hz`` as ``trms run`` does;
   ``<controller>+record_no_plans`` is the same recording with ``prediction_rate_hz = 0``
   (no plan read, stored or recorded): the two give what the plans cost in time and size.

The zero-input layers fly the rig unpowered (the beam swings down), so their divergence limits
are lifted; the physics costs the same per step either way (no contacts, no joint limits).
"""

from __future__ import annotations

import gc
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from benchmarks.common import (
    Log,
    Settings,
    ZeroController,
    blas_threads,
    host_speed_us,
    load,
    median_of,
    per_step_stats,
    timed,
)
from trms_sim.config import Experiment
from trms_sim.experiment import build_controller, build_plant, build_references
from trms_sim.loop import DivergenceLimits, run_closed_loop
from trms_sim.plant import Plant
from trms_sim.trajectory import Trajectory

CONTROLLERS = ("impc", "dob_mpc")
NO_LIMITS = DivergenceLimits(1e12, 1e12, 1e12)


def _x0(exp: Experiment) -> np.ndarray:
    return np.array([*exp.plant.initial_angles_rad, *exp.plant.initial_rates_rad_s])


def bare_loop(plant: Plant, x0: np.ndarray, n: int) -> None:
    """Step the plant's MuJoCo model n times by hand: copy sensordata, write ctrl, step."""
    m, d = plant.model, plant.data
    plant.reset(x0)  # leaves mj_step1 done, as the split step needs
    sensordata, ctrl = d.sensordata, d.ctrl
    u = np.zeros(m.nu)
    step1, step2 = mujoco.mj_step1, mujoco.mj_step2
    for _ in range(n):
        y = sensordata.copy()  # noqa: F841 - reading the sensors is the point
        ctrl[:] = u
        step2(m, d)
        step1(m, d)


def floor_loop(plant: Plant, x0: np.ndarray, n: int) -> None:
    """Step n times as the least closed loop would: keep the state, call u = 0, write, step."""
    m, d = plant.model, plant.data
    plant.reset(x0)
    qpos, qvel, sensordata, ctrl = d.qpos, d.qvel, d.sensordata, d.ctrl
    sensor_adr = plant.sensor_adr
    a0, a1 = (int(a) for a in plant.actuator_ids)
    t = (np.arange(n) * plant.timestep).tolist()
    r = np.zeros((n, 2))
    step = ZeroController().step
    step1, step2 = mujoco.mj_step1, mujoco.mj_step2
    kept: list[float] = []
    keep = kept.extend
    for k in range(n):
        keep(qpos.tolist())
        keep(qvel.tolist())
        u0, u1 = step(t[k], sensordata[sensor_adr], r[k]).tolist()
        ctrl[a0] = u0
        ctrl[a1] = u1
        step2(m, d)
        step1(m, d)


def plant_loop(plant: Plant, x0: np.ndarray, n: int) -> None:
    """Step the plant n times through its API: ``measure()`` then ``step(u)``."""
    plant.reset(x0)
    u = np.zeros(2)
    measure, step = plant.measure, plant.step
    for _ in range(n):
        measure()
        step(u)


def closed_loop(
    exp: Experiment,
    controller: Any,
    limits: DivergenceLimits | None = None,
    plans: bool = True,
) -> Callable[..., Trajectory]:
    """Build the plant and references; return a function ``go(recorder)`` that runs the loop.

    A recorded run stores the plans at ``recording.prediction_rate_hz`` as ``trms run`` does,
    unless ``plans`` is False; a run without a recorder stores none.
    """
    plant = build_plant(exp)
    refs = build_references(exp)
    run = exp.run
    limits = limits or DivergenceLimits(
        run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s
    )
    return lambda recorder=None: run_closed_loop(
        plant,
        controller,
        refs,
        run.duration_s,
        control_period_steps=exp.control_period_steps,
        x0=_x0(exp),
        limits=limits,
        recorder=recorder,
        chunk_s=exp.recording.chunk_s,
        meta={"experiment": exp.name},
        prediction_rate_hz=(
            exp.recording.prediction_rate_hz if recorder is not None and plans else 0.0
        ),
    )


def _controller_run(
    exp: Experiment, key: str, record_dir: Path | None, plans: bool = True
) -> dict[str, Any]:
    """Build, then time one closed-loop run of controller ``key`` (with a recorder if asked;
    ``plans``: whether that recording stores the controller's plans)."""
    cc = next(c for c in exp.controllers if c.name == key)
    controller = build_controller(exp, cc)
    go = closed_loop(exp, controller, plans=plans)
    host = host_speed_us()  # the host's speed just before the run: rows stay comparable
    if record_dir is None:
        traj, wall, cpu = timed(go)
        size = 0
    else:
        from trms_sim.recording import Recorder

        path = record_dir / f"{exp.name}-{key}.rrd"

        def go_rec() -> Trajectory:
            # The recorder's construction (it opens the file) is part of what recording costs.
            rec = Recorder(
                path, recording_name=f"{exp.name}/{key}", rig_rate_hz=exp.recording.rig_rate_hz
            )
            return go(rec)

        traj, wall, cpu = timed(go_rec)
        size = path.stat().st_size
        path.unlink()
    if traj.status != "ok":
        raise RuntimeError(f"{exp.name}/{key}: the benchmark run diverged: {traj.failure}")
    out: dict[str, Any] = {
        "wall_s": wall,
        "cpu_s": cpu,
        "stats": per_step_stats(traj.compute_time_s),
    }
    out["stats"]["host_matvec_us"] = host
    if "solver/used_shortcut" in traj.telemetry:
        out["stats"]["shortcut_fraction"] = float(np.mean(traj.telemetry["solver/used_shortcut"]))
    if size:
        out["rrd_bytes"] = size
    return out


def _zero_run(exp: Experiment) -> dict[str, Any]:
    go = closed_loop(exp, ZeroController(), limits=NO_LIMITS)
    traj, wall, cpu = timed(go)
    return {"wall_s": wall, "cpu_s": cpu}


def _raw_run(exp: Experiment, fn: Callable[[Plant, np.ndarray, int], None]) -> dict[str, Any]:
    plant = build_plant(exp)
    n = int(round(exp.run.duration_s / plant.timestep))
    x0 = _x0(exp)
    _, wall, cpu = timed(lambda: fn(plant, x0, n))
    return {"wall_s": wall, "cpu_s": cpu}


def rig_variant(exp: Experiment) -> Experiment:
    """Return ``exp`` on the rig model with every rig effect at its default."""
    from trms_sim.rig_config import RigConfig

    plant = exp.plant.model_copy(update={"model": "trms_rig", "rig": RigConfig()})
    return exp.model_copy(update={"plant": plant})


def layer_names() -> list[str]:
    """Return the layer configurations, cheapest first (``rig_plant`` beside ``plant``)."""
    return [
        "bare",
        "floor",
        "plant",
        "rig_plant",
        "loop_zero",
        *CONTROLLERS,
        *(f"{c}+record" for c in CONTROLLERS),
        *(f"{c}+record_no_plans" for c in CONTROLLERS),
    ]


def run_layers(settings: Settings, log: Log) -> dict[str, Any]:
    """Time every layer on every scenario, repeats interleaved; per-step stats per controller.

    Returns ``{"layers": {scenario: {layer: ...}}, "per_step": {scenario: {controller: ...}}}``.
    """
    exps = {name: load(name, ov) for name, ov in settings.scenarios.items()}
    raw: dict[str, dict[str, list[dict[str, Any]]]] = {
        s: {layer: [] for layer in layer_names()} for s in exps
    }
    with tempfile.TemporaryDirectory(prefix="trms-bench-") as tmp:
        for rep in range(settings.repeats):
            for name, exp in exps.items():
                log(f"layers: {name}, repeat {rep + 1}/{settings.repeats}")
                r = raw[name]
                r["bare"].append(_raw_run(exp, bare_loop))
                r["floor"].append(_raw_run(exp, floor_loop))
                r["plant"].append(_raw_run(exp, plant_loop))
                r["rig_plant"].append(_raw_run(rig_variant(exp), plant_loop))
                r["loop_zero"].append(_zero_run(exp))
                for key in CONTROLLERS:
                    r[key].append(_controller_run(exp, key, None))
                for key in CONTROLLERS:
                    r[f"{key}+record"].append(_controller_run(exp, key, Path(tmp)))
                    r[f"{key}+record_no_plans"].append(
                        _controller_run(exp, key, Path(tmp), plans=False)
                    )
    layers: dict[str, Any] = {}
    per_step: dict[str, Any] = {}
    for name, exp in exps.items():
        sim_s = exp.run.duration_s
        bare = float(np.median([x["wall_s"] for x in raw[name]["bare"]]))
        layers[name] = {"simulated_s": sim_s, "steps": int(round(sim_s / exp.plant.timestep_s))}
        for layer, runs in raw[name].items():
            wall = float(np.median([x["wall_s"] for x in runs]))
            cpu = float(np.median([x["cpu_s"] for x in runs]))
            entry = {
                "wall_s": wall,
                "cpu_s": cpu,
                "wall_runs_s": [x["wall_s"] for x in runs],
                "real_time_factor": sim_s / wall,
                "per_step_us": wall / layers[name]["steps"] * 1e6,
                "ratio_to_bare": wall / bare,
            }
            if "rrd_bytes" in runs[0]:
                entry["rrd_bytes"] = int(np.median([x["rrd_bytes"] for x in runs]))
            layers[name][layer] = entry
        per_step[name] = {
            key: median_of([x["stats"] for x in raw[name][key]]) for key in CONTROLLERS
        }
        per_step[name].update(
            {
                f"{key}+record": median_of([x["stats"] for x in raw[name][f"{key}+record"]])
                for key in CONTROLLERS
            }
        )
    hosts = [
        x["stats"]["host_matvec_us"] for r in raw.values() for key in CONTROLLERS for x in r[key]
    ]
    host = {
        "n": len(hosts),
        "min_us": float(np.min(hosts)),
        "median_us": float(np.median(hosts)),
        "max_us": float(np.max(hosts)),
    }
    return {"layers": layers, "per_step": per_step, "host_speed": host}


def run_blas_check(settings: Settings, default_threads: int | None, log: Log) -> dict[str, Any]:
    """Per-step IMPC and DOB-MPC compute on the step scenario: BLAS at 1 thread vs its default.

    Repeats alternate between the two settings so that load drift hits both alike.
    """
    exp = load("paper_step", settings.scenarios["paper_step"])
    out: dict[str, Any] = {"default_threads": default_threads}
    if default_threads is None:
        out["skipped"] = "threadpoolctl is not installed: the BLAS pools cannot be resized"
        return out
    raw: dict[str, dict[str, list]] = {
        label: {k: [] for k in CONTROLLERS} for label in ("1", "default")
    }
    for rep in range(settings.repeats):
        log(f"BLAS threads check, repeat {rep + 1}/{settings.repeats}")
        for label, n in (("1", 1), ("default", default_threads)):
            with blas_threads(n):
                for key in CONTROLLERS:
                    res = _controller_run(exp, key, None)
                    raw[label][key].append({**res["stats"], "wall_s": res["wall_s"]})
    for label in raw:
        out[label] = {k: median_of(v) for k, v in raw[label].items()}
    return out


class _GCPauses:
    """Record the duration of every garbage collection (``gc.callbacks``), by generation."""

    def __init__(self) -> None:
        self.pauses: list[tuple[int, float]] = []
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.pauses.append((int(info["generation"]), time.perf_counter() - self._t0))

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for gen in (0, 1, 2):
            d = [t for g, t in self.pauses if g == gen]
            out[f"gen{gen}"] = {
                "count": len(d),
                "max_us": max(d) * 1e6 if d else 0.0,
                "total_ms": sum(d) * 1e3,
            }
        return out


def run_gc_check(settings: Settings, log: Log) -> dict[str, Any]:
    """Per-step compute on the step scenario with Python's garbage collector on and off.

    A collection that starts inside ``controller.step`` is charged to that step; a full
    (generation 2) collection of this process's heap (numpy, MuJoCo, pydantic, Rerun...) can
    take milliseconds. Repeats alternate between the modes; the pauses of every collection in
    the "on" runs (set-up included) are recorded beside.
    """
    exp = load("paper_step", settings.scenarios["paper_step"])
    modes = ("on", "off")
    raw: dict[str, dict[str, list]] = {m: {k: [] for k in CONTROLLERS} for m in modes}
    pauses = _GCPauses()
    for rep in range(settings.repeats):
        log(f"GC check, repeat {rep + 1}/{settings.repeats}")
        for mode in modes:
            for key in CONTROLLERS:
                gc.collect()
                if mode == "off":
                    gc.disable()
                else:
                    gc.callbacks.append(pauses)
                try:
                    res = _controller_run(exp, key, None)
                finally:
                    gc.enable()
                    if pauses in gc.callbacks:
                        gc.callbacks.remove(pauses)
                raw[mode][key].append({**res["stats"], "wall_s": res["wall_s"]})
    out: dict[str, Any] = {m: {k: median_of(v) for k, v in raw[m].items()} for m in modes}
    out["pauses_gc_on"] = pauses.summary()
    return out

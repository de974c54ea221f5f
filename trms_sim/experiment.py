"""Build plant, references and controllers from a validated config, run them, write outputs.

Outputs of ``run_experiment`` go to ``<out>/<experiment>/``: ``<controller>.rrd`` (when
recording), ``<controller>.npz`` (the trajectory, for reports), ``metrics.json`` and
``config.toml`` (the resolved config). The folder is written beside the old one and swapped
in at the end, so an existing output folder is never left half-overwritten.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from controllers.base import Controller, make
from trms_sim import __version__
from trms_sim.config import ControllerConfig, Experiment, build_signal, dump_toml
from trms_sim.disturbances import JointTorque
from trms_sim.loop import DivergenceLimits, run_closed_loop
from trms_sim.metrics import metrics
from trms_sim.model import nominal_model
from trms_sim.params import TABLE1
from trms_sim.plant import MeasurementModel, Mismatch, Plant, SensorModel
from trms_sim.trajectory import Trajectory

__all__ = [
    "derived_seed",
    "check_buildable",
    "build_plant",
    "build_references",
    "build_controller",
    "run_controller",
    "ExperimentResult",
    "run_experiment",
    "metrics_document",
]


def derived_seed(seed: int, *stream: int) -> int:
    """Return a seed for one random stream of a run, derived from the run seed."""
    return int(np.random.SeedSequence([seed, *stream]).generate_state(1)[0])


def build_plant(exp: Experiment, base_dir: Path = Path(".")) -> Plant:
    """Build the plant of an experiment: model, timestep, sensors, disturbances, mismatch."""
    pc = exp.plant
    seed = exp.run.seed
    sensors = {
        label: SensorModel(s.noise_std, s.bias, s.resolution)
        for label in ("x1", "x2", "x3", "x4", "F1", "F2")
        if (s := getattr(pc.measurement, label)) is not None
    }
    meas_seed = pc.measurement.seed if pc.measurement.seed is not None else derived_seed(seed, 0)
    mm = pc.mismatch
    dists = [
        JointTorque(d.joint, build_signal(d, "Nm", base_dir, derived_seed(seed, 1, i)))
        for i, d in enumerate(exp.disturbances)
    ]
    model = pc.model
    if not Path(model).is_absolute() and (base_dir / model).is_file():
        model = str(base_dir / model)
    return Plant(
        model,
        measurement=MeasurementModel(sensors, seed=meas_seed),
        disturbances=dists,
        mismatch=Mismatch(
            mass=mm.mass_factor,
            inertia=mm.inertia_factor,
            damping=mm.damping_factor,
            thrust_gain=mm.thrust_gain_factor,
        ),
        timestep_s=pc.timestep_s,
    )


def build_references(
    exp: Experiment, base_dir: Path = Path(".")
) -> Callable[[np.ndarray], np.ndarray]:
    """Return r(t) -> (n, 2) [rad] for the experiment's references (zero where none is given)."""
    sigs = [
        None if comp is None else build_signal(comp, "rad", base_dir, exp.run.seed)
        for comp in (exp.references.x1, exp.references.x2)
    ]

    def references(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.column_stack([np.zeros_like(t) if s is None else s.sample(t) for s in sigs])

    return references


def build_controller(exp: Experiment, cc: ControllerConfig) -> Controller:
    """Build a controller from the paper's nominal model (Table 1) at the control period."""
    period_s = exp.control_period_steps * exp.plant.timestep_s
    return make(cc.type, nominal_model(TABLE1, Ts=period_s), cc.parameters)


def run_controller(
    exp: Experiment,
    cc: ControllerConfig,
    *,
    base_dir: Path = Path("."),
    recorder: Any = None,
    progress: Callable[[int, int], None] | None = None,
    config_toml: str = "",
) -> Trajectory:
    """Run one controller of an experiment through :func:`run_closed_loop`.

    Everything, the controller's construction included, runs with one BLAS thread: a
    multi-threaded BLAS sums in another order, so a run's floats would depend on the process
    it ran in (a Dask worker has one thread), and threads only add latency on matrices this
    small.
    """
    with threadpool_limits(limits=1, user_api="blas"):
        plant = build_plant(exp, base_dir)
        controller = build_controller(exp, cc)
        run = exp.run
        x0 = np.array([*exp.plant.initial_angles_rad, *exp.plant.initial_rates_rad_s])
        meta = {
            "experiment": exp.name,
            "description": exp.description,
            "controller": cc.name,
            "controller_type": cc.type,
            "seed": run.seed,
            "version": __version__,
            "config_toml": config_toml,
        }
        limits = DivergenceLimits(run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s)
        return run_closed_loop(
            plant,
            controller,
            build_references(exp, base_dir),
            run.duration_s,
            control_period_steps=exp.control_period_steps,
            x0=x0,
            limits=limits,
            recorder=recorder,
            chunk_s=exp.recording.chunk_s,
            progress=progress,
            meta=meta,
        )


def check_buildable(exp: Experiment, base_dir: Path, source: str) -> None:
    """Build the plant and every controller once, so bad input fails before anything runs.

    Raises:
        ConfigError: one line naming ``source`` and the key (``plant.model``,
            ``controllers[i].parameters``) when the model or a controller design is invalid.
    """
    from controllers.base import ControllerError
    from trms_sim.config import ConfigError
    from trms_sim.plant import ModelError

    try:
        build_plant(exp, base_dir)
    except (ModelError, FileNotFoundError) as exc:
        raise ConfigError(f"{source}: plant: {exc}") from None
    for i, cc in enumerate(exp.controllers):
        try:
            build_controller(exp, cc)
        except ControllerError as exc:
            raise ConfigError(f"{source}: controllers[{i}].parameters: {exc}") from None


@dataclass
class ExperimentResult:
    """What :func:`run_experiment` produced: trajectories and metrics by controller name."""

    name: str
    out_dir: Path | None
    trajectories: dict[str, Trajectory]
    metrics: dict[str, Any]

    @property
    def diverged(self) -> list[str]:
        """Names of the controllers whose run diverged."""
        return [k for k, t in self.trajectories.items() if t.status != "ok"]


def metrics_document(name: str, per_controller: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Return the ``metrics.json`` document: experiment name and metrics per controller."""
    return {"experiment": name, "controllers": per_controller}


def run_experiment(
    exp: Experiment,
    resolved: dict[str, Any],
    out: Path | None,
    *,
    base_dir: Path = Path("."),
    only: Sequence[str] = (),
    record: bool | None = None,
    spawn: bool = False,
    connect_url: str | None = None,
    progress_factory: Callable[[str], Callable[[int, int], None] | None] | None = None,
) -> ExperimentResult:
    """Run every controller of an experiment (or those in ``only``) and write the outputs.

    Args:
        exp: the validated experiment.
        resolved: the resolved config mapping, saved as ``config.toml``.
        out: output root; None writes nothing (the trajectories are still returned).
        base_dir: where relative files of the config are resolved.
        only: controller names to run (all when empty).
        record: write ``.rrd`` files; the config's ``recording.enabled`` when None.
        spawn: also stream each run live to a newly spawned Rerun viewer.
        connect_url: also stream each run live to the viewer at this gRPC URL.
        progress_factory: returns a progress callback for a controller name.
    """
    from trms_sim.recording import Recorder  # the only rerun importer; loaded when recording

    names = [c.name for c in exp.controllers]
    unknown = [k for k in only if k not in names]
    if unknown:
        raise ValueError(f"--controller {unknown[0]!r} is not in the experiment; it has {names}")
    chosen = [c for c in exp.controllers if not only or c.name in only]
    record = exp.recording.enabled if record is None else record
    config_toml = dump_toml(resolved)
    staging = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        staging = out / f".{exp.name}.partial-{os.getpid()}"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
    trajectories: dict[str, Trajectory] = {}
    per_controller: dict[str, Any] = {}
    u_lim = nominal_model(TABLE1)
    try:
        for cc in chosen:
            recorder = None
            if record and (staging is not None or spawn or connect_url):
                recorder = Recorder(
                    None if staging is None else staging / f"{cc.name}.rrd",
                    recording_name=f"{exp.name}/{cc.name}",
                    spawn=spawn,
                    connect_url=connect_url,
                    rig_rate_hz=exp.recording.rig_rate_hz,
                )
            progress = progress_factory(cc.name) if progress_factory else None
            traj = run_controller(
                exp,
                cc,
                base_dir=base_dir,
                recorder=recorder,
                progress=progress,
                config_toml=config_toml,
            )
            trajectories[cc.name] = traj
            per_controller[cc.name] = metrics(traj, u_lim.u_min, u_lim.u_max)
            if staging is not None:
                traj.save(staging / f"{cc.name}.npz")
        doc = metrics_document(exp.name, per_controller)
        final = None
        if staging is not None:
            (staging / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=True))
            (staging / "config.toml").write_text(config_toml)
            final = out / exp.name
            _swap_in(staging, final)
    except BaseException:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
        raise
    return ExperimentResult(exp.name, final, trajectories, doc)


def _swap_in(staging: Path, final: Path) -> None:
    # Two renames on one filesystem: at every moment either the old or the new folder is whole.
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    staging.rename(final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)

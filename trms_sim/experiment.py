"""Build plant, references and controllers from a validated config, run them, write outputs.

Outputs of ``run_experiment`` go to ``<out>/<folder>/`` (the experiment name by default):
``<controller>.rrd`` (when recording), ``<controller>.npz`` (the trajectory, for reports),
``metrics.json`` and ``config.toml`` (the resolved config: every key and every controller
parameter with the value the run used). The folder is written beside the old one, in a hidden
``.<folder>.partial-<pid>/``, and swapped in at the end, so an existing output folder is never
left half-overwritten. Staging folders of processes that are gone are removed by later runs.

An interrupted run (Ctrl-C, SIGTERM) keeps what is complete: the controllers that had finished
go to ``<out>/<folder>+interrupted/`` with a ``metrics.json`` that names the interrupted one;
``<out>/<folder>/`` is left as it was.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from threadpoolctl import threadpool_limits

from trms_sim import __version__
from trms_sim.config import (
    ConfigError,
    ControllerConfig,
    Experiment,
    build_signal,
    check_safe_name,
    dump_toml,
    resolved_config,
)
from trms_sim.controller import Controller, make
from trms_sim.disturbances import JointTorque
from trms_sim.errors import OutputError, TrmsError
from trms_sim.jsonio import dumps
from trms_sim.loop import DivergenceLimits, run_closed_loop
from trms_sim.metrics import metrics
from trms_sim.mismatch import Mismatch
from trms_sim.model import nominal_model
from trms_sim.params import TABLE1
from trms_sim.plant import Plant
from trms_sim.sensors import MeasurementModel, SensorModel
from trms_sim.symbols import MEASUREMENT_LABELS
from trms_sim.trajectory import Trajectory

__all__ = [
    "derived_seed",
    "check_buildable",
    "build_plant",
    "build_references",
    "build_controller",
    "run_controller",
    "initial_state",
    "divergence_limits",
    "run_meta",
    "ExperimentResult",
    "run_experiment",
    "select_controllers",
    "metrics_document",
    "partial_folder_name",
    "remove_stale_staging",
    "RunInterrupted",
    "RunBusyError",
    "INTERRUPTED_SUFFIX",
]

INTERRUPTED_SUFFIX = "+interrupted"
"""Suffix of the folder that keeps the finished controllers of an interrupted run."""


def derived_seed(seed: int, *stream: int) -> int:
    """Return a seed for one random stream of a run, derived from the run seed."""
    return int(np.random.SeedSequence([seed, *stream]).generate_state(1)[0])


def build_plant(exp: Experiment, base_dir: Path = Path(".")) -> Plant:
    """Build the plant of an experiment: model, timestep, sensors, disturbances, mismatch."""
    pc = exp.plant
    seed = exp.run.seed
    sensors = {
        label: SensorModel(s.noise_std, s.bias, s.resolution)
        for label in MEASUREMENT_LABELS
        if (s := getattr(pc.measurement, label)) is not None
    }
    meas_seed = pc.measurement.seed if pc.measurement.seed is not None else derived_seed(seed, 0)
    mm = pc.mismatch
    dists = build_disturbances(exp, base_dir)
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
        rig=pc.rig,
    )


def build_disturbances(exp: Experiment, base_dir: Path = Path(".")) -> list[JointTorque]:
    """Build the experiment's external torques [N·m], random ones seeded from its run seed.

    The Gymnasium env rebuilds them alone at a reset with a new seed, keeping its plant.
    """
    seed = exp.run.seed
    return [
        JointTorque(d.joint, build_signal(d, "Nm", base_dir, derived_seed(seed, 1, i)))
        for i, d in enumerate(exp.disturbances)
    ]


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


def build_controller(
    exp: Experiment, cc: ControllerConfig, base_dir: Path = Path(".")
) -> Controller:
    """Build a controller from the paper's nominal model (Table 1) at the control period.

    A controller that declares ``needs_design_model`` also gets the plant's own model
    (:func:`trms_sim.design.design_model`: the experiment's model file, timestep and rig,
    without its mismatch, disturbances or noise); the others are built as before.
    """
    period_s = exp.control_period_steps * exp.plant.timestep_s
    return _make(exp, cc, period_s, base_dir)


def _make(exp: Experiment, cc: ControllerConfig, period_s: float, base_dir: Path) -> Controller:
    from trms_sim.controller import registry

    cls = registry().get(cc.type)
    design = None
    if cls is not None and cls.needs_design_model:
        from trms_sim.design import design_model

        design = design_model(exp, base_dir)
    return make(cc.type, nominal_model(TABLE1, Ts=period_s), cc.parameters, design=design)


def initial_state(exp: Experiment) -> np.ndarray:
    """Return the experiment's initial state (x1, x2, x3, x4) [rad, rad/s]."""
    pc = exp.plant
    return np.array([*pc.initial_angles_rad, *pc.initial_rates_rad_s])


def divergence_limits(exp: Experiment) -> DivergenceLimits:
    """Return the experiment's divergence limits (|x1|, |x2| [rad], |x3|, |x4| [rad/s])."""
    run = exp.run
    return DivergenceLimits(run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s)


def run_meta(exp: Experiment, cc: ControllerConfig, config_toml: str = "") -> dict[str, Any]:
    """Return the provenance a run of controller ``cc`` stores in its trajectory's meta."""
    run = exp.run
    return {
        "experiment": exp.name,
        "description": exp.description,
        "controller": cc.name,
        "controller_type": cc.type,
        "seed": run.seed,
        "version": __version__,
        "config_toml": config_toml,
        "latency": run.latency,
        "deterministic": run.latency != "measured",
    }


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
        controller = build_controller(exp, cc, base_dir)
        run = exp.run
        return run_closed_loop(
            plant,
            controller,
            build_references(exp, base_dir),
            run.duration_s,
            control_period_steps=exp.control_period_steps,
            x0=initial_state(exp),
            limits=divergence_limits(exp),
            recorder=recorder,
            chunk_s=exp.recording.chunk_s,
            progress=progress,
            meta=run_meta(exp, cc, config_toml),
            latency=run.latency,
            prediction_rate_hz=exp.recording.prediction_rate_hz,
        )


def check_buildable(exp: Experiment, base_dir: Path, source: str) -> None:
    """Build the plant and every controller once, so bad input fails before anything runs.

    A controller whose design fails at the experiment's control period but holds at the
    default 1 ms one is not blamed on its parameters: the error names the key that set the
    period (``run.control_period_s``, else ``plant.timestep_s``) and the largest period at
    which the design holds with these parameters.

    Raises:
        ConfigError: one line naming ``source`` and the key (``plant.model``,
            ``run.control_period_s``, ``plant.timestep_s``, ``controllers[i].parameters``)
            when the model or a controller design is invalid.
    """
    from trms_sim.config import PlantConfig
    from trms_sim.controller import ControllerError
    from trms_sim.mjcf import ModelError

    try:
        build_plant(exp, base_dir)
    except (ModelError, FileNotFoundError) as exc:
        raise ConfigError(f"{source}: plant: {exc}") from None
    period = exp.control_period_steps * exp.plant.timestep_s
    reference = PlantConfig.model_fields["timestep_s"].default
    for i, cc in enumerate(exp.controllers):
        try:
            build_controller(exp, cc, base_dir)
        except ImportError as exc:  # a controller's optional extra is missing: it says which
            raise ConfigError(f"{source}: controllers[{i}] ({cc.name}): {exc}") from None
        except (ControllerError, ValueError, np.linalg.LinAlgError) as exc:
            if period > reference and _designs_at(exp, cc, reference, base_dir):
                key = (
                    "run.control_period_s"
                    if exp.run.control_period_s is not None
                    else "plant.timestep_s (the control period by default)"
                )
                limit = _largest_designable_period(exp, cc, reference, period, base_dir)
                raise ConfigError(
                    f"{source}: {key}: controllers[{i}] ({cc.name}) cannot be designed at a "
                    f"control period of {period:g} s ({exc}); allowed with its parameters: "
                    f"a control period up to {limit:.3g} s"
                ) from None
            raise ConfigError(f"{source}: controllers[{i}].parameters: {exc}") from None


def _designs_at(exp: Experiment, cc: ControllerConfig, period_s: float, base_dir: Path) -> bool:
    from trms_sim.controller import ControllerError

    try:
        with threadpool_limits(limits=1, user_api="blas"):
            _make(exp, cc, period_s, base_dir)
    except (ControllerError, ValueError, np.linalg.LinAlgError):
        # A design check that fails with a bare ValueError (a QP refusing an indefinite
        # Hessian) is as much a failed design as one that says so.
        return False
    return True


def _largest_designable_period(
    exp: Experiment, cc: ControllerConfig, good_s: float, bad_s: float, base_dir: Path
) -> float:
    # Bisection on a log scale to 2 %: only ever run on the error path, to say what is allowed.
    # The reported value is one the design was seen to hold at.
    while bad_s / good_s > 1.02:
        mid = (good_s * bad_s) ** 0.5
        if _designs_at(exp, cc, mid, base_dir):
            good_s = mid
        else:
            bad_s = mid
    return good_s


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM; says what was interrupted and what was kept.

    Attributes:
        experiment: the experiment name.
        controller: the controller that was running; None when the interrupt came after
            every run had finished (while the last was saved or the folder written): the
            runs were then written whole, in the experiment's folder.
        t_s: the simulated time it had reached [s] (at the last chunk boundary).
        duration_s: the intended run length [s].
        completed: the controllers that had finished, whose outputs were kept.
        kept: the folder they were written to, or None when none had finished.
    """

    def __init__(
        self,
        experiment: str,
        controller: str | None,
        t_s: float,
        duration_s: float,
        completed: list[str],
        kept: Path | None,
    ) -> None:
        self.experiment = experiment
        self.controller = controller
        self.t_s = t_s
        self.duration_s = duration_s
        self.completed = completed
        self.kept = kept
        super().__init__(str(self))

    def __str__(self) -> str:
        if self.controller is None:
            done = ", ".join(self.completed)
            where = "nothing was written" if self.kept is None else f"kept them in {self.kept}"
            return f"interrupted {self.experiment} after every run had finished ({done}); {where}"
        where = f"{self.experiment}: {self.controller} had reached t = {self.t_s:.3f} s"
        text = f"interrupted {where} of {self.duration_s:g} s"
        if self.kept is None:
            return text + "; nothing had finished, nothing was written"
        done = ", ".join(self.completed)
        return f"{text}; kept the finished {done} in {self.kept} ({self.controller} left out)"


@dataclass
class ExperimentResult:
    """What :func:`run_experiment` produced: trajectories and metrics by controller name."""

    name: str
    out_dir: Path | None
    trajectories: dict[str, Trajectory]
    metrics: dict[str, Any]
    left_alone: Path | None = None
    """The folder this run would have replaced but did not (it holds another config's results);
    the run went to ``out_dir`` instead."""

    @property
    def diverged(self) -> list[str]:
        """Names of the controllers whose run did not end ok (diverged, or failed)."""
        return [k for k, t in self.trajectories.items() if t.status != "ok"]


def metrics_document(
    name: str,
    per_controller: dict[str, dict[str, Any]],
    interrupted: dict[str, Any] | None = None,
    *,
    config_toml: str | None = None,
    started: datetime | None = None,
) -> dict[str, Any]:
    """Return the ``metrics.json`` document: experiment name, metrics per controller, provenance.

    Args:
        name: the experiment (folder) name.
        per_controller: the metrics of each controller that finished.
        interrupted: for an interrupted run, ``{"controller", "t_s", "duration_s"}`` of the
            controller that was stopped (it has no entry under ``controllers``).
        config_toml: the resolved config written beside it (``config.toml``); its SHA-256 is
            the provenance block's ``config_sha256``.
        started: the UTC time the run started (now when None).
    """
    from trms_sim.provenance import provenance

    doc: dict[str, Any] = {"experiment": name, "controllers": per_controller}
    if interrupted is not None:
        doc["interrupted"] = interrupted
    doc["provenance"] = provenance(config_toml, started=started)
    return doc


def _reproduces(folder: Path, config_toml: str) -> bool:
    """Return whether a run of ``config_toml`` may replace ``folder``.

    It may when the folder is absent, or holds a run of the same config whose controllers are
    all among this run's: then nothing in it is lost.
    """
    import tomllib

    if not folder.exists():
        return True
    try:
        old = tomllib.loads((folder / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False  # not a run folder of ours, or an unreadable one: never replace it
    new = tomllib.loads(config_toml)
    old_ctrls, new_ctrls = old.pop("controllers", []), new.pop("controllers", [])
    return old == new and all(c in new_ctrls for c in old_ctrls)


def partial_folder_name(
    exp: Experiment, only: Sequence[str] = (), base_dir: Path = Path(".")
) -> str:
    """Return the folder of a run that must not replace ``<experiment>/``: ``<experiment>+<hash>``.

    The 8 hex digits are a hash of the resolved config of the controllers that run, so the same
    run (same overrides, same controllers) always lands in the same folder and replaces only
    itself, and a different one never collides with it or with ``<experiment>/``.
    """
    names = [c.name for c in exp.controllers if not only or c.name in only]
    text = dump_toml(resolved_config(exp, base_dir, names))
    return f"{exp.name}+{hashlib.sha256(text.encode()).hexdigest()[:8]}"


_STAGING = re.compile(r"^\.(?P<final>.+)\.(?P<kind>partial|old)-(?P<pid>\d+)$")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, owned by someone else
    except OSError:
        return True  # unknown: never remove what might be in use
    return True


def remove_stale_staging(out: Path) -> list[Path]:
    """Remove staging leftovers of runs whose process is gone; return what was removed.

    ``.<folder>.partial-<pid>/`` is a run that never finished: removed. ``.<folder>.old-<pid>/``
    is a previous result being replaced: removed if ``<folder>/`` exists, else (the process died
    between the two renames of the swap) renamed back to ``<folder>/``, so it is never lost.
    Folders of a live process are never touched.
    """
    removed: list[Path] = []
    try:
        entries = list(out.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = _STAGING.match(entry.name)
        if m is None or not entry.is_dir() or _pid_alive(int(m["pid"])):
            continue
        final = out / m["final"]
        if m["kind"] == "old" and not final.exists():
            entry.rename(final)
            continue
        shutil.rmtree(entry, ignore_errors=True)
        removed.append(entry)
    return removed


def select_controllers(exp: Experiment, only: Sequence[str] = ()) -> list[ControllerConfig]:
    """Return the experiment's controllers named in ``only`` (all when empty), in its order.

    The one check of a ``--controller`` selection, for ``trms run`` before anything runs and
    for :func:`run_experiment`.

    Raises:
        ConfigError: a name in ``only`` is not one of the experiment's controllers; the line
            lists those it has.
    """
    names = [c.name for c in exp.controllers]
    unknown = [k for k in only if k not in names]
    if unknown:
        raise ConfigError(f"--controller {unknown[0]!r} is not in the experiment; it has {names}")
    return [c for c in exp.controllers if not only or c.name in only]


def run_experiment(
    exp: Experiment,
    resolved: dict[str, Any] | None,
    out: Path | None,
    *,
    base_dir: Path = Path("."),
    only: Sequence[str] = (),
    record: bool | None = None,
    spawn: bool = False,
    connect_url: str | None = None,
    progress_factory: Callable[[str], Callable[[int, int], None] | None] | None = None,
    folder: str | None = None,
) -> ExperimentResult:
    """Run every controller of an experiment (or those in ``only``) and write the outputs.

    Args:
        exp: the validated experiment.
        resolved: the mapping ``exp`` was validated from (unused: the saved ``config.toml`` is
            written from ``exp`` itself, every default resolved; kept for existing callers).
        out: output root; None writes nothing (the trajectories are still returned).
        base_dir: where relative files of the config are resolved.
        only: controller names to run (all when empty).
        record: write ``.rrd`` files; the config's ``recording.enabled`` when None.
        spawn: also stream each run live to a newly spawned Rerun viewer.
        connect_url: also stream each run live to the viewer at this gRPC URL.
        progress_factory: returns a progress callback for a controller name.
        folder: the output folder's name under ``out`` (default ``exp.name``); it replaces
            the folder of that name when complete. The saved ``config.toml`` and
            ``metrics.json`` carry it as the experiment name, so running that ``config.toml``
            writes the same folder again.

    Raises:
        OutputError: ``out`` or a file in it cannot be written (the path and the OS error).
        RunInterrupted: Ctrl-C (or SIGTERM turned into it) during a run; the finished
            controllers were kept in ``<out>/<folder>+interrupted/``. One that came after
            every run had finished (while the last was saved or the folder written) waits
            till they are all written in ``<out>/<folder>/``, then is raised (``controller``
            None): a Ctrl-C is never dropped.
        RunBusyError: another run (another process) is writing ``<out>/<folder>/``; this one
            writes nothing and never waits.
    """
    started = datetime.now(UTC)  # the provenance block's start time
    chosen = select_controllers(exp, only)
    folder = check_safe_name(folder or exp.name or "", "output folder name")
    streams = _Streams(
        exp.recording.enabled if record is None else record, spawn, connect_url, progress_factory
    )
    names = [c.name for c in chosen]
    # One writer per experiment folder, from the decision of where to write to the swap:
    # a second run deciding before the first swapped in would replace it unseen (issue 21).
    lock = None if out is None else _lock_experiment(out, folder)
    locked = folder
    try:
        folder, config_toml, kept_aside = _choose_folder(exp, out, base_dir, names, folder)
        staging = None if out is None else _make_staging(out, folder)
        staged = _Staged(exp, out, folder, staging, config_toml)
        try:
            late = _run_all(exp, chosen, staged, streams, base_dir)
            doc = metrics_document(
                folder, staged.per_controller, config_toml=config_toml, started=started
            )
            final = None
            if staging is not None and out is not None:
                late.extend(staged.swap_in(doc))
                final = out / folder
            if late:
                d = exp.run.duration_s
                raise RunInterrupted(folder, None, d, d, list(staged.per_controller), final)
        except BaseException:
            if staging is not None and staging.exists():
                shutil.rmtree(staging, ignore_errors=True)
            raise
        return ExperimentResult(folder, final, staged.trajectories, doc, kept_aside)
    finally:
        if lock is not None and out is not None:
            _unlock_experiment(lock, out, locked)


def _choose_folder(
    exp: Experiment, out: Path | None, base_dir: Path, names: list[str], folder: str
) -> tuple[str, str, Path | None]:
    """Return (folder, its config.toml, the folder left alone or None) for this run.

    ``<out>/<folder>/`` is replaced only by a run of the same config; one holding results
    this run would not reproduce stays, and the run goes to a folder named after its config.
    """
    config_toml = dump_toml(resolved_config(exp, base_dir, names, folder))
    if out is None or _reproduces(out / folder, config_toml):
        return folder, config_toml, None
    kept_aside = out / folder
    folder = partial_folder_name(exp, names, base_dir)
    return folder, dump_toml(resolved_config(exp, base_dir, names, folder)), kept_aside


@dataclass(frozen=True)
class _Streams:
    """Where each run of :func:`run_experiment` streams to, besides its trajectory.

    Attributes:
        record: write ``.rrd`` files (into the staging folder).
        spawn: also stream live to a newly spawned Rerun viewer.
        connect_url: also stream live to the viewer at this gRPC URL.
        progress_factory: returns a progress callback for a controller name.
    """

    record: bool
    spawn: bool
    connect_url: str | None
    progress_factory: Callable[[str], Callable[[int, int], None] | None] | None


@dataclass
class _Staged:
    """One experiment's outputs while its runs go on, staged to be swapped in whole.

    Attributes:
        exp: the experiment.
        out: the output root (None: nothing is written).
        folder: the output folder's name under ``out``.
        staging: the hidden folder the outputs are written into (None without ``out``).
        config_toml: the resolved config, as saved.
        trajectories: the finished runs, by controller name.
        per_controller: their metrics, by controller name.
    """

    exp: Experiment
    out: Path | None
    folder: str
    staging: Path | None
    config_toml: str
    trajectories: dict[str, Trajectory] = field(default_factory=dict)
    per_controller: dict[str, Any] = field(default_factory=dict)

    def interrupted(self, controller: str, t_s: float) -> NoReturn:
        """Keep the finished runs in ``<out>/<folder>+interrupted/`` and raise RunInterrupted."""
        _interrupted(
            self.staging, self.out, self.folder, controller, t_s, self.exp,
            self.per_controller, self.config_toml,
        )  # fmt: skip

    def keep(self, name: str, traj: Trajectory) -> list[int]:
        """Save a finished run whole; return the interrupts that came meanwhile (held)."""
        u_lim = nominal_model(TABLE1)
        with _deferred_interrupts() as pending:
            self.trajectories[name] = traj
            self.per_controller[name] = metrics(traj, u_lim.u_min, u_lim.u_max)
            if self.exp.run.latency == "measured":
                # The applied inputs depended on this machine's compute times.
                self.per_controller[name]["deterministic"] = False
            if self.staging is not None:
                _save_npz(traj, self.staging, name)
        return pending

    def swap_in(self, doc: dict[str, Any]) -> list[int]:
        """Write metrics.json and config.toml, swap the folder in; return held interrupts."""
        assert self.staging is not None and self.out is not None
        # Every run is done: an interrupt now would only lose them, so it waits.
        with _deferred_interrupts() as held:
            _write_text(self.staging / "metrics.json", dumps(doc) + "\n")
            _write_text(self.staging / "config.toml", self.config_toml)
            _swap_in(self.staging, self.out / self.folder)
            _drop_superseded_interrupted(self.out, self.folder, self.config_toml)
        return held


def _run_all(
    exp: Experiment,
    chosen: list[ControllerConfig],
    staged: _Staged,
    streams: _Streams,
    base_dir: Path,
) -> list[int]:
    """Run and keep each chosen controller in turn; return the interrupts held after the last."""
    late: list[int] = []
    for idx, cc in enumerate(chosen):
        traj = _run_streamed(exp, cc, staged, streams, base_dir)
        pending = staged.keep(cc.name, traj)
        if pending and idx + 1 < len(chosen):
            staged.interrupted(chosen[idx + 1].name, 0.0)
        # An interrupt held while the last run was saved is not dropped (it was once: exit 0
        # after a Ctrl-C, issue 21): every run is done, so they are written whole after this
        # and the interrupt is reported after that.
        late.extend(pending)
    return late


def _run_streamed(
    exp: Experiment, cc: ControllerConfig, staged: _Staged, streams: _Streams, base_dir: Path
) -> Trajectory:
    """Run one controller, recording and reporting progress; keep what is done on Ctrl-C."""
    reached = [0]
    inner = streams.progress_factory(cc.name) if streams.progress_factory else None

    def progress(done: int, total: int) -> None:
        reached[0] = done
        if inner is not None:
            inner(done, total)

    recorder = None
    try:
        if streams.record and (staged.staging is not None or streams.spawn or streams.connect_url):
            # Made whole or not at all: an interrupt inside the constructor would drop a
            # half-made stream (Rerun warns "Dropping data"); it is taken after it.
            with _deferred_interrupts() as held:
                recorder = _recorder(exp, cc, staged, streams)
            if held:
                raise KeyboardInterrupt
        return run_controller(
            exp,
            cc,
            base_dir=base_dir,
            recorder=recorder,
            progress=progress,
            config_toml=staged.config_toml,
        )
    except KeyboardInterrupt:
        if recorder is not None:  # its run is not kept: nothing of it may linger
            with _deferred_interrupts():
                recorder.abandon()
        staged.interrupted(cc.name, reached[0] * exp.plant.timestep_s)


def _recorder(exp: Experiment, cc: ControllerConfig, staged: _Staged, streams: _Streams) -> Any:
    from trms_sim.recording import Recorder  # the only rerun importer; loaded when recording

    return Recorder(
        None if staged.staging is None else staged.staging / f"{cc.name}.rrd",
        recording_name=f"{staged.folder}/{cc.name}",
        spawn=streams.spawn,
        connect_url=streams.connect_url,
        rig_rate_hz=exp.recording.rig_rate_hz,
    )


def _interrupted(
    staging: Path | None,
    out: Path | None,
    folder: str,
    controller: str,
    t_s: float,
    exp: Experiment,
    per_controller: dict[str, Any],
    config_toml: str,
) -> NoReturn:
    with _deferred_interrupts():  # a second Ctrl-C must not lose what is being kept
        kept = _keep_interrupted(
            staging, out, folder, controller, t_s, exp, per_controller, config_toml
        )
    raise RunInterrupted(folder, controller, t_s, exp.run.duration_s, list(per_controller), kept)


@contextlib.contextmanager
def _deferred_interrupts() -> Iterator[list[int]]:
    """Hold SIGINT and SIGTERM while the block runs; yield a list that is non-empty if one came.

    Outside the main thread signals cannot be caught here; the block then runs unguarded.
    """
    pending: list[int] = []

    def hold(signum: int, frame: Any) -> None:
        pending.append(signum)

    try:
        previous = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:
        yield pending
        return
    try:
        yield pending
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _save_npz(traj: Trajectory, staging: Path, name: str) -> None:
    # Written under a temporary name and renamed: <name>.npz exists only when it is whole.
    tmp = staging / f".{name}.writing.npz"
    _write(tmp, traj.save)
    try:
        tmp.rename(staging / f"{name}.npz")
    except OSError as exc:
        raise OutputError(staging / f"{name}.npz", exc) from None


RUN_LOCK = ".{folder}.trms-run.lock"
"""The lock file of an experiment folder in the output root: one ``trms run`` at a time."""


class RunBusyError(TrmsError):
    """Another ``trms run`` is writing this experiment's folder (exit 2, one line)."""

    def __init__(self, folder: Path, owner: str) -> None:
        self.folder = folder
        super().__init__(
            f"{folder}: another trms run ({owner}) is writing this experiment's folder; wait "
            "for it to finish and run again, or give another --out"
        )


def _make_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        # FileExistsError (out is a file), NotADirectoryError (under a file), PermissionError.
        bad = out if isinstance(exc, FileExistsError) or exc.filename is None else exc.filename
        raise OutputError(bad, exc) from None
    if not out.is_dir():
        raise OutputError(out, "not a directory")


def _lock_experiment(out: Path, folder: str) -> Any:
    """Take ``<out>/<folder>``'s run lock at once, or raise :class:`RunBusyError`."""
    from trms_sim.locks import FolderBusyError, take_lock

    _make_out(out)
    lock_file = out / RUN_LOCK.format(folder=folder)
    try:
        return take_lock(lock_file, lock_file.with_suffix(".owner"))
    except FolderBusyError as exc:
        raise RunBusyError(out / folder, exc.owner) from None
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(exc.filename or lock_file, exc) from None


def _unlock_experiment(lock: Any, out: Path, folder: str) -> None:
    """Release :func:`_lock_experiment`'s lock; its files go, so ``<out>`` holds only runs."""
    from trms_sim.locks import drop_lock

    lock_file = out / RUN_LOCK.format(folder=folder)
    drop_lock(lock, lock_file, lock_file.with_suffix(".owner"))


def _make_staging(out: Path, folder: str) -> Path:
    _make_out(out)
    remove_stale_staging(out)
    staging = out / f".{folder}.partial-{os.getpid()}"
    try:
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
    except OSError as exc:
        raise OutputError(out, exc) from None
    return staging


def _write(path: Path, save: Callable[[Path], Any]) -> None:
    try:
        save(path)
    except OSError as exc:
        raise OutputError(path, exc) from None


def _write_text(path: Path, text: str) -> None:
    _write(path, lambda p: p.write_text(text))


def _keep_interrupted(
    staging: Path | None,
    out: Path | None,
    folder: str,
    controller: str,
    t_s: float,
    exp: Experiment,
    per_controller: dict[str, Any],
    config_toml: str,
) -> Path | None:
    # The interrupted controller's files are partial: they go, so nothing left in the folder
    # can pass for a complete run. The finished ones are whole and are kept beside (never in
    # place of) <out>/<folder>/, whose earlier results an interrupted re-run must not replace.
    if staging is None or out is None or not per_controller:
        return None
    for f in staging.glob(f"{controller}.*"):
        f.unlink(missing_ok=True)
    stopped = {"controller": controller, "t_s": t_s, "duration_s": exp.run.duration_s}
    doc = metrics_document(
        folder, dict(per_controller), interrupted=stopped, config_toml=config_toml
    )
    _write_text(staging / "metrics.json", dumps(doc) + "\n")
    _write_text(staging / "config.toml", config_toml)
    kept = out / f"{folder}{INTERRUPTED_SUFFIX}"
    _swap_in(staging, kept)
    return kept


def _drop_superseded_interrupted(out: Path, folder: str, config_toml: str) -> None:
    # A complete run of the same config supersedes what an interrupted one kept; one of another
    # config does not (its results are not reproduced), so it stays.
    kept = out / f"{folder}{INTERRUPTED_SUFFIX}"
    try:
        same = (kept / "config.toml").read_text() == config_toml
    except OSError:
        return
    if same:
        shutil.rmtree(kept, ignore_errors=True)


def _swap_in(staging: Path, final: Path) -> None:
    # Two renames on one filesystem: at every moment either the old or the new folder is whole
    # (a crash between them leaves .<name>.old-<pid>, which remove_stale_staging puts back).
    old = None
    try:
        if final.exists():
            old = final.with_name(f".{final.name}.old-{os.getpid()}")
            shutil.rmtree(old, ignore_errors=True)
            final.rename(old)
        staging.rename(final)
    except OSError as exc:
        raise OutputError(final, exc) from None
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)

"""One run's record: the task spec sent to a worker, the record it returns, and its file.

Shared by ``trms sweep`` and ``trms tune`` (both run experiments as Dask tasks and keep one
JSON record per run): :func:`spec_dict`, :func:`new_record`, :func:`run_one`,
:func:`save_record`, :func:`load_record`, :func:`write_atomic`, :func:`json_bytes`.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import tempfile
import time
import tomllib
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from trms_sim import __version__
from trms_sim.errors import OutputError
from trms_sim.jsonio import dumps
from trms_sim.sweep.expand import RunSpec, plain_value

__all__ = [
    "spec_dict",
    "new_record",
    "run_one",
    "record_outcome",
    "write_atomic",
    "json_bytes",
    "save_record",
    "load_record",
]


# ---------------------------------------------------------------------------- one run
def spec_dict(run: RunSpec, sweep_name: str, record: bool) -> dict[str, Any]:
    """Return the task spec of one run, as the plain dict :func:`run_one` takes on a worker.

    Args:
        run: the run of the expansion.
        sweep_name: the sweep's name (recorded, and part of the recording's name).
        record: whether the worker returns the run's ``.rrd`` and ``.npz`` bytes.
    """
    return {
        "run_id": run.run_id,
        "sweep": sweep_name,
        "experiment": run.experiment,
        "controller": run.controller,
        "controller_type": run.controller_type,
        "seed": run.seed,
        "varied": run.varied,
        "config_toml": run.config_toml,
        "base_dir": run.base_dir,
        "record": record,
    }


def new_record(spec: Mapping[str, Any], **kw: Any) -> dict[str, Any]:
    """Return a run record for a task spec: its ids, seed and varied values, ``failed`` so far.

    ``kw`` sets or overrides fields (``status``, ``error``, ``metrics``, ``host``...); a record
    starts as failed so that a run that never reports is not mistaken for a success.
    """
    rec = {k: spec[k] for k in ("run_id", "sweep", "experiment", "controller", "controller_type")}
    rec.update(seed=spec["seed"], varied=dict(spec["varied"]), status="failed", error=None)
    rec.update(metrics=None, config_toml=spec["config_toml"], version=__version__)
    rec.update(kw)
    return rec


def run_one(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one sweep run (the Dask task); never raises.

    Args:
        spec: the run (see :class:`RunSpec`) as a plain dict, plus ``record`` (bool).

    Returns:
        The run record: ids, seed, varied values, ``status`` (ok | diverged | failed),
        ``error`` (the divergence cause or the exception, else None), ``metrics`` (as in
        ``metrics.json``, or None), ``wall_time_s`` and ``cpu_time_s`` (of this process) [s],
        ``host``, ``pid``, the config, ``batch_size`` (1: it ran alone), and
        with ``record`` the file contents under ``files`` (``rrd``/``npz`` bytes).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    rec = new_record(spec, host=socket.gethostname(), pid=os.getpid())
    tmp = None
    try:
        # Imported here: the task runs on workers, and the client need not load the plant.
        from trms_sim.config import parse_experiment
        from trms_sim.experiment import run_controller

        exp = parse_experiment(tomllib.loads(spec["config_toml"]), f"run {spec['run_id']}")
        cc = exp.controllers[0]
        recorder = None
        if spec.get("record"):
            from trms_sim.recording import Recorder

            tmp = Path(tempfile.mkdtemp(prefix="trms-sweep-"))
            recorder = Recorder(
                tmp / "run.rrd",
                recording_name=f"{spec['sweep']}/{spec['run_id']}/{cc.name}",
                rig_rate_hz=exp.recording.rig_rate_hz,
            )
        # run_controller pins BLAS to one thread, so a worker's floats equal an in-process run's.
        traj = run_controller(
            exp,
            cc,
            base_dir=Path(spec["base_dir"]),
            recorder=recorder,
            config_toml=spec["config_toml"],
        )
        record_outcome(rec, traj)
        if tmp is not None:
            traj.save(tmp / "run.npz")
            rec["files"] = {s: (tmp / f"run.{s}").read_bytes() for s in ("rrd", "npz")}
    except Exception as exc:  # a failed run is a result; it must not take the sweep down
        rec.update(status="failed", error=f"{type(exc).__name__}: {exc}", metrics=None)
        rec["traceback"] = traceback.format_exc(limit=-8)
    finally:
        if tmp is not None:
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()
    rec["wall_time_s"] = time.perf_counter() - t0
    rec["cpu_time_s"] = time.process_time() - c0  # below wall time when the core is shared
    rec["batch_size"] = 1
    return rec


def record_outcome(rec: dict[str, Any], traj: Any) -> None:
    """Put a finished run's status, error, traceback and metrics into its record ``rec``.

    ``traj`` is the run's :class:`~trms_sim.trajectory.Trajectory`, from the per-run engine
    or a lockstep batch (:mod:`trms_sim.sweep.batches`): both make the record the same way.
    """
    from trms_sim.metrics import metrics
    from trms_sim.model import nominal_model
    from trms_sim.params import TABLE1

    lim = nominal_model(TABLE1)
    rec.update(status=traj.status, error=traj.failure)
    if traj.meta.get("traceback"):  # the controller raised: its traceback, as below
        rec["traceback"] = traj.meta["traceback"]
    rec["metrics"] = metrics(traj, lim.u_min, lim.u_max)


# ---------------------------------------------------------------------------- files
def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a temporary file, then a rename).

    Raises:
        OutputError: the file could not be written (naming ``path``).
    """
    # tmp + rename in the same folder: a reader (or a resume) sees the whole file or none.
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OutputError(path, exc) from None


def json_bytes(doc: Any) -> bytes:
    """Return ``doc`` as strict JSON (no NaN: a missing value is null), indented, UTF-8."""
    # Strict JSON (RFC 8259): a metric that does not exist (a run diverged at t = 0) is null.
    return (dumps(doc, indent=2, default=plain_value) + "\n").encode()


def save_record(runs_dir: Path, rec: dict[str, Any]) -> None:
    """Write a run record as ``<runs_dir>/<run_id>.json``, after its ``files`` (popped from it).

    The data files go first, so a record on disk always has its ``.rrd``/``.npz`` beside it.
    """
    files = rec.pop("files", None) or {}
    for suffix, blob in files.items():  # the data first: a record on disk implies its files
        write_atomic(runs_dir / f"{rec['run_id']}.{suffix}", blob)
    write_atomic(runs_dir / f"{rec['run_id']}.json", json_bytes(rec))


def load_record(path: Path) -> dict[str, Any] | None:
    """Return the run record in ``path``, or None when it is missing or unreadable (not done)."""
    try:
        rec: dict[str, Any] = json.loads(path.read_text())
        return rec
    except (OSError, ValueError):
        return None  # missing or unreadable: the run is not done

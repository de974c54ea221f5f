"""Execution of a sweep: its folder lock, resume, its tables, and the local Dask cluster.

The tasks themselves run through :func:`trms_sim.sweep.tasks.run_tasks` (shared with
``trms tune``).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trms_sim import __version__
from trms_sim.errors import OutputError, TrmsError
from trms_sim.sweep.batches import DEFAULT_BATCH_SIZE, plan_batches
from trms_sim.sweep.expand import Sweep
from trms_sim.sweep.records import (
    json_bytes,
    load_record,
    save_record,
    spec_dict,
    write_atomic,
)
from trms_sim.sweep.results import collect_rows, write_results
from trms_sim.sweep.spec import STATUSES
from trms_sim.sweep.tasks import run_tasks, worker_threads

__all__ = [
    "LOCK_NAME",
    "SweepResult",
    "SweepBusyError",
    "SweepInterruptedError",
    "start_local_cluster",
    "quiet_dask_logs",
    "quiet_local_shutdown",
    "run_sweep",
]


# ---------------------------------------------------------------------------- execution
def start_local_cluster(n_workers: int = 2) -> Any:
    """Start a Dask LocalCluster of ``n_workers`` processes with one thread each.

    One thread per process: a closed-loop run is single-threaded Python, and MuJoCo and the
    solvers hold the GIL for most of it, so threads would not run in parallel. Worker BLAS
    threads are pinned to one by Dask's nanny (``distributed.nanny.pre-spawn-environ``).
    """
    import logging
    import signal

    from distributed import LocalCluster

    # Ctrl-C in a terminal signals the whole process group: each worker process then died
    # printing its own traceback (~66 lines for two workers). Started with SIGINT ignored
    # (an ignored signal stays ignored across exec, and Python keeps it so), the workers
    # leave the interrupt to the client, which cancels them and keeps every record.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        return LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            # The scheduler's HTTP server (health, metrics) on a free port, not on 8787,
            # which another cluster on this machine may hold.
            scheduler_kwargs={"dashboard_address": ":0"},
            silence_logs=logging.ERROR,
        )
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def quiet_dask_logs() -> None:
    """Silence distributed's logs (and tornado's, asyncio's) in this process, from now on.

    For a cluster about to close: what it logs then (cancelled tasks, closed comms) is no news
    to the user.
    """
    import logging

    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def quiet_local_shutdown(client: Any) -> None:
    """Silence distributed's logs in this process and in each worker of ``client``'s cluster.

    Call it just before closing a local cluster. Closing one whose workers are still inside a
    run (after Ctrl-C) races their heartbeats against the scheduler's shutdown, and a worker
    process then prints "Failed to communicate with scheduler during heartbeat" with a
    traceback to the terminal it shares (seen in a CI run of the Ctrl-C test). Only for
    a cluster this process started: a ``--scheduler`` cluster's workers are not ours to mute.
    """
    quiet_dask_logs()
    # A worker that is already gone, or a broken comm, must not stop the close that follows.
    with contextlib.suppress(Exception):
        client.run(quiet_dask_logs, on_error="ignore")


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: counts, and where the outputs are."""

    out_dir: Path
    n_runs: int
    n_skipped: int
    n_executed: int
    status_counts: dict[str, int]
    results_parquet: Path
    results_csv: Path
    wall_time_s: float
    failed: list[dict[str, Any]] = field(default_factory=list)
    batching: str = ""
    """One line on the lockstep batches the runs went in (:meth:`BatchPlan.summary`)."""


class SweepBusyError(TrmsError):
    """Another ``trms sweep`` holds the lock of this sweep's output folder."""

    def __init__(self, sweep_dir: Path, owner: str) -> None:
        self.sweep_dir = sweep_dir
        super().__init__(
            f"{sweep_dir}: another trms sweep ({owner}) is running on this folder; wait for it "
            "to finish (then the same command resumes), or give another --out"
        )


class SweepInterruptedError(TrmsError):
    """The sweep was interrupted (Ctrl-C, SIGTERM); every completed run's record is kept.

    Attributes:
        out_dir: the sweep's folder.
        n_done: runs of the expansion with a record now.
        n_runs: runs of the expansion.
        partial_table: the ``results.partial.parquet`` written for the runs done.
    """

    def __init__(self, out_dir: Path, n_done: int, n_runs: int, partial_table: Path) -> None:
        self.out_dir, self.n_done, self.n_runs = out_dir, n_done, n_runs
        self.partial_table = partial_table
        super().__init__(
            f"interrupted: {n_done} of {n_runs} runs done ({out_dir}); "
            "rerun the same command to resume"
        )


LOCK_NAME = ".trms-sweep.lock"
"""The lock file in a sweep's folder: one ``trms sweep`` at a time per folder."""
_OWNER_NAME = ".trms-sweep.owner"


def _lock(sweep_dir: Path) -> Any:
    """Take the folder's lock at once, or raise :class:`SweepBusyError` naming the holder.

    Two sweeps on one folder would both run every pending run (each sees the same records
    missing) and race on the tables. The lock is an OS file lock (``filelock``): the OS drops
    it when its process dies, so a killed sweep never leaves the folder locked.
    """
    from trms_sim.locks import FolderBusyError, take_lock

    try:
        return take_lock(sweep_dir / LOCK_NAME, sweep_dir / _OWNER_NAME)
    except FolderBusyError as exc:
        raise SweepBusyError(sweep_dir, exc.owner) from None


def run_sweep(
    sweep: Sweep,
    out: Path,
    *,
    client: Any = None,
    record: bool = False,
    retry_failed: bool = False,
    batch_size: int = DEFAULT_BATCH_SIZE,
    on_start: Callable[[int, int], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Run the sweep's runs that are not done yet and write ``<out>/<sweep>/``.

    Args:
        sweep: the expanded sweep (:func:`load_sweep`).
        out: output root; the sweep writes ``<out>/<sweep.name>/``.
        client: a ``distributed.Client``; None runs in this process, one run after another.
        record: keep every run's ``.rrd`` and ``.npz`` beside its record.
        retry_failed: also re-run runs recorded as ``failed`` (not ``diverged``).
        batch_size: the most runs per lockstep batch (:mod:`trms_sim.sweep.batches`); 1 runs
            every run alone through the per-run engine. The records are the same either way.
        on_start: called once with (runs to execute, runs skipped).
        on_done: called with each run's record as it completes.

    A run is done when ``runs/<run_id>.json`` exists (resume). Each record is written as soon
    as its run completes. ``results.parquet``/``.csv`` are written only when every run of the
    expansion has a record; until then (an interrupt) the table of the runs done is
    ``results.partial.parquet``/``.csv``, and a stale complete table is removed, so a table
    under the final name always holds the whole sweep.

    Raises:
        SweepBusyError: another sweep holds this folder's lock.
        SweepInterruptedError: Ctrl-C (KeyboardInterrupt) or SIGTERM during the runs; the records
            and the partial table are written first.
        OutputError: the folder or a record could not be written.
    """
    t0 = time.perf_counter()
    sweep_dir = out / sweep.name
    runs_dir = sweep_dir / "runs"
    try:
        runs_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(exc.filename or runs_dir, exc) from None
    lock = _lock(sweep_dir)
    try:
        return _run_locked(
            sweep, sweep_dir, t0, client, record, retry_failed, batch_size, on_start, on_done
        )
    finally:
        lock.release()
        with contextlib.suppress(OSError):
            (sweep_dir / _OWNER_NAME).unlink()


def _run_locked(
    sweep: Sweep,
    sweep_dir: Path,
    t0: float,
    client: Any,
    record: bool,
    retry_failed: bool,
    batch_size: int,
    on_start: Callable[[int, int], None] | None,
    on_done: Callable[[dict[str, Any]], None] | None,
) -> SweepResult:
    """Run the sweep with its folder locked: the pending runs, then the tables."""
    write_atomic(sweep_dir / "sweep.toml", sweep.source_text.encode())
    write_atomic(sweep_dir / "sweep.json", json_bytes(_manifest(sweep)))
    todo, skipped = _pending(sweep, sweep_dir / "runs", record, retry_failed)
    plan = plan_batches(todo, batch_size, worker_threads(client))
    if on_start is not None:
        on_start(len(todo), skipped)
    failed: list[dict[str, Any]] = []
    interrupted = False
    try:
        run_tasks(plan.groups, _saver(sweep_dir / "runs", failed, on_done), client)
    except KeyboardInterrupt:
        interrupted = True
    parquet, csv = write_results(sweep, sweep_dir)
    rows = collect_rows(sweep, sweep_dir)
    if interrupted:
        raise SweepInterruptedError(sweep_dir, len(rows), len(sweep.runs), parquet)
    return SweepResult(
        out_dir=sweep_dir,
        n_runs=len(sweep.runs),
        n_skipped=skipped,
        n_executed=len(todo),
        status_counts={s: sum(r["status"] == s for r in rows) for s in STATUSES},
        results_parquet=parquet,
        results_csv=csv,
        wall_time_s=time.perf_counter() - t0,
        failed=failed,
        batching=plan.summary(),
    )


def _pending(
    sweep: Sweep, runs_dir: Path, record: bool, retry_failed: bool
) -> tuple[list[dict[str, Any]], int]:
    """Return the specs of the runs to execute, and how many are skipped (recorded already).

    A run with a record is done, unless ``retry_failed`` and it failed.
    """
    todo, skipped = [], 0
    for run in sweep.unique_runs:
        rec = load_record(runs_dir / f"{run.run_id}.json")
        if rec is not None and not (retry_failed and rec.get("status") == "failed"):
            skipped += 1
        else:
            todo.append(spec_dict(run, sweep.name, record))
    return todo, skipped


def _saver(
    runs_dir: Path,
    failed: list[dict[str, Any]],
    on_done: Callable[[dict[str, Any]], None] | None,
) -> Callable[[dict[str, Any]], None]:
    """Return the callback that saves each record as it lands, collecting the failed ones."""

    def done(rec: dict[str, Any]) -> None:
        save_record(runs_dir, rec)
        if rec["status"] == "failed":
            failed.append(rec)
        if on_done is not None:
            on_done(rec)

    return done


def _manifest(sweep: Sweep) -> dict[str, Any]:
    import platform

    from trms_sim.provenance import provenance

    return {
        "sweep": sweep.name,
        "description": sweep.config.description,
        "source": str(sweep.path),
        "mode": sweep.config.sweep.mode,
        "keys": sweep.keys,
        "scales": sweep.scales,
        "n_points": sweep.n_points,
        "n_runs_total": sweep.n_total,
        "n_runs": len(sweep.runs),
        "version": __version__,
        "python": platform.python_version(),
        # The config of a sweep is its file, written beside as sweep.toml: the hash is of that.
        "provenance": provenance(sweep.source_text),
    }

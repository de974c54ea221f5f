"""The tasks of a plan, run in this process or on Dask: the loop that sweeps and tunes share.

A plan's tasks (:func:`trms_sim.sweep.batches.plan_batches`: lockstep batches and runs alone)
go to :func:`run_tasks`, which hands every run's record to a callback as its task lands (the
caller saves it and moves its progress bar), turns Ctrl-C and SIGTERM into one
``KeyboardInterrupt`` after the records that landed, and survives lost workers: a batch
whose task is lost to a worker that died (the process exited or crashed, Dask's
``KilledWorker``) is submitted again as one task per member, so the member that kills its
worker ends alone with a failed record that says so, and the others complete. A task lost
before it started (it was queued on the worker that died, behind the one that killed it) is
not to blame and is submitted again as it was: each task logs a Dask event as it starts.

Threads: a Dask worker runs as many tasks at once as it has threads, so a task steps its
batch on one thread (a worker started with ``nthreads=1`` is one core); in this process the
tasks run one after another, so a batch may step on every core this process may use.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from trms_sim.sweep.batches import Spec, run_group
from trms_sim.sweep.records import new_record

__all__ = [
    "DASK_TASK_THREADS",
    "STARTED_TOPIC",
    "dask_task",
    "default_workers",
    "group_key",
    "lost_worker_error",
    "run_tasks",
    "worker_threads",
]

Record = dict[str, Any]

DASK_TASK_THREADS = 1
"""Threads a batch steps on in a Dask task: each of a worker's threads runs its own task."""


def default_workers() -> int:
    """Return the default number of local workers: the CPU cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def worker_threads(client: Any) -> int:
    """Return the threads of ``client``'s workers (the tasks that run at once); 1 in-process."""
    if client is None:
        return 1
    return max(1, sum(client.nthreads().values()))


def group_key(group: Sequence[Spec], prefix: str = "trms") -> str:
    """Return the Dask key of a task: its run's, or its batch's first run and size."""
    first = group[0]["run_id"]
    return f"{prefix}-run-{first}" if len(group) == 1 else f"{prefix}-batch-{first}-{len(group)}"


def lost_worker_error(exc: BaseException, batch_size: int | None) -> str:
    """Return the error of a run whose task was lost with its worker (``exc`` from Dask).

    Args:
        exc: what the task's future raised (``KilledWorker``, or another lost-task error).
        batch_size: the batch it was in before it ran alone, or None (it was alone from the
            start).
    """
    before = "" if batch_size is None else f" (its batch of {batch_size} had lost its worker too)"
    return (
        f"the Dask worker running this run alone died{before}: this run crashes its worker "
        f"process; {type(exc).__name__}: {exc}"
    )


def run_tasks(
    groups: Sequence[Sequence[Spec]],
    done: Callable[[Record], None],
    client: Any = None,
    *,
    key_prefix: str = "trms",
) -> None:
    """Run every task of a plan, handing each run's record to ``done`` as its task lands.

    Args:
        groups: the tasks (:attr:`trms_sim.sweep.batches.BatchPlan.groups`).
        done: called with each record, in the order the tasks land.
        client: a ``distributed.Client``; None runs the tasks here, one after another.
        key_prefix: the start of the tasks' Dask keys (which tell a sweep's from a tune's).

    Raises:
        KeyboardInterrupt: Ctrl-C or SIGTERM (in the main thread); the records that landed
            before it were handed to ``done``, the tasks still on Dask are cancelled.
    """
    if client is None:
        with _sigterm_as_interrupt():
            for group in groups:
                for rec in run_group(group, nthread=default_workers()):
                    done(rec)
        return
    _DaskTasks(client, done, key_prefix).run(groups)


STARTED_TOPIC = "trms-task-started"
"""The Dask event each task logs as it starts: a lost task that never started is not to blame."""

LOST_UNSTARTED_RETRIES = 3
"""How often a task lost with a worker before it started is submitted again as it was."""


def dask_task(key: str, group: Sequence[Spec], nthread: int) -> list[Record]:
    """Run a group as the Dask task ``key``, having logged its start to the scheduler.

    A worker that dies takes every task it holds with it, those queued behind the one that
    ran too; the event tells the client which of them was running.
    """
    from distributed import get_worker

    with contextlib.suppress(ValueError):  # not on a worker (called directly)
        get_worker().log_event(STARTED_TOPIC, {"key": key})
    return run_group(group, nthread=nthread)


@dataclass
class _Task:
    """One submitted task: its runs, its key, the batch its run was in, how often it was lost."""

    group: Sequence[Spec]
    key: str
    was_in: int | None = None
    lost_unstarted: int = 0


class _DaskTasks:
    """The futures of a plan on Dask, and what each stands for (a batch, or a run alone)."""

    def __init__(self, client: Any, done: Callable[[Record], None], prefix: str) -> None:
        self.client, self.done, self.prefix = client, done, prefix
        self.futures: dict[Any, _Task] = {}

    def submit(self, task: _Task) -> None:
        """Submit ``task`` under its key."""
        # pure=False: a re-run must execute, never reuse a result the scheduler still holds.
        fut = self.client.submit(
            dask_task, task.key, list(task.group), DASK_TASK_THREADS, key=task.key, pure=False
        )
        self.futures[fut] = task

    def run(self, groups: Sequence[Sequence[Spec]]) -> None:
        """Submit every task and hand over the records as they land, until none is left."""
        from distributed import wait

        for group in groups:
            self.submit(_Task(group, group_key(group, self.prefix)))
        pending = set(self.futures)
        try:
            with _interrupt_flag() as stop:
                while pending:
                    # A KeyboardInterrupt raised inside distributed's blocking calls leaves its
                    # event loop printing tracebacks; a signal only sets this flag, and the loop
                    # looks at it twice a second.
                    if stop.is_set():
                        raise KeyboardInterrupt
                    try:
                        finished, pending = wait(
                            pending, timeout=0.5, return_when="FIRST_COMPLETED"
                        )
                    except TimeoutError:
                        continue
                    for fut in finished:
                        self.landed(fut)
                    pending = set(self.futures)  # with the tasks submitted again
        finally:
            self.client.cancel(list(self.futures))

    def landed(self, fut: Any) -> None:
        """Hand over a finished task's records, or submit a lost task's runs again."""
        task = self.futures.pop(fut)
        try:
            recs = fut.result()
        except Exception as exc:  # dask_task never raises: the task was lost with its worker
            fut.release()
            self.lost(task, exc)
            return
        fut.release()
        for rec in recs:
            self.done(rec)

    def lost(self, task: _Task, exc: BaseException) -> None:
        """Submit a lost task again: as it was if it never started, else run by run.

        A run alone that started and was lost is the run that kills its worker: its record
        is failed, and says so.
        """
        if not self.started(task.key) and task.lost_unstarted < LOST_UNSTARTED_RETRIES:
            n = task.lost_unstarted + 1
            self.submit(_Task(task.group, f"{task.key}-again{n}", task.was_in, n))
        elif len(task.group) > 1:
            for spec in task.group:  # one task each: only the run that kills its worker fails
                key = group_key([spec], f"{self.prefix}-alone")
                self.submit(_Task([spec], key, was_in=len(task.group)))
        else:
            rec = new_record(
                task.group[0], status="failed", error=lost_worker_error(exc, task.was_in)
            )
            rec["worker_lost"] = True
            self.done(rec)

    def started(self, key: str) -> bool:
        """Whether the task ``key`` logged its start (so it ran when its worker died)."""
        events = self.client.get_events(STARTED_TOPIC)
        return any(isinstance(m, dict) and m.get("key") == key for _, m in events)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C while the runs go (main thread only): records stay whole."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _interrupt_flag() -> Iterator[threading.Event]:
    """Yield an event that SIGINT and SIGTERM set (in the main thread; elsewhere, never set)."""
    import signal

    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)

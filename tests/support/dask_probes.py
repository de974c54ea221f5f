"""Probes for the tests of Dask tasks: a controller that kills its own process, batch threads.

For a worker lost mid-task: :class:`Crashing` calls ``os._exit``, which ends the worker
process as a segfault would (no exception, no cleanup); Dask's nanny starts a new one, which
:class:`RegisterOnWorkers` registers the controller in again. For the threads a batch steps
on: :class:`CountBatchThreadsOnWorkers` makes each ``mujoco.batch.Batch`` report its own
``nthread`` as a Dask event.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, ClassVar

import mujoco
import mujoco.batch
import numpy as np
from distributed import WorkerPlugin
from pydantic import Field

from trms_sim.controller import Controller, ControllerParams, TelemetryField, register

KEY = "test_crashing"
"""The controller's config type."""


class CrashingParams(ControllerParams):
    """Parameters of :class:`Crashing`."""

    crash_at_s: float = Field(99.0, description="the time it kills its process at [s]")


class Crashing(Controller[CrashingParams]):
    """A proportional law that ends its process (exit code 70) at ``crash_at_s``."""

    Params = CrashingParams
    key = KEY
    telemetry_fields = (TelemetryField("e1", "rad", "the x1 error"),)

    def reset(self, y0: Any = None) -> None:
        self.e = 0.0

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        if t >= self.params.crash_at_s - 1e-12:
            os._exit(70)
        self.e = float(r[0] - y[0])
        return np.array([0.2 * self.e, 0.3 * (r[1] - y[1])])

    def telemetry(self) -> dict[str, float]:
        return {"e1": self.e}


def register_here() -> None:
    """Register :class:`Crashing` in this process (idempotent)."""
    from trms_sim.controller import registry

    if KEY not in registry():
        register(KEY, Crashing)


class RegisterOnWorkers(WorkerPlugin):
    """A Dask worker plugin: registers :class:`Crashing` on every worker, restarted ones too."""

    name = "trms-test-crashing"

    def setup(self, worker: Any) -> None:
        register_here()


BATCH_THREADS_TOPIC = "trms-test-batch-threads"
"""The Dask event each ``mujoco.batch.Batch`` made on a worker logs: its ``nthread``."""


class CountedBatch(mujoco.batch.Batch):
    """A ``mujoco.batch.Batch`` that reports its thread count (as MuJoCo reports it)."""

    made: ClassVar[list[int]] = []

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        CountedBatch.made.append(int(self.nthread))
        with contextlib.suppress(ValueError):  # not on a worker
            from distributed import get_worker

            get_worker().log_event(BATCH_THREADS_TOPIC, int(self.nthread))


def count_batch_threads() -> type[Any]:
    """Make every ``mujoco.batch.Batch`` made in this process from now on report its threads.

    Returns the class whose ``made`` lists them (in this process).
    """
    mujoco.batch.Batch = CountedBatch
    return CountedBatch


class CountBatchThreadsOnWorkers(WorkerPlugin):
    """A Dask worker plugin: every batch made on a worker logs its threads as a Dask event."""

    name = "trms-test-batch-threads"

    def setup(self, worker: Any) -> None:
        count_batch_threads()

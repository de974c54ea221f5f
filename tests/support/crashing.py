"""A controller that kills its own process at a set time, and a Dask plugin that registers it.

For the tests of a worker lost mid-task: ``os._exit`` ends the worker process as a segfault
would (no exception, no cleanup), and Dask's nanny starts a new one, which the plugin
registers the controller in again.
"""

from __future__ import annotations

import os
from typing import Any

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

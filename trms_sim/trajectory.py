"""`Trajectory`: one closed-loop run as columnar arrays, sample-first.

Two clocks are kept. Physics-rate arrays have one row per physics step k, sampled at the
step's start t_k (the state the step starts from and the input held over it). Control-rate
arrays have one row per controller call; ``ctrl_index`` maps each call to its physics step.
With the default control period (every physics step) both clocks coincide.

A trajectory saves to and loads from a ``.npz`` sidecar, so reports never re-run anything.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Trajectory"]


@dataclass
class Trajectory:
    """A closed-loop run.

    Physics rate (n rows):
        t: time of each step's start [s], shape (n,).
        x: true state (x1, x2, x3, x4) at t [rad, rad, rad/s, rad/s], shape (n, 4).
        r: reference for (x1, x2) [rad], shape (n, 2).
        u_cmd: the controller's last command, held [N], shape (n, 2).
        u_applied: the input applied over the step, after the plant's limits [N], shape (n, 2).
        thrust: the thrust the rotors delivered over the step (F1, F2) [N], shape (n, 2).
        d_true: the plant's true lumped disturbance (d1, d2) at t [rad/s²], shape (n, 2).
        tau_ext: the external torque on (x1, x2) [N·m], shape (n, 2).

    Control rate (m rows):
        ctrl_index: physics step of each controller call, shape (m,).
        y: the measurement the controller read (x1..x4, F1, F2), shape (m, 6).
        compute_time_s: wall time of each controller call [s], shape (m,).
        telemetry: the controller's telemetry, name -> shape (m,).

    Run facts:
        dt: physics step [s]; control_period_s: controller period [s].
        status: ``"ok"`` or ``"diverged"``; failure: the cause, or None.
        meta: experiment, controller, seed, package version, the resolved config (TOML text).
    """

    t: np.ndarray
    x: np.ndarray
    r: np.ndarray
    u_cmd: np.ndarray
    u_applied: np.ndarray
    thrust: np.ndarray
    d_true: np.ndarray
    tau_ext: np.ndarray
    ctrl_index: np.ndarray
    y: np.ndarray
    compute_time_s: np.ndarray
    telemetry: dict[str, np.ndarray]
    dt: float
    control_period_s: float
    status: str = "ok"
    failure: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    PHYSICS_FIELDS = ("t", "x", "r", "u_cmd", "u_applied", "thrust", "d_true", "tau_ext")
    CONTROL_FIELDS = ("ctrl_index", "y", "compute_time_s")

    @property
    def n(self) -> int:
        """Number of physics steps recorded."""
        return len(self.t)

    @property
    def t_ctrl(self) -> np.ndarray:
        """Times of the controller calls [s]."""
        return self.t[self.ctrl_index]

    @property
    def x_hat(self) -> np.ndarray | None:
        """The controller's state estimate at its calls, shape (m, 4), or None."""
        keys = [f"x_hat/x{i}" for i in range(1, 5)]
        if all(k in self.telemetry for k in keys):
            return np.column_stack([self.telemetry[k] for k in keys])
        return None

    @property
    def d_hat(self) -> np.ndarray | None:
        """The controller's lumped-disturbance estimate at its calls, shape (m, 2), or None."""
        keys = ("d_hat/d1", "d_hat/d2")
        if all(k in self.telemetry for k in keys):
            return np.column_stack([self.telemetry[k] for k in keys])
        return None

    def truncated(self, n: int) -> Trajectory:
        """Return the first n physics steps (and the controller calls among them)."""
        m = int(np.searchsorted(self.ctrl_index, n))
        kw = {f: getattr(self, f)[:n] for f in self.PHYSICS_FIELDS}
        kw.update({f: getattr(self, f)[:m] for f in self.CONTROL_FIELDS})
        return Trajectory(
            **kw,
            telemetry={k: v[:m] for k, v in self.telemetry.items()},
            dt=self.dt,
            control_period_s=self.control_period_s,
            status=self.status,
            failure=self.failure,
            meta=dict(self.meta),
        )

    def save(self, path: str | Path) -> Path:
        """Write the trajectory to a ``.npz`` file (arrays, plus JSON for the run facts)."""
        path = Path(path)
        arrays = {f: getattr(self, f) for f in self.PHYSICS_FIELDS + self.CONTROL_FIELDS}
        arrays.update({f"telemetry:{k}": v for k, v in self.telemetry.items()})
        facts = {
            "dt": self.dt,
            "control_period_s": self.control_period_s,
            "status": self.status,
            "failure": self.failure,
            "meta": self.meta,
        }
        np.savez_compressed(path, __facts__=np.array(json.dumps(facts)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a trajectory written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as z:
            facts = json.loads(str(z["__facts__"]))
            kw = {f: z[f] for f in cls.PHYSICS_FIELDS + cls.CONTROL_FIELDS}
            tel = {k.split(":", 1)[1]: z[k] for k in z.files if k.startswith("telemetry:")}
        return cls(**kw, telemetry=tel, **facts)

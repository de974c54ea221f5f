"""`Trajectory`: one closed-loop run as columnar arrays, sample-first.

Two clocks are kept, plus the stored predictions. Physics-rate arrays have one row per physics
step k, sampled at the step's start t_k (the state the step starts from and the input held
over it). Control-rate arrays have one row per controller call; ``ctrl_index`` maps each call
to its physics step. With the default control period (every physics step) both clocks
coincide. Predictions have one row per stored plan (``recording.prediction_rate_hz``).

Estimates, costs and plans are real columns read through the contract's protocols
(:class:`~trms_sim.controller.StateEstimator`, :class:`~trms_sim.controller.Predictive`), not
parsed telemetry keys; the telemetry keeps its declaration (:attr:`Trajectory.telemetry_fields`,
names, units and descriptions).

A trajectory saves to and loads from a ``.npz`` sidecar, so reports never re-run anything.
The file's format is :data:`NPZ_FORMAT`; files of format 1 (before the estimate columns, no
``format`` fact) still load, their ``x_hat/*`` and ``d_hat/*`` telemetry becoming the columns.
"""

from __future__ import annotations

import contextlib
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from trms_sim.controller import TelemetryField

__all__ = ["NPZ_FORMAT", "Trajectory"]

NPZ_FORMAT = 2
"""The ``.npz`` layout :meth:`Trajectory.save` writes (the ``format`` fact). 2 added the
estimate, cost, prediction and rotor columns and the telemetry declaration."""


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
        rotor_speed: on a plant with rotor hinges (the rig), the rotor speeds (ω1, ω2) at t
            [rad/s], shape (n, 2); None otherwise.
        rotor_angle: on the rig, the rotor hinge angles at t [rad], shape (n, 2); else None.
        motor_voltage: on the rig, the motor voltages (V1, V2) over the step [V], shape (n, 2);
            else None.

    Control rate (m rows):
        ctrl_index: physics step of each controller call, shape (m,).
        y: the measurement the controller read (x1..x4, F1, F2), shape (m, 6).
        compute_time_s: wall time of each controller call [s], shape (m,).
        telemetry: the controller's telemetry, name -> shape (m,), the names of
            ``telemetry_fields`` in their order.
        telemetry_fields: the controller's declaration of its telemetry (name, unit,
            description).
        x_hat: a StateEstimator's estimate x̂ the law used at each call [rad, rad/s], shape
            (m, 4); None for a controller that is not a StateEstimator. Every row is the
            controller's own value (NaN only where the controller itself reports none, e.g. the
            IMPC on a step whose data it rejected).
        d_hat: its lumped-disturbance estimate d̂ [rad/s²], shape (m, 2); None when the
            controller is no StateEstimator or its ``d_hat`` is None.
        cost: a Predictive controller's optimal QP/LQ cost (:attr:`Prediction.cost`) at each
            call [1], shape (m,); None for a controller that is not Predictive. NaN at a call
            that made no plan.

    Predictions (p rows, one per stored plan, at most ``recording.prediction_rate_hz``):
        prediction_t: time t_k of the step that made each plan [s], shape (p,).
        prediction_u: predicted inputs u_k … u_{k+N−1} [N], shape (p, N, 2); u[i] is held
            over [t_k + i Ts, t_k + (i+1) Ts).
        prediction_y: predicted outputs (x1, x2) at t_k + (i+1) Ts [rad], shape (p, N, 2).
        prediction_Ts: the prediction model's sampling time Ts [s].
        All four are None for a controller that is not Predictive, or with predictions off.

    Run facts:
        dt: physics step [s]; control_period_s: controller period [s].
        status: ``"ok"``, ``"diverged"`` or ``"failed"`` (the controller raised or returned
            no valid command; its traceback in ``meta["traceback"]``); failure: the cause, or None.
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
    telemetry_fields: tuple[TelemetryField, ...] = ()
    x_hat: np.ndarray | None = None
    d_hat: np.ndarray | None = None
    cost: np.ndarray | None = None
    rotor_speed: np.ndarray | None = None
    rotor_angle: np.ndarray | None = None
    motor_voltage: np.ndarray | None = None
    prediction_t: np.ndarray | None = None
    prediction_u: np.ndarray | None = None
    prediction_y: np.ndarray | None = None
    prediction_Ts: float | None = None

    PHYSICS_FIELDS: ClassVar[tuple[str, ...]] = (
        "t",
        "x",
        "r",
        "u_cmd",
        "u_applied",
        "thrust",
        "d_true",
        "tau_ext",
    )
    CONTROL_FIELDS: ClassVar[tuple[str, ...]] = ("ctrl_index", "y", "compute_time_s")
    OPTIONAL_PHYSICS_FIELDS: ClassVar[tuple[str, ...]] = (
        "rotor_speed",
        "rotor_angle",
        "motor_voltage",
    )
    OPTIONAL_CONTROL_FIELDS: ClassVar[tuple[str, ...]] = ("x_hat", "d_hat", "cost")
    PREDICTION_FIELDS: ClassVar[tuple[str, ...]] = (
        "prediction_t",
        "prediction_u",
        "prediction_y",
    )

    def __post_init__(self) -> None:
        if not self.telemetry_fields and self.telemetry:
            # Built without a declaration (tests, old files): the names, with no unit known.
            self.telemetry_fields = tuple(
                TelemetryField(k, "", "(undeclared)") for k in self.telemetry
            )

    @property
    def n(self) -> int:
        """Number of physics steps recorded."""
        return len(self.t)

    @property
    def t_ctrl(self) -> np.ndarray:
        """Times of the controller calls [s]."""
        times: np.ndarray = self.t[self.ctrl_index]
        return times

    @property
    def input_unit(self) -> str:
        """The unit of the input u, ``"V"`` or ``"N"`` (``meta["input_unit"]``, every run).

        ``V`` on the rig driven by its control voltages, ``N`` (thrusts) otherwise; a
        trajectory saved before runs recorded it is taken as the paper's thrust input, N.
        """
        meta = self.meta if isinstance(self.meta, dict) else {}
        return str(meta.get("input_unit") or "N")

    @property
    def telemetry_units(self) -> dict[str, str]:
        """Declared unit of each telemetry name."""
        return {f.name: f.unit for f in self.telemetry_fields}

    def _optional(self, names: tuple[str, ...], rows: int | None) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in names:
            v = getattr(self, f)
            out[f] = None if v is None else (v if rows is None else v[:rows])
        return out

    def truncated(self, n: int) -> Trajectory:
        """Return the first n physics steps (and the controller calls and plans among them)."""
        m = int(np.searchsorted(self.ctrl_index, n))
        kw = {f: getattr(self, f)[:n] for f in self.PHYSICS_FIELDS}
        kw.update({f: getattr(self, f)[:m] for f in self.CONTROL_FIELDS})
        kw.update(self._optional(self.OPTIONAL_PHYSICS_FIELDS, n))
        kw.update(self._optional(self.OPTIONAL_CONTROL_FIELDS, m))
        if self.prediction_t is not None:
            p = int(np.searchsorted(self.prediction_t, n * self.dt - 0.5 * self.dt))
            kw.update(self._optional(self.PREDICTION_FIELDS, p))
        return Trajectory(
            **kw,
            telemetry={k: v[:m] for k, v in self.telemetry.items()},
            dt=self.dt,
            control_period_s=self.control_period_s,
            status=self.status,
            failure=self.failure,
            meta=dict(self.meta),
            telemetry_fields=self.telemetry_fields,
            prediction_Ts=self.prediction_Ts,
        )

    def to_pandas(self) -> dict[str, Any]:
        """Return ``{"physics": DataFrame, "control": DataFrame}``, units in the column names.

        The same tables as ``trms export`` (:mod:`trms_sim.export`); needs pandas (the
        ``export`` extra, ``pip install trms-sim[export]``).
        """
        from trms_sim.export import trajectory_frames

        return trajectory_frames(self)

    def save(self, path: str | Path) -> Path:
        """Write the trajectory to a ``.npz`` file (arrays, plus JSON for the run facts).

        Raises:
            OutputError: the file could not be written (the path and the OS error); a
                half-written file is removed.
        """
        from trms_sim.errors import OutputError
        from trms_sim.jsonio import dumps

        path = Path(path)
        arrays = {f: getattr(self, f) for f in self.PHYSICS_FIELDS + self.CONTROL_FIELDS}
        optional = (
            self.OPTIONAL_PHYSICS_FIELDS + self.OPTIONAL_CONTROL_FIELDS + self.PREDICTION_FIELDS
        )
        arrays.update({f: getattr(self, f) for f in optional if getattr(self, f) is not None})
        arrays.update({f"telemetry:{k}": v for k, v in self.telemetry.items()})
        facts = {
            "format": NPZ_FORMAT,
            "dt": self.dt,
            "control_period_s": self.control_period_s,
            "status": self.status,
            "failure": self.failure,
            "meta": self.meta,
            "telemetry_fields": [
                {"name": f.name, "unit": f.unit, "description": f.description, "dtype": f.dtype}
                for f in self.telemetry_fields
            ],
            "prediction_Ts": self.prediction_Ts,
        }
        arrays = {"__facts__": np.array(dumps(facts, indent=None)), **arrays}
        try:
            _write_npz(path, arrays)
        except OSError as exc:
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
            raise OutputError(path, exc) from None
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a trajectory written by :meth:`save` (format 2, or the older format 1)."""
        with np.load(Path(path), allow_pickle=False) as z:
            facts = json.loads(str(z["__facts__"]))
            kw: dict[str, Any] = {f: z[f] for f in cls.PHYSICS_FIELDS + cls.CONTROL_FIELDS}
            optional = (
                cls.OPTIONAL_PHYSICS_FIELDS + cls.OPTIONAL_CONTROL_FIELDS + cls.PREDICTION_FIELDS
            )
            kw.update({f: z[f] for f in optional if f in z.files})
            tel = {k.split(":", 1)[1]: z[k] for k in z.files if k.startswith("telemetry:")}
        version = int(facts.pop("format", 1))
        fields = tuple(TelemetryField(**f) for f in facts.pop("telemetry_fields", []))
        if version == 1:
            kw.update(_legacy_estimates(tel))
        return cls(**kw, telemetry=tel, telemetry_fields=fields, **facts)


def _legacy_estimates(tel: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Return the estimate columns of a format-1 file, which kept them only as telemetry keys."""
    out: dict[str, np.ndarray] = {}
    xk = [f"x_hat/x{i}" for i in range(1, 5)]
    if all(k in tel for k in xk):
        out["x_hat"] = np.column_stack([tel[k] for k in xk])
    dk = ("d_hat/d1", "d_hat/d2")
    if all(k in tel for k in dk):
        out["d_hat"] = np.column_stack([tel[k] for k in dk])
    return out


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` as a compressed ``.npz`` (what ``np.load`` reads), at zlib level 1.

    ``np.savez_compressed`` writes the same zip at zlib's default level 6, which takes twice
    as long for files 0.6 % smaller: float columns barely compress past level 1, and this
    write is on the path of every ``trms run``.
    """
    with zipfile.ZipFile(
        path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True
    ) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)

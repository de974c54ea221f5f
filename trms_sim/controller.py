"""The plugin contract: what a controller is, what it may expose, and how it is found.

A plugin imports from this module alone::

    from trms_sim.controller import Controller, ControllerParams, NominalModel, TelemetryField

A controller is built from the nominal model (:class:`NominalModel`) and its validated
parameters; one that sets ``needs_design_model`` also gets the running plant's own model,
a :class:`DesignModel` (``make(..., design=...)``). Per control instant the loop calls
``step(t, y, r)`` with

* ``t``: time [s];
* ``y``: the measurement, labels :data:`MEASUREMENT_LABELS` (x1, x2 [rad], x3, x4 [rad/s],
  F1, F2 [N]);
* ``r``: the reference for (x1, x2) [rad];

and applies the returned u = (u1, u2) [N] as a zero-order hold until the next call. ``step``
returns a NEW (2,) float array that the caller owns: the loop stores it and may keep it, so a
controller must not hand out (or later write into) one of its own buffers.

``telemetry()`` returns the flat names of :attr:`Controller.telemetry_fields` to floats,
describing the last step; the keys are exactly the declared names, in that order, and fixed
after ``reset``. Two optional, runtime-checkable protocols expose typed views instead of
string keys: :class:`StateEstimator` (x̂ and d̂) and :class:`Predictive` (the last step's
plan, a :class:`Prediction`). Controllers never log, never read the plant's truth, and never
import ``rerun``.

K controllers of one class can also be stepped together in lockstep (one physics model, K
plants): :meth:`Controller.batched` turns K per-plant instances into a :class:`ControllerBatch`
whose ``step_batch(t, Y, R)`` takes the K measurements (K, 6) and references (K, 2) and returns
the K inputs (K, 2), each member keeping its own internal state. The default batch loops over
its members' ``step``, so every controller can be batched; a controller may override
``batched`` with a vectorised batch (the ESO/DOB-MPC, the LQI and the IMPC do).

Controllers are found by the entry-point group :data:`ENTRY_POINT_GROUP`. A third-party
package adds to its ``pyproject.toml``::

    [project.entry-points."trms_sim.controllers"]
    my_ctrl = "my_package.module:MyController"

and a controller defined in a running process (a notebook) is added with :func:`register`;
:func:`registry`, :func:`make` and the experiment configs see both.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any, ClassVar, Generic, Literal, Protocol, TypeVar, cast, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from trms_sim.errors import BadInputError
from trms_sim.model import NominalModel
from trms_sim.symbols import MEASUREMENT_LABELS

__all__ = [
    "ENTRY_POINT_GROUP",
    "MEASUREMENT_LABELS",
    "NominalModel",
    "ControllerParams",
    "DesignModel",
    "Controller",
    "ControllerBatch",
    "BatchMatrix",
    "batch_dot",
    "ControllerError",
    "UnknownControllerError",
    "TelemetryField",
    "StateEstimator",
    "Prediction",
    "Predictive",
    "registry",
    "register",
    "unregister",
    "make",
    "describe_params",
]

ENTRY_POINT_GROUP = "trms_sim.controllers"
"""The Python entry-point group that controllers register under."""


class ControllerError(BadInputError, ValueError):
    """A controller could not be built: bad parameters or a failed design check."""


class UnknownControllerError(ControllerError, KeyError):
    """No controller is registered under the requested key."""

    def __str__(self) -> str:
        return str(self.args[0])


class ControllerParams(BaseModel):
    """Base of every controller's parameter schema: unknown keys are rejected.

    Each field must carry a ``description`` with its unit (``[...]``, or ``(no unit)``); the
    registry conformance test checks it for every registered controller.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


@dataclass(frozen=True)
class TelemetryField:
    """One signal a controller reports per step through ``telemetry()``.

    Attributes:
        name: the flat key, e.g. ``"x_hat/x1"``; ``/`` groups related signals.
        unit: its SI unit (``"rad"``, ``"rad/s²"``, ``"N"``), ``"1"`` for a count or a flag.
        description: what it is, in a sentence.
        dtype: what its values are: ``"float64"`` (the default), ``"int64"`` for a count or
            a status code, ``"bool"`` for a flag (0 or 1). The run keeps every value as a
            float (NaN where there is none); the exported tables restore this type
            (:mod:`trms_sim.export`), so a count stays an integer in Parquet and CSV.
    """

    name: str
    unit: str
    description: str
    dtype: Literal["float64", "int64", "bool"] = "float64"


@runtime_checkable
class DesignModel(Protocol):
    """A designer's copy of the running plant's own model (not the live plant's state).

    What a controller that sets :attr:`Controller.needs_design_model` receives as ``design``:
    the experiment builds it from the plant's model file, timestep and rig settings
    (:class:`trms_sim.design.PlantDesign`), without the plant's mismatch, disturbances or
    sensor noise. Its state is the plant's (``x1..x4`` and, on a rig with rotor dynamics,
    ``omega1``, ``omega2``); its input is the plant's input in the plant's own units.
    """

    @property
    def state_labels(self) -> tuple[str, ...]:
        """The state's names, in order (``x1..x4`` first)."""
        ...

    @property
    def measurement_labels(self) -> tuple[str, ...]:
        """What ``step``'s ``y`` holds, in order (``x1``, ``x2`` the angle encoders)."""
        ...

    @property
    def u_min(self) -> np.ndarray:
        """The plant's lower input bounds (u1, u2), in its input units."""
        ...

    @property
    def u_max(self) -> np.ndarray:
        """The plant's upper input bounds (u1, u2), in its input units."""
        ...

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return the continuous-time ẋ = f(x, u) of the plant's model."""
        ...

    def trim(self, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return a steady state (x*, u*) holding the angles (x1, x2) [rad]: f(x*, u*) = 0."""
        ...

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the continuous-time Jacobians (A, B) of :meth:`dynamics` at (x, u)."""
        ...


P = TypeVar("P", bound=ControllerParams)


class Controller(ABC, Generic[P]):
    """Base class of all controllers, generic in their parameter model ``P``.

    Subclasses set ``Params`` to their :class:`ControllerParams` schema (the class ``P``),
    ``key`` to their registry key, ``telemetry_fields`` to what ``telemetry()`` returns, and
    implement :meth:`reset`, :meth:`step` and :meth:`telemetry`. ``self.params`` is typed
    ``P``: ``class MyController(Controller[MyParams])``.

    Args:
        nominal: the design model, discretised at the control period.
        params: a ``Params`` instance, a mapping of parameters, or None for the defaults.

    Raises:
        ControllerError: for unknown or ill-typed parameters, listing the valid ones.
    """

    Params: ClassVar[type[ControllerParams]] = ControllerParams
    key: ClassVar[str] = ""
    telemetry_fields: ClassVar[tuple[TelemetryField, ...]] = ()
    needs_design_model: ClassVar[bool] = False
    """True for a controller designed on the running plant's own model: :func:`make` then
    passes its ``design`` (a :class:`DesignModel`, or None) as the keyword ``design``."""

    def __init__(
        self, nominal: NominalModel, params: ControllerParams | Mapping[str, Any] | None = None
    ) -> None:
        self.nominal = nominal
        self.params: P = cast(P, self.validate_params(params))

    @classmethod
    def validate_params(
        cls, params: ControllerParams | Mapping[str, Any] | None
    ) -> ControllerParams:
        """Return validated parameters; unknown or ill-typed keys raise ControllerError."""
        if isinstance(params, cls.Params):
            return params
        try:
            return cls.Params(**dict(params or {}))
        except ValidationError as exc:
            valid = ", ".join(cls.Params.model_fields)
            problems = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or '<params>'}: {e['msg']}"
                for e in exc.errors()
            )
            raise ControllerError(
                f"{cls.key or cls.__name__}: {problems} (valid parameters: {valid})"
            ) from None

    @property
    def update_period_s(self) -> float | None:
        """The controller's own update period [s] when it is slower than the loop's calls.

        None (the default): it computes a new input at every call. A controller that updates
        every k-th call and holds its input in between returns k times the loop's period: the
        run's compute deadline is then that period (``deadline_misses`` in the metrics).
        """
        return None

    @classmethod
    def telemetry_names(cls) -> list[str]:
        """Return the declared telemetry keys, in order."""
        return [f.name for f in cls.telemetry_fields]

    @abstractmethod
    def reset(self, y0: np.ndarray | None = None) -> None:
        """Start again; ``y0`` is the first measurement, when the controller wants one."""

    @abstractmethod
    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u = (u1, u2) [N] for time t [s], measurement y and reference r [rad].

        The result is a NEW (2,) float array owned by the caller: the controller keeps no
        reference to it and never writes into it later.
        """

    @abstractmethod
    def telemetry(self) -> Mapping[str, float]:
        """Return the last step's signals: exactly the names of ``telemetry_fields``, in order."""

    @classmethod
    def batched(cls, members: Sequence[Controller[Any]]) -> ControllerBatch:
        """Return a batch stepping ``members`` (K instances of this class) in lockstep.

        The default, :class:`ControllerBatch`, loops over the members' own ``step``; a
        subclass may return a vectorised batch instead, with the same results per member.
        The members are reset by the batch's :meth:`ControllerBatch.reset`; afterwards a
        vectorised batch may keep the state in its own arrays, so drive them through the
        batch only.

        A vectorised batch reads its members' design and reset state only, so where
        :meth:`shares_in_batch` says so one instance may stand for several members built
        with the same model and parameters (one design instead of K); the looping default
        needs K distinct instances.
        """
        return ControllerBatch(members)

    def shares_in_batch(self) -> bool:
        """Return True when this instance may stand for several members of a batch.

        False by default; a controller whose batch is vectorised for its configuration says
        True.
        """
        return False


class ControllerBatch:
    """K controllers stepped together: K independent internal states, one call per instant.

    The default implementation keeps the K per-plant instances (``members``) and loops over
    them, so every controller can be batched. A vectorised subclass (built by the
    controller's :meth:`Controller.batched`) holds the K states in arrays and computes all
    rows at once, with the per-member results of the loop (to rounding).

    A member whose ``step`` raises ends alone: its row of ``step_batch`` is NaN, the
    exception (its traceback attached) is kept in :attr:`errors`, and the member is retired.
    The caller retires a member whose plant ended (:meth:`retire`); a retired member is not
    stepped again (a vectorised batch may still compute its row; it is ignored).

    Args:
        members: K >= 1 controllers of one class.

    Attributes:
        members: the per-plant controllers.
        K: the number of members.
        telemetry_fields: the members' declared telemetry.
        errors: per member, the exception its ``step`` raised, or None.
        active: per member, False once it is retired.
    """

    def __init__(self, members: Sequence[Controller[Any]]) -> None:
        self.members = list(members)
        if not self.members:
            raise ControllerError("a controller batch needs at least one member")
        kinds = {type(c) for c in self.members}
        if len(kinds) != 1:
            names = ", ".join(sorted(k.__name__ for k in kinds))
            raise ControllerError(f"a controller batch holds one class, got {names}")
        self.K = len(self.members)
        if type(self) is ControllerBatch and len({id(c) for c in self.members}) < self.K:
            raise ControllerError("a looping controller batch needs K distinct instances")
        first = self.members[0]
        fields: tuple[TelemetryField, ...] = tuple(getattr(first, "telemetry_fields", ()))
        self.telemetry_fields = fields
        self.errors: list[BaseException | None] = [None] * self.K
        self.active = np.ones(self.K, dtype=bool)
        self._estimator = isinstance(first, StateEstimator)
        self._has_d_hat = False

    def reset(self, Y0: np.ndarray) -> None:
        """Reset every member with its first measurement, row i of ``Y0`` (K, 6)."""
        self.errors = [None] * self.K
        self.active[:] = True
        for c, y0 in zip(self.members, np.asarray(Y0, dtype=float), strict=True):
            c.reset(y0)
        self._has_d_hat = self._estimator and getattr(self.members[0], "d_hat", None) is not None

    def retire(self, i: int) -> None:
        """Stop stepping member ``i`` (its plant ended)."""
        self.active[i] = False

    def step_batch(self, t: float, Y: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Return the K inputs U (K, 2) [N] for time t [s], measurements Y (K, 6), refs R (K, 2).

        Row i is member i's ``step(t, Y[i], R[i])``; NaN for a retired member or one whose
        step raised (it is then retired, its exception in :attr:`errors`). A new array.
        """
        U = np.full((self.K, 2), np.nan)
        for i in np.flatnonzero(self.active).tolist():
            try:
                U[i] = self.members[i].step(t, Y[i], R[i])
            except Exception as exc:  # one member's bug must not stop the others
                self.fail(i, exc)
        return U

    def fail(self, i: int, exc: BaseException) -> None:
        """Record that member ``i`` raised ``exc`` and retire it."""
        self.errors[i] = exc
        self.active[i] = False

    def record_telemetry(self, out: np.ndarray) -> None:
        """Write the last step's telemetry into ``out`` (K, F), column f the f-th declared field.

        NaN in the rows of retired members. The default writes :meth:`telemetry_batch`'s
        arrays; a vectorised batch may write its own straight in (the runner's record row).
        """
        tel = self.telemetry_batch()
        for f, field in enumerate(self.telemetry_fields):
            out[:, f] = tel[field.name]

    def telemetry_batch(self) -> dict[str, np.ndarray]:
        """Return the last step's telemetry: each declared name to its K values, shape (K,).

        NaN in the rows of retired members.
        """
        names = [f.name for f in self.telemetry_fields]
        out = {k: np.full(self.K, np.nan) for k in names}
        for i in np.flatnonzero(self.active).tolist():
            tel = self.members[i].telemetry()
            for k in names:
                out[k][i] = tel[k]
        return out

    @property
    def x_hat_batch(self) -> np.ndarray | None:
        """The state estimates the last step used, (K, 4) [rad, rad/s]; None if none is made."""
        return self._gather("x_hat", 4) if self._estimator else None

    @property
    def d_hat_batch(self) -> np.ndarray | None:
        """The disturbance estimates the last step used, (K, 2) [rad/s²]; None if none is made."""
        return self._gather("d_hat", 2) if self._has_d_hat else None

    def _gather(self, name: str, width: int) -> np.ndarray:
        """Return the active members' ``name`` as rows (K, width), NaN elsewhere."""
        out = np.full((self.K, width), np.nan)
        for i in np.flatnonzero(self.active).tolist():
            v = getattr(self.members[i], name)
            if v is not None:
                out[i] = v
        return out


class BatchMatrix:
    """K matrices applied to K vectors at once, each product as a member computes it alone.

    For a vectorised :class:`ControllerBatch` whose members may have different gains (a tune
    varies them): :meth:`apply` returns row i = A_i @ X[i], :meth:`apply_left` row i =
    X[i] @ A_i. Both are numpy's stacked ``matmul``, which runs one BLAS matrix-vector
    product per row: the same call, so the same floats, as ``A_i @ x`` on one member (a
    single matrix product X @ Aᵀ would sum in another order). One shared matrix when all K
    are equal.

    Args:
        matrices: K arrays of one shape (rows, cols).
    """

    def __init__(self, matrices: Sequence[np.ndarray]) -> None:
        mats = [np.asarray(a, dtype=float) for a in matrices]
        first = mats[0]
        self.shared = all(a.shape == first.shape and np.array_equal(a, first) for a in mats)
        self.matrix: np.ndarray = np.ascontiguousarray(first if self.shared else np.stack(mats))

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Return row i = A_i @ X[i], shape (K, rows), for X of shape (K, cols)."""
        out: np.ndarray = np.matmul(self.matrix, X[:, :, None])[:, :, 0]
        return out

    def apply_left(self, X: np.ndarray) -> np.ndarray:
        """Return row i = X[i] @ A_i, shape (K, cols), for X of shape (K, rows)."""
        out: np.ndarray = np.matmul(X[:, None, :], self.matrix)[:, 0, :]
        return out


def batch_dot(X: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Return row i = X[i] @ Z[i], shape (K,): one BLAS dot per row, as on one member."""
    out: np.ndarray = np.matmul(X[:, None, :], Z[:, :, None])[:, 0, 0]
    return out


@runtime_checkable
class StateEstimator(Protocol):
    """A controller that works from an estimate of the state (and maybe of the disturbance).

    Both describe the estimate the law used at the last ``step`` (after ``reset``: the initial
    estimate), as new arrays the caller owns.
    """

    @property
    def x_hat(self) -> np.ndarray:
        """The state estimate (x1, x2 [rad], x3, x4 [rad/s]), shape (n,)."""
        ...

    @property
    def d_hat(self) -> np.ndarray | None:
        """The lumped-disturbance estimate (d1, d2) [rad/s²], shape (n_d,), or None."""
        ...


@dataclass(frozen=True)
class Prediction:
    """A predictive controller's plan at its last step, made at time t_k.

    Attributes:
        t_s: t_k, the time of the step that made the plan [s].
        Ts: the prediction model's sampling time [s].
        u: predicted inputs u_k … u_{k+N−1}, absolute (not increments), shape (N, 2) [N];
            u[i] is held over [t_k + i Ts, t_k + (i+1) Ts).
        y: predicted outputs (x1, x2) at t_k + (i+1) Ts, i = 0 … N−1, shape (N, 2) [rad]:
            the response to ``u`` (y[0] is the first output the plan can move).
        cost: the optimal value of the controller's QP/LQ cost at this plan (its own
            weights and constant terms) [1].
        active_bounds: for a constrained plan, which input bounds hold with equality,
            shape (N, 2): +1 upper, −1 lower, 0 none; None when the law has no constraints.
    """

    t_s: float
    Ts: float
    u: np.ndarray
    y: np.ndarray
    cost: float
    active_bounds: np.ndarray | None = None

    @property
    def horizon_steps(self) -> int:
        """N, the number of predicted steps."""
        return int(self.u.shape[0])

    @property
    def input_times_s(self) -> np.ndarray:
        """Start of each predicted input's hold, t_k + i Ts, shape (N,) [s]."""
        return self.t_s + self.Ts * np.arange(self.horizon_steps)

    @property
    def output_times_s(self) -> np.ndarray:
        """Time of each predicted output, t_k + (i+1) Ts, shape (N,) [s]."""
        return self.t_s + self.Ts * np.arange(1, self.horizon_steps + 1)


@runtime_checkable
class Predictive(Protocol):
    """A controller that plans over a horizon and can show its last plan."""

    @property
    def horizon_steps(self) -> int:
        """N, the prediction horizon [control periods]."""
        ...

    def prediction(self) -> Prediction | None:
        """Return the last step's plan (computed on demand, off the control deadline).

        None before the first step after ``reset``, or when the last step produced no plan
        (its data were rejected).
        """
        ...


# ---------------------------------------------------------------------------- registry

_IN_PROCESS: dict[str, type[Controller[Any]]] = {}


def _check_class(key: str, cls: object, origin: str) -> type[Controller[Any]]:
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise ControllerError(f"{origin} {key!r} is not a Controller subclass")
    return cls


_INSTALLED: dict[str, type[Controller[Any]]] = {}


@cache
def registry() -> dict[str, type[Controller[Any]]]:
    """Return every registered controller class by key, sorted by key.

    Installed entry points of :data:`ENTRY_POINT_GROUP` and in-process :func:`register`
    calls together (an in-process registration shadows an installed key only when asked
    to). The result is cached; :func:`register` and :func:`unregister` refresh it, and
    ``registry.cache_clear()`` rescans the entry points (after installing a plugin into a
    running interpreter). Treat the dict as read-only: add controllers with :func:`register`.

    Raises:
        ControllerError: naming an entry point that fails to load or is not a Controller.
    """
    found: dict[str, type[Controller[Any]]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = ep.load()
        except Exception as exc:  # a broken plugin must say which one it is
            raise ControllerError(
                f"controller entry point {ep.name!r} ({ep.value}) failed to load: {exc}"
            ) from exc
        found[ep.name] = _check_class(ep.name, cls, f"entry point ({ep.value})")
    _INSTALLED.clear()
    _INSTALLED.update(found)
    found.update(_IN_PROCESS)
    return dict(sorted(found.items()))


def register(key: str, cls: type[Controller[Any]], *, replace: bool = False) -> None:
    """Register a controller class defined in this process (a notebook, a script) as ``key``.

    :func:`registry`, :func:`make` and the experiment configs (``type = key``) then see it,
    in this process only: sweep workers in other processes do not (install a package with an
    entry point for those). Registering a key again in-process replaces the earlier class
    (re-running a notebook cell); shadowing an installed entry point needs ``replace=True``.

    Raises:
        ControllerError: for a bad key, a class that is not a Controller, or a key taken by
            an installed entry point without ``replace``.
    """
    if not (isinstance(key, str) and key.isidentifier()):
        raise ControllerError(f"controller key must be an identifier, got {key!r}")
    checked = _check_class(key, cls, "class registered as")
    registry()  # scans the entry points, if not yet done
    if not replace and key in _INSTALLED and key not in _IN_PROCESS:
        installed = _INSTALLED[key]
        raise ControllerError(
            f"controller key {key!r} is taken by the installed "
            f"{installed.__module__}.{installed.__qualname__}; pass replace=True to shadow it"
        )
    _IN_PROCESS[key] = checked
    registry.cache_clear()


def unregister(key: str) -> None:
    """Remove an in-process registration (installed entry points stay).

    Raises:
        UnknownControllerError: if ``key`` was not registered in-process.
    """
    if key not in _IN_PROCESS:
        raise UnknownControllerError(f"no controller registered in-process as {key!r}")
    del _IN_PROCESS[key]
    registry.cache_clear()


def make(
    key: str,
    nominal: NominalModel,
    params: ControllerParams | Mapping[str, Any] | None = None,
    *,
    design: DesignModel | None = None,
) -> Controller[Any]:
    """Build the controller registered as ``key`` from the nominal model and its parameters.

    ``design`` (the running plant's own model) goes to a controller that declares
    :attr:`Controller.needs_design_model`, and to no other: the others are built exactly as
    without it.

    Raises:
        UnknownControllerError: listing the available keys.
        ControllerError: for invalid parameters, listing the valid ones.
    """
    reg = registry()
    if key not in reg:
        raise UnknownControllerError(
            f"unknown controller {key!r}; available: {', '.join(reg) or '(none installed)'}"
        )
    cls = reg[key]
    if cls.needs_design_model:
        # The class's constructor takes the keyword (checked by the registry's conformance test).
        return cls(nominal, params, design=design)  # type: ignore[call-arg]
    return cls(nominal, params)


def describe_params(cls: type[Controller[Any]]) -> list[tuple[str, str, str]]:
    """Return (name, default, description) for each parameter of a controller class."""
    rows = []
    for name, fld in cls.Params.model_fields.items():
        default = fld.get_default(call_default_factory=True)
        rows.append((name, repr(default), fld.description or ""))
    return rows

"""The controller protocol and the entry-point registry.

A controller is built from the nominal model (:class:`trms_sim.model.NominalModel`) and its
validated parameters. Per control instant the loop calls ``step(t, y, r)`` with

* ``t``: time [s];
* ``y``: the measurement, labels :data:`trms_sim.plant.MEASUREMENT_LABELS`
  (x1, x2 [rad], x3, x4 [rad/s], F1, F2 [N]);
* ``r``: the reference for (x1, x2) [rad];

and applies the returned u = (u1, u2) [N] as a zero-order hold until the next call.
``telemetry()`` returns flat names to floats for logging; the keys are fixed after ``reset``.
Controllers never log, never read the plant's truth, and never import ``rerun``.

Registration is by the entry-point group ``trms_sim.controllers``. A third-party package adds
to its ``pyproject.toml``::

    [project.entry-points."trms_sim.controllers"]
    my_ctrl = "my_package.module:MyController"
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from functools import cache
from importlib.metadata import entry_points
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from trms_sim.model import NominalModel

__all__ = [
    "ENTRY_POINT_GROUP",
    "ControllerParams",
    "Controller",
    "ControllerError",
    "UnknownControllerError",
    "registry",
    "make",
    "describe_params",
]

ENTRY_POINT_GROUP = "trms_sim.controllers"
"""The Python entry-point group that controllers register under."""


class ControllerError(ValueError):
    """A controller could not be built: bad parameters or a failed design check."""


class UnknownControllerError(ControllerError, KeyError):
    """No controller is registered under the requested key."""

    def __str__(self) -> str:
        return str(self.args[0])


class ControllerParams(BaseModel):
    """Base of every controller's parameter schema: unknown keys are rejected.

    Each field must carry a ``description`` with its unit; a test checks it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class Controller(ABC):
    """Base class of all controllers.

    Subclasses set ``Params`` to their :class:`ControllerParams` schema and implement
    :meth:`reset`, :meth:`step` and :meth:`telemetry`.

    Args:
        nominal: the design model, discretised at the control period.
        params: a ``Params`` instance, a mapping of parameters, or None for the defaults.
    """

    Params: ClassVar[type[ControllerParams]] = ControllerParams
    key: ClassVar[str] = ""

    def __init__(
        self, nominal: NominalModel, params: ControllerParams | Mapping[str, Any] | None = None
    ) -> None:
        self.nominal = nominal
        self.params = self.validate_params(params)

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

    @abstractmethod
    def reset(self, y0: np.ndarray | None = None) -> None:
        """Start again; ``y0`` is the first measurement, when the controller wants one."""

    @abstractmethod
    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return the input u = (u1, u2) [N] for time t [s], measurement y and reference r."""

    @abstractmethod
    def telemetry(self) -> Mapping[str, float]:
        """Return flat names to floats describing the last step (``x_hat/x1``, ``d_hat/d1``...)."""


@cache
def registry() -> dict[str, type[Controller]]:
    """Return every controller registered under :data:`ENTRY_POINT_GROUP`, by key."""
    found: dict[str, type[Controller]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = ep.load()
        except Exception as exc:  # a broken plugin must say which one it is
            raise ControllerError(
                f"controller entry point {ep.name!r} ({ep.value}) failed to load: {exc}"
            ) from exc
        if not (isinstance(cls, type) and issubclass(cls, Controller)):
            raise ControllerError(f"entry point {ep.name!r} ({ep.value}) is not a Controller")
        found[ep.name] = cls
    return dict(sorted(found.items()))


def make(
    key: str, nominal: NominalModel, params: ControllerParams | Mapping[str, Any] | None = None
) -> Controller:
    """Build the controller registered as ``key`` from the nominal model and its parameters.

    Raises:
        UnknownControllerError: listing the available keys.
        ControllerError: for invalid parameters, listing the valid ones.
    """
    reg = registry()
    if key not in reg:
        raise UnknownControllerError(
            f"unknown controller {key!r}; available: {', '.join(reg) or '(none installed)'}"
        )
    return reg[key](nominal, params)


def describe_params(cls: type[Controller]) -> list[tuple[str, str, str]]:
    """Return (name, default, description) for each parameter of a controller class."""
    rows = []
    for name, fld in cls.Params.model_fields.items():
        default = fld.get_default(call_default_factory=True)
        rows.append((name, repr(default), fld.description or ""))
    return rows

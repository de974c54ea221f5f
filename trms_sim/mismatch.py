"""Plant-only scale factors (``[plant.mismatch]``), and their application to a compiled model.

The controllers keep Table 1; the plant's MjModel is scaled, so that the plant can differ
from the controllers' nominal model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from trms_sim.mjcf import ModelError

__all__ = ["MISMATCH_FIELDS", "Mismatch", "mismatch_factors", "apply_mismatch"]

MISMATCH_FIELDS = (
    "body_mass", "body_inertia", "dof_armature", "dof_damping", "actuator_gainprm",
)  # fmt: skip
"""The ``MjModel`` fields :func:`apply_mismatch` scales: the only ones two plants of one model
file and timestep differ in (a lockstep batch expands exactly these per plant)."""


def mismatch_factors(value: float | Sequence[float], name: str) -> np.ndarray:
    """Return a factor, or a pair of them, as a 2-vector, one per hinge or rotor.

    Raises:
        ModelError: a factor is not finite and > 0.
    """
    arr = np.broadcast_to(np.asarray(value, dtype=float), (2,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ModelError(f"mismatch factor {name} must be finite and > 0, got {value}")
    return arr


@dataclass(frozen=True)
class Mismatch:
    """Plant-only scale factors, so the plant can differ from the controllers' nominal model.

    A factor of 1 leaves the plant at Table 1. Each must be > 0.

    Attributes:
        mass: scales the beam mass M (and its inertia).
        inertia: scales the joint armature J of both hinges (or per hinge, a pair).
        damping: scales b1 and b2 (or per hinge, a pair).
        thrust_gain: scales the force each rotor delivers per unit command (or a pair).
    """

    mass: float = 1.0
    inertia: float | tuple[float, float] = 1.0
    damping: float | tuple[float, float] = 1.0
    thrust_gain: float | tuple[float, float] = 1.0

    def __post_init__(self) -> None:
        mismatch_factors(self.mass, "mass")
        mismatch_factors(self.inertia, "inertia")
        mismatch_factors(self.damping, "damping")
        mismatch_factors(self.thrust_gain, "thrust_gain")


def apply_mismatch(
    m: mujoco.MjModel, mm: Mismatch, dof_adr: np.ndarray, actuator_ids: Sequence[int]
) -> None:
    """Scale the compiled model ``m`` in place by the factors ``mm``.

    Args:
        m: the plant's MjModel, as loaded.
        mm: the factors.
        dof_adr: the dof addresses of the (x1, x2) hinges.
        actuator_ids: the ids of the (u1, u2) actuators.
    """
    beam = m.body("beam").id
    m.body_mass[beam] *= float(mm.mass)
    m.body_inertia[beam] *= float(mm.mass)
    m.dof_armature[dof_adr] *= mismatch_factors(mm.inertia, "inertia")
    m.dof_damping[dof_adr] *= mismatch_factors(mm.damping, "damping")
    # Scaling the motor gain (not the gear) makes the thrust sensor read the real force.
    m.actuator_gainprm[actuator_ids, 0] *= mismatch_factors(mm.thrust_gain, "thrust_gain")

"""The envs' constraint report (safe-control-gym's ``info`` keys) and their state limits.

One implementation for :class:`~trms_sim.envs.TRMSEnv` (one copy: arrays of shape (2,) and
(4,)) and :class:`~trms_sim.envs.TRMSVectorEnv` (K copies: (K, 2) and (K, 4)), so that the
two report the same numbers by construction.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trms_sim.engine import DivergenceLimits

__all__ = ["CONSTRAINT_LABELS", "constraint_report", "limit_vector"]

CONSTRAINT_LABELS = (
    "u1 - u1_max",
    "u1_min - u1",
    "u2 - u2_max",
    "u2_min - u2",
    "|x1| - max_abs_x1",
    "|x2| - max_abs_x2",
    "|x3| - max_abs_rate",
    "|x4| - max_abs_rate",
)
"""``info["constraint_values"]``, each g ≤ 0 when it holds: the action against the actuators'
bounds (> 0: the plant clips it, the input saturates) and the state of the step's end against
the run's divergence limits (> 0: the episode terminates)."""


def limit_vector(limits: DivergenceLimits) -> np.ndarray:
    """Return the bounds on (|x1|, |x2|, |x3|, |x4|) [rad, rad, rad/s, rad/s] of ``limits``."""
    rate = limits.max_abs_rate_rad_s
    return np.array([limits.max_abs_x1_rad, limits.max_abs_x2_rad, rate, rate])


def constraint_report(
    u: np.ndarray, x: np.ndarray, low: np.ndarray, high: np.ndarray, lim: np.ndarray
) -> dict[str, Any]:
    """Return a step's constraint report (safe-control-gym's keys); g ≤ 0 holds.

    Args:
        u: the actions as given (before the plant clips them), (..., 2), the plant's input
            unit (N, or V on a voltage-driven rig).
        x: the state (x1, x2, x3, x4) [rad, rad/s] the step ends in, (..., 4).
        low: the actuators' lower bounds (2,), the unit of ``u``.
        high: their upper bounds (2,).
        lim: :func:`limit_vector` of the divergence limits (4,).

    Returns:
        ``constraint_values`` (..., 8) in :data:`CONSTRAINT_LABELS` order,
        ``constraint_violation`` (1 when any is > 0 or not finite; an int for one copy, an
        int array for K) and ``input_saturated`` (..., 2).
    """
    g = np.empty((*np.shape(x)[:-1], len(CONSTRAINT_LABELS)))
    g[..., 0:4:2] = u - high
    g[..., 1:4:2] = low - u
    g[..., 4:] = np.abs(x) - lim
    violated = (g > 0).any(-1) | ~np.isfinite(g).all(-1)  # methods: cheaper per call
    saturated = (g[..., 0:4:2] > 0) | (g[..., 1:4:2] > 0)
    return {
        "constraint_values": g,
        "constraint_violation": int(violated) if g.ndim == 1 else violated.astype(int),
        "input_saturated": saturated,
    }

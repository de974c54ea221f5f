"""The Gymnasium environment's reward: normalised tracking error, effort and input rate.

Every term is normalised to [0, 1] and the weights are relative, so one env step's reward
lies in [−1, 0] whatever the weights; the worst case, −1 per step, is what an episode that
ends in divergence is charged for each step it did not run, so that crashing early never
returns more than staying up (docs/integrations.md, "Reward").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["TrackingReward"]


@dataclass(frozen=True)
class TrackingReward:
    """The reward of one env step, from the physics steps of its control period.

    Per physics step i of the period (the state it ends in, the input as applied):

        c_i = q1 min(1, (e1/E1)²) + q2 min(1, (e2/E2)²) + ρ1 (a1/ā1)² + ρ2 (a2/ā2)²

    with e = x − r the angle errors [rad] and ā the largest |input| the actuators deliver;
    per env step, with Δu the change of the (clipped) action from the previous step and s the
    action range,

        reward = −[ mean_i c_i + κ1 (Δu1/s1)² + κ2 (Δu2/s2)² ] / (q1 + q2 + ρ1 + ρ2 + κ1 + κ2).

    Attributes:
        error_scale_rad: (E1, E2) [rad], the errors the tracking terms saturate at.
        tracking_weights: (q1, q2); effort_weights: (ρ1, ρ2); rate_weights: (κ1, κ2).
        u_low, u_high: the action bounds (the actuators' ctrlrange) [N, or V on the rig].
    """

    error_scale_rad: tuple[float, float]
    tracking_weights: tuple[float, float]
    effort_weights: tuple[float, float]
    rate_weights: tuple[float, float]
    u_low: tuple[float, float]
    u_high: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("error_scale_rad", "tracking_weights", "effort_weights", "rate_weights"):
            w = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (2,))
            positive = name == "error_scale_rad"
            ok = np.all(np.isfinite(w)) and np.all(w > 0 if positive else w >= 0)
            if not ok:
                kind = "> 0" if positive else ">= 0"
                given = getattr(self, name)
                raise ValueError(f"{name} must be two finite numbers {kind}, got {given!r}")
            object.__setattr__(self, name, (float(w[0]), float(w[1])))
        if self.total_weight <= 0:
            raise ValueError("the reward's weights are all zero: give at least one > 0")

    @property
    def total_weight(self) -> float:
        """The sum of all weights: the normaliser that puts a step's reward in [−1, 0]."""
        return sum((*self.tracking_weights, *self.effort_weights, *self.rate_weights))

    @property
    def worst_step_reward(self) -> float:
        """The least reward one env step can get: −1."""
        return -1.0

    def physics_terms(self) -> tuple[float, ...]:
        """Return (q1/E1², q2/E2², ρ1/ā1², ρ2/ā2²) ready for the per-physics-step sum."""
        e1, e2 = self.error_scale_rad
        (q1, q2), (p1, p2) = self.tracking_weights, self.effort_weights
        a1, a2 = (max(abs(lo), abs(hi)) for lo, hi in zip(self.u_low, self.u_high, strict=True))
        return (1.0 / (e1 * e1), 1.0 / (e2 * e2), q1, q2, p1 / (a1 * a1), p2 / (a2 * a2))

    def physics_cost(self, e: Sequence[float], a: Sequence[float]) -> float:
        """Return c_i of one physics step: errors ``e`` [rad], applied inputs ``a``."""
        i1, i2, q1, q2, p1, p2 = self.physics_terms()
        # min(1.0, nan) is 1.0: a state MuJoCo lost counts as the largest error.
        return (
            q1 * min(1.0, e[0] * e[0] * i1)
            + q2 * min(1.0, e[1] * e[1] * i2)
            + p1 * a[0] * a[0]
            + p2 * a[1] * a[1]
        )

    def rate_cost(self, du: Sequence[float] | np.ndarray) -> Any:
        """Return the rate term κ1 (Δu1/s1)² + κ2 (Δu2/s2)² of a change ``du`` of the action."""
        k1, k2 = self.rate_weights
        s1, s2 = (hi - lo for lo, hi in zip(self.u_low, self.u_high, strict=True))
        # Squares as products, not ``** 2``: Python's float power is libm's pow, which can
        # differ from the product in the last bit, and the vector env's arrays multiply.
        d1, d2 = du[0] / s1, du[1] / s2
        return k1 * (d1 * d1) + k2 * (d2 * d2)

    def step_reward(self, mean_physics_cost: float, du: Sequence[float]) -> float:
        """Return one env step's reward in [−1, 0] from its mean c_i and its action change."""
        return float(-(mean_physics_cost + self.rate_cost(du)) / self.total_weight)

    def step_rewards(self, mean_physics_cost: np.ndarray, du: np.ndarray) -> np.ndarray:
        """Return :meth:`step_reward` of K env steps, (K,), from (K,) costs and (K, 2) changes.

        The same floating-point operations in the same order: bit for bit the scalar's.
        """
        d = np.asarray(du, dtype=float)
        out: np.ndarray = -(mean_physics_cost + self.rate_cost(d.T)) / self.total_weight
        return out

    def episode_rewards(
        self,
        x12: np.ndarray,
        r: np.ndarray,
        u_applied: np.ndarray,
        actions: np.ndarray,
        period: int,
    ) -> np.ndarray:
        """Return the reward of every env step of an episode, vectorised (no termination).

        Args:
            x12: the angles at the end of each physics step, (n, 2) [rad].
            r: the references at the same instants, (n, 2) [rad].
            u_applied: the inputs applied over each physics step, (n, 2).
            actions: the clipped action of each env step, (ceil(n / period), 2).
            period: physics steps per env step.
        """
        i1, i2, q1, q2, p1, p2 = self.physics_terms()
        e = np.asarray(x12, dtype=float) - np.asarray(r, dtype=float)
        a = np.asarray(u_applied, dtype=float)
        with np.errstate(invalid="ignore"):
            c = (
                q1 * np.fmin(1.0, np.nan_to_num(e[:, 0] ** 2 * i1, nan=1.0))
                + q2 * np.fmin(1.0, np.nan_to_num(e[:, 1] ** 2 * i2, nan=1.0))
                + p1 * a[:, 0] ** 2
                + p2 * a[:, 1] ** 2
            )
        n = len(c)
        m = math.ceil(n / period)
        starts = np.arange(m) * period
        mean = np.add.reduceat(c, starts) / np.diff(np.append(starts, n))
        acts = np.asarray(actions, dtype=float)
        du = np.diff(acts, axis=0, prepend=np.zeros((1, 2)))
        (k1, k2), lo, hi = self.rate_weights, np.array(self.u_low), np.array(self.u_high)
        s = hi - lo
        rate = k1 * (du[:, 0] / s[0]) ** 2 + k2 * (du[:, 1] / s[1]) ** 2
        out: np.ndarray = -(mean + rate) / self.total_weight
        return out

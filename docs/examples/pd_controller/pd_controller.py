"""A PD controller with gravity feed-forward: a worked example of a third-party controller.

It registers under the entry-point group ``trms_sim.controllers`` (see pyproject.toml
beside this file) exactly as the built-in ``impc`` and ``dob_mpc`` do.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from controllers.base import Controller, ControllerParams


class PDParams(ControllerParams):
    """Parameters of :class:`PDController`."""

    natural_frequency_rad_s: float = Field(6.0, gt=0, description="closed-loop ω_n [rad/s]")
    damping_ratio: float = Field(0.9, gt=0, description="closed-loop ζ [-]")


class PDController(Controller):
    """u = inverse nominal input map of (ω_n² e − 2 ζ ω_n ẋ), plus gravity feed-forward on x2."""

    Params = PDParams
    key = "pd"

    def __init__(self, nominal, params=None) -> None:
        super().__init__(nominal, params)
        p = nominal.params
        self._b = np.array([nominal.B[2, 0], nominal.B[3, 1]])  # rad/s² per N
        self._g = p.M * p.g * p.l_c / p.I2  # gravity acceleration scale [rad/s²]
        self._u = np.zeros(2)
        self._tel = {"u_ff/u2": 0.0}

    def reset(self, y0=None) -> None:
        """Nothing to forget: the law is static."""
        self._u[:] = 0.0

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return the PD input [N] for measurement y and reference r [rad]."""
        wn, zeta = self.params.natural_frequency_rad_s, self.params.damping_ratio
        acc = wn * wn * (r - y[:2]) - 2.0 * zeta * wn * y[2:4]
        ff = self._g * math.cos(y[1])  # cancels gravity on x2
        u = np.array([acc[0] / self._b[0], (acc[1] + ff) / self._b[1]])
        np.clip(u, self.nominal.u_min, self.nominal.u_max, out=self._u)
        self._tel["u_ff/u2"] = ff / self._b[1]
        return self._u

    def telemetry(self) -> dict[str, float]:
        """Return the gravity feed-forward part of u2 [N]."""
        return self._tel

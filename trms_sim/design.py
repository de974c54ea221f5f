"""`PlantDesign`: a controller designer's copy of the running plant's model.

A controller that is designed on the plant's own model (``lqi``; see
:class:`trms_sim.controller.DesignModel`, the protocol it is typed against) gets one of these
from the experiment: the same MJCF file, physics timestep and ``[plant.rig]`` settings as the
running plant, loaded into a private :class:`~trms_sim.plant.Plant` that is never stepped. It
carries what a designer knows of the plant, not the plant itself:

* no ``[plant.mismatch]`` (the mismatch factors are how the real plant differs from its
  model), no disturbances, no sensor noise;
* no Coulomb friction (``frictionloss`` has no derivative, and a trim with it is a set, not a
  point: :meth:`Plant.linearize` leaves it out for the same reason) and no input delay.

Its state is the plant's: the paper's (x1, x2, x3, x4) and, on a rig with rotor dynamics, the
rotor speeds (ω1, ω2) (:data:`trms_sim.statespace.RIG_STATE_LABELS`). Its input is the plant's
input, in the plant's units (whatever ``Plant.step`` takes: thrust commands [N] on ``trms``;
on ``trms_rig`` whatever its input path takes), bounded by the plant's own clip limits.

Everything rig-specific is in :func:`_rig_hooks`: the one place to adapt when the rig's
internals change.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import scipy.optimize as sopt

from trms_sim.errors import TrmsError
from trms_sim.mjcf import ModelError
from trms_sim.plant import Plant
from trms_sim.rig_config import RigConfig
from trms_sim.statespace import RIG_STATE_LABELS
from trms_sim.symbols import MEASUREMENT_LABELS, STATE_LABELS

if TYPE_CHECKING:
    from trms_sim.config import Experiment

__all__ = ["TrimError", "PlantDesign", "design_model"]


class TrimError(TrmsError, ValueError):
    """No steady state of the design model holds the requested angles within the input bounds."""


_TRIM_TOL = 1e-12
"""A trial's residual at or below this ends the search [rad/s²]."""
_TRIM_ACCEPT = 1e-9
"""The largest residual accepted as a steady state [rad/s²]."""

_Apply = Callable[[mujoco.MjData, float, float], None]


def _rig_hooks(plant: Plant) -> tuple[list[int], _Apply | None]:
    """Return the rotor-speed dofs that are states, and the rig's input path (or None).

    The dofs are empty without rotor dynamics. The input path sets one instant's actuation
    from the plant's input: the rig's own (``Rig.apply``: the plant's input as the rig's
    software turns it into motor voltages, thrusts and drag torques) without its delay line;
    None on a model whose actuators take the input directly.
    """
    rig = plant.rig
    if rig is None:
        return [], None
    spin = [int(d) for d in rig.spin_dofs] if rig.dynamic else []
    return spin, rig.apply


class PlantDesign:
    """The running plant's model, for a designer: dynamics, trim, linearisation, bounds.

    Args:
        model: a shipped model name or an MJCF path (as ``plant.model``).
        timestep_s: the plant's physics timestep [s] (the model file's value when None).
        rig: the ``[plant.rig]`` settings, for a model with rotor hinges.

    Attributes:
        state_labels: the state's names: ``x1..x4`` and, with rotor dynamics, ``omega1``,
            ``omega2``.
        input_labels: ``("u1", "u2")``: the plant's input, in its own units.
        u_min, u_max: the plant's input bounds (what ``Plant.step`` clips to).
        measurement_labels: what the controller's ``y`` holds, in order.
        timestep_s: the plant's physics timestep [s].
    """

    input_labels = ("u1", "u2")

    def __init__(
        self,
        model: str | Path = "trms",
        *,
        timestep_s: float | None = None,
        rig: RigConfig | None = None,
    ) -> None:
        plant = Plant(model, timestep_s=timestep_s, rig=rig)
        self.path = plant.path
        self.timestep_s = plant.timestep
        self.u_min = plant.ctrl_low.copy()
        self.u_max = plant.ctrl_high.copy()
        self.measurement_labels: tuple[str, ...] = MEASUREMENT_LABELS
        self._spin, self._apply = _rig_hooks(plant)
        self.state_labels: tuple[str, ...] = RIG_STATE_LABELS if self._spin else tuple(STATE_LABELS)
        # A private copy without Coulomb friction: continuous-time ẋ from mj_forward.
        m = copy.deepcopy(plant.model)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
        self._m, self._d = m, mujoco.MjData(m)
        self._plant = plant  # keeps the rig object that `_apply` belongs to alive
        self._qpos, self._dofs = plant.qpos_adr.copy(), plant.dof_adr.copy()
        self._acts = np.asarray(plant.actuator_ids)

    @property
    def n_x(self) -> int:
        """Number of states (4, or 6 with rotor speeds)."""
        return len(self.state_labels)

    def dynamics(
        self, x: Sequence[float] | np.ndarray, u: Sequence[float] | np.ndarray
    ) -> np.ndarray:
        """Return the continuous-time ẋ = f(x, u) of the plant's model, by MuJoCo.

        Args:
            x: the state, :attr:`state_labels` order [rad, rad/s].
            u: the plant's input (u1, u2), unclipped, in the plant's units.

        Returns:
            ẋ, shape (n_x,) [rad/s, rad/s², rad/s²].
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape != (self.n_x,) or u.shape != (2,):
            raise ValueError(f"x must have {self.n_x} entries and u 2, got {x.shape}, {u.shape}")
        m, d = self._m, self._d
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.ctrl[:] = 0.0
        d.xfrc_applied[:] = 0.0
        d.qfrc_applied[:] = 0.0
        d.qpos[self._qpos] = x[:2]
        d.qvel[self._dofs] = x[2:4]
        if self._spin:
            d.qvel[self._spin] = x[4:]
        if self._apply is None:
            d.ctrl[self._acts] = u
        else:
            mujoco.mj_kinematics(m, d)  # the rig's input path needs this instant's axes
            self._apply(d, float(u[0]), float(u[1]))
        mujoco.mj_forward(m, d)
        return np.concatenate([x[2:4], d.qacc[self._dofs], d.qacc[self._spin]])

    def linearize(
        self, x: Sequence[float] | np.ndarray, u: Sequence[float] | np.ndarray, eps: float = 1e-6
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return the continuous-time Jacobians A = ∂f/∂x, B = ∂f/∂u at (x, u).

        Central differences of :meth:`dynamics`, with a step of ``eps`` relative to each
        entry's size (at least ``eps``): rotor speeds are of order 100 rad/s.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        A = np.empty((self.n_x, self.n_x))
        B = np.empty((self.n_x, 2))
        for i in range(self.n_x):
            h = eps * max(1.0, abs(x[i]))
            e = np.zeros(self.n_x)
            e[i] = h
            A[:, i] = (self.dynamics(x + e, u) - self.dynamics(x - e, u)) / (2 * h)
        for i in range(2):
            h = eps * max(1.0, abs(u[i]))
            e = np.zeros(2)
            e[i] = h
            B[:, i] = (self.dynamics(x, u + e) - self.dynamics(x, u - e)) / (2 * h)
        return A, B

    def trim(self, angles_rad: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return a steady state (x*, u*) that holds the beam at the given angles.

        x* = (x1, x2, 0, 0[, ω1*, ω2*]): the input u* and the rotor speeds are solved with
        ``scipy.optimize.least_squares`` so that every acceleration of :meth:`dynamics` is zero
        (to 1e-12, accepted up to 1e-9 rad/s²). The rotor speeds start from their steady
        values at a trial input (the rotor rows alone, solved first), and the trial inputs
        are a quarter of each bound, of both signs, in turn, until one reaches a steady state
        inside the bounds.

        Raises:
            TrimError: no steady state within the input bounds (e.g. an angle the rotors
                cannot hold).
        """
        q = np.asarray(angles_rad, dtype=float)
        if q.shape != (2,) or not np.all(np.isfinite(q)):
            raise ValueError(f"angles must be 2 finite numbers (x1, x2) [rad], got {q!r}")
        best: tuple[float, np.ndarray] | None = None
        for s1, s2 in ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)):
            u0 = 0.25 * np.array(
                [
                    self.u_max[0] if s1 > 0 else self.u_min[0],
                    self.u_max[1] if s2 > 0 else self.u_min[1],
                ]
            )
            z = self._trim_from(q, u0)
            u = z[:2]
            if np.any(u < self.u_min) or np.any(u > self.u_max):
                continue
            res = float(np.max(np.abs(self._trim_residual(q, z))))
            if best is None or res < best[0]:
                best = (res, z)
            if res <= _TRIM_TOL:
                break  # a steady state: the other trial inputs would only cost time
        if best is None or best[0] > _TRIM_ACCEPT:
            raise TrimError(
                f"{self.path.name}: no steady state holds x1, x2 = {q.tolist()} rad within the "
                f"input bounds {self.u_min.tolist()}..{self.u_max.tolist()}"
                + ("" if best is None else f" (best residual {best[0]:.3g} rad/s²)")
            )
        z = best[1]
        return _held_state(q, z[2:]), z[:2].copy()

    def _trim_residual(self, q: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Return the accelerations (and rotor rates) at the angles q under z = (u*, ω*)."""
        return self.dynamics(_held_state(q, z[2:]), z[:2])[2:]

    def _trim_from(self, q: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Solve for z = (u*, ω*) holding the angles q, from the trial input u0.

        The rotor speeds start from their steady values at u0 (the rotor rows alone, solved
        first); then u and the speeds together zero every acceleration.
        """
        ne = self.n_x - 4  # the extra (rotor) states
        w0 = np.zeros(ne)
        if ne:

            def rotors(w: np.ndarray) -> np.ndarray:
                return self.dynamics(_held_state(q, w), u0)[4:]

            w0 = sopt.least_squares(rotors, np.ones(ne), xtol=1e-14, ftol=1e-14, gtol=1e-14).x

        def residual(z: np.ndarray) -> np.ndarray:
            return self._trim_residual(q, z)

        sol = sopt.least_squares(
            residual,
            np.concatenate([u0, w0]),
            x_scale="jac",
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=200,
        )
        z: np.ndarray = sol.x
        return z


def _held_state(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Return the state at rest at the angles q [rad], rotor speeds w [rad/s] (if any)."""
    return np.concatenate([q, np.zeros(2), w])


def design_model(exp: Experiment, base_dir: Path = Path(".")) -> PlantDesign:
    """Return the design model of an experiment's plant: its model file, timestep and rig.

    The model path resolves as :func:`trms_sim.experiment.build_plant` resolves it.

    Raises:
        ModelError: the model cannot be loaded.
    """
    pc = exp.plant
    model = pc.model
    if not Path(model).is_absolute() and (base_dir / model).is_file():
        model = str(base_dir / model)
    try:
        return PlantDesign(model, timestep_s=pc.timestep_s, rig=pc.rig)
    except ValueError as exc:
        raise ModelError(str(exc)) from None

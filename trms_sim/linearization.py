"""Linearisation of the MuJoCo plant: the Jacobians behind `Plant.linearize`.

Two forms. On a model whose state is the beam's hinges alone (``trms``, or the rig without
rotor dynamics), MuJoCo's own finite-difference transition Jacobian (``mjd_transitionFD``)
on a copy of the model. On the rig with rotor dynamics, central differences of the
continuous-time ẋ = f(x, v) that ``mj_forward`` gives, the voltages v as inputs, again on a
copy. Neither touches the running plant's MjData.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np

if TYPE_CHECKING:
    from trms_sim.rig import Rig

__all__ = [
    "linearize_hinges",
    "linearize_rig",
    "linearize_rig_quasi_static",
    "rig_derivative",
    "central_jacobians",
]


def linearize_hinges(
    model: mujoco.MjModel,
    qpos_adr: np.ndarray,
    dof_adr: np.ndarray,
    actuator_ids: Sequence[int],
    x: np.ndarray,
    u: np.ndarray,
    eps: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """Return the continuous-time A (4×4), B (4×2) of the hinges (x1..x4) at (x, u).

    ``mjd_transitionFD`` (centred differences) on a copy of ``model`` with implicit Euler
    damping disabled, so the discrete Jacobian is that of semi-implicit Euler, whose velocity
    rows are exactly I + Ts·∂q̈/∂(q, q̇) and Ts·∂q̈/∂u. External disturbances are not applied.

    Args:
        model: the plant's MjModel (not modified).
        qpos_adr: qpos addresses of (x1, x2).
        dof_adr: dof addresses of (x1, x2) [the rates x3, x4].
        actuator_ids: the (u1, u2) actuators.
        x: the state (x1, x2, x3, x4) [rad, rad/s].
        u: the input (u1, u2), in the actuators' units [N].
        eps: the finite-difference step.
    """
    m = copy.deepcopy(model)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    d = mujoco.MjData(m)
    d.qpos[qpos_adr] = x[:2]
    d.qvel[dof_adr] = x[2:]
    d.ctrl[actuator_ids] = u
    nv = m.nv
    Ad = np.zeros((2 * nv, 2 * nv))
    Bd = np.zeros((2 * nv, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, True, Ad, Bd, None, None)
    h = m.opt.timestep
    # Reorder MuJoCo's (dq, dqvel) tangent coordinates into the paper's state order.
    idx = np.concatenate([dof_adr, nv + dof_adr])
    Ad = Ad[np.ix_(idx, idx)]
    Bd = Bd[np.ix_(idx, np.asarray(actuator_ids))]
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2:, :] = (Ad[2:, :] - np.hstack([np.zeros((2, 2)), np.eye(2)])) / h
    B = np.zeros((4, 2))
    B[2:, :] = Bd[2:, :] / h
    return A, B


def rig_derivative(
    rig: Rig, model: mujoco.MjModel
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Return f(x6, v) -> ẋ6 (continuous time, v the armature voltages [V]) on a model copy.

    x6 = (x1, x2, x3, x4, ω1, ω2). Coulomb friction is disabled on the copy (it has no
    derivative); the rig's thrust and drag act as in a step (:meth:`Rig.apply_voltage`).
    """
    m = copy.deepcopy(model)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
    d = mujoco.MjData(m)
    twin = rig.on_model(m)
    qpos, dofs, spin = twin.beam_qpos, twin.beam_dofs, twin.spin_dofs

    def f(x: np.ndarray, v: np.ndarray) -> np.ndarray:
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[qpos] = x[:2]
        d.qvel[dofs] = x[2:4]
        d.qvel[spin] = x[4:6]
        d.xfrc_applied[:] = 0.0
        d.qfrc_applied[:] = 0.0
        mujoco.mj_kinematics(m, d)
        twin.apply_voltage(d, float(v[0]), float(v[1]))
        mujoco.mj_forward(m, d)
        return np.concatenate([x[2:4], d.qacc[dofs], d.qacc[spin]])

    return f


def linearize_rig(
    rig: Rig, model: mujoco.MjModel, x: np.ndarray, u: np.ndarray, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Linearise the rig with rotor states: A (6×6), B (6×2) per control volt.

    Central differences of the continuous-time ẋ from ``mj_forward`` on a copy of the
    model, x = (x1, x2, x3, x4, ω1, ω2); x may have 4 entries (the rotors then at the
    steady speeds of the input u, in the plant's input units, which fixes the operating
    voltages). The input of (A, B) is the control voltage (armature voltage / k_u) on both
    input modes: a thrust command's inverse map has an infinite slope at zero thrust.
    Coulomb friction and the input delay are left out (neither has a derivative).

    Raises:
        ValueError: x is not 4 or 6 finite numbers.
    """
    v = rig.armature_voltages(u)
    if x.shape == (4,):
        w = [r.steady_speed(vi) for r, vi in zip(rig.rotors, v, strict=True)]
        x = np.concatenate([x, w])
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x must be 4 or 6 finite numbers (x1..x4[, ω1, ω2]), got {x!r}")
    # The rotor speeds are of order 100 rad/s: a step relative to each state's size.
    A, B = central_jacobians(
        rig_derivative(rig, model), x, v, eps * np.maximum(1.0, np.abs(x)), eps
    )
    return A, B * np.asarray(rig.drive_gains)


def linearize_rig_quasi_static(
    rig: Rig, model: mujoco.MjModel, x: np.ndarray, u: np.ndarray, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Linearise with each rotor settled at its input's speed: A (4×4), B (4×2).

    B is per unit of the plant's input (V or N). See Plant.linearize_quasi_static. The
    input is not saturated here.
    """
    f = rig_derivative(rig, model)
    rotors, ku, voltage = rig.rotors, rig.drive_gains, rig.voltage_input

    def g(xb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        w, v = [], []
        for r, k, ui in zip(rotors, ku, ub, strict=True):
            if voltage:
                v.append(k * float(ui))
                w.append(r.steady_speed(k * float(ui)))
            else:
                s = float(ui)
                w.append(math.copysign(math.sqrt(abs(s) / (r.c_T_pos if s >= 0 else r.c_T_neg)), s))
                v.append(r.voltage_for_thrust(s))
        out: np.ndarray = f(np.concatenate([xb, w]), np.array(v))[:4]
        return out

    return central_jacobians(g, x, u, np.full(4, eps), eps)


def central_jacobians(
    f: Callable[[np.ndarray, np.ndarray], np.ndarray],
    x: np.ndarray,
    u: np.ndarray,
    h_x: np.ndarray,
    h_u: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Return (∂f/∂x, ∂f/∂u) at (x, u) by central differences, steps h_x (per state) and h_u.

    ``f`` is a continuous-time ẋ = f(x, u), so its value has the size of x.
    """
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    A = np.zeros((x.size, x.size))
    B = np.zeros((x.size, u.size))
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h_x[i]
        A[:, i] = (f(x + e, u) - f(x - e, u)) / (2 * h_x[i])
    for i in range(u.size):
        e = np.zeros(u.size)
        e[i] = h_u
        B[:, i] = (f(x, u + e) - f(x, u - e)) / (2 * h_u)
    return A, B

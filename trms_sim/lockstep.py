"""`LockstepLayout` and `rollout_steps`: K plants advanced a few physics steps in one call.

The lowest layer of the batched engine, for a caller that keeps the K states itself (the
native vector env, :class:`trms_sim.envs.TRMSVectorEnv`): MuJoCo's ``rollout`` steps K
full-physics states under given controls and external forces on a
:class:`~trms_sim.batch.LockstepPool`, and the layout says where the TRMS's state, thrust
sensors and inputs sit in its vectors. What :func:`~trms_sim.batch.run_batch` does per
control period, without its histories or controllers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from trms_sim.batch import LockstepPool
from trms_sim.plant import Plant

__all__ = ["CONTROL_SPEC", "STATE_SPEC", "LockstepLayout", "rollout_steps"]

_S = mujoco.mjtState
STATE_SPEC = int(_S.mjSTATE_FULLPHYSICS)
"""What a state vector holds (``mj_getState``): time, qpos, qvel, act, ... ."""
CONTROL_SPEC = int(_S.mjSTATE_CTRL) | int(_S.mjSTATE_QFRC_APPLIED)
"""What a control vector holds: the actuator controls, then the external forces (nv)."""


@dataclass(frozen=True)
class LockstepLayout:
    """Where a TRMS plant's quantities sit in rollout's vectors (one model structure).

    Attributes:
        ns, nsd, nu, nv: sizes of a state, of the sensor data, of ctrl and of qfrc_applied.
        c_time: the index of the time [s] in a state.
        cx: the indices of (x1, x2, x3, x4) [rad, rad/s] in a state.
        c_thrust: the indices of the thrust sensors (F1, F2) [N] in the sensor data.
        c_ctrl: the indices of the rotors' controls (u1, u2) [N] in a control vector; the
            external forces follow the nu controls.
    """

    ns: int
    nsd: int
    nu: int
    nv: int
    c_time: int
    cx: np.ndarray
    c_thrust: np.ndarray
    c_ctrl: np.ndarray

    @classmethod
    def of(cls, plant: Plant) -> LockstepLayout:
        """Return the layout of ``plant``'s model (checked batchable by the caller)."""
        m = plant.model
        qpos0 = _offset(m, int(_S.mjSTATE_QPOS))
        qvel0 = _offset(m, int(_S.mjSTATE_QVEL))
        return cls(
            ns=int(mujoco.mj_stateSize(m, STATE_SPEC)),
            nsd=int(m.nsensordata),
            nu=int(m.nu),
            nv=int(m.nv),
            c_time=_offset(m, int(_S.mjSTATE_TIME)),
            cx=np.concatenate([qpos0 + plant.qpos_adr, qvel0 + plant.dof_adr]),
            c_thrust=np.asarray(plant.sensor_adr[4:6]),
            c_ctrl=np.asarray(plant.actuator_ids),
        )


def _offset(m: mujoco.MjModel, bit: int) -> int:
    """Index in a FULLPHYSICS state vector where the component ``bit`` starts."""
    return int(mujoco.mj_stateSize(m, STATE_SPEC & (bit - 1)))


def rollout_steps(
    pool: LockstepPool,
    models: Sequence[mujoco.MjModel],
    state0: np.ndarray,
    control: np.ndarray,
    state: np.ndarray,
    sensordata: np.ndarray,
) -> None:
    """Step K plants ``nstep`` physics steps from ``state0`` under ``control``, in place.

    Args:
        pool: the thread pool and its per-thread ``MjData``.
        models: the K models (one structure).
        state0: (K, ns) the states to start from (C-contiguous, float64).
        control: (K, nstep, nu + nv) per step the controls and external forces.
        state: (K, nstep, ns) written with the state after each step.
        sensordata: (K, nstep, nsd) written with the sensors each step computed (the
            position and velocity sensors of the step's start state, the actuator forces
            applied over the step).
    """
    pool.rollout.rollout(
        models,
        pool.data,
        state0,
        control,
        control_spec=CONTROL_SPEC,
        skip_checks=True,
        nstep=control.shape[1],
        state=state,
        sensordata=sensordata,
    )

"""`Plant`: the MuJoCo TRMS, the "real plant". It knows nothing about controllers.

One physics step is one call of :meth:`Plant.step`. The plant is advanced with MuJoCo's split
step: ``mj_step1`` computes everything that depends on the position and velocity (so the
position and velocity sensors describe the *current* instant), the controller's input is set,
then ``mj_step2`` computes the accelerations and integrates. After ``mj_step`` alone the
sensors would be one step stale.

State order is the paper's: x = (x1, x2, x3, x4) = (q_yaw, q_pitch, q̇_yaw, q̇_pitch).

The plant's parts live beside it: the MJCF names and loading (:mod:`trms_sim.mjcf`), the
measurement model (:mod:`trms_sim.sensors`), the mismatch factors (:mod:`trms_sim.mismatch`),
the rig's effects (:mod:`trms_sim.rig`) and the linearisation (:mod:`trms_sim.linearization`).
The names a caller constructs a plant with are importable from here too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from trms_sim.assets import model_path
from trms_sim.disturbances import JointTorque
from trms_sim.linearization import linearize_hinges, linearize_rig, linearize_rig_quasi_static
from trms_sim.mismatch import MISMATCH_FIELDS, Mismatch, apply_mismatch
from trms_sim.mjcf import (
    ACTUATORS,
    JOINTS,
    RIG_JOINTS,
    SENSORS,
    ModelError,
    as_index,
    load_model,
    require_ids,
)
from trms_sim.model import NominalModel, nominal_model
from trms_sim.params import TABLE1, TRMSParams
from trms_sim.rig import Rig
from trms_sim.rig_config import RigConfig
from trms_sim.sensors import MeasurementModel, SensorCorruption, SensorModel, with_encoders
from trms_sim.statespace import Linearization
from trms_sim.symbols import MEASUREMENT_LABELS

__all__ = [
    "JOINTS",
    "ACTUATORS",
    "SENSORS",
    "MEASUREMENT_LABELS",
    "ModelError",
    "SensorModel",
    "MeasurementModel",
    "Mismatch",
    "PlantBuffers",
    "Plant",
]


@dataclass(frozen=True, eq=False)
class PlantBuffers:
    """Live views into the plant's state, for a fast loop that reads them in place.

    Every array is a view that stays valid (and is updated in place) for the plant's life,
    across :meth:`Plant.reset`, :meth:`Plant.step` and :meth:`Plant.set_state`. Read them;
    never write them (writing bypasses the plant's clipping and bookkeeping). Copy what you
    keep: the next step overwrites them. The slower, copying properties of :class:`Plant`
    (``state``, ``u_applied``, ``qacc_last``) give the same numbers.

    Attributes:
        qpos: MuJoCo's generalised positions (all of them) [rad].
        qvel: MuJoCo's generalised velocities [rad/s].
        x12_index: index of (x1, x2) in ``qpos`` (a slice when consecutive): x1, x2 =
            ``qpos[x12_index]``.
        x34_index: index of (x3, x4) in ``qvel``: x3, x4 = ``qvel[x34_index]``.
        u_applied: the input (u1, u2) applied over the last step, after clipping [N].
        qacc_start: the hinges' acceleration (q̈1, q̈2) over the last step as the integrator
            took it, (v_{k+1} − v_k)/h, from its start state under ``u_applied`` [rad/s²];
            NaN before the first step.
        actuator_force: the force each actuator delivered over the last step [N]
            (MuJoCo's ``actuator_force``, by actuator id).
        thrust: the thrusts (F1, F2) the two rotors delivered over the last step [N] (on the
            rig model its actuators include the motors, so this is not ``actuator_force``).
        ctrl: MuJoCo's actuator inputs [N] (by actuator id), as set by the last step.
        sensordata: MuJoCo's raw sensor outputs (uncorrupted), by sensor address.
        qfrc_applied: the external generalised forces of the last step [N·m].
        warning: MuJoCo's warning counters (``MjData.warning``), indexed by ``mjtWarning``.
        rotor_speed_index: on a model with rotor hinges (the rig), the index of (ω1, ω2) in
            ``qvel`` [rad/s]; None otherwise.
        rotor_angle_index: on the rig, the index of the rotor hinge angles in ``qpos`` [rad];
            None otherwise.
        motor_voltage: on the rig, the motor voltages (V1, V2) applied over the last step [V];
            None otherwise.
    """

    qpos: np.ndarray
    qvel: np.ndarray
    x12_index: slice | np.ndarray
    x34_index: slice | np.ndarray
    u_applied: np.ndarray
    qacc_start: np.ndarray
    actuator_force: np.ndarray
    thrust: np.ndarray
    ctrl: np.ndarray
    sensordata: np.ndarray
    qfrc_applied: np.ndarray
    warning: Any
    rotor_speed_index: slice | np.ndarray | None = None
    rotor_angle_index: slice | np.ndarray | None = None
    motor_voltage: np.ndarray | None = None


class Plant:
    """The MuJoCo TRMS plant: load, reset, measure, step.

    Args:
        model: a shipped model name or a path to an MJCF file (default: ``models/trms.xml``).
        measurement: sensor noise, bias and quantisation (off by default).
        disturbances: external torques by joint name (none by default).
        mismatch: plant-only scale factors (none by default).
        nominal: the nominal model that defines the true lumped disturbance
            d = q̈ − (A x + B u)[2:]; the paper's eq. (3) by default.
        timestep_s: physics timestep [s]; the model file's value (1 ms) by default.
        rig: the rig's effects (``[plant.rig]``) for a model with rotor hinges
            (``trms_rig``); the published rig by default. An error for a model without them.

    Attributes:
        model, data: the MuJoCo ``MjModel`` and ``MjData``.
        time: simulation time [s].
        state: true state x (copy), paper order.
        u_applied: the input applied over the last step, after clipping to the limits [N].
        true_disturbance: the lumped disturbance (d1, d2) at the last step's start [rad/s²].
        qacc_last: the hinges' acceleration over the last step, as integrated [rad/s²].
        buffers: the same, as live views for a loop that reads them per step
            (:class:`PlantBuffers`).
    """

    def __init__(
        self,
        model: str | Path = "trms",
        *,
        measurement: MeasurementModel | None = None,
        disturbances: Sequence[JointTorque] = (),
        mismatch: Mismatch | None = None,
        nominal: NominalModel | None = None,
        timestep_s: float | None = None,
        rig: RigConfig | None = None,
    ) -> None:
        self.path = model_path(model)
        self.model = load_model(self.path)
        m = self.model
        has_rotors = self._find_ids()
        self._check_structure(has_rotors, rig)
        if timestep_s is not None:
            if not (np.isfinite(timestep_s) and timestep_s > 0):
                raise ModelError(f"timestep_s must be finite and > 0, got {timestep_s}")
            m.opt.timestep = float(timestep_s)
        self.mismatch = mismatch or Mismatch()
        apply_mismatch(m, self.mismatch, self.dof_adr, self.actuator_ids)
        self.nominal = nominal if nominal is not None else nominal_model(TABLE1, m.opt.timestep)
        self.measurement = measurement or MeasurementModel()
        if has_rotors:
            counts = (rig or RigConfig()).encoder_counts_per_rev
            self.measurement = with_encoders(self.measurement, counts)
        self._sensors = SensorCorruption(self.measurement)
        self.disturbances = tuple(disturbances)
        self._dist_dofs = self._disturbance_dofs()
        self.data = mujoco.MjData(m)
        self._bind_views()
        self.rig: Rig | None = self._make_rig(rig) if has_rotors else None
        self._set_limits()
        self.buffers = self._make_buffers()
        """The live views a fast loop reads in place (:class:`PlantBuffers`)."""
        self.reset()

    def _find_ids(self) -> bool:
        """Find the joints, actuators and sensors; return whether the model has rotor hinges."""
        m = self.model
        self.joint_ids = require_ids("joint", JOINTS, m, mujoco.mjtObj.mjOBJ_JOINT, self.path)
        self.actuator_ids = require_ids(
            "actuator", ACTUATORS, m, mujoco.mjtObj.mjOBJ_ACTUATOR, self.path
        )
        sensor_ids = require_ids("sensor", SENSORS, m, mujoco.mjtObj.mjOBJ_SENSOR, self.path)
        self.qpos_adr = np.array([m.jnt_qposadr[j] for j in self.joint_ids])
        self.dof_adr = np.array([m.jnt_dofadr[j] for j in self.joint_ids])
        self._qsl, self._dsl = as_index(self.qpos_adr), as_index(self.dof_adr)
        self.sensor_adr = np.array([m.sensor_adr[s] for s in sensor_ids])
        return bool(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, RIG_JOINTS[0]) >= 0)

    def _check_structure(self, has_rotors: bool, rig: RigConfig | None) -> None:
        """Refuse a model whose hinges and actuators are not the plant's (or the rig's)."""
        m = self.model
        if has_rotors and (m.nq != 4 or m.nv != 4 or m.nu != 4):
            raise ModelError(
                f"{self.path}: a rig model has 2 beam and 2 rotor hinges and 4 actuators"
            )
        if not has_rotors and (m.nq != 2 or m.nv != 2 or m.nu != 2):
            raise ModelError(f"{self.path}: expected 2 hinges and 2 actuators (nq=nv=nu=2)")
        if rig is not None and not has_rotors:
            raise ModelError(
                f"{self.path}: plant.rig needs a model with rotor hinges ({', '.join(RIG_JOINTS)}),"
                ' e.g. plant.model = "trms_rig"'
            )

    def _disturbance_dofs(self) -> list[int]:
        """Return the dof address each external torque acts on, in order."""
        dofs = []
        for dist in self.disturbances:
            jid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, dist.joint)
            if jid < 0:
                raise ModelError(
                    f"disturbance on unknown joint {dist.joint!r}; joints are {', '.join(JOINTS)}"
                )
            dofs.append(int(self.model.jnt_dofadr[jid]))
        return dofs

    def _bind_views(self) -> None:
        """Keep views into MjData (valid for its life; re-creating them per step is costly)."""
        d = self.data
        self._qpos, self._qvel, self._qacc = d.qpos, d.qvel, d.qacc
        self._ctrl, self._qfrc_applied = d.ctrl, d.qfrc_applied
        self._sensordata = d.sensordata
        self._act = (int(self.actuator_ids[0]), int(self.actuator_ids[1]))
        # The thrusts delivered over the last step [N] (a view: the loop reads it every step).
        self._thrust_view: np.ndarray = d.actuator_force[as_index(np.array(self._act))]
        self._start: tuple[list[float], list[float]] | None = None  # (qpos, qvel) at step start
        self._qadr = (int(self.qpos_adr[0]), int(self.qpos_adr[1]))
        self._dofs = (int(self.dof_adr[0]), int(self.dof_adr[1]))
        # The timestep, read once: the constructor fixes it (``timestep_s``), and reading
        # ``model.opt.timestep`` costs two attribute look-ups per physics step.
        self._h = float(self.model.opt.timestep)
        self._u_applied = np.zeros(2)
        self._qacc_start = np.full(2, np.nan)

    def _make_rig(self, rig: RigConfig | None) -> Rig:
        """Set the rig's effects up on the model (``[plant.rig]``, the published rig by default)."""
        try:
            return Rig(
                self.model, rig or RigConfig(), self._act, self.dof_adr, self.qpos_adr, self.path
            )
        except ValueError as exc:
            raise ModelError(str(exc)) from None

    def _set_limits(self) -> None:
        """Fix the input range: the actuators' ``ctrlrange``, or the rig's own."""
        m = self.model
        self.ctrl_low = m.actuator_ctrlrange[self.actuator_ids, 0].copy()
        self.ctrl_high = m.actuator_ctrlrange[self.actuator_ids, 1].copy()
        if self.rig is not None:
            # The rig's own input range: ±2.5 V control voltages, or the thrusts they make.
            (lo1, hi1), (lo2, hi2) = self.rig.input_limits
            self.ctrl_low = np.array([lo1, lo2])
            self.ctrl_high = np.array([hi1, hi2])
        self._limits = (*map(float, self.ctrl_low), *map(float, self.ctrl_high))

    def _make_buffers(self) -> PlantBuffers:
        d, m, rig = self.data, self.model, self.rig
        return PlantBuffers(
            qpos=d.qpos,
            qvel=d.qvel,
            x12_index=self._qsl,
            x34_index=self._dsl,
            u_applied=self._u_applied,
            qacc_start=self._qacc_start,
            actuator_force=d.actuator_force,
            thrust=self._thrust_view,
            ctrl=d.ctrl,
            sensordata=d.sensordata,
            qfrc_applied=d.qfrc_applied,
            warning=d.warning,
            rotor_speed_index=None if rig is None else as_index(np.array(rig.spin_dofs)),
            rotor_angle_index=None
            if rig is None
            else as_index(np.array([m.jnt_qposadr[j] for j in rig.joints])),
            motor_voltage=None if rig is None else rig.voltage_out,
        )

    # ---------------------------------------------------------------- setup
    @classmethod
    def load(cls, model: str | Path = "trms", **options: Any) -> Plant:
        """Load the shipped model (default) or any MJCF path; options as for the constructor."""
        return cls(model, **options)

    @property
    def timestep(self) -> float:
        """Physics timestep [s] (fixed at construction)."""
        return self._h

    @property
    def input_unit(self) -> str:
        """The unit of the plant's input u (and of :attr:`ctrl_low`, :attr:`ctrl_high`).

        ``"V"`` on a rig driven by its control voltages (``[plant.rig] input = "voltage"``),
        ``"N"`` (thrust commands) otherwise: the paper's plant, a rig driven in thrust.
        """
        return "V" if self.rig is not None and self.rig.voltage_input else "N"

    def physical_params(self) -> TRMSParams:
        """Return the plant's actual parameters (Table 1 with the mismatch applied).

        Read back from the compiled model, so it reflects the MJCF file as loaded.
        """
        m = self.model
        beam = m.body("beam").id
        arm = m.dof_armature[self.dof_adr]
        damp = m.dof_damping[self.dof_adr]
        return TRMSParams(
            M=float(m.body_mass[beam]),
            l_c=float(m.body_ipos[beam][0]),
            l_t=float(m.site("rotor2").pos[0]),
            J=float(arm.mean()),
            g=float(-m.opt.gravity[2]),
            b1=float(damp[0]),
            b2=float(damp[1]),
            Ts=self.timestep,
            u_min=float(m.actuator_ctrlrange[self.actuator_ids[0], 0]),
            u_max=float(m.actuator_ctrlrange[self.actuator_ids[0], 1]),
        )

    MISMATCH_FIELDS = MISMATCH_FIELDS
    """The ``MjModel`` fields the mismatch scales (:data:`trms_sim.mismatch.MISMATCH_FIELDS`):
    the only ones two plants of one model file and timestep differ in (a lockstep batch
    expands exactly these per plant)."""

    # ---------------------------------------------------------------- state
    def reset(
        self,
        x0: Sequence[float] | np.ndarray | None = None,
        *,
        keyframe: str | None = None,
        seed: int | None = None,
    ) -> None:
        """Reset to a keyframe (``"rest"`` by default) or to a given x0 [rad, rad/s].

        Args:
            x0: initial state (x1, x2, x3, x4); overrides the keyframe.
            keyframe: name of an MJCF keyframe.
            seed: reseeds the measurement noise; the measurement model's seed by default.
        """
        m, d = self.model, self.data
        if keyframe is None and x0 is None:
            keyframe = "rest"
        if keyframe is not None:
            kid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, keyframe)
            if kid < 0:
                raise ModelError(f"{self.path}: no keyframe named {keyframe!r}")
            mujoco.mj_resetDataKeyframe(m, d, kid)
        else:
            mujoco.mj_resetData(m, d)
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (4,) or not np.all(np.isfinite(x0)):
                raise ValueError(f"x0 must be 4 finite numbers (x1, x2, x3, x4), got {x0!r}")
            d.qpos[self.qpos_adr] = x0[:2]
            d.qvel[self.dof_adr] = x0[2:]
        if self.rig is not None and self.rig.locked_dofs:
            d.qvel[self.rig.locked_dofs] = 0.0  # a locked hinge does not move
        self._sensors.reseed(self.measurement.seed if seed is None else seed)
        self._dist_cache = np.zeros((0, m.nv))
        self._dist_k0 = 0
        self._k = 0
        self._start = None
        self._u_applied[:] = 0.0
        self._qacc_start[:] = np.nan
        if self.rig is not None:
            self.rig.reset()
        mujoco.mj_step1(m, d)

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    @property
    def state(self) -> np.ndarray:
        """The true state x = (x1, x2, x3, x4) [rad, rad, rad/s, rad/s], a copy."""
        # Through Python floats on the buffers' slices: a third of concatenate's cost, and
        # the Gymnasium env reads it at every step.
        buf = self.buffers
        return np.array([*buf.qpos[buf.x12_index].tolist(), *buf.qvel[buf.x34_index].tolist()])

    def get_state(self) -> np.ndarray:
        """Return the full state for a later :meth:`set_state`, a flat array.

        MuJoCo's integration state (``mj_getState``, time and, on the rig, the rotor speeds
        included), followed on the rig by the commands still in its input-delay buffer
        (``2 × delay_steps`` values [N], oldest first): what acts over the next steps.
        """
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        out = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, out, spec)
        if self.rig is not None and self.rig.delay_steps:
            out = np.concatenate([out, self.rig.delay_state().ravel()])
        return out

    def set_state(self, state: np.ndarray) -> None:
        """Restore a state saved by :meth:`get_state` (time and any delayed commands included).

        Raises:
            ValueError: ``state`` is not the length :meth:`get_state` gives on this plant.
        """
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        n = mujoco.mj_stateSize(self.model, spec)
        state = np.asarray(state, dtype=float).ravel()
        n_delay = 2 * self.rig.delay_steps if self.rig is not None else 0
        if state.size != n + n_delay:
            raise ValueError(
                f"set_state: a state of this plant has {n + n_delay} values "
                f"({n} MuJoCo integration state + {n_delay} delayed commands), got {state.size}"
            )
        if n_delay:
            assert self.rig is not None
            self.rig.set_delay_state(state[n:])
        mujoco.mj_setState(self.model, self.data, state[:n], spec)
        self._k = int(round(self.data.time / self.timestep))
        mujoco.mj_step1(self.model, self.data)

    # ---------------------------------------------------------------- sensing
    def true_measurement(self) -> np.ndarray:
        """Return the sensors without corruption, at this instant (labels: MEASUREMENT_LABELS).

        The angle and rate sensors describe the current state; the thrust sensors read the force
        delivered over the last step (zero before the first step).
        """
        y: np.ndarray = self.data.sensordata[self.sensor_adr].copy()
        return y

    def measure(self) -> np.ndarray:
        """Return what the sensors read now: truth plus bias, noise and quantisation."""
        return self._sensors.corrupt(self._sensordata[self.sensor_adr])

    @property
    def corrupts(self) -> bool:
        """True when :meth:`corrupt` changes a measurement (bias, noise or quantisation)."""
        return bool(self._sensors.active)

    def corrupt(self, y: np.ndarray) -> np.ndarray:
        """Add bias, noise and quantisation to the true measurement ``y`` in place; return it.

        What :meth:`measure` does to the sensors' truth, drawing the next noise sample of
        this plant's stream: a lockstep runner that computed the truth itself calls it once
        per control instant, as :meth:`measure` would be called.
        """
        return self._sensors.corrupt(y)

    # ---------------------------------------------------------------- stepping
    def _disturbance_torque(self) -> np.ndarray | None:
        if not self.disturbances:
            return None
        i = self._k - self._dist_k0
        if i < 0 or i >= len(self._dist_cache):
            self._dist_k0 = self._k
            self._dist_cache = self.torque_block(self._k)
            i = 0
        tau: np.ndarray = self._dist_cache[i]
        return tau

    TORQUE_BLOCK_STEPS = 4096
    """Physics steps per block of sampled disturbance torques (:meth:`torque_block`)."""

    def torque_block(self, k0: int) -> np.ndarray:
        """Return the external generalised forces of steps k0 … k0 + 4095, shape (4096, nv) [N·m].

        Every disturbance sampled in one vectorised call on t = (k0 + i)·dt: what the plant
        applies through ``qfrc_applied`` at step k0 + i (a run samples them in these blocks,
        from k0 = 0; a lockstep runner asks for the same blocks).
        """
        t = (k0 + np.arange(self.TORQUE_BLOCK_STEPS)) * self.timestep
        cache = np.zeros((self.TORQUE_BLOCK_STEPS, self.model.nv))
        for dof, dist in zip(self._dist_dofs, self.disturbances, strict=True):
            cache[:, dof] += dist.signal.sample(t)
        return cache

    def external_torque(self) -> np.ndarray:
        """Return the external torque now applied to (x1, x2) [N·m]."""
        tau = self._disturbance_torque()
        return np.zeros(2) if tau is None else tau[self.dof_adr].copy()

    def step(self, u: Sequence[float] | np.ndarray) -> None:
        """Apply u = (u1, u2) as a zero-order hold for one physics step.

        u is in the plant's input units: thrusts [N] on ``trms``; on the rig its control
        voltages [V] (or thrust commands [N] with ``[plant.rig] input = "thrust"``). Inputs
        beyond the range (:attr:`ctrl_low`, :attr:`ctrl_high`) are clipped (the applied value
        is :attr:`u_applied`).

        Raises:
            ValueError: if u is not two finite numbers.
        """
        # Scalar Python arithmetic: at 1 kHz, numpy's per-call overhead on 2-vectors would
        # cost more than the physics itself.
        try:
            if len(u) != 2:
                raise TypeError
            u0 = float(u[0])
            u1 = float(u[1])
        except (TypeError, ValueError):
            raise ValueError(f"u must be 2 finite numbers (u1, u2), got {u!r}") from None
        if not (math.isfinite(u0) and math.isfinite(u1)):
            raise ValueError(f"u must be 2 finite numbers (u1, u2), got {u!r}")
        lo0, lo1, hi0, hi1 = self._limits
        u0 = lo0 if u0 < lo0 else hi0 if u0 > hi0 else u0
        u1 = lo1 if u1 < lo1 else hi1 if u1 > hi1 else u1
        if self.disturbances:
            self._qfrc_applied[:] = self._disturbance_torque()
        rig = self.rig
        if rig is None:
            a0, a1 = self._act
            ctrl = self._ctrl
            ctrl[a0] = u0
            ctrl[a1] = u1
        else:
            # The rig's software: delay, inverse thrust map, voltage; then thrust and drag.
            if rig.delay_steps:
                u0, u1 = rig.delayed(u0, u1)
            rig.apply(self.data, u0, u1)
        # Keep the step's start state (the true lumped disturbance is evaluated there) as
        # Python floats: two ``tolist`` calls cost a fraction of numpy slice copies at 1 kHz.
        q0 = self._qpos.tolist()
        v0 = self._qvel.tolist()
        self._start = (q0, v0)
        ua = self._u_applied
        ua[0] = u0
        ua[1] = u1
        mujoco.mj_step2(self.model, self.data)
        # The hinges' acceleration as integrated, (v_{k+1} − v_k)/h, not MuJoCo's explicit q̈:
        # with implicit damping the velocity step is h (M + h D)⁻¹ M q̈, short of h q̈ by
        # h·(h b/I)·a, and the discrete model the observers are built on (x_{k+1} = G x_k +
        # H u_k + B_dd d_k) is matched by the step the plant actually took (docs/model.md).
        # Scalar IEEE arithmetic: bit for bit what numpy's vectorised form gives.
        v1 = self._qvel.tolist()
        j0, j1 = self._dofs
        h = self._h
        qa = self._qacc_start
        qa[0] = (v1[j0] - v0[j0]) / h
        qa[1] = (v1[j1] - v0[j1]) / h
        self._k += 1
        mujoco.mj_step1(self.model, self.data)

    @property
    def _x_start(self) -> np.ndarray:
        """The state (x1, x2, x3, x4) at the last step's start; NaN before the first step."""
        if self._start is None:
            return np.full(4, np.nan)
        q0, v0 = self._start
        i0, i1 = self._qadr
        j0, j1 = self._dofs
        return np.array([q0[i0], q0[i1], v0[j0], v0[j1]])

    @property
    def u_applied(self) -> np.ndarray:
        """The input applied over the last step, after clipping to ``ctrlrange`` [N] (a copy).

        On the rig: the thrust command that acted (after the input delay); the rotors then
        deliver :attr:`thrust`.
        """
        return self._u_applied.copy()

    @property
    def thrust(self) -> np.ndarray:
        """The thrusts (F1, F2) delivered over the last step [N] (a copy)."""
        return self._thrust_view.copy()

    @property
    def rotor_speed(self) -> np.ndarray:
        """Rotor speeds (ω1, ω2) now [rad/s]; NaN on a model without rotor hinges."""
        if self.rig is None:
            return np.full(2, np.nan)
        speeds: np.ndarray = self.data.qvel[self.rig.spin_dofs].copy()
        return speeds

    def measure_rotor_speeds(self) -> np.ndarray:
        """Return what the rig's tachometers read now: the rotor speeds (ω1, ω2) [rad/s].

        The rig's optional measured output (its tachometers); NaN on a model without rotor
        hinges. Uncorrupted: no published noise figure for the tachometers is known.
        """
        return self.rotor_speed

    @property
    def motor_voltage(self) -> np.ndarray:
        """Motor voltages (V1, V2) applied over the last step [V]; NaN without a rig."""
        return np.full(2, np.nan) if self.rig is None else self.rig.voltage.copy()

    @property
    def qacc_last(self) -> np.ndarray:
        """The hinges' acceleration over the last step as integrated, (v_{k+1} − v_k)/h [rad/s²].

        Not MuJoCo's explicit q̈ at the start state: the plant integrates its damping
        implicitly, so the step it takes is (M + h D)⁻¹ M q̈ (``data.qacc`` keeps the explicit
        one).
        """
        return self._qacc_start.copy()

    @property
    def true_disturbance(self) -> np.ndarray:
        """The true lumped disturbance (d1, d2) at the last step's start [rad/s²].

        d = a − (A x + B u)[2:], with a = (v_{k+1} − v_k)/h the acceleration the integrator
        took over the step (:attr:`qacc_last`) and (A, B) the nominal model: all that the
        nominal model misses (nonlinearity, coupling, mismatch, external torques), exactly the
        d that makes the controllers' discrete model x_{k+1} = G x_k + H u_k + B_dd d_k hold.
        NaN before the first step.
        """
        return self.disturbance_from(self._qacc_start, self._x_start, self._u_applied)

    def disturbance_from(self, qacc: np.ndarray, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return q̈ − (A x + B u)[2:] for the nominal model; vectorised over leading axes."""
        nom = self.nominal
        d: np.ndarray = qacc - x @ nom.A[2:].T - u @ nom.B[2:].T
        return d

    # ---------------------------------------------------------------- linearisation
    def linearize(
        self, x: Sequence[float] | np.ndarray, u: Sequence[float] | np.ndarray, eps: float = 1e-6
    ) -> Linearization:
        """Linearise the MuJoCo plant at (x, u): continuous-time A (4×4) and B (4×2).

        The result unpacks as ``A, B``; its ``to_statespace()`` gives a python-control
        ``StateSpace`` (see :class:`trms_sim.statespace.Linearization`).

        Uses ``mjd_transitionFD`` (centred differences) on a copy of the model with implicit
        Euler damping disabled, so the discrete Jacobian is that of semi-implicit Euler,
        whose velocity rows are exactly I + Ts·∂q̈/∂(q, q̇) and Ts·∂q̈/∂u. External
        disturbances are not applied. The plant's own state is left untouched.

        On a rig with rotor dynamics the state has the rotor speeds too, x = (x1, x2, x3, x4,
        ω1, ω2), and the input is the control voltages: A is 6×6, B is 6×2 [per V]. ``x`` may
        give 4 entries (the rotors then at the steady speeds of u); ``u`` is in the plant's
        input units and fixes the operating voltages. The voltage, not a thrust command, is
        the input because the inverse thrust map's slope is infinite at zero thrust. Coulomb
        friction and the input delay are left out (neither has a derivative); see
        :meth:`linearize_quasi_static` for the 4-state form.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if self.rig is not None and self.rig.dynamic:
            A6, B6 = linearize_rig(self.rig, self.model, x, u, eps)
            return Linearization(A6, B6, x, u, self.model.opt.timestep)
        A, B = linearize_hinges(
            self.model, self.qpos_adr, self.dof_adr, self.actuator_ids, x, u, eps
        )
        return Linearization(A, B, x, u, self.model.opt.timestep)

    def linearize_quasi_static(
        self, x: Sequence[float] | np.ndarray, u: Sequence[float] | np.ndarray, eps: float = 1e-6
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linearise the rig with the rotors settled: A (4×4), B (4×2) per unit of input.

        Each rotor runs at the steady speed of its input (the static map), so the state is
        the paper's and the input the plant's u (V, or N with thrust input). B then holds
        what an input does once its rotor has settled: the thrust moment, and the rotor's
        reaction torque on the other axis. The rotor lag is what this form
        leaves out. On a model without rotor dynamics it is :meth:`linearize`.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if self.rig is None or not self.rig.dynamic:
            return self.linearize(x, u, eps)
        return linearize_rig_quasi_static(self.rig, self.model, x, u, eps)

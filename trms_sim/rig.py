"""The laboratory rig's effects on top of the paper's rigid body: `RigConfig` and `Rig`.

`models/trms_rig.xml` is `models/trms.xml` plus what the Feedback Instruments TRMS has and
eq. (2) leaves out. MuJoCo computes the physics; this module only sets the model up from the
published parameters and applies, each physics step, the two forces MuJoCo has no element
for:

* the thrust c_T±·ω|ω| along each rotor's axis at its site (through the site actuators
  ``rotor1``/``rotor2``, whose ctrl is then the actual thrust, so the thrust sensors read it);
* the aerodynamic drag torque −c_Q±·ω|ω| about the rotor axis, applied on the rotor body from
  the air (``xfrc_applied``), so that in steady state the beam feels it as the reaction torque.

What MuJoCo does by itself: each rotor is a body on its own hinge with the rotor's inertia,
driven by a ``<general>`` actuator with ctrl = motor voltage, gain k_t/R and velocity bias
−k_t·k_e/R (the back-EMF); the rotor's bearing friction is the hinge's damping; gyroscopic
and reaction torques come from the rigid-body dynamics; the cable is the vertical hinge's
stiffness and springref; Coulomb friction is ``frictionloss``; the voltage limit is the motor
actuators' ``ctrlrange``.

The controllers still command thrusts [N] (the paper's u). As the rig's software does, each
command is turned into a motor voltage through the inverse of the rotor's static thrust map,
saturated at the voltage limit, optionally after an input delay.

Parameters: Tastemirov, Lecchini-Visintini & Morales-Viviescas (2017), as carried by the
MATLAB model ``oelisei/TRMS`` (``Model/load_TRMS_Model_Parameters.m``), scaled to the
paper's thrust range as :func:`rotor_scale` describes. docs/model.md has the table.

Paper rotor ↔ rig rotor: the paper's u2 (at l_t, against gravity) is the rig's *main* rotor;
its u1 (vertical axis) is the rig's *tail* rotor.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Annotated

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "PublishedRotor",
    "MAIN_ROTOR",
    "TAIL_ROTOR",
    "RIG_CONTROL_LIMIT_V",
    "PAPER_THRUST_LIMIT_N",
    "RotorParams",
    "rotor_scale",
    "scaled_rotor",
    "ROTORS",
    "PUBLISHED_AXIS",
    "axis_torque_scale",
    "DEFAULT_CABLE_STIFFNESS_NM_PER_RAD",
    "DEFAULT_CABLE_OFFSET_RAD",
    "DEFAULT_COULOMB_FRICTION_NM",
    "RigConfig",
    "Rig",
    "RIG_JOINTS",
    "RIG_BODIES",
    "RIG_MOTORS",
]

PAPER_THRUST_LIMIT_N = 15.0
"""The paper's thrust range, |u| <= 15 N (Table 1)."""

RIG_CONTROL_LIMIT_V = 2.5
"""The rig's control-signal range ±2.5 V, which the motor drives amplify by k_u.

No stored source states it: it is the range the Feedback 33-220 is commonly operated in, and
the published parameters support it: at ±1 V the main rotor's steady thrust (0.37 N) could
not hold the identified gravity torque G_z = 0.25 N·m at l_m = 0.254 m; at 2.5 V it gives
1.14 N, i.e. 0.29 N·m. docs/model.md lists it as unsourced, with a range.
"""


@dataclass(frozen=True)
class PublishedRotor:
    """One rotor and its DC motor as identified on the rig (SI units, unscaled).

    Attributes:
        name: "main" or "tail".
        R_ohm: armature resistance [Ω].
        k_t_Nm_per_A: torque constant [N·m/A].
        k_e_V_s_per_rad: back-EMF constant [V·s/rad].
        k_u: the drive's gain from control signal to motor voltage [V/V].
        inertia_kg_m2: rotor inertia about its spin axis [kg·m²].
        viscous_Nm_s_per_rad: rotor bearing friction [N·m·s/rad].
        c_T_pos, c_T_neg: thrust coefficients for ω >= 0 and ω < 0 [N·s²/rad²].
        c_Q_pos, c_Q_neg: drag (reaction) torque coefficients [N·m·s²/rad²].
        arm_m: the rotor's lever arm on the rig [m].
    """

    name: str
    R_ohm: float
    k_t_Nm_per_A: float
    k_e_V_s_per_rad: float
    k_u: float
    inertia_kg_m2: float
    viscous_Nm_s_per_rad: float
    c_T_pos: float
    c_T_neg: float
    c_Q_pos: float
    c_Q_neg: float
    arm_m: float


# Tastemirov et al. (2017), Tables 1-2, via oelisei/TRMS Model/load_TRMS_Model_Parameters.m.
MAIN_ROTOR = PublishedRotor(
    "main", 8.0, 0.0202, 0.0202, 8.5, 1.7249e-4, 4.1993e-6,
    1.4971e-5, 8.9974e-6, 5.0582e-7, 4.5047e-7, 0.254,
)  # fmt: skip
TAIL_ROTOR = PublishedRotor(
    "tail", 8.0, 0.0202, 0.0202, 6.5, 3.2170e-5, 3.2498e-6,
    3.7755e-6, 2.3046e-6, 9.7031e-8, 9.9176e-8, 0.275,
)  # fmt: skip

PUBLISHED_AXIS = {
    # Same source. Cable stiffness C_c and Coulomb friction f_c per rig axis.
    "cable_stiffness_Nm_per_rad": 9.8664e-3,  # yaw (azimuth) axis
    "coulomb_yaw_Nm": 1.1758e-5,  # f_cφ, azimuth
    "coulomb_pitch_Nm": 4.0548e-4,  # f_cψ, elevation
    # Not in Tastemirov et al.'s tables as stored: a re-identification in a public MATLAB
    # digital twin of the TRMS (trms_params.m, "phi_0 = 0.03011 rad, neutro do cabo").
    "cable_offset_rad": 0.03011,
}


@dataclass(frozen=True)
class RotorParams:
    """One rotor as built in the rig model (scaled), and its static maps.

    Attributes:
        name: MJCF prefix, ``rotor1`` or ``rotor2``.
        published: the rig rotor it is scaled from.
        scale: the factor s of :func:`rotor_scale`.
        direction: +1 if positive spin (the stronger c_T+ direction) pushes along the thrust
            actuator's gear, −1 if against it.
        inertia_kg_m2, viscous_Nm_s_per_rad, c_T_pos, c_T_neg, c_Q_pos, c_Q_neg: scaled by s.
        gain_Nm_per_V: k_t/R_s, the motor torque per volt (R_s = R/s).
        emf_Nm_s_per_rad: k_t·k_e/R_s, the back-EMF damping.
        voltage_limit_V: k_u · RIG_CONTROL_LIMIT_V [V].
    """

    name: str
    published: PublishedRotor
    scale: float
    direction: int
    inertia_kg_m2: float
    viscous_Nm_s_per_rad: float
    c_T_pos: float
    c_T_neg: float
    c_Q_pos: float
    c_Q_neg: float
    gain_Nm_per_V: float
    emf_Nm_s_per_rad: float
    voltage_limit_V: float

    def symmetric(self) -> RotorParams:
        """Return the rotor with the c_T+, c_Q+ coefficients in both spin directions."""
        return replace(self, c_T_neg=self.c_T_pos, c_Q_neg=self.c_Q_pos)

    def steady_speed(self, voltage_V: float) -> float:
        """Return the steady rotor speed ω [rad/s] at a constant motor voltage [V].

        Solves g·V = (b + f_v)·ω + c_Q±·ω|ω| (motor torque = back-EMF, friction and drag).
        """
        c_Q = self.c_Q_pos if voltage_V >= 0 else self.c_Q_neg
        lin = self.emf_Nm_s_per_rad + self.viscous_Nm_s_per_rad
        drive = self.gain_Nm_per_V * abs(voltage_V)
        w = 2.0 * drive / (lin + math.sqrt(lin * lin + 4.0 * c_Q * drive))
        return math.copysign(w, voltage_V)

    def thrust_of_speed(self, omega_rad_s: float) -> float:
        """Thrust along the actuator's gear [N] at rotor speed ω [rad/s]."""
        c_T = self.c_T_pos if omega_rad_s >= 0 else self.c_T_neg
        return self.direction * c_T * omega_rad_s * abs(omega_rad_s)

    def static_thrust(self, voltage_V: float) -> float:
        """Return the static thrust map: steady thrust along the gear [N] at a motor voltage [V]."""
        return self.thrust_of_speed(self.steady_speed(voltage_V))

    def voltage_for_thrust(self, thrust_N: float) -> float:
        """Return the inverse static map: the motor voltage [V] whose steady thrust is ``thrust_N``.

        Not saturated; the caller clips it to the voltage limit.
        """
        s = thrust_N * self.direction
        c_T, c_Q = (self.c_T_pos, self.c_Q_pos) if s >= 0 else (self.c_T_neg, self.c_Q_neg)
        w = math.copysign(math.sqrt(abs(s) / c_T), s)
        lin = self.emf_Nm_s_per_rad + self.viscous_Nm_s_per_rad
        return (lin * w + c_Q * w * abs(w)) / self.gain_Nm_per_V

    def time_constant_s(self, omega_rad_s: float, inertia_factor: float = 1.0) -> float:
        """Return the first-order time constant [s] of the speed, linearised at ω.

        τ = I / (k_t k_e/R + f_v + 2 c_Q± |ω|): inertia over back-EMF, friction and the
        linearised drag.
        """
        c_Q = self.c_Q_pos if omega_rad_s >= 0 else self.c_Q_neg
        lin = self.emf_Nm_s_per_rad + self.viscous_Nm_s_per_rad + 2.0 * c_Q * abs(omega_rad_s)
        return inertia_factor * self.inertia_kg_m2 / lin


def _unscaled(rotor: PublishedRotor, name: str, direction: int) -> RotorParams:
    return RotorParams(
        name=name,
        published=rotor,
        scale=1.0,
        direction=direction,
        inertia_kg_m2=rotor.inertia_kg_m2,
        viscous_Nm_s_per_rad=rotor.viscous_Nm_s_per_rad,
        c_T_pos=rotor.c_T_pos,
        c_T_neg=rotor.c_T_neg,
        c_Q_pos=rotor.c_Q_pos,
        c_Q_neg=rotor.c_Q_neg,
        gain_Nm_per_V=rotor.k_t_Nm_per_A / rotor.R_ohm,
        emf_Nm_s_per_rad=rotor.k_t_Nm_per_A * rotor.k_e_V_s_per_rad / rotor.R_ohm,
        voltage_limit_V=rotor.k_u * RIG_CONTROL_LIMIT_V,
    )


def rotor_scale(rotor: PublishedRotor) -> float:
    """Return the factor s that makes the rotor's steady thrust at the voltage limit 15 N.

    s = 15 N / T_rig(+V_max), with T_rig the published rotor's steady thrust in its stronger
    (c_T+) direction at V_max = k_u · 2.5 V. The rotor is then scaled as a rotor s times
    bigger: its inertia, bearing friction, c_T± and c_Q± by s, and its motor's resistance by
    1/s (so gain k_t/R and back-EMF damping k_t k_e/R by s). Every term of the speed equation
    I ω̇ = (k_t/R)(V − k_e ω) − f_v ω − c_Q± ω|ω| is multiplied by s, so the speed response
    ω(t) to a voltage is exactly the published one: time constants, asymmetry and voltage
    map unchanged. Thrust, reaction torque, gyroscopic moment and the rotor's inertia all
    scale by s, so their ratios to one another are the rig's.
    """
    return PAPER_THRUST_LIMIT_N / _unscaled(rotor, "", 1).static_thrust(
        rotor.k_u * RIG_CONTROL_LIMIT_V
    )


def scaled_rotor(rotor: PublishedRotor, name: str, direction: int) -> RotorParams:
    """Return ``rotor`` scaled by :func:`rotor_scale` for the MJCF rotor ``name``."""
    s = rotor_scale(rotor)
    base = _unscaled(rotor, name, direction)
    return replace(
        base,
        scale=s,
        inertia_kg_m2=s * base.inertia_kg_m2,
        viscous_Nm_s_per_rad=s * base.viscous_Nm_s_per_rad,
        c_T_pos=s * base.c_T_pos,
        c_T_neg=s * base.c_T_neg,
        c_Q_pos=s * base.c_Q_pos,
        c_Q_neg=s * base.c_Q_neg,
        gain_Nm_per_V=s * base.gain_Nm_per_V,
        emf_Nm_s_per_rad=s * base.emf_Nm_s_per_rad,
    )


# rotor1 (u1, vertical axis) is the rig's tail rotor; its stronger direction pushes along +u1.
# rotor2 (u2, at l_t) is the rig's main rotor; its stronger direction lifts the beam, which in
# the paper's signs is u2 < 0 (l_t < 0), so it pushes against the gear.
ROTORS = (scaled_rotor(TAIL_ROTOR, "rotor1", +1), scaled_rotor(MAIN_ROTOR, "rotor2", -1))
"""The two rotors as built in ``models/trms_rig.xml``, in the paper's order (u1, u2)."""


def axis_torque_scale() -> tuple[float, float]:
    """Per paper axis (x1, x2): the paper's thrust moment at 15 N over the rig's at V_max.

    Cable and Coulomb torques are scaled by it, so each has the same size relative to what
    the rotor on that axis can do as on the rig. x1 is the rig's azimuth (tail rotor), x2 its
    elevation (main rotor).
    """
    from trms_sim.params import TABLE1

    paper = (abs(TABLE1.l_c + TABLE1.l_t), abs(TABLE1.l_t))
    out = []
    for arm, rot in zip(paper, (TAIL_ROTOR, MAIN_ROTOR), strict=True):
        rig_thrust = PAPER_THRUST_LIMIT_N / rotor_scale(rot)
        out.append(arm * PAPER_THRUST_LIMIT_N / (rot.arm_m * rig_thrust))
    return out[0], out[1]


_AX = axis_torque_scale()
DEFAULT_CABLE_STIFFNESS_NM_PER_RAD = PUBLISHED_AXIS["cable_stiffness_Nm_per_rad"] * _AX[0]
"""Cable stiffness on the vertical hinge (x1) [N·m/rad]: C_c scaled by the x1 torque scale."""
DEFAULT_CABLE_OFFSET_RAD = PUBLISHED_AXIS["cable_offset_rad"]
"""The cable's neutral angle on the vertical hinge [rad] (an angle: not scaled)."""
DEFAULT_COULOMB_FRICTION_NM = (
    PUBLISHED_AXIS["coulomb_yaw_Nm"] * _AX[0],
    PUBLISHED_AXIS["coulomb_pitch_Nm"] * _AX[1],
)
"""Coulomb friction on the (x1, x2) hinges [N·m], scaled by the per-axis torque scale."""

RIG_JOINTS = ("rotor1_spin", "rotor2_spin")
"""The rotor hinges of ``trms_rig.xml``, in the paper's order."""
RIG_BODIES = ("rotor1_prop", "rotor2_prop")
"""The rotor bodies."""
RIG_MOTORS = ("rotor1_motor", "rotor2_motor")
"""The DC-motor actuators (ctrl = voltage [V])."""

NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class RigConfig(BaseModel):
    """``[plant.rig]``: the rig's effects, each switchable. Defaults are the published rig.

    ``ideal = true`` switches every added effect off: the rig model then behaves as ``trms``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    ideal: bool = Field(False, description="switch every rig effect off (the model is trms)")
    rotor_dynamics: bool = Field(
        True,
        description="rotor speed as state (DC motor, inertia, drag); off: the static thrust "
        "map acts at once",
    )
    asymmetric_propellers: bool = Field(
        True, description="direction-dependent c_T, c_Q; off: the + coefficients both ways"
    )
    gyroscopic: bool = Field(
        True,
        description="rotor inertia on the rotor bodies (gyroscopic and inertial reaction "
        "torques on the beam); off: on the rotor hinges only",
    )
    reaction_torque: bool = Field(
        True,
        description="rotor drag acts from the air (the beam feels it); off: from the beam, "
        "so no steady reaction torque",
    )
    voltage_saturation: bool = Field(True, description="clip motor voltages at the limits")
    voltage_limit_V: tuple[Pos, Pos] = Field(
        (ROTORS[0].voltage_limit_V, ROTORS[1].voltage_limit_V),
        description="motor voltage limits of rotors (1, 2) [V]",
    )
    rotor_inertia_factor: Pos = Field(
        1.0, description="scales both rotors' inertia, hence their time constants (sweeps)"
    )
    cable_stiffness_Nm_per_rad: NonNeg = Field(
        DEFAULT_CABLE_STIFFNESS_NM_PER_RAD, description="cable spring on the x1 hinge; 0: none"
    )
    cable_offset_rad: Finite = Field(
        DEFAULT_CABLE_OFFSET_RAD, description="the cable spring's neutral x1 angle"
    )
    coulomb_friction_Nm: tuple[NonNeg, NonNeg] = Field(
        DEFAULT_COULOMB_FRICTION_NM, description="Coulomb friction on the (x1, x2) hinges"
    )
    input_delay_s: NonNeg = Field(
        0.0, description="command delay, rounded to physics steps (no published value)"
    )

    def effective(self) -> RigConfig:
        """Return the config with ``ideal`` applied (every effect off)."""
        if not self.ideal:
            return self
        return self.model_copy(
            update={
                "rotor_dynamics": False,
                "asymmetric_propellers": False,
                "gyroscopic": False,
                "reaction_torque": False,
                "voltage_saturation": False,
                "cable_stiffness_Nm_per_rad": 0.0,
                "coulomb_friction_Nm": (0.0, 0.0),
                "input_delay_s": 0.0,
            }
        )


_TINY = 1e-12  # kg·m²: a compiled body needs a positive inertia; this one weighs nothing.
_SPIN_ARMATURE_OFF = 1e-6  # kg·m²: keeps an unused rotor hinge well-conditioned, decoupled.


def _id(m: mujoco.MjModel, obj: mujoco.mjtObj, name: str, path: object) -> int:
    i = int(mujoco.mj_name2id(m, obj, name))
    if i < 0:
        raise ValueError(f"{path}: the rig model has no {obj.name[6:].lower()} named {name!r}")
    return i


class Rig:
    """The rig's effects on a loaded ``trms_rig`` MjModel: set up once, applied each step.

    Args:
        model: the MjModel (modified in place: inertias, gains, limits, cable, friction).
        config: the ``[plant.rig]`` settings.
        thrust_actuators: ids of the site actuators ``rotor1``, ``rotor2``.
        beam_dofs: dof addresses of (x1, x2).
        beam_qpos: qpos addresses of (x1, x2).
        path: model path, for error messages.

    Raises:
        ValueError: if the model lacks a rotor hinge, body or motor.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        config: RigConfig,
        thrust_actuators: tuple[int, int],
        beam_dofs: np.ndarray,
        beam_qpos: np.ndarray,
        path: object = "trms_rig",
    ) -> None:
        m = model
        self.config = config
        self._args = (thrust_actuators, np.array(beam_dofs), np.array(beam_qpos), path)
        cfg = self.cfg = config.effective()
        self.rotors = tuple(r if cfg.asymmetric_propellers else r.symmetric() for r in ROTORS)
        self.joints = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, n, path) for n in RIG_JOINTS]
        self.bodies = [_id(m, mujoco.mjtObj.mjOBJ_BODY, n, path) for n in RIG_BODIES]
        self.motors = [_id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n, path) for n in RIG_MOTORS]
        self.spin_dofs = [int(m.jnt_dofadr[j]) for j in self.joints]
        self.thrust_actuators = tuple(int(a) for a in thrust_actuators)
        self.dt = float(m.opt.timestep)
        self.delay_steps = int(round(cfg.input_delay_s / self.dt))
        self.dynamic = cfg.rotor_dynamics
        f = cfg.rotor_inertia_factor
        for i, rot in enumerate(self.rotors):
            b, dof, act = self.bodies[i], self.spin_dofs[i], self.motors[i]
            axis = np.abs(m.jnt_axis[self.joints[i]])
            inertia = f * rot.inertia_kg_m2
            if self.dynamic and cfg.gyroscopic:
                # A thin disc: axial I, transverse I/2 (the least MuJoCo's triangle rule allows).
                m.body_inertia[b] = np.where(axis > 0.5, inertia, inertia / 2)
                m.dof_armature[dof] = 0.0
            elif self.dynamic:
                # The inertia seen by the rotor hinge alone: no gyroscopic, no inertial reaction.
                m.body_inertia[b] = _TINY
                m.dof_armature[dof] = inertia
            else:
                m.body_inertia[b] = _TINY
                m.dof_armature[dof] = _SPIN_ARMATURE_OFF
            on = self.dynamic
            m.dof_damping[dof] = rot.viscous_Nm_s_per_rad if on else 0.0
            m.actuator_gainprm[act, 0] = rot.gain_Nm_per_V if on else 0.0
            m.actuator_biasprm[act, :3] = (0.0, 0.0, -rot.emf_Nm_s_per_rad if on else 0.0)
            m.actuator_ctrlrange[act] = (-cfg.voltage_limit_V[i], cfg.voltage_limit_V[i])
            m.actuator_ctrllimited[act] = int(cfg.voltage_saturation)
            # The thrust actuators carry the actual thrust, not a command: MuJoCo must not clip
            # it (the commands are clipped by the plant before the rig sees them).
            m.actuator_ctrllimited[self.thrust_actuators[i]] = 0
        yaw_dof, pitch_dof = int(beam_dofs[0]), int(beam_dofs[1])
        yaw_jnt = int(m.dof_jntid[yaw_dof])
        m.jnt_stiffness[yaw_jnt] = cfg.cable_stiffness_Nm_per_rad
        m.qpos_spring[int(beam_qpos[0])] = cfg.cable_offset_rad
        m.dof_frictionloss[yaw_dof] = cfg.coulomb_friction_Nm[0]
        m.dof_frictionloss[pitch_dof] = cfg.coulomb_friction_Nm[1]
        self._vlim = tuple(
            float(v) if cfg.voltage_saturation else math.inf for v in cfg.voltage_limit_V
        )
        # Per rotor, the numbers the per-step code needs, as Python floats: at 1 kHz attribute
        # and numpy-scalar look-ups would cost more than MuJoCo's own step.
        self._k = tuple(
            (
                float(r.direction),
                r.c_T_pos,
                r.c_T_neg,
                r.c_Q_pos,
                r.c_Q_neg,
                r.emf_Nm_s_per_rad + r.viscous_Nm_s_per_rad,
                r.gain_Nm_per_V,
                self._vlim[i],
            )
            for i, r in enumerate(self.rotors)
        )
        self._kv = (*self._k[0][:5], *self._k[1][:5])  # one flat unpack per step is cheapest
        self._ka = (*self._k[0], *self._k[1])
        self._ctrl_idx = np.array([*self.thrust_actuators, *self.motors])
        self.reaction_from_air = cfg.reaction_torque
        self._bound = None
        self._out = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # V1, V2, F1, F2, ω1, ω2
        self.voltage_out = np.zeros(2)
        """The motor voltages (V1, V2) of the last step [V], updated in place (a live view)."""
        self.reset()

    @property
    def voltage(self) -> np.ndarray:
        """Motor voltages applied over the last step [V]."""
        return np.array(self._out[0:2])

    @property
    def thrust(self) -> np.ndarray:
        """Thrusts along the actuators' gear applied over the last step [N]."""
        return np.array(self._out[2:4])

    @property
    def omega(self) -> np.ndarray:
        """Rotor speeds at the last step's start [rad/s] (0 without rotor dynamics)."""
        return np.array(self._out[4:6])

    def reset(self) -> None:
        """Empty the delay buffer (commands before t = 0 are zero) and the outputs."""
        self._buffer: deque[tuple[float, float]] = deque(
            [(0.0, 0.0)] * self.delay_steps, maxlen=self.delay_steps + 1
        )
        self._out = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.voltage_out[:] = 0.0

    def delay_state(self) -> np.ndarray:
        """Return the commands still in the delay buffer, oldest first: (delay_steps, 2) [N]."""
        return np.array(self._buffer, dtype=float).reshape(self.delay_steps, 2)

    def set_delay_state(self, pending: np.ndarray) -> None:
        """Refill the delay buffer from :meth:`delay_state`'s array (oldest first) [N]."""
        pending = np.asarray(pending, dtype=float).reshape(self.delay_steps, 2)
        self._buffer.clear()
        self._buffer.extend((float(a), float(b)) for a, b in pending)

    def delayed(self, u0: float, u1: float) -> tuple[float, float]:
        """Push the command (u1, u2) [N] and return the one that acts now (d steps old)."""
        if self.delay_steps == 0:
            return u0, u1
        self._buffer.append((u0, u1))
        return self._buffer.popleft()

    def saturate(self, i: int, voltage_V: float) -> float:
        """Clip a voltage [V] to rotor i's limit (no-op when saturation is off)."""
        lim = self._vlim[i]
        return -lim if voltage_V < -lim else lim if voltage_V > lim else voltage_V

    def apply(self, data: mujoco.MjData, u0: float, u1: float) -> None:
        """Set this step's motor voltages, thrusts and drag torques from the commands [N].

        Called with the (clipped, delayed) thrust commands after ``mj_step1`` and before
        ``mj_step2``; the thrust and drag use the rotor speeds at the step's start.
        """
        s0, cTp0, cTn0, cQp0, cQn0, lin0, g0, lim0, s1, cTp1, cTn1, cQp1, cQn1, lin1, g1, lim1 = (
            self._ka
        )
        # The inverse static map (RotorParams.voltage_for_thrust), inlined for speed.
        s = u0 * s0
        if s >= 0:
            w = math.sqrt(s / cTp0)
            v0 = (lin0 * w + cQp0 * w * w) / g0
        else:
            w = -math.sqrt(-s / cTn0)
            v0 = (lin0 * w - cQn0 * w * w) / g0
        s = u1 * s1
        if s >= 0:
            w = math.sqrt(s / cTp1)
            v1 = (lin1 * w + cQp1 * w * w) / g1
        else:
            w = -math.sqrt(-s / cTn1)
            v1 = (lin1 * w - cQn1 * w * w) / g1
        v0 = -lim0 if v0 < -lim0 else lim0 if v0 > lim0 else v0
        v1 = -lim1 if v1 < -lim1 else lim1 if v1 > lim1 else v1
        if self.dynamic:
            self.apply_voltage(data, v0, v1)
            return
        # No rotor state: the static map acts at once (saturated like the voltage).
        f0 = u0 if lim0 == math.inf else self.rotors[0].static_thrust(v0)
        f1 = u1 if lim1 == math.inf else self.rotors[1].static_thrust(v1)
        if data is not self._bound:
            self._bind(data)
        ctrl = self._views[0]
        t0, t1 = self.thrust_actuators
        ctrl[t0] = f0
        ctrl[t1] = f1
        self._out = (v0, v1, f0, f1, 0.0, 0.0)
        vo = self.voltage_out
        vo[0] = v0
        vo[1] = v1

    def _bind(self, data: mujoco.MjData) -> None:
        # Views into MjData stay valid for its life; each `data.ctrl` access builds a new one.
        self._bound = data
        self._views = (data.ctrl, data.qvel, data.xaxis, data.xfrc_applied, data.qfrc_applied)
        # The rotor axes as one view and xfrc_applied as a flat view, so the drag torques of
        # both rotors are one tolist and six scalar stores (consecutive ids, as in
        # trms_rig.xml, and a contiguous xfrc_applied, whose reshape is then a view).
        b, j = self.bodies, self.joints
        self._axes: np.ndarray | None = None
        self._xfrc_flat: np.ndarray | None = None
        xfrc = data.xfrc_applied
        if b[1] == b[0] + 1 and j[1] == j[0] + 1 and xfrc.flags.c_contiguous:
            self._axes = data.xaxis[j[0] : j[1] + 1]
            self._xfrc_flat = xfrc.reshape(-1)
            self._drag_at = 6 * b[0] + 3  # rotor 0's torque in the flat view; rotor 1's +6
        self._full = len(self._ctrl_idx) == data.ctrl.shape[0] and np.array_equal(
            self._ctrl_idx, np.arange(4)
        )

    def apply_voltage(self, data: mujoco.MjData, v0: float, v1: float) -> None:
        """Set the motor voltages [V], and the thrusts and drag torques from the rotor speeds.

        Needs the kinematics of this instant (``xaxis``), as after ``mj_step1``.
        """
        if data is not self._bound:
            self._bind(data)
        ctrl, qvel, xaxis, xfrc, qfrc = self._views
        d0, d1 = self.spin_dofs
        speeds = qvel.tolist()  # one call for both rotor speeds, as Python floats
        w0 = speeds[d0]
        w1 = speeds[d1]
        s0, cTp0, cTn0, cQp0, cQn0, s1, cTp1, cTn1, cQp1, cQn1 = self._kv
        f0 = s0 * (cTp0 if w0 >= 0 else cTn0) * w0 * abs(w0)
        f1 = s1 * (cTp1 if w1 >= 0 else cTn1) * w1 * abs(w1)
        q0 = -(cQp0 if w0 >= 0 else cQn0) * w0 * abs(w0)
        q1 = -(cQp1 if w1 >= 0 else cQn1) * w1 * abs(w1)
        if self._full:
            # Four scalar stores: a fraction of assigning a tuple to the slice.
            ctrl[0] = f0
            ctrl[1] = f1
            ctrl[2] = v0
            ctrl[3] = v1
        else:
            ctrl[self._ctrl_idx] = (f0, f1, v0, v1)
        if self.reaction_from_air:
            # From the air onto the rotor body: J^T carries it to the beam's hinges too.
            if self._xfrc_flat is not None and self._axes is not None:
                # Scalar products into the two torque rows: the same floats as the ufunc's,
                # without its call overhead on a 2×3 array.
                (a0, a1, a2), (c0, c1, c2) = self._axes.tolist()
                flat, o = self._xfrc_flat, self._drag_at  # xfrc_applied, flat; row 0's torque
                flat[o] = a0 * q0
                flat[o + 1] = a1 * q0
                flat[o + 2] = a2 * q0
                flat[o + 6] = c0 * q1
                flat[o + 7] = c1 * q1
                flat[o + 8] = c2 * q1
            else:
                b0, b1 = self.bodies
                j0, j1 = self.joints
                xfrc[b0, 3:6] = xaxis[j0] * q0
                xfrc[b1, 3:6] = xaxis[j1] * q1
        else:
            # From the beam onto the rotor (a joint torque): the beam feels the opposite,
            # which cancels the motor's reaction in steady state.
            qfrc[d0] = q0
            qfrc[d1] = q1
        self._out = (v0, v1, f0, f1, w0, w1)
        vo = self.voltage_out
        vo[0] = v0
        vo[1] = v1

    # ---------------------------------------------------------------- linearisation
    def _derivative_fn(
        self, model: mujoco.MjModel
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """Return f(x6, v) -> ẋ6 (continuous time) on a private copy of ``model``."""
        m = copy.deepcopy(model)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
        d = mujoco.MjData(m)
        acts, dofs, qpos, path = self._args
        twin = Rig(m, self.config, acts, dofs, qpos, path)
        spin = twin.spin_dofs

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

    def linearize(
        self, model: mujoco.MjModel, x: np.ndarray, u: np.ndarray, eps: float = 1e-6
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linearise the rig with rotor states: A (6×6), B (6×2) per V (see Plant.linearize).

        Central differences of the continuous-time ẋ from ``mj_forward`` on a copy of the
        model, x = (x1, x2, x3, x4, ω1, ω2); x may have 4 entries (the rotors then at the
        steady speeds of the thrust command u [N], which fixes the operating voltages).
        Coulomb friction and the input delay are left out (neither has a derivative).
        """
        v = np.array(
            [self.saturate(i, r.voltage_for_thrust(float(u[i]))) for i, r in enumerate(self.rotors)]
        )
        if x.shape == (4,):
            w = [r.steady_speed(vi) for r, vi in zip(self.rotors, v, strict=True)]
            x = np.concatenate([x, w])
        if x.shape != (6,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be 4 or 6 finite numbers (x1..x4[, ω1, ω2]), got {x!r}")
        # The rotor speeds are of order 100 rad/s: a step relative to each state's size.
        return _central_jacobians(
            self._derivative_fn(model), x, v, eps * np.maximum(1.0, np.abs(x)), eps
        )

    def linearize_quasi_static(
        self, model: mujoco.MjModel, x: np.ndarray, u: np.ndarray, eps: float = 1e-6
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linearise with each rotor settled at its command's speed: A (4×4), B (4×2) per N.

        See Plant.linearize_quasi_static. The voltage is not saturated here.
        """
        f = self._derivative_fn(model)
        rotors = self.rotors

        def g(xb: np.ndarray, ub: np.ndarray) -> np.ndarray:
            w, v = [], []
            for r, ui in zip(rotors, ub, strict=True):
                s = float(ui) * r.direction
                w.append(math.copysign(math.sqrt(abs(s) / (r.c_T_pos if s >= 0 else r.c_T_neg)), s))
                v.append(r.voltage_for_thrust(float(ui)))
            out: np.ndarray = f(np.concatenate([xb, w]), np.array(v))[:4]
            return out

        return _central_jacobians(g, x, u, np.full(4, eps), eps)


def _central_jacobians(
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

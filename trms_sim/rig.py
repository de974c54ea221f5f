"""The laboratory rig, Feedback Instruments 33-220, at its own scale: `Rig`, its physics per step.

`models/trms_rig.xml` is the rig's body tree: a yaw frame on the vertical hinge, the beam (the
whole pitching assembly: its mass at the offset centre of mass and its full inertia tensor)
on the horizontal hinge, and the two rotors as spinning bodies on their own hinges, each
driven by a DC-motor ``<general>`` actuator (ctrl = armature voltage, gain k_t/R, velocity
bias −k_t·k_e/R, the back-EMF). MuJoCo's rigid-body dynamics then are the Euler–Lagrange form
of the nonlinear model of Tastemirov, Lecchini-Visintini & Morales-Viviescas (2017): the
gyroscopic, reaction and inertial couplings come out of the body tree, not from formulas
(docs/model.md derives it; tests/test_rig.py checks it against an independent integration).

`Rig` sets the model up from a named parameter set (:mod:`trms_sim.rig_parameters`) with the
``[plant.rig]`` settings (:mod:`trms_sim.rig_config`), through :mod:`trms_sim.rig_model`, and
applies, each physics step, the two forces MuJoCo has no element for:

* the thrust c_T±·ω|ω| along each rotor's axis at its site (through the site actuators
  ``rotor1``/``rotor2``, whose ctrl is then the actual thrust, so the thrust sensors read it);
* the aerodynamic drag torque −c_Q±·ω|ω| about the rotor axis, applied on the rotor body from
  the air (``xfrc_applied``), so that the beam feels it as the reaction torque.

The plant's input is the rig's: the two control voltages u = (u1, u2) in [−2.5, 2.5] V (u1
the tail rotor, u2 the main rotor), which the drives amplify by k_u into armature voltages;
or, with ``input = "thrust"``, thrust commands [N] turned into voltages by the inverse of the
static thrust map, as a rig's software would.

Project order ↔ Tastemirov et al.'s symbols: x1 = φ (azimuth, the vertical hinge), x2 = ψ
(elevation; 0 with the beam level, positive raising the main rotor), rotor 1 = the tail rotor
(ω_t), rotor 2 = the main rotor (ω_m).
"""

from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np

from trms_sim.mjcf import RIG_BODIES, RIG_JOINTS, RIG_MOTORS
from trms_sim.rig_config import RigConfig
from trms_sim.rig_model import (
    BEAM_MASS_KG,
    RotorSites,
    setup_beam,
    setup_hinges,
    setup_rotors,
    voltage_limits,
)

# The rig's public names that callers have long imported from here: the parameters and the
# settings live in their own modules (rig_parameters, rig_config, rig_model, mjcf).
from trms_sim.rig_parameters import (
    DEFAULT_PARAMETERS,
    MAIN_ROTOR,
    PARAMETER_SETS,
    RIG_CONTROL_LIMIT_V,
    ROTORS,
    TAIL_ROTOR,
    RotorParams,
)

__all__ = [
    "Rig",
    "RigConfig",
    "BEAM_MASS_KG",
    "DEFAULT_PARAMETERS",
    "MAIN_ROTOR",
    "PARAMETER_SETS",
    "RIG_CONTROL_LIMIT_V",
    "ROTORS",
    "TAIL_ROTOR",
]


def _id(m: mujoco.MjModel, obj: mujoco.mjtObj, name: str, path: object) -> int:
    i = int(mujoco.mj_name2id(m, obj, name))
    if i < 0:
        raise ValueError(f"{path}: the rig model has no {obj.name[6:].lower()} named {name!r}")
    return i


class Rig:
    """The rig on a loaded ``trms_rig`` MjModel: set up once, applied each step.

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
        self.config = self.cfg = cfg = config
        self.beam_dofs, self.beam_qpos = np.array(beam_dofs), np.array(beam_qpos)
        self._path = path
        p = self.params = cfg.parameter_set
        base = (RotorParams.of(p.tail, "rotor1"), RotorParams.of(p.main, "rotor2"))
        self.rotors = tuple(r if cfg.asymmetric_propellers else r.symmetric() for r in base)
        self.joints = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, n, path) for n in RIG_JOINTS]
        self.bodies = [_id(m, mujoco.mjtObj.mjOBJ_BODY, n, path) for n in RIG_BODIES]
        self.motors = [_id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n, path) for n in RIG_MOTORS]
        self.spin_dofs = [int(m.jnt_dofadr[j]) for j in self.joints]
        self.thrust_actuators = (int(thrust_actuators[0]), int(thrust_actuators[1]))
        self.dt = float(m.opt.timestep)
        self.delay_steps = int(round(cfg.input_delay_s / self.dt))
        self.dynamic = cfg.rotor_dynamics
        self.voltage_input = cfg.input == "voltage"
        sites = RotorSites(self.joints, self.bodies, self.motors, self.spin_dofs,
                           self.thrust_actuators)  # fmt: skip
        built = setup_rotors(m, self.rotors, sites, cfg)
        # BEAM_MASS_KG read from this module: a test sets it here to show the mass is inert.
        setup_beam(m, p, cfg, self.rotors, built, beam_dofs, BEAM_MASS_KG)
        hinges = setup_hinges(m, p, cfg, beam_dofs, beam_qpos)
        self.cable_stiffness_Nm_per_rad = hinges.cable_stiffness_Nm_per_rad
        self.cable_offset_rad = hinges.cable_offset_rad
        self.coulomb_friction_Nm = hinges.coulomb_friction_Nm
        self.locked_dofs = hinges.locked_dofs
        self.stribeck = hinges.stribeck
        self._init_step_constants()
        self.reaction_from_air = cfg.reaction_torque
        self._bound = None
        self._friction_rows: tuple[int, ...] | None = None
        self._rows_of: mujoco.MjData | None = None
        self._out = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # V1, V2, F1, F2, ω1, ω2
        self.voltage_out = np.zeros(2)
        """The armature voltages (V1, V2) of the last step [V], updated in place (a live view)."""
        self.reset()

    def _init_step_constants(self) -> None:
        """Keep the numbers the per-step code needs as Python floats, in flat tuples.

        At 1 kHz, attribute and numpy-scalar look-ups would cost more than MuJoCo's own step.
        """
        self._vlim = voltage_limits(self.rotors, self.cfg)
        ku = (self.rotors[0].k_u, self.rotors[1].k_u)
        self._ku = ku
        self._kul = (*ku, *self._vlim)
        self._voltage_fast = self.voltage_input and self.dynamic
        self._k = tuple(
            (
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
        self._kv = (*self._k[0][:4], *self._k[1][:4])  # one flat unpack per step is cheapest
        self._ka = (*self._k[0], *self._k[1])
        self._ctrl_idx = np.array([*self.thrust_actuators, *self.motors])

    def on_model(self, model: mujoco.MjModel) -> Rig:
        """Return this rig set up on another ``trms_rig`` model (a copy, for linearisation)."""
        return Rig(model, self.config, self.thrust_actuators, self.beam_dofs, self.beam_qpos,
                   self._path)  # fmt: skip

    @property
    def drive_gains(self) -> tuple[float, float]:
        """The drives' gains k_u (armature volts per control volt) of (rotor 1, rotor 2)."""
        return self._ku

    @property
    def input_limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The plant's input range per input, ((low1, high1), (low2, high2)).

        Voltage input: ±2.5 V; thrust input: the steady thrust at ∓ the voltage limit [N] (the
        weaker direction gives less); ±inf without saturation.
        """
        if not self.cfg.voltage_saturation:
            return (-math.inf, math.inf), (-math.inf, math.inf)
        if self.voltage_input:
            lim = RIG_CONTROL_LIMIT_V
            return (-lim, lim), (-lim, lim)
        a, b = (
            (r.static_thrust(-r.voltage_limit_V), r.static_thrust(r.voltage_limit_V))
            for r in self.rotors
        )
        return a, b

    def armature_voltages(self, u: np.ndarray) -> np.ndarray:
        """Return the armature voltages [V] that the plant input ``u`` (its units) makes."""
        u = np.asarray(u, dtype=float)
        if self.voltage_input:
            return np.array([k * ui for k, ui in zip(self._ku, u, strict=True)])
        return np.array(
            [self.saturate(i, r.voltage_for_thrust(float(u[i]))) for i, r in enumerate(self.rotors)]
        )

    @property
    def voltage(self) -> np.ndarray:
        """Armature voltages applied over the last step [V]."""
        return np.array(self._out[0:2])

    @property
    def thrust(self) -> np.ndarray:
        """Thrusts along the rotors' axes applied over the last step [N]."""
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
        """Return the commands still in the delay buffer, oldest first: (delay_steps, 2)."""
        return np.array(self._buffer, dtype=float).reshape(self.delay_steps, 2)

    def set_delay_state(self, pending: np.ndarray) -> None:
        """Refill the delay buffer from :meth:`delay_state`'s array (oldest first)."""
        pending = np.asarray(pending, dtype=float).reshape(self.delay_steps, 2)
        self._buffer.clear()
        self._buffer.extend((float(a), float(b)) for a, b in pending)

    def delayed(self, u0: float, u1: float) -> tuple[float, float]:
        """Push the command (u1, u2) and return the one that acts now (d steps old)."""
        if self.delay_steps == 0:
            return u0, u1
        self._buffer.append((u0, u1))
        return self._buffer.popleft()

    def saturate(self, i: int, voltage_V: float) -> float:
        """Clip an armature voltage [V] to rotor i's limit (no-op when saturation is off)."""
        lim = self._vlim[i]
        return -lim if voltage_V < -lim else lim if voltage_V > lim else voltage_V

    def apply(self, data: mujoco.MjData, u0: float, u1: float) -> None:
        """Set this step's motor voltages, thrusts and drag torques from the inputs.

        ``u0, u1`` are the plant's (clipped, delayed) inputs: control voltages [V] or thrust
        commands [N]. Called after ``mj_step1`` and before ``mj_step2``; the thrust and drag
        use the rotor speeds at the step's start, the stick-slip friction the hinge speeds.
        """
        if self.stribeck:
            self.apply_static_friction(data)
        if self._voltage_fast:
            # The default rig: the drives' gain, the armature limit, the rotors' own step.
            k0, k1, lim0, lim1 = self._kul
            v0 = k0 * u0
            v1 = k1 * u1
            v0 = -lim0 if v0 < -lim0 else lim0 if v0 > lim0 else v0
            v1 = -lim1 if v1 < -lim1 else lim1 if v1 > lim1 else v1
            self.apply_voltage(data, v0, v1)
            return
        cTp0, cTn0, cQp0, cQn0, lin0, g0, lim0, cTp1, cTn1, cQp1, cQn1, lin1, g1, lim1 = self._ka
        if self.voltage_input:
            k0, k1 = self._ku
            v0 = k0 * u0
            v1 = k1 * u1
        else:
            # The inverse static map (RotorParams.voltage_for_thrust), inlined for speed.
            if u0 >= 0:
                w = math.sqrt(u0 / cTp0)
                v0 = (lin0 * w + cQp0 * w * w) / g0
            else:
                w = -math.sqrt(-u0 / cTn0)
                v0 = (lin0 * w - cQn0 * w * w) / g0
            if u1 >= 0:
                w = math.sqrt(u1 / cTp1)
                v1 = (lin1 * w + cQp1 * w * w) / g1
            else:
                w = -math.sqrt(-u1 / cTn1)
                v1 = (lin1 * w - cQn1 * w * w) / g1
        v0 = -lim0 if v0 < -lim0 else lim0 if v0 > lim0 else v0
        v1 = -lim1 if v1 < -lim1 else lim1 if v1 > lim1 else v1
        if self.dynamic:
            self.apply_voltage(data, v0, v1)
            return
        # No rotor state: the static map acts at once (saturated like the voltage).
        f0 = u0 if lim0 == math.inf and not self.voltage_input else self.rotors[0].static_thrust(v0)
        f1 = u1 if lim1 == math.inf and not self.voltage_input else self.rotors[1].static_thrust(v1)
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

    def apply_static_friction(self, data: mujoco.MjData) -> None:
        """Set this step's dry-friction level on each stick-slip hinge from its speed v.

        f(v) = f_c + (f_s − f_c)·exp(−(v/v_s)²), the Stribeck curve, becomes the bound of the
        hinge's friction row in MuJoCo's constraint solver (``efc_frictionloss``; the rows are
        made in ``mj_step1`` from ``dof_frictionloss``), so the solver holds a hinge at rest
        against up to f_s and a sliding one feels f(v), which falls to f_c once |v| ≫ v_s.
        Needs this step's constraint rows, as after ``mj_step1``.
        """
        speeds = data.qvel.tolist()
        bound = data.efc_frictionloss
        rows = self._friction_rows
        if rows is None or data is not self._rows_of:
            rows = self._find_friction_rows(data)
        for (dof, f_c, df, inv_vs2), row in zip(self.stribeck, rows, strict=True):
            v = speeds[dof]
            bound[row] = f_c + df * math.exp(-v * v * inv_vs2)

    def _find_friction_rows(self, data: mujoco.MjData) -> tuple[int, ...]:
        """Return each stick-slip hinge's friction row in this step's constraints.

        MuJoCo makes the dof friction rows in dof order after the equality rows (the rig has
        none) and keeps them in place while ``dof_frictionloss`` stays positive, so the rows
        found once hold for every later step of the same MjData.
        """
        friction_dof = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)
        rows = []
        for dof, *_ in self.stribeck:
            found = np.flatnonzero((data.efc_type == friction_dof) & (data.efc_id == dof))
            if len(found) != 1:
                raise RuntimeError(f"the rig's dof {dof} has {len(found)} friction rows, not 1")
            rows.append(int(found[0]))
        found_rows = tuple(rows)
        self._friction_rows, self._rows_of = found_rows, data
        return found_rows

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
        """Set the armature voltages [V], and the thrusts and drag torques from the rotor speeds.

        Needs the kinematics of this instant (``xaxis``), as after ``mj_step1``.
        """
        if data is not self._bound:
            self._bind(data)
        ctrl, qvel, xaxis, xfrc, qfrc = self._views
        d0, d1 = self.spin_dofs
        speeds = qvel.tolist()  # one call for both rotor speeds, as Python floats
        w0 = speeds[d0]
        w1 = speeds[d1]
        cTp0, cTn0, cQp0, cQn0, cTp1, cTn1, cQp1, cQn1 = self._kv
        f0 = (cTp0 if w0 >= 0 else cTn0) * w0 * abs(w0)
        f1 = (cTp1 if w1 >= 0 else cTn1) * w1 * abs(w1)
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

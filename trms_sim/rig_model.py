"""The rig's MjModel set up from a parameter set: rotors, beam body, hinges (once, at load).

``models/trms_rig.xml`` holds the body tree with placeholder values; these functions write the
identified ones into the compiled model: each rotor's inertia, motor gain, back-EMF and
voltage range, the beam's mass, offset centre of mass and full inertia tensor about the pivot,
and the hinges' friction, cable spring and locks. The per-step forces are :mod:`trms_sim.rig`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from trms_sim.rig_config import RigConfig
from trms_sim.rig_parameters import RigParameters, RotorParams

__all__ = [
    "LOCK_ARMATURE",
    "BEAM_MASS_KG",
    "RotorSites",
    "HingeSetup",
    "beam_inertia_about_pivot",
    "set_inertial",
    "setup_rotors",
    "setup_beam",
    "setup_hinges",
]

LOCK_ARMATURE = 1e30
"""The armature [kg·m²] that locks a hinge (``[plant.rig] locked``).

With it the hinge's acceleration is (generalised force) / 1e30, below 1e-25 rad/s² for any
torque the rig produces, and its inertial coupling to the other hinges, M_rl M_ll⁻¹ M_lr, is
below 1e-33 kg·m²: the remaining hinges' dynamics are those of the model with the hinge
welded, to double precision. A joint removed from the MjSpec would change the state layout
every consumer of the plant relies on (x = (x1, x2, x3, x4)).
"""

_TINY = 1e-12  # kg·m²: a compiled body needs a positive inertia; this one weighs nothing.
_SPIN_ARMATURE_OFF = 1e-6  # kg·m²: keeps an unused rotor hinge well-conditioned, decoupled.
_YAW_FRAME_INERTIA = 1e-6  # kg·m²: the yaw frame's own share of I_φ (not identified; see below)
BEAM_MASS_KG = 1.0
"""The pitching assembly's mass [kg]. Not identified: only m·g·r_c = (G_y, G_z) and the
inertia about the pivot enter the dynamics (the pivot is fixed), so any mass gives the same
motion; tests/test_rig.py checks that. 1 kg puts the centre of mass 15 mm along and 26 mm
below the beam."""


def beam_inertia_about_pivot(
    p: RigParameters, rotor_inertia: tuple[float, float], transverse: tuple[float, float]
) -> np.ndarray:
    """Return the beam body's inertia tensor about the pivot, in the beam frame [kg·m²].

    The beam frame: x along the beam to the main rotor, y the negative pitch axis, z the main
    rotor's axis. The body tree's kinetic energy equals Tastemirov et al.'s when the beam's
    tensor, plus the rotors' spin (I_t about y, I_m about z) and transverse inertias
    (``transverse``: the tail rotor's about x and z, the main rotor's about x and y), gives
    T's coefficients: ψ̇²: I_yy + I_t + I_tr,m = I_ψ; φ̇²: the constant part I_xx + I_tr,m +
    I_tr,t + I_yaw-frame = I_φ and the cos²ψ part I_zz + I_m − I_xx − I_tr,m = I_c; ψ̇φ̇:
    I_xy = H_y, I_yz = H_z, I_xz = 0 (docs/model.md "The rig's body tree").

    Args:
        p: the parameter set.
        rotor_inertia: (I_t, I_m), the rotors' spin-axis inertias as built [kg·m²].
        transverse: (I_tr,t, I_tr,m), their transverse inertias as built [kg·m²].
    """
    i_t, i_m = rotor_inertia
    tr_t, tr_m = transverse
    ixx = p.I_phi - tr_m - tr_t - _YAW_FRAME_INERTIA
    iyy = p.I_psi - i_t - tr_m
    izz = p.I_c - i_m + tr_m + ixx
    return np.array([[ixx, p.H_y, 0.0], [p.H_y, iyy, p.H_z], [0.0, p.H_z, izz]])


def set_inertial(
    m: mujoco.MjModel, body: int, mass: float, com: np.ndarray, tensor_pivot: np.ndarray
) -> None:
    """Give ``body`` a mass at ``com`` whose inertia about the body origin is ``tensor_pivot``.

    MuJoCo stores the inertia about the centre of mass in principal axes: the parallel-axis
    term is removed and the tensor diagonalised. The compiler's triangle-inequality check is
    bypassed on purpose (see :func:`beam_inertia_about_pivot` and docs/model.md): the
    identified sets are not a realisable rigid body, and MuJoCo's dynamics need only a
    positive-definite tensor.

    Raises:
        ValueError: the inertia about the centre of mass is not positive definite.
    """
    r = np.asarray(com, dtype=float)
    about_com = tensor_pivot - mass * (float(r @ r) * np.eye(3) - np.outer(r, r))
    vals, vecs = np.linalg.eigh(about_com)
    if np.any(vals <= 0):
        raise ValueError(f"the beam's inertia about its centre of mass is not positive: {vals}")
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, vecs.ravel())
    m.body_mass[body] = mass
    m.body_ipos[body] = r
    m.body_inertia[body] = vals
    m.body_iquat[body] = quat
    # The compiler marked frames that coincided (body_sameframe) and simple bodies, and MuJoCo
    # then skips the inertial frame's transform: not true of the frame set here.
    m.body_sameframe[body] = 0
    m.body_simple[body] = 0


@dataclass(frozen=True)
class RotorSites:
    """Where the two rotors sit in the compiled model, in the project's order (tail, main).

    Attributes:
        joints: the rotor hinges' joint ids.
        bodies: the rotor bodies' ids.
        motors: the DC-motor actuators' ids (ctrl = armature voltage [V]).
        spin_dofs: the rotor hinges' dof addresses (ω1, ω2 in ``qvel``).
        thrust_actuators: the site actuators ``rotor1``, ``rotor2`` (ctrl = thrust [N]).
    """

    joints: Sequence[int]
    bodies: Sequence[int]
    motors: Sequence[int]
    spin_dofs: Sequence[int]
    thrust_actuators: Sequence[int]


def setup_rotors(
    m: mujoco.MjModel, rotors: Sequence[RotorParams], sites: RotorSites, cfg: RigConfig
) -> tuple[list[float], list[float]]:
    """Write each rotor's inertia, motor and voltage range into ``m``.

    Returns:
        The rotors' (spin, transverse) inertias as built on their bodies [kg·m²]; zeros where
        the inertia sits on the hinge instead (no gyroscopic effect, or no rotor dynamics).
    """
    dynamic = cfg.rotor_dynamics
    f = cfg.rotor_inertia_factor
    spin, trans = [0.0, 0.0], [0.0, 0.0]
    for i, rot in enumerate(rotors):
        b, dof, act = sites.bodies[i], sites.spin_dofs[i], sites.motors[i]
        axis = np.abs(m.jnt_axis[sites.joints[i]])
        inertia = f * rot.inertia_kg_m2
        if dynamic and cfg.gyroscopic:
            # A thin disc: axial I, transverse I/2 (the least MuJoCo's triangle rule allows).
            m.body_inertia[b] = np.where(axis > 0.5, inertia, inertia / 2)
            m.dof_armature[dof] = 0.0
            spin[i], trans[i] = inertia, inertia / 2
        elif dynamic:
            # The inertia seen by the rotor hinge alone: no gyroscopic, no inertial reaction.
            m.body_inertia[b] = _TINY
            m.dof_armature[dof] = inertia
        else:
            m.body_inertia[b] = _TINY
            m.dof_armature[dof] = _SPIN_ARMATURE_OFF
        m.dof_damping[dof] = rot.viscous_Nm_s_per_rad if dynamic else 0.0
        m.actuator_gainprm[act, 0] = rot.gain_Nm_per_V if dynamic else 0.0
        m.actuator_biasprm[act, :3] = (0.0, 0.0, -rot.emf_Nm_s_per_rad if dynamic else 0.0)
        m.actuator_ctrlrange[act] = (-rot.voltage_limit_V, rot.voltage_limit_V)
        m.actuator_ctrllimited[act] = int(cfg.voltage_saturation)
        # The thrust actuators carry the actual thrust, not a command: MuJoCo must not clip
        # it (the commands are clipped by the plant before the rig sees them).
        m.actuator_ctrllimited[sites.thrust_actuators[i]] = 0
    return spin, trans


def setup_beam(
    m: mujoco.MjModel,
    p: RigParameters,
    cfg: RigConfig,
    rotors: Sequence[RotorParams],
    built: tuple[list[float], list[float]],
    beam_dofs: np.ndarray,
    mass_kg: float,
) -> None:
    """Give the yaw frame and the beam their inertias, the beam its mass and centre of mass.

    The yaw frame's share of I_φ, the beam's mass, offset centre of mass and full tensor
    (:func:`beam_inertia_about_pivot`). The rotor bodies' spin (I_t, I_m) is part of I_ψ and
    I_c; without the gyroscopic effect their inertia sits on the rotor hinges' armature
    instead and the beam carries it (so the beam's totals stay the set's).

    Args:
        m: the model.
        p: the parameter set.
        cfg: the rig's settings.
        rotors: the rotors as built.
        built: :func:`setup_rotors`' (spin, transverse) inertias [kg·m²].
        beam_dofs: dof addresses of (x1, x2).
        mass_kg: the beam's mass (:data:`BEAM_MASS_KG`) [kg].
    """
    f = cfg.rotor_inertia_factor
    spin, trans = built
    held = (0.0, 0.0) if cfg.gyroscopic or not cfg.rotor_dynamics else (
        f * rotors[0].inertia_kg_m2, f * rotors[1].inertia_kg_m2
    )  # fmt: skip
    tensor = beam_inertia_about_pivot(p, (spin[0], spin[1]), (trans[0], trans[1]))
    tensor[1, 1] += held[0]
    tensor[2, 2] += held[1]
    yaw_jnt, pitch_jnt = int(m.dof_jntid[int(beam_dofs[0])]), int(m.dof_jntid[int(beam_dofs[1])])
    yaw_body, beam_body = int(m.jnt_bodyid[yaw_jnt]), int(m.jnt_bodyid[pitch_jnt])
    m.body_inertia[yaw_body] = (_YAW_FRAME_INERTIA / 2, _YAW_FRAME_INERTIA / 2,
                                _YAW_FRAME_INERTIA)  # fmt: skip
    g = -float(m.opt.gravity[2])
    com = np.array([p.G_y, 0.0, p.G_z]) / (mass_kg * g)
    set_inertial(m, beam_body, mass_kg, com, tensor)


@dataclass(frozen=True)
class HingeSetup:
    """The beam hinges' friction, cable and locks as set up (the config over the set's values).

    Attributes:
        cable_stiffness_Nm_per_rad: the cable spring on the x1 hinge [N·m/rad].
        cable_offset_rad: its neutral x1 angle [rad].
        coulomb_friction_Nm: the Coulomb friction on (x1, x2) [N·m].
        locked_dofs: the dof addresses of the locked hinges.
        stribeck: per stick-slip hinge (dof, f_c [N·m], f_s − f_c [N·m], 1/v_s² [s²/rad²]).
    """

    cable_stiffness_Nm_per_rad: float
    cable_offset_rad: float
    coulomb_friction_Nm: tuple[float, float]
    locked_dofs: list[int]
    stribeck: tuple[tuple[int, float, float, float], ...]


def setup_hinges(
    m: mujoco.MjModel,
    p: RigParameters,
    cfg: RigConfig,
    beam_dofs: np.ndarray,
    beam_qpos: np.ndarray,
) -> HingeSetup:
    """Write the beam hinges' viscous and Coulomb friction, the cable and the locks into ``m``."""
    yaw_dof, pitch_dof = int(beam_dofs[0]), int(beam_dofs[1])
    cable = p.C_c if cfg.cable_stiffness_Nm_per_rad is None else cfg.cable_stiffness_Nm_per_rad
    offset = p.phi_0 if cfg.cable_offset_rad is None else cfg.cable_offset_rad
    coulomb = cfg.coulomb_levels
    m.jnt_stiffness[int(m.dof_jntid[yaw_dof])] = cable
    m.qpos_spring[int(beam_qpos[0])] = offset
    m.dof_damping[yaw_dof] = p.fv_phi
    m.dof_damping[pitch_dof] = p.fv_psi
    m.dof_frictionloss[yaw_dof] = coulomb[0]
    m.dof_frictionloss[pitch_dof] = coulomb[1]
    m.dof_armature[yaw_dof] = 0.0
    m.dof_armature[pitch_dof] = 0.0
    locked = [d for d, lk in zip((yaw_dof, pitch_dof), cfg.locked_axes, strict=True) if lk]
    for d in locked:
        m.dof_armature[d] = LOCK_ARMATURE
        m.dof_frictionloss[d] = 0.0  # no constraint row on a hinge that cannot move
    # Stick-slip: per hinge (dof, f_c, f_s − f_c, 1/v_s²) where f_s exceeds f_c.
    stribeck: tuple[tuple[int, float, float, float], ...] = ()
    levels = cfg.static_levels
    if levels is not None:
        inv_vs2 = 1.0 / cfg.stribeck_speed**2
        stribeck = tuple(
            (d, f_c, f_s - f_c, inv_vs2)
            for d, f_c, f_s in zip((yaw_dof, pitch_dof), coulomb, levels, strict=True)
            if f_s > f_c and d not in locked
        )
        for d, f_c, df, _ in stribeck:
            # MuJoCo makes a friction row only for a dof with frictionloss > 0; at the
            # static level, a hinge at rest before the first step is held as it should be.
            m.dof_frictionloss[d] = f_c + df
    return HingeSetup(
        cable_stiffness_Nm_per_rad=cable,
        cable_offset_rad=offset,
        coulomb_friction_Nm=(float(coulomb[0]), float(coulomb[1])),
        locked_dofs=locked,
        stribeck=stribeck,
    )


def voltage_limits(rotors: Sequence[RotorParams], cfg: RigConfig) -> tuple[float, ...]:
    """Return each rotor's armature voltage limit [V]; inf without saturation."""
    return tuple(r.voltage_limit_V if cfg.voltage_saturation else math.inf for r in rotors)

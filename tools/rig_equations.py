"""The rig's nonlinear model as equations, written independently of MuJoCo.

Two forms of the model of Tastemirov, Lecchini-Visintini & Morales-Viviescas (2017), both in
numpy, on the project's state x = (φ, ψ, φ̇, ψ̇, ω_t, ω_m) (x1 the azimuth, x2 the elevation,
rotor 1 the tail rotor, rotor 2 the main rotor) and input u = (u_t, u_m), the control
voltages [V]:

* :func:`consistent_rhs`, the Euler–Lagrange equations of the model's Lagrangian, solved as
  one linear system M(ψ) q̈ = Q − (Ṁ q̇ − ∂T/∂q). This is what MuJoCo's body tree must
  reproduce (tests/test_rig.py compares the two to 1e-6).
* :func:`simulink_rhs`, the equations as the public Simulink library prints them
  (``oelisei/TRMS`` ``Model/old/lib_Lagrangian_Model_Nonlinear_R2012a.mdl``, blocks
  ``Phi_dot``, ``Psi_dot``, ``Wm``, ``Wt``), slips included, for docs/model.md's comparison.

The Lagrangian (docs/model.md "The rig's equations"), with c = cos ψ, s = sin ψ:

    T = ½ (I_ψ − I_t) ψ̇² + ½ (I_φ + (I_c − I_m) c²) φ̇² − (H_z c + H_y s) ψ̇ φ̇
        + ½ I_m (ω_m + φ̇ c)² + ½ I_t (ω_t + ψ̇)²,
    V = G_z c + G_y s,

with ω_m, ω_t the rotor speeds relative to the beam. The generalised forces: on ψ the main
thrust's moment l_m c_T,m± ω_m|ω_m|, the tail rotor's drag −c_Q,t± ω_t|ω_t| (its axis is the
pitch axis) and the viscous friction; on φ the tail thrust's moment l_t c_T,t± ω_t|ω_t| c,
the main rotor's drag −c_Q,m± ω_m|ω_m| c, the cable −C_c (φ − φ_0) and the friction; on each
rotor the motor torque k_t (k_u u − k_e ω)/R, its bearing friction and its drag.
"""

from __future__ import annotations

import math

import numpy as np

from trms_sim.rig_parameters import PublishedRotor, RigParameters

__all__ = ["mass_matrix", "consistent_rhs", "simulink_rhs", "project_to_tastemirov"]


def _coef(pos: float, neg: float, w: float, asymmetric: bool) -> float:
    return pos if (w >= 0 or not asymmetric) else neg


def _rotor_torque(r: PublishedRotor, u: float, w: float, asymmetric: bool) -> float:
    """Generalised force on a rotor's hinge [N·m]: motor, bearing friction and drag."""
    c_q = _coef(r.c_Q_pos, r.c_Q_neg, w, asymmetric)
    return r.k_t_Nm_per_A * (r.k_u * u - r.k_e_V_s_per_rad * w) / r.R_ohm - (
        r.viscous_Nm_s_per_rad * w + c_q * w * abs(w)
    )


def mass_matrix(p: RigParameters, psi: float) -> np.ndarray:
    """Return M(ψ) over (ψ̇, φ̇, ω_m, ω_t) [kg·m²], and nothing else of the state matters."""
    c, s = math.cos(psi), math.sin(psi)
    i_m, i_t = p.main.inertia_kg_m2, p.tail.inertia_kg_m2
    b = -(p.H_z * c + p.H_y * s)
    return np.array(
        [
            [p.I_psi, b, 0.0, i_t],
            [b, p.I_phi + p.I_c * c * c, i_m * c, 0.0],
            [0.0, i_m * c, i_m, 0.0],
            [i_t, 0.0, 0.0, i_t],
        ]
    )


def _mass_matrix_derivative(p: RigParameters, psi: float) -> np.ndarray:
    """Return ∂M/∂ψ over (ψ̇, φ̇, ω_m, ω_t)."""
    c, s = math.cos(psi), math.sin(psi)
    i_m = p.main.inertia_kg_m2
    db = p.H_z * s - p.H_y * c
    return np.array(
        [
            [0.0, db, 0.0, 0.0],
            [db, -2.0 * p.I_c * s * c, -i_m * s, 0.0],
            [0.0, -i_m * s, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )


def consistent_rhs(
    p: RigParameters,
    x: np.ndarray,
    u: np.ndarray | tuple[float, float],
    *,
    cable_stiffness: float | None = None,
    cable_offset: float | None = None,
    asymmetric: bool = True,
) -> np.ndarray:
    """Return ẋ of the Euler–Lagrange model (no Coulomb friction) on the project's state.

    Args:
        p: the parameter set.
        x: (φ, ψ, φ̇, ψ̇, ω_t, ω_m) [rad, rad/s].
        u: (u_t, u_m), the control voltages [V].
        cable_stiffness: overrides p.C_c [N·m/rad].
        cable_offset: overrides p.phi_0 [rad].
        asymmetric: the ± coefficients (False: the + ones both ways).
    """
    phi, psi, dphi, dpsi, w_t, w_m = (float(v) for v in x)
    u_t, u_m = (float(v) for v in u)
    k_c = p.C_c if cable_stiffness is None else cable_stiffness
    phi0 = p.phi_0 if cable_offset is None else cable_offset
    c, s = math.cos(psi), math.sin(psi)
    m, t = p.main, p.tail
    ct_m = _coef(m.c_T_pos, m.c_T_neg, w_m, asymmetric)
    ct_t = _coef(t.c_T_pos, t.c_T_neg, w_t, asymmetric)
    cq_m = _coef(m.c_Q_pos, m.c_Q_neg, w_m, asymmetric)
    cq_t = _coef(t.c_Q_pos, t.c_Q_neg, w_t, asymmetric)
    q_psi = (
        p.G_z * s
        - p.G_y * c
        + m.arm_m * ct_m * w_m * abs(w_m)
        - cq_t * w_t * abs(w_t)
        - p.fv_psi * dpsi
    )
    q_phi = (
        t.arm_m * ct_t * w_t * abs(w_t) * c
        - cq_m * w_m * abs(w_m) * c
        - p.fv_phi * dphi
        - k_c * (phi - phi0)
    )
    q = np.array(
        [
            q_psi,
            q_phi,
            _rotor_torque(m, u_m, w_m, asymmetric),
            _rotor_torque(t, u_t, w_t, asymmetric),
        ]
    )
    qd = np.array([dpsi, dphi, w_m, w_t])
    dm = _mass_matrix_derivative(p, psi)
    # d/dt (M q̇) − ∂T/∂q = Q with M depending on ψ only: M q̈ = Q − ψ̇ M' q̇ + ½ q̇ᵀ M' q̇ e_ψ.
    rhs = q - dpsi * (dm @ qd)
    rhs[0] += 0.5 * float(qd @ dm @ qd)
    acc = np.linalg.solve(mass_matrix(p, psi), rhs)
    return np.array([dphi, dpsi, acc[1], acc[0], acc[3], acc[2]])


def simulink_rhs(
    p: RigParameters, x: np.ndarray, u: np.ndarray | tuple[float, float], phi_zero: float
) -> np.ndarray:
    """Return ẋ as the Simulink library computes it (averaged coefficients, tanh friction).

    A transcription of the blocks ``Psi_dot`` (X2_dot), ``Phi_dot`` (X4_dot), ``Wm`` and
    ``Wt`` of ``oelisei/TRMS`` ``Model/old/lib_Lagrangian_Model_Nonlinear_R2012a.mdl``, with
    the coefficients of ``Model/load_TRMS_Model_Parameters.m`` (each ± pair averaged) and
    ``phi_zero`` its ``Phi_zero`` (the run's initial yaw). Its pitch denominator subtracts
    h/D where the Euler–Lagrange solution subtracts h²/D, and its copy of the yaw numerator
    inside the pitch equation drops the main rotor's drag term c_Q,m ω_m|ω_m| cos ψ.
    """
    phi, psi, dphi, dpsi, w_t, w_m = (float(v) for v in x)
    u_t, u_m = (float(v) for v in u)
    m, t = p.main, p.tail
    ctm, ctt = (m.c_T_pos + m.c_T_neg) / 2, (t.c_T_pos + t.c_T_neg) / 2
    crm, crt = (m.c_Q_pos + m.c_Q_neg) / 2, (t.c_Q_pos + t.c_Q_neg) / 2
    i_m, i_t = m.inertia_kg_m2, t.inertia_kg_m2
    c, s = math.cos(psi), math.sin(psi)
    i_main = (u_m * m.k_u - w_m * m.k_e_V_s_per_rad) / m.R_ohm
    i_tail = (u_t * t.k_u - w_t * t.k_e_V_s_per_rad) / t.R_ohm
    h = p.H_z * c + p.H_y * s
    den = p.I_phi + (p.I_c - i_m) * c * c
    rotor_m = i_m * dpsi * dphi * s + m.k_t_Nm_per_A * i_main - m.viscous_Nm_s_per_rad * w_m
    rotor_m -= crm * w_m * abs(w_m)
    common = (
        (-p.H_z * s + p.H_y * c) * dpsi * dpsi
        + p.I_c * dphi * dpsi * math.sin(2 * psi)
        + i_m * w_m * dpsi * s
        + ctt * w_t * abs(w_t) * t.arm_m * c
        - p.fv_phi * dphi
        - p.fc_phi * math.tanh(20 * dphi)
        - p.C_c * (phi - phi_zero)
        - c * rotor_m
    )
    yaw_num_in_psi = common  # the Psi_dot copy: no −crm ω_m|ω_m| cos ψ
    psi_num = (
        -0.5 * p.I_c * dphi * dphi * math.sin(2 * psi)
        - i_m * w_m * dphi * s
        + p.G_z * s
        - p.G_y * c
        + ctm * w_m * abs(w_m) * m.arm_m
        - crt * w_t * abs(w_t)
        - p.fv_psi * dpsi
        - p.fc_psi * math.tanh(20 * dpsi)
        - t.k_t_Nm_per_A * i_tail
        + t.viscous_Nm_s_per_rad * w_t
        + crt * w_t * abs(w_t)
        + (h / den) * yaw_num_in_psi
    )
    ddpsi = psi_num / (p.I_psi - i_t - h / den)
    ddphi = (common - crm * w_m * abs(w_m) * c + h * ddpsi) / den
    dw_m = (-i_m * ddphi * c + rotor_m) / i_m
    dw_t = (
        t.k_t_Nm_per_A * i_tail - t.viscous_Nm_s_per_rad * w_t - crt * w_t * abs(w_t) - i_t * ddpsi
    ) / i_t
    return np.array([dphi, dpsi, ddphi, ddpsi, dw_t, dw_m])


def project_to_tastemirov(x: np.ndarray) -> np.ndarray:
    """Reorder the project's (φ, ψ, φ̇, ψ̇, ω_t, ω_m) into Tastemirov et al.'s X1..X6.

    X1..X6 = (ψ, ψ̇, φ, φ̇, ω_m, ω_t), the Simulink library's state order.
    """
    return np.asarray(x)[[1, 3, 0, 2, 5, 4]]

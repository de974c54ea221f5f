"""The rig plant (models/trms_rig.xml + trms_sim.rig): the Feedback 33-220 at its own scale.

The independent truth is the Euler–Lagrange form of Tastemirov et al.'s model written out in
numpy (tools/rig_equations.py, not MuJoCo) and integrated by SciPy; closed forms (steady
rotor speeds, the motor ODE) and the published coefficients where they apply.
tests/test_rig_validation.py compares the model with measurements of real rigs.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

import trms_sim.rig as rig_module
from tools.rig_equations import consistent_rhs, mass_matrix, simulink_rhs
from trms_sim.cli import app
from trms_sim.config import load_experiment
from trms_sim.controller import Controller, ControllerParams
from trms_sim.disturbances import JointTorque
from trms_sim.experiment import run_experiment
from trms_sim.loop import run_closed_loop
from trms_sim.model import nominal_model
from trms_sim.params import TABLE1
from trms_sim.plant import ModelError, Plant
from trms_sim.rig import (
    MAIN_ROTOR,
    PARAMETER_SETS,
    RIG_CONTROL_LIMIT_V,
    ROTORS,
    TAIL_ROTOR,
    RigConfig,
)
from trms_sim.signals import Constant, Ramp

ROOT = Path(__file__).resolve().parent.parent
EXPERIMENTS = ROOT / "experiments"
DEFAULT = PARAMETER_SETS["measured"]


def _state_into(plant: Plant, x6: np.ndarray) -> None:
    """Put x = (x1, x2, x3, x4, ω1, ω2) into the plant's MjData and its kinematics."""
    d = plant.data
    d.qpos[:] = 0.0
    d.qvel[:] = 0.0
    d.qpos[plant.qpos_adr] = x6[:2]
    d.qvel[plant.dof_adr] = x6[2:4]
    d.qvel[plant.rig.spin_dofs] = x6[4:]
    mujoco.mj_kinematics(plant.model, d)


def _mujoco_acc(plant: Plant, x6: np.ndarray, u: np.ndarray) -> np.ndarray:
    """MuJoCo's explicit accelerations (ẍ1, ẍ2, ω̇1, ω̇2) at x6 under control voltages u."""
    _state_into(plant, x6)
    plant.rig.apply(plant.data, float(u[0]), float(u[1]))
    mujoco.mj_forward(plant.model, plant.data)
    d = plant.data
    return np.concatenate([d.qacc[plant.dof_adr], d.qacc[plant.rig.spin_dofs]])


def _frictionless(**kw) -> Plant:
    """A rig plant with Coulomb friction off (the equations compared with carry none)."""
    plant = Plant("trms_rig", rig=RigConfig(encoder_counts_per_rev=0, **kw))
    plant.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
    return plant


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n random states (both rotor directions, the beam from hanging to past level) and inputs."""
    x = rng.uniform([-3, -1.4, -3, -3, -450, -300], [3, 1.4, 3, 3, 450, 300], (n, 6))
    u = rng.uniform(-RIG_CONTROL_LIMIT_V, RIG_CONTROL_LIMIT_V, (n, 2))
    return x, u


# ----------------------------------------------------------------------------- the equations
@pytest.mark.parametrize("parameters", sorted(PARAMETER_SETS))
def test_mujocos_accelerations_equal_the_euler_lagrange_model_on_random_states_and_voltages(
    parameters,
):
    plant = _frictionless(parameters=parameters)
    p = PARAMETER_SETS[parameters]
    x, u = _random_states(np.random.default_rng(22), 300)
    worst = 0.0
    for xi, ui in zip(x, u, strict=True):
        acc = _mujoco_acc(plant, xi, ui)
        ref = consistent_rhs(p, xi, ui)[2:]
        worst = max(worst, float(np.max(np.abs(acc - ref))))
    # The bound; the only modelled difference is the 1e-12 kg rotor and 1e-9 kg
    # yaw-frame masses, which shift M(q) by ~1e-13 kg·m².
    assert worst <= 1e-6


def test_the_mass_matrix_is_the_lagrangians_and_has_no_simulink_singularity():
    plant = _frictionless()
    order = [plant.dof_adr[1], plant.dof_adr[0], plant.rig.spin_dofs[1], plant.rig.spin_dofs[0]]
    full = np.zeros((4, 4))
    for psi in np.linspace(-1.5, 1.5, 31):
        _state_into(plant, np.array([0.2, psi, 0, 0, 0, 0]))
        mujoco.mj_forward(plant.model, plant.data)
        mujoco.mj_fullM(plant.model, plant.data, full)
        np.testing.assert_allclose(full[np.ix_(order, order)], mass_matrix(DEFAULT, psi), atol=1e-9)
    # The Simulink Psi_dot's denominator I_ψ − I_t − h/D changes sign at ψ ≈ 0.8365 rad
    # (its slip: h where the elimination gives h²/D); the Lagrangian's pitch pivot stays
    # positive: M is positive definite at every ψ.
    h = lambda s: DEFAULT.H_z * math.cos(s) + DEFAULT.H_y * math.sin(s)  # noqa: E731
    d = lambda s: DEFAULT.I_phi + (DEFAULT.I_c - DEFAULT.main.inertia_kg_m2) * math.cos(s) ** 2  # noqa: E731
    slip = lambda s: DEFAULT.I_psi - DEFAULT.tail.inertia_kg_m2 - h(s) / d(s)  # noqa: E731
    assert slip(0.83) > 0 > slip(0.845)
    for psi in np.linspace(-math.pi, math.pi, 61):
        assert np.linalg.eigvalsh(mass_matrix(DEFAULT, psi)).min() > 0


def test_the_simulink_blocks_equal_the_consistent_model_where_their_slips_vanish():
    # With H = 0 (so h = 0: both slips multiply h), the averaged ± coefficients, no Coulomb
    # friction and the cable neutral as the Simulink's Phi_zero, the two forms must agree:
    # a check of the transcription, and of where exactly they differ.
    from dataclasses import replace

    p = replace(PARAMETER_SETS["tastemirov2017"], H_z=0.0, H_y=0.0, fc_psi=0.0, fc_phi=0.0)
    avg = {
        r: replace(r, c_T_pos=(r.c_T_pos + r.c_T_neg) / 2, c_T_neg=(r.c_T_pos + r.c_T_neg) / 2,
                   c_Q_pos=(r.c_Q_pos + r.c_Q_neg) / 2, c_Q_neg=(r.c_Q_pos + r.c_Q_neg) / 2)
        for r in (p.main, p.tail)
    }  # fmt: skip
    p_avg = replace(p, main=avg[p.main], tail=avg[p.tail])
    x, u = _random_states(np.random.default_rng(5), 100)
    for xi, ui in zip(x, u, strict=True):
        np.testing.assert_allclose(
            simulink_rhs(p, xi, ui, phi_zero=p.phi_0), consistent_rhs(p_avg, xi, ui),
            rtol=1e-9, atol=1e-9,
        )  # fmt: skip
    # With Tastemirov's H the pitch accelerations differ (the slips); at ψ = 0.5 rad already:
    q = PARAMETER_SETS["tastemirov2017"]
    xi = np.array([0.1, 0.5, 0.3, 0.2, 150.0, 200.0])
    a, b = simulink_rhs(q, xi, [1.0, 1.5], phi_zero=0.0), consistent_rhs(q, xi, [1.0, 1.5])
    assert abs(a[3] - b[3]) > 1e-3


def test_the_consistent_model_conserves_energy_with_every_force_off():
    from dataclasses import replace

    r0 = replace(MAIN_ROTOR, k_t_Nm_per_A=0.0, viscous_Nm_s_per_rad=0.0, c_T_pos=0.0,
                 c_T_neg=0.0, c_Q_pos=0.0, c_Q_neg=0.0)  # fmt: skip
    r1 = replace(TAIL_ROTOR, k_t_Nm_per_A=0.0, viscous_Nm_s_per_rad=0.0, c_T_pos=0.0,
                 c_T_neg=0.0, c_Q_pos=0.0, c_Q_neg=0.0)  # fmt: skip
    p = replace(DEFAULT, fv_psi=0.0, fv_phi=0.0, main=r0, tail=r1)

    def energy(x):
        q = np.array([x[3], x[2], x[5], x[4]])  # (ψ̇, φ̇, ω_m, ω_t)
        kin = 0.5 * q @ mass_matrix(p, x[1]) @ q
        return (
            kin
            + p.G_z * math.cos(x[1])
            + p.G_y * math.sin(x[1])
            + 0.5 * p.C_c * (x[0] - p.phi_0) ** 2
        )

    x0 = np.array([0.8, 0.3, 1.5, -2.0, 300.0, -250.0])
    sol = solve_ivp(lambda _t, x: consistent_rhs(p, x, [0, 0]), (0, 5), x0, rtol=1e-11, atol=1e-11)
    e = [energy(sol.y[:, k]) for k in range(sol.y.shape[1])]
    assert max(e) - min(e) < 1e-7 * abs(e[0])


def test_a_mujoco_run_follows_the_scipy_integrated_model_and_converges_at_first_order():
    # 3 s from a yawing, pitching state with both rotors spinning, constant voltages, no
    # Coulomb friction. MuJoCo's semi-implicit Euler has a global error O(h): the tolerance
    # is stated up front as 5e-3 rad at h = 1 ms, and halving h must halve the error (a
    # first-order integrator of the same ODE; a different ODE would not converge).
    x0 = np.array([0.4, -0.2, 0.5, -0.8, 250.0, 180.0])
    u = np.array([1.2, 1.8])
    t_end = 3.0
    ref = solve_ivp(
        lambda _t, x: consistent_rhs(DEFAULT, x, u), (0, t_end), x0, rtol=1e-10, atol=1e-10
    ).y[:, -1]
    errs = []
    for h in (1e-3, 5e-4):
        plant = Plant("trms_rig", rig=RigConfig(encoder_counts_per_rev=0), timestep_s=h)
        plant.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS)
        plant.reset(x0=x0[:4])
        plant.data.qvel[plant.rig.spin_dofs] = x0[4:]
        mujoco.mj_step1(plant.model, plant.data)
        for _ in range(int(round(t_end / h))):
            plant.step(u)
        end = np.concatenate([plant.state, plant.rotor_speed])
        errs.append(float(np.max(np.abs(end[:4] - ref[:4]))))
        np.testing.assert_allclose(end[4:], ref[4:], rtol=2e-3)
    assert errs[0] < 5e-3
    assert 1.6 < errs[0] / errs[1] < 2.4


def test_the_beams_mass_does_not_change_the_motion(monkeypatch):
    # Tastemirov et al. identify m·g·r_c (G_y, G_z) and the inertia about the pivot, not the
    # mass: with the pivot fixed, any mass must give the same accelerations.
    x, u = _random_states(np.random.default_rng(3), 40)
    base = _frictionless()
    monkeypatch.setattr(rig_module, "BEAM_MASS_KG", 3.7)
    heavy = _frictionless()
    assert heavy.model.body_mass[heavy.model.body("beam").id] == pytest.approx(3.7)
    for xi, ui in zip(x, u, strict=True):
        np.testing.assert_allclose(_mujoco_acc(heavy, xi, ui), _mujoco_acc(base, xi, ui), atol=1e-9)


def test_the_rest_keyframe_is_the_parameter_sets_rest_angle():
    plant = Plant("trms_rig")
    plant.reset()
    assert plant.state[1] == pytest.approx(DEFAULT.rest_pitch_rad, abs=1e-4)
    # ... where gravity's torque vanishes: G_z sin ψ = G_y cos ψ.
    psi = DEFAULT.rest_pitch_rad
    assert DEFAULT.G_z * math.sin(psi) - DEFAULT.G_y * math.cos(psi) == pytest.approx(0, abs=1e-12)


# ----------------------------------------------------------------------------- inputs
def test_a_positive_main_voltage_raises_the_beam_and_inputs_saturate_at_2_5_V():
    plant = Plant("trms_rig", rig=RigConfig(encoder_counts_per_rev=0))
    plant.reset()
    x2_0 = plant.state[1]
    for _ in range(3000):
        plant.step([0.0, 9.0])  # beyond the range: clipped to 2.5 V
    assert plant.state[1] > x2_0 + 0.3
    assert plant.u_applied[1] == 2.5
    # The drive amplifies by k_u: the armature voltage is k_u · 2.5 V.
    assert plant.motor_voltage[1] == pytest.approx(MAIN_ROTOR.k_u * 2.5)
    np.testing.assert_array_equal(plant.ctrl_low, [-2.5, -2.5])
    np.testing.assert_array_equal(plant.ctrl_high, [2.5, 2.5])


@pytest.mark.parametrize("i", [0, 1], ids=["rotor1_tail", "rotor2_main"])
def test_the_rotor_speed_follows_a_voltage_step_as_the_dc_motor_ode(i):
    plant = Plant("trms_rig", rig=RigConfig(locked="both", encoder_counts_per_rev=0))
    rot = ROTORS[i]
    u = [0.0, 0.0]
    u[i] = 1.7
    plant.reset()
    n = 10000  # 10 s: the main rotor's τ is 3 s at rest, 0.7 s near its end speed
    omega = np.empty(n + 1)
    omega[0] = 0.0
    for k in range(n):
        plant.step(u)
        omega[k + 1] = plant.rotor_speed[i]
    v = rot.k_u * 1.7
    lin = rot.emf_Nm_s_per_rad + rot.viscous_Nm_s_per_rad

    def rhs(_t, w):
        return [(rot.gain_Nm_per_V * v - lin * w[0] - rot.c_Q_pos * w[0] * abs(w[0]))
                / rot.inertia_kg_m2]  # fmt: skip

    t = np.arange(n + 1) * plant.timestep
    ref = solve_ivp(rhs, (0, t[-1]), [0.0], t_eval=t, rtol=1e-10, atol=1e-10).y[0]
    # Semi-implicit Euler at 1 ms against τ of 0.2-3 s: a step error below 0.5 %.
    np.testing.assert_allclose(omega, ref, atol=5e-3 * ref[-1])
    assert omega[-1] == pytest.approx(rot.steady_speed(v), rel=1e-3)


def test_thrust_input_goes_through_the_inverse_static_map_and_settles_at_the_command():
    plant = Plant("trms_rig", rig=RigConfig(input="thrust", locked="both"))
    lo, hi = plant.ctrl_low, plant.ctrl_high
    # The range is what ±2.5 V gives at steady state, weaker in the negative direction.
    for i, r in enumerate(ROTORS):
        assert hi[i] == pytest.approx(r.static_thrust(r.voltage_limit_V))
        assert lo[i] == pytest.approx(r.static_thrust(-r.voltage_limit_V))
        assert -lo[i] < hi[i]
    plant.reset()
    for _ in range(15000):
        plant.step([0.3, -0.5])
    np.testing.assert_allclose(plant.thrust, [0.3, -0.5], rtol=1e-4)


def test_thrust_and_drag_follow_omega_abs_omega_with_the_signed_coefficients():
    plant = Plant("trms_rig", rig=RigConfig(locked="both", encoder_counts_per_rev=0))
    d = plant.data
    for w in (-300.0, -80.0, 90.0, 310.0):
        _state_into(plant, np.array([0, 0, 0, 0, w, -w]))
        plant.rig.apply(d, 0.0, 0.0)
        for i, (rot, wi) in enumerate(zip(ROTORS, (w, -w), strict=True)):
            c_t = rot.c_T_pos if wi >= 0 else rot.c_T_neg
            c_q = rot.c_Q_pos if wi >= 0 else rot.c_Q_neg
            assert d.ctrl[plant.actuator_ids[i]] == pytest.approx(c_t * wi * abs(wi), rel=1e-12)
            torque = d.xfrc_applied[plant.rig.bodies[i], 3:6]
            axis = d.xaxis[plant.rig.joints[i]]
            assert float(torque @ axis) == pytest.approx(-c_q * wi * abs(wi), rel=1e-12)
            assert np.linalg.norm(np.cross(torque, axis)) < 1e-15


# ----------------------------------------------------------------------------- locks, sensors
@pytest.mark.parametrize("locked, axis", [("pitch", 1), ("yaw", 0)])
def test_a_locked_hinge_stays_at_its_initial_angle_and_the_rest_moves_as_the_reduced_model(
    locked, axis
):
    plant = _frictionless(locked=locked)
    x0 = np.array([0.3, -0.2, 0.0, 0.0])
    plant.reset(x0=x0)
    u = np.array([2.0, 2.5])
    xs = []
    for _ in range(2000):
        plant.step(u)
        xs.append(np.concatenate([plant.state, plant.rotor_speed]))
    xs = np.array(xs)
    assert np.max(np.abs(xs[:, axis] - x0[axis])) < 1e-12
    assert np.max(np.abs(xs[:, 2 + axis])) < 1e-12
    # The reduced model: the Lagrangian's equations without the locked coordinate, its row
    # and column of M struck out (index 0 is ψ, 1 is φ in mass_matrix's order).
    k = 2 - 1 - axis  # axis 1 (pitch) -> row 0 of (ψ, φ, ω_m, ω_t); axis 0 (yaw) -> row 1
    free = [j for j in range(4) if j != k]

    def reduced(_t, z):
        full = z.copy()
        full[axis] = x0[axis]
        full[2 + axis] = 0.0
        x = full
        ref = consistent_rhs(DEFAULT, x, u)
        # The unconstrained solution's generalised force balance, re-solved with the lock.
        mm = mass_matrix(DEFAULT, x[1])
        acc_full = np.array([ref[3], ref[2], ref[5], ref[4]])
        force = mm @ acc_full  # = Q − bias, as consistent_rhs solved
        acc = np.zeros(4)
        acc[free] = np.linalg.solve(mm[np.ix_(free, free)], force[free])
        out = np.array([x[2], x[3], acc[1], acc[0], acc[3], acc[2]])
        out[axis] = 0.0
        out[2 + axis] = 0.0
        return out

    z0 = np.concatenate([x0, [0.0, 0.0]])
    t = np.arange(1, 2001) * plant.timestep
    ref = solve_ivp(reduced, (0, t[-1]), z0, t_eval=t, rtol=1e-10, atol=1e-10).y.T
    other = 1 - axis
    # First-order Euler over 2 s, as in the trajectory test: 5e-3 rad.
    assert np.max(np.abs(xs[:, other] - ref[:, other])) < 5e-3


def test_the_encoders_quantise_the_angles_to_2pi_over_2048_and_can_be_switched_off():
    step = 2 * math.pi / 2048
    on = Plant("trms_rig")
    off = Plant("trms_rig", rig=RigConfig(encoder_counts_per_rev=0))
    for plant in (on, off):
        plant.reset(x0=[0.123456, -0.4321, 0.0, 0.0])
    y_on, y_off = on.measure(), off.measure()
    np.testing.assert_allclose(y_on[:2] / step, np.round(y_on[:2] / step), atol=1e-9)
    np.testing.assert_allclose(y_on[:2], y_off[:2], atol=step / 2)
    assert y_off[0] == pytest.approx(0.123456, abs=1e-12)
    # The tachometers: the rotor speeds as measured outputs.
    np.testing.assert_array_equal(on.measure_rotor_speeds(), on.rotor_speed)


def test_the_cable_holds_the_yaw_at_its_neutral_plus_torque_over_stiffness():
    tau = 0.005
    plant = Plant(
        "trms_rig",
        rig=RigConfig(encoder_counts_per_rev=0),
        disturbances=[JointTorque("yaw", Constant(tau))],
    )
    plant.reset()
    for _ in range(60000):
        plant.step([0.0, 0.0])
    k, off, fc = DEFAULT.C_c, DEFAULT.phi_0, DEFAULT.fc_phi
    # After 60 s (ζ ≈ 0.11, period 12.5 s: the swing is down to 1e-3 of its start) the yaw
    # sits at the neutral plus τ/k, within the band Coulomb friction can hold and 1e-3 rad.
    assert plant.state[0] == pytest.approx(off + tau / k, abs=fc / k + 1e-3)


@pytest.mark.parametrize("dof", [0, 1], ids=["x1", "x2"])
def test_coulomb_friction_holds_a_hinge_below_its_breakaway_torque_and_lets_go_above(dof):
    fc = (DEFAULT.fc_phi, DEFAULT.fc_psi)[dof]
    joint = ("yaw", "pitch")[dof]
    moved = {}
    for factor in (0.8, 1.5):
        plant = Plant(
            "trms_rig",
            rig=RigConfig(locked=("pitch", "yaw")[dof], cable_stiffness_Nm_per_rad=0.0,
                          encoder_counts_per_rev=0),
            disturbances=[JointTorque(joint, Constant(factor * fc))],
        )  # fmt: skip
        x0 = np.array([0.0, DEFAULT.rest_pitch_rad, 0.0, 0.0])
        plant.reset(x0=x0)
        for _ in range(500):
            plant.step([0.0, 0.0])
        moved[factor] = abs(plant.state[dof] - x0[dof])
    # Sliding above: at least the net torque 0.5 fc's free motion over 0.5 s, halved for the
    # viscous friction and (pitch) gravity; held below (MuJoCo's friction is a soft
    # constraint: a creep 100× below that).
    inertia = (DEFAULT.yaw_inertia(DEFAULT.rest_pitch_rad), DEFAULT.I_psi)[dof]
    free = 0.5 * (0.5 * fc / inertia) * 0.5**2
    assert moved[1.5] > 0.5 * free
    assert moved[0.8] < 1e-2 * moved[1.5]


# The stick-slip tests drive the yaw hinge alone (pitch locked at rest, no cable): the torque
# on it is the applied one, its inertia I_φ + I_c cos²ψ_r, its viscous friction the set's.
_SLIP_FC, _SLIP_FS = 1e-3, 3e-3  # N·m: Coulomb and static levels, well apart


def _yaw_on_friction(signal: object, static: bool) -> Plant:
    """A rig plant with only the yaw hinge free, driven by ``signal`` [N·m], from rest."""
    extra = {"static_friction_Nm": (_SLIP_FS, DEFAULT.fc_psi)} if static else {}
    plant = Plant(
        "trms_rig",
        rig=RigConfig(locked="pitch", cable_stiffness_Nm_per_rad=0.0, encoder_counts_per_rev=0,
                      coulomb_friction_Nm=(_SLIP_FC, DEFAULT.fc_psi), **extra),
        disturbances=[JointTorque("yaw", signal)],
    )  # fmt: skip
    plant.reset(x0=np.array([0.0, DEFAULT.rest_pitch_rad, 0.0, 0.0]))
    return plant


@pytest.mark.parametrize("static", [True, False], ids=["stick-slip", "coulomb-only"])
def test_a_ramped_torque_breaks_the_hinge_away_where_it_crosses_the_static_level(static):
    rate, v_moving = 2e-4, 1e-4  # N·m/s; rad/s, 1/500 of the Stribeck speed
    level = _SLIP_FS if static else _SLIP_FC
    plant = _yaw_on_friction(Ramp(rate), static)
    t_break = None
    for k in range(int((level / rate + 3.0) / plant.timestep)):
        plant.step([0.0, 0.0])
        if abs(plant.state[2]) > v_moving:
            t_break = (k + 1) * plant.timestep
            break
    assert t_break is not None
    # Independent truth: held until the torque crosses the level at t0 = level/rate, then
    # I v̇ = rate (t − t0) (the friction still ≈ f_s while v ≪ v_s), so v reaches v_moving
    # after √(2 I v_moving / rate). Within 2 % of the level: MuJoCo's dry friction is a soft
    # constraint that creeps (≈ 5e-5 rad/s just below the level) and lets go a little early.
    inertia = DEFAULT.yaw_inertia(DEFAULT.rest_pitch_rad)
    expected = level + rate * math.sqrt(2 * inertia * v_moving / rate)
    assert rate * t_break == pytest.approx(expected, rel=0.02)


def test_a_sliding_hinge_feels_the_coulomb_level_not_the_static_one():
    tau = 6e-3
    plant = _yaw_on_friction(Constant(tau), static=True)
    speeds = []
    for _ in range(5000):
        plant.step([0.0, 0.0])
        speeds.append(plant.state[2])
    v = np.array(speeds)
    # After 4 s the hinge slides at > 3 v_s, where exp(−(v/v_s)²) < 2e-4: the friction is
    # f_c. The mean acceleration over [4, 5] s against I a = τ − f_c − b v at the mean
    # speed, within 1 % (with f_s instead of f_c it would be about half).
    assert v[3999] > 3 * 0.05
    measured = v[4999] - v[3999]
    inertia = DEFAULT.yaw_inertia(DEFAULT.rest_pitch_rad)
    expected = (tau - _SLIP_FC - DEFAULT.fv_phi * float(np.mean(v[3999:]))) / inertia
    assert measured == pytest.approx(expected, rel=0.01)


def test_ufmgs_static_friction_holds_the_beam_against_a_torque_coulomb_friction_lets_through():
    # 2 f_cψ on the pitch hinge (yaw locked, the beam at rest): above Tastemirov et al.'s
    # Coulomb level, below UFMG's static level 3.48 f_cψ.
    moved = {}
    for static in ("none", "ufmg"):
        plant = Plant(
            "trms_rig",
            rig=RigConfig(locked="yaw", static_friction=static, encoder_counts_per_rev=0),
            disturbances=[JointTorque("pitch", Constant(2 * DEFAULT.fc_psi))],
        )
        x0 = np.array([0.0, DEFAULT.rest_pitch_rad, 0.0, 0.0])
        plant.reset(x0=x0)
        for _ in range(1500):
            plant.step([0.0, 0.0])
        moved[static] = abs(plant.state[1] - x0[1])
    assert plant.rig.config.static_levels == (DEFAULT.fc_phi, 3.48 * DEFAULT.fc_psi)
    # Without it the beam swings toward its new equilibrium f_cψ / K ≈ 1.4e-3 rad beyond (a
    # quarter period in 1.5 s: at least half of that); with it the beam creeps, 10× less.
    k = DEFAULT.pitch_stiffness_Nm_per_rad
    assert moved["none"] > 0.5 * DEFAULT.fc_psi / k
    assert moved["ufmg"] < 0.1 * moved["none"]


# ----------------------------------------------------------------------------- delays
@pytest.mark.parametrize("delay_s, steps", [(0.005, 5), (0.0034, 3), (0.0, 0)])
def test_an_input_delay_makes_each_command_act_exactly_d_steps_later(delay_s, steps):
    plant = Plant("trms_rig", rig=RigConfig(input_delay_s=delay_s))
    plant.reset()
    commands = np.column_stack(
        [np.linspace(-2, 2, 30), np.linspace(-2.4, -1, 30)]
    )  # in [-2.5, 2.5] V
    applied = []
    for u in commands:
        plant.step(u)
        applied.append(plant.u_applied)
    applied = np.array(applied)
    np.testing.assert_array_equal(applied[:steps], 0.0)
    np.testing.assert_array_equal(applied[steps:], commands[: len(commands) - steps])


def test_a_saved_state_restores_the_commands_still_in_the_delay_buffer():
    # Save mid-run with 5 commands in flight, step on with new commands, restore, step again:
    # the same commands act, so the states agree exactly (bit for bit).
    plant = Plant("trms_rig", rig=RigConfig(input_delay_s=0.005))
    plant.reset()
    for k in range(20):
        plant.step([0.5 + 0.1 * k, -2.0 + 0.05 * k])
    saved = plant.get_state()
    later = np.column_stack([np.linspace(-2, 2, 10), np.linspace(1, 2.4, 10)])
    runs = []
    for _ in range(2):
        plant.set_state(saved)
        xs, us = [], []
        for u in later:
            plant.step(u)
            xs.append(plant.state)
            us.append(plant.u_applied)
        runs.append((np.array(xs), np.array(us)))
    (xa, ua), (xb, ub) = runs
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(ua, ub)
    # The first five applied commands are the ones saved in flight, not the new ones.
    np.testing.assert_allclose(ua[:5, 0], 0.5 + 0.1 * np.arange(15, 20), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="delayed commands"):
        plant.set_state(saved[:-2])


class _StepController(Controller):
    """A real controller of the registry's kind: u = (k, −k) at its k-th call; optional work."""

    class Params(ControllerParams):
        busy_s: float = 0.0

    def reset(self, y0):  # noqa: D102
        self.k = 0

    def step(self, t, y, r):  # noqa: D102
        end = time.perf_counter() + self.params.busy_s
        while time.perf_counter() < end:
            pass
        self.k += 1
        return np.array([float(self.k), -float(self.k)])

    def telemetry(self):  # noqa: D102
        return {}


def _controller(busy_s: float = 0.0) -> _StepController:
    return _StepController(nominal_model(TABLE1), {"busy_s": busy_s})


def test_a_fixed_latency_makes_each_command_act_after_its_steps_rounded_up():
    plant = Plant("trms_rig")
    traj = run_closed_loop(
        plant, _controller(), lambda t: np.zeros((len(t), 2)), 0.05, latency=0.0025
    )
    # Command k (issued at step k-1, value k) acts from step k-1+3: the first 3 steps hold 0.
    u = traj.u_cmd[:, 0]
    np.testing.assert_array_equal(u[:3], 0.0)
    np.testing.assert_array_equal(u[3:], np.arange(1, len(u) - 2))


def test_measured_latency_delays_each_command_by_its_own_compute_time_rounded_up():
    plant = Plant("trms_rig")
    traj = run_closed_loop(
        plant,
        _controller(busy_s=0.0025),
        lambda t: np.zeros((len(t), 2)),
        0.1,
        control_period_steps=5,
        latency="measured",
    )
    dt = plant.timestep
    # Rebuild the applied sequence from the recorded compute times: command j (value j + 1)
    # acts from k_j + ceil(ct_j / dt) on, never before its predecessor (the rule of the loop).
    expected = np.zeros(len(traj.u_cmd))
    act = 0
    for j, (k, ct) in enumerate(zip(traj.ctrl_index, traj.compute_time_s, strict=True)):
        lag = math.ceil(ct / dt)
        assert lag >= 3  # it worked 2.5 ms at least
        act = max(act, k + lag)
        expected[act:] = j + 1
    np.testing.assert_array_equal(traj.u_cmd[:, 0], expected)


def test_a_run_with_measured_latency_says_it_is_not_deterministic(tmp_path):
    exp, resolved = load_experiment(
        EXPERIMENTS / "rig_step.toml",
        ["run.duration_s=0.05", 'run.latency="measured"', 'controllers.impc.type="impc"'],
    )
    res = run_experiment(exp, resolved, tmp_path, record=False, only=["impc"])
    assert res.metrics["controllers"]["impc"]["deterministic"] is False
    assert res.trajectories["impc"].meta["deterministic"] is False
    assert res.trajectories["impc"].meta["latency"] == "measured"


# ----------------------------------------------------------------------------- config
runner = CliRunner()


@pytest.mark.parametrize(
    "table, words",
    [
        ("[plant.rig]\nbogus_key = 1\n", ["plant.rig.bogus_key", "unknown key", "parameters"]),
        ("[plant.rig]\ninput_delay_s = -1\n", ["plant.rig.input_delay_s", "greater than"]),
        (
            '[plant.rig]\nparameters = "rig42"\n',
            ["plant.rig.parameters", "measured", "tastemirov2017"],
        ),
        ('[plant.rig]\nlocked = "roll"\n', ["plant.rig.locked", "none", "yaw", "pitch", "both"]),
        ('[plant.rig]\ninput = "current"\n', ["plant.rig.input", "voltage", "thrust"]),
        ("[plant.rig]\nencoder_counts_per_rev = -5\n", ["plant.rig.encoder_counts_per_rev"]),
        (
            '[plant.rig]\nstatic_friction = "sticky"\n',
            ["plant.rig.static_friction", "none", "ufmg"],
        ),
        (
            "[plant.rig]\nstatic_friction_Nm = [0.0, 0.0]\n",
            ["plant.rig.static_friction_Nm", "below", "Coulomb"],
        ),
        ("[plant.rig]\nstribeck_speed_rad_s = 0\n", ["plant.rig.stribeck_speed_rad_s"]),
    ],
)
def test_bad_plant_rig_keys_are_rejected_with_exit_2_and_one_line(tmp_path, table, words):
    text = (
        (EXPERIMENTS / "rig_step.toml")
        .read_text()
        .replace('[plant.rig]\nparameters = "measured"\n', table)
    )
    path = tmp_path / "bad.toml"
    path.write_text(text)
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    for w in words:
        assert w in lines[0], res.output


def test_a_rig_table_on_a_model_without_rotors_is_rejected_with_exit_2(tmp_path):
    text = (EXPERIMENTS / "rig_step.toml").read_text().replace('"trms_rig"', '"trms"')
    path = tmp_path / "bad.toml"
    path.write_text(text)
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "plant.rig" in lines[0] and "trms_rig" in lines[0], res.output
    with pytest.raises(ModelError):
        Plant("trms", rig=RigConfig())


@pytest.mark.parametrize("scenario", ["rig_step", "rig_circle"])
def test_trms_run_on_a_rig_scenario_flies_every_controller_and_writes_their_outputs(
    scenario, tmp_path
):
    # Every controller a rig scenario ships flies it (issue 23; tests/test_rig_flight.py judges
    # the whole runs): the command exits 0 and writes each one's outputs. What this checks (the
    # command builds, runs and writes every controller the scenario lists) does not depend on
    # the length, so the first 2 s keep it cheap (10 s cost about 10 s of CPU for the two
    # scenarios; the flights themselves are tests/test_rig_flight.py's).
    args = ["run", str(EXPERIMENTS / f"{scenario}.toml"), "--out", str(tmp_path), "--quiet"]
    res = runner.invoke(app, [*args, "--set", "run.duration_s=2.0"])
    assert res.exit_code == 0, res.output
    out = tmp_path / scenario
    doc = json.loads((out / "metrics.json").read_text())
    exp, _ = load_experiment(EXPERIMENTS / f"{scenario}.toml")
    names = {c.name for c in exp.controllers}
    assert set(doc["controllers"]) == names == {"impc", "dob_mpc", "lqi"}
    for name, m in doc["controllers"].items():
        assert (out / f"{name}.rrd").stat().st_size > 0
        assert (out / f"{name}.npz").is_file()
        assert m["status"] == "ok", (name, m.get("failure"))


# ----------------------------------------------------------------------------- linearisation
def test_the_rig_linearisation_is_the_jacobian_of_the_euler_lagrange_model():
    plant = Plant("trms_rig")
    x = np.array([0.1, 0.0, 0.0, 0.0])  # the beam level
    u = np.array([0.58, 1.46])  # about the level trim (issue 22)
    A, B = plant.linearize(x, u)
    assert A.shape == (6, 6) and B.shape == (6, 2)
    w = [r.steady_speed(r.k_u * ui) for r, ui in zip(ROTORS, u, strict=True)]
    x6 = np.concatenate([x, w])
    # Central differences of the numpy model (no Coulomb friction, as the linearisation).
    f = lambda xx, uu: consistent_rhs(DEFAULT, xx, uu)  # noqa: E731
    A_ref = np.zeros((6, 6))
    B_ref = np.zeros((6, 2))
    for i in range(6):
        e = np.zeros(6)
        e[i] = 1e-6 * max(1.0, abs(x6[i]))
        A_ref[:, i] = (f(x6 + e, u) - f(x6 - e, u)) / (2 * e[i])
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-6
        B_ref[:, i] = (f(x6, u + e) - f(x6, u - e)) / 2e-6
    np.testing.assert_allclose(A, A_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(B, B_ref, rtol=1e-5, atol=1e-6)
    # The quasi-static form (rotors settled) has the paper's state, B per control volt.
    Aq, Bq = plant.linearize_quasi_static(x, u)
    assert Aq.shape == (4, 4) and Bq.shape == (4, 2)
    assert Bq[3, 1] > 0  # more main voltage raises the beam

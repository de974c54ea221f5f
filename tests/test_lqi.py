"""The LQI baseline (controllers.lqi) and the design-model plumbing it stands on (issue 23).

Truths used: scipy's DARE solver (``solve_discrete_are``) and ZOH discretisation
(``cont2discrete``) for the gains, independently of python-control; the paper's eq. (2) in
closed form and the real Plant's own MuJoCo step for the trim; the holding-still baseline for
tracking.
"""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import scipy.linalg as sla

from trms_sim.config import load_experiment
from trms_sim.controller import ControllerError, DesignModel, make
from trms_sim.design import PlantDesign, TrimError
from trms_sim.experiment import build_controller, build_plant, run_controller
from trms_sim.model import nominal_model
from trms_sim.params import TABLE1
from trms_sim.plant import Plant
from trms_sim.statespace import RIG_STATE_LABELS

ROOT = Path(__file__).resolve().parent.parent
MODELS = ("trms", "trms_rig")


WEIGHTS = {
    "Q": (100.0, 200.0, 3.0, 4.0),
    "Q_rotor": (0.5, 0.7),
    "Q_i": (50.0, 60.0),
    "R": (2.0, 3.0),
}


@pytest.fixture(scope="module", params=MODELS)
def designed(request):
    design = PlantDesign(request.param)
    return design, make("lqi", nominal_model(Ts=1e-3), WEIGHTS, design=design)


def test_the_design_model_satisfies_the_contracts_protocol():
    assert isinstance(PlantDesign("trms"), DesignModel)
    assert PlantDesign("trms_rig").state_labels == RIG_STATE_LABELS


def test_the_gains_are_the_lqr_of_the_augmented_system_by_scipys_riccati_solver(designed):
    design, ctrl = designed
    n = design.n_x
    # Independent discretisation (scipy.signal's ZOH) and Riccati solution. scipy.signal is
    # imported here, not at the top: collecting the suite imports every test module in every
    # worker, and scipy.signal (it imports scipy.stats) costs about 1 s of CPU per process.
    import scipy.signal as ssig

    Phi, Gam, *_ = ssig.cont2discrete(
        (ctrl.A, ctrl.B, np.eye(n), np.zeros((n, 2))), ctrl.Ts, method="zoh"
    )
    C = np.zeros((2, n))
    C[0, 0] = C[1, 1] = 1.0
    Aa = np.block([[Phi, np.zeros((n, 2))], [ctrl.Ts * C, np.eye(2)]])
    Ba = np.vstack([Gam, np.zeros((2, 2))])
    q = [*WEIGHTS["Q"], *WEIGHTS["Q_rotor"][: n - 4], *WEIGHTS["Q_i"]]
    Q, R = np.diag(q), np.diag(WEIGHTS["R"])
    P = sla.solve_discrete_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    assert np.allclose(ctrl.Phi, Phi, rtol=1e-10, atol=1e-13)
    assert np.abs(ctrl.K - K).max() <= 1e-8 * np.abs(K).max()


def test_the_kalman_gain_is_the_filter_gain_of_the_riccati_solution(designed):
    design, ctrl = designed
    n = design.n_x
    G = np.zeros((n, n - 2))
    G[2:] = np.eye(n - 2) * ctrl.Ts
    QN = np.eye(n - 2) * 1.0**2
    RN = np.eye(2) * (2 * np.pi / 2048) ** 2 / 12
    C = np.zeros((2, n))
    C[0, 0] = C[1, 1] = 1.0
    P = sla.solve_discrete_are(ctrl.Phi.T, C.T, G @ QN @ G.T, RN)
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)
    assert np.abs(ctrl.M - M).max() <= 1e-8 * np.abs(M).max()
    # The filter converges: the error dynamics (I − M C) Φ are stable.
    assert np.abs(np.linalg.eigvals((np.eye(n) - M @ C) @ ctrl.Phi)).max() < 1.0


@pytest.mark.parametrize("angles", [(0.0, 0.0), (0.5, 0.3), (-0.4, -0.2)])
def test_the_paper_plants_trim_is_the_closed_form_steady_state_of_eq_2(angles):
    x, u = PlantDesign("trms").trim(np.array(angles))
    p = TABLE1
    u2 = p.M * p.g * p.l_c * np.cos(angles[1]) / p.arm2  # eq. (2): gravity held by rotor 2
    assert np.allclose(x, [*angles, 0.0, 0.0], atol=0.0)
    assert abs(u[0]) <= 1e-9 and u[1] == pytest.approx(u2, rel=1e-9)


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("angles", [(0.0, 0.0), (0.5, 0.3), (-0.5, -0.3)])
def test_the_trim_is_a_steady_state_of_the_plants_own_mujoco_step(model, angles):
    design = PlantDesign(model)
    x, u = design.trim(np.array(angles))
    assert np.abs(design.dynamics(x, u)).max() <= 1e-9
    # The real plant, one physics step from the trim: nothing accelerates.
    plant = Plant(model)
    plant.reset(x[:4])
    if plant.rig is not None:
        plant.data.qvel[plant.rig.spin_dofs] = x[4:]
        mujoco.mj_step1(plant.model, plant.data)
    plant.step(u)
    assert np.abs(plant.qacc_last).max() <= 1e-9
    if plant.rig is not None:
        assert np.abs(plant.rotor_speed - x[4:]).max() / plant.timestep <= 1e-9


def test_a_trim_the_rotors_cannot_hold_within_the_bounds_is_refused():
    design = PlantDesign("trms")
    design.u_min, design.u_max = np.full(2, -1.0), np.full(2, 1.0)  # level needs |u2| = 2.54 N
    with pytest.raises(TrimError, match="no steady state holds"):
        design.trim(np.array([0.0, 0.0]))
    with pytest.raises(ControllerError, match="design_point_rad"):
        make("lqi", nominal_model(), design=design)


def _run(config: str, *overrides: str):
    exp, _ = load_experiment(ROOT / "experiments" / config, overrides)
    return exp, {cc.name: run_controller(exp, cc, base_dir=ROOT) for cc in exp.controllers}


def _rmse(traj) -> np.ndarray:
    return np.sqrt(np.mean((traj.r - traj.x[:, :2]) ** 2, axis=0))


def test_the_lqi_tracks_the_paper_step_within_half_the_error_of_holding_still():
    exp, runs = _run("paper_step.toml", 'controllers=[{type = "lqi"}]')
    traj = runs["lqi"]
    assert traj.status == "ok", traj.failure
    hold = np.sqrt(np.mean((traj.r - np.array(exp.plant.initial_angles_rad)) ** 2, axis=0))
    assert np.all(_rmse(traj) <= 0.5 * hold), (_rmse(traj), hold)
    assert np.all(traj.u_cmd >= -15.0) and np.all(traj.u_cmd <= 15.0)
    # The estimate goes into the recording beside the truth, and follows it.
    assert traj.x_hat is not None
    # At each of the LQI's updates (every 10th loop call) the estimate is that instant's, to
    # within 5 mrad: away from the level design point the change in the gravity torque is an
    # acceleration the linear filter does not model, and it biases the estimate by ~3 mrad.
    k = traj.ctrl_index[::10]
    assert np.abs(traj.x_hat[::10, :2] - traj.x[k, :2]).max() <= 5e-3


def test_the_anti_windup_keeps_the_integrator_bounded_during_saturation():
    # A 1.2 rad yaw step: the tail rotor saturates for a while.
    refs = lambda t: np.column_stack([np.where(t >= 0.1, 1.2, 0.0), 0 * t])  # noqa: E731
    from trms_sim.loop import run_closed_loop

    out = {}
    for aw in ("conditional", "none"):
        ctrl = make("lqi", nominal_model(Ts=1e-3), {"anti_windup": aw})
        traj = run_closed_loop(Plant(), ctrl, refs, 6.0)
        assert traj.status == "ok"
        out[aw] = traj
    cond, none = out["conditional"], out["none"]
    assert np.any(np.abs(none.u_cmd[:, 0]) >= 15.0 - 1e-12)  # it does saturate
    assert cond.telemetry["lqi/held"].max() >= 1
    xi_c = np.abs(cond.telemetry["lqi/xi1"]).max()
    xi_n = np.abs(none.telemetry["lqi/xi1"]).max()
    assert xi_c <= 0.5 * xi_n, (xi_c, xi_n)
    over_c = cond.x[:, 0].max() - 1.2
    over_n = none.x[:, 0].max() - 1.2
    assert over_c < over_n, (over_c, over_n)


def test_without_python_control_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(ImportError, match=r"pip install trms-sim\[control\]"):
        make("lqi", nominal_model())


def test_tachometers_on_a_plant_without_them_are_refused():
    with pytest.raises(ControllerError, match="use_tachometers"):
        make("lqi", nominal_model(), {"use_tachometers": True}, design=PlantDesign("trms_rig"))


def test_a_period_that_is_not_a_multiple_of_the_loops_is_refused():
    with pytest.raises(ControllerError, match="whole multiple"):
        make("lqi", nominal_model(Ts=0.003), {"control_period_s": 0.01})


def test_the_lqi_holds_its_input_between_its_updates():
    ctrl = make("lqi", nominal_model(Ts=1e-3), {"control_period_s": 0.005})
    plant = Plant()
    ctrl.reset(plant.measure())
    us = []
    for k in range(20):
        u = ctrl.step(k * 1e-3, plant.measure(), np.array([0.3, 0.2]))
        plant.step(u)
        us.append(u)
    us = np.array(us)
    for k in range(20):
        assert np.array_equal(us[k], us[k - k % 5])
    assert not np.array_equal(us[0], us[5])


def test_the_experiment_gives_the_lqi_the_running_plants_own_model():
    lqi = 'controllers=[{type = "lqi"}]'
    exp, _ = load_experiment(ROOT / "experiments" / "rig_step.toml", [lqi])
    ctrl = build_controller(exp, exp.controllers[0], ROOT)
    assert ctrl.design.state_labels == RIG_STATE_LABELS
    assert ctrl.K.shape == (2, 8)
    # A designer's copy: the plant's mismatch factors are how the plant differs from its
    # model, so they do not reach the design (the trim is that of the unscaled model).
    heavy, _ = load_experiment(
        ROOT / "experiments" / "paper_step.toml", [lqi, "plant.mismatch.mass_factor=1.3"]
    )
    ctrl_heavy = build_controller(heavy, heavy.controllers[0], ROOT)
    plain = PlantDesign("trms").trim(np.zeros(2))[1]
    assert np.array_equal(ctrl_heavy.u_trim, plain)
    assert build_plant(heavy, ROOT).physical_params().M == pytest.approx(1.3 * TABLE1.M)


def test_with_tachometers_the_filter_gain_is_the_riccati_solutions_for_four_measurements():
    # A plant that measures its rotor speeds too (the labels say where they are in y).
    design = PlantDesign("trms_rig")
    design.measurement_labels = (*design.measurement_labels, "omega1", "omega2")
    params = {"use_tachometers": True, "tachometer_std_rad_s": 2.0, "process_std_rad_s2": 3.0}
    ctrl = make("lqi", nominal_model(Ts=1e-3), params, design=design)
    n = 6
    C = np.zeros((4, n))
    C[0, 0] = C[1, 1] = C[2, 4] = C[3, 5] = 1.0
    G = np.zeros((n, n - 2))
    G[2:] = np.eye(n - 2) * ctrl.Ts
    RN = np.diag([(2 * np.pi / 2048) ** 2 / 12] * 2 + [2.0**2] * 2)
    P = sla.solve_discrete_are(ctrl.Phi.T, C.T, G @ (9.0 * np.eye(n - 2)) @ G.T, RN)
    M = P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)
    assert np.abs(ctrl.M - M).max() <= 1e-8 * np.abs(M).max()
    assert ctrl.y_index.tolist() == [0, 1, 6, 7]

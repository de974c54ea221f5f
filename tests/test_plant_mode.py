"""The paper's MPCs designed on the running plant (``nominal = "plant"``) fly the real rig.

Each runs a short rig scenario (a single pitch step from rest) and must track it with an
RMSE of at most half of holding still (the reference against the initial angles, computed
here from the reference alone), within the rig's ±2.5 V. The paper mode's results are pinned
bit for bit by tests/test_regression.py and the 44-run snapshot.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from controllers.impc import IMPC, augmented_model
from trms_sim.config import load_experiment
from trms_sim.controller import ControllerError, make
from trms_sim.design import PlantDesign
from trms_sim.experiment import run_controller
from trms_sim.model import nominal_model

ROOT = Path(__file__).resolve().parents[1]
U_LIMIT_V = 2.5


def _short_step(key: str):
    # 10 s from rest: one step at 1 s, 0.4 rad up in pitch and 0.5 rad in yaw.
    over = [
        f'controllers=[{{type = "{key}", parameters = {{nominal = "plant"}}}}]',
        "run.duration_s=10.0",
        "references.x1.parameters.times_s=[1.0]",
        "references.x1.parameters.values_rad=[0.5]",
        "references.x2.parameters.times_s=[1.0]",
        "references.x2.parameters.values_rad=[-0.1369]",
    ]
    exp, _ = load_experiment(ROOT / "experiments" / "rig_step.toml", over)
    return exp, run_controller(exp, exp.controllers[0], base_dir=ROOT)


@pytest.mark.parametrize("key", ["impc", "dob_mpc"])
def test_a_plant_designed_mpc_tracks_a_rig_pitch_step_within_half_the_error_of_holding_still(key):
    exp, traj = _short_step(key)
    assert traj.status == "ok", traj.failure
    hold = np.sqrt(np.mean((traj.r - np.array(exp.plant.initial_angles_rad)) ** 2, axis=0))
    rmse = np.sqrt(np.mean((traj.r - traj.x[:, :2]) ** 2, axis=0))
    assert np.all(rmse <= 0.5 * hold), (rmse, hold)
    assert np.all(np.abs(traj.u_cmd) <= U_LIMIT_V)


def test_the_plant_designed_impc_holds_its_input_between_its_50_ms_updates():
    _, traj = _short_step("impc")
    u = traj.u_cmd[: 50 * 20]
    blocks = u.reshape(20, 50, 2)
    assert np.all(blocks == blocks[:, :1, :])  # constant inside each 50 ms period
    assert not np.all(blocks[1:, 0] == blocks[:-1, 0])  # and it changes between them


def test_the_impcs_terminal_weight_solves_the_augmented_models_riccati_equation():
    design = PlantDesign("trms_rig")
    ctrl = make("impc", nominal_model(Ts=0.001), {"nominal": "plant"}, design=design)
    assert isinstance(ctrl, IMPC)
    nom, pr = ctrl.design_nominal, ctrl.params
    A_m, B_m, C_m = augmented_model(nom.G, nom.H, nom.C)
    Q = C_m.T @ np.diag(pr.plant_q_weights) @ C_m
    R = np.diag(pr.plant_r_weights)
    P = ctrl.qp.terminal
    assert P is not None
    # The DARE's residual, by hand: P = A'PA − A'PB (R + B'PB)⁻¹ B'PA + Q.
    res = (
        A_m.T @ P @ A_m
        - A_m.T @ P @ B_m @ np.linalg.solve(R + B_m.T @ P @ B_m, B_m.T @ P @ A_m)
        + Q
        - P
    )
    assert np.abs(res).max() <= 1e-8 * np.abs(P).max()
    assert np.allclose(P, sla.solve_discrete_are(A_m, B_m, Q, R), rtol=1e-9, atol=0)


def test_with_the_terminal_weight_the_unconstrained_first_move_is_the_infinite_horizon_lqr():
    # A DARE terminal cost makes the finite horizon's first move the infinite-horizon optimum.
    design = PlantDesign("trms_rig")
    ctrl = make("impc", nominal_model(Ts=0.001), {"nominal": "plant"}, design=design)
    nom, pr = ctrl.design_nominal, ctrl.params
    A_m, B_m, C_m = augmented_model(nom.G, nom.H, nom.C)
    Q = C_m.T @ np.diag(pr.plant_q_weights) @ C_m
    R = np.diag(pr.plant_r_weights)
    P = sla.solve_discrete_are(A_m, B_m, Q, R)
    K = np.linalg.solve(R + B_m.T @ P @ B_m, B_m.T @ P @ A_m)
    rng = np.random.default_rng(1)
    qp = ctrl.qp
    for _ in range(3):
        xm = rng.normal(size=A_m.shape[0]) * 0.01
        theta = qp.theta(np.zeros(2), xm[: nom.n], xm[nom.n :], np.zeros(2))
        U = qp.K_theta @ theta
        du0 = U[:2]  # u_prev = 0: the first move is the first increment
        assert np.allclose(du0, -K @ xm, rtol=1e-6, atol=1e-9 * np.abs(K @ xm).max())


def test_the_dob_mpcs_plant_gains_with_the_dare_terminal_weight_are_the_lqr_gain():
    design = PlantDesign("trms_rig")
    ctrl = make("dob_mpc", nominal_model(Ts=0.001), {"nominal": "plant"}, design=design)
    nom, pr = ctrl.design_nominal, ctrl.params
    Q = nom.C.T @ np.diag(pr.plant_q_weights) @ nom.C
    R = np.diag(pr.plant_r_weights)
    P = sla.solve_discrete_are(nom.G, nom.H, Q, R)
    K = np.linalg.solve(R + nom.H.T @ P @ nom.H, nom.H.T @ P @ nom.G)
    assert np.allclose(ctrl.K_x, K, rtol=1e-6, atol=1e-9 * np.abs(K).max())
    # The ESO estimates all six states of the rig's model and the two disturbances.
    assert ctrl.observer.n == 6 and ctrl.observer.nd == 2


def test_a_plant_period_that_is_not_a_multiple_of_the_loops_is_refused():
    with pytest.raises(ControllerError, match="control_period_s"):
        make(
            "impc",
            nominal_model(Ts=0.001),
            {"nominal": "plant", "control_period_s": 0.0155},
            design=PlantDesign("trms_rig"),
        )


def test_a_held_call_of_the_plant_designed_impc_reports_the_last_updates_signals():
    # Between its 50 ms updates the IMPC only holds its input, so telemetry() must report the
    # last update's signals (it keeps them rather than recomputing them on every held call),
    # and the next update must refresh them. The cost is checked against the full quadratic
    # form of eq. (5) at the plan (qp.cost), not the shortcut form the telemetry uses.
    from trms_sim.experiment import build_controller, build_plant

    over = ['controllers=[{type = "impc", parameters = {nominal = "plant"}}]']
    exp, _ = load_experiment(ROOT / "experiments" / "rig_step.toml", over)
    ctrl = build_controller(exp, exp.controllers[0])
    y = build_plant(exp).measure()
    r = np.array([0.5, -0.1369])  # the first steps of the scenario: the QP is constrained
    every = ctrl.trim.decimation
    ctrl.reset(y)
    ctrl.step(0.0, y, r)
    at_update = dict(ctrl.telemetry())
    cost = ctrl.qp.cost(ctrl.solver.solution(), ctrl.theta)
    assert at_update["cost"] == pytest.approx(cost, rel=1e-9)
    for k in range(1, every):
        y_k = y.copy()
        y_k[:2] += 1e-3 * k  # the angles move; a held call must not read them
        ctrl.step(k * 1e-3, y_k, r)
        assert dict(ctrl.telemetry()) == at_update
    ctrl.step(every * 1e-3, y_k, r)
    after = ctrl.telemetry()
    assert after["x_hat/x1"] != at_update["x_hat/x1"]  # the update saw the moved angles
    assert after["cost"] == pytest.approx(
        ctrl.qp.cost(ctrl.solver.solution(), ctrl.theta), rel=1e-9
    )


def test_the_plant_designed_impcs_input_chatter_on_the_rig_is_its_encoders_noise():
    # docs/impc.md, "The input's chatter on the rig": the first 8 s of the rig step (the
    # pitch step up at 2 s) with the 2048-count encoders, without quantisation, and with
    # Gaussian noise of the quantisation's std instead (tools/impc_chatter.py runs them whole).
    from tools import impc_chatter

    runs = {name: (params, over) for name, params, over in impc_chatter.variants()}
    names = (
        "defaults (R = 1 V⁻²)",
        "defaults, encoders not quantised",
        "defaults, Gaussian noise of the quantisation's std instead",
    )
    stats = []
    for name in names:
        _, traj, every = impc_chatter.run(*runs[name], duration_s=8.0)
        assert traj.status == "ok", (name, traj.failure)
        stats.append(impc_chatter.input_statistics(traj.u_applied, every, traj.dt))
    quantised, ideal, gaussian = stats
    # Without the noise the chatter goes: a third of the total variation or less, and the
    # median update moves the input by under a millivolt (with the noise: by volts).
    assert np.all(quantised["tv_per_s"] > 3.0 * ideal["tv_per_s"]), (quantised, ideal)
    assert np.all(ideal["median_du"] < 1e-3) and np.all(quantised["median_du"] > 0.5)
    # Noise of the same size, without the staircase, brings it back (within a factor 1.5).
    ratio = gaussian["tv_per_s"] / quantised["tv_per_s"]
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio
    # Consecutive increments reverse about as often as white noise's differences do (2/3, of
    # differences of independent samples), not always (a period-2 limit cycle).
    assert np.all(np.abs(quantised["reversals"] - 2 / 3) < 0.1), quantised["reversals"]

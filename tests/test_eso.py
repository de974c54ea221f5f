"""The ESO/DOB: pole placement, convergence, the two forms, Kalman gain, design checks."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.eso import (
    ESO,
    augment,
    bandwidth_gain,
    check_detectable,
    decoupled_axes,
    kalman_gain,
)
from trms_sim.controller import ControllerError
from trms_sim.model import nominal_model

NOM = nominal_model()
G, H, C, B_dd, TS = NOM.G, NOM.H, NOM.C, NOM.B_dd, NOM.Ts


@pytest.mark.parametrize("w_o", [10.0, 40.0, 120.0])
def test_bandwidth_design_places_every_observer_pole_at_exp_minus_w_o_ts(w_o):
    eso = ESO.from_nominal(NOM, bandwidth_rad_s=w_o)
    pole = np.exp(-w_o * TS)
    axes = decoupled_axes(eso.A_a, eso.C_a)
    assert [sorted(idx) for idx, _ in axes] == [[0, 2, 4], [1, 3, 5]]
    for idx, _ in axes:
        sub = eso.error_matrix[np.ix_(idx, idx)]
        # The characteristic polynomial is well conditioned: it must be (z − p)³ to 1e-9.
        assert np.max(np.abs(np.poly(sub) - np.poly([pole] * 3))) <= 1e-9
    # A triple eigenvalue is computed only to ~eps^(1/3) ≈ 6e-6, so 1e-4 is the fair bound.
    assert np.max(np.abs(eso.error_eigenvalues - pole)) <= 1e-4
    assert abs(eso.spectral_radius - pole) <= 1e-4
    # The gains are decoupled per axis: no cross terms between the two axes.
    assert eso.L[[0, 2, 4], 1].tolist() == [0.0, 0.0, 0.0]
    assert eso.L[[1, 3, 5], 0].tolist() == [0.0, 0.0, 0.0]


def nominal_run(eso: ESO, steps: int, d: np.ndarray, seed: int = 0):
    """Drive the nominal model (6) with random inputs and a constant d; yield per step."""
    rng = np.random.default_rng(seed)
    x = np.array([0.3, -0.2, 0.5, -0.4])
    for _ in range(steps):
        u = rng.uniform(-3.0, 3.0, size=2)
        y = C @ x
        yield x, y, u
        x = G @ x + H @ u + B_dd @ d


@pytest.mark.parametrize("form", ["predictor", "current"])
def test_estimation_error_converges_on_the_nominal_model(form):
    eso = ESO.from_nominal(NOM, bandwidth_rad_s=40.0, form=form)
    eso.reset(np.zeros(4), np.zeros(2))  # wrong initial estimate: x, d unknown
    d = np.array([3.0, -20.0])
    errs = []
    for x, y, u in nominal_run(eso, 1500, d):
        if form == "current":
            eso.correct(y)  # the estimate the law would use at this instant: x̂_{k|k}
            errs.append(np.concatenate([eso.x_hat - x, eso.d_hat - d]))
            eso.predict(u)
        else:
            errs.append(np.concatenate([eso.x_hat - x, eso.d_hat - d]))  # x̂_{k|k−1}
            eso.update(y, u)
    errs = np.abs(np.array(errs))
    assert errs[0].max() >= 1.0  # it did start wrong
    # Triple pole at 0.961: after 1500 steps the error is ~1500² · 0.961^1500 ≈ 1e-20 times
    # the initial one; 1e-8 in absolute terms leaves ample margin for round-off.
    assert errs[-1].max() <= 1e-8


def test_both_forms_share_the_prior_recursion_and_expose_consistent_intermediates():
    pred = ESO.from_nominal(NOM, bandwidth_rad_s=40.0, form="predictor")
    curr = ESO.from_nominal(NOM, bandwidth_rad_s=40.0, form="current")
    for eso in (pred, curr):
        eso.reset(np.array([0.1, 0.0, 0.0, 0.0]), np.zeros(2))
    for _, y, u in nominal_run(pred, 300, np.array([1.0, -2.0]), seed=5):
        prior = pred.z_hat.copy()
        pred.update(y, u)
        curr.correct(y)
        curr.predict(u)
        # The paper's recursion, written out.
        e = y - C @ prior[:4]
        want = np.concatenate(
            [G @ prior[:4] + H @ u + B_dd @ prior[4:] + pred.L_x @ e, prior[4:] + pred.L_d @ e]
        )
        assert np.max(np.abs(pred.z_hat - want)) <= 1e-12
        assert np.max(np.abs(curr.z_hat - pred.z_hat)) <= 1e-12
        assert np.max(np.abs(pred.z_prior - prior)) == 0.0
        assert np.max(np.abs(pred.y_hat - C @ prior[:4])) <= 1e-15
        assert np.max(np.abs(pred.innovation - e)) <= 1e-15
        assert np.max(np.abs(pred.z_post - (prior + pred.M @ e))) <= 1e-12
        assert np.max(np.abs(curr.z_post - pred.z_post)) <= 1e-12
    # Same error dynamics: A_a − L C_a for the prior, (I − M C_a) A_a for the posterior.
    post_dyn = (np.eye(6) - curr.M @ curr.C_a) @ curr.A_a
    assert np.max(np.abs(np.poly(post_dyn) - np.poly(curr.error_matrix))) <= 1e-9


def test_predict_without_a_preceding_correct_is_refused():
    eso = ESO.from_nominal(NOM, form="current")
    with pytest.raises(ControllerError, match="must follow correct"):
        eso.predict(np.zeros(2))


def test_the_kalman_gain_equals_filterpys_converged_gain():
    qx, qd, rv = (1e-6, 1e-6, 1e-4, 1e-4), (0.05, 0.08), (1e-4, 2e-4)
    # filterpy is imported here, not at the top: collecting the suite imports every test module
    # in every worker, and filterpy (it imports scipy.stats) costs about 1 s of CPU each.
    from filterpy.kalman import KalmanFilter

    kg = kalman_gain(G, C, B_dd, qx, qd, rv)
    A_a, _, C_a = augment(G, H, C, B_dd)
    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.F = A_a
    kf.H = C_a
    kf.Q = np.diag(np.concatenate([qx, qd]) ** 2)
    kf.R = np.diag(np.asarray(rv) ** 2)
    kf.P = np.eye(6)
    for _ in range(4000):  # slowest Riccati mode ~0.96² per step: 4000 steps is converged
        kf.predict()
        kf.update(np.zeros(2))
    assert np.linalg.norm(kf.K - kg.M) <= 1e-6 * np.linalg.norm(kg.M)
    assert np.linalg.norm(kf.P_prior - kg.P_prior) <= 1e-6 * np.linalg.norm(kg.P_prior)
    assert np.linalg.norm(kf.P - kg.P_post) <= 1e-6 * np.linalg.norm(kg.P_post)
    eso = ESO(G, H, C, B_dd, kg.L)
    assert eso.spectral_radius < 1.0
    assert np.max(np.abs(eso.M - kg.M)) <= 1e-9 * np.abs(kg.M).max()


def test_a_disturbance_model_with_more_disturbances_than_outputs_is_not_detectable():
    B3 = np.hstack([B_dd, B_dd[:, :1]])  # n_d = 3 > p = 2
    with pytest.raises(ControllerError, match=r"not detectable.*n_d <= p"):
        check_detectable(G, C, B3)
    with pytest.raises(ControllerError, match="not detectable"):
        ESO(G, H, C, B3, np.zeros((7, 2)))


def test_indistinguishable_disturbances_are_not_detectable():
    B_same = np.hstack([B_dd[:, :1], B_dd[:, :1]])  # both enter x3: rank deficit
    with pytest.raises(ControllerError, match=r"rank \[\[G-I, B_dd\], \[C, 0\]\] = 5 < "):
        check_detectable(G, C, B_same)


def test_an_unobservable_unstable_mode_fails_the_pbh_detectability_test():
    G2 = np.diag([1.2, 0.5])  # x1 unstable and never seen by y = x2
    with pytest.raises(ControllerError, match="PBH"):
        check_detectable(G2, np.array([[0.0, 1.0]]), np.array([[0.0], [1e-3]]))


def test_a_gain_with_unstable_error_dynamics_is_refused():
    with pytest.raises(ControllerError, match=r"unstable: spectral radius .* \(must be < 1\)"):
        ESO(G, H, C, B_dd, np.zeros((6, 2)))
    L_bad = bandwidth_gain(G, C, B_dd, TS, 40.0) * -1.0
    with pytest.raises(ControllerError, match="unstable"):
        ESO(G, H, C, B_dd, L_bad)


def test_bad_designs_are_refused_with_a_reason():
    with pytest.raises(ControllerError, match="bandwidth"):
        bandwidth_gain(G, C, B_dd, TS, 0.0)
    with pytest.raises(ControllerError, match="measurement std > 0"):
        kalman_gain(G, C, B_dd, (0, 0, 0, 0), (0.1, 0.1), (0.0, 1e-4))
    with pytest.raises(ControllerError, match="form"):
        ESO(G, H, C, B_dd, bandwidth_gain(G, C, B_dd, TS, 40.0), form="smoother")
    coupled = np.ones((2, 4))
    with pytest.raises(ControllerError, match="one output per decoupled axis"):
        bandwidth_gain(G, coupled, B_dd, TS, 40.0)


@pytest.mark.parametrize("form", ["predictor", "current"])
def test_the_fused_law_is_the_saturated_law_on_the_estimate_then_the_observer_step(form):
    rng = np.random.default_rng(11)
    fused = ESO.from_nominal(NOM, bandwidth_rad_s=30.0, form=form, n_aux=2)
    plain = ESO.from_nominal(NOM, bandwidth_rad_s=30.0, form=form)
    K_z, K_aux = rng.normal(size=(2, 6)) * 20.0, rng.normal(size=(2, 2)) * 20.0
    lo, hi = np.array([-3.0, -2.0]), np.array([2.0, 3.0])
    fused.fuse_law(K_z, K_aux, lo, hi)
    clipped = 0
    for _ in range(100):
        y, a = rng.normal(size=2) * 0.1, rng.normal(size=2) * 0.1
        # The truth, step by step: the estimate the form's law uses, the law, the saturation,
        # then the observer fed the saturated input.
        z_used = plain.correct(y).copy() if form == "current" else plain.z_hat.copy()
        u_unsat = K_z @ z_used + K_aux @ a
        u_true = np.clip(u_unsat, lo, hi)
        if form == "current":
            plain.predict(u_true)
        else:
            plain.update(y, u_true)
        u = fused.control(np.concatenate([y, np.zeros(4)]), a)
        clipped += int(np.any(u_true != u_unsat))
        assert np.abs(fused.u_unsat - u_unsat).max() <= 1e-12
        assert np.abs(u - u_true).max() <= 1e-12
        assert np.abs(fused.z_hat - plain.z_hat).max() <= 1e-12
    assert clipped > 10  # the saturation was exercised


def test_a_fused_law_of_the_wrong_shape_is_refused():
    eso = ESO.from_nominal(NOM, n_aux=2)
    with pytest.raises(ControllerError, match="fused law"):
        eso.fuse_law(np.zeros((2, 4)), np.zeros((2, 2)), -np.ones(2), np.ones(2))

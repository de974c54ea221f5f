"""The EKF and UKF of controllers/estimators.py, against independent truths.

* On an affine model the EKF is the linear Kalman filter: a hand-written Kalman step on the
  zero-order-hold model of scipy's ``cont2discrete``, with the noise of the docs written out
  here, to 1e-10; its gain at the DARE's covariance is python-control's ``dlqe`` gain.
* On a real closed-loop ``trms_rig`` run (5 s, a pitch and a yaw step from rest and a step
  torque on each hinge; the LQI with the EKF, encoders only), the filters are replayed on
  the run's own encoder readings and commands, from the same prior and with the same noise
  (:mod:`tools.estimator_study`): against the plant's true rotor speeds and rates, and
  against the true lumped disturbance of the design model, d = q̈ − f(x, ω, u)[x3, x4] from
  the plant's own accelerations, states and applied inputs. The EKF is compared with the
  linear Kalman ESO (``kalman``) and with the UKF.
* Every controller that estimates accepts ``estimator = "ekf" | "ukf"`` and flies a short rig
  step with it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.estimators import NonlinearObserver, nonlinear_observer
from tools.estimator_study import TS, rig_run, rmse
from tools.estimator_study import replay as study_replay
from trms_sim.controller import ControllerError, make
from trms_sim.design import PlantDesign
from trms_sim.model import nominal_model
from trms_sim.plant import MEASUREMENT_LABELS
from trms_sim.statespace import RIG_STATE_LABELS

ROOT = Path(__file__).resolve().parents[1]
ENCODER_VAR = (2 * math.pi / 2048) ** 2 / 12  # one count's uniform error, q²/12 [rad²]


class LinearDesign:
    """A design model whose dynamics are affine, ẋ = A x + B u (a DesignModel)."""

    state_labels = RIG_STATE_LABELS
    measurement_labels = MEASUREMENT_LABELS
    u_min = np.array([-2.5, -2.5])
    u_max = np.array([2.5, 2.5])

    def __init__(self, A: np.ndarray, B: np.ndarray) -> None:
        self.A, self.B = A, B

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.A @ x + self.B @ u

    def trim(self, angles_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(6), np.zeros(2)

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.A.copy(), self.B.copy()


@pytest.fixture(scope="module")
def rig() -> PlantDesign:
    return PlantDesign("trms_rig")


@pytest.fixture(scope="module")
def linear(rig: PlantDesign) -> LinearDesign:
    # The rig's own linearisation at its level trim: realistic scales (rotor speeds ~100 rad/s).
    x, u = rig.trim(np.zeros(2))
    return LinearDesign(*rig.linearize(x, u))


def _documented_noise(a: float, b: float, sd: float) -> tuple[np.ndarray, np.ndarray]:
    """Q and R as docs/estimators.md states them, written out independently of the code."""
    q = [0.0, 0.0, a * TS, a * TS, b * TS, b * TS, sd * TS, sd * TS]
    return np.diag(np.square(q)), np.diag([ENCODER_VAR, ENCODER_VAR])


A_NOISE, B_NOISE, D_NOISE = 1.0, 10.0, 1.0  # rates, rotors [rad/s²], d's walk [rad/s³]


def _linear_ekf(linear: LinearDesign) -> tuple[NonlinearObserver, np.ndarray, np.ndarray]:
    """Return the EKF on the affine model, its continuous A_z on z = (x, d), and H."""
    obs = nonlinear_observer(
        linear, "ekf", x_trim=np.zeros(6), u_trim=np.zeros(2), Ts=TS,
        process_std_rad_s2=(A_NOISE, B_NOISE), disturbance_std_rad_s3=D_NOISE,
        encoder_std_rad=math.sqrt(ENCODER_VAR),
    )  # fmt: skip
    A_z = np.zeros((8, 8))
    A_z[:6, :6] = linear.A
    A_z[2, 6] = A_z[3, 7] = 1.0
    H = np.zeros((2, 8))
    H[0, 0] = H[1, 1] = 1.0
    return obs, A_z, H


def test_on_an_affine_model_the_ekf_is_the_linear_kalman_filter(linear):
    obs, A_z, H = _linear_ekf(linear)
    # A prior far from the steady state, so that the covariance and the gain vary.
    P0 = np.diag([1e-4, 1e-4, 1e-2, 1e-2, 1e2, 1e2, 1e-1, 1e-1])
    obs.P0 = P0
    x0 = np.array([0.1, -0.3, 0.0, 0.0, -20.0, 15.0, 0.2, -0.1])
    obs.reset(x0[:6], x0[6:])
    # Imported here, not at the top: collecting the suite imports every test module in every
    # worker, and scipy.signal (it imports scipy.stats) costs about 1 s of CPU per process.
    import scipy.signal as ssig

    # The hand-written filter: z = (x, d), the zero-order hold of the augmented model.
    B_z = np.vstack([linear.B, np.zeros((2, 2))])
    Phi, Gam, _, _, _ = ssig.cont2discrete((A_z, B_z, np.eye(8), np.zeros((8, 2))), TS)
    Q, R = _documented_noise(A_NOISE, B_NOISE, D_NOISE)
    z, P = x0.copy(), P0.copy()
    rng = np.random.default_rng(3)
    truth = x0 + rng.normal(0.0, 0.01, 8)
    worst = {"post": 0.0, "prior": 0.0, "P": 0.0}
    for _ in range(300):
        y = H @ truth + rng.normal(0.0, math.sqrt(ENCODER_VAR), 2)
        u = rng.uniform(-1.0, 1.0, 2)
        S = H @ P @ H.T + R
        K = P @ H.T @ np.linalg.inv(S)
        z = z + K @ (y - H @ z)
        P = (np.eye(8) - K @ H) @ P
        post = obs.correct(y).copy()
        worst["post"] = max(worst["post"], np.abs(post - z).max() / np.abs(z).max())
        z = Phi @ z + Gam @ u
        P = Phi @ P @ Phi.T + Q
        prior = obs.predict(u).copy()
        worst["prior"] = max(worst["prior"], np.abs(prior - z).max() / np.abs(z).max())
        worst["P"] = max(worst["P"], np.abs(obs.P - P).max() / np.abs(P).max())
        truth = Phi @ truth + Gam @ u + rng.normal(0.0, 1e-3, 8)
    assert max(worst.values()) <= 1e-10, worst


def test_the_ekfs_gain_at_its_initial_covariance_is_python_controls_dlqe_gain(linear):
    obs, A_z, H = _linear_ekf(linear)
    obs.correct(np.zeros(2))
    # Imported here, not at the top: collecting the suite imports every test module in every
    # worker, and python-control (with scipy.signal and matplotlib.pyplot) costs about 2 s of
    # CPU per process.
    import control as ct
    import scipy.signal as ssig

    Phi = ssig.cont2discrete((A_z, np.zeros((8, 1)), np.eye(8), np.zeros((8, 1))), TS)[0]
    Q, R = _documented_noise(A_NOISE, B_NOISE, D_NOISE)
    _, P, _ = ct.dlqe(Phi, np.eye(8), H, Q, R)
    M = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)  # the filter gain of dlqe's prior P
    K = obs.filter.K
    assert np.abs(K - M).max() <= 1e-6 * np.abs(M).max(), np.abs(K - M).max()


# ------------------------------------------------------------------- the rig, closed loop


@pytest.fixture(scope="module")
def replay(rig):
    """One closed-loop run, and the three filters replayed on its readings and commands."""
    _, traj = rig_run("ekf")
    assert traj.status == "ok", traj.failure
    rep = study_replay(traj, rig)
    return {"traj": traj, "calls": rep.calls, "x": rep.x, "d": rep.d, "est": rep.est}


def test_the_replay_reproduces_the_closed_loops_own_ekf_estimate(replay):
    # The replay is the controller's filter: same readings, commands, prior and noise.
    traj, calls = replay["traj"], replay["calls"]
    ekf = replay["est"]["ekf"]
    assert np.abs(traj.d_hat[calls] - ekf[:, 6:]).max() <= 1e-12
    w = np.column_stack([traj.telemetry["x_hat/omega1"], traj.telemetry["x_hat/omega2"]])
    assert np.abs(w[calls] - ekf[:, 4:6]).max() <= 1e-9


def test_the_ekf_tracks_the_rigs_true_rotor_speeds_rates_and_disturbance(replay):
    x, d, ekf = replay["x"], replay["d"], replay["est"]["ekf"]
    # The rotors run from rest to about 370 and 190 rad/s; from the angles alone the EKF
    # keeps them within 1 rad/s RMS (0.07 and 0.02 when measured), the rates within
    # 0.02 rad/s (0.010, 0.011).
    assert np.abs(x[:, 4:6]).max(axis=0).min() >= 150.0  # a real excursion
    assert np.all(rmse(ekf[:, 4:6] - x[:, 4:6]) <= 1.0), rmse(ekf[:, 4:6] - x[:, 4:6])
    assert np.all(rmse(ekf[:, 2:4] - x[:, 2:4]) <= 0.02), rmse(ekf[:, 2:4] - x[:, 2:4])
    # d: the step torques (and the hinges' Coulomb friction, which the design model leaves
    # out). Over the run the error is at most 0.65 of d's own RMS (0.55 and 0.52 measured);
    # over the last second, after both steps, the mean estimate is within 35 % of the mean
    # true d (14 % and 26 %): a random walk of 1 rad/s³ follows a step in about a second.
    assert np.all(rmse(ekf[:, 6:] - d) <= 0.65 * rmse(d)), (rmse(ekf[:, 6:] - d), rmse(d))
    last = slice(-round(1.0 / TS), None)
    bias = np.abs(ekf[last, 6:].mean(axis=0) - d[last].mean(axis=0))
    assert np.all(bias <= 0.35 * np.abs(d[last].mean(axis=0))), (bias, d[last].mean(axis=0))


def test_the_ekf_is_no_worse_than_the_linear_kalman_eso_on_the_rig(replay):
    # Same readings, prior and noise; the linear filter's rotor model is the trim's, the
    # EKF's the rotors' own. Measured: rotor speeds 0.07, 0.02 rad/s against 10.2, 9.3;
    # rates 0.010, 0.011 against 0.011, 0.018 rad/s; d 0.018, 0.054 against 0.030, 0.200.
    x, d, est = replay["x"], replay["d"], replay["est"]
    for sl, truth in ((slice(4, 6), x[:, 4:6]), (slice(2, 4), x[:, 2:4]), (slice(6, 8), d)):
        ekf, kal = rmse(est["ekf"][:, sl] - truth), rmse(est["kalman"][:, sl] - truth)
        assert np.all(ekf <= kal), (sl, ekf, kal)
    # The rotor speeds by far: at most a tenth of the linear filter's error.
    ekf, kal = rmse(est["ekf"][:, 4:6] - x[:, 4:6]), rmse(est["kalman"][:, 4:6] - x[:, 4:6])
    assert np.all(ekf <= 0.1 * kal), (ekf, kal)


def test_the_ukf_and_the_ekf_agree_on_the_rig_run(replay):
    # Measured largest differences: angles 1e-5 rad (a 300th of an encoder count), rates
    # 3.5e-4 rad/s, rotor speeds 0.015 and 0.003 rad/s, d 3.7e-4 rad/s²: the estimate's
    # spread is small against the curvature of the rotor model, so the second-order terms
    # the UKF adds are too.
    diff = np.abs(replay["est"]["ukf"] - replay["est"]["ekf"]).max(axis=0)
    tol = np.array([5e-5, 5e-5, 2e-3, 2e-3, 0.1, 0.1, 2e-3, 2e-3])
    assert np.all(diff <= tol), diff


# ------------------------------------------------------------------- every controller

CONTROLLERS = ("lqi", "impc", "dob_mpc")


@pytest.mark.parametrize("estimator", ["ekf", "ukf"])
@pytest.mark.parametrize("key", CONTROLLERS)
def test_every_estimating_controller_flies_a_rig_step_with_the_nonlinear_estimator(key, estimator):
    exp, traj = rig_run(estimator, key, duration_s=5.0, torques=False)
    assert traj.status == "ok", traj.failure
    assert np.all(np.abs(traj.u_cmd) <= 2.5)
    # Tracking: within 5 s of a 1.3 s rotor the error is at most 0.7 of holding still's
    # (measured 0.36-0.64 over the six and both axes; with the default kalman 0.39-0.68).
    hold = rmse(traj.r - np.array(exp.plant.initial_angles_rad))
    assert np.all(rmse(traj.r - traj.x[:, :2]) <= 0.7 * hold), (rmse(traj.r - traj.x[:, :2]), hold)
    # The estimates are recorded next to the truth: x̂ and d̂ through the protocol, the
    # rotor speeds as telemetry; at the controller's updates they follow the plant.
    assert traj.x_hat is not None and traj.d_hat is not None
    assert np.all(np.isfinite(traj.d_hat))
    period = {"lqi": 10, "impc": 50, "dob_mpc": 50}[key]
    calls = np.arange(0, len(traj.ctrl_index), period)
    j = traj.ctrl_index[calls]
    w = np.column_stack([traj.telemetry["x_hat/omega1"], traj.telemetry["x_hat/omega2"]])
    # Measured: rotor speeds at most 0.79 rad/s RMS (the IMPC's EKF), rates 0.020 rad/s.
    assert np.all(rmse(w[calls] - traj.rotor_speed[j]) <= 5.0)
    assert np.all(rmse(traj.x_hat[calls, 2:4] - traj.x[j, 2:4]) <= 0.05)


@pytest.mark.parametrize("key", ["impc", "dob_mpc"])
def test_a_nonlinear_estimator_with_the_papers_model_is_refused(key):
    with pytest.raises(ControllerError, match="nominal='plant'"):
        make(key, nominal_model(Ts=1e-3), {"estimator": "ekf"})


@pytest.mark.parametrize("key", CONTROLLERS)
def test_an_ekf_controller_reports_exactly_its_instances_declared_telemetry(key, rig):
    params = {"estimator": "ekf"} | ({} if key == "lqi" else {"nominal": "plant"})
    ctrl = make(key, nominal_model(Ts=1e-3), params, design=rig)
    names = [f.name for f in ctrl.telemetry_fields]
    assert {"x_hat/omega1", "x_hat/omega2"} <= set(names)
    y0 = np.array([0.0, -0.5369, 0.0, 0.0, 0.0, 0.0])
    ctrl.reset(y0)
    assert list(ctrl.telemetry()) == names
    ctrl.step(0.0, y0, np.array([0.1, -0.4]))
    assert list(ctrl.telemetry()) == names
    assert isinstance(getattr(ctrl, "observer", None), NonlinearObserver)


def test_the_default_estimator_is_the_linear_kalman_filter_with_the_classes_telemetry(rig):
    for key in CONTROLLERS:
        params = {} if key == "lqi" else {"nominal": "plant"}
        ctrl = make(key, nominal_model(Ts=1e-3), params, design=rig)
        assert ctrl.params.estimator == "kalman"
        assert ctrl.telemetry_fields is type(ctrl).telemetry_fields
        assert not isinstance(getattr(ctrl, "observer", None), NonlinearObserver)


def test_the_ekfs_estimates_are_recorded_next_to_the_truth_and_read_back(tmp_path):
    # A real .rrd: x̂ and d̂ as the StateEstimator columns, the rotor-speed estimate as the
    # controller's telemetry beside the plant's true rotor speeds, float64 exactly.
    from trms_sim import recording as rc
    from trms_sim.config import load_experiment
    from trms_sim.experiment import run_controller

    over = [
        'controllers=[{type = "dob_mpc", parameters = {nominal = "plant", estimator = "ekf"}}]',
        "run.duration_s=0.5",
    ]
    exp, _ = load_experiment(ROOT / "experiments" / "rig_step.toml", over)
    path = tmp_path / "ekf.rrd"
    rec = rc.Recorder(path, recording_name="ekf", min_send_interval_s=0.0)
    traj = run_controller(exp, exp.controllers[0], base_dir=ROOT, recorder=rec)
    assert traj.status == "ok", traj.failure
    got = rc.read_contents(path)
    for i, ent in enumerate(rc.X_HAT_ENTITIES):
        np.testing.assert_array_equal(got.scalars[ent][1], traj.x_hat[:, i])
    for i, ent in enumerate(rc.D_HAT_ENTITIES):
        np.testing.assert_array_equal(got.scalars[ent][1], traj.d_hat[:, i])
    for i in (1, 2):
        est = got.scalars[rc.telemetry_entity(f"x_hat/omega{i}")][1]
        np.testing.assert_array_equal(est, traj.telemetry[f"x_hat/omega{i}"])
        true = got.scalars[f"plant/rotor/omega{i}"][1]
        np.testing.assert_array_equal(true, traj.rotor_speed[:, i - 1])
    # And the estimate follows the truth: at the updates (every 50 ms) within 1 rad/s.
    calls = np.arange(0, len(traj.ctrl_index), 50)
    w = np.column_stack([traj.telemetry["x_hat/omega1"], traj.telemetry["x_hat/omega2"]])
    assert np.abs(w[calls] - traj.rotor_speed[traj.ctrl_index[calls]]).max() <= 1.0

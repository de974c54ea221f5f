"""State and disturbance estimation from the angle encoders on the plant's nonlinear model.

The controllers designed on the running plant's own model (``lqi``, and ``impc`` /
``dob_mpc`` with ``nominal = "plant"``) estimate their states by default with a
steady-state Kalman filter on the model's linearisation at one trim (``estimator =
"kalman"``). On the rig that linearisation is taken at the trim's rotor speeds, but a run
starts with the motors off and a step moves the rotors far from any one trim: the rotor
thrust and drag are quadratic (and direction-dependent) in the speed, so the linear filter's
rotor model is wrong exactly where it matters. ``estimator = "ekf"`` or ``"ukf"`` replaces it
with a filter on the nonlinear design model itself (:class:`~trms_sim.controller.DesignModel`:
the plant's MJCF, timestep and rig settings, no mismatch, no friction, no noise):

* **State.** z = (x, d): the design model's state x (x1, x2 [rad], x3, x4 [rad/s] and, on
  a rig with rotor dynamics, ω1, ω2 [rad/s]) and the lumped disturbance d = (d1, d2)
  [rad/s²] on the two angular accelerations, a random walk (as the ESO's d)::

      ż = F(z, u) = [f(x, u) + B_d d; 0],   B_d = [0; 0; I; 0],   y = (x1, x2) + v.

* **Measurement.** The two angle encoders (and, where the plant has them, the
  tachometers); linear in z, so both filters' updates are the exact Kalman update.
* **EKF** (filterpy ``ExtendedKalmanFilter``): the mean is propagated over the control
  period Ts with the input held by the exponential (local-linearisation) integrator
  z⁺ = z + φ₁(A_z Ts) Ts F(z, u), A_z = ∂F/∂z at the posterior, φ₁(X) = X⁻¹(e^X − I), and
  the covariance by Φ = e^{A_z Ts}: both from one matrix exponential of
  [[A_z Ts, F Ts], [0, 0]]. On an affine model this is the exact zero-order-hold step, so
  the EKF is then the linear Kalman filter, to rounding (a test checks it).
* **UKF** (filterpy ``UnscentedKalmanFilter``, Merwe's scaled sigma points, α = 1, β = 2,
  κ = 0: 2·n_z + 1 points with positive weights): each sigma point is propagated by
  classical Runge-Kutta 4 on F with the input held, in ``substeps`` equal steps per period
  (chosen at construction so that the fastest mode of the trim linearisation has
  |λ| h ≤ 0.5). No Jacobian: its difference to the EKF is the second-order effect of the
  spread of the estimate.

Noise (per sample, the same model and parameters as the linear Kalman ESO of
:func:`controllers.plant_model.plant_observer`, so that one set of numbers means the same in
both): white acceleration noise held over a period, std a·Ts on the rate rows and b·Ts on the
rotor rows; a random walk of d with increment std σ_d·Ts; the encoders' quantisation on the
angles, a uniform error of one count q = 2π/2048 rad, variance q²/12. The filter starts
from the covariance of the linear Kalman design at the trim (the DARE's prior solution),
i.e. as certain as the steady-state filter it replaces.

:class:`NonlinearObserver` offers the part of :class:`controllers.eso.ESO`'s interface that
the controllers use (``correct``/``predict``/``update``, ``fuse_law``/``control``, the prior
and posterior views), in deviations about the controller's trim, so a controller swaps it in
for its linear observer without other changes. :func:`nonlinear_observer` builds it.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import scipy.linalg as sla

from controllers.eso import EstimateViews, ObserverForm, kalman_gain
from trms_sim.controller import ControllerError, DesignModel, TelemetryField
from trms_sim.model import zoh

if TYPE_CHECKING:  # filterpy is imported where a filter is built: it imports scipy.stats
    # (about 1 s of CPU in every process that lists or loads the controllers)
    from filterpy.kalman import ExtendedKalmanFilter, UnscentedKalmanFilter

__all__ = [
    "EstimatorName",
    "NONLINEAR_ESTIMATORS",
    "estimate_fields",
    "DisturbanceModel",
    "NonlinearObserver",
    "nonlinear_observer",
    "rk4_substeps",
]

EstimatorName = Literal["kalman", "ekf", "ukf"]
"""The ``estimator`` parameter: the linear Kalman filter (the default), an EKF or a UKF."""

NONLINEAR_ESTIMATORS = ("ekf", "ukf")
"""The estimators on the nonlinear design model."""


def estimate_fields(rotors: bool, disturbance: bool) -> tuple[TelemetryField, ...]:
    """Return the telemetry of a nonlinear estimator's extra estimates.

    ``x_hat/omega1``, ``x_hat/omega2`` [rad/s] (the rotor speeds, ``rotors``) and
    ``d_hat/d1``, ``d_hat/d2`` [rad/s²] (``disturbance``): what the controller's x̂ and d̂
    views (the StateEstimator protocol) do not carry, beside the plant's truth in the
    recording.
    """
    out: tuple[TelemetryField, ...] = ()
    if rotors:
        out += tuple(
            TelemetryField(f"x_hat/omega{i}", "rad/s", f"rotor-{i} speed estimate the law used")
            for i in (1, 2)
        )
    if disturbance:
        out += tuple(
            TelemetryField(
                f"d_hat/d{i}", "rad/s²", f"lumped-disturbance estimate d{i} the law's estimate had"
            )
            for i in (1, 2)
        )
    return out


_UKF_ALPHA, _UKF_BETA, _UKF_KAPPA = 1.0, 2.0, 0.0
"""Merwe's sigma-point parameters: λ = α²(n + κ) − n = 0, so every weight but the central
covariance weight (β = 2, the Gaussian optimum) is 1/(2n) and none is negative."""

_RK4_STEP = 0.5
"""The largest |λ| h of the UKF's Runge-Kutta steps (RK4 is stable to |λ h| ≈ 2.8)."""


class DisturbanceModel:
    """The design model with the lumped disturbance on the angular accelerations.

    ż = F(z, u) = [f(x, u) + B_d d; 0] on z = (x, d), d = (d1, d2) [rad/s²] on the rows of
    x3 and x4, the input u held (the plant's input, in its own units).

    Args:
        design: the plant's own model (the experiment's :class:`DesignModel`).
    """

    def __init__(self, design: DesignModel) -> None:
        self.design = design
        self.n = len(tuple(design.state_labels))
        self.nz = self.n + 2
        B_d = np.zeros((self.n, 2))
        B_d[2, 0] = B_d[3, 1] = 1.0
        self.B_d = B_d

    def rate(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return ż = F(z, u) [rad/s, rad/s², rad/s³ (d: 0)], shape (n_z,)."""
        n = self.n
        out = np.zeros(self.nz)
        out[:n] = self.design.dynamics(z[:n], u)
        out[2:4] += z[n:]
        return out

    def jacobian(self, z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return A_z = ∂F/∂z at (z, u): [[∂f/∂x, B_d], [0, 0]] (∂f/∂x by ``design.linearize``)."""
        n = self.n
        A = np.zeros((self.nz, self.nz))
        A[:n, :n] = self.design.linearize(z[:n], u)[0]
        A[:n, n:] = self.B_d
        return A

    def exponential_step(
        self, z: np.ndarray, u: np.ndarray, Ts: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return (z⁺, Φ): the local-linearisation step over Ts [s] and its Jacobian e^{A_z Ts}.

        z⁺ = z + φ₁(A_z Ts) Ts F(z, u): exact for an affine F (the zero-order-hold step),
        second-order accurate otherwise. Both come from one ``expm`` of the (n_z + 1)-square
        matrix [[A_z Ts, F Ts], [0, 0]].
        """
        nz = self.nz
        M = np.zeros((nz + 1, nz + 1))
        M[:nz, :nz] = self.jacobian(z, u) * Ts
        M[:nz, nz] = self.rate(z, u) * Ts
        E = sla.expm(M)
        out: np.ndarray = z + E[:nz, nz]
        return out, E[:nz, :nz]

    def rk4_step(self, z: np.ndarray, u: np.ndarray, Ts: float, substeps: int) -> np.ndarray:
        """Return z after Ts [s] with u held: ``substeps`` classical Runge-Kutta-4 steps."""
        h = Ts / substeps
        f = self.rate
        for _ in range(substeps):
            k1 = f(z, u)
            k2 = f(z + 0.5 * h * k1, u)
            k3 = f(z + 0.5 * h * k2, u)
            k4 = f(z + h * k3, u)
            z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return z


def rk4_substeps(A: np.ndarray, Ts: float) -> int:
    """Return the RK4 steps per period Ts [s] that keep |λ| h ≤ 0.5 for every eigenvalue of A."""
    rho = float(np.max(np.abs(np.linalg.eigvals(A)), initial=0.0))
    return max(1, math.ceil(rho * Ts / _RK4_STEP))


@functools.cache
def _ekf_class() -> Any:
    """Return filterpy's EKF with the mean and Φ of :meth:`DisturbanceModel.exponential_step`.

    The class is made on first use, so that importing this module does not import filterpy.
    """
    from filterpy.kalman import ExtendedKalmanFilter

    class _EKF(ExtendedKalmanFilter):
        x: np.ndarray
        F: np.ndarray

        def __init__(self, model: DisturbanceModel, p: int, Ts: float) -> None:
            super().__init__(dim_x=model.nz, dim_z=p)
            self.model = model
            self.Ts = Ts

        def predict_x(self, u: np.ndarray | float = 0) -> None:
            # filterpy's predict() calls this, then P = F P Fᵀ + Q with the F set here: the
            # Jacobian at the posterior, as the EKF takes it.
            self.x, self.F = self.model.exponential_step(
                self.x, np.asarray(u, dtype=float), self.Ts
            )

    return _EKF


class NonlinearObserver(EstimateViews):
    """An EKF or a UKF on z = (x, d), with the ESO's interface in deviations about a trim.

    The filter runs in absolute terms on the design model; its inputs and outputs are
    deviations δy = y − y*, δu = u − u*, δz = z − (x*, 0) about the controller's trim, as the
    linear observers it replaces (:class:`controllers.eso.ESO`) take and give them.

    Args:
        model: the design model with the disturbance states.
        kind: ``"ekf"`` or ``"ukf"``.
        Ts: the filter's period (the controller's) [s].
        x_origin: x*, the trim state (absolute) [rad, rad/s].
        u_origin: u*, the trim input (absolute, the plant's units).
        rows: the indices of x that are measured (0, 1: the angles; 4, 5: the rotor speeds).
        Q: per-sample process-noise covariance, n_z × n_z.
        R: measurement-noise covariance, p × p.
        P0: the initial covariance of the estimate, n_z × n_z.
        form: ``"current"``: the law uses the posterior ẑ_{k|k}; ``"predictor"``: the prior
            ẑ_{k|k−1}.
        n_aux: spare slots in ``buffer`` after (u, y) for a fused law's auxiliary values.
        substeps: the UKF's Runge-Kutta steps per period.

    Attributes (deviation arrays, updated in place): ``z_prior``, ``x_prior``, ``d_prior``
    (ẑ_{k|k−1}); ``z_post``, ``x_post``, ``d_post`` (ẑ_{k|k}); ``innovation`` (y_k − C x̂_{k|k−1});
    ``y_hat``; ``z_hat``, ``x_hat``, ``d_hat`` (the latest: the posterior after
    :meth:`correct`, else the next prior); ``u``, ``u_unsat`` (the last :meth:`control`'s
    input, saturated and not);
    ``buffer`` = [ẑ | u | y | aux] with ``slice_aux``; ``n``, ``nd``, ``p``, ``m``; ``filter``
    (the filterpy object).
    """

    def __init__(
        self,
        model: DisturbanceModel,
        kind: Literal["ekf", "ukf"],
        *,
        Ts: float,
        x_origin: np.ndarray,
        u_origin: np.ndarray,
        rows: tuple[int, ...],
        Q: np.ndarray,
        R: np.ndarray,
        P0: np.ndarray,
        form: ObserverForm = "current",
        n_aux: int = 0,
        substeps: int = 1,
    ) -> None:
        if kind not in NONLINEAR_ESTIMATORS:
            raise ControllerError(f"estimator {kind!r} unknown; valid: ekf, ukf")
        self.model = model
        self.kind = kind
        self.form: ObserverForm = form
        self.Ts = float(Ts)
        self.n, self.nd, self.nz = model.n, 2, model.nz
        self.p, self.m = len(rows), 2
        nz, p = self.nz, self.p
        H = np.zeros((p, nz))
        for i, j in enumerate(rows):
            H[i, j] = 1.0
        self.H = H
        self.C_a = H
        self.z_origin = np.concatenate([np.asarray(x_origin, dtype=float), np.zeros(2)])
        self.u_origin = np.asarray(u_origin, dtype=float).copy()
        self.y_origin = H @ self.z_origin
        self.Q = np.asarray(Q, dtype=float).copy()
        self.R = np.asarray(R, dtype=float).copy()
        self.P0 = np.asarray(P0, dtype=float).copy()
        self.substeps = int(substeps)
        self.filter: ExtendedKalmanFilter | UnscentedKalmanFilter
        if kind == "ekf":
            self.filter = _ekf_class()(model, p, self.Ts)
        else:
            from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

            points = MerweScaledSigmaPoints(nz, alpha=_UKF_ALPHA, beta=_UKF_BETA, kappa=_UKF_KAPPA)
            self.filter = UnscentedKalmanFilter(
                dim_x=nz, dim_z=p, dt=self.Ts, hx=self._h, fx=self._fx, points=points
            )
        self.filter.Q = self.Q
        self.filter.R = self.R
        # The buffer's layout is the ESO's, so that a caller's views into it (the DOB-MPC's
        # reference slot) mean the same.
        self.n_aux = int(n_aux)
        self.slice_z = slice(0, nz)
        self.slice_u = slice(nz, nz + 2)
        self.slice_y = slice(nz + 2, nz + 2 + p)
        self.slice_aux = slice(nz + 2 + p, nz + 2 + p + self.n_aux)
        self.buffer = np.zeros(nz + 2 + p + self.n_aux)
        self.z_prior = np.zeros(nz)
        self.z_post = np.zeros(nz)
        self._next = np.zeros(nz)
        self.x_prior, self.d_prior = self.z_prior[: self.n], self.z_prior[self.n :]
        self.x_post, self.d_post = self.z_post[: self.n], self.z_post[self.n :]
        self.innovation = np.zeros(p)
        self.y_hat = np.zeros(p)
        self.u = self.buffer[self.slice_u]
        self.u_unsat = np.zeros(2)
        self.law_matrix = np.zeros((2, nz + self.n_aux))
        self.u_min = np.full(2, -np.inf)
        self.u_max = np.full(2, np.inf)
        self.reset()

    # ------------------------------------------------------------------ model hooks
    def _h(self, z: np.ndarray) -> np.ndarray:
        out: np.ndarray = self.H @ z
        return out

    def _fx(self, z: np.ndarray, dt: float, u: np.ndarray) -> np.ndarray:
        return self.model.rk4_step(z, u, dt, self.substeps)

    # ------------------------------------------------------------------ state
    @property
    def P(self) -> np.ndarray:
        """The filter's current covariance (after the last correct or predict), a copy."""
        out: np.ndarray = np.array(self.filter.P, dtype=float)
        return out

    def reset(self, x0: np.ndarray | None = None, d0: np.ndarray | None = None) -> None:
        """Set the prior δẑ_{0|−1} to (x0, d0) (zeros by default) with covariance ``P0``."""
        n = self.n
        self._next[:n] = 0.0 if x0 is None else np.asarray(x0, dtype=float)
        self._next[n:] = 0.0 if d0 is None else np.asarray(d0, dtype=float)
        self.z_prior[:] = self._next
        self.z_post[:] = self._next
        self.filter.x = self.z_origin + self._next
        self.filter.P = self.P0.copy()
        self.innovation[:] = 0.0
        self.y_hat[:] = self.H @ self._next
        self.buffer[:] = 0.0
        self.u_unsat[:] = 0.0
        self._latest = self._next
        self._corrected = False

    # ------------------------------------------------------------------ steps
    def correct(self, y: np.ndarray) -> np.ndarray:
        """Measurement update with δy_k: ``z_hat`` becomes δẑ_{k|k}; returns it (a view)."""
        f = self.filter
        y_abs = np.asarray(y, dtype=float)[: self.p] + self.y_origin
        self.z_prior[:] = self._next
        self.y_hat[:] = self.H @ self._next
        self.innovation[:] = y_abs - self.H @ f.x
        if self.kind == "ekf":
            f.update(y_abs, HJacobian=lambda _z: self.H, Hx=self._h)
        else:
            f.update(y_abs)
            f.P = 0.5 * (f.P + f.P.T)
        np.subtract(f.x, self.z_origin, out=self.z_post)
        self._latest = self.z_post
        self._corrected = True
        return self.z_post

    def predict(self, u_applied: np.ndarray) -> np.ndarray:
        """Time update with the δu_k held over the period: δẑ_{k+1|k}; returns ``z_hat``.

        Must follow :meth:`correct` at the same instant.

        Raises:
            ControllerError: without a :meth:`correct` first.
        """
        if not self._corrected:
            raise ControllerError("predict() must follow correct(y) at the same instant")
        f = self.filter
        u_abs = self.u_origin + np.asarray(u_applied, dtype=float)
        self.buffer[self.slice_u] = u_applied
        if self.kind == "ekf":
            f.predict(u=u_abs)
        else:
            try:
                f.predict(u=u_abs)
            except np.linalg.LinAlgError:
                # Rounding made P indefinite: its nearest positive semi-definite matrix.
                w, V = np.linalg.eigh(0.5 * (f.P + f.P.T))
                f.P = (V * np.maximum(w, 1e-300)) @ V.T
                f.predict(u=u_abs)
            f.P = 0.5 * (f.P + f.P.T)
        np.subtract(f.x, self.z_origin, out=self._next)
        self._latest = self._next
        self._corrected = False
        return self._next

    def update(self, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """:meth:`correct` with δy_k, then :meth:`predict` with δu_k; returns δẑ_{k+1|k}."""
        self.correct(y)
        return self.predict(u_applied)

    # ------------------------------------------------------------------ fused law
    def fuse_law(
        self, K_z: np.ndarray, K_aux: np.ndarray, u_min: np.ndarray, u_max: np.ndarray
    ) -> np.ndarray:
        """Set the saturated linear law δu = sat(K_z δẑ + K_aux a) that :meth:`control` runs.

        As :meth:`controllers.eso.ESO.fuse_law`, with ẑ the estimate of ``form``. Returns
        the law's matrix [K_z, K_aux].
        """
        K_z = np.atleast_2d(np.asarray(K_z, dtype=float))
        K_aux = np.atleast_2d(np.asarray(K_aux, dtype=float))
        if K_z.shape != (2, self.nz) or K_aux.shape != (2, self.n_aux):
            raise ControllerError(
                f"fused law: K_z must be (2, {self.nz}) and K_aux (2, {self.n_aux}), "
                f"got {K_z.shape} and {K_aux.shape}"
            )
        self.law_matrix = np.hstack([K_z, K_aux])
        self.u_min = np.asarray(u_min, dtype=float).copy()
        self.u_max = np.asarray(u_max, dtype=float).copy()
        return self.law_matrix

    def control(self, y: np.ndarray, aux: np.ndarray) -> np.ndarray:
        """One instant of the fused law: correct with δy_k, the law, predict with its δu_k.

        The law reads the posterior (``form = "current"``) or the prior (``"predictor"``)
        and ``aux`` (stored in ``buffer[slice_aux]``); the filter is fed the saturated input.
        Returns ``u``, a view: copy it to keep it.
        """
        self.buffer[self.slice_y] = np.asarray(y, dtype=float)[: self.p]
        self.buffer[self.slice_aux] = aux
        self.correct(y)
        z = self.z_post if self.form == "current" else self.z_prior
        self.buffer[self.slice_z] = z
        K = self.law_matrix
        np.dot(K[:, : self.nz], z, out=self.u_unsat)
        self.u_unsat += K[:, self.nz :] @ self.buffer[self.slice_aux]
        u = np.minimum(np.maximum(self.u_unsat, self.u_min), self.u_max)
        self.predict(u)
        return self.u


def nonlinear_observer(
    design: DesignModel,
    kind: Literal["ekf", "ukf"],
    *,
    x_trim: np.ndarray,
    u_trim: np.ndarray,
    Ts: float,
    process_std_rad_s2: tuple[float, float],
    disturbance_std_rad_s3: float,
    encoder_std_rad: float,
    tachometer_std_rad_s: float | None = None,
    form: ObserverForm = "current",
    n_aux: int = 0,
) -> NonlinearObserver:
    """Return the EKF or UKF of the design model about its trim (x*, u*) at period Ts [s].

    Per-sample noise as :func:`controllers.plant_model.plant_observer`: std
    ``process_std_rad_s2[0]``·Ts on the rate rows, ``[1]``·Ts on the rotor rows,
    ``disturbance_std_rad_s3``·Ts on the increments of d, ``encoder_std_rad`` on the angles
    and ``tachometer_std_rad_s`` on the rotor speeds (measured only when it is given). The
    initial covariance is the prior solution of the DARE of the linearisation at the trim
    with the same noise (:func:`controllers.eso.kalman_gain`).

    Raises:
        ControllerError: the design has no rotor speeds to measure with tachometers, or the
            DARE has no stabilising solution.
    """
    model = DisturbanceModel(design)
    n = model.n
    x_trim = np.asarray(x_trim, dtype=float)
    u_trim = np.asarray(u_trim, dtype=float)
    A, B = design.linearize(x_trim, u_trim)
    a, b = process_std_rad_s2
    state_std = np.array([0.0, 0.0, a * Ts, a * Ts] + [b * Ts] * (n - 4))
    d_std = np.full(2, disturbance_std_rad_s3 * Ts)
    rows: tuple[int, ...] = (0, 1)
    meas_std = [encoder_std_rad, encoder_std_rad]
    if tachometer_std_rad_s is not None:
        if n < 6:
            raise ControllerError(
                "estimator: tachometers need a design model with rotor speeds (omega1, omega2)"
            )
        rows = (0, 1, 4, 5)
        meas_std += [tachometer_std_rad_s] * 2
    C = np.zeros((len(rows), n))
    for i, j in enumerate(rows):
        C[i, j] = 1.0
    G, HB = zoh(A, np.hstack([B, model.B_d]), Ts)
    B_dd = np.asarray(HB)[:, 2:]
    P0 = kalman_gain(np.asarray(G), C, B_dd, state_std, d_std, np.array(meas_std)).P_prior
    A_z = model.jacobian(np.concatenate([x_trim, np.zeros(2)]), u_trim)
    return NonlinearObserver(
        model,
        kind,
        Ts=Ts,
        x_origin=x_trim,
        u_origin=u_trim,
        rows=rows,
        Q=np.diag(np.concatenate([state_std, d_std]) ** 2),
        R=np.diag(np.square(meas_std)),
        P0=P0,
        form=form,
        n_aux=n_aux,
        substeps=rk4_substeps(A_z, Ts),
    )

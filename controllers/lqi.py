"""LQI: a discrete LQR with integral action on the angles, designed on the plant's own model.

The baseline a controls researcher builds first on a TRMS (issue 23, item 1):

1. **Trim.** A steady state (x*, u*) of the running plant's own model (the experiment's
   :class:`~trms_sim.controller.DesignModel`) that holds the beam at ``design_point_rad``:
   ẋ = f(x*, u*) = 0, rotor speeds included on a rig with rotor dynamics.
2. **Linearisation and discretisation.** A, B = ∂f/∂(x, u) at the trim, discretised with a
   zero-order hold at ``control_period_s``: Φ = e^{A Ts}, Γ = ∫₀^Ts e^{A s} ds B.
3. **Gains.** python-control ``dlqr`` on the system augmented with the integrated angle
   error, ξ_{k+1} = ξ_k + Ts (y_k − r_k) [rad·s], y = (x1, x2):

       z = (δx, ξ),  z_{k+1} = [[Φ, 0], [Ts C, I]] z + [[Γ], [0]] δu,
       J = Σ zᵀ diag(Q, Q_rotor, Q_i) z + δuᵀ R δu,   δu = −K z = −K_x δx − K_i ξ.

4. **Reference feedforward.** The steady state of the linear model at the reference,
   x_ss(r) = x* + N_x (r − r*), u_ss(r) = u* + N_u (r − r*) (from [[A, B], [C, 0]]), so a
   step needs no integrator wind-up to reach its new level; the integrator removes what the
   linear model gets wrong. The law is u = sat(u_ss(r) − K_x (x̂ − x_ss(r)) − K_i ξ).
5. **State estimate.** A steady-state Kalman filter (python-control ``dlqe``) on the same
   discrete model, from the angle encoders (and the tachometers, ``use_tachometers``, when
   the plant provides them), with white process noise on every acceleration row; or, with
   ``estimator = "ekf" | "ukf"``, an EKF or UKF on the nonlinear design model with the
   lumped disturbance as extra states (:mod:`controllers.estimators`), whose d̂ the law does
   not use (the integrator takes the offsets) but reports.
6. **Anti-windup: conditional integration (clamping).** Each integrator component keeps its
   value on a step where its increment would push an input that is already beyond its bound
   further out; otherwise it integrates. ``anti_windup = "none"`` integrates always.

The controller runs every ``control_period_s`` (a whole multiple of the loop's period, the
nominal model's Ts) and holds its input between updates.

Default weights follow the published LQI design for the Feedback 33-220 rig, ``design_LQI.m``
(renamed ``design_LQG.m``) of https://github.com/oelisei/TRMS (Q = 1000 on the angles,
rates and integrators, 0.01 on the rotor speeds, R = 1 per input), but with 1, not 1000, on
the rates: on the paper plant the published rate weight damps the steps too much (docs/lqi.md
gives the command that compares the two).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Annotated, Any, ClassVar, Literal, cast

import numpy as np
import scipy.linalg as sla
from pydantic import Field

from controllers.estimators import EstimatorName, NonlinearObserver, nonlinear_observer
from controllers.plant_model import ENCODER_STD_RAD, decimation
from trms_sim.controller import (
    BatchMatrix,
    Controller,
    ControllerBatch,
    ControllerError,
    ControllerParams,
    DesignModel,
    NominalModel,
    TelemetryField,
)

__all__ = ["LQIParams", "LQI", "LQIBatch", "EXTRA_HINT"]

EXTRA_HINT = "pip install trms-sim[control]"
"""How a user gets python-control, which the LQI design needs (the ``control`` extra)."""

Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


def _require_control() -> Any:
    """Return python-control, or raise ImportError naming the extra that provides it."""
    try:
        import control
    except ImportError as exc:
        raise ImportError(
            f"the lqi controller needs python-control, the 'control' extra: {EXTRA_HINT}"
        ) from exc
    return control


class LQIParams(ControllerParams):
    """``[controllers.parameters]`` of ``type = "lqi"``."""

    control_period_s: Pos = Field(
        0.01,
        description="the LQI's sampling period [s]: a whole multiple of the loop's control "
        "period; the design is discretised at it and the input held between updates",
    )
    design_point_rad: tuple[Finite, Finite] = Field(
        (0.0, 0.0), description="(x1, x2) where the trim and the linearisation are taken [rad]"
    )
    Q: tuple[NonNeg, NonNeg, NonNeg, NonNeg] = Field(
        (1000.0, 1000.0, 1.0, 1.0),
        description="state weights on x1, x2 [1/rad²] and x3, x4 [s²/rad²]",
    )
    Q_rotor: tuple[NonNeg, NonNeg] = Field(
        (0.01, 0.01),
        description="weights on the rotor speeds ω1, ω2 [s²/rad²], where the design model "
        "has them (a rig with rotor dynamics)",
    )
    Q_i: tuple[NonNeg, NonNeg] = Field(
        (1000.0, 1000.0),
        description="weights on the integrated angle errors ξ1, ξ2 [1/(rad²·s²)]",
    )
    R: tuple[Pos, Pos] = Field(
        (1.0, 1.0), description="input weights on u1, u2 [1/unit², the plant's input unit]"
    )
    anti_windup: Literal["conditional", "none"] = Field(
        "conditional",
        description="conditional: an integrator holds while its increment would push a "
        "saturated input further out; none: it always integrates (no unit)",
    )
    use_tachometers: bool = Field(
        False,
        description="also correct the estimate with the measured rotor speeds (omega1, "
        "omega2 in the measurement; an error where the plant has none) (no unit)",
    )
    encoder_std_rad: Pos = Field(
        ENCODER_STD_RAD,
        description="the Kalman filter's angle-noise std [rad]; default: a 2048-count "
        "encoder's quantisation, 2π/2048/√12",
    )
    tachometer_std_rad_s: Pos = Field(
        1.0, description="the Kalman filter's rotor-speed noise std [rad/s]"
    )
    process_std_rad_s2: Pos = Field(
        1.0,
        description="the Kalman filter's white process noise on each acceleration row "
        "(ẋ3, ẋ4, and ω̇1, ω̇2 where modelled) [rad/s²]",
    )
    estimator: EstimatorName = Field(
        "kalman",
        description="kalman: the steady-state Kalman filter on the linearisation; ekf, ukf: "
        "an extended or unscented Kalman filter on the nonlinear design model with the lumped "
        "disturbance as states (controllers.estimators; docs/estimators.md) (no unit)",
    )
    disturbance_std_rad_s3: Pos = Field(
        1.0,
        description="estimator = ekf or ukf: the random-walk rate of the lumped disturbance "
        "d [rad/s³]",
    )


def _zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the zero-order-hold discretisation (Φ, Γ) of (A, B) at Ts [s]."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * Ts
    M[:n, n:] = B * Ts
    E = sla.expm(M)
    return E[:n, :n], E[:n, n:]


class LQI(Controller[LQIParams]):
    """Discrete LQR with integral action and a steady-state Kalman filter (see the module).

    Args:
        nominal: the loop's nominal model; only its Ts (the loop's control period) is used.
        params: :class:`LQIParams`.
        design: the running plant's own model (the experiment passes it). Without one the
            controller is designed on the shipped paper plant ``trms``.

    Raises:
        ImportError: python-control (the ``control`` extra) is not installed.
        ControllerError: bad parameters, a period that is not a multiple of the loop's, no
            trim at the design point, or a design the Riccati solvers refuse.
    """

    Params = LQIParams
    key = "lqi"
    needs_design_model: ClassVar[bool] = True
    telemetry_fields = (
        TelemetryField("x_hat/x1", "rad", "x1 estimate the law used at this step"),
        TelemetryField("x_hat/x2", "rad", "x2 estimate the law used at this step"),
        TelemetryField("x_hat/x3", "rad/s", "x3 estimate the law used at this step"),
        TelemetryField("x_hat/x4", "rad/s", "x4 estimate the law used at this step"),
        TelemetryField(
            "x_hat/omega1", "rad/s", "rotor-1 speed estimate; 0 where the model has none"
        ),
        TelemetryField(
            "x_hat/omega2", "rad/s", "rotor-2 speed estimate; 0 where the model has none"
        ),
        TelemetryField("lqi/xi1", "rad·s", "integrated x1 error the law used"),
        TelemetryField("lqi/xi2", "rad·s", "integrated x2 error the law used"),
        TelemetryField("lqi/v1", "N or V", "u1 before saturation, in the plant's input unit"),
        TelemetryField("lqi/v2", "N or V", "u2 before saturation, in the plant's input unit"),
        TelemetryField("lqi/held", "1", "integrator components held by the anti-windup"),
    )

    def __init__(
        self,
        nominal: NominalModel,
        params: ControllerParams | Mapping[str, Any] | None = None,
        *,
        design: DesignModel | None = None,
    ) -> None:
        super().__init__(nominal, params)
        ct = _require_control()
        if design is None:
            from trms_sim.design import PlantDesign

            design = PlantDesign("trms")
        self.design = design
        p = self.params
        self.decimation = decimation(p.control_period_s, nominal.Ts, "lqi")
        self.Ts = self.decimation * nominal.Ts
        try:
            self.x_trim, self.u_trim = design.trim(np.asarray(p.design_point_rad, dtype=float))
        except ValueError as exc:
            raise ControllerError(f"lqi: design_point_rad: {exc}") from None
        n = len(design.state_labels)
        self.n_rotor = n - 4
        self.A, self.B = design.linearize(self.x_trim, self.u_trim)
        self.Phi, self.Gamma = _zoh(self.A, self.B, self.Ts)
        C = np.zeros((2, n))
        C[0, 0] = C[1, 1] = 1.0
        self.C = C
        self._design_gains(ct)
        self._design_feedforward()
        self._design_filter(ct)
        # estimator = ekf | ukf: the filter on the nonlinear model replaces the linear one.
        self.observer: NonlinearObserver | None = None
        if p.estimator != "kalman":
            self.observer = nonlinear_observer(
                design, p.estimator, x_trim=self.x_trim, u_trim=self.u_trim, Ts=self.Ts,
                process_std_rad_s2=(p.process_std_rad_s2, p.process_std_rad_s2),
                disturbance_std_rad_s3=p.disturbance_std_rad_s3,
                encoder_std_rad=p.encoder_std_rad,
                tachometer_std_rad_s=p.tachometer_std_rad_s if p.use_tachometers else None,
            )  # fmt: skip
        self.u_min = np.asarray(design.u_min, dtype=float)
        self.u_max = np.asarray(design.u_max, dtype=float)
        self.reset()

    def _design_gains(self, ct: Any) -> None:
        """Set K = [K_x, K_i], dlqr's gain on the plant augmented with the angle integrators."""
        p, n, C = self.params, self.x_trim.size, self.C
        # The augmented system: the plant and the integrated angle error.
        Aa = np.block([[self.Phi, np.zeros((n, 2))], [self.Ts * C, np.eye(2)]])
        Ba = np.vstack([self.Gamma, np.zeros((2, 2))])
        q_x = [*p.Q, *p.Q_rotor[: self.n_rotor]]
        self.Q_aug = np.diag([*q_x, *p.Q_i])
        self.R = np.diag(p.R)
        try:
            K, _, _ = ct.dlqr(Aa, Ba, self.Q_aug, self.R)
        except (ValueError, np.linalg.LinAlgError, ct.ControlArgument, ct.ControlDimension) as exc:
            raise ControllerError(f"lqi: dlqr refused the design: {exc}") from None
        self.K = np.asarray(K, dtype=float)
        self.K_x, self.K_i = self.K[:, :n], self.K[:, n:]

    def _design_feedforward(self) -> None:
        """Set N_x, N_u: the linear model's steady state per unit angle offset."""
        n = self.x_trim.size
        M = np.block([[self.A, self.B], [self.C, np.zeros((2, 2))]])
        try:
            N = np.linalg.solve(M, np.vstack([np.zeros((n, 2)), np.eye(2)]))
        except np.linalg.LinAlgError:
            raise ControllerError("lqi: the linearisation has no steady state per angle") from None
        self.N_x, self.N_u = N[:n], N[n:]

    def _design_filter(self, ct: Any) -> None:
        """Set the steady-state Kalman filter: which entries of y it reads, P and the gain M."""
        p, design = self.params, self.design
        labels = tuple(design.state_labels)
        n = len(labels)
        meas = tuple(design.measurement_labels)
        rows = ["x1", "x2"]
        stds = [p.encoder_std_rad] * 2
        if p.use_tachometers:
            missing = [k for k in ("omega1", "omega2") if k not in meas or k not in labels]
            if missing:
                raise ControllerError(
                    "lqi: use_tachometers: the plant provides no rotor-speed measurement "
                    f"({', '.join(missing)} not in its measurement {list(meas)} and state)"
                )
            rows += ["omega1", "omega2"]
            stds += [p.tachometer_std_rad_s] * 2
        self.y_index = np.array([meas.index(k) for k in rows])
        self.C_kf = np.zeros((len(rows), n))
        for i, k in enumerate(rows):
            self.C_kf[i, labels.index(k)] = 1.0
        G = np.zeros((n, n - 2))
        G[2:, :] = np.eye(n - 2) * self.Ts  # white acceleration noise, held over a period
        self.G = G
        self.QN = np.eye(n - 2) * p.process_std_rad_s2**2
        self.RN = np.diag(np.square(stds))
        try:
            _, P, _ = ct.dlqe(self.Phi, G, self.C_kf, self.QN, self.RN)
        except (ValueError, np.linalg.LinAlgError, ct.ControlArgument, ct.ControlDimension) as exc:
            raise ControllerError(f"lqi: dlqe refused the filter design: {exc}") from None
        self.P = np.asarray(P, dtype=float)
        S = self.C_kf @ self.P @ self.C_kf.T + self.RN
        # The filter's correction gain, x̂_k = x̂_k⁻ + M (y_k − C x̂_k⁻): P is the a-priori
        # covariance that dlqe's Riccati equation gives.
        self.M = np.linalg.solve(S, self.C_kf @ self.P).T
        self.y_trim = self.C_kf @ self.x_trim

    @classmethod
    def batched(cls, members: Sequence[Controller[Any]]) -> ControllerBatch:
        """Return a vectorised :class:`LQIBatch`, or the looping default.

        Vectorised when the members share their period, their anti-windup, their model size
        and which sensors they read.
        """
        ms = [c for c in members if isinstance(c, LQI)]
        if (
            len(ms) == len(members)
            and len(
                {(c.decimation, c.params.anti_windup, c.x_trim.size, tuple(c.y_index)) for c in ms}
            )
            == 1
        ):
            return LQIBatch(ms)
        return ControllerBatch(members)

    def shares_in_batch(self) -> bool:
        """Return True: the LQI's batch (:class:`LQIBatch`) is vectorised."""
        return True

    # ---------------------------------------------------------------- the law
    @property
    def update_period_s(self) -> float:
        """``control_period_s`` [s]: the law runs every decimation-th call and holds between."""
        return self.Ts

    def reset(self, y0: np.ndarray | None = None) -> None:
        """Start again: the estimate at the trim (its angles from ``y0`` when given), ξ = 0.

        With ``estimator = "ekf" | "ukf"`` the estimate starts at rest instead: the angles
        from ``y0`` (else the trim's), rates and rotor speeds 0, d̂ = 0.
        """
        n = self.x_trim.size
        self._dx_prior = np.zeros(n)
        if y0 is not None:
            self._dx_prior[:2] = np.asarray(y0, dtype=float)[:2] - self.x_trim[:2]
        self._dx = self._dx_prior.copy()
        if self.observer is not None:
            # The nonlinear filter starts where the plant does, the beam still and the motors
            # off (the plant-mode observers' prior): its rotor model holds far from the trim,
            # and a prior at the trim's rotor speeds would be read as a disturbance.
            rest = np.zeros(n)
            rest[:2] = self.x_trim[:2] + self._dx_prior[:2]
            self.observer.reset(rest - self.x_trim, np.zeros(2))
            self._dx = rest - self.x_trim
        self._xi = np.zeros(2)
        self._xi_used = np.zeros(2)
        self._v = self.u_trim.copy()
        self._u = np.clip(self.u_trim, self.u_min, self.u_max)
        self._held = 0
        self._calls = 0

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u = (u1, u2), in the plant's input units, for measurement y and reference r.

        Every ``decimation``-th call (the first included) corrects the estimate, computes the
        law and predicts the next estimate; in between the last input is held.
        """
        k = self._calls
        self._calls += 1
        if k % self.decimation:
            held: np.ndarray = self._u.copy()
            return held
        y = np.asarray(y, dtype=float)
        r = np.asarray(r, dtype=float)
        obs = self.observer
        if obs is None:
            innovation = y[self.y_index] - self.y_trim - self.C_kf @ self._dx_prior
            dx = self._dx_prior + self.M @ innovation
        else:
            dx = obs.correct(y[self.y_index] - self.y_trim)[: self.x_trim.size].copy()
        dr = r - np.asarray(self.params.design_point_rad)
        dx_ss = self.N_x @ dr
        v = self.u_trim + self.N_u @ dr - self.K_x @ (dx - dx_ss) - self.K_i @ self._xi
        u = np.minimum(np.maximum(v, self.u_min), self.u_max)
        # Conditional integration: a component holds when its increment drives a saturated
        # input further beyond its bound.
        dxi = self.Ts * (y[:2] - r)
        self._held = 0
        if self.params.anti_windup == "conditional":
            beyond = np.sign(v - u)  # +1 above the upper bound, −1 below the lower, 0 inside
            if beyond.any():
                push = -self.K_i * dxi  # push[j, i]: what ξ_i's increment adds to input j
                for i in range(2):
                    if np.any(beyond * push[:, i] > 0):
                        dxi[i] = 0.0
                        self._held += 1
        self._xi_used = self._xi
        self._xi = self._xi + dxi
        self._dx = dx
        if obs is None:
            self._dx_prior = self.Phi @ dx + self.Gamma @ (u - self.u_trim)
        else:
            obs.predict(u - self.u_trim)
        self._v = v
        self._u = u
        out: np.ndarray = u.copy()
        return out

    # ---------------------------------------------------------------- views
    @property
    def x_hat(self) -> np.ndarray:
        """The state estimate (x1, x2 [rad], x3, x4 [rad/s]) the law last used, shape (4,)."""
        out: np.ndarray = (self.x_trim + self._dx)[:4]
        return out

    @property
    def d_hat(self) -> np.ndarray | None:
        """The EKF's or UKF's d̂ (d1, d2) [rad/s²] at the last update, for the recording.

        The law does not use it (its integrator takes the offsets). None with the linear
        Kalman filter, which has no d.
        """
        if self.observer is None:
            return None
        out: np.ndarray = self.observer.d_post.copy()
        return out

    @property
    def rotor_speed_hat(self) -> np.ndarray:
        """The rotor-speed estimate (ω1, ω2) [rad/s]; zeros where the model has none."""
        if not self.n_rotor:
            return np.zeros(2)
        out: np.ndarray = (self.x_trim + self._dx)[4:6]
        return out

    @property
    def xi(self) -> np.ndarray:
        """The integrated angle error (ξ1, ξ2) the law last used [rad·s], a copy."""
        out: np.ndarray = self._xi_used.copy()
        return out

    def telemetry(self) -> Mapping[str, float]:
        """Return the last update's estimate, integrator, unsaturated input and hold count.

        Keys (:attr:`telemetry_fields`): ``x_hat/x1..x4`` (equal to :attr:`x_hat`),
        ``x_hat/omega1, omega2``, ``lqi/xi1, xi2``, ``lqi/v1, v2``, ``lqi/held``.
        """
        xh, w = self.x_hat, self.rotor_speed_hat
        return {
            "x_hat/x1": float(xh[0]),
            "x_hat/x2": float(xh[1]),
            "x_hat/x3": float(xh[2]),
            "x_hat/x4": float(xh[3]),
            "x_hat/omega1": float(w[0]),
            "x_hat/omega2": float(w[1]),
            "lqi/xi1": float(self._xi_used[0]),
            "lqi/xi2": float(self._xi_used[1]),
            "lqi/v1": float(self._v[0]),
            "lqi/v2": float(self._v[1]),
            "lqi/held": float(self._held),
        }


class LQIBatch(ControllerBatch):
    """K LQIs stepped together: :meth:`LQI.step`'s filter, law and anti-windup on K rows.

    Every product is the member's own (:class:`~trms_sim.controller.BatchMatrix`), so each
    row is what the member alone computes. The members are reset through the batch and not
    stepped themselves.
    """

    def __init__(self, members: Sequence[LQI]) -> None:
        super().__init__(members)
        c0 = members[0]
        self._dec = c0.decimation
        self._conditional = c0.params.anti_windup == "conditional"
        self._y_index = c0.y_index
        self._n_rotor = c0.n_rotor

        def mats(name: str) -> BatchMatrix:
            return BatchMatrix([getattr(c, name) for c in members])

        self._C_kf, self._M, self._N_x, self._N_u = (mats(k) for k in ("C_kf", "M", "N_x", "N_u"))
        self._K_x, self._K_i, self._Phi, self._Gamma = (
            mats(k) for k in ("K_x", "K_i", "Phi", "Gamma")
        )
        K_i = self._K_i.matrix
        self._K_i3 = K_i if K_i.ndim == 3 else K_i[None]

        def rows(values: list[np.ndarray]) -> np.ndarray:
            return np.stack([np.asarray(v, dtype=float) for v in values])

        self._y_trim = rows([c.y_trim for c in members])
        self._u_trim = rows([c.u_trim for c in members])
        self._x_trim = rows([c.x_trim for c in members])
        self._point = rows([np.asarray(c.params.design_point_rad) for c in members])
        self._u_min = rows([c.u_min for c in members])
        self._u_max = rows([c.u_max for c in members])
        self._Ts = np.array([[c.Ts] for c in members])
        self._calls = 0

    def reset(self, Y0: np.ndarray) -> None:
        """Reset every member with row i of ``Y0`` and take over their states.

        One member at a time, its state read at once: one instance may stand for several.
        """
        self.errors = [None] * self.K
        self.active[:] = True
        rows: dict[str, list[np.ndarray]] = {k: [] for k in ("_dx_prior", "_dx", "_xi",
                                                           "_xi_used", "_v", "_u")}  # fmt: skip
        for c, y0 in zip(cast(list[LQI], self.members), Y0, strict=True):
            c.reset(y0)
            for k, v in rows.items():
                v.append(np.array(getattr(c, k), dtype=float))
        self._dx_prior, self._dx, self._xi, self._xi_used, self._v, self._u = (
            np.stack(v) for v in rows.values()
        )
        self._held = np.zeros(self.K)
        self._calls = 0

    def step_batch(self, t: float, Y: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Return the K inputs (K, 2), in the plant's units; held between updates."""
        k = self._calls
        self._calls += 1
        if k % self._dec:
            return self._u.copy()
        innovation = Y[:, self._y_index] - self._y_trim - self._C_kf.apply(self._dx_prior)
        dx = self._dx_prior + self._M.apply(innovation)
        dr = R - self._point
        dx_ss = self._N_x.apply(dr)
        v = self._u_trim + self._N_u.apply(dr) - self._K_x.apply(dx - dx_ss)
        v = v - self._K_i.apply(self._xi)
        u = np.minimum(np.maximum(v, self._u_min), self._u_max)
        dxi = self._Ts * (Y[:, :2] - R)
        held = np.zeros(self.K)
        if self._conditional:
            beyond = np.sign(v - u)  # (K, 2): +1 above the upper bound, −1 below the lower
            push = -self._K_i3 * dxi[:, None, :]  # push[k, j, i]: ξ_i's increment on input j
            hold = np.any(beyond[:, :, None] * push > 0, axis=1)  # (K, 2) by ξ component
            dxi[hold] = 0.0
            held = hold.sum(axis=1).astype(float)
        self._held = held
        self._xi_used = self._xi
        self._xi = self._xi + dxi
        self._dx = dx
        self._dx_prior = self._Phi.apply(dx) + self._Gamma.apply(u - self._u_trim)
        self._v = v
        self._u = u
        out: np.ndarray = u.copy()
        return out

    def telemetry_batch(self) -> dict[str, np.ndarray]:
        """Return each telemetry name to its K values (:meth:`LQI.telemetry`'s, per row)."""
        x = self._x_trim + self._dx
        w = x[:, 4:6] if self._n_rotor else np.zeros((self.K, 2))
        return {
            "x_hat/x1": x[:, 0].copy(),
            "x_hat/x2": x[:, 1].copy(),
            "x_hat/x3": x[:, 2].copy(),
            "x_hat/x4": x[:, 3].copy(),
            "x_hat/omega1": w[:, 0].copy(),
            "x_hat/omega2": w[:, 1].copy(),
            "lqi/xi1": self._xi_used[:, 0].copy(),
            "lqi/xi2": self._xi_used[:, 1].copy(),
            "lqi/v1": self._v[:, 0].copy(),
            "lqi/v2": self._v[:, 1].copy(),
            "lqi/held": self._held.copy(),
        }

    @property
    def x_hat_batch(self) -> np.ndarray:
        """The state estimates the last update's law used, (K, 4) [rad, rad/s]."""
        out: np.ndarray = (self._x_trim + self._dx)[:, :4]
        return out

    @property
    def d_hat_batch(self) -> None:
        """None: the LQI estimates no disturbance."""
        return None

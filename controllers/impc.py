"""The paper's IMPC (section 2.2): Wang's Δu-augmented MPC with input constraints, eqs. (4)-(5).

Prediction model, eq. (4), built from the nominal model's Euler discretisation (G, H, C)::

    x_m = [Δx_k; y_k],   A_m = [[G, 0], [C G, I]],   B_m = [H; C H],   C_m = [0, I].

QP, eq. (5), with the conventional (Wang 2009) output indexing y_{k+1} … y_{k+N}::

    min_ΔU  Σ_{j=1..N} ||r − y_{k+j}||²_Q + Σ_{j=0..N−1} ||Δu_{k+j}||²_R
    s.t.    u_min <= u_{k−1} + Δu_k + … + Δu_{k+j} <= u_max,  j = 0 … N−1.

The decision variable is the absolute input sequence U = (u_k … u_{k+N−1}) instead of ΔU, so
every input constraint is a simple bound. The problem is condensed once at construction; per
step only the linear term changes, and it is one small matrix-vector product in
θ = [r; Δx_k; y_k; u_{k−1}]. ``docs/impc.md`` gives the derivation.

Per step: the unconstrained optimum U* = K θ (precomputed gain) is formed first; when it
satisfies the bounds it *is* the constrained optimum and the solver is not called. When the
Hessian is block diagonal across inputs (it is exactly, for the paper's decoupled nominal
model) the QP splits into one independent QP per block, each with its own shortcut.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal, cast

import numpy as np
from pydantic import Field, model_validator

from controllers.actuator import (
    ThrustPrediction,
    design_model,
    thrust_now,
    thrust_observer,
)
from controllers.eso import ESO, ObserverForm
from controllers.estimators import EstimatorName, NonlinearObserver, estimate_fields
from controllers.plant_model import (
    ENCODER_STD_RAD,
    PlantTrim,
    check_plant_mode,
    dare_state_weight,
    plant_estimator,
    plant_nominal,
    plant_observer_spec,
    resting_state,
)
from controllers.qp import QPStatus, SplitQP
from trms_sim.controller import (
    BatchMatrix,
    Controller,
    ControllerBatch,
    ControllerError,
    ControllerParams,
    DesignModel,
    NominalModel,
    Prediction,
    TelemetryField,
    batch_dot,
)
from trms_sim.params import PAPER_WEIGHTS

__all__ = [
    "TELEMETRY_FIELDS",
    "TELEMETRY_KEYS",
    "CondensedQP",
    "augmented_model",
    "condense",
    "IMPCParams",
    "IMPC",
    "IMPCBatch",
]

TELEMETRY_FIELDS = (
    TelemetryField("x_hat/x1", "rad", "x1, the state the step used (measured or estimated)"),
    TelemetryField("x_hat/x2", "rad", "x2, the state the step used (measured or estimated)"),
    TelemetryField("x_hat/x3", "rad/s", "x3, the state the step used (measured or estimated)"),
    TelemetryField("x_hat/x4", "rad/s", "x4, the state the step used (measured or estimated)"),
    TelemetryField(
        "solver/status",
        "1",
        "controllers.qp.QPStatus of the step: 2 UNCONSTRAINED (the unconstrained optimum), "
        "1 OPTIMAL (solved, or proved saturated), "
        "< 0 the first failed block's failure (−1 MAX_ITER, −2 INFEASIBLE, −3 INACCURATE, "
        "−4 FAILED)",
        "int64",
    ),
    TelemetryField(
        "solver/iterations", "1", "solver iterations this step, over all blocks", "int64"
    ),
    TelemetryField(
        "solver/fallbacks",
        "1",
        "steps since reset in which a solve failed (cumulative)",
        "int64",
    ),
    TelemetryField("solver/active_bounds", "1", "input bounds active in the applied plan", "int64"),
    TelemetryField(
        "solver/used_shortcut",
        "1",
        "1 when no solver was called this step (either shortcut)",
        "bool",
    ),
    TelemetryField(
        "cost", "1", "eq. (5) at the applied plan U, constant included (the QP's optimal value)"
    ),
)
"""What :meth:`IMPC.telemetry` reports, in order."""

TELEMETRY_KEYS = tuple(f.name for f in TELEMETRY_FIELDS)
"""The telemetry keys of :class:`IMPC`, fixed after ``reset``."""

_NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
_Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
_Finite = Annotated[float, Field(allow_inf_nan=False)]


def augmented_model(
    G: np.ndarray, H: np.ndarray, C: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (A_m, B_m, C_m) of eq. (4) on x_m = [Δx; y].

    Args:
        G: discrete state matrix, n×n.
        H: discrete input matrix, n×m [state units per N].
        C: output matrix, p×n.

    Returns:
        A_m = [[G, 0], [C G, I]] (n+p)², B_m = [H; C H] (n+p)×m, C_m = [0, I] p×(n+p).
    """
    n, p = G.shape[0], C.shape[0]
    A_m = np.block([[G, np.zeros((n, p))], [C @ G, np.eye(p)]])
    B_m = np.vstack([H, C @ H])
    C_m = np.hstack([np.zeros((p, n)), np.eye(p)])
    return A_m, B_m, C_m


@dataclass(frozen=True)
class CondensedQP:
    """The condensed QP (5) in the absolute inputs U = (u_0 … u_{N−1}), natural order.

    With θ = [r; Δx; y; u_prev] (lengths p, n, p, m), the cost of eq. (5) is exactly
    ``0.5 Uᵀ H U + (F_theta θ)ᵀ U + c(θ)``, and the bounds are ``lb <= U <= ub``.

    Attributes:
        N: horizon [steps]; n, m, p: state, input, output dimensions.
        A_m, B_m, C_m: the augmented model (4).
        Fy: free response, Y = Fy x_m + Phi ΔU; Fy is (N p)×(n+p).
        Phi: forced response to ΔU, (N p)×(N m), block lower triangular.
        D, E: ΔU = D U − E u_prev.
        q_bar, r_bar: diagonals of the stacked Q and R.
        H: Hessian 2 (Ψᵀ Q̄ Ψ + Dᵀ R̄ D), Ψ = Phi D, (N m)×(N m).
        F_theta: linear-term map, f = F_theta θ, (N m)×(2p+n+m).
        K_theta: unconstrained optimum, U* = K_theta θ = −H⁻¹ F_theta θ.
        lb, ub: stacked input bounds [N].
        W_theta: the unconstrained optimal value as a form in θ, J(U*) = θᵀ W_theta θ,
            (2p+n+m)×(2p+n+m) (see :meth:`cost_near_optimum`).
        terminal: the terminal weight P on the augmented state's error x_m,N − [0; r],
            (n+p)×(n+p), or None (the paper's eq. (5) has none).
        FN, PhiN: x_m,N = FN x_m + PhiN ΔU (with a terminal weight; else None).
    """

    N: int
    n: int
    m: int
    p: int
    A_m: np.ndarray
    B_m: np.ndarray
    C_m: np.ndarray
    Fy: np.ndarray
    Phi: np.ndarray
    D: np.ndarray
    E: np.ndarray
    q_bar: np.ndarray
    r_bar: np.ndarray
    H: np.ndarray
    F_theta: np.ndarray
    K_theta: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    W_theta: np.ndarray
    terminal: np.ndarray | None = None
    FN: np.ndarray | None = None
    PhiN: np.ndarray | None = None

    def theta(self, r: np.ndarray, dx: np.ndarray, y: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Stack θ = [r; Δx; y; u_prev] (rad; state units; rad; N)."""
        return np.concatenate([r, dx, y, u_prev]).astype(float)

    def linear_term(self, theta: np.ndarray) -> np.ndarray:
        """Return f = F_theta θ."""
        f: np.ndarray = self.F_theta @ theta
        return f

    def cost(self, U: np.ndarray, theta: np.ndarray) -> float:
        """Return the cost of eq. (5) of the input sequence U (flat, natural order) at θ.

        Evaluated from the quadratic form, constant included:
        0.5 Uᵀ H U + fᵀ U + eᵀ Q̄ e + u_prevᵀ R u_prev, where e = T r − Fy x_m + Phi E u_prev.
        """
        p, n, m = self.p, self.n, self.m
        r, xm, u_prev = theta[:p], theta[p : 2 * p + n], theta[2 * p + n :]
        e = np.tile(r, self.N) - self.Fy @ xm + self.Phi @ (self.E @ u_prev)
        c = e @ (self.q_bar * e) + u_prev @ (self.r_bar[:m] * u_prev)
        if self.terminal is not None and self.FN is not None and self.PhiN is not None:
            eN = -self.FN @ xm + self.PhiN @ (self.E @ u_prev)
            eN[n:] += r
            c += float(eN @ self.terminal @ eN)
        U = np.ravel(U)
        return float(0.5 * U @ self.H @ U + self.linear_term(theta) @ U + c)

    def cost_near_optimum(self, U: np.ndarray | None, theta: np.ndarray) -> float:
        """Return :meth:`cost` of U at θ from the unconstrained optimum, with small products.

        The cost is quadratic in U with its minimum at U* = K_theta θ, so exactly
        J(U) = θᵀ W_theta θ + 0.5 δᵀ H δ with δ = U − U*. For U = U* (a step the
        unconstrained optimum solved) the second term is 0 and is not formed: one
        (2p+n+m)-form instead of the (N m)-products of :meth:`cost`.

        Args:
            U: the plan, flat in natural order [N]; None for U* itself.
            theta: θ = [r; Δx; y; u_prev] [rad; state units; rad; N].
        """
        j = float(theta @ self.W_theta @ theta)
        if U is None:
            return j
        delta = np.ravel(U) - self.K_theta @ theta
        return j + 0.5 * float(delta @ self.H @ delta)


def condense(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    N: int,
    q: np.ndarray,
    r: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    terminal: np.ndarray | None = None,
) -> CondensedQP:
    """Condense eq. (5) over the augmented model (4) into a QP in the absolute inputs.

    Args:
        G: nominal discrete state matrix, n×n.
        H: nominal discrete input matrix, n×m.
        C: output matrix, p×n.
        N: horizon [steps], >= 1.
        q: output weights, Q = diag(q) [1/rad²], length p, >= 0.
        r: input-increment weights, R = diag(r) [1/N²], length m, > 0.
        u_min: lower input bounds, length m [N].
        u_max: upper input bounds, length m [N].
        terminal: optional terminal weight P, (n+p)×(n+p), adding
            ||x_m,N − [0; r]||²_P to the cost (x_m,N = [Δx_{k+N}; y_{k+N}]: with r held,
            [0; r] is where the augmented state rests at the reference). None: eq. (5).
    """
    n, m, p = G.shape[0], H.shape[1], C.shape[0]
    A_m, B_m, C_m = augmented_model(G, H, C)
    na = n + p
    Fy, Phi = _output_response(A_m, B_m, C_m, N)
    D = np.eye(N * m) - np.eye(N * m, k=-m)
    E = np.zeros((N * m, m))
    E[:m] = np.eye(m)
    q_bar = np.tile(np.asarray(q, dtype=float), N)
    r_bar = np.tile(np.asarray(r, dtype=float), N)
    Psi = Phi @ D
    PsiTQ = Psi.T * q_bar
    Hqp = 2.0 * (PsiTQ @ Psi + (D.T * r_bar) @ D)
    FN = PhiN = PsiN = None
    if terminal is not None:
        FN, PhiN = _terminal_response(A_m, B_m, N)
        PsiN = PhiN @ D
        Hqp = Hqp + 2.0 * (PsiN.T @ terminal @ PsiN)
    Hqp = 0.5 * (Hqp + Hqp.T)
    T = np.tile(np.eye(p), (N, 1))
    # f = −2 Ψᵀ Q̄ (T r − Fy x_m + Phi E u_prev) − 2 Dᵀ R̄ E u_prev, split by the blocks of θ.
    F_r = -2.0 * PsiTQ @ T
    F_xm = 2.0 * PsiTQ @ Fy
    F_u = -2.0 * (PsiTQ @ (Phi @ E) + (D.T * r_bar) @ E)
    if terminal is not None and FN is not None and PhiN is not None and PsiN is not None:
        # The terminal error e_N = [0; r] − FN x_m + PhiN E u_prev − PsiN U, weighted by P.
        PsiTP = PsiN.T @ terminal
        Tn = np.vstack([np.zeros((n, p)), np.eye(p)])
        F_r = F_r - 2.0 * PsiTP @ Tn
        F_xm = F_xm + 2.0 * PsiTP @ FN
        F_u = F_u - 2.0 * PsiTP @ (PhiN @ E)
    F_theta = np.hstack([F_r, F_xm, F_u])
    try:
        L = np.linalg.cholesky(Hqp)
    except np.linalg.LinAlgError:
        raise ControllerError("IMPC: the condensed Hessian is not positive definite") from None
    K_theta = -np.linalg.solve(L.T, np.linalg.solve(L, F_theta))
    # The constant c(θ) = eᵀQ̄e + u_prevᵀR u_prev with e = L_e θ (the blocks of `cost`), and
    # J(U*) = c(θ) + 0.5 U*ᵀH U* + θᵀF_thetaᵀU* = c(θ) + 0.5 θᵀ F_thetaᵀ K_theta θ.
    L_e = np.hstack([T, np.zeros((N * p, n)), np.zeros((N * p, p)), Phi @ E])
    L_e[:, p : p + na] = -Fy
    M = (L_e.T * q_bar) @ L_e
    M[p + na :, p + na :] += np.diag(r_bar[:m])
    if terminal is not None and FN is not None and PhiN is not None:
        L_N = np.hstack([np.vstack([np.zeros((n, p)), np.eye(p)]), -FN, PhiN @ E])
        M = M + L_N.T @ terminal @ L_N
    W = M + 0.5 * F_theta.T @ K_theta
    return CondensedQP(
        N=N, n=n, m=m, p=p, A_m=A_m, B_m=B_m, C_m=C_m, Fy=Fy, Phi=Phi, D=D, E=E,
        q_bar=q_bar, r_bar=r_bar, H=Hqp, F_theta=F_theta, K_theta=K_theta,
        lb=np.tile(np.asarray(u_min, dtype=float), N),
        ub=np.tile(np.asarray(u_max, dtype=float), N),
        W_theta=0.5 * (W + W.T), terminal=terminal, FN=FN, PhiN=PhiN,
    )  # fmt: skip


def _output_response(
    A_m: np.ndarray, B_m: np.ndarray, C_m: np.ndarray, N: int
) -> tuple[np.ndarray, np.ndarray]:
    """Return (Fy, Phi): the outputs y_{k+1..k+N} = Fy x_m + Phi ΔU of the model (4)."""
    p, na = C_m.shape
    m = B_m.shape[1]
    # Markov parameters C_m A_m^i B_m and free-response rows C_m A_m^j, j = 1..N.
    markov = np.empty((N, p, m))
    Fy = np.empty((N * p, na))
    Ai = np.eye(na)
    for i in range(N):
        markov[i] = C_m @ Ai @ B_m
        Ai = A_m @ Ai
        Fy[i * p : (i + 1) * p] = C_m @ Ai
    # y_{k+j} depends on Δu_{k+i} for i < j through C_m A_m^{j−1−i} B_m.
    Phi = np.zeros((N * p, N * m))
    for j in range(1, N + 1):
        for i in range(j):
            Phi[(j - 1) * p : j * p, i * m : (i + 1) * m] = markov[j - 1 - i]
    return Fy, Phi


def _terminal_response(A_m: np.ndarray, B_m: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (FN, PhiN): x_m,N = A_m^N x_m + [A_m^{N−1} B_m … B_m] ΔU, the last block row."""
    na, m = B_m.shape
    FN = np.linalg.matrix_power(A_m, N)
    PhiN = np.zeros((na, N * m))
    Ai = np.eye(na)
    for i in range(N - 1, -1, -1):
        PhiN[:, i * m : (i + 1) * m] = Ai @ B_m
        Ai = A_m @ Ai
    return FN, PhiN


class IMPCParams(ControllerParams):
    """Parameters of :class:`IMPC`. Defaults: the paper's Table 1."""

    horizon_steps: int = Field(
        PAPER_WEIGHTS.N,
        ge=1,
        le=5000,
        description="prediction horizon N [control periods]",
    )
    q_weights: tuple[_NonNeg, _NonNeg] = Field(
        PAPER_WEIGHTS.Q,
        description="output weights Q = diag on the errors of (x1, x2) [1/rad²]",
    )
    r_weights: tuple[_Pos, _Pos] = Field(
        PAPER_WEIGHTS.R,
        description="input-increment weights R = diag on (Δu1, Δu2) [1/N²]",
    )
    solver: Literal["daqp", "osqp"] = Field(
        "daqp",
        description="QP backend: 'daqp' (dual active set, exact) or 'osqp' (ADMM) (no unit)",
    )
    daqp_iter_limit: int = Field(
        10000, ge=1, description="DAQP iteration limit per solve [iterations]"
    )
    daqp_primal_tol: _Pos = Field(
        1e-9,
        description="DAQP primal feasibility tolerance, in its scaled bound units (DAQP's "
        "own default is 1e-6): a plan that violates a bound by less is accepted, and the "
        "projection onto the bounds then moves it off the optimum by up to that much [1]",
    )
    osqp_eps_abs: _Pos = Field(1e-6, description="OSQP absolute tolerance [cost-gradient units]")
    osqp_eps_rel: _NonNeg = Field(1e-6, description="OSQP relative tolerance [1]")
    osqp_max_iter: int = Field(
        4000, ge=1, description="OSQP iteration limit per solve [iterations]"
    )
    osqp_polishing: bool = Field(
        True, description="OSQP solution polishing (active-set refinement) (no unit)"
    )
    unconstrained_shortcut: bool = Field(
        True,
        description="skip the solver when the unconstrained optimum satisfies the bounds "
        "(it is then the optimum); False always calls the solver, for benchmarks (no unit)",
    )
    saturated_shortcut: bool = Field(
        True,
        description="skip the solver also when a rotor's whole plan at one bound satisfies "
        "the QP's optimality (KKT) conditions, to the rounding of their computation (it is "
        "then the optimum); only with unconstrained_shortcut (no unit)",
    )
    split_qp: bool = Field(
        True,
        description="solve independent blocks of the QP separately when the Hessian is "
        "exactly block diagonal across inputs (same optimum, faster) (no unit)",
    )
    cold_start_guess: bool = Field(
        True,
        description="DAQP only: when its warm start is stale, seed the working set with a "
        "guess from the unconstrained optimum (speed only, same optimum) (no unit)",
    )
    fallback: Literal["clip", "shift"] = Field(
        "clip",
        description="on solver failure: 'clip' the unconstrained optimum to the bounds, or "
        "'shift' the previous plan by one step (no unit)",
    )
    state_source: Literal["measurement", "observer"] = Field(
        "measurement",
        description="x_k from the measured angles and rates (paper), or from the ESO "
        "driven by the measured angles (no unit)",
    )
    observer: Literal["bandwidth", "kalman"] = Field(
        "bandwidth",
        description="ESO gain design when state_source='observer' (no unit)",
    )
    observer_bandwidth_rad_s: _Pos = Field(
        40.0,
        description="ESO bandwidth w_o, every observer pole at exp(-w_o Ts) [rad/s]",
    )
    observer_form: Literal["predictor", "current"] | None = Field(
        None,
        description="'predictor': the law at k uses x̂_{k|k-1}; 'current': x̂_{k|k}; None: "
        "'predictor' with nominal='paper', 'current' with nominal='plant' (no unit)",
    )
    u_min: tuple[_Finite, _Finite] | None = Field(
        None, description="lower input bounds (u1, u2) [N]; None: the nominal model's"
    )
    u_max: tuple[_Finite, _Finite] | None = Field(
        None, description="upper input bounds (u1, u2) [N]; None: the nominal model's"
    )
    actuator_time_constant_s: tuple[_Pos, _Pos] | None = Field(
        None,
        description="actuator model: first-order thrust lag F' = (u - F)/τ per rotor "
        "(τ1, τ2) [s], appended to the prediction model (Euler rigid body, exact lag), the "
        "thrust states from the thrust sensors; None: off, the paper's design",
    )

    nominal: Literal["paper", "plant"] = Field(
        "paper",
        description="design model: 'paper', eq. (3) at the loop's period (the paper's IMPC); "
        "'plant', the running plant's own linearisation at a trim, at control_period_s, "
        "with a DARE terminal cost and the state from a Kalman ESO on the angles "
        "(docs/impc.md) (no unit)",
    )
    control_period_s: _Pos = Field(
        0.05,
        description="nominal='plant': the IMPC's sampling period Ts, a whole multiple of the "
        "loop's; the input is held between updates [s]",
    )
    design_point_rad: tuple[_Finite, _Finite] = Field(
        (0.0, 0.0),
        description="nominal='plant': (x1, x2) of the trim the design is linearised at [rad]",
    )
    plant_horizon_steps: int = Field(
        60, ge=1, le=1000, description="nominal='plant': horizon N [control periods]"
    )
    plant_q_weights: tuple[_NonNeg, _NonNeg] = Field(
        (2000.0, 10000.0),
        description="nominal='plant': output weights on the errors of (x1, x2) [1/rad²]",
    )
    plant_r_weights: tuple[_Pos, _Pos] = Field(
        (1.0, 1.0),
        description="nominal='plant': input-increment weights on (Δu1, Δu2) [1/unit², the "
        "plant's input unit]",
    )
    plant_process_std_rad_s2: tuple[_Pos, _Pos] = Field(
        (1.0, 10.0),
        description="nominal='plant': the Kalman ESO's white process noise on the angular "
        "accelerations and on the rotor accelerations [rad/s²]",
    )
    plant_disturbance_std_rad_s3: _Pos = Field(
        1.0,
        description="nominal='plant': the Kalman ESO's random-walk rate of the disturbance "
        "d [rad/s³]",
    )
    plant_encoder_std_rad: _Pos = Field(
        ENCODER_STD_RAD,
        description="nominal='plant': the Kalman ESO's angle-noise std [rad]; default: a "
        "2048-count encoder's quantisation, 2π/2048/√12",
    )
    estimator: EstimatorName = Field(
        "kalman",
        description="nominal='plant': the state estimate from the steady-state Kalman ESO on "
        "the linearisation (kalman), or from an EKF or UKF on the nonlinear design model with "
        "the same noise (ekf, ukf; controllers.estimators, docs/estimators.md) (no unit)",
    )

    @model_validator(mode="after")
    def _bounds_ordered(self) -> IMPCParams:
        if self.u_min is not None and self.u_max is not None:
            if any(lo >= hi for lo, hi in zip(self.u_min, self.u_max, strict=True)):
                raise ValueError(f"u_min {self.u_min} must be < u_max {self.u_max}")
        return self


class IMPC(Controller[IMPCParams]):
    """The paper's integral MPC (Wang's Δu-augmented MPC), eqs. (4)-(5), with input bounds.

    Per step: θ = [r; Δx_k; y_k; u_{k−1}]; the unconstrained optimum U* = K θ; for every
    independent block of the QP, U* is kept if it satisfies the bounds (the shortcut), else the
    block QP with f = F θ is solved (DAQP or OSQP). On a solver failure the block falls back
    (``fallback``: clip U* to the bounds, or shift the previous plan) and the failure is
    counted. The first input of the plan, clipped to the bounds, is applied and remembered as
    u_{k−1} for the next step.

    State: with ``state_source="measurement"`` (default, as the paper) x_k = y[0:4], the
    measured angles and rates. With ``"observer"`` x_k is the ESO estimate
    (:class:`controllers.eso.ESO`, built from the parameters ``observer*``). Either way
    Δx_k = x_k − x_{k−1} (zero on the first step after ``reset``), and y_k in the augmented
    state is the measured angles y[0:2].

    Args:
        nominal: the design model, discretised at the control period.
        params: an :class:`IMPC.Params`, a mapping, or None for the defaults.

    Attributes:
        qp: the :class:`CondensedQP` (natural order, for inspection and tests).
        observer: the ESO when ``state_source="observer"``, else None.
        solver: the :class:`controllers.qp.SplitQP` that solves it per step.
        blocks: the independent sub-QPs, as arrays of natural-order indices into U.
    """

    key = "impc"
    Params = IMPCParams
    telemetry_fields = TELEMETRY_FIELDS
    needs_design_model: ClassVar[bool] = True

    def __init__(
        self,
        nominal: NominalModel,
        params: ControllerParams | Mapping[str, Any] | None = None,
        *,
        design: DesignModel | None = None,
    ) -> None:
        super().__init__(nominal, params)
        pr = self.params
        check_plant_mode(pr, "impc")
        N, q_w, r_w = pr.horizon_steps, pr.q_weights, pr.r_weights
        # nominal = "plant": the plant's own linearisation in deviations about a trim.
        self.trim: PlantTrim | None = None
        nom = nominal
        if pr.nominal == "plant":
            nom, self.trim = plant_nominal(
                design, design_point_rad=pr.design_point_rad,
                control_period_s=pr.control_period_s, loop_period_s=nominal.Ts,
                u_min=pr.u_min, u_max=pr.u_max, key="impc",
            )  # fmt: skip
            N, q_w, r_w = pr.plant_horizon_steps, pr.plant_q_weights, pr.plant_r_weights
        self.design_nominal = nom
        self.n, self.m, self.p, self.N = nom.n, nom.m, nom.p, N
        # The design model: the nominal one, or with the thrust states appended.
        self.actuator_poles, self.model = design_model(nom, pr.actuator_time_constant_s)
        self._set_bounds(nom)
        self.qp = self._condense(N, q_w, r_w)
        self.solver = self._split_qp()
        self._U = self.solver.z  # the plan, permuted order
        # (input, position of its first move in the permuted plan, lower, upper bound [N]).
        self._first_move = [
            (i, int(self.solver.position[i]), float(self.u_min[i]), float(self.u_max[i]))
            for i in range(self.m)
        ]
        form = pr.observer_form or ("current" if self.trim is not None else "predictor")
        self._current = form == "current"
        self.observer: ESO | NonlinearObserver | None = self._make_observer(design, nom, form)
        self._allocate(nom)
        self.reset()

    def _set_bounds(self, nom: NominalModel) -> None:
        """Set u_min, u_max: the parameters', else the nominal model's [N or deviations]."""
        pr = self.params
        # Plant mode: nom's bounds are pr's (or the plant's), already in deviations.
        plant = self.trim is not None
        lo = nom.u_min if pr.u_min is None or plant else pr.u_min
        hi = nom.u_max if pr.u_max is None or plant else pr.u_max
        self.u_min = np.asarray(lo, dtype=float).copy()
        self.u_max = np.asarray(hi, dtype=float).copy()
        if np.any(self.u_min >= self.u_max):
            raise ControllerError(f"impc: u_min {self.u_min} must be < u_max {self.u_max}")

    def _condense(self, N: int, q_w: tuple[float, float], r_w: tuple[float, float]) -> CondensedQP:
        """Return the condensed QP of the design model; in plant mode with the DARE's P."""
        model = self.model
        terminal = None
        if self.trim is not None:
            # The DARE of the augmented model (4): x_m'P x_m is its infinite-horizon cost.
            A_m, B_m, C_m = augmented_model(model.G, model.H, model.C)
            terminal = dare_state_weight(A_m, B_m, C_m.T @ np.diag(q_w) @ C_m, np.diag(r_w), "impc")
        return condense(
            model.G, model.H, model.C, N, np.asarray(q_w), np.asarray(r_w),
            self.u_min, self.u_max, terminal,
        )  # fmt: skip

    def _split_qp(self) -> SplitQP:
        """Return the per-step solver of :attr:`qp`, with the chosen backend's options."""
        pr, qp = self.params, self.qp
        opts: dict[str, Any]
        if pr.solver == "daqp":
            opts = {
                "iter_limit": pr.daqp_iter_limit,
                "settings": {"primal_tol": pr.daqp_primal_tol},
            }
        else:
            opts = {
                "eps_abs": pr.osqp_eps_abs,
                "eps_rel": pr.osqp_eps_rel,
                "max_iter": pr.osqp_max_iter,
                "polishing": pr.osqp_polishing,
            }
        # Variables of one input (its N predicted values, in time order) stay in one block.
        try:
            return SplitQP(
                qp.H, qp.K_theta, qp.lb, qp.ub,
                groups=[np.arange(i, self.N * self.m, self.m) for i in range(self.m)],
                backend=pr.solver, options=opts, split=pr.split_qp,
                shortcut=pr.unconstrained_shortcut, saturated_shortcut=pr.saturated_shortcut,
                cold_start_guess=pr.cold_start_guess,
                fallback=pr.fallback,
            )  # fmt: skip
        except ValueError as exc:  # a backend refusing the Hessian is a design error, not a bug
            raise ControllerError(f"IMPC: the QP could not be set up: {exc}") from None

    def _make_observer(
        self, design: DesignModel | None, nom: NominalModel, form: ObserverForm
    ) -> ESO | NonlinearObserver | None:
        """Return the state estimator: plant mode's, the ESO with ``state_source="observer"``."""
        pr = self.params
        if self.trim is not None:
            return plant_estimator(
                pr.estimator, design, nom, self.trim, plant_observer_spec(pr, form)
            )
        if pr.state_source != "observer":
            return None
        if self.actuator_poles is None:
            return ESO.from_nominal(
                nom, design=pr.observer, bandwidth_rad_s=pr.observer_bandwidth_rad_s,
                form=form,
            )  # fmt: skip
        # The ESO on the thrust-augmented model, reading the thrusts too.
        return thrust_observer(
            nom, self.actuator_poles, design=pr.observer,
            bandwidth_rad_s=pr.observer_bandwidth_rad_s, form=form,
        )  # fmt: skip

    def _allocate(self, nom: NominalModel) -> None:
        """Allocate the per-step buffers and the telemetry dict (its fields per estimator)."""
        n, m, p = self.n, self.m, self.p
        nx = self.model.n  # n, or n + m with the actuator model
        # Per-step buffers: θ = [r | Δx | y | u_prev] and its views.
        self._theta = np.zeros(2 * p + nx + m)
        self._th_r = self._theta[:p]
        self._th_dx = self._theta[p : p + nx]
        self._th_y = self._theta[p + nx : 2 * p + nx]
        self._th_u = self._theta[2 * p + nx :]
        self._x = np.zeros(nx)
        self._x_prev = np.zeros(nx)
        # With the actuator model: F_k, and the observer's outputs (angles, thrusts).
        self._F = np.zeros(m)
        self._y_obs = np.zeros(p + m)
        self._u = np.zeros(m)
        self._C = np.ascontiguousarray(nom.C)
        # A nonlinear estimator's rotor speeds and d̂ are reported too (the instance's
        # declaration; the default's, the class's, is unchanged).
        self._estimates = self.params.estimator != "kalman"
        if self._estimates:
            # setattr: the contract declares telemetry_fields on the class; the loop reads
            # the instance's, so this instance declares its extra signals there.
            setattr(self, "telemetry_fields", TELEMETRY_FIELDS + estimate_fields(n > 4, True))  # noqa: B010
        self._telemetry: dict[str, float] = dict.fromkeys(
            (f.name for f in self.telemetry_fields), 0.0
        )
        self._t = 0.0
        self.fallbacks = 0
        self._calls = 0
        self._u_abs = np.zeros(m)

    @property
    def blocks(self) -> list[np.ndarray]:
        """The independent sub-QPs, as sorted arrays of natural-order indices into U."""
        return self.solver.blocks

    @property
    def horizon_steps(self) -> int:
        """N, the prediction horizon [control periods]."""
        return self.N

    @classmethod
    def batched(cls, members: Sequence[Controller[Any]]) -> ControllerBatch:
        """Return an :class:`IMPCBatch` (shortcuts vectorised), or the looping default.

        Vectorised for the paper's form: ``nominal = "paper"``, the measured state, no
        actuator model, the unconstrained shortcut on one bound pair.
        """
        ms = [c for c in members if isinstance(c, IMPC)]
        if len(ms) == len(members) and all(c.shares_in_batch() for c in ms):
            return IMPCBatch(ms)
        return ControllerBatch(members)

    def shares_in_batch(self) -> bool:
        """Return True for the paper's form, whose batch (:class:`IMPCBatch`) is vectorised."""
        return (
            self.trim is None
            and self.observer is None
            and self.actuator_poles is None
            and self.solver.uniform_bounds is not None
        )

    # ------------------------------------------------------------------ protocol
    @property
    def update_period_s(self) -> float | None:
        """``control_period_s`` [s] with ``nominal = "plant"``; None in the paper's form.

        In plant mode the law runs every decimation-th call and holds its input between; in
        the paper's form it runs at every call.
        """
        return self.params.control_period_s if self.trim is not None else None

    def reset(self, y0: np.ndarray | None = None) -> None:
        """Start again: u_{k−1} = 0, no previous state (Δx = 0 on the next step), no plan.

        Args:
            y0: the first measurement (x1, x2, x3, x4, F1, F2); used only to initialise the
                observer (x̂ = (y0_1, y0_2, 0, 0), d̂ = 0) when ``state_source="observer"``.
        """
        self._u[:] = 0.0
        self._x_prev[:] = 0.0
        self.solver.reset()
        self._have_prev = False
        self._have_plan = False
        self.fallbacks = 0
        self._status = QPStatus.NOT_SOLVED
        self._iterations = 0
        self._rejected = False
        self._tel_fresh = False
        self._F[:] = 0.0
        self._calls = 0
        trim = self.trim
        if trim is not None and self.observer is not None:
            # The paper's reset u_{k−1} = 0, in deviations: δu_{k−1} = 0 (u_{k−1} = u*), so
            # the first move to the trim input is not penalised as an increment. The
            # observer's prior still has the rotors at rest, as the plant starts.
            self._u[:] = 0.0
            self._u_abs[:] = trim.u
            self.observer.reset(resting_state(trim, y0), np.zeros(self.observer.nd))
        elif self.observer is not None:
            x0 = np.zeros(self.n)
            if y0 is not None:
                x0 = np.linalg.lstsq(self._C, np.asarray(y0, dtype=float)[: self.p], rcond=None)[0]
            if self.actuator_poles is not None:
                # The thrust that acts next: the reading advanced one period from u = 0.
                F0 = np.zeros(self.m)
                if y0 is not None:
                    y0f = np.asarray(y0, dtype=float)[self.n : self.n + self.m]
                    thrust_now(y0f, np.zeros(self.m), self.actuator_poles, F0)
                x0 = np.concatenate([x0, F0])
            self.observer.reset(x0, np.zeros(self.observer.nd))

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u_k (u1, u2), within the bounds, for measurement y and reference r.

        ``nominal = "paper"``: :meth:`law` at every call, in N. ``"plant"``: every
        ``decimation``-th call (the first included) runs :meth:`law` on the deviations
        y − y*, r − y* and returns u* + δu in the plant's units; the calls between hold it.
        """
        trim = self.trim
        if trim is None:
            return self.law(t, y, r)
        k = self._calls
        self._calls += 1
        if k % trim.decimation == 0:
            du = self.law(t, y[:2] - trim.y, r - trim.y)
            np.add(du, trim.u, out=self._u_abs)
        return self._u_abs.copy()

    def law(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u_k (u1, u2) [N], within the bounds, for measurement y and reference r.

        Args:
            t: time [s] (the law is time-invariant; t only stamps the plan).
            y: measurement (x1, x2 [rad], x3, x4 [rad/s], F1, F2 [N]).
            r: reference for (x1, x2) [rad], held constant over the horizon.

        Returns:
            A new (2,) array the caller owns.

        A non-finite measurement or reference is rejected: u_{k−1} is held, the step counts
        as a fallback with status FAILED, and neither the previous state nor the observer is
        updated with it.
        """
        self._tel_fresh = False  # this call changes what telemetry() reports
        self._th_r[:] = r
        y_ang = self._observer_reading(y)
        if not self._load_theta(y, y_ang):
            return self._reject()
        status = self.solver.solve(self._theta)
        if self.solver.failed:
            self.fallbacks += 1
        U = self._U
        u = self._u
        # The first move, clipped to the bounds: scalar Python for m = 2 costs a fraction of
        # np.take + np.minimum + np.maximum on 2-vectors.
        for i, j, lo, hi in self._first_move:
            v = U[j]
            u[i] = lo if v < lo else (hi if v > hi else v)
        self._have_plan = True
        obs = self.observer
        if obs is not None:
            if self._current:
                obs.predict(u)
            else:
                obs.update(y_ang, u)
        # Telemetry and the prediction are assembled on demand, after the input is out:
        # logging is not on the control deadline.
        self._status = status
        self._iterations = self.solver.iterations
        self._rejected = False
        self._t = t
        return u.copy()

    def _observer_reading(self, y: np.ndarray) -> np.ndarray:
        """Return what the observer reads from y: the angles, and the thrusts when modelled."""
        y_ang = y[: self.p]
        poles = self.actuator_poles
        if poles is None:
            return y_ang
        # The thrust that acts over the next period, from the sensors' reading of the last
        # one and the command held over it.
        n = self.n
        thrust_now(y[n : n + self.m], self._u, poles, self._F)
        y_obs = self._y_obs
        y_obs[: self.p] = y_ang
        y_obs[self.p :] = self._F
        return y_obs

    def _load_theta(self, y: np.ndarray, y_ang: np.ndarray) -> bool:
        """Fill θ's Δx, y and u_{k−1} (r is in) from this step's data; False if not finite.

        On True the step's state becomes the previous one (the buffers swap); on False
        neither the previous state nor the observer has seen the data.
        """
        obs = self.observer
        x = self._x  # this step's state; becomes _x_prev at the end (the buffers swap)
        n = self.n
        if obs is None:
            x[:n] = y[:n]
        else:
            # The observer must not see bad data: test y and r before it does. A sum of
            # squares is non-finite when any entry is NaN or inf.
            if not math.isfinite(y_ang @ y_ang + self._th_r @ self._th_r):
                return False
            if self._current:
                obs.correct(y_ang)
            np.copyto(x[:n], obs.x_hat[:n])
        if self.actuator_poles is not None:
            x[n:] = self._F
        if self._have_prev:
            np.subtract(x, self._x_prev, out=self._th_dx)
        else:
            if not math.isfinite(x @ x):  # the first step: Δx = 0 would hide a bad x
                return False
            self._th_dx[:] = 0.0
        self._th_y[:] = y[: self.p]
        np.copyto(self._th_u, self._u)
        # θ holds r, Δx and y: one dot product tests all the step's data for NaN and inf.
        theta = self._theta
        if not math.isfinite(theta @ theta):
            return False
        self._have_prev = True
        self._x, self._x_prev = self._x_prev, x
        return True

    def _reject(self) -> np.ndarray:
        """Hold u_{k−1} for a step whose data are not finite; record it as a fallback."""
        self.fallbacks += 1
        self._status = QPStatus.FAILED
        self._iterations = 0
        self._rejected = True
        return self._u.copy()

    def telemetry(self) -> Mapping[str, float]:
        """Return the last step's signals: the same dict each call, refreshed in place.

        With ``nominal = "plant"`` the calls between two updates only hold the input, so they
        report the last update's signals, computed once for it.

        Keys (:attr:`telemetry_fields`, :data:`TELEMETRY_KEYS`):

        * ``x_hat/x1..x4``: the state x_k the step used (measured or estimated)
          [rad, rad, rad/s, rad/s];
        * ``solver/status``: a :class:`controllers.qp.QPStatus` code for the step:
          2 UNCONSTRAINED (the unconstrained optimum, no solver call), 1 OPTIMAL (every other
          block solved to optimality or proved saturated), negative: the failure of the first
          failed block;
        * ``solver/iterations``: solver iterations this step, summed over blocks;
        * ``solver/fallbacks``: steps since ``reset`` in which a solve failed and the fallback
          was applied (cumulative);
        * ``solver/active_bounds``: bounds active in the applied plan (solved and fallback
          blocks; shortcut blocks have none);
        * ``solver/used_shortcut``: 1 when no solver was called this step (the unconstrained
          or the saturated shortcut), else 0 (a rejected step included);
        * ``cost``: eq. (5) at the step's plan U and θ, constant included (the value
          :meth:`prediction` reports, at every step); NaN after a rejected step.
        """
        tel = self._telemetry
        if self._tel_fresh:
            # No law ran since the last call (nominal = "plant" holds its input between
            # updates): the signals are the last update's, so the dict already holds them.
            # Recomputing the cost's quadratic form on every held call was most of its time.
            return tel
        self._tel_fresh = True
        status = self._status
        if self._rejected:
            for k in tel:
                if k.startswith(("x_hat/", "d_hat/")):
                    tel[k] = math.nan
            tel["cost"] = math.nan
            active = 0
        else:
            x_used = self._x_prev[:4] if self.trim is None else self._x_prev[:4] + self.trim.x[:4]
            x1, x2, x3, x4 = x_used.tolist()  # the state the last step used
            tel["x_hat/x1"] = x1
            tel["x_hat/x2"] = x2
            tel["x_hat/x3"] = x3
            tel["x_hat/x4"] = x4
            if self._estimates:
                self._fill_estimates(tel)
            active = self.solver.active_bounds()
            # After the input is out, as the rest of the telemetry: off the control deadline.
            if not self._have_plan:
                tel["cost"] = math.nan
            elif status is QPStatus.UNCONSTRAINED:
                tel["cost"] = self.qp.cost_near_optimum(None, self._theta)
            else:
                tel["cost"] = self.qp.cost_near_optimum(self.solver.solution(), self._theta)
        tel["solver/status"] = float(int(status))
        tel["solver/iterations"] = float(self._iterations)
        tel["solver/fallbacks"] = float(self.fallbacks)
        tel["solver/active_bounds"] = float(active)
        # A rejected step called no solver but took no shortcut: 0, as the flag overrides the
        # previous solve's `called`, which the solver still holds.
        tel["solver/used_shortcut"] = 0.0 if self._rejected or self.solver.called else 1.0
        return tel

    def _d_used(self) -> np.ndarray:
        """Return the d̂ of the estimate the last step used (a view)."""
        obs = self.observer
        assert obs is not None
        return obs.d_post if self._current else obs.d_prior

    def _fill_estimates(self, tel: dict[str, float]) -> None:
        """Add a nonlinear estimator's rotor speeds and d̂, as the step used them."""
        trim = self.trim
        assert trim is not None
        if self.n > 4:
            w1, w2 = (self._x_prev[4:6] + trim.x[4:6]).tolist()
            tel["x_hat/omega1"] = w1
            tel["x_hat/omega2"] = w2
        d1, d2 = self._d_used().tolist()
        tel["d_hat/d1"] = d1
        tel["d_hat/d2"] = d2

    # ------------------------------------------------------------------ StateEstimator
    @property
    def x_hat(self) -> np.ndarray:
        """The state x_k the last step used, measured or estimated [rad, rad/s] (a copy).

        NaN when the last step's data were rejected; zeros before the first step.
        """
        if self._rejected:
            return np.full(4, np.nan)
        if self.trim is not None:
            out: np.ndarray = self._x_prev[:4] + self.trim.x[:4]
            return out
        return self._x_prev[: self.n].copy()

    @property
    def d_hat(self) -> np.ndarray | None:
        """None: the IMPC's law uses no disturbance estimate (its integral action absorbs it).

        With ``estimator = "ekf" | "ukf"`` the filter's d̂ of the estimate the last step used
        [rad/s²] (NaN after a rejected step; zeros before the first), for the recording.
        """
        if not self._estimates:
            return None
        if self._rejected:
            return np.full(2, np.nan)
        out: np.ndarray = self._d_used().copy()
        return out

    # ------------------------------------------------------------------ Predictive
    def prediction(self) -> Prediction | None:
        """Return the last step's plan, from the condensed model (computed on demand).

        u: the QP's plan U = (u_k … u_{k+N−1}) [N]; y: the outputs y_{k+1} … y_{k+N} that
        eq. (4) predicts for it, Y = Fy x_m + Phi ΔU with x_m = [Δx_k; y_k] and
        ΔU = D U − E u_{k−1} [rad]; cost: eq. (5) at U, constant included; active_bounds:
        which input bounds hold in the plan. None before the first step after ``reset`` and
        after a rejected step.
        """
        if not self._have_plan or self._rejected:
            return None
        qp = self.qp
        U = self.solver.solution()
        p, n = self.p, self.model.n
        theta = self._theta
        xm = theta[p : 2 * p + n]
        dU = qp.D @ U - qp.E @ theta[2 * p + n :]
        Y = qp.Fy @ xm + qp.Phi @ dU
        u_plan, y_plan = U.reshape(self.N, self.m), Y.reshape(self.N, self.p)
        if self.trim is not None:  # the plan in absolute terms: the plant's units, angles
            u_plan, y_plan = u_plan + self.trim.u, y_plan + self.trim.y
        fields: dict[str, Any] = {
            "t_s": self._t,
            "Ts": self.design_nominal.Ts,
            "u": u_plan,
            "y": y_plan,
            "cost": qp.cost(U, theta),
            "active_bounds": self.solver.active_set().reshape(self.N, self.m),
        }
        if self.actuator_poles is None:
            return Prediction(**fields)
        # The thrust states of the same model (4), accumulated from the Δ form: with the
        # actuator model x_m = [Δξ; y] and ξ = [x; F], so F_{k+j} = F_k + Σ ΔF.
        A_m, B_m = qp.A_m, qp.B_m
        nom_n, m = self.n, self.m
        F_k = self._x_prev[nom_n:].copy()
        xm_i, F, thrust = xm.copy(), F_k.copy(), np.empty((self.N, m))
        dUm = dU.reshape(self.N, m)
        for i in range(self.N):
            xm_i = A_m @ xm_i + B_m @ dUm[i]
            F = F + xm_i[nom_n:n]
            thrust[i] = F
        return ThrustPrediction(**fields, thrust=thrust, thrust_now=F_k)

    # ------------------------------------------------------------------ inspection
    @property
    def theta(self) -> np.ndarray:
        """The last θ = [r; Δx_k; y_k; u_{k−1}] the QP was built from, a copy."""
        return self._theta.copy()


_FINITE_SQUARES = 1e150
"""Entries below this in magnitude have finite squares and sums of a few dozen squares."""


def _as_span(cols: list[int]) -> slice | list[int]:
    """Return ``cols`` as a slice when they are consecutive, else as they are."""
    if cols and cols == list(range(cols[0], cols[0] + len(cols))):
        return slice(cols[0], cols[0] + len(cols))
    return cols


class IMPCBatch(ControllerBatch):
    """K IMPCs stepped together: θ, the unconstrained optimum and its bound test on K rows.

    Per instant, for every member at once: θ = [r; Δx; y; u_{k−1}], U* = K θ and the test
    lo <= U* <= hi (:attr:`controllers.qp.SplitQP.uniform_bounds`). A member whose U* passes
    takes the shortcut here, vectorised (what :meth:`IMPC.law` does then: the first move,
    clipped, and the state for the next Δx). Every other member (its U* leaves the bounds,
    or its data are not finite) is handed to its own :meth:`IMPC.law`, which solves its QPs
    (and handles a rejected step) exactly as alone; its state is synchronised both ways
    around the call. Each product is the member's own
    (:class:`~trms_sim.controller.BatchMatrix`), so every row equals the member alone.
    """

    def __init__(self, members: Sequence[IMPC]) -> None:
        super().__init__(members)
        c0 = members[0]
        self._n, self._p, self._m = c0.n, c0.p, c0.m
        self._K_theta = BatchMatrix([c.solver.unconstrained_map for c in members])
        self._W_theta = BatchMatrix([c.qp.W_theta for c in members])
        bounds = [c.solver.uniform_bounds for c in members]
        self._lo = np.array([b[0] for b in bounds if b is not None])
        self._hi = np.array([b[1] for b in bounds if b is not None])
        # The permuted position of each input's first move, and that input's bounds.
        self._first = np.array([[j for _, j, _, _ in c._first_move] for c in members])
        self._u_lo = np.array([[lo for _, _, lo, _ in c._first_move] for c in members])
        self._u_hi = np.array([[hi for _, _, _, hi in c._first_move] for c in members])
        self._rows = np.arange(self.K)[:, None]
        # Precomputed for the step's fast path (every row takes the shortcut): one bound
        # pair for all rows, one column per first move, and whether clipping the first move
        # of a row inside the bounds can change it (not when its bounds are those bounds).
        self._lo0 = float(self._lo[0]) if np.all(self._lo == self._lo[0]) else None
        self._hi0 = float(self._hi[0]) if np.all(self._hi == self._hi[0]) else None
        self._cols = self._first[0].tolist() if np.all(self._first == self._first[0]) else None
        self._clip_free = bool(
            np.all(self._u_lo == self._lo[:, None]) and np.all(self._u_hi == self._hi[:, None])
        )
        # Telemetry columns: the state the step used, and those a shortcut row holds constant
        # (status UNCONSTRAINED, no iterations, no active bound, the shortcut taken).
        names = [f.name for f in self.telemetry_fields]
        self._tel_x = [names.index(f"x_hat/x{i + 1}") for i in range(4)]
        self._tel_const = [
            names.index(k)
            for k in ("solver/status", "solver/iterations", "solver/active_bounds",
                      "solver/used_shortcut")
        ]  # fmt: skip
        self._tel_const_values = np.array([float(int(QPStatus.UNCONSTRAINED)), 0.0, 0.0, 1.0])
        self._tel_fallbacks = names.index("solver/fallbacks")
        self._tel_cost = names.index("cost")
        # As slices where the columns run in order: a view, not numpy's fancy indexing.
        self._tel_x_cols = _as_span(self._tel_x)
        self._tel_const_cols = _as_span(self._tel_const)
        # A member given for several rows: each row that needs its own QPs gets its own copy
        # (built on first need), whose solver keeps that row's warm starts.
        ids = [id(c) for c in members]
        self._shared = [ids.count(x) > 1 for x in ids]
        self._own: dict[int, IMPC] = {}

    def member(self, i: int) -> IMPC:
        """Return the controller that solves row i's QPs: its member, or the row's own copy."""
        c = cast(IMPC, self.members[i])
        if not self._shared[i]:
            return c
        if i not in self._own:
            own = IMPC(c.nominal, c.params)
            own.reset()
            self._own[i] = own
        return self._own[i]

    def reset(self, Y0: np.ndarray) -> None:
        """Reset every member with row i of ``Y0``; the batch's state starts as theirs."""
        super().reset(Y0)
        for own in self._own.values():
            own.reset()
        K, n, m = self.K, self._n, self._m
        self._u = np.zeros((K, m))
        self._x_prev = np.zeros((K, n))
        self._have_prev = np.zeros(K, dtype=bool)
        self._have_plan = np.zeros(K, dtype=bool)
        self._fallbacks = np.zeros(K)
        self._theta = np.zeros((K, 2 * self._p + n + m))
        self._th = np.zeros_like(self._theta)  # the next θ, built in place (the buffers swap)
        self._z = np.zeros((K, self._K_theta.matrix.shape[-2]))
        self._stale = np.zeros(K, dtype=bool)  # the member's solver missed shortcut steps
        self._solved = np.zeros(K, dtype=bool)  # the last step ran in the member itself
        self._any_solved = False  # any row of the last step ran in its member
        self._all_prev = False  # every row has a previous state (Δx is X − x_prev)
        self._all_plan = False  # every row has a plan (its cost is defined)

    def step_batch(self, t: float, Y: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Return the K inputs (K, 2) [N]; QPs only for members whose U* leaves the bounds.

        Every row's numbers are the member's own operations (θ, U* = K θ, the bound test,
        the first move); the common instant, all rows inside the bounds, is tested and kept
        in a few whole-array calls, and only a mixed instant goes row-wise.
        """
        n, p = self._n, self._p
        X = Y[:, :n]
        th = self._th
        th[:, :p] = R
        dX = th[:, p : p + n]
        np.subtract(X, self._x_prev, out=dX)
        if not self._all_prev:
            dX[~self._have_prev] = 0.0
        th[:, p + n : 2 * p + n] = Y[:, :p]
        th[:, 2 * p + n :] = self._u
        Z = self._K_theta.apply(th)
        if self._all_inside(th, X, Z):
            self._keep_all(th, X, Z)
        else:
            self._keep_some(t, Y, R, th, X, Z)
        out = self._u.copy()
        if self.nactive < self.K:
            out[~self.active] = np.nan
        return out

    @property
    def nactive(self) -> int:
        """How many members are still stepped."""
        return int(np.count_nonzero(self.active))

    def _all_inside(self, th: np.ndarray, X: np.ndarray, Z: np.ndarray) -> bool:
        """Return True when every row takes the shortcut, tested on the whole arrays at once.

        Every |entry| of θ and X below 1e150 makes each row's θ·θ and X·X finite (at most a
        few dozen squares below 1e300), so the rows' finiteness test (θ·θ and X·X finite, as
        :meth:`IMPC.law`) passes; NaN fails the comparison. With one bound pair for all rows
        the rows' bound test is the whole Z's.
        """
        lo, hi = self._lo0, self._hi0
        return bool(
            lo is not None
            and hi is not None
            and self.active.all()
            and np.abs(th).max() < _FINITE_SQUARES
            and np.abs(X).max() < _FINITE_SQUARES
            and Z.max() <= hi
            and Z.min() >= lo
        )

    def _first_moves(self, Z: np.ndarray) -> np.ndarray:
        """Return each row's first moves (K, m) as :meth:`IMPC.law` leaves them (clipped)."""
        u_first = Z[:, self._cols] if self._cols is not None else Z[self._rows, self._first]
        if self._clip_free:  # only rows inside the bounds are kept: the clip is the identity
            return u_first
        return np.where(
            u_first < self._u_lo, self._u_lo, np.where(u_first > self._u_hi, self._u_hi, u_first)
        )

    def _keep_all(self, th: np.ndarray, X: np.ndarray, Z: np.ndarray) -> None:
        """Every row took the shortcut: keep its first move, state, θ and plan."""
        self._u[...] = self._first_moves(Z)
        self._x_prev[...] = X
        self._th, self._theta = self._theta, th
        self._z = Z
        if not self._all_prev:
            self._have_prev[:] = True
            self._all_prev = True
        self._have_plan[:] = True
        self._all_plan = True
        self._stale[:] = True
        if self._any_solved:
            self._solved[:] = False
            self._any_solved = False

    def _keep_some(
        self, t: float, Y: np.ndarray, R: np.ndarray, th: np.ndarray, X: np.ndarray, Z: np.ndarray
    ) -> None:
        """Keep the shortcut rows; run every other active row's own law (its QPs)."""
        ok = np.isfinite(batch_dot(th, th)) & np.isfinite(batch_dot(X, X))
        inside = ok & (Z.max(axis=1) <= self._hi) & (Z.min(axis=1) >= self._lo) & self.active
        rows = inside[:, None]
        np.copyto(self._u, self._first_moves(Z), where=rows)
        np.copyto(self._x_prev, X, where=rows)
        np.copyto(self._theta, th, where=rows)
        np.copyto(self._z, Z, where=rows)
        self._have_prev |= inside
        self._have_plan |= inside
        self._stale |= inside
        self._solved = ~inside & self.active
        self._any_solved = bool(self._solved.any())
        for i in np.flatnonzero(self._solved).tolist():
            self._solve_alone(i, t, Y[i], R[i])
        self._all_prev = bool(self._have_prev.all())
        self._all_plan = bool(self._have_plan.all())

    def _solve_alone(self, i: int, t: float, y: np.ndarray, r: np.ndarray) -> None:
        """Run member i's own law (its QPs, or its rejection of bad data) from the batch's state."""
        c = self.member(i)
        c._u[:] = self._u[i]
        c._x_prev[:] = self._x_prev[i]
        c._have_prev = bool(self._have_prev[i])
        c._have_plan = bool(self._have_plan[i])
        c.fallbacks = int(self._fallbacks[i])
        if self._stale[i]:
            c.solver.took_shortcut(self._z[i])
            self._stale[i] = False
        try:
            c.law(t, y, r)
        except Exception as exc:  # this member ends alone
            self.fail(i, exc)
            return
        self._u[i] = c._u
        self._x_prev[i] = c._x_prev
        self._have_prev[i] = c._have_prev
        self._have_plan[i] = c._have_plan
        self._fallbacks[i] = c.fallbacks

    def telemetry_batch(self) -> dict[str, np.ndarray]:
        """Return each telemetry name to its K values (:meth:`IMPC.telemetry`'s, per row)."""
        out = np.empty((self.K, len(self.telemetry_fields)))
        self.record_telemetry(out)
        return {f.name: out[:, i].copy() for i, f in enumerate(self.telemetry_fields)}

    def record_telemetry(self, out: np.ndarray) -> None:
        """Write the last step's telemetry into ``out`` (K, F) (:meth:`IMPC.telemetry`'s, per row).

        A shortcut row's: its state, the constant solver columns, its fallbacks and the cost
        θᵀ W θ as (θ W) · θ, the member's own products (NaN before a plan); a row solved in
        its member: the member's own telemetry; a retired row: NaN.
        """
        out[:, self._tel_x_cols] = self._x_prev[:, :4]
        out[:, self._tel_const_cols] = self._tel_const_values
        out[:, self._tel_fallbacks] = self._fallbacks
        th = self._theta
        cost = batch_dot(self._W_theta.apply_left(th), th)
        if not self._all_plan:
            cost = np.where(self._have_plan, cost, np.nan)
        out[:, self._tel_cost] = cost
        fields = self.telemetry_fields
        all_active = bool(self.active.all())
        if self._any_solved:  # the common instant has none: no per-row pass
            for i in np.flatnonzero(self._solved & self.active).tolist():
                tel = self.member(i).telemetry()
                out[i] = [tel[f.name] for f in fields]
        if not all_active:
            out[~self.active] = np.nan

    @property
    def x_hat_batch(self) -> np.ndarray:
        """The states the last step used, (K, 4) [rad, rad/s] (NaN after a rejected step)."""
        X = self._x_prev[:, :4].copy()
        if self._any_solved:
            for i in np.flatnonzero(self._solved & self.active).tolist():
                X[i] = self.member(i).x_hat[:4]
        return X

    @property
    def d_hat_batch(self) -> None:
        """None: the IMPC estimates no disturbance."""
        return None

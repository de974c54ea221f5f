"""The DOB-MPC of the paper's section 3.2: finite-horizon LQ tracking with a disturbance estimate.

Problem (7), with r and d constant over the horizon::

    min_U  ||r − C x_N||²_P + Σ_{k=0}^{N−1} ||r − C x_k||²_Q + ||u_k||²_R
    s.t.   x_{k+1} = G x_k + H u_k + B_dd d,   x_0 = x̂,   d = d̂

is unconstrained, so its first optimal input is linear: u_0* = K_r r − K_x x̂ − K_d d̂.
:func:`dp_gains` computes (K_x, K_r, K_d) by the *corrected* backward recursion of the
cost-to-go x'S_k x + 2 s_k'x + c_k with s_k = F_k r + E_k d (docs/dob_mpc.md derives it; the
printed Algorithm 1 drops the affine terms F, E and has dimension typos). :func:`batch_gains`
solves the same problem in condensed form, as an independent check.

:class:`DOBMPC` owns an :class:`~controllers.eso.ESO` and applies
u = sat(K_r r − K_x x̂ − K_d d̂); the observer is fed the saturated u. The ``offset_free``
variant replaces (K_r, K_d) by the target-calculation law of Maeder, Borrelli, Morari (2009),
u = u_ss − K_x (x̂ − x_ss), which has the same online form.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, ClassVar, Literal, NamedTuple, cast

import numpy as np
import scipy.linalg as sla
from pydantic import Field

from controllers.actuator import (
    ThrustPrediction,
    design_model,
    thrust_now,
    thrust_observer,
)
from controllers.eso import ESO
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
    "DPSolution",
    "dp_stage_gains",
    "dp_gains",
    "batch_gains",
    "batch_solve",
    "steady_state_target",
    "cost_form",
    "offset_free_gains",
    "printed_algorithm1_gains",
    "TELEMETRY_FIELDS",
    "DOBMPCParams",
    "DOBMPC",
    "DOBMPCBatch",
]


def _as2d(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(np.atleast_2d(np.asarray(a, dtype=float)) for a in arrays)


def _check_problem(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
) -> None:
    n = G.shape[0]
    m, p, nd = H.shape[1], C.shape[0], B_dd.shape[1]
    shapes_ok = (
        G.shape == (n, n)
        and H.shape == (n, m)
        and C.shape == (p, n)
        and B_dd.shape == (n, nd)
        and Q.shape == (p, p)
        and P.shape == (p, p)
        and R.shape == (m, m)
    )
    if not shapes_ok:
        raise ControllerError(
            f"inconsistent shapes: G {G.shape}, H {H.shape}, C {C.shape}, B_dd {B_dd.shape}, "
            f"Q {Q.shape}, R {R.shape}, P {P.shape}"
        )
    if int(N) != N or N < 1:
        raise ControllerError(f"horizon N must be an integer >= 1, got {N}")
    if np.linalg.eigvalsh(0.5 * (R + R.T)).min() <= 0:
        raise ControllerError("R must be positive definite")
    for name, W in (("Q", Q), ("P", P)):
        if np.linalg.eigvalsh(0.5 * (W + W.T)).min() < -1e-12 * max(1.0, np.abs(W).max()):
            raise ControllerError(f"{name} must be positive semidefinite")


class DPSolution(NamedTuple):
    """Every stage of the backward recursion of problem (7).

    The cost-to-go from stage k is J_k(x) = x'S_k x + 2 s_k'x + c_k with
    s_k = F_k r + E_k d and c_k = [r; d]' Γ_k [r; d]; the optimal input at stage k is
    u_k* = K_r[k] r − K_x[k] x_k − K_d[k] d.

    Attributes:
        K_x: (N, m, n) state gains.
        K_r: (N, m, p) reference gains.
        K_d: (N, m, n_d) disturbance gains.
        S: (N+1, n, n) quadratic cost-to-go matrices.
        F: (N+1, n, p) coefficient of r in s_k.
        E: (N+1, n, n_d) coefficient of d in s_k.
        Gamma: (N+1, p+n_d, p+n_d) constant term c_k as a quadratic form in [r; d].
    """

    K_x: np.ndarray
    K_r: np.ndarray
    K_d: np.ndarray
    S: np.ndarray
    F: np.ndarray
    E: np.ndarray
    Gamma: np.ndarray

    def cost(self, x0: np.ndarray, r: np.ndarray, d: np.ndarray, k: int = 0) -> float:
        """Return the optimal cost-to-go J_k*(x0) for reference r and disturbance d."""
        z = np.concatenate([np.atleast_1d(r), np.atleast_1d(d)])
        s = self.F[k] @ np.atleast_1d(r) + self.E[k] @ np.atleast_1d(d)
        return float(x0 @ self.S[k] @ x0 + 2.0 * s @ x0 + z @ self.Gamma[k] @ z)


def dp_stage_gains(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
    terminal_state_weight: np.ndarray | None = None,
) -> DPSolution:
    """Solve problem (7) by the corrected backward recursion; return every stage's gains.

    Initialisation: S_N = C'PC, F_N = −C'P, E_N = 0, Γ_N = E_r'PE_r. For k = N−1 … 0, with
    W = R + H'S_{k+1}H:

    * K_x = W⁻¹H'S_{k+1}G,  K_r = −W⁻¹H'F_{k+1},  K_d = W⁻¹H'(S_{k+1}B_dd + E_{k+1});
    * S_k = C'QC + G'S_{k+1}(G − H K_x);
    * F_k = −C'Q + (G − H K_x)'F_{k+1};  E_k = (G − H K_x)'(S_{k+1}B_dd + E_{k+1});
    * Γ_k = Γ_{k+1} + E_r'QE_r + B_w'S_{k+1}B_w + T'B_w + B_w'T − Y'W⁻¹Y, with
      T = [F_{k+1}, E_{k+1}], B_w = [0, B_dd], Y = H'(S_{k+1}B_w + T).

    Args:
        G: state matrix, n×n.
        H: input matrix, n×m.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d.
        Q: output weight, p×p, ≥ 0 [1/output unit²].
        R: input weight, m×m, > 0 [1/input unit²].
        P: terminal output weight, p×p, ≥ 0.
        N: horizon [steps], ≥ 1.
        terminal_state_weight: optional P_x, n×n ≥ 0, adding ||x_N − x_ss(r, d)||²_{P_x} to
            the terminal cost, with x_ss the steady state of :func:`steady_state_target`
            (``nominal = "plant"`` puts the DARE solution there): S_N += P_x,
            F_N −= P_x X_r, E_N = −P_x X_d, Γ_N += [X_r, X_d]' P_x [X_r, X_d].
    """
    G, H, C, B_dd, Q, R, P = _as2d(G, H, C, B_dd, Q, R, P)
    _check_problem(G, H, C, B_dd, Q, R, P, N)
    N = int(N)
    n, m, p, nd = G.shape[0], H.shape[1], C.shape[0], B_dd.shape[1]
    K_x = np.empty((N, m, n))
    K_r = np.empty((N, m, p))
    K_d = np.empty((N, m, nd))
    S = np.empty((N + 1, n, n))
    F = np.empty((N + 1, n, p))
    E = np.empty((N + 1, n, nd))
    Gam = np.empty((N + 1, p + nd, p + nd))
    Er = np.hstack([np.eye(p), np.zeros((p, nd))])
    Bw = np.hstack([np.zeros((n, p)), B_dd])
    CQC = C.T @ Q @ C
    ErQEr = Er.T @ Q @ Er
    _terminal_stage((S[N], F[N], E[N], Gam[N]), G, H, C, B_dd, P, terminal_state_weight)
    for k in range(N - 1, -1, -1):
        Sn, Fn, En = S[k + 1], F[k + 1], E[k + 1]
        HS = H.T @ Sn
        W = R + HS @ H
        Wc = sla.cho_factor(0.5 * (W + W.T))
        SBd_E = Sn @ B_dd + En
        K_x[k] = sla.cho_solve(Wc, HS @ G)
        K_r[k] = -sla.cho_solve(Wc, H.T @ Fn)
        K_d[k] = sla.cho_solve(Wc, H.T @ SBd_E)
        Acl = G - H @ K_x[k]
        Sk = CQC + G.T @ Sn @ Acl
        S[k] = 0.5 * (Sk + Sk.T)  # symmetric in exact arithmetic; keep it so
        F[k] = -C.T @ Q + Acl.T @ Fn
        E[k] = Acl.T @ SBd_E
        T = np.hstack([Fn, En])
        Y = H.T @ (Sn @ Bw + T)
        Gk = Gam[k + 1] + ErQEr + Bw.T @ Sn @ Bw + T.T @ Bw + Bw.T @ T - Y.T @ sla.cho_solve(Wc, Y)
        Gam[k] = 0.5 * (Gk + Gk.T)
    return DPSolution(K_x, K_r, K_d, S, F, E, Gam)


def _terminal_stage(
    stage: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    P: np.ndarray,
    terminal_state_weight: np.ndarray | None,
) -> None:
    """Fill (S_N, F_N, E_N, Γ_N) in place: the terminal cost of :func:`dp_stage_gains`."""
    S_N, F_N, E_N, Gam_N = stage
    p, nd = C.shape[0], B_dd.shape[1]
    Er = np.hstack([np.eye(p), np.zeros((p, nd))])
    S_N[:] = C.T @ P @ C
    F_N[:] = -C.T @ P
    E_N[:] = 0.0
    Gam_N[:] = Er.T @ P @ Er
    if terminal_state_weight is not None:
        Px = np.asarray(terminal_state_weight, dtype=float)
        X_d, X_r, _, _ = steady_state_target(G, H, C, B_dd)
        Xw = np.hstack([X_r, X_d])  # x_ss = Xw [r; d]
        S_N += Px
        F_N -= Px @ X_r
        E_N[:] = -Px @ X_d
        Gam_N += Xw.T @ Px @ Xw


def dp_gains(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
    terminal_state_weight: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the first-stage gains (K_x, K_r, K_d) of problem (7): Algorithm 1, corrected.

    u_0* = K_r r − K_x x_0 − K_d d̂, with K_x m×n, K_r m×p, K_d m×n_d. Arguments as in
    :func:`dp_stage_gains`: G n×n, H n×m, C p×n, B_dd n×n_d, Q, P p×p ≥ 0, R m×m > 0,
    N ≥ 1 [steps], and the optional terminal state weight.
    """
    sol = dp_stage_gains(G, H, C, B_dd, Q, R, P, N, terminal_state_weight)
    return sol.K_x[0].copy(), sol.K_r[0].copy(), sol.K_d[0].copy()


def _condensed(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Prediction matrices of the outputs y_0 … y_N and the condensed Hessian."""
    n, m, p, nd = G.shape[0], H.shape[1], C.shape[0], B_dd.shape[1]
    Ox = np.zeros(((N + 1) * p, n))
    Ou = np.zeros(((N + 1) * p, N * m))
    Od = np.zeros(((N + 1) * p, nd))
    Gk = np.eye(n)  # G^k
    sumd = np.zeros((n, nd))  # Σ_{i<k} G^i B_dd
    GiH = [H]  # G^i H, i = 0 … N−1
    for _ in range(1, N):
        GiH.append(G @ GiH[-1])
    for k in range(N + 1):
        Ox[k * p : (k + 1) * p] = C @ Gk
        Od[k * p : (k + 1) * p] = C @ sumd
        for j in range(k):
            Ou[k * p : (k + 1) * p, j * m : (j + 1) * m] = C @ GiH[k - 1 - j]
        sumd = G @ sumd + B_dd
        Gk = G @ Gk
    Qbar = sla.block_diag(*([Q] * N + [P]))
    Rbar = sla.block_diag(*([R] * N))
    Ir = np.tile(np.eye(p), (N + 1, 1))
    Hess = Ou.T @ Qbar @ Ou + Rbar
    return Ox, Ou, Od, Qbar, Rbar, Ir, Hess


def _sqrtm_psd(W: np.ndarray) -> np.ndarray:
    """Symmetric square root of a PSD matrix (negative round-off eigenvalues clipped)."""
    lam, V = np.linalg.eigh(0.5 * (W + W.T))
    root: np.ndarray = (V * np.sqrt(np.clip(lam, 0.0, None))) @ V.T
    return root


def _weighted_lstsq(
    Ou: np.ndarray, Qbar: np.ndarray, Rbar: np.ndarray, B: np.ndarray
) -> np.ndarray:
    """Return argmin_U ||Q̄^½ (B − O_u U)||² + ||R̄^½ U||², column by column.

    Solved as one stacked least-squares problem (QR/SVD), not by the normal equations: its
    conditioning is the square root of the Hessian's, which keeps the batch answer accurate
    to ~1e-12 on unstable systems where the Hessian route loses digits.
    """
    Qh, Rh = _sqrtm_psd(Qbar), _sqrtm_psd(Rbar)
    A = np.vstack([Qh @ Ou, Rh])
    rhs = np.vstack([Qh @ B, np.zeros((Rh.shape[0], B.shape[1]))])
    sol: np.ndarray = np.linalg.lstsq(A, rhs, rcond=None)[0]
    return sol


def batch_gains(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (K_x, K_r, K_d) of problem (7) from its condensed (batch) least-squares form.

    The outputs over the horizon are Y = O_x x_0 + O_u U + O_d d; the optimum is
    U* = (O_u'Q̄O_u + R̄)⁻¹ O_u'Q̄ (1⊗r − O_x x_0 − O_d d), whose first m rows give the gains
    (computed as the equivalent stacked least-squares problem, for accuracy).
    Independent of the recursion (used as the truth in tests). Cost O((N m)³): keep N modest.
    Arguments as in :func:`dp_stage_gains`.
    """
    G, H, C, B_dd, Q, R, P = _as2d(G, H, C, B_dd, Q, R, P)
    _check_problem(G, H, C, B_dd, Q, R, P, N)
    N, m = int(N), H.shape[1]
    Ox, Ou, Od, Qbar, Rbar, Ir, _ = _condensed(G, H, C, B_dd, Q, R, P, N)
    sol = _weighted_lstsq(Ou, Qbar, Rbar, np.hstack([Ox, Ir, Od]))[:m]
    n, p = G.shape[0], C.shape[0]
    # u_0 = solx (−x_0) + solr r + sold (−d): the columns are K_x, K_r, K_d directly.
    return sol[:, :n].copy(), sol[:, n : n + p].copy(), sol[:, n + p :].copy()


def batch_solve(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
    x0: np.ndarray,
    r: np.ndarray,
    d: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Solve problem (7) for one (x0, r, d) in condensed form: return (U* (N×m), optimal cost).

    Arguments as in :func:`dp_stage_gains`; x0 the initial state, r the reference, d the
    (constant) disturbance, each in the model's units.
    """
    G, H, C, B_dd, Q, R, P = _as2d(G, H, C, B_dd, Q, R, P)
    _check_problem(G, H, C, B_dd, Q, R, P, N)
    N, m = int(N), H.shape[1]
    Ox, Ou, Od, Qbar, Rbar, Ir, _ = _condensed(G, H, C, B_dd, Q, R, P, N)
    free = Ir @ np.atleast_1d(r) - Ox @ np.atleast_1d(x0) - Od @ np.atleast_1d(d)
    U = _weighted_lstsq(Ou, Qbar, Rbar, free[:, None])[:, 0]
    e = free - Ou @ U
    return U.reshape(N, m), float(e @ Qbar @ e + U @ Rbar @ U)


def steady_state_target(
    G: np.ndarray, H: np.ndarray, C: np.ndarray, B_dd: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return (X_d, X_r, U_d, U_r) with x_ss = X_d d + X_r r and u_ss = U_d d + U_r r.

    The target calculation of Maeder, Borrelli, Morari (2009):
    [[G − I, H], [C, 0]] [x_ss; u_ss] = [−B_dd d; r].

    Args:
        G: state matrix, n×n.
        H: input matrix, n×m.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d.

    Raises:
        ControllerError: if the target matrix is not square and invertible (needs m = p and
            no transmission zero at z = 1).
    """
    G, H, C, B_dd = _as2d(G, H, C, B_dd)
    n, m, p, nd = G.shape[0], H.shape[1], C.shape[0], B_dd.shape[1]
    T = np.block([[G - np.eye(n), H], [C, np.zeros((p, m))]])
    if m != p or np.linalg.matrix_rank(T) < n + m:
        raise ControllerError(
            "offset-free target: [[G-I, H], [C, 0]] must be square and invertible "
            f"(m = {m}, p = {p}, rank {np.linalg.matrix_rank(T)} of {n + m})"
        )
    rhs = np.block([[-B_dd, np.zeros((n, p))], [np.zeros((p, nd)), np.eye(p)]])
    sol = np.linalg.solve(T, rhs)
    return sol[:n, :nd], sol[:n, nd:], sol[n:, :nd], sol[n:, nd:]


def cost_form(
    sol: DPSolution,
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    *,
    offset_free: bool,
) -> np.ndarray:
    """Return M with J_0*(x) = wᵀ M w for w = [x; d; r], the first stage's optimal cost-to-go.

    ``"paper"`` form: J_0 = xᵀS_0x + 2 s_0ᵀx + c_0 with s_0 = F_0 r + E_0 d and
    c_0 = [r; d]ᵀΓ_0[r; d] (:class:`DPSolution`). Offset-free form: the cost is on the
    deviations from the target of :func:`steady_state_target`, J_0 = δxᵀS_0δx with
    δx = x − X_d d − X_r r (the affine terms vanish there). One quadratic form either way, so
    the cost of a step is one small product.

    Args:
        sol: every stage of the recursion (:func:`dp_stage_gains`).
        G: the design model's state matrix, n×n.
        H: its input matrix, n×m.
        C: its output matrix, p×n.
        B_dd: its disturbance matrix, n×n_d.
        offset_free: the offset-free variant's cost instead of the paper form's.
    """
    n, p = sol.S.shape[1], sol.F.shape[2]
    if offset_free:
        X_d, X_r, _, _ = steady_state_target(G, H, C, B_dd)
        L = np.hstack([np.eye(n), -X_d, -X_r])  # δx = L w
        M: np.ndarray = L.T @ sol.S[0] @ L
        return M
    S, F, E, Gam = sol.S[0], sol.F[0], sol.E[0], sol.Gamma[0]
    # Γ is ordered [r; d]; w is ordered [x; d; r] (the observer's buffer order).
    rr, rd, dd = Gam[:p, :p], Gam[:p, p:], Gam[p:, p:]
    return np.block(
        [
            [S, E, F],
            [E.T, dd, rd.T],
            [F.T, rd, rr],
        ]
    )


def plan_maps(
    sol: DPSolution,
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    *,
    offset_free: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (M_u, M_y, M_x): the optimal plan of problem (7) as linear maps of w = [x; d; r].

    The plan is the model rolled forward from x with d and r held, under the optimal stage-i
    feedback (``"paper"``: u_i = K_r[i] r − K_x[i] x_i − K_d[i] d; offset-free:
    u_i = u_ss − K_x[i] (x_i − x_ss)); x_{i+1} = G x_i + H u_i + B_dd d. Every step of that
    rollout is linear in w, so rolling the identity through it once gives u_i = M_u[i] w,
    y_{i+1} = C x_{i+1} = M_y[i] w and x_{i+1} = M_x[i] w: a plan is then three products,
    not N Python steps. Shapes (N, m, n_w), (N, p, n_w), (N, n, n_w); arguments as for
    :func:`cost_form`.
    """
    N, m, n = sol.K_x.shape
    nd, p = B_dd.shape[1], C.shape[0]
    eye = np.eye(n + nd + p)
    X, Dw, Rw = eye[:n], eye[n : n + nd], eye[n + nd :]  # x_0, d and r as maps of w
    if offset_free:
        X_d, X_r, U_d, U_r = steady_state_target(G, H, C, B_dd)
        X_ss, U_ss = X_d @ Dw + X_r @ Rw, U_d @ Dw + U_r @ Rw
    M_u = np.empty((N, m, n + nd + p))
    M_y = np.empty((N, p, n + nd + p))
    M_x = np.empty((N, n, n + nd + p))
    drift = B_dd @ Dw
    for i in range(N):
        if offset_free:
            U = U_ss - sol.K_x[i] @ (X - X_ss)
        else:
            U = sol.K_r[i] @ Rw - sol.K_x[i] @ X - sol.K_d[i] @ Dw
        M_u[i] = U
        X = G @ X + H @ U + drift
        M_x[i] = X
        M_y[i] = C @ X
    return M_u, M_y, M_x


def offset_free_gains(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
    terminal_state_weight: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (K_x, K_r, K_d) of the offset-free law u = u_ss − K_x (x̂ − x_ss).

    K_x is the first-stage gain of the same DP applied to the deviations δx = x − x_ss,
    δu = u − u_ss (where the affine terms vanish): cost Σ ||C δx_k||²_Q + ||δu_k||²_R +
    ||C δx_N||²_P. Substituting the target of :func:`steady_state_target` gives the same
    online form as the paper's law, u = K_r r − K_x x̂ − K_d d̂, with
    K_r = U_r + K_x X_r and K_d = −(U_d + K_x X_d). Arguments as in :func:`dp_stage_gains`.
    """
    K_x, _, _ = dp_gains(G, H, C, B_dd, Q, R, P, N, terminal_state_weight)
    X_d, X_r, U_d, U_r = steady_state_target(G, H, C, B_dd)
    return K_x, U_r + K_x @ X_r, -(U_d + K_x @ X_d)


def printed_algorithm1_gains(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    N: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the first-stage gains of the paper's Algorithm 1 *as printed* (for comparison only).

    The printed formulas do not type-check (S_k is n×n but appears as H'C'S C H); the nearest
    reading that does is used: W = R + H'S_{k+1}H, K_x = W⁻¹H'S_{k+1}G,
    K_r = W⁻¹H'S_{k+1}C', K_d = W⁻¹H'S_{k+1}B_dd, with S from eq. (10). It equals the
    correct gains at k = N − 1 only; it drops the affine terms F, E that r and d̂ carry
    backward. Do not use it to control anything. Arguments as in :func:`dp_stage_gains`.
    """
    G, H, C, B_dd, Q, R, P = _as2d(G, H, C, B_dd, Q, R, P)
    _check_problem(G, H, C, B_dd, Q, R, P, N)
    S = C.T @ P @ C
    Kx = Kr = Kd = np.empty((0, 0))
    for _ in range(int(N)):
        W = R + H.T @ S @ H
        Kx = np.linalg.solve(W, H.T @ S @ G)
        Kr = np.linalg.solve(W, H.T @ S @ C.T)
        Kd = np.linalg.solve(W, H.T @ S @ B_dd)
        S = C.T @ Q @ C + G.T @ S @ (G - H @ Kx)
        S = 0.5 * (S + S.T)
    return Kx, Kr, Kd


# ---------------------------------------------------------------------------- controller

_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
_NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
_Finite = Annotated[float, Field(allow_inf_nan=False)]

TELEMETRY_FIELDS = (
    TelemetryField("x_hat/x1", "rad", "x1 estimate the law used at this step"),
    TelemetryField("x_hat/x2", "rad", "x2 estimate the law used at this step"),
    TelemetryField("x_hat/x3", "rad/s", "x3 estimate the law used at this step"),
    TelemetryField("x_hat/x4", "rad/s", "x4 estimate the law used at this step"),
    TelemetryField("d_hat/d1", "rad/s²", "lumped-disturbance estimate d1 the law used"),
    TelemetryField("d_hat/d2", "rad/s²", "lumped-disturbance estimate d2 the law used"),
    TelemetryField("u_unsat/u1", "N", "u1 of the law before saturation"),
    TelemetryField("u_unsat/u2", "N", "u2 of the law before saturation"),
    TelemetryField("saturated", "1", "1 if any input was clipped to its bounds, else 0", "bool"),
    TelemetryField(
        "observer/innovation_1", "rad", "y1 − C x̂_{k|k−1}, the observer's output error on x1"
    ),
    TelemetryField(
        "observer/innovation_2", "rad", "y2 − C x̂_{k|k−1}, the observer's output error on x2"
    ),
    TelemetryField("cost", "1", "optimal LQ cost-to-go J_0*(x̂) of problem (7) with r and d̂ held"),
)
"""What :meth:`DOBMPC.telemetry` reports, in order."""


class DOBMPCParams(ControllerParams):
    """DOB-MPC parameters; defaults are the paper's Table 1 where the paper gives one."""

    horizon_steps: int = Field(
        PAPER_WEIGHTS.N, ge=1, description="prediction horizon N [steps of Ts]"
    )
    q_weights: tuple[_NonNeg, _NonNeg] = Field(
        PAPER_WEIGHTS.Q, description="output weights Q = diag on (r - x1, r - x2) [1/rad²]"
    )
    r_weights: tuple[_Pos, _Pos] = Field(
        PAPER_WEIGHTS.R, description="input weights R = diag on (u1, u2) [1/N²]"
    )
    p_weights: tuple[_NonNeg, _NonNeg] = Field(
        PAPER_WEIGHTS.P, description="terminal output weights P = diag on (x1, x2) [1/rad²]"
    )
    variant: Literal["paper", "offset_free"] = Field(
        "paper",
        description=(
            "'paper': cost on absolute u, eq. (7) (steady-state offset under a constant "
            "disturbance); 'offset_free': target calculation, cost on u - u_ss (no unit)"
        ),
    )
    observer: Literal["bandwidth", "kalman"] = Field(
        "bandwidth",
        description="ESO gain design: all poles at exp(-w_o Ts), or steady-state Kalman (no unit)",
    )
    observer_bandwidth_rad_s: _Pos = Field(
        40.0,
        description="ESO bandwidth w_o: every observer pole at exp(-w_o Ts) [rad/s]; our "
        "choice, the paper gives none (docs/dob_mpc.md)",
    )
    observer_form: Literal["predictor", "current"] = Field(
        "predictor",
        description="'predictor': the law at k uses x̂_{k|k-1} (paper); 'current': "
        "x̂_{k|k}, corrected with y_k first (no unit)",
    )
    kalman_state_noise_std: tuple[_NonNeg, _NonNeg, _NonNeg, _NonNeg] = Field(
        (0.0, 0.0, 0.0, 0.0),
        description="Kalman per-sample process noise std on (x1, x2, x3, x4) "
        "[rad, rad, rad/s, rad/s]",
    )
    kalman_disturbance_noise_std: tuple[_NonNeg, _NonNeg] = Field(
        (0.05, 0.05),
        description="Kalman per-sample random-walk increment std of (d1, d2) [rad/s²]",
    )
    kalman_measurement_noise_std: tuple[_Pos, _Pos] = Field(
        (1e-4, 1e-4), description="Kalman angle measurement noise std (x1, x2) [rad]"
    )
    actuator_time_constant_s: tuple[_Pos, _Pos] | None = Field(
        None,
        description="actuator model: first-order thrust lag F' = (u - F)/τ per rotor "
        "(τ1, τ2) [s], appended to the ESO's and the DP gains' model (Euler rigid body, "
        "exact lag), the thrust states from the thrust sensors; None: off, the paper's design",
    )
    nominal: Literal["paper", "plant"] = Field(
        "paper",
        description="design model: 'paper', eq. (3) at the loop's period (the paper's "
        "DOB-MPC); 'plant', the running plant's own linearisation at a trim, at "
        "control_period_s, with a DARE terminal cost and a Kalman ESO on the angles "
        "(docs/dob_mpc.md) (no unit)",
    )
    control_period_s: _Pos = Field(
        0.05,
        description="nominal='plant': the DOB-MPC's sampling period Ts, a whole multiple of "
        "the loop's; the input is held between updates [s]",
    )
    design_point_rad: tuple[_Finite, _Finite] = Field(
        (0.0, 0.0),
        description="nominal='plant': (x1, x2) of the trim the design is linearised at [rad]",
    )
    plant_horizon_steps: int = Field(
        60, ge=1, le=1000, description="nominal='plant': horizon N [control periods]"
    )
    plant_q_weights: tuple[_NonNeg, _NonNeg] = Field(
        (200.0, 200.0),
        description="nominal='plant': output weights on the errors of (x1, x2) [1/rad²]",
    )
    plant_r_weights: tuple[_Pos, _Pos] = Field(
        (1.0, 1.0),
        description="nominal='plant': input weights on (u1 − u1*, u2 − u2*) [1/unit², the "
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
        description="nominal='plant': the DOB channel's estimate of x and d from the "
        "steady-state Kalman ESO on the linearisation (kalman), or from an EKF or UKF on the "
        "nonlinear design model with the same noise (ekf, ukf; controllers.estimators, "
        "docs/estimators.md) (no unit)",
    )


class DOBMPC(Controller[DOBMPCParams]):
    """The paper's DOB-MPC: ESO + unconstrained finite-horizon LQ law, then saturation.

    Per step (all gains precomputed): one 2×12 product for the law and one 16×12 product for
    the observer, both on the observer's preallocated stacked buffer [ẑ | u | y | r] (the
    law is fused onto the observer by :meth:`ESO.fuse_law`, run by :meth:`ESO.control`)::

        u_unsat = K_r r − K_x x̂ − K_d d̂ = K [x̂; d̂; r],   u = clip(u_unsat, u_min, u_max)

    then the ESO is updated with y = (x1, x2) and the *saturated* u (what the rotors got).

    Timing, ``observer_form="predictor"`` (the paper's): at instant k the law uses
    x̂_{k|k−1}, d̂_{k|k−1} (from y_0 … y_{k−1}); after it, ``ESO.update(y_k, u_k)``.
    ``"current"``: ``ESO.correct(y_k)`` first, the law uses x̂_{k|k}, then
    ``ESO.predict(u_k)``.

    Attributes:
        observer: the :class:`~controllers.eso.ESO`.
        K_x, K_r, K_d: the law's gains (paper or offset-free variant).
        gain_matrix: K = [−K_x, −K_d, K_r], m×(n + n_d + p).
        law_matrix: the law folded onto the observer's buffer (:meth:`ESO.fuse_law`).
    """

    key: ClassVar[str] = "dob_mpc"
    Params = DOBMPCParams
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
        check_plant_mode(pr, "dob_mpc")
        self.trim: PlantTrim | None = None
        nom = nominal
        if pr.nominal == "plant":
            # The plant's own linearisation in deviations about a trim.
            nom, self.trim = plant_nominal(
                design, design_point_rad=pr.design_point_rad,
                control_period_s=pr.control_period_s, loop_period_s=nominal.Ts,
                u_min=None, u_max=None, key="dob_mpc",
            )  # fmt: skip
        self.design_nominal = nom
        # The design model: the nominal one, or with the thrust states appended.
        self.actuator_poles, self.model = design_model(nom, pr.actuator_time_constant_s)
        N = self._design_gains(nom)
        self.observer: ESO | NonlinearObserver = self._make_observer(design, nom)
        obs = self.observer
        self.n, self.m, self.p = nom.n, nom.m, nom.p
        self._nx = self.model.n  # n, or n + m with the actuator model
        self._nz = self._nx + obs.nd
        self._y_obs = np.zeros(self.p + self.m)  # (angles, thrusts) with the actuator model
        self.gain_matrix = np.ascontiguousarray(np.hstack([-self.K_x, -self.K_d, self.K_r]))
        # The law u_unsat = [−K_x, −K_d] ẑ + K_r r, folded onto the observer's buffer: one
        # 2×12 product per step, no copies of the estimate.
        self.law_matrix = obs.fuse_law(
            self.gain_matrix[:, : self._nz], self.K_r, nom.u_min, nom.u_max
        )
        self._control = obs.control
        self._w = np.zeros(self._nz + nom.p)  # [x̂; d̂; r] for the step's cost
        self._r_now = obs.buffer[obs.slice_aux]  # r as the law read it (a view)
        # A nonlinear estimator's rotor speeds are reported too (the instance's declaration;
        # the default's, the class's, is unchanged). setattr: the contract declares
        # telemetry_fields on the class, and the loop reads the instance's.
        self._rotors = pr.estimator != "kalman" and self.n > 4
        if self._rotors:
            setattr(self, "telemetry_fields", TELEMETRY_FIELDS + estimate_fields(True, False))  # noqa: B010
        self._telemetry: dict[str, float] = dict.fromkeys(
            (f.name for f in self.telemetry_fields), 0.0
        )
        self._t = 0.0
        self._stepped = False
        self._N = int(N)
        self._calls = 0
        self._u_abs = np.zeros(nom.m)
        self.reset()

    def _weights(self, nom: NominalModel) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """Return (N, Q, R, P) of the design: the paper's, or plant mode's (P = 0)."""
        pr = self.params
        if self.trim is None:
            Q, R, P = (
                np.diag(np.asarray(w, dtype=float))
                for w in (pr.q_weights, pr.r_weights, pr.p_weights)
            )
            return pr.horizon_steps, Q, R, P
        Q = np.diag(np.asarray(pr.plant_q_weights, dtype=float))
        R = np.diag(np.asarray(pr.plant_r_weights, dtype=float))
        return pr.plant_horizon_steps, Q, R, np.zeros((nom.p, nom.p))

    def _design_gains(self, nom: NominalModel) -> int:
        """Set the law's gains, the DP stages and the plan's maps; return the horizon N.

        In plant mode the terminal cost is the DARE's state weight about the steady state
        x_ss(r, d), and no output weight.
        """
        pr = self.params
        N, Q, R, P = self._weights(nom)
        terminal: np.ndarray | None = None
        if self.trim is not None:
            terminal = dare_state_weight(nom.G, nom.H, nom.C.T @ Q @ nom.C, R, "dob_mpc")
        model = self.model
        args = (model.G, model.H, model.C, model.B_dd, Q, R, P, N)
        if pr.variant == "paper":
            self.K_x, self.K_r, self.K_d = dp_gains(*args, terminal)
        else:
            self.K_x, self.K_r, self.K_d = offset_free_gains(*args, terminal)
        # Every stage of the recursion: prediction() rolls the plan out with them, and the
        # step's cost is the first stage's cost-to-go (cost_form).
        self._stages: DPSolution = dp_stage_gains(*args, terminal)
        self._cost_form = cost_form(
            self._stages, model.G, model.H, model.C, model.B_dd, offset_free=pr.variant != "paper"
        )
        # The plan as linear maps of [x̂; d̂; r], flattened for one product each.
        M_u, M_y, M_x = plan_maps(
            self._stages, model.G, model.H, model.C, model.B_dd, offset_free=pr.variant != "paper"
        )
        self._plan_u = M_u.reshape(-1, M_u.shape[2])
        self._plan_y = M_y.reshape(-1, M_y.shape[2])
        self._plan_thrust = M_x[:, nom.n :, :].reshape(-1, M_x.shape[2])
        return N

    def _make_observer(
        self, design: DesignModel | None, nom: NominalModel
    ) -> ESO | NonlinearObserver:
        """Return the ESO (plant mode's estimator, or on the thrust-augmented model)."""
        pr = self.params
        # The reference r rides in the observer's stacked buffer: n_aux = p.
        if self.trim is not None:
            spec = plant_observer_spec(pr, pr.observer_form, n_aux=nom.p)
            return plant_estimator(pr.estimator, design, nom, self.trim, spec)
        observer_args: dict[str, Any] = {
            "design": pr.observer,
            "bandwidth_rad_s": pr.observer_bandwidth_rad_s,
            "state_noise_std": pr.kalman_state_noise_std,
            "disturbance_noise_std": pr.kalman_disturbance_noise_std,
            "measurement_noise_std": pr.kalman_measurement_noise_std,
            "form": pr.observer_form,
            "n_aux": nom.p,
        }
        if self.actuator_poles is None:
            return ESO.from_nominal(nom, **observer_args)
        return thrust_observer(nom, self.actuator_poles, **observer_args)

    @property
    def horizon_steps(self) -> int:
        """N, the prediction horizon [control periods]."""
        return self._N

    @classmethod
    def batched(cls, members: Sequence[Controller[Any]]) -> ControllerBatch:
        """Return a vectorised :class:`DOBMPCBatch`, or the looping default.

        Vectorised for the paper's design: ``nominal = "paper"``, no actuator model, one
        observer form across the members.
        """
        ms = [m for m in members if isinstance(m, DOBMPC)]
        if (
            len(ms) == len(members)
            and all(m.trim is None and m.actuator_poles is None for m in ms)
            and len({m.observer.form for m in ms}) == 1
        ):
            return DOBMPCBatch(ms)
        return ControllerBatch(members)

    def shares_in_batch(self) -> bool:
        """Return True for the paper's design, whose batch (:class:`DOBMPCBatch`) is vectorised."""
        return self.trim is None and self.actuator_poles is None

    @property
    def update_period_s(self) -> float | None:
        """``control_period_s`` [s] with ``nominal = "plant"``; None in the paper's form.

        In plant mode the law runs every decimation-th call and holds its input between; in
        the paper's form it runs at every call.
        """
        return self.params.control_period_s if self.trim is not None else None

    def reset(self, y0: np.ndarray | None = None) -> None:
        """Start again: x̂ = (y0_1, y0_2, 0, 0) from the angles of ``y0`` [rad], else x̂ = 0; d̂ = 0.

        Args:
            y0: the first measurement (labels x1, x2, x3, x4, F1, F2); only the angles are used,
                as the DOB-MPC measures angles only.
        """
        self._calls = 0
        self._u_abs[:] = 0.0
        x0 = np.zeros(self.n)
        if self.trim is not None:
            x0 = resting_state(self.trim, y0)  # at rest, motors off
        elif y0 is not None:
            y0 = np.asarray(y0, dtype=float)
            x0 = np.linalg.lstsq(self.nominal.C, y0[: self.p], rcond=None)[0]
        if self.actuator_poles is not None:
            # The thrust that acts next: the reading advanced one period from u = 0.
            F0 = np.zeros(self.m)
            if y0 is not None:
                thrust_now(y0[self.n : self.n + self.m], F0.copy(), self.actuator_poles, F0)
            x0 = np.concatenate([x0, F0])
        self.observer.reset(x0, np.zeros(self.observer.nd))
        self.observer.u_unsat[:] = 0.0
        self.observer.u[:] = 0.0
        self._stepped = False
        self._fill_telemetry()

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u = sat(K_r r − K_x x̂ − K_d d̂) [N] for measurement y and reference r [rad].

        Args:
            t: time [s] (the law is time-invariant; t only stamps the prediction).
            y: measurement; its first two entries are the angles (x1, x2) [rad].
            r: reference (x1, x2) [rad].

        Returns:
            A new (2,) array the caller owns.
        """
        trim = self.trim
        if trim is not None:
            # Every decimation-th call: the law on the deviations, u = u* + δu; held between.
            k = self._calls
            self._calls += 1
            if k % trim.decimation == 0:
                self._t = t
                self._stepped = True
                du = self._control(y[: self.p] - trim.y, r - trim.y)
                np.add(du, trim.u, out=self._u_abs)
            return self._u_abs.copy()
        self._t = t
        self._stepped = True
        poles = self.actuator_poles
        if poles is not None:
            # The observer reads the angles and the thrust that acts over the next period:
            # the sensors' reading of the last one, advanced with the command held over it
            # (the saturated u still in the observer's buffer).
            y_obs, n, p = self._y_obs, self.n, self.p
            y_obs[:p] = y[:p]
            thrust_now(y[n : n + self.m], self.observer.u, poles, y_obs[p:])
            return self._control(y_obs, r).copy()
        return self._control(y, r).copy()  # a copy: the caller may keep it

    # ------------------------------------------------------------------ StateEstimator
    def _used(self) -> np.ndarray:
        """Return the estimate [x̂; d̂] the law used at the last step, a view."""
        obs = self.observer
        return obs.z_post if obs.form == "current" else obs.z_prior

    @property
    def x_hat(self) -> np.ndarray:
        """The state estimate (x1..x4) the law used at the last step [rad, rad/s] (a copy)."""
        if self.trim is not None:
            out: np.ndarray = self._used()[:4] + self.trim.x[:4]
            return out
        return self._used()[: self.n].copy()

    @property
    def d_hat(self) -> np.ndarray:
        """The lumped-disturbance estimate the law used at the last step [rad/s²] (a copy)."""
        return self._used()[self._nx :].copy()

    # ------------------------------------------------------------------ Predictive
    def prediction(self) -> Prediction | None:
        """Return the plan the law's gains assume at the last step (computed on demand).

        The gains solve problem (7) with d = d̂ and r held over the horizon, so the plan is
        the model rolled forward from x̂ with d̂ held, under the optimal stage-k feedback
        (:func:`dp_stage_gains`): u_i = K_r[i] r − K_x[i] x_i − K_d[i] d̂ (``"paper"``), or
        u_i = u_ss − K_x[i] (x_i − x_ss) (``"offset_free"``); x_{i+1} = G x_i + H u_i +
        B_dd d̂, y = C x. u[0] is the unsaturated law of the step (the applied input is it,
        saturated). cost: the variant's LQ cost of that plan, J_0*, from :func:`cost_form`
        (the step's ``cost`` telemetry). The law has no constraints, so ``active_bounds`` is
        None. None before the first step after ``reset``.

        The plan is three products with the maps of :func:`plan_maps`, which roll the
        identity through that recursion once, at construction.
        """
        if not self._stepped:
            return None
        nom = self.model
        N = self._N
        w = self._stacked()
        U = (self._plan_u @ w).reshape(N, self.m)
        Y = (self._plan_y @ w).reshape(N, self.p)
        if self.trim is not None:  # the plan in absolute terms: the plant's units, angles
            U, Y = U + self.trim.u, Y + self.trim.y
        thrust = (self._plan_thrust @ w).reshape(N, -1)
        F_k = w[self.n : self._nx].copy()  # the thrust the step used; empty without the model
        # The plan's cost is the first stage's optimal cost-to-go: the step's cost telemetry.
        cost = float(w @ self._cost_form @ w)
        if self.actuator_poles is None:
            return Prediction(t_s=self._t, Ts=nom.Ts, u=U, y=Y, cost=cost, active_bounds=None)
        return ThrustPrediction(
            t_s=self._t, Ts=nom.Ts, u=U, y=Y, cost=cost, active_bounds=None,
            thrust=thrust, thrust_now=F_k,
        )  # fmt: skip

    def _stacked(self) -> np.ndarray:
        """Return [x̂; d̂; r] of the last step, the vector of the plan maps and the cost form.

        A preallocated buffer, refilled per call: read it before the next call.
        """
        w = self._w
        w[: self._nz] = self._used()
        w[self._nz :] = self._r_now
        return w

    # ------------------------------------------------------------------ telemetry
    def _fill_telemetry(self) -> None:
        # Every control call, so Python floats from a few ``tolist`` calls: per-entry
        # ``float(v[i])`` costs a numpy scalar each.
        obs = self.observer
        v = self._used()
        tel = self._telemetry
        trim = self.trim
        if trim is None:
            z = v.tolist()
            u_un = obs.u_unsat.tolist()
            u = obs.u.tolist()
        else:  # absolute: the state and inputs about the trim
            z = (v[:4] + trim.x[:4]).tolist() + [0.0] * (self._nx - 4) + v[self._nx :].tolist()
            u_un = (obs.u_unsat + trim.u).tolist()
            u = (obs.u + trim.u).tolist()
        inn = obs.innovation.tolist()
        tel["x_hat/x1"] = z[0]
        tel["x_hat/x2"] = z[1]
        tel["x_hat/x3"] = z[2]
        tel["x_hat/x4"] = z[3]
        nx = self._nx
        tel["d_hat/d1"] = z[nx]
        tel["d_hat/d2"] = z[nx + 1]
        tel["u_unsat/u1"] = u_un[0]
        tel["u_unsat/u2"] = u_un[1]
        tel["saturated"] = float(u_un[0] != u[0] or u_un[1] != u[1])
        tel["observer/innovation_1"] = inn[0]
        tel["observer/innovation_2"] = inn[1]
        if self._rotors and trim is not None:
            w1, w2 = (v[4:6] + trim.x[4:6]).tolist()
            tel["x_hat/omega1"] = w1
            tel["x_hat/omega2"] = w2
        if self._stepped:
            w = self._stacked()
            tel["cost"] = float(w @ self._cost_form @ w)
        else:
            tel["cost"] = math.nan

    def telemetry(self) -> Mapping[str, float]:
        """Return the last step's signals (the same dict each call, refreshed in place).

        Keys (:attr:`telemetry_fields`): ``x_hat/x1..x4`` [rad, rad/s] and ``d_hat/d1, d2``
        [rad/s²] — the estimate the law used at this step; ``u_unsat/u1, u2`` [N] before
        saturation; ``saturated`` (1 if any input was clipped, else 0);
        ``observer/innovation_1, _2`` = y − C x̂_{k|k−1} [rad]; ``cost``: the optimal LQ
        cost-to-go J_0*(x̂) of problem (7) with r and d̂ held over the horizon (1; the cost of
        the plan :meth:`prediction` reports, at every step; NaN before the first step).
        """
        self._fill_telemetry()
        return self._telemetry


class DOBMPCBatch(ControllerBatch):
    """K DOB-MPCs of the paper's design stepped together.

    The fused law and observer step of :meth:`ESO.control` on K stacked buffers: two
    stacked matrix products per instant for all K.

    Each member keeps its own estimate and its own gains (shared when equal,
    :class:`~trms_sim.controller.BatchMatrix`); the members are reset through the batch and
    not stepped themselves.
    """

    def __init__(self, members: Sequence[DOBMPC]) -> None:
        super().__init__(members)
        # Only paper-form members batch (DOBMPC.batched), and those always carry an ESO.
        obs = [cast(ESO, m.observer) for m in members]
        o = obs[0]
        self._nz, self._p, self._n = o.n + o.nd, o.p, o.n
        self._current = o.form == "current"
        self._sz, self._su, self._sy, self._saux = o.slice_z, o.slice_u, o.slice_y, o.slice_aux
        self._law = BatchMatrix([b.law_matrix for b in obs])
        self._fused = BatchMatrix([b.fused_matrix for b in obs])
        self._cost = BatchMatrix([m._cost_form for m in members])
        self._lo = np.stack([np.broadcast_to(b.u_min, (b.m,)) for b in obs])
        self._hi = np.stack([np.broadcast_to(b.u_max, (b.m,)) for b in obs])
        self._W = np.zeros((self.K, len(o.buffer)))
        self._out = np.zeros((self.K, len(o.fused_output)))
        self._uu = np.zeros((self.K, o.m))
        self._stepped = False
        # The cost's vector [x̂; d̂; r] per row, refilled in place at each record.
        self._w = np.zeros((self.K, self._nz + len(o.buffer[o.slice_aux])))
        self._tel_cols = _telemetry_columns(self.telemetry_fields, self._n, self._nz)

    def reset(self, Y0: np.ndarray) -> None:
        """Reset every member with row i of ``Y0`` (K, 6) and take over their estimates.

        One member at a time, its estimate read at once: one instance may stand for several.
        """
        self.errors = [None] * self.K
        self.active[:] = True
        for i, m in enumerate(self.members):
            m.reset(Y0[i])
            ob = cast(ESO, cast(DOBMPC, m).observer)
            self._W[i] = ob.buffer
            self._out[i] = ob.fused_output
        self._uu[:] = 0.0
        self._stepped = False

    def step_batch(self, t: float, Y: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Return the K saturated inputs (K, 2) [N]; every member's ESO step with them."""
        W = self._W
        W[:, self._sz] = self._out[:, : self._nz]  # the priors ẑ_{k|k−1}
        W[:, self._sy] = Y[:, : self._p]
        W[:, self._saux] = R
        uu = self._law.apply(W)
        # max then min: the members' scalar clip, NaN passing through unchanged.
        u: np.ndarray = np.minimum(np.maximum(uu, self._lo), self._hi)
        W[:, self._su] = u
        self._out = self._fused.apply(W)
        self._uu = uu
        self._stepped = True
        return u

    def record_telemetry(self, out: np.ndarray) -> None:
        """Write :meth:`telemetry_batch`'s values into ``out`` (K, F), a few slices per call.

        The per-instant record of a lockstep run: whole column blocks written in place
        instead of one new array per name (the values are the same floats).
        """
        cols = self._tel_cols
        if cols is None:  # another field layout: the generic path
            super().record_telemetry(out)
            return
        c_z, c_uu, c_sat, c_inn, c_cost = cols
        nz, p = self._nz, self._p
        v = self._used()
        uu = self._uu
        out[:, c_z] = v
        out[:, c_uu] = uu
        np.any(uu != self._W[:, self._su], axis=1, out=out[:, c_sat])
        out[:, c_inn] = self._out[:, nz : nz + p]
        if self._stepped:
            w = self._w
            w[:, :nz] = v
            w[:, nz:] = self._W[:, self._saux]
            out[:, c_cost] = batch_dot(self._cost.apply_left(w), w)
        else:
            out[:, c_cost] = np.nan

    def _used(self) -> np.ndarray:
        if self._current:
            return self._out[:, self._nz + 2 * self._p :]
        return self._W[:, : self._nz]

    def telemetry_batch(self) -> dict[str, np.ndarray]:
        """Return each telemetry name to its K values (:meth:`DOBMPC.telemetry`'s, per row)."""
        v = self._used()
        n, p, nz = self._n, self._p, self._nz
        uu, u = self._uu, self._W[:, self._su]
        inn = self._out[:, nz : nz + p]
        if self._stepped:
            w = np.hstack([v, self._W[:, self._saux]])
            cost = batch_dot(self._cost.apply_left(w), w)  # (w @ C) @ w, as each member
        else:
            cost = np.full(self.K, np.nan)
        return {
            "x_hat/x1": v[:, 0].copy(),
            "x_hat/x2": v[:, 1].copy(),
            "x_hat/x3": v[:, 2].copy(),
            "x_hat/x4": v[:, 3].copy(),
            "d_hat/d1": v[:, n].copy(),
            "d_hat/d2": v[:, n + 1].copy(),
            "u_unsat/u1": uu[:, 0].copy(),
            "u_unsat/u2": uu[:, 1].copy(),
            "saturated": np.any(uu != u, axis=1).astype(float),
            "observer/innovation_1": inn[:, 0].copy(),
            "observer/innovation_2": inn[:, 1].copy(),
            "cost": cost,
        }

    @property
    def x_hat_batch(self) -> np.ndarray:
        """The state estimates the last step's law used, (K, 4) [rad, rad/s]."""
        return self._used()[:, : self._n].copy()

    @property
    def d_hat_batch(self) -> np.ndarray:
        """The disturbance estimates the last step's law used, (K, 2) [rad/s²]."""
        return self._used()[:, self._n :].copy()


def _telemetry_columns(
    fields: Sequence[TelemetryField], n: int, nz: int
) -> tuple[slice, slice, int, slice, int] | None:
    """Return where :class:`DOBMPCBatch`'s values sit in a record row, or None.

    (x̂, d̂), (u_unsat), saturated, the innovations and the cost, as column slices of the
    declared fields; None when they are not laid out as :data:`TELEMETRY_FIELDS` lays them.
    """
    names = [f.name for f in fields]
    z = [f"x_hat/x{i + 1}" for i in range(n)] + [f"d_hat/d{i + 1}" for i in range(nz - n)]
    blocks = (z, ["u_unsat/u1", "u_unsat/u2"], ["saturated"],
              ["observer/innovation_1", "observer/innovation_2"], ["cost"])  # fmt: skip
    if sorted(names) != sorted(k for b in blocks for k in b):
        return None
    spans = []
    for b in blocks:
        c0 = names.index(b[0])
        if names[c0 : c0 + len(b)] != b:
            return None
        spans.append(slice(c0, c0 + len(b)))
    return spans[0], spans[1], spans[2].start, spans[3], spans[4].start

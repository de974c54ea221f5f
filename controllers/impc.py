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
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from controllers.base import Controller, ControllerError, ControllerParams
from controllers.qp import BoxQP, QPStatus, independent_blocks, make_qp
from trms_sim.model import NominalModel
from trms_sim.params import PAPER_WEIGHTS

__all__ = [
    "TELEMETRY_KEYS",
    "CondensedQP",
    "augmented_model",
    "condense",
    "IMPC",
    "params_markdown",
]

TELEMETRY_KEYS = (
    "x_hat/x1",
    "x_hat/x2",
    "x_hat/x3",
    "x_hat/x4",
    "solver/status",
    "solver/iterations",
    "solver/fallbacks",
    "solver/active_bounds",
    "solver/used_shortcut",
)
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

    def theta(self, r: np.ndarray, dx: np.ndarray, y: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """Stack θ = [r; Δx; y; u_prev] (rad; state units; rad; N)."""
        return np.concatenate([r, dx, y, u_prev]).astype(float)

    def linear_term(self, theta: np.ndarray) -> np.ndarray:
        """Return f = F_theta θ."""
        return self.F_theta @ theta

    def cost(self, U: np.ndarray, theta: np.ndarray) -> float:
        """Return the cost of eq. (5) of the input sequence U (flat, natural order) at θ.

        Evaluated from the quadratic form, constant included:
        0.5 Uᵀ H U + fᵀ U + eᵀ Q̄ e + u_prevᵀ R u_prev, where e = T r − Fy x_m + Phi E u_prev.
        """
        p, n, m = self.p, self.n, self.m
        r, xm, u_prev = theta[:p], theta[p : 2 * p + n], theta[2 * p + n :]
        e = np.tile(r, self.N) - self.Fy @ xm + self.Phi @ (self.E @ u_prev)
        c = e @ (self.q_bar * e) + u_prev @ (self.r_bar[:m] * u_prev)
        U = np.ravel(U)
        return float(0.5 * U @ self.H @ U + self.linear_term(theta) @ U + c)


def condense(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    N: int,
    q: np.ndarray,
    r: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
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
    """
    n, m, p = G.shape[0], H.shape[1], C.shape[0]
    A_m, B_m, C_m = augmented_model(G, H, C)
    na = n + p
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
    D = np.eye(N * m) - np.eye(N * m, k=-m)
    E = np.zeros((N * m, m))
    E[:m] = np.eye(m)
    q_bar = np.tile(np.asarray(q, dtype=float), N)
    r_bar = np.tile(np.asarray(r, dtype=float), N)
    Psi = Phi @ D
    PsiTQ = Psi.T * q_bar
    Hqp = 2.0 * (PsiTQ @ Psi + (D.T * r_bar) @ D)
    Hqp = 0.5 * (Hqp + Hqp.T)
    T = np.tile(np.eye(p), (N, 1))
    # f = −2 Ψᵀ Q̄ (T r − Fy x_m + Phi E u_prev) − 2 Dᵀ R̄ E u_prev, split by the blocks of θ.
    F_r = -2.0 * PsiTQ @ T
    F_xm = 2.0 * PsiTQ @ Fy
    F_u = -2.0 * (PsiTQ @ (Phi @ E) + (D.T * r_bar) @ E)
    F_theta = np.hstack([F_r, F_xm, F_u])
    try:
        L = np.linalg.cholesky(Hqp)
    except np.linalg.LinAlgError:
        raise ControllerError("IMPC: the condensed Hessian is not positive definite") from None
    K_theta = -np.linalg.solve(L.T, np.linalg.solve(L, F_theta))
    lb = np.tile(np.asarray(u_min, dtype=float), N)
    ub = np.tile(np.asarray(u_max, dtype=float), N)
    return CondensedQP(
        N=N,
        n=n,
        m=m,
        p=p,
        A_m=A_m,
        B_m=B_m,
        C_m=C_m,
        Fy=Fy,
        Phi=Phi,
        D=D,
        E=E,
        q_bar=q_bar,
        r_bar=r_bar,
        H=Hqp,
        F_theta=F_theta,
        K_theta=K_theta,
        lb=lb,
        ub=ub,
    )


# How a block's plan was obtained in the last step (telemetry).
_SHORTCUT, _SOLVED, _FALLBACK = 0, 1, 2


class _Block:
    """One independent sub-QP: a contiguous slice of the permuted decision vector."""

    __slots__ = (
        "sl",
        "K",
        "U",
        "U_prev",
        "lb",
        "ub",
        "lo",
        "hi",
        "uniform",
        "tmp",
        "solver",
        "runs",
        "warm",
        "state",
    )

    def __init__(
        self,
        sl: slice,
        K: np.ndarray,
        U: np.ndarray,
        U_prev: np.ndarray,
        lb: np.ndarray,
        ub: np.ndarray,
        solver: BoxQP,
        runs: list[tuple[int, int]],
    ) -> None:
        self.sl = sl
        self.K = np.ascontiguousarray(K)
        self.U = U  # views into the controller's plan buffers
        self.U_prev = U_prev
        self.lb = lb
        self.ub = ub
        self.uniform = bool(np.all(lb == lb[0]) and np.all(ub == ub[0]))
        self.lo = float(lb[0])
        self.hi = float(ub[0])
        self.tmp = np.zeros(K.shape[0])
        self.solver = solver
        self.runs = runs  # (start, stop) of each input's run of N values, block-local
        self.warm = False  # the solver's working set is from the previous step
        self.state = _SHORTCUT  # how the last step got this block's plan

    def guess_active(self) -> np.ndarray:
        """Return a guess of the active set for a cold start (+1 upper, −1 lower, 0 none).

        Used when the solver's own warm start is stale (the previous step took the shortcut
        or failed). Per input run: saturate the whole run on the side of the first bound that
        the unconstrained optimum U* (in ``U``) violates, then keep as active the entries where
        the cost gradient there, H (z − U*), pushes against that bound (multiplier of the
        right sign).
        A run whose unconstrained optimum is within bounds is guessed inactive. The guess
        changes the solver's work, never the optimum.
        """
        U, lb, ub = self.U, self.lb, self.ub
        z = U.copy()
        side = np.zeros(len(U))
        for a, b in self.runs:
            over = U[a:b] > ub[a:b]
            viol = over | (U[a:b] < lb[a:b])
            if viol.any():
                if over[int(viol.argmax())]:
                    z[a:b], side[a:b] = ub[a:b], 1.0
                else:
                    z[a:b], side[a:b] = lb[a:b], -1.0
        g = self.solver.H @ (z - U)  # = H z + f, since H U* = −f
        # Multiplier λ = −g: an upper bound holds with λ > 0, a lower one with λ < 0.
        return np.where(side * g < 0.0, side, 0.0)

    def feasible(self) -> bool:
        """Return True when the block's current U lies within its bounds (exactly)."""
        # argmax/argmin then one element: a fraction of the cost of ndarray.max() on small
        # arrays, which matters at 1 kHz.
        U, tmp = self.U, self.tmp
        if self.uniform:
            return U[U.argmax()] <= self.hi and U[U.argmin()] >= self.lo
        np.subtract(U, self.ub, out=tmp)
        if tmp[tmp.argmax()] > 0.0:
            return False
        np.subtract(self.lb, U, out=tmp)
        return tmp[tmp.argmax()] <= 0.0


class IMPC(Controller):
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
        blocks: the independent sub-QPs, as arrays of natural-order indices into U.
    """

    key = "impc"

    class Params(ControllerParams):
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
        osqp_eps_abs: _Pos = Field(
            1e-6, description="OSQP absolute tolerance [cost-gradient units]"
        )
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
        observer_form: Literal["predictor", "current"] = Field(
            "predictor",
            description="'predictor': the law at k uses x̂_{k|k-1}; 'current': x̂_{k|k} (no unit)",
        )
        u_min: tuple[_Finite, _Finite] | None = Field(
            None, description="lower input bounds (u1, u2) [N]; None: the nominal model's"
        )
        u_max: tuple[_Finite, _Finite] | None = Field(
            None, description="upper input bounds (u1, u2) [N]; None: the nominal model's"
        )

        @model_validator(mode="after")
        def _bounds_ordered(self) -> IMPC.Params:
            if self.u_min is not None and self.u_max is not None:
                if any(lo >= hi for lo, hi in zip(self.u_min, self.u_max, strict=True)):
                    raise ValueError(f"u_min {self.u_min} must be < u_max {self.u_max}")
            return self

    def __init__(
        self, nominal: NominalModel, params: ControllerParams | Mapping[str, Any] | None = None
    ) -> None:
        super().__init__(nominal, params)
        pr: IMPC.Params = self.params  # type: ignore[assignment]
        nom = nominal
        n, m, p, N = nom.n, nom.m, nom.p, pr.horizon_steps
        self.n, self.m, self.p, self.N = n, m, p, N
        self.u_min = np.asarray(nom.u_min if pr.u_min is None else pr.u_min, dtype=float).copy()
        self.u_max = np.asarray(nom.u_max if pr.u_max is None else pr.u_max, dtype=float).copy()
        if np.any(self.u_min >= self.u_max):
            raise ControllerError(f"impc: u_min {self.u_min} must be < u_max {self.u_max}")
        self.qp = condense(
            nom.G, nom.H, nom.C, N, np.asarray(pr.q_weights), np.asarray(pr.r_weights),
            self.u_min, self.u_max,
        )  # fmt: skip
        qp = self.qp
        # Variables of one input (its N predicted values) always stay in one block.
        channels = [np.arange(i, N * m, m) for i in range(m)]
        if pr.split_qp:
            blocks = independent_blocks(qp.H, channels)
        else:
            blocks = [np.arange(N * m)]
        # Permute U so that every block is contiguous and, inside it, input-major:
        # [u_i,0 … u_i,N−1 for each input i of the block].
        order: list[np.ndarray] = []
        block_inputs: list[list[int]] = []
        for b in blocks:
            ins = sorted({int(i) % m for i in b})
            block_inputs.append(ins)
            order.extend(channels[i] for i in ins)
        perm = np.concatenate(order)
        self._perm = perm
        self._first = np.array([int(np.flatnonzero(perm == i)[0]) for i in range(m)])
        self.blocks = [np.sort(b) for b in blocks]
        self._K = np.ascontiguousarray(qp.K_theta[perm])
        self._U = np.zeros(N * m)  # the plan, permuted order
        self._U_prev = np.zeros(N * m)
        lb, ub = qp.lb[perm], qp.ub[perm]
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
        self._blocks: list[_Block] = []
        start = 0
        for ins in block_inputs:
            stop = start + N * len(ins)
            sl = slice(start, stop)
            idx = perm[sl]
            solver = make_qp(pr.solver, qp.H[np.ix_(idx, idx)], lb[sl], ub[sl], **opts)
            runs = [(k * N, (k + 1) * N) for k in range(len(ins))]
            self._blocks.append(
                _Block(
                    sl,
                    self._K[sl],
                    self._U[sl],
                    self._U_prev[sl],
                    lb[sl].copy(),
                    ub[sl].copy(),
                    solver,
                    runs,
                )
            )
            start = stop
        # One bound for every input of every block: the shortcut test can run on all of U.
        self._all_uniform = all(
            b.uniform and b.lo == self._blocks[0].lo and b.hi == self._blocks[0].hi
            for b in self._blocks
        )
        self._lo, self._hi = self._blocks[0].lo, self._blocks[0].hi
        # (input, position of its first move in the permuted plan, lower, upper bound [N]).
        self._first_move = [
            (i, int(self._first[i]), float(self.u_min[i]), float(self.u_max[i])) for i in range(m)
        ]
        self._shortcut = pr.unconstrained_shortcut
        self._shift = pr.fallback == "shift"
        self._guess = pr.cold_start_guess and pr.solver == "daqp"
        self.observer = None
        self._current = pr.observer_form == "current"
        if pr.state_source == "observer":
            from controllers.eso import ESO  # only needed for this option

            self.observer = ESO.from_nominal(
                nom, design=pr.observer, bandwidth_rad_s=pr.observer_bandwidth_rad_s,
                form=pr.observer_form,
            )  # fmt: skip
        # Per-step buffers: θ = [r | Δx | y | u_prev] and its views.
        self._theta = np.zeros(2 * p + n + m)
        self._th_r = self._theta[:p]
        self._th_dx = self._theta[p : p + n]
        self._th_y = self._theta[p + n : 2 * p + n]
        self._th_u = self._theta[2 * p + n :]
        self._x = np.zeros(n)
        self._x_prev = np.zeros(n)
        self._u = np.zeros(m)
        self._C = np.ascontiguousarray(nom.C)
        self._telemetry: dict[str, float] = dict.fromkeys(TELEMETRY_KEYS, 0.0)
        self.fallbacks = 0
        self.reset()

    # ------------------------------------------------------------------ protocol
    def reset(self, y0: np.ndarray | None = None) -> None:
        """Start again: u_{k−1} = 0, no previous state (Δx = 0 on the next step), no plan.

        Args:
            y0: the first measurement (x1, x2, x3, x4, F1, F2); used only to initialise the
                observer (x̂ = (y0_1, y0_2, 0, 0), d̂ = 0) when ``state_source="observer"``.
        """
        self._u[:] = 0.0
        self._x_prev[:] = 0.0
        self._U[:] = 0.0
        self._U_prev[:] = 0.0
        self._have_prev = False
        self._have_plan = False
        self.fallbacks = 0
        for blk in self._blocks:
            blk.warm = False
            blk.state = _SHORTCUT
        self._status = QPStatus.NOT_SOLVED
        self._iterations = 0
        self._rejected = False
        if self.observer is not None:
            x0 = np.zeros(self.n)
            if y0 is not None:
                x0 = np.linalg.lstsq(self._C, np.asarray(y0, dtype=float)[: self.p], rcond=None)[0]
            self.observer.reset(x0, np.zeros(self.observer.nd))

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u_k (u1, u2) [N], within the bounds, for measurement y and reference r.

        Args:
            t: time [s] (unused: the law is time-invariant).
            y: measurement (x1, x2 [rad], x3, x4 [rad/s], F1, F2 [N]).
            r: reference for (x1, x2) [rad], held constant over the horizon.

        A non-finite measurement or reference is rejected: u_{k−1} is held, the step counts
        as a fallback with status FAILED, and neither the previous state nor the observer is
        updated with it.
        """
        obs = self.observer
        y_ang = y[: self.p]
        theta = self._theta
        self._th_r[:] = r
        x = self._x  # this step's state; becomes _x_prev at the end (the buffers swap)
        if obs is None:
            x[:] = y[: self.n]
        else:
            # The observer must not see bad data: test y and r before it does. A sum of
            # squares is non-finite when any entry is NaN or inf.
            if not math.isfinite(y_ang @ y_ang + self._th_r @ self._th_r):
                return self._reject()
            if self._current:
                obs.correct(y_ang)
            np.copyto(x, obs.x_hat)
        if self._have_prev:
            np.subtract(x, self._x_prev, out=self._th_dx)
        else:
            if not math.isfinite(x @ x):  # the first step: Δx = 0 would hide a bad x
                return self._reject()
            self._th_dx[:] = 0.0
        self._th_y[:] = y_ang
        np.copyto(self._th_u, self._u)
        # θ holds r, Δx and y: one dot product tests all the step's data for NaN and inf.
        if not math.isfinite(theta @ theta):
            return self._reject()
        self._have_prev = True
        self._x, self._x_prev = self._x_prev, x
        U = self._U
        np.dot(self._K, theta, out=U)  # the unconstrained optimum, all blocks
        status = QPStatus.UNCONSTRAINED
        iterations = 0
        failed = False
        # With one bound for all of U, one test covers every block in the common case where
        # all unconstrained optima are feasible; else each block is tested on its own.
        all_in = (
            self._shortcut
            and self._all_uniform
            and U[U.argmax()] <= self._hi
            and U[U.argmin()] >= self._lo
        )
        for blk in self._blocks:
            if self._shortcut and (all_in or blk.feasible()):
                blk.warm = False
                blk.state = _SHORTCUT
                continue
            guess = None if blk.warm or not self._guess else blk.guess_active()
            # blk.U holds this block's unconstrained optimum U* = K θ: the solver takes the
            # linear term in that form (DAQP's fastest), so F θ is never formed.
            res = blk.solver.solve_from_unconstrained(blk.U, active=guess)
            iterations += res.iterations
            if res.status > 0:
                blk.warm = True
                blk.state = _SOLVED
                np.copyto(blk.U, res.z)
                if status is QPStatus.UNCONSTRAINED:
                    status = QPStatus.OPTIMAL
            else:
                blk.warm = False
                blk.state = _FALLBACK
                failed = True
                if status > 0:
                    status = res.status
                self._fall_back(blk)
        if failed:
            self.fallbacks += 1
        u = self._u
        # The first move, clipped to the bounds: scalar Python for m = 2 costs a fraction of
        # np.take + np.minimum + np.maximum on 2-vectors.
        for i, j, lo, hi in self._first_move:
            v = U[j]
            u[i] = lo if v < lo else (hi if v > hi else v)
        if self._shift:
            np.copyto(self._U_prev, U)
        self._have_plan = True
        if obs is not None:
            if self._current:
                obs.predict(u)
            else:
                obs.update(y_ang, u)
        # Telemetry is assembled in telemetry(), after the input is out: logging is not on
        # the control deadline.
        self._status = status
        self._iterations = iterations
        self._rejected = False
        return u.copy()

    def _reject(self) -> np.ndarray:
        """Hold u_{k−1} for a step whose data are not finite; record it as a fallback."""
        self.fallbacks += 1
        self._status = QPStatus.FAILED
        self._iterations = 0
        self._rejected = True
        return self._u.copy()

    def _fall_back(self, blk: _Block) -> None:
        """Replace a failed block's plan."""
        if self._shift and self._have_plan:
            # The previous plan, one step on: u_{j} ← u_{j+1}, the last value held.
            for a, b in blk.runs:
                blk.U[a : b - 1] = blk.U_prev[a + 1 : b]
                blk.U[b - 1] = blk.U_prev[b - 1]
        else:
            # blk.U holds the unconstrained optimum K θ: clip it to the bounds.
            np.clip(blk.U, blk.lb, blk.ub, out=blk.U)

    def _active_bounds(self) -> int:
        """Return the number of bounds active in the last applied plan.

        Solved blocks count by their solver's tolerance, fallback plans exactly; shortcut
        blocks have none.
        """
        n = 0
        for blk in self._blocks:
            if blk.state == _SOLVED:
                n += blk.solver.result.n_active
            elif blk.state == _FALLBACK:
                n += int(np.count_nonzero((blk.U <= blk.lb) | (blk.U >= blk.ub)))
        return n

    def telemetry(self) -> Mapping[str, float]:
        """Return the last step's signals: the same dict each call, refreshed in place.

        Keys (:data:`TELEMETRY_KEYS`):

        * ``x_hat/x1..x4``: the state x_k the step used (measured or estimated)
          [rad, rad, rad/s, rad/s];
        * ``solver/status``: a :class:`controllers.qp.QPStatus` code for the step:
          2 UNCONSTRAINED (no solver call), 1 OPTIMAL (every solved block optimal), negative:
          the failure of the first failed block;
        * ``solver/iterations``: solver iterations this step, summed over blocks;
        * ``solver/fallbacks``: steps since ``reset`` in which a solve failed and the fallback
          was applied (cumulative);
        * ``solver/active_bounds``: bounds active in the applied plan (solved and fallback
          blocks; shortcut blocks have none);
        * ``solver/used_shortcut``: 1 when no solver was called this step, else 0.
        """
        tel = self._telemetry
        if self._rejected:
            for i in range(1, 5):
                tel[f"x_hat/x{i}"] = math.nan
            active = 0
        else:
            x1, x2, x3, x4 = self._x_prev.tolist()  # the state the last step used
            tel["x_hat/x1"] = x1
            tel["x_hat/x2"] = x2
            tel["x_hat/x3"] = x3
            tel["x_hat/x4"] = x4
            active = self._active_bounds()
        status = self._status
        tel["solver/status"] = float(int(status))
        tel["solver/iterations"] = float(self._iterations)
        tel["solver/fallbacks"] = float(self.fallbacks)
        tel["solver/active_bounds"] = float(active)
        tel["solver/used_shortcut"] = 1.0 if status is QPStatus.UNCONSTRAINED else 0.0
        return tel

    # ------------------------------------------------------------------ inspection
    @property
    def plan(self) -> np.ndarray:
        """The last planned inputs (u_k … u_{k+N−1}), shape (N, m) [N], a copy."""
        U = np.empty(self.N * self.m)
        U[self._perm] = self._U
        return U.reshape(self.N, self.m)

    @property
    def theta(self) -> np.ndarray:
        """The last θ = [r; Δx_k; y_k; u_{k−1}] the QP was built from, a copy."""
        return self._theta.copy()


def params_markdown() -> str:
    """Return the parameter table of :class:`IMPC` as Markdown (for ``docs/impc.md``)."""
    from controllers.base import describe_params
    from trms_sim.docgen import markdown_table

    rows = [
        (f"`{name}`", f"`{default}`", desc.replace("|", "\\|"))
        for name, default, desc in describe_params(IMPC)
    ]
    return markdown_table(["parameter", "default", "meaning"], rows)


if __name__ == "__main__":
    from pathlib import Path

    from trms_sim.docgen import replace_block

    replace_block(
        Path(__file__).resolve().parent.parent / "docs" / "impc.md",
        "impc-params",
        params_markdown(),
        "python -m controllers.impc",
    )

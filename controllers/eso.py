"""The extended-state observer (ESO / disturbance observer) of the paper's section 3.1.

The observer estimates the augmented state z = [x; d] of the disturbance model
(Maeder, Borrelli, Morari 2009)::

    x_{k+1} = G x_k + H u_k + B_dd d_k,    d_{k+1} = d_k,    y_k = C x_k,

from the angle measurements y = (x1, x2) [rad]. In the augmented notation
A_a = [[G, B_dd], [0, I]], B_a = [H; 0], C_a = [C, 0], and L = [L_x; L_d].

Two forms share the same prior recursion and differ only in which estimate the control law
at instant k gets (see docs/dob_mpc.md, "Timing"):

* ``"predictor"`` (the paper's form, default)::

      x̂_{k+1} = G x̂_k + H u_k + B_dd d̂_k + L_x (y_k − C x̂_k)
      d̂_{k+1} = d̂_k + L_d (y_k − C x̂_k)

  The control law at instant k uses x̂_{k|k−1}, d̂_{k|k−1}: built from y_0 … y_{k−1}, it has
  not seen y_k yet. After the law has produced u_k, :meth:`ESO.update` (y_k, u_k) gives the
  estimate for instant k + 1.

* ``"current"`` (the "current estimator" / filter form): :meth:`ESO.correct` (y_k) first
  gives the posterior ẑ_{k|k} = ẑ_{k|k−1} + M (y_k − C x̂_{k|k−1}), which the control law at
  instant k uses; then :meth:`ESO.predict` (u_k) gives ẑ_{k+1|k} = A_a ẑ_{k|k} + B_a u_k.
  With M = A_a⁻¹ L the priors are exactly those of the predictor form, so both forms have the
  same error-dynamics eigenvalues (those of A_a − L C_a).

Gains, both as public functions: :func:`bandwidth_gain` (every observer pole at
exp(−w_o Ts), per axis, by Ackermann's formula) and :func:`kalman_gain` (steady-state
Kalman gain from the DARE). The ESO checks at construction that the augmented pair is
detectable and that its error dynamics are stable, and raises
:class:`trms_sim.controller.ControllerError` otherwise.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from trms_sim.controller import ControllerError, NominalModel

__all__ = [
    "ObserverForm",
    "augment",
    "check_detectable",
    "ackermann_observer_gain",
    "decoupled_axes",
    "bandwidth_gain",
    "KalmanGain",
    "kalman_gain",
    "EstimateViews",
    "ESO",
]

ObserverForm = Literal["predictor", "current"]
"""Which estimate the control law uses: the prior x̂_{k|k−1} or the posterior x̂_{k|k}."""

_FORMS = ("predictor", "current")


def augment(
    G: np.ndarray, H: np.ndarray, C: np.ndarray, B_dd: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the augmented (A_a, B_a, C_a) of the model with a constant disturbance.

    A_a = [[G, B_dd], [0, I]], B_a = [H; 0], C_a = [C, 0] on z = [x; d].

    Args:
        G: state matrix, n×n.
        H: input matrix, n×m.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d (for the TRMS, B_d·Ts [s]).
    """
    G, H, C, B_dd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (G, H, C, B_dd))
    n, nd = B_dd.shape
    if G.shape != (n, n) or H.shape[0] != n or C.shape[1] != n:
        raise ControllerError(
            f"inconsistent shapes: G {G.shape}, H {H.shape}, C {C.shape}, B_dd {B_dd.shape}"
        )
    A_a = np.block([[G, B_dd], [np.zeros((nd, n)), np.eye(nd)]])
    B_a = np.vstack([H, np.zeros((nd, H.shape[1]))])
    C_a = np.hstack([C, np.zeros((C.shape[0], nd))])
    return A_a, B_a, C_a


def check_detectable(G: np.ndarray, C: np.ndarray, B_dd: np.ndarray, tol: float = 1e-9) -> None:
    """Raise ControllerError unless the augmented pair (A_a, C_a) is detectable.

    Two conditions (Maeder, Borrelli, Morari 2009, Prop. 1):

    * rank [[G − I, B_dd], [C, 0]] = n + n_d (the disturbance is distinguishable from the
      state at steady state; it needs n_d ≤ p);
    * (G, C) detectable, checked by the PBH test on every eigenvalue |λ| ≥ 1 of the
      augmented A_a (which also re-covers the λ = 1 modes of the disturbance).

    Args:
        G: state matrix, n×n.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d.
        tol: relative rank tolerance on singular values.
    """
    G, C, B_dd = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (G, C, B_dd))
    n, nd = B_dd.shape
    p = C.shape[0]
    M = np.block([[G - np.eye(n), B_dd], [C, np.zeros((p, nd))]])
    sv = np.linalg.svd(M, compute_uv=False)
    rank = int(np.sum(sv > tol * max(sv.max(initial=0.0), 1.0)))
    if rank != n + nd:
        raise ControllerError(
            "disturbance model not detectable: rank [[G-I, B_dd], [C, 0]] = "
            f"{rank} < n + n_d = {n + nd} (n_d = {nd} disturbances, p = {p} outputs; "
            "offset-free estimation needs n_d <= p and no disturbance indistinguishable "
            "from a steady state)"
        )
    A_a, _, C_a = augment(G, np.zeros((n, 1)), C, B_dd)
    na = n + nd
    for lam in np.linalg.eigvals(A_a):
        if abs(lam) < 1.0 - 1e-12:
            continue
        pbh = np.vstack([lam * np.eye(na) - A_a, C_a.astype(complex)])
        s = np.linalg.svd(pbh, compute_uv=False)
        if s.min() <= tol * max(s.max(), 1.0):
            raise ControllerError(
                f"augmented pair (A_a, C_a) not detectable: mode λ = {lam:.6g} "
                "(|λ| >= 1) is unobservable from y (PBH test)"
            )


def ackermann_observer_gain(A: np.ndarray, c: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """Return l (q×1) such that A − l c has the given eigenvalues, by Ackermann's formula.

    l = φ(A) O⁻¹ e_q, with O = [c; c A; …; c A^{q−1}] and φ the monic polynomial with roots
    ``poles``. Unlike ``scipy.signal.place_poles`` it accepts repeated poles (one output).

    Args:
        A: q×q state matrix of one single-output axis.
        c: 1×q output row.
        poles: q desired eigenvalues (real, or in conjugate pairs).

    Raises:
        ControllerError: if (A, c) is not observable.
    """
    A = np.asarray(A, dtype=float)
    c = np.asarray(c, dtype=float).reshape(1, -1)
    q = A.shape[0]
    O = np.vstack([c @ np.linalg.matrix_power(A, i) for i in range(q)])
    sv = np.linalg.svd(O, compute_uv=False)
    if sv.min() <= 1e-14 * sv.max():
        raise ControllerError(
            f"axis not observable from its output: observability matrix singular values {sv}"
        )
    coeffs = np.real(np.poly(np.asarray(poles)))  # monic, highest power first
    phi = np.zeros((q, q))
    Ai = np.eye(q)
    for a in coeffs[::-1]:  # Horner-free sum Σ a_i A^i: q ≤ 3 here, accuracy is ample.
        phi += a * Ai
        Ai = Ai @ A
    e = np.zeros((q, 1))
    e[-1, 0] = 1.0
    return phi @ np.linalg.solve(O, e)


def decoupled_axes(A_a: np.ndarray, C_a: np.ndarray) -> list[tuple[list[int], int]]:
    """Split the augmented model into decoupled axes: (state indices, output index) each.

    Two states belong to one axis when A_a couples them; an output belongs to the axis of the
    states it reads. For the TRMS this gives (x1, x3, d1) ↔ y1 and (x2, x4, d2) ↔ y2.

    Raises:
        ControllerError: if some axis has no output or more than one.
    """
    adj = (np.abs(A_a) + np.abs(A_a.T)) > 0
    n_comp, label = connected_components(sp.csr_array(adj), directed=False)
    axes = []
    # Components in the order of their first state, as in the state vector.
    firsts = sorted(range(n_comp), key=lambda k: int(np.flatnonzero(label == k)[0]))
    for k in firsts:
        idx = [int(i) for i in np.flatnonzero(label == k)]
        outs = [o for o in range(C_a.shape[0]) if np.any(C_a[o, idx] != 0)]
        if len(outs) != 1 or np.any(np.delete(C_a[outs[0]], idx) != 0):
            raise ControllerError(
                f"bandwidth design needs one output per decoupled axis; axis with states "
                f"{idx} is read by outputs {outs} (use observer='kalman' instead)"
            )
        axes.append((idx, outs[0]))
    return axes


def bandwidth_gain(
    G: np.ndarray, C: np.ndarray, B_dd: np.ndarray, Ts: float, bandwidth_rad_s: float
) -> np.ndarray:
    """Return the predictor gain L = [L_x; L_d] with every observer pole at exp(−w_o Ts).

    The augmented model is split into decoupled single-output axes (:func:`decoupled_axes`);
    on each, Ackermann's formula places the repeated pole exactly (scipy's place_poles
    refuses a pole multiplicity above rank C). The characteristic polynomial of every axis is
    then checked against (z − exp(−w_o Ts))^q.

    Args:
        G: state matrix, n×n.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d.
        Ts: sampling time [s].
        bandwidth_rad_s: observer bandwidth w_o [rad/s]; > 0.

    Returns:
        L, shape (n + n_d, p).

    Raises:
        ControllerError: bad bandwidth, coupled axes, an unobservable axis, or a failed check.
    """
    if not (np.isfinite(bandwidth_rad_s) and bandwidth_rad_s > 0 and Ts > 0):
        raise ControllerError(
            f"observer bandwidth must be > 0 rad/s and Ts > 0 s, got {bandwidth_rad_s}, {Ts}"
        )
    n = np.asarray(G).shape[0]
    A_a, _, C_a = augment(G, np.zeros((n, 1)), C, B_dd)
    pole = float(np.exp(-bandwidth_rad_s * Ts))
    L = np.zeros((A_a.shape[0], C_a.shape[0]))
    for idx, o in decoupled_axes(A_a, C_a):
        Ai = A_a[np.ix_(idx, idx)]
        ci = C_a[o, idx]
        li = ackermann_observer_gain(Ai, ci, np.full(len(idx), pole))
        L[idx, o] = li[:, 0]
        got = np.poly(Ai - li @ ci.reshape(1, -1))
        want = np.poly(np.full(len(idx), pole))
        if not np.allclose(got, want, rtol=0.0, atol=1e-9):
            raise ControllerError(
                f"pole placement failed on axis {idx}: characteristic polynomial {got} "
                f"instead of {want}"
            )
    return L


class KalmanGain(NamedTuple):
    """A steady-state Kalman design on the augmented model.

    Attributes:
        L: predictor gain [L_x; L_d] = A_a M, (n+n_d)×p.
        M: filter (measurement-update) gain, P Cᵀ (C P Cᵀ + R)⁻¹, (n+n_d)×p.
        P_prior: steady-state prior error covariance (the DARE solution).
        P_post: steady-state posterior error covariance, (I − M C_a) P_prior.
    """

    L: np.ndarray
    M: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray


def kalman_gain(
    G: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    state_noise_std: np.ndarray | tuple[float, ...],
    disturbance_noise_std: np.ndarray | tuple[float, ...],
    measurement_noise_std: np.ndarray | tuple[float, ...],
) -> KalmanGain:
    """Return the steady-state Kalman gain of the augmented model, from the DARE.

    The model is z_{k+1} = A_a z_k + B_a u_k + w_k, y_k = C_a z_k + v_k with
    cov w = diag(state_noise_std², disturbance_noise_std²) and cov v = diag(measurement_noise_std²),
    all per sample. The disturbance noise makes d a random walk; its ratio to the measurement
    noise sets how fast d̂ follows d.

    Args:
        G: state matrix, n×n.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d.
        state_noise_std: per-sample process noise std on each state (n values) [state units].
        disturbance_noise_std: per-sample random-walk increment std of d (n_d values) [d units].
        measurement_noise_std: measurement noise std (p values) [output units]; > 0.

    Raises:
        ControllerError: on bad noise values or when the DARE has no stabilising solution.
    """
    n = np.asarray(G).shape[0]
    A_a, _, C_a = augment(G, np.zeros((n, 1)), C, B_dd)
    nd = A_a.shape[0] - n
    qx = np.broadcast_to(np.asarray(state_noise_std, dtype=float), (n,))
    qd = np.broadcast_to(np.asarray(disturbance_noise_std, dtype=float), (nd,))
    rv = np.broadcast_to(np.asarray(measurement_noise_std, dtype=float), (C_a.shape[0],))
    if np.any(qx < 0) or np.any(qd < 0) or np.any(rv <= 0):
        raise ControllerError(
            "Kalman noise: state/disturbance std must be >= 0 and measurement std > 0"
        )
    Qn = np.diag(np.concatenate([qx, qd]) ** 2)
    Rn = np.diag(rv**2)
    try:
        P = sla.solve_discrete_are(A_a.T, C_a.T, Qn, Rn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ControllerError(
            f"Kalman design: the DARE has no stabilising solution ({exc})"
        ) from exc
    P = 0.5 * (P + P.T)
    S = C_a @ P @ C_a.T + Rn
    M = np.linalg.solve(S, C_a @ P).T  # P C'S⁻¹, S symmetric
    P_post = (np.eye(A_a.shape[0]) - M @ C_a) @ P
    return KalmanGain(L=A_a @ M, M=M, P_prior=P, P_post=0.5 * (P_post + P_post.T))


class EstimateViews:
    """The latest estimate's views of an observer on z = [x; d] (``_latest``, ``n`` states)."""

    n: int
    _latest: np.ndarray

    @property
    def z_hat(self) -> np.ndarray:
        """The latest augmented estimate [x̂; d̂] (a view; see the observer's docstring)."""
        return self._latest

    @property
    def x_hat(self) -> np.ndarray:
        """The latest state estimate x̂ (x1, x2 [rad], x3, x4 [rad/s][, ω1, ω2]), a view."""
        return self._latest[: self.n]

    @property
    def d_hat(self) -> np.ndarray:
        """The latest lumped-disturbance estimate d̂ (d1, d2) [rad/s²], a view."""
        return self._latest[self.n :]


class ESO(EstimateViews):
    """Extended-state observer on z = [x; d] with d_{k+1} = d_k (paper section 3.1).

    One observer step is one fused matrix-vector product on a preallocated stacked buffer
    ``buffer`` = [ẑ_{k|k−1} | u_k | y_k | aux]; its result is ``[ẑ_{k+1|k} | innovation |
    ŷ_k | ẑ_{k|k}]``. ``aux`` (``n_aux`` slots, ignored by the observer) lets a caller fold its
    own product onto the same vector (the DOB-MPC puts r there). ``fused_matrix`` is that
    product's matrix and ``fused_output`` its result; ``z_next`` = ẑ_{k+1|k} is its first block.

    Attributes (arrays are views, updated in place):
        A_a, B_a, C_a: augmented model matrices.
        L, L_x, L_d: predictor gain [L_x; L_d] and its blocks.
        M: filter gain A_a⁻¹ L (None if A_a is singular; then only the predictor form works).
        error_matrix: the error dynamics A_a − L C_a; ``error_eigenvalues`` its eigenvalues,
            ``spectral_radius`` the largest modulus.
        form: ``"predictor"`` or ``"current"``.
        x_hat, d_hat, z_hat: the latest estimate: after :meth:`correct`, the posterior
            ẑ_{k|k}; after :meth:`predict` or :meth:`update`, the prior ẑ_{k+1|k}.
        z_prior, x_prior, d_prior: the prior ẑ_{k|k−1} at the instant of the last measurement.
        z_post, x_post, d_post: the posterior ẑ_{k|k} = ẑ_{k|k−1} + M (y_k − ŷ_k).
        y_hat: ŷ_k = C x̂_{k|k−1}, the predicted output of the last measurement [rad].
        innovation: y_k − ŷ_k [rad].

    Args:
        G: state matrix, n×n.
        H: input matrix, n×m.
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d (for the TRMS, B_d·Ts [s]).
        L: predictor gain [L_x; L_d], (n + n_d)×p.
        form: ``"predictor"`` (default, the paper's) or ``"current"``.
        n_aux: number of spare slots at the end of ``buffer``.

    Raises:
        ControllerError: if the augmented pair is not detectable, the error dynamics are not
            stable (spectral radius >= 1), or shapes mismatch.
    """

    def __init__(
        self,
        G: np.ndarray,
        H: np.ndarray,
        C: np.ndarray,
        B_dd: np.ndarray,
        L: np.ndarray,
        *,
        form: ObserverForm = "predictor",
        n_aux: int = 0,
    ) -> None:
        if form not in _FORMS:
            raise ControllerError(f"observer form {form!r} unknown; valid: {', '.join(_FORMS)}")
        self.A_a, self.B_a, self.C_a = augment(G, H, C, B_dd)
        self.n = np.asarray(G).shape[0]
        self.nd = self.A_a.shape[0] - self.n
        self.m = self.B_a.shape[1]
        self.p = self.C_a.shape[0]
        L = np.asarray(L, dtype=float)
        nz = self.n + self.nd
        if L.size != nz * self.p:
            raise ControllerError(
                f"observer gain L must have shape ({nz}, {self.p}), got {L.shape}"
            )
        check_detectable(G, C, B_dd)
        self.form: ObserverForm = form
        self._set_gain(L.reshape(nz, self.p).copy())
        if form == "current" and self.M is None:
            raise ControllerError("current form needs an invertible A_a (M = A_a^-1 L)")
        self._lay_out_buffer(int(n_aux))
        self._latest = self._next
        self._corrected = False
        # No law until fuse_law() is called: a zero gain and no bounds.
        m = self.m
        self.fuse_law(np.zeros((m, nz)), np.zeros((m, self.n_aux)), np.full(m, -np.inf),
                      np.full(m, np.inf))  # fmt: skip
        self.reset()

    def _set_gain(self, L: np.ndarray) -> None:
        """Set L and its blocks, the error dynamics and the filter gain M; refuse unstable ones."""
        self.L = L
        self.L_x = self.L[: self.n]
        self.L_d = self.L[self.n :]
        self.error_matrix = self.A_a - self.L @ self.C_a
        self.error_eigenvalues = np.linalg.eigvals(self.error_matrix)
        self.spectral_radius = float(np.max(np.abs(self.error_eigenvalues)))
        if not self.spectral_radius < 1.0:
            raise ControllerError(
                f"observer error dynamics unstable: spectral radius of A_a - L C_a is "
                f"{self.spectral_radius:.6g} (must be < 1); check the gain L"
            )
        self.M: np.ndarray | None
        try:
            self.M = np.linalg.solve(self.A_a, self.L)
        except np.linalg.LinAlgError:
            self.M = None

    def _lay_out_buffer(self, n_aux: int) -> None:
        """Lay out the stacked buffer [ẑ | u | y | aux], the fused product and their views."""
        nz, m, p = self.n + self.nd, self.m, self.p
        self.n_aux = n_aux
        self.slice_z = slice(0, nz)
        self.slice_u = slice(nz, nz + m)
        self.slice_y = slice(nz + m, nz + m + p)
        self.slice_aux = slice(nz + m + p, nz + m + p + self.n_aux)
        nw = nz + m + p + self.n_aux
        # posterior_map: ẑ_{k|k} = posterior_map @ buffer (after load(y_k)).
        post = np.full((nz, nw), np.nan)
        if self.M is not None:
            post[:] = 0.0
            post[:, self.slice_z] = np.eye(nz) - self.M @ self.C_a
            post[:, self.slice_y] = self.M
        prior = np.zeros((nz, nw))
        prior[:, self.slice_z] = np.eye(nz)
        self.posterior_map = post
        self.prior_map = prior
        big = np.zeros((2 * nz + 2 * p, nw))
        big[:nz, self.slice_z] = self.error_matrix  # ẑ⁺ = (A_a − L C_a) ẑ + B_a u + L y
        big[:nz, self.slice_u] = self.B_a
        big[:nz, self.slice_y] = self.L
        big[nz : nz + p, self.slice_z] = -self.C_a  # innovation = y − C_a ẑ
        big[nz : nz + p, self.slice_y] = np.eye(p)
        big[nz + p : nz + 2 * p, self.slice_z] = self.C_a  # ŷ = C_a ẑ
        big[nz + 2 * p :] = post
        self.fused_matrix = np.ascontiguousarray(big)
        self._fused_dot = self.fused_matrix.dot
        self.buffer = np.zeros(nw)
        self._out = np.zeros(2 * nz + 2 * p)
        self._next = self._out[:nz]
        self.fused_output = self._out
        self.z_next = self._next
        self.innovation = self._out[nz : nz + p]
        self.y_hat = self._out[nz + p : nz + 2 * p]
        self.z_post = self._out[nz + 2 * p :]
        self.x_post = self.z_post[: self.n]
        self.d_post = self.z_post[self.n :]
        self.z_prior = self.buffer[:nz]
        self.x_prior = self.z_prior[: self.n]
        self.d_prior = self.z_prior[self.n :]

    @classmethod
    def from_nominal(
        cls,
        nominal: NominalModel,
        *,
        design: Literal["bandwidth", "kalman"] = "bandwidth",
        bandwidth_rad_s: float = 40.0,
        state_noise_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0),
        disturbance_noise_std: tuple[float, ...] = (0.05, 0.05),
        measurement_noise_std: tuple[float, ...] = (1e-4, 1e-4),
        form: ObserverForm = "predictor",
        n_aux: int = 0,
    ) -> ESO:
        """Build an ESO on the nominal model's (G, H, C, B_dd) with one of the two gain designs.

        Args:
            nominal: the design model.
            design: ``"bandwidth"`` (:func:`bandwidth_gain`) or ``"kalman"`` (:func:`kalman_gain`).
            bandwidth_rad_s: w_o for the bandwidth design [rad/s].
            state_noise_std: Kalman per-sample process noise std (x1, x2 [rad], x3, x4 [rad/s]).
            disturbance_noise_std: Kalman per-sample increment std of (d1, d2) [rad/s²].
            measurement_noise_std: Kalman angle-noise std (x1, x2) [rad].
            form: ``"predictor"`` or ``"current"``.
            n_aux: spare slots in ``buffer`` for the caller.
        """
        G, H, C, B_dd = nominal.G, nominal.H, nominal.C, nominal.B_dd
        # Detectability first, so a bad model gets that reason and not a gain-design failure.
        check_detectable(G, C, B_dd)
        if design == "bandwidth":
            L = bandwidth_gain(G, C, B_dd, nominal.Ts, bandwidth_rad_s)
        elif design == "kalman":
            L = kalman_gain(
                G, C, B_dd, state_noise_std, disturbance_noise_std, measurement_noise_std
            ).L
        else:
            raise ControllerError(f"observer design {design!r} unknown; valid: bandwidth, kalman")
        return cls(G, H, C, B_dd, L, form=form, n_aux=n_aux)

    # ------------------------------------------------------------------ state
    @property
    def estimate_map(self) -> np.ndarray:
        """E with (estimate the control law uses at instant k) = E @ ``buffer`` after ``load``.

        Predictor form: the prior, E = [I 0 0 0]. Current form: the posterior,
        E = [I − M C_a, 0, M, 0]. Lets a caller fold its law onto ``buffer``.
        """
        return self.prior_map if self.form == "predictor" else self.posterior_map

    def reset(self, x0: np.ndarray | None = None, d0: np.ndarray | None = None) -> None:
        """Set the estimate to (x0, d0) (zeros by default) as the prior x̂_{0|−1}, d̂_{0|−1}."""
        self.buffer[:] = 0.0
        self._out[:] = 0.0
        self._next[: self.n] = 0.0 if x0 is None else np.asarray(x0, dtype=float)
        self._next[self.n :] = 0.0 if d0 is None else np.asarray(d0, dtype=float)
        self.z_prior[:] = self._next
        self.y_hat[:] = self.C_a @ self._next
        # Without a filter gain there is no posterior; NaN says so rather than a stale value.
        self.z_post[:] = self._next if self.M is not None else np.nan
        self._latest = self._next
        self._corrected = False

    # ------------------------------------------------------------------ fused law
    def fuse_law(
        self,
        K_z: np.ndarray,
        K_aux: np.ndarray,
        u_min: np.ndarray,
        u_max: np.ndarray,
    ) -> np.ndarray:
        """Fold a saturated linear law onto the observer step; return its matrix.

        The law is u_k = sat(K_z ẑ_k + K_aux a_k, u_min, u_max), with ẑ_k the estimate the
        law should use at instant k (the prior in the predictor form, the posterior in the
        current form) and a_k the ``n_aux`` auxiliary values (e.g. the reference). Both
        estimates are linear in ``buffer`` after :meth:`load`, so the whole law is one
        product ``law_matrix @ buffer``; :meth:`control` then runs law and observer step in
        two products on the one buffer, with no copy of the estimate.

        Args:
            K_z: m×(n + n_d) gain on the estimate [N per state unit].
            K_aux: m×n_aux gain on the auxiliary values.
            u_min: lower input bounds, length m [N].
            u_max: upper input bounds, length m [N].

        Returns:
            ``law_matrix``, m×len(buffer).
        """
        K_z = np.atleast_2d(np.asarray(K_z, dtype=float))
        K_aux = np.atleast_2d(np.asarray(K_aux, dtype=float))
        nz = self.n + self.nd
        if K_z.shape != (self.m, nz) or K_aux.shape != (self.m, self.n_aux):
            raise ControllerError(
                f"fused law: K_z must be ({self.m}, {nz}) and K_aux ({self.m}, {self.n_aux}), "
                f"got {K_z.shape} and {K_aux.shape}"
            )
        law = K_z @ self.estimate_map
        law[:, self.slice_aux] += K_aux
        self.law_matrix = np.ascontiguousarray(law)
        self._law_dot = self.law_matrix.dot
        self.u_min = np.asarray(u_min, dtype=float).copy()
        self.u_max = np.asarray(u_max, dtype=float).copy()
        self.u_unsat = np.zeros(self.m)
        lo = np.broadcast_to(self.u_min, (self.m,)).tolist()
        hi = np.broadcast_to(self.u_max, (self.m,)).tolist()
        self._bounds = tuple(zip(range(self.m), lo, hi, strict=True))
        self.u = self.buffer[self.slice_u]
        """The saturated u of the last :meth:`control`, a view of ``buffer`` (the input the
        observer is fed)."""
        self._aux = self.buffer[self.slice_aux]
        self._y = self.buffer[self.slice_y]
        self._z = self.buffer[self.slice_z]
        return self.law_matrix

    def control(self, y: np.ndarray, aux: np.ndarray) -> np.ndarray:
        """One instant of the fused law (see :meth:`fuse_law`): u_k, then ẑ_{k+1|k}.

        Loads the prior and y_k [rad] and ``aux`` into ``buffer``, forms
        ``u_unsat`` = law_matrix @ buffer, saturates it into the buffer's u slot, and runs the
        observer step with that saturated u (what the actuators got). Afterwards ``z_hat`` is
        ẑ_{k+1|k}; ``z_prior`` and ``z_post`` describe instant k, the one the law used.

        Args:
            y: the outputs, length p [rad] (only the first p entries are read).
            aux: the auxiliary values, length n_aux.

        Returns:
            ``u``, a view of the buffer: copy it to keep it.
        """
        w = self.buffer
        self._z[:] = self._next  # prior ẑ_{k|k-1} into the stacked buffer
        self._y[:] = y[: self.p]
        self._aux[:] = aux
        uu, u = self.u_unsat, self.u
        self._law_dot(w, out=uu)
        # Saturate straight into the buffer: the observer gets the input the actuators got.
        # Scalar Python for m = 2 costs a third of np.minimum + np.maximum on 2-vectors; a
        # NaN passes through both forms unchanged.
        v = uu.tolist()
        for i, lo, hi in self._bounds:
            x = v[i]
            u[i] = hi if x > hi else (lo if x < lo else x)
        self._fused_dot(w, out=self._out)
        self._latest = self._next
        self._corrected = False
        return u

    # ------------------------------------------------------------------ steps
    def load(self, y: np.ndarray) -> np.ndarray:
        """Start instant k: put the prior ẑ_{k|k−1} and y_k [rad] into ``buffer``; return it.

        Low-level half of :meth:`update` for callers that fold their law onto ``buffer``
        (the estimate the law should use is ``estimate_map @ buffer``); follow with
        :meth:`finish`.
        """
        w = self.buffer
        w[self.slice_z] = self._next
        w[self.slice_y] = y
        return w

    def finish(self, u_applied: np.ndarray) -> np.ndarray:
        """End instant k with the applied u_k [N]: one fused product; returns ẑ_{k+1|k}.

        Computes ẑ_{k+1|k} = (A_a − L C_a) ẑ_{k|k−1} + B_a u_k + L y_k (the paper's
        recursion), and the innovation, ŷ_k and ẑ_{k|k} of instant k.
        """
        self.buffer[self.slice_u] = u_applied
        self._fused_dot(self.buffer, out=self._out)
        self._latest = self._next
        self._corrected = False
        return self._next

    def update(self, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """One full observer step at instant k with y_k [rad] and the applied u_k [N].

        ẑ_{k+1} = A_a ẑ_k + B_a u_k + L (y_k − C_a ẑ_k), in either form (the forms share the
        prior recursion). Afterwards ``z_hat`` is ẑ_{k+1|k}, and ``innovation``, ``y_hat``,
        ``z_prior``, ``z_post`` describe instant k. Returns ``z_hat`` (a view).
        """
        self.load(y)
        return self.finish(u_applied)

    def correct(self, y: np.ndarray) -> np.ndarray:
        """Measurement update with y_k [rad]: ``z_hat`` becomes ẑ_{k|k}; returns it (a view).

        The current form's first half: the control law at instant k uses this estimate.
        Follow with :meth:`predict`.

        Raises:
            ControllerError: if A_a is singular (no filter gain M).
        """
        if self.M is None:
            raise ControllerError("correct() needs the filter gain M = A_a^-1 L (A_a singular)")
        self.load(y)
        # The u slot still holds u_{k-1}; only the ẑ⁺ rows depend on it, and predict()
        # recomputes them with u_k.
        self._fused_dot(self.buffer, out=self._out)
        self._latest = self.z_post
        self._corrected = True
        return self.z_post

    def predict(self, u_applied: np.ndarray) -> np.ndarray:
        """Time update with the u_k applied over [k, k+1) [N]: ẑ_{k+1|k}; returns ``z_hat``.

        Equals A_a ẑ_{k|k} + B_a u_k. Must follow :meth:`correct` at the same instant.
        """
        if not self._corrected:
            raise ControllerError("predict() must follow correct(y) at the same instant")
        return self.finish(u_applied)

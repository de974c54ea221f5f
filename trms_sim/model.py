"""The paper's analytic TRMS model, with the errata of docs/model.md resolved.

State x = (x1, x2, x3, x4) = (angle of the vertical-axis hinge, angle of the horizontal-axis
hinge, their rates) in rad and rad/s; input u = (u1, u2), the rotor thrusts in N.

Everything here is computed from a :class:`~trms_sim.params.TRMSParams`; no number is retyped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from trms_sim.params import TABLE1, TRMSParams
from trms_sim.symbols import DISTURBANCE_LABELS, INPUT_LABELS, OUTPUT_LABELS, STATE_LABELS

if TYPE_CHECKING:  # the core never imports python-control at run time (the control extra)
    import control

__all__ = [
    "STATE_LABELS",
    "INPUT_LABELS",
    "OUTPUT_LABELS",
    "DISTURBANCE_LABELS",
    "OPERATING_POINT",
    "mass_matrix",
    "f",
    "f_jacobian",
    "zoh",
    "lumped_disturbance",
    "NominalModel",
    "nominal_model",
]


OPERATING_POINT = np.array([np.pi / 2, np.pi / 16, 0.0, 0.0])
"""The paper's linearisation point x_d = (π/2, π/16, 0, 0)."""


def mass_matrix(q: np.ndarray, p: TRMSParams = TABLE1) -> np.ndarray:
    """Return M(q) = diag(M l_c² cos²(q2) + J, M l_c² + J) [kg·m²].

    Erratum resolved: the paper prints cos²(2 q2) in M(q) and cos(x2) in f; both are cos²(q2).
    """
    return np.diag([p.I1(q[1]), p.I2])


def f(x: np.ndarray, u: np.ndarray, p: TRMSParams = TABLE1) -> np.ndarray:
    """Return ẋ = f(x, u) of eq. (2), corrected, for the site-thrust rig.

    The u1 moment about the vertical hinge is (l_c + l_t) u1 cos(x2) because the thrust is a
    force fixed to the beam; the paper's B drops the cos(x2).

    Args:
        x: state (x1, x2, x3, x4) [rad, rad, rad/s, rad/s].
        u: thrusts (u1, u2) [N].
        p: physical parameters.

    Returns:
        ẋ, shape (4,) [rad/s, rad/s, rad/s², rad/s²].
    """
    _, x2, x3, x4 = x
    c, s = np.cos(x2), np.sin(x2)
    ml2 = p.M * p.l_c**2
    x3dot = (2.0 * ml2 * x3 * x4 * c * s - p.b1 * x3 + p.arm1 * c * u[0]) / p.I1(x2)
    x4dot = (-ml2 * x3**2 * c * s - p.M * p.g * p.l_c * c - p.b2 * x4 + p.arm2 * u[1]) / p.I2
    return np.array([x3, x4, x3dot, x4dot])


def f_jacobian(
    x: np.ndarray, u: np.ndarray, p: TRMSParams = TABLE1
) -> tuple[np.ndarray, np.ndarray]:
    """Return the exact Jacobians (∂f/∂x, ∂f/∂u) of :func:`f` at (x, u), in closed form."""
    _, x2, x3, x4 = x
    c, s = np.cos(x2), np.sin(x2)
    ml2 = p.M * p.l_c**2
    I1 = p.I1(x2)
    dI1 = -2.0 * ml2 * c * s  # d I1 / d x2
    n3 = 2.0 * ml2 * x3 * x4 * c * s - p.b1 * x3 + p.arm1 * c * u[0]
    dn3 = 2.0 * ml2 * x3 * x4 * (c * c - s * s) - p.arm1 * s * u[0]
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 1] = (dn3 * I1 - n3 * dI1) / I1**2
    A[2, 2] = (2.0 * ml2 * x4 * c * s - p.b1) / I1
    A[2, 3] = 2.0 * ml2 * x3 * c * s / I1
    A[3, 1] = (-ml2 * x3**2 * (c * c - s * s) + p.M * p.g * p.l_c * s) / p.I2
    A[3, 2] = -2.0 * ml2 * x3 * c * s / p.I2
    A[3, 3] = -p.b2 / p.I2
    B = np.zeros((4, 2))
    B[2, 0] = p.arm1 * c / I1
    B[3, 1] = p.arm2 / p.I2
    return A, B


@dataclass(frozen=True)
class NominalModel:
    """The controllers' design model: eq. (3) as printed, and its Euler discretisation (6).

    Attributes:
        A, B, B_d, C: continuous-time nominal matrices of eq. (3).
        Ts: sampling time [s].
        G, H, B_dd: Euler discretisation G = I + A Ts, H = B Ts, B_dd = B_d Ts.
        params: the parameters the matrices were built from.
        u_min, u_max: input limits per input [N].
    """

    A: np.ndarray
    B: np.ndarray
    B_d: np.ndarray
    C: np.ndarray
    Ts: float
    G: np.ndarray
    H: np.ndarray
    B_dd: np.ndarray
    params: TRMSParams
    u_min: np.ndarray
    u_max: np.ndarray

    @property
    def n(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Number of inputs."""
        return int(self.B.shape[1])

    @property
    def p(self) -> int:
        """Number of outputs."""
        return int(self.C.shape[0])

    def to_statespace(self, discrete: bool = False) -> control.StateSpace:
        """Return ``control.StateSpace`` (A, B, C), or with ``discrete`` (G, H, C) at Ts.

        States x1..x4, inputs u1, u2, outputs x1, x2 (see :mod:`trms_sim.statespace`). Needs
        the ``control`` extra (``pip install trms-sim[control]``); ImportError otherwise.
        """
        from trms_sim.statespace import nominal_statespace

        return nominal_statespace(self, discrete)


def nominal_model(p: TRMSParams = TABLE1, Ts: float | None = None) -> NominalModel:
    """Build the paper's nominal A, B, B_d, C (eq. 3 as printed) and their Euler discretisation.

    The printed A is not the Jacobian of f at x_d: A[3,1] = +M g l_c / (M l_c² + J) and B uses
    cos = 1. We keep it as the paper's design model; the rest is in the lumped disturbance.

    Args:
        p: physical parameters (Table 1 by default).
        Ts: sampling time [s]; ``p.Ts`` by default.
    """
    Ts = p.Ts if Ts is None else float(Ts)
    I2 = p.I2
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2] = -p.b1 / I2
    A[3, 1] = p.M * p.g * p.l_c / I2
    A[3, 3] = -p.b2 / I2
    B = np.zeros((4, 2))
    B[2, 0] = p.arm1 / I2
    B[3, 1] = p.arm2 / I2
    B_d = np.zeros((4, 2))
    B_d[2, 0] = B_d[3, 1] = 1.0
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 1] = 1.0
    eye = np.eye(4)
    return NominalModel(
        A=A,
        B=B,
        B_d=B_d,
        C=C,
        Ts=Ts,
        G=eye + A * Ts,
        H=B * Ts,
        B_dd=B_d * Ts,
        params=p,
        u_min=np.full(2, p.u_min),
        u_max=np.full(2, p.u_max),
    )


def lumped_disturbance(
    x: np.ndarray, u: np.ndarray, p: TRMSParams = TABLE1, nominal: NominalModel | None = None
) -> np.ndarray:
    """Return the closed-form lumped disturbance d = (w3, w4) of eq. (3), corrected [rad/s²].

    w = f(x, u) − (A x + B u); its first two rows are zero by construction, so only the
    acceleration rows are returned (B_d selects them).
    """
    nom = nominal_model(p) if nominal is None else nominal
    w: np.ndarray = f(x, u, p) - (nom.A @ x + nom.B @ u)
    return w[2:]


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Discretise ``x' = A x + B u`` with a zero-order hold of period ``Ts`` [s].

    Returns ``(G, H)`` with G = e^{A Ts} and H = ∫₀^Ts e^{A s} ds B: the block matrix
    exponential of ``scipy.signal.cont2discrete(..., method="zoh")``, computed the same way
    (the same matrix, scaled the same way, one ``scipy.linalg.expm``), so the result is bit for
    bit the same (tests/test_statespace.py checks it). It does not import ``scipy.signal``,
    which imports ``scipy.stats``: about 1.5 s of CPU in every process that loads the
    controllers (``trms list``, each ``trms run``, each Dask worker).
    """
    import scipy.linalg as sla

    n, m = A.shape[0], B.shape[1]
    em = np.vstack((np.hstack((A, B)), np.hstack((np.zeros((m, n)), np.zeros((m, m))))))
    ms = sla.expm(Ts * em)[:n, :]
    return ms[:, :n], ms[:, n:]

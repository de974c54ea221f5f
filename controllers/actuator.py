"""The optional actuator model of both controllers: first-order thrust dynamics per rotor.

The paper's design model takes the commanded thrust u as the thrust F that acts. A real rotor
is a motor with an inertia: its thrust follows the command with a lag. With
``actuator_time_constant_s = (τ1, τ2)`` a controller designs on the nominal model augmented
with F' = (u − F)/τ per rotor. Discretised at the control period Ts:

* the rigid body stays the paper's explicit-Euler model (6), now driven by the actual
  thrust F_k instead of the command: x_{k+1} = G x_k + H F_k + B_dd d;
* the thrust lag is discretised exactly for a zero-order-held command (the lag is linear and
  its exact discretisation costs nothing): F_{k+1} = a F_k + (1 − a) u_k, a = exp(−Ts/τ).
  This is what MuJoCo's ``filterexact`` actuator dynamics do per physics step, so on such a
  plant the model's thrust is the plant's to round-off.

On ξ = [x; F] (6 states)::

    G_ξ = [[G, H], [0, diag(a)]],  H_ξ = [0; diag(1 − a)],  C_ξ = [C, 0],  B_dd,ξ = [B_dd; 0].

The thrust states are measured, not estimated: the plant's measurement vector carries the
thrust sensors F1, F2 (on the rig they read c_T ω|ω| from the rotor speeds, as the real rig's
tachometers allow). The sensor reads the thrust that acted over the last step, F_{k−1}; the
thrust that acts next is then F_k = a F_{k−1} + (1 − a) u_{k−1} (:func:`thrust_now`), exact
for the lag model when the physics step equals the control period (every shipped
experiment); with a coarser control period the reading is one physics step old instead and
the correction uses Ts, an error of order (Ts − dt)/τ of the thrust change.

For an observer (the ESO), the thrust readings are two more outputs; :func:`embed_gain`
extends a rigid-body gain [L_x; L_d] so that the thrust error is dead-beat and the
prediction of x uses the measured thrust, leaving the rigid-body error dynamics unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from controllers.eso import ESO, ObserverForm, bandwidth_gain, kalman_gain
from trms_sim.controller import ControllerError, NominalModel, Prediction

__all__ = [
    "lag_poles",
    "augment_actuator",
    "augmented_nominal",
    "design_model",
    "observer_output_matrix",
    "embed_gain",
    "thrust_now",
    "thrust_observer",
    "ThrustPrediction",
]


def lag_poles(time_constant_s: np.ndarray | tuple[float, float], Ts: float) -> np.ndarray:
    """Return a = exp(−Ts/τ) per rotor, the exact discrete pole of F' = (u − F)/τ.

    Args:
        time_constant_s: τ per rotor [s], > 0.
        Ts: the control period [s], > 0.

    Raises:
        ControllerError: for a non-positive or non-finite τ or Ts.
    """
    tau = np.asarray(time_constant_s, dtype=float)
    if not (np.all(np.isfinite(tau)) and np.all(tau > 0) and np.isfinite(Ts) and Ts > 0):
        raise ControllerError(
            f"actuator_time_constant_s must be finite and > 0 [s] (and Ts > 0), got {tau}, {Ts}"
        )
    a: np.ndarray = np.exp(-Ts / tau)
    return a


def augment_actuator(
    G: np.ndarray,
    H: np.ndarray,
    C: np.ndarray,
    B_dd: np.ndarray,
    a: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return (G_ξ, H_ξ, C_ξ, B_dd,ξ) of the model with first-order thrust states.

    ξ = [x; F]; G_ξ = [[G, H], [0, diag(a)]], H_ξ = [0; diag(1 − a)], C_ξ = [C, 0],
    B_dd,ξ = [B_dd; 0].

    Args:
        G: discrete state matrix, n×n.
        H: discrete input matrix, n×m [state units per N].
        C: output matrix, p×n.
        B_dd: disturbance matrix, n×n_d.
        a: the discrete thrust poles, length m (:func:`lag_poles`).
    """
    n, m = H.shape
    a = np.asarray(a, dtype=float).reshape(m)
    G_x = np.block([[G, H], [np.zeros((m, n)), np.diag(a)]])
    H_x = np.vstack([np.zeros((n, m)), np.diag(1.0 - a)])
    C_x = np.hstack([C, np.zeros((C.shape[0], m))])
    B_x = np.vstack([B_dd, np.zeros((m, B_dd.shape[1]))])
    return G_x, H_x, C_x, B_x


def augmented_nominal(
    nominal: NominalModel, time_constant_s: np.ndarray | tuple[float, float]
) -> NominalModel:
    """Return the nominal model with the thrust states appended (n = 6), as a NominalModel.

    Continuous time: A_ξ = [[A, B], [0, −diag(1/τ)]], B_ξ = [0; diag(1/τ)]; discrete:
    :func:`augment_actuator` (Euler rigid body, exact lag). Outputs, limits, Ts and params
    are the nominal model's.
    """
    tau = np.asarray(time_constant_s, dtype=float)
    a = lag_poles(tau, nominal.Ts)
    n, m = nominal.n, nominal.m
    G, H, C, B_dd = augment_actuator(nominal.G, nominal.H, nominal.C, nominal.B_dd, a)
    A = np.block([[nominal.A, nominal.B], [np.zeros((m, n)), -np.diag(1.0 / tau)]])
    B = np.vstack([np.zeros((n, m)), np.diag(1.0 / tau)])
    B_d = np.vstack([nominal.B_d, np.zeros((m, nominal.B_d.shape[1]))])
    return NominalModel(
        A=A,
        B=B,
        B_d=B_d,
        C=C,
        Ts=nominal.Ts,
        G=G,
        H=H,
        B_dd=B_dd,
        params=nominal.params,
        u_min=nominal.u_min,
        u_max=nominal.u_max,
    )


def design_model(
    nominal: NominalModel, time_constant_s: np.ndarray | tuple[float, float] | None
) -> tuple[np.ndarray | None, NominalModel]:
    """Return (poles, model): the design model, with the thrust states when τ is given.

    ``time_constant_s`` None: (None, ``nominal``), the paper's design; else the lag poles at
    the nominal Ts and :func:`augmented_nominal`.
    """
    if time_constant_s is None:
        return None, nominal
    return lag_poles(time_constant_s, nominal.Ts), augmented_nominal(nominal, time_constant_s)


def observer_output_matrix(C: np.ndarray, m: int) -> np.ndarray:
    """Return the observer's output matrix on ξ = [x; F]: the angles and the thrusts.

    [[C, 0], [0, I_m]], (p + m)×(n + m).
    """
    p, n = C.shape
    return np.block([[C, np.zeros((p, m))], [np.zeros((m, n)), np.eye(m)]])


def embed_gain(L0: np.ndarray, H: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Extend a rigid-body observer gain [L_x; L_d] to the thrust-augmented observer.

    On z = [x; F; d] with outputs (y, F): L = [[L_x, H], [0, diag(a)], [L_d, 0]]. Then the
    prediction of x uses the measured thrust (G x̂ + H F̂ + H (F − F̂) = G x̂ + H F), the thrust
    prediction is a F + (1 − a) u (dead-beat: its error poles are 0), and the error dynamics
    of (x, d) are those of the rigid-body design (A_a − L C_a is block triangular).

    Args:
        L0: the rigid-body predictor gain, (n + n_d)×p.
        H: the rigid-body input matrix, n×m.
        a: the discrete thrust poles, length m.

    Returns:
        L, (n + m + n_d)×(p + m).
    """
    n, m = H.shape
    nd = L0.shape[0] - n
    p = L0.shape[1]
    L = np.zeros((n + m + nd, p + m))
    L[:n, :p] = L0[:n]
    L[:n, p:] = H
    L[n : n + m, p:] = np.diag(np.asarray(a, dtype=float))
    L[n + m :, :p] = L0[n:]
    return L


def thrust_now(F_read: np.ndarray, u_prev: np.ndarray, a: np.ndarray, out: np.ndarray) -> None:
    """Write F_k = a F_{k−1} + (1 − a) u_{k−1} into ``out``: the thrust that acts next [N].

    Args:
        F_read: the thrust sensors' reading, the thrust of the last step [N].
        u_prev: the command held over the last step [N].
        a: the discrete thrust poles.
        out: the result, length m [N].
    """
    np.multiply(a, F_read - u_prev, out=out)
    out += u_prev


def thrust_observer(
    nominal: NominalModel,
    poles: np.ndarray,
    *,
    design: Literal["bandwidth", "kalman"] = "bandwidth",
    bandwidth_rad_s: float = 40.0,
    state_noise_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0),
    disturbance_noise_std: tuple[float, ...] = (0.05, 0.05),
    measurement_noise_std: tuple[float, ...] = (1e-4, 1e-4),
    form: ObserverForm = "predictor",
    n_aux: int = 0,
) -> ESO:
    """Build the ESO on the thrust-augmented model, z = [x; F; d], reading (y, F).

    The rigid-body gain [L_x; L_d] is designed as without the actuator model
    (:func:`controllers.eso.bandwidth_gain` or :func:`controllers.eso.kalman_gain` on
    (G, C, B_dd)), then extended by :func:`embed_gain`: the (x, d) error poles are the
    design's, the thrust error poles are 0. The ESO checks detectability and stability of the
    augmented pair as always. Its ``update``/``correct`` take y = (x1, x2, F1, F2), the
    thrusts being those that act over the next period (:func:`thrust_now`).

    Args:
        nominal: the paper's nominal model (n = 4).
        poles: the discrete thrust poles a = exp(−Ts/τ), length m.
        design: ``"bandwidth"`` or ``"kalman"``, the rigid-body gain design.
        bandwidth_rad_s: w_o of the bandwidth design [rad/s].
        state_noise_std: Kalman per-sample process noise std (x1, x2 [rad], x3, x4 [rad/s]).
        disturbance_noise_std: Kalman per-sample increment std of (d1, d2) [rad/s²].
        measurement_noise_std: Kalman angle-noise std (x1, x2) [rad].
        form: ``"predictor"`` or ``"current"``.
        n_aux: spare slots in the observer's buffer for the caller.
    """
    G, H, C, B_dd = nominal.G, nominal.H, nominal.C, nominal.B_dd
    if design == "bandwidth":
        L0 = bandwidth_gain(G, C, B_dd, nominal.Ts, bandwidth_rad_s)
    elif design == "kalman":
        L0 = kalman_gain(
            G, C, B_dd, state_noise_std, disturbance_noise_std, measurement_noise_std
        ).L
    else:
        raise ControllerError(f"observer design {design!r} unknown; valid: bandwidth, kalman")
    G_x, H_x, _, B_x = augment_actuator(G, H, C, B_dd, poles)
    C_obs = observer_output_matrix(C, nominal.m)
    return ESO(G_x, H_x, C_obs, B_x, embed_gain(L0, H, poles), form=form, n_aux=n_aux)


@dataclass(frozen=True)
class ThrustPrediction(Prediction):
    """A :class:`~trms_sim.controller.Prediction` of a controller with the actuator model.

    Attributes:
        thrust: the thrusts (F1, F2) the controller's model predicts at the output times
            t_k + (i+1) Ts, i = 0 … N−1, shape (N, 2) [N]: the response of the lag to ``u``
            from the thrust F_k the step used.
        thrust_now: F_k, the thrust the step used (measured and advanced one period) [N].
    """

    thrust: np.ndarray | None = None
    thrust_now: np.ndarray | None = None

"""The paper's controllers on the running plant's own model (``nominal = "plant"``).

The IMPC and the DOB-MPC are designed on eq. (3): four states, thrust inputs [N]. On a plant
whose inputs are control voltages and whose rotors have their own dynamics (``trms_rig``:
six states with the rotor speeds), that model is wrong in its states, its inputs and its time
scale. With ``nominal = "plant"`` both are designed instead on the running plant's own model
(the experiment's :class:`~trms_sim.controller.DesignModel`), in deviation coordinates about
one of its steady states:

1. **Trim.** (x*, u*) with f(x*, u*) = 0 holding the beam at ``design_point_rad``
   (:meth:`DesignModel.trim`); y* = (x1*, x2*).
2. **Linearisation and discretisation.** A, B = ∂f/∂(x, u) at the trim, and the lumped
   disturbance d [rad/s²] on the two angular accelerations (the paper's B_d channel), all
   discretised together with a zero-order hold at ``control_period_s`` (scipy's
   ``cont2discrete``): G = e^{A Ts}, [H, B_dd] = ∫₀^Ts e^{A s} ds [B, B_d].
3. **A NominalModel in deviations.** δx = x − x*, δu = u − u*, δy = y − y*, with the input
   bounds shifted to δu ∈ [u_min − u*, u_max − u*]: the controllers' own code (the IMPC's
   condensed QP, the DOB-MPC's DP recursion and ESO) then runs on it unchanged.

:func:`plant_nominal` builds (3) and returns it with the trim (:class:`PlantTrim`);
:func:`dare_state_weight` is the terminal cost both controllers take from the DARE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
import scipy.linalg as sla

from controllers.eso import ESO, ObserverForm
from controllers.estimators import EstimatorName, NonlinearObserver, nonlinear_observer
from trms_sim.controller import ControllerError, DesignModel, NominalModel
from trms_sim.model import zoh
from trms_sim.params import TABLE1

__all__ = [
    "ENCODER_STD_RAD",
    "PlantTrim",
    "PlantObserverSpec",
    "PlantModeParams",
    "check_plant_mode",
    "plant_observer_spec",
    "decimation",
    "plant_nominal",
    "dare_state_weight",
    "resting_state",
    "plant_observer",
    "plant_estimator",
]

ENCODER_STD_RAD = 2 * math.pi / 2048 / math.sqrt(12)
"""The quantisation noise of a 2048-count encoder, res/√12 [rad]."""


@dataclass(frozen=True)
class PlantTrim:
    """The steady state the plant-mode design is taken about.

    Attributes:
        x: x* in the design model's state order (``labels``) [rad, rad/s].
        u: u*, the plant's input at the trim, in its own units (V on ``trms_rig``).
        y: y* = (x1*, x2*) [rad].
        labels: the design model's state labels.
        decimation: loop calls per controller update (control_period_s / loop period).
    """

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    labels: tuple[str, ...]
    decimation: int


@dataclass(frozen=True)
class PlantObserverSpec:
    """The plant-mode observer's noise model and buffer layout, as one record.

    The IMPC's and the DOB-MPC's ``plant_*`` parameters give it; :func:`plant_observer` and
    :func:`plant_estimator` take it, so the five settings are named once.

    Attributes:
        process_std_rad_s2: white acceleration noise on the rate rows and on the rotor-speed
            rows [rad/s²].
        disturbance_std_rad_s3: the random-walk rate of the lumped disturbance d [rad/s³].
        encoder_std_rad: the angle-noise std [rad].
        form: ``"predictor"`` or ``"current"`` (:class:`controllers.eso.ESO`).
        n_aux: spare slots at the end of the observer's stacked buffer (the DOB-MPC's r).
    """

    process_std_rad_s2: tuple[float, float]
    disturbance_std_rad_s3: float
    encoder_std_rad: float
    form: ObserverForm
    n_aux: int = 0


class PlantModeParams(Protocol):
    """The parameters the IMPC and the DOB-MPC share for ``nominal = "plant"``."""

    @property
    def nominal(self) -> Literal["paper", "plant"]: ...  # noqa: D102
    @property
    def estimator(self) -> EstimatorName: ...  # noqa: D102
    @property
    def actuator_time_constant_s(self) -> tuple[float, float] | None: ...  # noqa: D102
    @property
    def plant_process_std_rad_s2(self) -> tuple[float, float]: ...  # noqa: D102
    @property
    def plant_disturbance_std_rad_s3(self) -> float: ...  # noqa: D102
    @property
    def plant_encoder_std_rad(self) -> float: ...  # noqa: D102


def check_plant_mode(params: PlantModeParams, key: str) -> None:
    """Refuse the settings that apply to one design model only.

    Raises:
        ControllerError: a nonlinear ``estimator`` without ``nominal = "plant"``, or an
            actuator model with it (the plant's own model has its rotor dynamics).
    """
    if params.estimator != "kalman" and params.nominal != "plant":
        raise ControllerError(
            f"{key}: estimator = {params.estimator!r} applies to nominal='plant' only (it "
            "estimates on the plant's own nonlinear model)"
        )
    if params.nominal == "plant" and params.actuator_time_constant_s is not None:
        raise ControllerError(
            f"{key}: actuator_time_constant_s applies to nominal='paper' only (the "
            "plant's own model has its rotor dynamics)"
        )


def plant_observer_spec(
    params: PlantModeParams, form: ObserverForm, n_aux: int = 0
) -> PlantObserverSpec:
    """Return the plant-mode observer's record from a controller's ``plant_*`` parameters."""
    return PlantObserverSpec(
        process_std_rad_s2=params.plant_process_std_rad_s2,
        disturbance_std_rad_s3=params.plant_disturbance_std_rad_s3,
        encoder_std_rad=params.plant_encoder_std_rad,
        form=form,
        n_aux=n_aux,
    )


def decimation(control_period_s: float, loop_period_s: float, key: str) -> int:
    """Return control_period_s / loop_period_s as a whole number >= 1.

    Raises:
        ControllerError: the period is not a whole multiple of the loop's.
    """
    ratio = control_period_s / loop_period_s
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-9 * ratio:
        raise ControllerError(
            f"{key}: control_period_s = {control_period_s:g} s is not a whole multiple of "
            f"the loop's control period {loop_period_s:g} s"
        )
    return k


def plant_nominal(
    design: DesignModel | None,
    *,
    design_point_rad: tuple[float, float],
    control_period_s: float,
    loop_period_s: float,
    u_min: tuple[float, float] | None,
    u_max: tuple[float, float] | None,
    key: str,
) -> tuple[NominalModel, PlantTrim]:
    """Return the plant's linearisation at a trim as a NominalModel in deviation coordinates.

    Args:
        design: the running plant's own model; None: the shipped paper plant ``trms``.
        design_point_rad: (x1, x2) of the trim [rad].
        control_period_s: the design's sampling period Ts [s], a multiple of the loop's.
        loop_period_s: the loop's control period [s].
        u_min: absolute lower input bounds in the plant's units; None: the plant's own.
        u_max: absolute upper input bounds in the plant's units; None: the plant's own.
        key: the controller's key, for messages.

    Returns:
        (nominal, trim): ``nominal`` has A, B, B_d (continuous), G, H, B_dd (ZOH at Ts), C
        selecting the angles, Ts, and the deviation bounds u_min − u*, u_max − u*.

    Raises:
        ControllerError: a bad period, no trim at the design point, or bounds that do not
            contain u*.
    """
    if design is None:
        from trms_sim.design import PlantDesign

        design = PlantDesign("trms")
    k = decimation(control_period_s, loop_period_s, key)
    Ts = k * loop_period_s
    try:
        x_trim, u_trim = design.trim(np.asarray(design_point_rad, dtype=float))
    except ValueError as exc:
        raise ControllerError(f"{key}: design_point_rad: {exc}") from None
    labels = tuple(design.state_labels)
    n = len(labels)
    A, B = design.linearize(x_trim, u_trim)
    B_d = np.zeros((n, 2))
    B_d[2, 0] = B_d[3, 1] = 1.0  # d on the angular accelerations [rad/s²], as eq. (3)
    C = np.zeros((2, n))
    C[0, 0] = C[1, 1] = 1.0
    G, HB = zoh(A, np.hstack([B, B_d]), Ts)
    lo = np.asarray(design.u_min if u_min is None else u_min, dtype=float)
    hi = np.asarray(design.u_max if u_max is None else u_max, dtype=float)
    if np.any(u_trim <= lo) or np.any(u_trim >= hi):
        raise ControllerError(
            f"{key}: the trim input {u_trim.tolist()} at design_point_rad is not inside the "
            f"input bounds {lo.tolist()}..{hi.tolist()}"
        )
    nominal = NominalModel(
        A=A,
        B=B,
        B_d=B_d,
        C=C,
        Ts=Ts,
        G=np.asarray(G),
        H=np.asarray(HB[:, :2]),
        B_dd=np.asarray(HB[:, 2:]),
        params=TABLE1,  # unused by the plant-mode designs; the field is required
        u_min=lo - u_trim,
        u_max=hi - u_trim,
    )
    trim = PlantTrim(x=x_trim, u=u_trim, y=x_trim[:2].copy(), labels=labels, decimation=k)
    return nominal, trim


def dare_state_weight(
    G: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray, key: str
) -> np.ndarray:
    """Return the stabilising DARE solution P = G'PG − G'PH (R + H'PH)⁻¹ H'PG + Q.

    x'Px is the infinite-horizon LQ cost-to-go of x_{k+1} = G x + H u with stage cost
    x'Qx + u'Ru: as a terminal cost it makes the finite horizon's first move the
    infinite-horizon optimum while no bound is active (scipy.linalg.solve_discrete_are).

    Raises:
        ControllerError: the DARE has no stabilising solution.
    """
    try:
        P = sla.solve_discrete_are(G, H, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ControllerError(f"{key}: the terminal cost's DARE has no solution: {exc}") from None
    out: np.ndarray = 0.5 * (P + P.T)
    return out


def resting_state(trim: PlantTrim, y0: np.ndarray | None) -> np.ndarray:
    """Return the deviation δx0 of a plant at rest: angles from y0 (else y*), rates and rotors 0.

    A run starts with the beam still and the motors off, so the prior is x0 = (y0_1, y0_2,
    0, 0[, 0, 0]) in absolute terms, not the trim's rotor speeds.
    """
    x0 = np.zeros_like(trim.x)
    x0[:2] = trim.y if y0 is None else np.asarray(y0, dtype=float)[:2]
    out: np.ndarray = x0 - trim.x
    return out


def plant_observer(nominal: NominalModel, spec: PlantObserverSpec) -> ESO:
    """Return the ESO on the plant's model, with a steady-state Kalman gain (the DARE).

    It estimates every state of the design model (on a rig with rotor dynamics the rotor
    speeds too) and the lumped disturbance d from the angles alone. The bandwidth design
    does not apply: the plant's model couples the axes. Per-sample noise (``spec``): white
    acceleration noise held over Ts on the rate rows (``process_std_rad_s2[0]``) and on the
    rotor-speed rows (``[1]``), a random walk of d (``disturbance_std_rad_s3`` · Ts per
    sample), the encoders' quantisation on the angles.
    """
    Ts, n = nominal.Ts, nominal.n
    a, b = spec.process_std_rad_s2
    state = [0.0, 0.0, a * Ts, a * Ts] + [b * Ts] * (n - 4)
    return ESO.from_nominal(
        nominal,
        design="kalman",
        state_noise_std=tuple(state),
        disturbance_noise_std=(spec.disturbance_std_rad_s3 * Ts,) * 2,
        measurement_noise_std=(spec.encoder_std_rad, spec.encoder_std_rad),
        form=spec.form,
        n_aux=spec.n_aux,
    )


def plant_estimator(
    estimator: EstimatorName,
    design: DesignModel | None,
    nominal: NominalModel,
    trim: PlantTrim,
    spec: PlantObserverSpec,
) -> ESO | NonlinearObserver:
    """Return the plant-mode observer that ``estimator`` names, with the same noise model.

    ``"kalman"``: :func:`plant_observer`, the steady-state Kalman ESO on the linearisation
    (``nominal``); ``"ekf"``, ``"ukf"``: :func:`controllers.estimators.nonlinear_observer` on
    the design model itself about ``trim`` (``design`` None: the shipped paper plant's, as
    :func:`plant_nominal`). Both take and give deviations about the trim.
    """
    if estimator == "kalman":
        return plant_observer(nominal, spec)
    if design is None:
        from trms_sim.design import PlantDesign

        design = PlantDesign("trms")
    return nonlinear_observer(
        design, estimator, x_trim=trim.x, u_trim=trim.u, Ts=nominal.Ts,
        process_std_rad_s2=spec.process_std_rad_s2,
        disturbance_std_rad_s3=spec.disturbance_std_rad_s3,
        encoder_std_rad=spec.encoder_std_rad, form=spec.form, n_aux=spec.n_aux,
    )  # fmt: skip

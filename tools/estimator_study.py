"""The estimators on the real rig: one closed-loop run, three filters replayed on its data.

A 5 s ``trms_rig`` run (a pitch and a yaw step from the beam hanging at rest, a step torque
on each hinge at 2.5 s and 3 s) with the LQI and its EKF (``estimator = "ekf"``), encoders
only. Then the linear Kalman ESO (``kalman``, the plant-mode default), the EKF and the UKF
are each replayed on the run's own encoder readings and commands, from the same prior (the
beam still, the motors off) and with the same noise (the LQI's), and compared at the
filter's updates with the plant's truth:

* the rotor speeds and rates: the plant's own (``Trajectory.rotor_speed``, ``x``);
* the lumped disturbance of the design model, d = q̈ − f(x, ω, u)[x3, x4]: q̈ the plant's
  own acceleration over each step (recovered exactly from its recorded true d, which is
  q̈ − (A x + B u)[2:] for the paper's nominal model), x, ω its true state and u the input
  that acted. It is the friction the design model leaves out and the external torques.

``python -m tools.estimator_study`` writes the table into docs/estimators.md;
tests/test_estimators.py asserts its bounds on the same replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.eso import ESO
from controllers.estimators import NonlinearObserver, nonlinear_observer
from controllers.plant_model import (
    PlantObserverSpec,
    PlantTrim,
    plant_nominal,
    plant_observer,
    resting_state,
)
from tools.docgen import markdown_table, replace_block
from trms_sim.config import Experiment, load_experiment
from trms_sim.design import PlantDesign
from trms_sim.experiment import run_controller
from trms_sim.model import nominal_model
from trms_sim.trajectory import Trajectory

__all__ = [
    "TS",
    "ENCODER_STD_RAD",
    "Replay",
    "rig_run",
    "build_filters",
    "replay",
    "rmse",
    "table",
    "main",
]

ROOT = Path(__file__).resolve().parent.parent
COMMAND = "python -m tools.estimator_study"
TS = 0.01
"""The LQI's period, the filters' [s]."""
ENCODER_STD_RAD = 2 * math.pi / 2048 / math.sqrt(12)
"""A 2048-count encoder's quantisation noise, q/√12 [rad]."""
FILTERS = ("kalman", "ekf", "ukf")


@dataclass(frozen=True)
class Replay:
    """The filters' estimates at the updates of one run, beside the plant's truth.

    Attributes:
        traj: the closed-loop run.
        calls: the controller calls that were filter updates (indices into its rows).
        x: the true state (x1..x4, ω1, ω2) at those updates, shape (k, 6).
        d: the true lumped disturbance of the design model there [rad/s²], shape (k, 2).
        est: filter name -> its posterior (x̂, d̂), absolute, shape (k, 8).
    """

    traj: Trajectory
    calls: np.ndarray
    x: np.ndarray
    d: np.ndarray
    est: dict[str, np.ndarray]


def rig_run(
    estimator: str, key: str = "lqi", duration_s: float = 5.0, torques: bool = True
) -> tuple[Experiment, Trajectory]:
    """Run one controller with ``estimator`` on the short rig step (steps at 0.5 s)."""
    params = f'estimator = "{estimator}"' + ("" if key == "lqi" else ', nominal = "plant"')
    over = [
        f'controllers=[{{type = "{key}", parameters = {{{params}}}}}]',
        f"run.duration_s={duration_s}",
        "references.x1.parameters.times_s=[0.5]",
        "references.x1.parameters.values_rad=[0.5]",
        "references.x2.parameters.times_s=[0.5]",
        "references.x2.parameters.values_rad=[-0.1369]",
    ]
    if torques:  # a step torque on each hinge: a disturbance the design model does not have
        over.append(
            'disturbances=[{type = "step", joint = "yaw", parameters = {amplitude_Nm = 0.005, '
            'start_s = 2.5}}, {type = "step", joint = "pitch", parameters = '
            "{amplitude_Nm = 0.01, start_s = 3.0}}]"
        )
    exp, _ = load_experiment(ROOT / "experiments" / "rig_step.toml", over)
    return exp, run_controller(exp, exp.controllers[0], base_dir=ROOT)


def build_filters(design: PlantDesign) -> tuple[dict[str, ESO | NonlinearObserver], PlantTrim]:
    """Return the three filters of the study (the LQI's noise, at its trim) and the trim."""
    nominal, trim = plant_nominal(
        design, design_point_rad=(0.0, 0.0), control_period_s=TS, loop_period_s=TS,
        u_min=None, u_max=None, key="estimator_study",
    )  # fmt: skip
    a, sd = 1.0, 1.0  # the LQI's defaults: process noise on every acceleration row, d's walk
    filters: dict[str, ESO | NonlinearObserver] = {
        "kalman": plant_observer(
            nominal, PlantObserverSpec((a, a), sd, ENCODER_STD_RAD, form="current")
        ),
        **{
            kind: nonlinear_observer(
                design, kind, x_trim=trim.x, u_trim=trim.u, Ts=TS, process_std_rad_s2=(a, a),
                disturbance_std_rad_s3=sd, encoder_std_rad=ENCODER_STD_RAD,
            )
            for kind in ("ekf", "ukf")
        },
    }  # fmt: skip
    return filters, trim


def replay(traj: Trajectory, design: PlantDesign) -> Replay:
    """Replay the three filters on an LQI run's readings and commands (see the module)."""
    dec = round(TS / traj.control_period_s)
    calls = np.arange(0, len(traj.ctrl_index), dec)
    j = traj.ctrl_index[calls]
    nom = nominal_model(Ts=traj.dt)
    qacc = traj.d_true + traj.x @ nom.A[2:].T + traj.u_applied @ nom.B[2:].T
    assert traj.rotor_speed is not None
    x_true = np.column_stack([traj.x, traj.rotor_speed])
    d_true = np.array([qacc[i] - design.dynamics(x_true[i], traj.u_applied[i])[2:4] for i in j])
    filters, trim = build_filters(design)
    y, u = traj.y[calls, :2], traj.u_cmd[j]
    est = {}
    for name, f in filters.items():
        f.reset(resting_state(trim, traj.y[0]), np.zeros(2))
        Z = np.empty((len(calls), 8))
        for i in range(len(calls)):
            Z[i] = f.correct(y[i] - trim.y)
            f.predict(u[i] - trim.u)
        Z[:, :6] += trim.x
        est[name] = Z
    return Replay(traj=traj, calls=calls, x=x_true[j], d=d_true, est=est)


def rmse(e: np.ndarray) -> np.ndarray:
    """Return the RMS of each column of ``e``."""
    out: np.ndarray = np.sqrt(np.mean(np.asarray(e) ** 2, axis=0))
    return out


def table(rep: Replay) -> str:
    """Return the accuracy table: RMSE of each filter against the truth, per signal."""
    truth = {
        "ω1, ω2 [rad/s]": rep.x[:, 4:6],
        "x3, x4 [rad/s]": rep.x[:, 2:4],
        "d1, d2 [rad/s²]": rep.d,
    }
    cols = {
        "ω1, ω2 [rad/s]": slice(4, 6),
        "x3, x4 [rad/s]": slice(2, 4),
        "d1, d2 [rad/s²]": slice(6, 8),
    }
    rows = []
    for sig, tr in truth.items():
        cells = [
            f"{a:.4g}, {b:.4g}" for a, b in (rmse(rep.est[f][:, cols[sig]] - tr) for f in FILTERS)
        ]
        lo, hi = np.abs(tr).max(axis=0)
        rows.append([sig, *cells, f"{rmse(tr)[0]:.4g}, {rmse(tr)[1]:.4g}", f"{lo:.4g}, {hi:.4g}"])
    diff = np.abs(rep.est["ukf"] - rep.est["ekf"]).max(axis=0)
    header = ["signal", "kalman RMSE", "ekf RMSE", "ukf RMSE", "truth RMS", "truth max abs"]
    return (
        markdown_table(header, rows)
        + "\n\nLargest |UKF − EKF| over the run: angles "
        + f"{diff[0]:.2g}, {diff[1]:.2g} rad; rates {diff[2]:.2g}, {diff[3]:.2g} rad/s; rotor "
        + f"speeds {diff[4]:.2g}, {diff[5]:.2g} rad/s; d {diff[6]:.2g}, {diff[7]:.2g} rad/s²."
    )


def main() -> None:
    """Run the study and write its block into docs/estimators.md."""
    _, traj = rig_run("ekf")
    rep = replay(traj, PlantDesign("trms_rig"))
    replace_block(ROOT / "docs" / "estimators.md", "estimator-accuracy", table(rep), COMMAND)


if __name__ == "__main__":
    main()

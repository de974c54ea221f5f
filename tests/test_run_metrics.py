"""What a run's metrics judge it against: the plant's own input range, the controller's own period.

Truths used: the schedule an open-loop run plays (so which steps sit at a limit is known by
construction), and the trajectory's own recorded compute times counted against a period by
hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from trms_sim.config import parse_experiment
from trms_sim.experiment import run_controller
from trms_sim.metrics import metrics
from trms_sim.model import nominal_model
from trms_sim.params import TABLE1

RIG_REST = [0.0, -0.5369]


def _rig_run(tmp_path, controller: dict, duration_s: float = 0.3):
    exp = parse_experiment(
        {
            "run": {"duration_s": duration_s},
            "plant": {"model": "trms_rig", "initial_angles_rad": RIG_REST},
            "controllers": [controller],
        }
    )
    traj = run_controller(exp, exp.controllers[0], base_dir=tmp_path)
    assert traj.status == "ok", traj.failure
    return traj


def test_on_the_rig_saturation_is_counted_against_its_2_5_volt_range_not_the_papers_15_newtons(
    tmp_path,
):
    # u1 at +2.5 V for the first 0.1 s, then 1 V; u2 at 1 V, then −2.5 V from 0.2 s.
    sched = {"times_s": [0.0, 0.1, 0.2], "values": [[2.5, 1.0], [1.0, 1.0], [1.0, -2.5]]}
    traj = _rig_run(tmp_path, {"type": "open_loop", "parameters": sched})
    nom = nominal_model(TABLE1)  # what every caller passes: the paper's ±15 N
    got = metrics(traj, nom.u_min, nom.u_max)["saturation_fraction"]
    # By construction: steps [0, 100) of 300 have u1 at its limit, steps [200, 300) u2.
    assert got["u1"] == pytest.approx(100 / 300, abs=1e-12)
    assert got["u2"] == pytest.approx(100 / 300, abs=1e-12)
    assert traj.meta["input_limits"] == [[-2.5, -2.5], [2.5, 2.5]]


def test_a_controller_slower_than_the_loop_is_judged_against_its_own_period(tmp_path):
    traj = _rig_run(tmp_path, {"type": "lqi"})  # updates every 10 ms, called every 1 ms
    m = metrics(traj, np.full(2, -np.inf), np.full(2, np.inf))
    assert traj.control_period_s == pytest.approx(0.001, rel=1e-12)
    assert m["deadline_s"] == pytest.approx(0.01, rel=1e-12)
    ct = traj.compute_time_s[np.isfinite(traj.compute_time_s)]
    assert m["deadline_misses"] == int(np.sum(ct > 0.01))


def test_a_controller_that_updates_at_every_call_keeps_the_loops_period_as_its_deadline(tmp_path):
    exp = parse_experiment({"run": {"duration_s": 0.05}, "controllers": [{"type": "dob_mpc"}]})
    traj = run_controller(exp, exp.controllers[0], base_dir=tmp_path)
    m = metrics(traj, np.full(2, -15.0), np.full(2, 15.0))
    assert "controller_update_period_s" not in traj.meta
    assert m["deadline_s"] == pytest.approx(traj.control_period_s, rel=1e-12)
    ct = traj.compute_time_s[np.isfinite(traj.compute_time_s)]
    assert m["deadline_misses"] == int(np.sum(ct > traj.control_period_s))


def _paper_run(tmp_path, duration_s: float = 0.05):
    exp = parse_experiment(
        {"run": {"duration_s": duration_s}, "controllers": [{"type": "open_loop"}]}
    )
    traj = run_controller(exp, exp.controllers[0], base_dir=tmp_path)
    assert traj.status == "ok", traj.failure
    return traj


def _figure_inputs(tmp_path, traj) -> tuple[list[str], set[float]]:
    """Draw a saved and reloaded run's tracking figure; return its u labels and limit lines."""
    from trms_sim.figures.runs import RunSet, tracking_figure
    from trms_sim.trajectory import Trajectory

    traj.save(tmp_path / "open_loop.npz")
    back = Trajectory.load(tmp_path / "open_loop.npz")
    fig = tracking_figure(RunSet("run", tmp_path, {"open_loop": back}))
    u_axes = fig.axes[1:4:2]  # x1, u1, x2, u2
    limits = {
        float(ln.get_ydata()[0]) for ax in u_axes for ln in ax.lines if ln.get_gid() == "limit"
    }
    return [ax.get_ylabel() for ax in u_axes], limits


def test_a_rig_runs_input_is_in_volts_in_its_metrics_units_and_its_figures_limits(tmp_path):
    from trms_sim.metrics import metric_units

    sched = {"times_s": [0.0], "values": [[1.0, -1.0]]}
    traj = _rig_run(tmp_path, {"type": "open_loop", "parameters": sched}, duration_s=0.05)
    assert traj.input_unit == "V"
    m = metrics(traj, np.full(2, -15.0), np.full(2, 15.0))
    assert m["input_unit"] == "V"
    units = metric_units(m["input_unit"])
    assert units["control_energy"] == "V²·s" and units["total_variation"] == "V"
    # 1 V held for the 50 steps of 1 ms: ∫u² dt = 0.05 V²·s on each input.
    assert m["control_energy"]["u1"] == pytest.approx(0.05, rel=1e-12)
    labels, limits = _figure_inputs(tmp_path, traj)
    # The rig's ±2.5 V control voltages (its manual), not the paper's ±15 N.
    assert labels == ["$u_1$ [V]", "$u_2$ [V]"] and limits == {-2.5, 2.5}
    # The exported tables name the inputs in volts too.
    from trms_sim.export import physics_columns

    cols = physics_columns(traj)
    assert {"u1_cmd_V", "u2_applied_V"} <= set(cols) and "u1_cmd_N" not in cols
    np.testing.assert_array_equal(cols["u1_applied_V"], traj.u_applied[:, 0])


def test_a_paper_plant_runs_input_stays_in_newtons_with_the_papers_15_newton_limits(tmp_path):
    from trms_sim.metrics import METRIC_UNITS, metric_units

    traj = _paper_run(tmp_path)
    assert traj.input_unit == "N"
    assert metric_units("N") == METRIC_UNITS and METRIC_UNITS["control_energy"] == "N²·s"
    from trms_sim.export import physics_columns

    assert {"u1_cmd_N", "u2_applied_N"} <= set(physics_columns(traj))
    labels, limits = _figure_inputs(tmp_path, traj)
    assert labels == ["$u_1$ [N]", "$u_2$ [N]"] and limits == {TABLE1.u_min, TABLE1.u_max} == {
        -15.0,
        15.0,
    }

"""Every controller a shipped real-rig scenario lists tracks it (issue 23, item 4).

On each shipped experiment on the real rig that closes the loop (``rig_step`` and
``rig_circle``: the Feedback 33-220 at its own scale, whole scenarios as shipped), every
``[[controllers]]`` entry it lists: the IMPC and the DOB-MPC designed on the rig's own
linearisation (``nominal = "plant"``) and the LQI baseline. A rig scenario ships no
controller that does not fly it (the paper's forms, designed on eq. (3), diverge on the rig:
the reproduction study's "paper form on the rig" column, docs/reproduction.md). Each flies at
its defaults and at the parameters its rig tune found (``docs/data/tuned_rig.json``, written
by ``python -m tools.rig_tuning``; docs/tuning.md), the tune of its controller type.

Per run, against truths that do not come from the controller:

* **tracking**: each angle's RMSE at most half that of holding still, the RMS of r − x(0)
  over the run (the reference against the initial angles: doing nothing), both computed here
  from the recorded reference and truth;
* **no divergence**: the run ends ``ok`` with every state finite;
* **inputs**: every command and applied input within the rig's ±2.5 V control voltage;
* **compute deadline**: the controller's own period (``control_period_s``: 10 ms for the LQI,
  50 ms for the plant-designed MPCs) is its deadline; it updates every
  ``control_period_s / loop period``-th loop call (the first included), the calls between
  only hold the input. The loop records each call's *wall* time (``time.perf_counter``), and
  on a shared machine that includes the time the process waited for a core: at a load of 27
  on 2 cores the LQI's updates had a median of 0.08 ms and a p99 of 52 ms, 3 % of them "late"
  against 10 ms; the IMPC's 9.5 % against 50 ms with a median of 0.5 ms. A p99 or a miss count
  of that record judges the machine's load, not the controller. So the record judges only the
  median update (at most a tenth of the period: preemption moves a median only when it hits
  most calls), and the p99 is judged on the controller's own CPU time: a fresh controller
  replays the run's recorded measurements and references, each call timed by
  ``time.thread_time`` (this thread's CPU time, which stops while it waits), and must give
  back the run's commands exactly, so the timed calls are the run's own computation. The
  p99 of the updates' CPU times must lie within the period (``make bench`` reports the wall
  time on a quiet machine, docs/performance.md).

One run per (scenario, controller, weights) serves every assertion: a module fixture caches
them (twelve runs, 40 s and 60 s of simulated time each, about 50 s of CPU in all).
"""

from __future__ import annotations

import json
import time
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from tools import rig_tuning
from trms_sim.config import ControllerConfig, Experiment, load_experiment
from trms_sim.experiment import build_controller, run_controller
from trms_sim.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
U_LIMIT_V = 2.5
"""The Feedback 33-220's control-voltage range, ±2.5 V (its manual; docs/model.md)."""
HALF = 0.5
"""A controller tracks when each angle's RMSE is at most this fraction of holding still's."""
TUNED = rig_tuning.RECORD
"""The rig tunes' record: ``tunes.<tune>.controller`` (the type) and ``.parameters``."""


def _closes_the_loop_on_the_rig(path: Path) -> bool:
    exp, _ = load_experiment(path)
    return exp.plant.model == "trms_rig" and any(c.type != "open_loop" for c in exp.controllers)


SCENARIOS = tuple(
    p.stem for p in sorted((ROOT / "experiments").glob("*.toml")) if _closes_the_loop_on_the_rig(p)
)
"""The shipped experiments on the real rig with a controller in the loop."""


def _rig_entries(exp_path: Path) -> list[ControllerConfig]:
    """Every controller entry the scenario lists."""
    exp, _ = load_experiment(exp_path)
    return list(exp.controllers)


def _tuned() -> dict[str, dict[str, Any] | None]:
    """The rig tunes' parameters by controller type (a tune without a feasible trial: None)."""
    tunes = json.loads(TUNED.read_text())["tunes"].values()
    return {t["controller"]: t["parameters"] for t in tunes}


def _cases() -> list[tuple[str, str, str]]:
    out = []
    tuned = _tuned()
    for s in SCENARIOS:
        for cc in _rig_entries(ROOT / "experiments" / f"{s}.toml"):
            out.append((s, cc.name, "defaults"))
            if cc.type in tuned:  # a rig tune's controller: at its tuned values too
                out.append((s, cc.name, "tuned"))
    return out


CASES = _cases()


@cache
def _run(scenario: str, name: str, weights: str) -> tuple[Experiment, Trajectory, Any]:
    path = ROOT / "experiments" / f"{scenario}.toml"
    exp, _ = load_experiment(path)
    cc = next(c for c in _rig_entries(path) if c.name == name)
    if weights == "tuned":
        params = _tuned().get(cc.type)
        assert params is not None, f"{cc.type}: no tuned parameters in {TUNED.name}"
        cc = cc.model_copy(update={"parameters": dict(params)})
    return exp, run_controller(exp, cc, base_dir=ROOT), cc


@pytest.fixture(scope="module")
def runs() -> Any:
    yield _run
    _run.cache_clear()


def _hold_rmse(exp: Experiment, traj: Trajectory) -> np.ndarray:
    return np.sqrt(np.mean((traj.r - np.asarray(exp.plant.initial_angles_rad)) ** 2, axis=0))


def test_the_rig_scenarios_list_the_lqi_and_both_mpcs_designed_on_the_plant_plainly_labelled():
    assert set(SCENARIOS) == {"rig_step", "rig_circle"}
    for s in SCENARIOS:
        entries = _rig_entries(ROOT / "experiments" / f"{s}.toml")
        assert [cc.name for cc in entries] == ["impc", "dob_mpc", "lqi"], s
        for cc in entries:
            # The MPCs in their plant-designed form: the paper's (eq. (3)) does not fly the rig.
            want = {} if cc.type == "lqi" else {"nominal": "plant"}
            assert dict(cc.parameters or {}) == want, (s, cc.name, cc.parameters)
        for w in ("defaults", "tuned"):
            names = {n for sc, n, ww in CASES if sc == s and ww == w}
            assert names == {"lqi", "impc", "dob_mpc"}, (s, w, names)


@pytest.mark.parametrize(("scenario", "name", "weights"), CASES)
def test_a_rig_controller_flies_the_whole_scenario_without_diverging(scenario, name, weights, runs):
    exp, traj, cc = runs(scenario, name, weights)
    if weights == "tuned":  # the MPCs' tunes are of their plant-designed form too
        assert cc.type == "lqi" or dict(cc.parameters or {}).get("nominal") == "plant"
    assert traj.status == "ok", traj.failure
    assert traj.n * traj.dt == pytest.approx(exp.run.duration_s, abs=traj.dt)
    assert np.all(np.isfinite(traj.x))


@pytest.mark.parametrize(("scenario", "name", "weights"), CASES)
def test_a_rig_controller_tracks_each_angle_within_half_the_error_of_holding_still(
    scenario, name, weights, runs
):
    exp, traj, _ = runs(scenario, name, weights)
    rmse = np.sqrt(np.mean((traj.r - traj.x[:, :2]) ** 2, axis=0))
    hold = _hold_rmse(exp, traj)
    assert np.all(hold > 0.1)  # the scenario moves both angles by a tenth of a radian or more
    assert np.all(rmse <= HALF * hold), f"RMSE {rmse} rad against holding still's {hold} rad"


@pytest.mark.parametrize(("scenario", "name", "weights"), CASES)
def test_a_rig_controller_commands_voltages_within_the_rigs_range(scenario, name, weights, runs):
    _, traj, _ = runs(scenario, name, weights)
    for u in (traj.u_cmd, traj.u_applied):
        assert np.all(np.isfinite(u))
        assert np.abs(u).max() <= U_LIMIT_V + 1e-12


def _replay(exp: Experiment, cc: ControllerConfig, traj: Trajectory) -> Any:
    """Replay the run's measurements through a fresh controller; return (u, CPU time [s])."""
    m = len(traj.ctrl_index)
    u = np.empty((m, 2))
    cpu = np.empty(m)
    clock = time.thread_time
    # One BLAS thread for the design and the steps, as run_controller: the same floats.
    with threadpool_limits(limits=1, user_api="blas"):
        ctrl = build_controller(exp, cc, ROOT)
        ctrl.reset(traj.y[0])
        for j, k in enumerate(traj.ctrl_index.tolist()):
            t0 = clock()
            u[j] = ctrl.step(float(traj.t[k]), traj.y[j], traj.r[k])
            cpu[j] = clock() - t0
    return ctrl, u, cpu


@pytest.mark.parametrize(("scenario", "name", "weights"), CASES)
def test_a_rig_controller_keeps_its_control_periods_compute_deadline(scenario, name, weights, runs):
    exp, traj, cc = runs(scenario, name, weights)
    ctrl, u, cpu = _replay(exp, cc, traj)
    # The replay is the run's computation: the same commands at every control instant.
    assert np.array_equal(u, traj.u_cmd[traj.ctrl_index])
    period = float(ctrl.params.control_period_s)
    every = int(round(period / traj.control_period_s))
    assert every >= 1 and abs(every * traj.control_period_s - period) < 1e-9
    updates, wall = cpu[::every], traj.compute_time_s[::every]
    assert len(updates) == -(-len(cpu) // every) and np.all(np.isfinite(wall))
    p99 = float(np.percentile(updates, 99))
    assert p99 <= period, f"CPU p99 {p99 * 1e3:.2f} ms of {len(updates)} updates, {period} s"
    p50 = float(np.median(wall))
    assert p50 <= 0.1 * period, f"median update {p50 * 1e3:.2f} ms (wall), period {period} s"

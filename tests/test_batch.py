"""Lockstep batches (trms_sim.batch): each member equals its run alone, and ends alone.

The truth is the per-run loop, :func:`trms_sim.loop.run_closed_loop`, on the same plant,
controller and reference built afresh: batched results must equal it to 1e-12 (relative to
max(1, |value|)) in every array of the trajectory but the compute times, on the paper plant
under the gust_rejection study's random mismatch and gust draws (``gust_hold``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from benchmarks.bench_batch import Member, shared_controllers, study_members
from trms_sim.batch import LockstepPool, check_batchable, run_batch
from trms_sim.config import dump_toml, resolved_config
from trms_sim.controller import Controller, ControllerBatch, TelemetryField
from trms_sim.loop import run_closed_loop
from trms_sim.model import nominal_model
from trms_sim.plant import Plant
from trms_sim.trajectory import Trajectory

TOL = 1e-12
ARRAYS = ("x", "r", "u_cmd", "u_applied", "thrust", "d_true", "tau_ext", "y", "x_hat",
          "d_hat", "cost")  # fmt: skip


def alone(m: Member) -> Trajectory:
    """The member's run through the per-run loop."""
    return run_closed_loop(
        m.plant(), m.controller(), m.references(), m.exp.run.duration_s,
        control_period_steps=m.exp.control_period_steps, x0=m.x0, limits=m.limits,
    )  # fmt: skip


def together(members: list[Member], share: bool = True, **kw: Any) -> list[Trajectory]:
    """The members' runs as one lockstep batch (one controller per design, if ``share``)."""
    exp = members[0].exp
    ctrls = shared_controllers(members) if share else [m.controller() for m in members]
    return run_batch(
        [m.plant() for m in members], ctrls,
        [m.references() for m in members], exp.run.duration_s,
        control_period_steps=exp.control_period_steps, x0=[m.x0 for m in members],
        limits=members[0].limits, **kw,
    ).trajectories  # fmt: skip


def worst_difference(a: Trajectory, b: Trajectory) -> float:
    """The largest |a − b| / max(1, |b|) over every array (NaN where both are NaN)."""
    assert (a.status, a.failure) == (b.status, b.failure)
    pairs = [(getattr(a, f), getattr(b, f)) for f in ARRAYS]
    assert a.telemetry.keys() == b.telemetry.keys()
    pairs += [(a.telemetry[k], b.telemetry[k]) for k in b.telemetry]
    worst = 0.0
    for x, y in pairs:
        assert (x is None) == (y is None)
        if x is None:
            continue
        assert x.shape == y.shape
        assert np.array_equal(np.isnan(x), np.isnan(y))
        if x.size:
            worst = max(worst, float(np.nanmax(np.abs(x - y) / np.maximum(1.0, np.abs(y)))))
    return worst


@pytest.fixture(autouse=True)
def one_blas_thread():
    # As run_controller: the per-run truth with one BLAS thread, so its sums are fixed.
    with threadpool_limits(limits=1, user_api="blas"):
        yield


@pytest.mark.parametrize(
    ("controller", "replace", "k", "share"),
    [
        ("dob_mpc", None, 1, True),
        ("dob_mpc", None, 3, True),
        ("dob_mpc", None, 3, False),
        ("impc", None, 3, True),
        ("dob_mpc", {"type": "lqi"}, 3, True),
    ],
    ids=["dob_mpc-K1", "dob_mpc-K3", "dob_mpc-K3-distinct", "impc-K3", "lqi-K3"],
)
def test_a_batch_equals_its_members_run_one_at_a_time(controller, replace, k, share):
    members = study_members(controller, k, 5.0, replace=replace)
    batched = together(members, share)
    singles = [alone(m) for m in members]
    assert all(t.status == "ok" for t in singles)
    # The gusts of 4 s and 4.5 s act: the runs differ from each other (the draws differ).
    assert np.any(singles[0].tau_ext != 0)
    if k > 1:
        assert not np.array_equal(singles[0].x, singles[1].x)
    for a, b in zip(batched, singles, strict=True):
        assert worst_difference(a, b) <= TOL


def test_an_impc_batch_solves_qps_where_the_bounds_bind_and_still_equals_the_runs():
    # One member starts at rest, away from x_d: its move there saturates the rotors, so its
    # steps go to its own QP solves while the other's take the vectorised shortcut.
    members = study_members("impc", 2, 3.0)
    data = resolved_config(members[1].exp, members[1].base_dir, [members[1].cc.name])
    data["plant"]["initial_angles_rad"] = [0.0, 0.0]
    group = [members[0], Member(dump_toml(data), members[1].base_dir, None)]
    singles = [alone(m) for m in group]
    assert np.any(singles[1].telemetry["solver/used_shortcut"] == 0)  # QPs were solved
    assert np.all(singles[0].telemetry["solver/used_shortcut"] == 1)
    for a, b in zip(together(group), singles, strict=True):
        assert worst_difference(a, b) <= TOL


@pytest.mark.parametrize("controller", ["dob_mpc", "impc"])
def test_a_member_that_diverges_ends_alone_and_the_others_run_on(controller):
    members = study_members(controller, 3, 5.0)
    # Member 1: a pitch gust far beyond the rotors' authority tips the beam over (the IMPC's
    # row then solves its own QPs, and once retired leaves the others' rows as they were).
    wild = scaled_gust(members[1], 40.0)
    group = [members[0], wild, members[2]]
    singles = [alone(m) for m in group]
    assert [t.status for t in singles] == ["ok", "diverged", "ok"]
    assert "runaway" in (singles[1].failure or "")
    if controller == "impc":  # its rotors saturate before it tips: QPs were solved
        assert np.any(singles[1].telemetry["solver/used_shortcut"] == 0)
    batched = together(group)
    assert len(batched[1].t) == len(singles[1].t) < len(batched[0].t)
    for a, b in zip(batched, singles, strict=True):
        assert worst_difference(a, b) <= TOL


def scaled_gust(m: Member, amplitude_nm: float) -> Member:
    """The member with its pitch gust (at 4.5 s) of ``amplitude_nm`` [N·m] instead."""
    data = resolved_config(m.exp, m.base_dir, [m.cc.name])
    data["disturbances"][1]["parameters"]["amplitude_Nm"] = amplitude_nm
    return Member(dump_toml(data), m.base_dir, None)


class Flaky(Controller):
    """A proportional law that raises at ``fail_at_s`` (None: never)."""

    key = "flaky_test"
    telemetry_fields = (TelemetryField("e1", "rad", "the x1 error"),)

    def __init__(self, nominal, fail_at_s=None):
        super().__init__(nominal, None)
        self.fail_at_s = fail_at_s

    def reset(self, y0=None):
        self.e = 0.0

    def step(self, t, y, r):
        if self.fail_at_s is not None and t >= self.fail_at_s:
            raise RuntimeError("flaky by design")
        self.e = float(r[0] - y[0])
        return np.array([2.0 * self.e, 3.0 * (r[1] - y[1])])

    def telemetry(self):
        return {"e1": self.e}


def test_a_member_whose_controller_raises_ends_alone_with_its_exception():
    nom = nominal_model()

    def refs(t):
        return np.column_stack([0.2 * np.ones_like(t), 0.1 * np.ones_like(t)])

    fails = [None, 0.3, None]
    singles = [
        run_closed_loop(Plant("trms"), Flaky(nom, f), refs, 1.0, control_period_steps=10)
        for f in fails
    ]
    res = run_batch(
        [Plant("trms") for _ in fails], [Flaky(nom, f) for f in fails], [refs] * 3, 1.0,
        control_period_steps=10,
    )  # fmt: skip
    assert isinstance(res.errors[1], RuntimeError) and res.errors[1].__traceback__ is not None
    assert res.errors[0] is None and res.errors[2] is None
    assert singles[1].status == "failed" and "flaky by design" in (singles[1].failure or "")
    # The batch words it as the engine does: "failed", the exception's traceback kept.
    assert [tr.status for tr in res.trajectories] == [tr.status for tr in singles]
    assert "flaky by design" in res.trajectories[1].meta["traceback"]
    for a, b in zip(res.trajectories, singles, strict=True):
        assert worst_difference(a, b) <= TOL


def test_the_default_batch_loops_over_its_members_and_keeps_their_telemetry_per_row():
    nom = nominal_model()
    batch = Controller.batched([Flaky(nom), Flaky(nom)])
    assert type(batch) is ControllerBatch
    batch.reset(np.zeros((2, 6)))
    U = batch.step_batch(0.0, np.zeros((2, 6)), np.array([[0.1, 0.0], [0.3, 0.0]]))
    np.testing.assert_array_equal(U, [[0.2, 0.0], [0.6, 0.0]])
    np.testing.assert_array_equal(batch.telemetry_batch()["e1"], [0.1, 0.3])


def test_a_rig_plant_cannot_join_a_batch():
    with pytest.raises(ValueError, match="rig"):
        check_batchable([Plant("trms"), Plant("trms_rig")])


def test_a_pool_is_reused_across_batches():
    members = study_members("dob_mpc", 2, 0.2)
    with LockstepPool(members[0].plant().model, 2) as pool:
        first = together(members, pool=pool)
        second = together(members, pool=pool)
    for a, b in zip(first, second, strict=True):
        assert worst_difference(a, b) == 0.0


def test_each_simulation_of_a_batch_runs_on_its_own_plants_model_field_for_field():
    import mujoco.batch

    from trms_sim.batch import _Physics

    # The truth: each plant's own compiled model (its mismatch applied by Plant).
    plants = [m.plant() for m in study_members("dob_mpc", 3, 1.0)]
    assert not np.array_equal(plants[0].model.body_mass, plants[1].model.body_mass)
    phys = _Physics(plants, 1)
    checked = 0
    for i, p in enumerate(plants):
        got = phys.sim.get_model(i)
        for name in sorted(mujoco.batch.MODEL_FIELDS):
            want = getattr(p.model, name, None) if "." not in name else None
            if isinstance(want, np.ndarray):
                assert np.array_equal(getattr(got, name), want), (i, name)
                checked += 1
        assert got.opt.timestep == p.model.opt.timestep
    assert checked > 3 * 100  # most of MjModel's arrays, not a handful


def test_a_batch_held_between_control_instants_under_gusts_equals_its_members():
    # Control every 10 physics steps (run.control_period_s = 10 ms, the LQI designed for
    # it): the batch rolls the plants 10 steps per call, with the gusts' torques changing
    # within them, and checks runaways between instants.
    members = []
    for m in study_members("dob_mpc", 2, 5.0, replace={"type": "lqi"}):
        data = resolved_config(m.exp, m.base_dir, [m.cc.name])
        data["run"]["control_period_s"] = 0.01
        members.append(Member(dump_toml(data), m.base_dir, None))
    assert members[0].exp.control_period_steps == 10
    singles = [alone(m) for m in members]
    assert [t.status for t in singles] == ["ok", "ok"]
    assert np.any(singles[0].tau_ext != 0)
    batched = together(members, share=False)
    for a, b in zip(batched, singles, strict=True):
        assert len(a.ctrl_index) == 500
        assert worst_difference(a, b) <= TOL

"""The closed-loop runner: timing, zero-order hold, divergence, and third-party controllers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trms_sim import controller as base
from trms_sim.controller import Controller
from trms_sim.loop import DivergenceLimits, run_closed_loop
from trms_sim.model import nominal_model
from trms_sim.plant import Plant
from trms_sim.trajectory import Trajectory


class Recorded(Controller):
    """Returns a fixed schedule of inputs and remembers what it was shown."""

    def __init__(self, nominal, u_of_t, params=None):
        super().__init__(nominal, params)
        self.u_of_t = u_of_t
        self.seen: list[tuple[float, np.ndarray, np.ndarray]] = []

    def reset(self, y0=None):
        self.seen.clear()
        self.tel = {"calls": 0.0}

    def step(self, t, y, r):
        self.seen.append((t, y.copy(), r.copy()))
        self.tel["calls"] += 1
        return self.u_of_t(t)

    def telemetry(self):
        return self.tel


def zero_refs(t):
    return np.zeros((len(t), 2))


def test_the_controller_sees_the_state_at_its_instant_and_its_input_is_held():
    plant = Plant()
    ctrl = Recorded(plant.nominal, lambda t: np.array([np.sin(t * 50), -2.0 - t]))
    traj = run_closed_loop(
        plant, ctrl, zero_refs, 0.05, control_period_steps=5, x0=[0.1, 0.2, 0, 0]
    )
    assert traj.status == "ok" and traj.n == 50 and len(traj.ctrl_index) == 10
    for j, (t, y, _) in enumerate(ctrl.seen):
        k = traj.ctrl_index[j]
        assert t == pytest.approx(traj.t[k], abs=1e-15)
        assert np.array_equal(y[:4], traj.x[k])
    # Zero-order hold: the command changes only at control instants.
    changes = np.flatnonzero(np.any(np.diff(traj.u_cmd, axis=0) != 0, axis=1)) + 1
    assert set(changes) <= set(traj.ctrl_index)
    assert np.array_equal(traj.telemetry["calls"], np.arange(1, 11, dtype=float))


def test_the_loop_reproduces_the_plant_stepped_by_hand():
    u_of_t = lambda t: np.array([3 * np.cos(7 * t), -2.5 + np.sin(3 * t)])  # noqa: E731
    plant = Plant()
    traj = run_closed_loop(plant, Recorded(plant.nominal, u_of_t), zero_refs, 0.2)
    ref = Plant()
    ref.reset()
    for k in range(traj.n):
        assert np.array_equal(ref.state, traj.x[k])
        ref.step(u_of_t(traj.t[k]))
        assert np.allclose(ref.true_disturbance, traj.d_true[k], rtol=1e-12, atol=1e-12)


def test_a_runaway_stops_the_run_and_keeps_what_came_before():
    plant = Plant()
    # Full negative u2 lifts the beam until it passes the vertical.
    ctrl = Recorded(plant.nominal, lambda t: np.array([0.0, -15.0]))
    traj = run_closed_loop(plant, ctrl, zero_refs, 5.0)
    assert traj.status == "diverged"
    assert "runaway, |x2|" in traj.failure and "exceeds 1.57" in traj.failure
    assert 0 < traj.n < 5000
    assert np.all(np.abs(traj.x[:, 1]) <= np.pi / 2)
    assert np.all(np.isfinite(traj.d_true)) and np.all(np.isfinite(traj.u_applied))


def test_a_controller_that_raises_or_returns_nan_fails_the_run_with_its_cause_and_traceback():
    plant = Plant()

    def bad(t):
        if t > 0.01:
            raise RuntimeError("solver exploded")
        return np.zeros(2)

    traj = run_closed_loop(plant, Recorded(plant.nominal, bad), zero_refs, 1.0)
    # A controller bug is "failed", not "diverged": the plant did nothing wrong.
    assert traj.status == "failed" and "RuntimeError: solver exploded" in traj.failure
    assert traj.n == 11  # the steps before the raising call (t = 0.011 s) are kept
    # The traceback is kept, down to the line that raised in the controller's code.
    tb = traj.meta["traceback"]
    assert tb.startswith("Traceback") and 'raise RuntimeError("solver exploded")' in tb
    traj = run_closed_loop(
        plant, Recorded(plant.nominal, lambda t: np.array([np.nan, 0])), zero_refs, 1.0
    )
    assert traj.status == "failed" and "invalid input" in traj.failure and traj.n == 0


def test_custom_divergence_limits_apply():
    plant = Plant()
    ctrl = Recorded(plant.nominal, lambda t: np.array([-15.0, -2.5]))
    traj = run_closed_loop(plant, ctrl, zero_refs, 3.0, limits=DivergenceLimits(max_abs_x1_rad=0.1))
    assert traj.status == "diverged" and "|x1|" in traj.failure


def test_a_bad_control_period_or_duration_is_rejected():
    plant = Plant()
    ctrl = Recorded(plant.nominal, lambda t: np.zeros(2))
    with pytest.raises(ValueError, match="control_period_steps"):
        run_closed_loop(plant, ctrl, zero_refs, 1.0, control_period_steps=0)
    with pytest.raises(ValueError, match="shorter than one physics step"):
        run_closed_loop(plant, ctrl, zero_refs, 1e-5)


def test_a_trajectory_round_trips_through_its_npz_sidecar(tmp_path):
    plant = Plant()
    traj = run_closed_loop(
        plant,
        Recorded(plant.nominal, lambda t: np.array([1.0, -3.0])),
        zero_refs,
        0.1,
        meta={"experiment": "x", "seed": 3},
    )
    back = Trajectory.load(traj.save(tmp_path / "t.npz"))
    for f in Trajectory.PHYSICS_FIELDS + Trajectory.CONTROL_FIELDS:
        assert np.array_equal(getattr(back, f), getattr(traj, f), equal_nan=True)
    assert back.telemetry.keys() == traj.telemetry.keys()
    assert back.meta == traj.meta and back.status == traj.status and back.dt == traj.dt


def test_a_third_party_controller_registers_through_its_entry_point_like_a_builtin(
    installed_example,
):
    reg = base.registry()
    assert "pd" in reg and reg["pd"].__module__ == "pd_controller"
    plant = Plant()
    ctrl = base.make("pd", nominal_model(), {"natural_frequency_rad_s": 5.0})
    r = np.array([0.3, 0.2])
    traj = run_closed_loop(plant, ctrl, lambda t: np.tile(r, (len(t), 1)), 4.0)
    assert traj.status == "ok"
    # The example is a real controller: it settles on the reference.
    assert np.allclose(traj.x[-1, :2], r, atol=0.01)
    with pytest.raises(base.ControllerError, match="valid parameters: natural_frequency"):
        base.make("pd", nominal_model(), {"wn": 5.0})


@pytest.mark.parametrize(
    ("bad_u", "cause"),
    [
        (np.zeros((2, 1)), "u of shape (2, 1), expected (2,)"),
        (np.zeros(3), "u of shape (3,), expected (2,)"),
        ([0.1, 0.2, 0.3], "u of shape (3,), expected (2,)"),
        (None, "u of shape (), expected (2,)"),
        ("up", "u = 'up' (str), expected 2 numbers (u1, u2) [N]"),
        ([0.1, [0.2, 0.3]], "expected 2 numbers (u1, u2) [N]"),
    ],
)
def test_a_wrong_shaped_input_ends_the_run_as_failed_with_its_cause_and_is_recorded(
    tmp_path, bad_u, cause
):
    from trms_sim import recording as rc

    plant = Plant()
    # Good inputs for the first 0.1 s, then the bad return: what came before is kept.
    ctrl = Recorded(plant.nominal, lambda t: np.zeros(2) if t < 0.1 - 1e-9 else bad_u)
    path = tmp_path / "bad_u.rrd"
    rec = rc.Recorder(path, recording_name="bad_u", min_send_interval_s=0.0)
    traj = run_closed_loop(plant, ctrl, zero_refs, 1.0, recorder=rec)
    assert traj.status == "failed"
    assert traj.failure.startswith("t = 0.100 s: the controller returned ")
    assert cause in traj.failure
    assert traj.n == 100 and np.all(np.isfinite(traj.u_cmd))
    prov = rc.read_provenance(path)
    assert prov["status"] == "failed" and prov["failure"] == traj.failure
    assert len(rc.read_recording(path)["plant/state/x1"][0]) == 100


def test_a_list_of_two_numbers_is_a_valid_input():
    plant = Plant()
    traj = run_closed_loop(plant, Recorded(plant.nominal, lambda t: [0.0, 0.0]), zero_refs, 0.05)
    assert traj.status == "ok" and traj.n == 50
    np.testing.assert_array_equal(traj.u_cmd, 0.0)


class _Keeper:
    """A recorder (the loop's RecorderLike) that keeps the trajectory it was sent."""

    def __init__(self):
        self.traj: Trajectory | None = None
        self.logged: list[tuple[int, int]] = []
        self.finished: tuple[str, str | None] | None = None

    def start(self, traj, model=None):
        self.traj = traj

    def log(self, traj, start, stop):
        self.traj = traj
        self.logged.append((start, stop))

    def finish(self, status, failure):
        self.finished = (status, failure)

    def close(self):
        pass


def _interrupted_run(at_event: int | None):
    """Run 0.15 s in 25-step chunks (six chunks, as a run of any length is many); raise
    KeyboardInterrupt at the loop's ``at_event``-th line event (None: no interrupt).

    Returns (keeper, exception, line events seen, the events that first reached the engine's
    stepping (``_advance``) and its clean-up (``_keep``)).
    """
    import inspect
    import linecache
    import sys

    from trms_sim.engine import buffer, closed_loop

    # The engine's files: its stepping and its writes of chunks into the arrays.
    files = {closed_loop.__file__, buffer.__file__}
    loop_file = closed_loop.__file__
    src, first_line = inspect.getsourcelines(closed_loop.ClosedLoop._advance)
    try_line = first_line + next(
        i for i, line in enumerate(src) if line.strip() == "pending = self._pending"
    )
    src, first_line = inspect.getsourcelines(closed_loop.ClosedLoop._keep)
    fin_line = first_line + next(i for i, line in enumerate(src) if "stop, ch, b =" in line)

    u_of_t = lambda t: np.array([2.0 + np.sin(20 * t), -1.0 + t])  # noqa: E731
    plant = Plant()
    keeper = _Keeper()
    seen = [0, 0, 0]
    raised: list[int] = []

    def trace(frame, event, arg):
        if frame.f_code.co_filename not in files:
            return None
        if event == "line":
            seen[0] += 1
            here = frame.f_code.co_filename == loop_file
            if here and frame.f_lineno == try_line and not seen[1]:
                seen[1] = seen[0]
            if here and frame.f_lineno == fin_line and not seen[2]:
                seen[2] = seen[0]
            if at_event is not None and seen[0] >= at_event and not raised:
                # Not on a `try:` line: an exception raised there by a trace function skips
                # the enclosing `finally` in CPython 3.11, an artefact of tracing (a real
                # signal is delivered at a call or a jump, never at that no-op).
                if linecache.getline(frame.f_code.co_filename, frame.f_lineno).strip() != "try:":
                    raised.append(seen[0])
                    raise KeyboardInterrupt
        return trace

    caught = None
    sys.settrace(trace)
    try:
        run_closed_loop(
            plant,
            Recorded(plant.nominal, u_of_t),
            zero_refs,
            0.15,
            x0=[0.1, 0.2, 0.0, 0.0],
            recorder=keeper,
            chunk_s=0.025,
        )
    except BaseException as exc:  # noqa: BLE001 - the exception is the point
        caught = exc
    finally:
        sys.settrace(None)
    return keeper, caught, seen[0], seen[1], seen[2]


def test_an_interrupt_anywhere_in_the_loop_keeps_a_prefix_of_the_uninterrupted_run():
    # An interrupt (Ctrl-C, SIGTERM) can arrive at any line, inside a chunk's write into the
    # arrays included. Whatever it hits, the loop must re-raise the interrupt itself (not a
    # shape error of half-written buffers), and what it recorded must be the uninterrupted
    # run's first steps exactly.
    full, exc, _, first, last = _interrupted_run(None)
    assert exc is None and full.finished == ("ok", None)
    ref = full.traj
    assert ref is not None and ref.n == 150
    # Every 29th line event: a few hundred interrupt points over the whole run, in the chunk
    # writes and at the chunk edges as well as in ordinary steps (29 is prime to the events
    # of a step, so the points fall on every line of it). Each point reruns the loop up to
    # it under the tracer: the cost grows with the square of the run's length, which is why
    # the run is short and cut in small chunks.
    # From the loop's `try` to its `finally`: before, nothing is computed or recorded;
    # after, the run is complete (an interrupt in the clean-up is not this test's case).
    points = range(first + 1, last, 29)
    assert len(points) > 300
    for at in points:
        keeper, exc, *_ = _interrupted_run(at)
        assert isinstance(exc, KeyboardInterrupt), f"event {at}: {exc!r}"
        assert keeper.finished is not None and keeper.finished[0] == "diverged"
        # What the recorder was sent: the rows of its last log call.
        n = keeper.logged[-1][1] if keeper.logged else 0
        assert n < ref.n, at
        tr = keeper.traj
        assert tr is not None
        for name in ("x", "u_cmd", "u_applied", "thrust"):
            assert np.array_equal(getattr(tr, name)[:n], getattr(ref, name)[:n]), (at, name)
        # d_true is a matrix product over a chunk's rows: a shorter last chunk may sum in
        # another order (BLAS), so it agrees to round-off, not bit for bit.
        np.testing.assert_allclose(tr.d_true[:n], ref.d_true[:n], rtol=1e-12, atol=1e-12)
        m = int(np.searchsorted(tr.ctrl_index, n))
        assert np.array_equal(tr.y[:m], ref.y[:m]) and np.array_equal(
            tr.telemetry["calls"][:m], ref.telemetry["calls"][:m]
        ), at
        # The recorder was sent consecutive, gap-free ranges ending at the kept length.
        if keeper.logged:
            assert keeper.logged[0][0] == 0 and keeper.logged[-1][1] == n
            assert all(
                a[1] == b[0] for a, b in zip(keeper.logged[:-1], keeper.logged[1:], strict=True)
            )


@pytest.mark.parametrize("key", ["impc", "dob_mpc"])
def test_a_run_triggers_no_garbage_collection_inside_the_timed_controller_calls(key):
    # The loop keeps its per-step values in flat lists of floats: a container kept per step
    # would trip the cyclic collector every few hundred steps, and a full collection of this
    # process's heap (milliseconds) lands inside whichever controller call is being timed.
    # Before the flat lists, a 10 s paper_step run saw 54 young, 5 middle and 1 full
    # collection, and a 20 ms compute time from one of them.
    import gc

    from trms_sim.config import load_experiment
    from trms_sim.experiment import build_controller, build_plant, build_references

    root = Path(__file__).resolve().parent.parent
    exp, _ = load_experiment(root / "experiments" / "paper_step.toml")
    cc = next(c for c in exp.controllers if c.name == key)
    plant, refs = build_plant(exp), build_references(exp)
    controller = build_controller(exp, cc)
    gc.collect()  # start from empty young generations
    before = [s["collections"] for s in gc.get_stats()]
    traj = run_closed_loop(plant, controller, refs, exp.run.duration_s)
    after = [s["collections"] for s in gc.get_stats()]
    assert traj.status == "ok" and traj.n == 10_000
    assert [a - b for a, b in zip(after, before, strict=True)] == [0, 0, 0]

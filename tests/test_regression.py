"""Closed-loop numbers pinned against regression: RMSE and IAE on the paper plant and the rig.

The paper scenarios with the paper's two controllers, and the first 20 s of the real-rig step
with each controller that flies the rig (the LQI, the IMPC and the DOB-MPC designed on the
plant: ``tests.pins.RIG_RUNS``, ``RIG_CONTROLLERS``).

The values were computed once and live in tests/pinned/closed_loop.json (never in this file).
Tolerance: 1e-6 relative; the runs are deterministic (run_controller pins BLAS to one thread),
so any larger change is a change of behaviour. If it is intended, run
``python -m tests.pins --update`` (or ``make pins``) and commit the file with the change: the
diff then shows the old and the new values. One run per scenario serves the whole module (the
paper scenarios' serve tests/test_docs_current.py too: tests/support/shared_runs.py).
"""

from __future__ import annotations

import math

import pytest

from tests import pins

KEYS = pins.keys()


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> dict[str, float]:
    # The paper scenarios' runs are the session's shared ones (tests/test_docs_current.py
    # reads them too; their metrics.json, the same metrics as pins.run_scenario's); the short
    # rig runs are this module's own.
    from tests.support.shared_runs import paper_results

    paper = paper_results(tmp_path_factory)
    runs = {s: paper[s].metrics for s in pins.SCENARIOS}
    runs |= {s: pins.run_scenario(s) for s in pins.RIG_RUNS}
    return pins.pinned_values(runs)


def test_the_pinned_file_holds_exactly_the_pinned_quantities_and_its_tolerance():
    doc = pins.PINNED.read_text()
    assert set(pins.load()) == set(KEYS)
    assert all(math.isfinite(v) and v > 0 for v in pins.load().values())
    assert '"relative_tolerance": 1e-06' in doc and pins.RTOL == 1e-6


@pytest.mark.parametrize("key", KEYS)
def test_the_closed_loop_metric_equals_its_pinned_value(key, fresh):
    old, new = pins.load()[key], fresh[key]
    assert math.isclose(new, old, rel_tol=pins.RTOL, abs_tol=0.0), (
        f"{key}: pinned {old!r}, now {new!r} (relative change {abs(new - old) / old:.3g}); "
        f"if intended: {pins.COMMAND}"
    )


def test_the_updater_reports_a_move_beyond_the_tolerance_with_the_old_and_new_value():
    old = {"a": 1.0, "b": 2.0, "c": 3.0}
    new = {"a": 1.0 + 0.5e-6, "b": 2.0 * (1 + 2e-6), "d": 4.0}
    lines = pins.differences(new, old)
    assert len(lines) == 3
    assert lines[0].startswith("b: pinned 2.0, now 2.000004")
    assert "relative change 2e-06" in lines[0]
    assert lines[1] == "c: pinned 3.0, now None" and lines[2] == "d: pinned None, now 4.0"


def test_the_updater_keeps_a_value_that_held_and_rewrites_only_what_moved_or_is_new():
    old = {"a": 1.0, "b": 2.0, "gone": 5.0}
    new = {"a": 1.0 + 0.5e-6, "b": 2.0 * (1 + 2e-6), "c": 3.0}
    assert pins.kept(new, old) == {"a": 1.0, "b": 2.0 * (1 + 2e-6), "c": 3.0}

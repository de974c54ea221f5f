"""The benchmark runner's quick mode: every section runs and yields finite numbers.

No timing is asserted: this machine is shared and its timings say nothing about correctness.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.support.waiting import HANG_S

ROOT = Path(__file__).resolve().parent.parent

SECTIONS = (
    "environment",
    "layers",
    "per_step",
    "solvers",
    "peers",
    "scaling",
    "blas_threads",
    "gc",
    "memory",
    "e2e",
    "env",
    "profile",
    "sweeps",
    "rig",
    "targets",
)
# Sections whose every leaf must be a finite number (or a string/bool label).
NUMERIC = ("layers", "per_step", "solvers", "scaling", "gc", "memory", "e2e", "env", "rig")


def _leaves(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{path}[{i}]")
    else:
        yield path, obj


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    out, docs = tmp / "bench-quick.json", tmp / "performance.md"
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.run", "--quick", "--out", str(out), "--docs", str(docs)],
        cwd=ROOT,
        # The default BLAS pool, as `make bench` has it: its blas section measures that pool
        # (tests/conftest.py gives the suite's processes one thread).
        env={k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"},
        capture_output=True,
        text=True,
        timeout=3 * HANG_S,  # the quick benchmarks at a load of 16: only a hang takes longer
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), docs.read_text()


def test_every_section_present(quick):
    doc, _ = quick
    assert doc["quick"] is True
    assert doc["failed_sections"] == {}
    for name in SECTIONS:
        assert name in doc, name


@pytest.mark.parametrize("section", NUMERIC)
def test_numeric_sections_are_finite(quick, section):
    doc, _ = quick
    leaves = list(_leaves(doc[section]))
    numbers = [v for _, v in leaves if isinstance(v, int | float) and not isinstance(v, bool)]
    assert numbers, f"{section} has no numbers"
    for path, v in leaves:
        assert v is not None, f"{section}{path} is missing (non-finite)"
        if isinstance(v, float):
            assert math.isfinite(v), f"{section}{path} = {v}"


def test_key_numbers(quick):
    doc, _ = quick
    for scen in ("paper_step", "paper_circle"):
        L = doc["layers"][scen]
        for layer in ("bare", "floor", "plant", "loop_zero", "impc", "dob_mpc", "impc+record"):
            assert L[layer]["wall_s"] > 0 and L[layer]["ratio_to_bare"] > 0
        for key in ("impc", "dob_mpc"):
            s = doc["per_step"][scen][key]
            assert s["n"] > 0 and 0 < s["p50_us"] <= s["p99_us"] <= s["max_us"]
    var = doc["solvers"]["variants"]
    assert {"daqp", "osqp", "daqp no-shortcut", "daqp no-split"} <= set(var)
    # The quick scenario moves the steps early so that the constrained paths run.
    assert var["daqp"]["solver_step_fraction"] > 0
    assert var["daqp"]["max_abs_diff_vs_daqp_N"] == 0.0  # the replay reproduces the run
    assert doc["solvers"]["solver_only"]["daqp (split, n=100 per block)"]["steps"] > 0
    assert [r["N"] for r in doc["scaling"]["rows"]] == [10, 20]
    assert set(doc["memory"]) == {"impc", "impc+record", "dob_mpc", "dob_mpc+record"}
    assert doc["memory"]["impc+record"]["rrd_bytes"] > 0
    assert "trms run" in doc["e2e"]["wall_s"]
    from benchmarks.common import RERUN_FIXED
    from benchmarks.targets import RAISED

    assert doc["e2e"]["wall_s"][RERUN_FIXED] > 0  # Rerun's fixed cost, beside the run
    # The raised loop target says what bounds it: the least closed loop, in the same run.
    loop_rows = [r for r in doc["targets"] if r["target"].startswith("run_closed_loop u = 0")]
    raised = [r for r in loop_rows if r["target"].endswith(RAISED)]
    assert len(raised) == 2 and all("least closed loop" in r["bound"] for r in raised)
    assert "impc.rrd" in doc["e2e"]["outputs"]
    assert "skipped" in doc["peers"]  # quick mode runs no peers
    # The plans' layers: the same recording with and without the plans; the plans add bytes.
    for key in ("impc", "dob_mpc"):
        L = doc["layers"]["paper_step"]
        assert L[f"{key}+record"]["rrd_bytes"] > L[f"{key}+record_no_plans"]["rrd_bytes"] > 0
    assert any("recording with plans / without" in r["target"] for r in doc["targets"])
    # The env section: both control periods, each with the plant floor and the env's time.
    periods = doc["env"]["periods"]
    assert [p["control_period_steps"] for p in periods] == [1, 5]
    for p in periods:
        assert min(p["median_s"].values()) > 0
    # The profiles: each loop's top functions, and the imports of a run, slowest first.
    prof = doc["profile"]
    for key in ("loop_zero", "impc", "dob_mpc"):
        top = prof["loops"][key]["top"]
        assert top and all(a["own_s"] >= b["own_s"] for a, b in zip(top, top[1:], strict=False))
    assert any("step" in r["function"] for r in prof["loops"]["impc"]["top"])
    imports = [r["package"] for r in prof["imports"]["top"]]
    assert {"mujoco", "trms_sim"} <= set(imports)
    # The real rig: each rig controller on trms_rig and on trms, its updates at its own period
    # (one per period over the quick scenario's 1 s, the first call included).
    rig = doc["rig"]["scenarios"]["rig_step"]
    assert set(rig["controllers"]) == {"lqi", "impc", "dob_mpc"}  # the shipped rig_step's
    for c in rig["controllers"].values():
        u, period = c["trms_rig"]["updates"], c["trms_rig"]["control_period_s"]
        assert period > 1e-3 and abs(u["n"] - rig["simulated_s"] / period) <= 1
        assert 0 < u["p50_us"] <= u["p99_us"] <= u["max_us"]
        assert c["period_fraction"]["p99"] == pytest.approx(u["p99_us"] * 1e-6 / period)
        assert c["wall_ratio"] == pytest.approx(c["trms_rig"]["wall_s"] / c["trms"]["wall_s"])
    rows = [r for r in doc["targets"] if r["target"].startswith("trms_rig run / trms run")]
    assert len(rows) == len(rig["controllers"]) and all(r["limit"] == 2.0 for r in rows)


def test_targets_rows(quick):
    doc, _ = quick
    rows = doc["targets"]
    assert len(rows) >= 10
    for r in rows:
        if r["measured"] is None:
            assert r["met"] is None and r["bound"]  # says why it was not measured
        else:
            assert math.isfinite(r["measured"]) and isinstance(r["met"], bool)


def test_docs_blocks_written(quick):
    from benchmarks.report import BLOCKS

    _, text = quick
    for name in BLOCKS:
        assert f"<!-- BEGIN GENERATED: {name} (" in text
        assert f"<!-- END GENERATED: {name} -->" in text


def test_the_vector_env_block_gives_each_env_beside_the_native_one_and_the_reset_margins():
    from benchmarks.report import vector_env_block

    assert "No vector-env results" in vector_env_block({"vector_env": {"available": False}})
    doc = {
        "vector_env": {
            "available": True,
            "path": "benchmarks/results/bench_env_vector.json",
            "machine": {"commit": "abc", "load_average_start": [1.0], "load_average_end": [2.0]},
            "reset_calls": 10,
            "reset_s": {"env": 1.5e-4, "plant_reset": 1.0e-4, "plant_reset_x0": 1.2e-4},
            "vector": {
                "num_envs": 64,
                "steps": 5,
                "repeats": 3,
                "steps_per_s": {"trms_native": 8000.0, "half_cheetah": 4000.0},
            },
        }
    }
    text = vector_env_block(doc)
    # 8000 / 4000 = 2.00; the env's reset beyond each of the model's: 0.05 ms and 0.03 ms.
    assert "| Gymnasium `HalfCheetah-v5` (`make_vec`) | 4000 | 2.00 |" in text
    assert "| `Plant.reset()` (keyframe) | 0.1000 | 0.0500 |" in text
    assert "| `Plant.reset(x0, seed)` (the env's call) | 0.1200 | 0.0300 |" in text
    assert "load average 1.0 at the start, 2.0 at the end" in text


def test_a_controllers_bound_splits_its_ratio_into_the_loop_its_calls_and_the_rest():
    from benchmarks.targets import _controller_bound

    # bare 2 µs/step; u = 0 at 3x; the controller's calls 4 µs (2x bare); whole run 6x.
    doc = {
        "layers": {
            "s": {
                "bare": {"per_step_us": 2.0, "ratio_to_bare": 1.0},
                "plant": {"per_step_us": 3.0},
                "loop_zero": {"per_step_us": 6.0, "ratio_to_bare": 3.0},
                "impc": {"per_step_us": 12.0, "ratio_to_bare": 6.0},
            }
        },
        "per_step": {"s": {"impc": {"mean_us": 4.0}}},
    }
    text = _controller_bound(doc, "s", "impc")
    assert "u = 0 is 3.00×" in text and "(mean 4.0 µs) 2.00×" in text
    assert "the rest (its telemetry and estimates read per call) 1.00×" in text


def test_stats_helpers():
    from benchmarks.common import median_of, per_step_stats

    s = per_step_stats(np.array([2e-3, 1e-6, 2e-6, 3e-6]))
    assert s["n"] == 4 and s["misses"] == 1 and s["misses_after_first"] == 0
    assert s["max_after_first_us"] == pytest.approx(3.0)
    m = median_of([{"p50_us": 1.0, "max_after_first_us": 5.0, "misses_after_first": 1}] * 2)
    assert m["p50_us"] == 1.0 and m["worst_max_after_first_us"] == 5.0
    assert m["total_misses_after_first"] == 2 and m["repeats"] == 2


def test_peers_agree_on_a_tiny_problem():
    """The cvxpy and do-mpc formulations match the IMPC (`make .venv` installs the bench extra)."""
    from benchmarks.common import QUICK, load
    from benchmarks.peers import CvxpyIMPC, DoMpcIMPC, _clarabel
    from benchmarks.solvers import make_impc, reference_run, replay

    exp = load(
        "paper_step",
        [*QUICK.scenarios["paper_step"], "controllers.impc.parameters.horizon_steps=10"],
    )
    traj = reference_run(exp)
    res = replay(make_impc(exp), traj)
    idx = np.flatnonzero(res["active_bounds"] > 0)[:5]  # constrained: solved, or saturated
    assert len(idx)
    cvx = CvxpyIMPC(exp, "CLARABEL", _clarabel(1e-10))
    dmp = DoMpcIMPC(exp, 1e-10)
    for j in idx:
        assert np.abs(cvx.solve(res["theta"][j]) - res["u"][j]).max() <= 1e-6
        assert np.abs(dmp.solve(res["theta"][j], traj.y[j, :4]) - res["u"][j]).max() <= 1e-6

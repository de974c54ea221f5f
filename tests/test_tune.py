"""`trms tune`: the CI budget on Dask, best.toml through `trms run`, resume, failures, bad input.

The CI tune (experiments/tune/ci_impc.toml: 8 trials, 2 workers, 1.5 s of the circle) runs
once for the module. Its objective is recomputed here from the metrics.json that `trms run`
writes, independently of the tune's own bookkeeping: runs are deterministic, so the tolerance
is 1e-12 relative. The other tunes run in-process on 0.3 s scenarios.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from trms_sim.cli import app
from trms_sim.tune.search import evaluate_trial
from trms_sim.tune.spec import METRIC_AXES, load_tune

ROOT = Path(__file__).resolve().parent.parent
CI_TUNE = ROOT / "experiments" / "tune" / "ci_impc.toml"
STEP = ROOT / "experiments" / "paper_step.toml"
CIRCLE = ROOT / "experiments" / "paper_circle.toml"
runner = CliRunner()


def trms(*args: object):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def one_error_line(res) -> str:
    lines = res.output.strip().splitlines()
    assert len(lines) == 1, res.output
    assert lines[0].startswith("error: "), res.output
    return lines[0]


def rmse_sum(metrics_json: Path, controller: str) -> float:
    """The CI objective, RMSE x1 + RMSE x2 [rad] with weight 1, from a metrics.json."""
    m = json.loads(metrics_json.read_text())["controllers"][controller]
    return m["rmse"]["x1"] + m["rmse"]["x2"]


@pytest.fixture(scope="module")
def ci_tune(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tune")
    res = trms("tune", CI_TUNE, "--workers", 2, "--out", out, "--quiet")
    assert res.exit_code == 0, res.output
    return out / "ci_impc"


def table(tune_dir: Path) -> list[dict]:
    return pq.read_table(tune_dir / "trials.parquet").to_pylist()


# ---------------------------------------------------------------------------- the CI budget
def test_the_ci_tune_runs_its_8_trials_on_2_workers_and_writes_every_output(ci_tune):
    rows = table(ci_tune)
    assert [r["trial"] for r in rows] == list(range(8))
    assert all(r["status"] == "ok" and r["state"] == "complete" for r in rows)
    assert rows[0]["defaults"] and not any(r["defaults"] for r in rows[1:])
    assert len((ci_tune / "trials.csv").read_text().strip().splitlines()) == 1 + 8
    assert (ci_tune / "history.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (ci_tune / "history.svg").read_bytes()[:2000]
    with (ci_tune / "importance.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        imp = list(reader)
    assert reader.fieldnames == ["parameter", "importance", "evaluator", "feasible_trials"]
    values = {r["parameter"]: float(r["importance"]) for r in imp}
    assert set(values) == {"r_weights[0]", "r_weights[1]"}
    assert sum(values.values()) == pytest.approx(1.0, abs=1e-12)
    assert all(r["evaluator"] == "fanova" for r in imp)
    # One run record per distinct configuration: 8 trials, 1 experiment, all distinct.
    assert len(list((ci_tune / "runs").glob("*.json"))) == 8


def test_the_table_objective_is_the_weighted_sum_of_each_trials_metrics(ci_tune):
    for r in table(ci_tune):
        expected = r["paper_circle/rmse.x1"] + r["paper_circle/rmse.x2"]
        assert r["objective"] == pytest.approx(expected, rel=1e-12)


def test_the_best_trial_is_no_worse_than_the_defaults_run_on_their_own(ci_tune, tmp_path):
    # The defaults, run by `trms run` from the base and the tune's controller entry alone.
    base = tomllib.loads(CIRCLE.read_text())
    defaults_cfg = tmp_path / "defaults.toml"
    import tomli_w

    base["controllers"] = [{"type": "impc", "parameters": {"horizon_steps": 40}}]
    base["run"]["duration_s"] = 1.5
    defaults_cfg.write_bytes(tomli_w.dumps(base).encode())
    res = trms("run", defaults_cfg, "--out", tmp_path, "--no-record", "--quiet")
    assert res.exit_code == 0, res.output
    defaults_obj = rmse_sum(tmp_path / "defaults" / "metrics.json", "impc")
    summary = json.loads((ci_tune / "summary.json").read_text())
    assert summary["defaults"]["trial"] == 0
    assert summary["defaults"]["objective"] == pytest.approx(defaults_obj, rel=1e-12)
    best = summary["best"]
    assert best["objective"] <= defaults_obj
    assert best["objective"] == min(r["objective"] for r in table(ci_tune))


def test_best_toml_runs_through_trms_run_as_it_is_and_reproduces_the_best_objective(
    ci_tune, tmp_path
):
    best = ci_tune / "best.toml"
    entry = tomllib.loads(best.read_text())["controllers"]
    summary = json.loads((ci_tune / "summary.json").read_text())["best"]
    assert entry == [
        {
            "type": "impc",
            "parameters": {
                "horizon_steps": 40,
                "r_weights": [summary["values"]["r_weights[0]"], summary["values"]["r_weights[1]"]],
            },
        }
    ]
    res = trms("run", best, "--out", tmp_path, "--no-record", "--quiet")
    assert res.exit_code == 0, res.output
    got = rmse_sum(tmp_path / "paper_circle" / "metrics.json", "impc")
    assert got == pytest.approx(summary["objective"], rel=1e-12)


# ---------------------------------------------------------------------------- in-process tunes
def write_tune(tmp_path: Path, body: str, name: str = "small") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(body)
    return path


SMALL = f"""
name = "small"
base = "{STEP}"
set = ["run.duration_s=0.3", "run.seed=0"]

[controller]
type = "dob_mpc"
parameters = {{ horizon_steps = 20 }}

[search]
trials = 5
seed = 3
startup_trials = 2
sampler = "SAMPLER"

[[search.parameters]]
name = "observer_bandwidth_rad_s"
low = 10.0
high = 100.0
scale = "log"

[[search.parameters]]
name = "r_weights[1]"
low = 1.0
high = 50.0

[[objective]]
metric = "iae"
weight = 2.0

[[objective]]
metric = "control_energy"
axes = ["u2"]
weight = 0.01
"""


def test_a_resumed_tune_continues_the_count_and_reruns_no_finished_trial(tmp_path):
    path = write_tune(tmp_path, SMALL.replace("SAMPLER", "tpe"))
    a, b = tmp_path / "a", tmp_path / "b"
    res = trms("tune", path, "--workers", 0, "--out", a, "--trials", 3, "-q")
    assert res.exit_code == 0, res.output
    runs = {p.name: p.read_text() for p in (a / "small" / "runs").glob("*.json")}
    first = table(a / "small")
    assert [r["trial"] for r in first] == [0, 1, 2]
    # Again without --resume: refused, nothing touched.
    res = trms("tune", path, "--workers", 0, "--out", a, "--trials", 5, "-q")
    assert res.exit_code == 2 and "--resume" in one_error_line(res)
    res = trms("tune", path, "--workers", 0, "--out", a, "--trials", 5, "--resume", "-q")
    assert res.exit_code == 0, res.output
    rows = table(a / "small")
    assert [r["trial"] for r in rows] == [0, 1, 2, 3, 4]
    for old, new in zip(first, rows[:3], strict=True):
        assert {k: old[k] for k in ("observer_bandwidth_rad_s", "r_weights[1]", "objective")} == {
            k: new[k] for k in ("observer_bandwidth_rad_s", "r_weights[1]", "objective")
        }
    # The finished trials' run records are untouched (a re-run would rewrite wall_time_s, pid).
    after = {p.name: p.read_text() for p in (a / "small" / "runs").glob("*.json")}
    assert all(after[name] == text for name, text in runs.items())
    assert len(after) == len({r["run_ids"] for r in rows})
    # And the resumed tune took the trials of one that was never interrupted (same seed).
    res = trms("tune", path, "--workers", 0, "--out", b, "--trials", 5, "-q")
    assert res.exit_code == 0, res.output
    straight = table(b / "small")
    keys = ("observer_bandwidth_rad_s", "r_weights[1]", "objective")
    assert [[r[k] for k in keys] for r in straight] == [[r[k] for k in keys] for r in rows]
    # A resume with another seed would mix two searches: refused.
    res = trms("tune", path, "--workers", 0, "--out", a, "--seed", 4, "--resume", "-q")
    assert res.exit_code == 2 and "--seed" in one_error_line(res)


@pytest.mark.parametrize("sampler", ["cmaes", "random"])
def test_the_other_samplers_run_the_budget_seeded(sampler, tmp_path):
    path = write_tune(tmp_path, SMALL.replace("SAMPLER", sampler))
    outs = []
    for name in ("a", "b"):
        res = trms("tune", path, "--workers", 0, "--out", tmp_path / name, "--trials", 4, "-q")
        assert res.exit_code == 0, res.output
        outs.append(table(tmp_path / name / "small"))
    assert [r["status"] for r in outs[0]] == ["ok"] * 4
    assert [r["objective"] for r in outs[0]] == [r["objective"] for r in outs[1]]
    assert len({r["observer_bandwidth_rad_s"] for r in outs[0]}) == 4


def test_a_trial_whose_objective_is_undefined_is_recorded_as_failed_and_the_tune_goes_on(
    tmp_path,
):
    # A step overshoot on a sinusoidal reference is null in metrics.json: every trial fails.
    body = SMALL.replace("SAMPLER", "random").replace(f'base = "{STEP}"', f'base = "{CIRCLE}"')
    body = body.replace('metric = "iae"', 'metric = "overshoot_percent"')
    res = trms("tune", write_tune(tmp_path, body), "--workers", 0, "--out", tmp_path, "-q")
    assert res.exit_code == 1
    assert "no feasible trial" in res.output
    rows = table(tmp_path / "small")
    assert [r["status"] for r in rows] == ["failed"] * 5
    assert all("overshoot_percent.x1 is nan" in r["error"] for r in rows)
    assert not (tmp_path / "small" / "best.toml").exists()


def test_constraint_violating_trials_are_infeasible_never_the_best(tmp_path):
    body = SMALL.replace("SAMPLER", "tpe") + (
        '\n[[constraints.metric]]\nmetric = "rmse"\naxes = ["x2"]\nmax = 1e-9\n'
    )
    res = trms("tune", write_tune(tmp_path, body), "--workers", 0, "--out", tmp_path, "-q")
    assert res.exit_code == 1
    rows = table(tmp_path / "small")
    assert [r["status"] for r in rows] == ["infeasible"] * 5
    assert all("rmse.x2" in r["error"] and r["violation"] > 0 for r in rows)
    summary = json.loads((tmp_path / "small" / "summary.json").read_text())
    assert summary["best"] is None


def test_the_metrics_the_tune_file_can_name_are_those_of_a_real_metrics_json(tmp_path):
    res = trms("run", STEP, "--out", tmp_path, "--duration", "0.2", "--no-record", "-q")
    assert res.exit_code == 0
    doc = json.loads((tmp_path / "paper_step" / "metrics.json").read_text())["controllers"]
    # Not metrics: the outcome, and input_unit, the unit ("N" or "V") the u metrics are in.
    facts = ("status", "failure", "per_step", "input_unit")
    for m in doc.values():
        assert m["input_unit"] == "N"  # the paper plant is driven by thrust
        numeric = {
            k: (sorted(v) if isinstance(v, dict) else None) for k, v in m.items() if k not in facts
        }
        for k, axes in numeric.items():
            assert k in METRIC_AXES, k
            assert axes == (None if METRIC_AXES[k] is None else sorted(METRIC_AXES[k])), k
    dob = set(doc["dob_mpc"]) - set(facts)
    assert set(METRIC_AXES) - dob == {"solver_fallbacks"}  # the IMPC's only


def test_the_objective_and_the_deadline_constraint_at_and_around_their_thresholds(tmp_path):
    body = SMALL.replace("SAMPLER", "tpe") + "\n[constraints]\nmax_deadline_miss_fraction = 0.1\n"
    tn = load_tune(write_tune(tmp_path, body))

    def rec(misses: int, steps: int = 100, status: str = "ok") -> dict:
        m = {
            "iae": {"x1": 0.5, "x2": 0.25},
            "control_energy": {"u1": 7.0, "u2": 300.0},
            "deadline_misses": misses,
            "control_steps": steps,
        }
        return {"paper_step": {"status": status, "metrics": m, "error": None}}

    oc = evaluate_trial(tn, rec(10))
    assert oc.status == "ok" and oc.violation == 0
    assert oc.objective == pytest.approx(2.0 * (0.5 + 0.25) + 0.01 * 300.0, rel=1e-15)
    oc = evaluate_trial(tn, rec(11))
    assert oc.status == "infeasible" and oc.violation == pytest.approx(0.01, rel=1e-12)
    oc = evaluate_trial(tn, rec(0, status="diverged"))
    assert oc.status == "infeasible" and oc.violation == 1.0 and "diverged" in oc.error
    failed = {"paper_step": {"status": "failed", "metrics": None, "error": "RuntimeError: x"}}
    oc = evaluate_trial(tn, failed)
    assert oc.status == "failed" and oc.objective is None and "RuntimeError" in oc.error
    assert math.isinf(oc.violation)


# ---------------------------------------------------------------------------- bad input
BAD = {
    "unknown key": (("[search]", "[search]\ntrails = 3"), "search.trails: unknown key"),
    "low >= high": (("low = 10.0", "low = 100.0"), "search.parameters[0].high: must be > low"),
    "unknown metric": (('metric = "iae"', 'metric = "rmse_x1"'), "objective[0].metric: unknown"),
    "unknown axis": (('axes = ["u2"]', 'axes = ["x2"]'), "objective[1].axes[0]: 'control_"),
    "unknown parameter": (
        ('name = "observer_bandwidth_rad_s"', 'name = "bandwidth"'),
        "search.parameters[0].name: dob_mpc has no parameter 'bandwidth'",
    ),
    "element of a scalar": (
        ('name = "observer_bandwidth_rad_s"', 'name = "observer_bandwidth_rad_s[0]"'),
        "search.parameters[0].name: 'observer_bandwidth_rad_s' is a single value",
    ),
    "a range the controller refuses": (
        ("low = 1.0", "low = 0.0"),
        "search.parameters[1].low: the controller refuses r_weights[1] = 0.0",
    ),
    "unknown experiment": (
        ("weight = 0.01", 'weight = 0.01\nexperiments = ["paper_circle"]'),
        "objective[1].experiments[0]: no base experiment 'paper_circle'",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_tune_files_exit_2_with_one_line_naming_the_file_and_the_key(case, tmp_path):
    (old, new), expected = BAD[case]
    body = SMALL.replace("SAMPLER", "tpe")
    assert old in body
    path = write_tune(tmp_path, body.replace(old, new, 1))
    res = trms("tune", path, "--workers", 0, "--out", tmp_path / "out")
    line = one_error_line(res)
    assert res.exit_code == 2
    assert str(path) in line and expected in line, line
    assert not (tmp_path / "out").exists()  # nothing is written for bad input


@pytest.mark.parametrize("n", [0, -3])
def test_trials_below_1_exit_2_with_one_line(n, tmp_path):
    path = write_tune(tmp_path, SMALL.replace("SAMPLER", "tpe"))
    res = trms("tune", path, "--trials", n, "--workers", 0, "--out", tmp_path / "out")
    assert res.exit_code == 2
    assert one_error_line(res) == f"error: --trials: must be at least 1, got {n}"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "path", sorted((ROOT / "experiments" / "tune").glob("*.toml")), ids=lambda p: p.name
)
def test_every_shipped_tune_file_loads_and_its_defaults_lie_in_its_ranges(path):
    tn = load_tune(path)
    assert tn.name == path.stem
    assert all(sp.contains(tn.defaults[sp.name]) for sp in tn.space)


def test_a_best_value_within_2_percent_of_its_log_range_of_an_end_is_flagged_on_the_edge():
    from trms_sim.tune.outputs import EDGE_MARGIN, box_edges

    tn = load_tune(CI_TUNE)  # r_weights[0] log in [0.5, 500], r_weights[1] log in [0.1, 100]
    assert EDGE_MARGIN == 0.02
    # Positions in log: 0.5 · 1000^p sits at p of the first range, 0.1 · 1000^p of the second.
    inside = {"r_weights[0]": 0.5 * 1000**0.021, "r_weights[1]": 0.1 * 1000**0.979}
    assert box_edges(tn, inside) == []
    edge = {"r_weights[0]": 0.5 * 1000**0.019, "r_weights[1]": 100.0}
    got = box_edges(tn, edge)
    assert [(e["parameter"], e["end"]) for e in got] == [
        ("r_weights[0]", "low"),
        ("r_weights[1]", "high"),
    ]
    assert got[0]["position"] == pytest.approx(0.019, abs=1e-12)
    assert got[1]["position"] == pytest.approx(1.0, abs=1e-12)
    assert (got[0]["low"], got[0]["high"]) == (0.5, 500.0)


def test_the_summary_says_whether_the_best_trial_is_on_the_edge_of_its_box(ci_tune):
    from trms_sim.tune.outputs import box_edges

    best = json.loads((ci_tune / "summary.json").read_text())["best"]
    assert best["at_edge"] == box_edges(load_tune(CI_TUNE), best["values"])


# ---------------------------------------------------------------------------- tracking bound
STUDY_TUNES = ("impc_paper", "dob_mpc_paper")


@pytest.mark.parametrize("name", STUDY_TUNES)
def test_a_study_trial_is_feasible_only_when_both_runs_track_within_half_of_holding_still(name):
    from tools.reproduction.rules import TRACKING_BOUND

    tn = load_tune(ROOT / "experiments" / "tune" / f"{name}.toml")

    def recs(ratio_step_x2: float, status: str = "ok") -> dict:
        def one(ratio_x2: float) -> dict:
            m = {"rmse": {"x1": 0.1, "x2": 0.05}, "rmse_vs_hold": {"x1": 0.3, "x2": ratio_x2}}
            return {"status": status, "metrics": m, "error": None}

        return {"paper_step": one(ratio_step_x2), "paper_circle": one(0.2)}

    at = float(TRACKING_BOUND)
    oc = evaluate_trial(tn, recs(at))
    assert oc.status == "ok" and oc.violation == 0
    assert oc.objective == pytest.approx(2 * (0.1 + 0.05), rel=1e-15)
    # Ran to the end without diverging, but does not track: infeasible, never the best.
    oc = evaluate_trial(tn, recs(math.nextafter(at, math.inf)))
    assert oc.status == "infeasible" and "rmse_vs_hold.x2" in oc.error
    oc = evaluate_trial(tn, recs(1.2))
    assert oc.status == "infeasible" and oc.violation == pytest.approx((1.2 - at) / at, rel=1e-12)


def test_rmse_vs_hold_is_the_rmse_over_that_of_holding_the_initial_angles(tmp_path):
    import numpy as np

    from trms_sim.figures.runs import load_run

    # 3.5 s: both references have left the initial angles (x1 at 2 s, x2 at 3 s).
    res = trms("run", STEP, "--out", tmp_path, "--duration", "3.5", "--no-record", "-q")
    assert res.exit_code == 0
    run_dir = tmp_path / "paper_step"
    doc = json.loads((run_dir / "metrics.json").read_text())["controllers"]
    for label, tr in load_run(run_dir).trajectories.items():
        assert doc[label]["status"] == "ok"
        # Independent of metrics.py: holding still leaves x at x(0) for the whole run.
        e = tr.r - tr.x[:, :2]
        hold = tr.r - tr.x[0, :2]
        for i, a in enumerate(("x1", "x2")):
            want = np.sqrt(np.mean(e[:, i] ** 2)) / np.sqrt(np.mean(hold[:, i] ** 2))
            assert 0 < want < 1  # the controllers do better than holding still
            assert doc[label]["rmse_vs_hold"][a] == pytest.approx(want, rel=1e-12), (label, a)


def test_the_history_figure_draws_a_diverged_trial_apart_not_at_its_objective(tmp_path):
    from trms_sim.tune.outputs import history_figure

    tn = load_tune(CI_TUNE)
    base = {"defaults": False, "paper_circle/run_status": "ok"}
    rows = [
        dict(base, trial=0, status="ok", objective=0.30, defaults=True),
        dict(base, trial=1, status="ok", objective=0.20),
        # A truncated run's objective, smaller than every whole run's.
        dict(
            base,
            trial=2,
            status="infeasible",
            objective=0.01,
            **{"paper_circle/run_status": "diverged"},
        ),  # fmt: skip
        dict(base, trial=3, status="infeasible", objective=0.50),  # a bound missed
    ]
    fig = history_figure(tn, rows)
    lines = {ln.get_gid(): ln for ln in fig.axes[0].get_lines()}
    assert list(lines["feasible"].get_ydata()) == [0.30, 0.20]
    assert list(lines["infeasible"].get_ydata()) == [0.50]
    assert list(lines["diverged"].get_xdata()) == [2]
    assert 0.01 not in [y for ln in lines.values() if ln.get_gid() != "diverged"
                        for y in ln.get_ydata()]  # fmt: skip
    assert min(lines["best"].get_ydata()) == 0.20

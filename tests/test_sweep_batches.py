"""Sweeps in lockstep batches (trms_sim.sweep.batches): every run's record and trajectory are
those of the run alone, a run that fails or diverges ends alone, and what cannot batch goes
alone with its reason.

The truth is the per-run path: the same sweep with batching off (``batch_size=1``, every run
through :func:`trms_sim.sweep.run_one`) and :func:`trms_sim.experiment.run_controller` for
the arrays. Batched values must equal it to 1e-12 relative to max(1, |value|), wall-clock
metrics aside, on the gust_rejection study's random mismatch and gust draws with the gusts
moved inside the short runs.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from pydantic import Field

from tests.test_batch import worst_difference
from trms_sim.config import dump_toml, parse_experiment
from trms_sim.controller import Controller, ControllerParams, TelemetryField, register, unregister
from trms_sim.experiment import run_controller
from trms_sim.sweep import (
    batch_trajectories,
    load_sweep,
    plan_batches,
    run_group,
    run_sweep,
    spec_dict,
)

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "experiments" / "sweeps" / "gust_rejection.toml"
TOL = 1e-12
# The gusts of gust_hold (4 s, 4.5 s, turbulence from 8 s) moved inside a 1 s run.
EARLY = [
    "run.duration_s=1.0",
    "disturbances.0.parameters.start_s=0.2",
    "disturbances.1.parameters.start_s=0.4",
    "disturbances.2.parameters.start_s=0.6",
    "disturbances.3.parameters.start_s=0.6",
]
WALL_CLOCK = ("compute_time_s", "deadline_misses")


def worst_metric(a, b, where="metrics"):
    """The largest |a − b| / max(1, |b|) over two metric trees of one shape (NaN == NaN)."""
    if isinstance(b, dict):
        assert a.keys() == b.keys(), where
        return max(
            [worst_metric(a[k], b[k], f"{where}.{k}") for k in b if k not in WALL_CLOCK],
            default=0.0,
        )
    if isinstance(b, float) and isinstance(a, float):
        if math.isnan(b):
            assert math.isnan(a), where
            return 0.0
        return abs(a - b) / max(1.0, abs(b))
    assert a == b, where
    return 0.0


def study(tmp_path: Path, samples: int) -> Path:
    """The gust_rejection study with ``samples`` points (its first draws), base made absolute."""
    text = STUDY.read_text().replace("samples = 200", f"samples = {samples}")
    text = text.replace(
        'base = "../gust_hold.toml"', f'base = "{STUDY.parent.parent}/gust_hold.toml"'
    )
    path = tmp_path / "gust_rejection.toml"
    path.write_text(text)
    return path


def records(out_dir: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in (out_dir / "runs").glob("*.json")}


def test_a_batched_sweep_records_for_every_run_what_the_run_alone_records(tmp_path):
    sw = load_sweep(study(tmp_path, 4), EARLY)
    batched = run_sweep(sw, tmp_path / "batched")
    alone = run_sweep(sw, tmp_path / "alone", batch_size=1)
    assert batched.status_counts == alone.status_counts
    got, want = records(batched.out_dir), records(alone.out_dir)
    assert got.keys() == want.keys() and len(want) == 12
    # Batched indeed: the 4 runs of each of the 3 controllers went together.
    assert {r["batch_size"] for r in got.values()} == {4}
    assert {r["batch_size"] for r in want.values()} == {1}
    assert batched.batching.startswith("12 of 12 run(s) in 3 lockstep batch(es)")
    for run_id, w in want.items():
        g = got[run_id]
        assert (g["status"], g["error"]) == (w["status"], w["error"])
        assert worst_metric(g["metrics"], w["metrics"]) <= TOL
    # The draws differ, so the runs do (the comparison is not of one run with itself).
    rmse = {r["metrics"]["rmse"]["x2"] for r in want.values()}
    assert len(rmse) == 12
    # The tables hold the same columns either way.
    assert (
        batched.results_csv.read_text().splitlines()[0]
        == (alone.results_csv.read_text().splitlines()[0])
    )


def specs_of(path: Path, overrides: list[str], controller: str) -> list[dict]:
    sw = load_sweep(path, overrides)
    return [spec_dict(r, sw.name, False) for r in sw.runs if r.controller == controller]


def alone(spec: dict):
    exp = parse_experiment(tomllib.loads(spec["config_toml"]), "run")
    return run_controller(
        exp, exp.controllers[0], base_dir=Path(spec["base_dir"]), config_toml=spec["config_toml"]
    )


@pytest.mark.parametrize("controller", ["dob_mpc", "impc"])
def test_each_batched_trajectory_equals_its_run_alone_and_a_diverging_one_ends_alone(
    tmp_path, controller
):
    specs = specs_of(study(tmp_path, 3), EARLY, controller)
    # Run 1's pitch gust (at 0.4 s) is far beyond the rotors' authority: it diverges there.
    data = tomllib.loads(specs[1]["config_toml"])
    data["disturbances"][1]["parameters"]["amplitude_Nm"] = 40.0
    specs[1] = dict(specs[1], config_toml=dump_toml(data), run_id="wild")
    singles = [alone(s) for s in specs]
    assert [t.status for t in singles] == ["ok", "diverged", "ok"]
    batched = batch_trajectories(specs)
    assert all(t is not None for t in batched)
    assert len(batched[1].t) == len(singles[1].t) < len(batched[0].t)
    for a, b in zip(batched, singles, strict=True):
        assert worst_difference(a, b) <= TOL
        assert a.meta["config_toml"] == b.meta["config_toml"]


class _FlakyParams(ControllerParams):
    fail_at_s: float = Field(99.0, description="the time it raises at [s]")


class _Flaky(Controller[_FlakyParams]):
    """A proportional law that raises at ``fail_at_s``: a controller bug, in a batch."""

    Params = _FlakyParams
    key = "test_flaky_batch"
    telemetry_fields = (TelemetryField("e1", "rad", "the x1 error"),)

    def reset(self, y0=None):
        self.e = 0.0

    def step(self, t, y, r):
        if t >= self.params.fail_at_s - 1e-12:
            raise RuntimeError("flaky by design")
        self.e = float(r[0] - y[0])
        return np.array([0.2 * self.e, 0.3 * (r[1] - y[1])])

    def telemetry(self):
        return {"e1": self.e}


@pytest.fixture()
def flaky():
    register("test_flaky_batch", _Flaky)
    yield
    unregister("test_flaky_batch")


def test_a_run_whose_controller_raises_fails_alone_and_its_batch_goes_on(tmp_path, flaky):
    base = (ROOT / "experiments" / "paper_step.toml").read_text()
    base = base[: base.index("[[controllers]]")] + '[[controllers]]\ntype = "test_flaky_batch"\n'
    (tmp_path / "flaky.toml").write_text(base)
    path = tmp_path / "study.toml"
    path.write_text(
        'base = "flaky.toml"\n[sweep]\nmode = "grid"\n'
        '[[sweep.vary]]\nkey = "controllers.0.parameters.fail_at_s"\nvalues = [99.0, 0.2]\n'
        '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9, 1.1]\n'
    )
    sw = load_sweep(path, ["run.duration_s=0.35"])
    got = records(run_sweep(sw, tmp_path / "batched").out_dir)
    want = records(run_sweep(sw, tmp_path / "alone", batch_size=1).out_dir)
    assert {r["batch_size"] for r in got.values()} == {4}
    statuses = sorted(r["status"] for r in got.values())
    assert statuses == ["failed", "failed", "ok", "ok"]
    for run_id, w in want.items():
        g = got[run_id]
        assert (g["status"], g["error"]) == (w["status"], w["error"])
        # The traceback is kept, and is the run alone's from the controller's frame down (the
        # frames above it are the batch's, not the per-run engine's: they differ).
        for tb in (g.get("traceback"), g["metrics"].pop("traceback", None)):
            want_tb = w.get("traceback")
            assert (tb is None) == (want_tb is None)
            if tb is not None:
                assert tb.splitlines()[-3:] == want_tb.splitlines()[-3:]
                assert 'raise RuntimeError("flaky by design")' in tb
        w["metrics"].pop("traceback", None)
        assert worst_metric(g["metrics"], w["metrics"]) <= TOL
        if w["status"] == "failed":
            assert g["error"] == "t = 0.200 s: the controller raised RuntimeError: flaky by design"
            assert g["metrics"]["duration_s"] == pytest.approx(0.2)


def test_runs_the_batch_cannot_take_go_alone_with_their_reason(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'base = "{ROOT}/experiments/rig_step.toml"\n[sweep]\nmode = "grid"\n'
        '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9, 1.1]\n'
    )
    sw = load_sweep(rig, ["run.duration_s=0.05"])
    plan = plan_batches([spec_dict(r, sw.name, False) for r in sw.runs], 50)
    assert plan.n_batches == 0 and all(len(g) == 1 for g in plan.groups)
    (reason,) = plan.alone
    assert "rig" in reason and "Python" in reason
    # Recorded runs, and every run with batching off, go alone too.
    gust = load_sweep(study(tmp_path, 2), EARLY)
    specs = [spec_dict(r, gust.name, True) for r in gust.runs]
    assert next(iter(plan_batches(specs, 50).alone)).startswith("recorded")
    specs = [spec_dict(r, gust.name, False) for r in gust.runs]
    assert plan_batches(specs, 1).n_batches == 0
    # A lone run of its kind, and a run whose plant cannot be built, go alone; the rest batch.
    data = tomllib.loads(specs[0]["config_toml"])
    data["plant"]["model"] = "/no/such/model.xml"
    broken = dict(specs[0], config_toml=dump_toml(data), run_id="broken")
    plan = plan_batches([*specs, broken], 50)
    assert plan.alone == {"its plant cannot be built": 1}
    assert [len(g) for g in plan.groups] == [2, 2, 2, 1]
    (rec,) = run_group([broken])
    assert rec["status"] == "failed" and "/no/such/model.xml" in rec["error"]


def test_a_group_is_split_so_that_every_worker_gets_a_batch(tmp_path):
    sw = load_sweep(study(tmp_path, 5), EARLY)
    specs = [spec_dict(r, sw.name, False) for r in sw.runs if r.controller == "dob_mpc"]
    assert [len(g) for g in plan_batches(specs, 50, workers=1).groups] == [5]
    assert [len(g) for g in plan_batches(specs, 50, workers=2).groups] == [3, 2]
    assert [len(g) for g in plan_batches(specs, 2, workers=1).groups] == [2, 2, 1]


TUNE = f"""
name = "batched"
base = ["{ROOT}/experiments/paper_step.toml", "{ROOT}/experiments/gust_hold.toml"]
set = ["run.duration_s=0.5", "run.seed=0"]

[controller]
type = "dob_mpc"

[search]
sampler = "tpe"
trials = 8
seed = 3
startup_trials = 4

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
"""


def test_a_tune_whose_trials_run_in_batches_takes_the_trials_of_the_unbatched_tune(tmp_path):
    from trms_sim.tune.search import run_tune
    from trms_sim.tune.spec import load_tune

    path = tmp_path / "batched.toml"
    path.write_text(TUNE)
    tune = load_tune(path)
    # 4 trials asked at once (optuna's batch ask), 2 experiments each: one batch of 8 runs
    # (the two experiments share model, period and duration; their references and initial
    # states are per member), whose members differ in their gains (the searched parameters).
    batched = run_tune(tune, tmp_path / "a", batch_size=4)
    alone = run_tune(tune, tmp_path / "b", batch_size=4, run_batch_size=1)
    assert (batched.n_trials, alone.n_trials) == (8, 8)
    got = records(batched.out_dir)
    want = records(alone.out_dir)
    assert got.keys() == want.keys()
    assert {r["batch_size"] for r in got.values()} == {8}
    assert {r["batch_size"] for r in want.values()} == {1}
    for run_id, w in want.items():
        assert (got[run_id]["status"], got[run_id]["error"]) == (w["status"], w["error"])
        assert worst_metric(got[run_id]["metrics"], w["metrics"]) <= TOL
    import pyarrow.parquet as pq

    rows_a = pq.read_table(batched.out_dir / "trials.parquet").to_pylist()
    rows_b = pq.read_table(alone.out_dir / "trials.parquet").to_pylist()
    keys = ("trial", "status", "observer_bandwidth_rad_s", "r_weights[1]")
    assert [[r[k] for k in keys] for r in rows_a] == [[r[k] for k in keys] for r in rows_b]
    for a, b in zip(rows_a, rows_b, strict=True):
        assert abs(a["objective"] - b["objective"]) <= TOL * max(1.0, abs(b["objective"]))
    assert len({r["observer_bandwidth_rad_s"] for r in rows_a}) == 8


def test_the_cli_batches_by_default_says_so_and_batch_size_1_runs_every_run_alone(tmp_path):
    from typer.testing import CliRunner

    from trms_sim.cli import app

    path = study(tmp_path, 2)
    base = ["sweep", str(path), "--workers", "0", "--set", "run.duration_s=0.1"]
    res = CliRunner().invoke(app, [*base, "-o", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert "6 of 6 run(s) in 3 lockstep batch(es)" in res.output
    res = CliRunner().invoke(app, [*base, "-o", str(tmp_path / "b"), "--batch-size", "1"])
    assert res.exit_code == 0, res.output
    assert "0 of 6 run(s) in 0 lockstep batch(es); alone: batching is off" in res.output
    for out, size in (("a", 2), ("b", 1)):
        recs = records(tmp_path / out / "gust_rejection")
        assert {r["batch_size"] for r in recs.values()} == {size}
    res = CliRunner().invoke(app, [*base, "-o", str(tmp_path / "c"), "--batch-size", "0"])
    assert res.exit_code == 2


def test_members_whose_controllers_cannot_batch_together_run_alone_with_their_records(tmp_path):
    # IMPCs of two horizons: their gains differ in shape, so no vectorised batch holds them.
    specs = specs_of(study(tmp_path, 3), ["run.duration_s=0.3"], "impc")
    data = tomllib.loads(specs[1]["config_toml"])
    data["controllers"][0].setdefault("parameters", {})["horizon_steps"] = 7
    specs[1] = dict(specs[1], config_toml=dump_toml(data), run_id="short-horizon")
    assert batch_trajectories(specs) == [None, None, None]
    got = run_group(specs)
    assert [r["batch_size"] for r in got] == [1, 1, 1]
    for g, spec in zip(got, specs, strict=True):
        w = alone_record(spec)
        assert (g["status"], g["error"]) == (w["status"], w["error"]) == ("ok", None)
        assert worst_metric(g["metrics"], w["metrics"]) <= TOL


def alone_record(spec: dict) -> dict:
    from trms_sim.sweep import run_one

    return run_one(spec)

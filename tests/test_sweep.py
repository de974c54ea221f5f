"""Sweeps: expansion (grid, seeded random draws), one-line errors, Dask execution against
in-process runs, failure isolation, resume, the table, and the CLI end to end.

One 2-worker LocalCluster serves the whole module; runs are 0.3 s of simulated time.
"""

from __future__ import annotations

import json
import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from threadpoolctl import threadpool_limits
from typer.testing import CliRunner

from tests.support.waiting import HANG_S
from trms_sim import jsonio
from trms_sim.cli import app
from trms_sim.config import ConfigError
from trms_sim.sweep import (
    LOCK_NAME,
    STATUSES,
    load_sweep,
    quiet_local_shutdown,
    random_values,
    run_one,
    run_sweep,
    spec_dict,
    start_local_cluster,
)

ROOT = Path(__file__).resolve().parent.parent
STEP = ROOT / "experiments" / "paper_step.toml"
SHORT = ["run.duration_s=0.3"]
# Wall-clock metrics: they differ between any two executions, so comparisons leave them out.
WALL_CLOCK = ("compute_time_s", "deadline_misses")


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def grid_file(tmp_path: Path, vary: str, head: str = "") -> Path:
    return write(tmp_path, f'{head}base = "{STEP}"\n[sweep]\nmode = "grid"\n{vary}')


def same(a, b) -> bool:
    """Exact equality of metric trees, NaN equal to NaN."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def deterministic(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in WALL_CLOCK}


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    cluster = start_local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


# ---------------------------------------------------------------------------- expansion
def test_a_grid_is_the_cartesian_product_of_the_values_of_its_keys(tmp_path):
    path = grid_file(
        tmp_path,
        '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9, 1.1]\n'
        '[[sweep.vary]]\nkey = "controllers.dob_mpc.parameters.observer_bandwidth_rad_s"\n'
        'low = 5.0\nhigh = 200.0\nnum = 4\nspacing = "log"\n',
    )
    sw = load_sweep(path)
    assert sw.n_points == 2 * 4
    assert len(sw.runs) == 2 * 4 * 2  # both controllers of the base at every point
    bw = "controllers.dob_mpc.parameters.observer_bandwidth_rad_s"
    points = [(r.varied["plant.mismatch.mass_factor"], r.varied[bw]) for r in sw.runs[::2]]
    expected_bw = [5.0, 5.0 * 40 ** (1 / 3), 5.0 * 40 ** (2 / 3), 200.0]
    assert [p[0] for p in points] == [0.9] * 4 + [1.1] * 4  # the first key varies slowest
    assert np.allclose([p[1] for p in points[:4]], expected_bw, rtol=1e-12)
    assert points[0][1] == 5.0 and points[3][1] == 200.0  # the ends exactly
    # Each run's config carries its values.
    cfg = tomllib.loads(sw.runs[1].config_toml)
    assert cfg["plant"]["mismatch"]["mass_factor"] == 0.9
    assert cfg["controllers"] == [
        {"type": "dob_mpc", "parameters": {"observer_bandwidth_rad_s": 5.0}}
    ]


def test_the_controllers_key_selects_the_set_and_identical_runs_share_an_id(tmp_path):
    path = grid_file(
        tmp_path,
        '[[sweep.vary]]\nkey = "controllers"\nvalues = [["impc"], "dob_mpc", ["impc", "dob_mpc"]]\n'
        '[[sweep.vary]]\nkey = "controllers.impc.parameters.horizon_steps"\n'
        "low = 10\nhigh = 30\nnum = 3\ninteger = true\n",
        head='set = ["run.seed=0"]\n',
    )
    sw = load_sweep(path)
    h = "controllers.impc.parameters.horizon_steps"
    rows = [(r.controller, r.varied[h]) for r in sw.runs]
    assert rows == [("impc", 10), ("impc", 20), ("impc", 30)] + [
        ("dob_mpc", n) for n in (10, 20, 30)
    ] + [(c, n) for n in (10, 20, 30) for c in ("impc", "dob_mpc")]
    assert isinstance(rows[0][1], int)
    # The horizon is the IMPC's: the DOB-MPC runs are one config, so one run id, run once.
    assert len({r.run_id for r in sw.runs if r.controller == "dob_mpc"}) == 1
    assert len(sw.unique_runs) == 3 + 1
    assert tomllib.loads(sw.runs[2].config_toml)["controllers"][0]["parameters"] == {
        "horizon_steps": 30
    }


def test_random_draws_are_reproducible_and_within_their_bounds(tmp_path):
    text = (
        f'base = "{STEP}"\n[sweep]\nmode = "random"\nsamples = 400\nseed = 7\n'
        '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\n'
        'distribution = "uniform"\nlow = 0.8\nhigh = 1.2\n'
        '[[sweep.vary]]\nkey = "controllers.dob_mpc.parameters.observer_bandwidth_rad_s"\n'
        'distribution = "log_uniform"\nlow = 5.0\nhigh = 200.0\n'
        '[[sweep.vary]]\nkey = "plant.mismatch.thrust_gain_factor"\n'
        'distribution = "normal"\nmean = 1.0\nstd = 0.2\nlow = 0.7\nhigh = 1.3\n'
        '[[sweep.vary]]\nkey = "controllers.impc.parameters.solver"\n'
        'values = ["daqp", "osqp"]\n'
    )
    a = load_sweep(write(tmp_path, text, "a.toml"))
    b = load_sweep(write(tmp_path, text, "b.toml"))
    assert [r.varied for r in a.runs] == [r.varied for r in b.runs]
    assert [r.run_id for r in a.runs] == [r.run_id for r in b.runs]
    pts = [r.varied for r in a.runs[::2]]
    mass = np.array([p["plant.mismatch.mass_factor"] for p in pts])
    bw = np.array([p["controllers.dob_mpc.parameters.observer_bandwidth_rad_s"] for p in pts])
    gain = np.array([p["plant.mismatch.thrust_gain_factor"] for p in pts])
    solver = [p["controllers.impc.parameters.solver"] for p in pts]
    assert mass.min() >= 0.8 and mass.max() <= 1.2
    assert bw.min() >= 5.0 and bw.max() <= 200.0
    assert gain.min() >= 0.7 and gain.max() <= 1.3
    # Log-uniform: log(bw) is uniform on [log 5, log 200]; its mean within 4 standard errors.
    lo, hi = math.log(5.0), math.log(200.0)
    se = (hi - lo) / math.sqrt(12 * len(bw))
    assert abs(np.log(bw).mean() - (lo + hi) / 2) < 4 * se
    # ... whereas a uniform draw on [5, 200] would put its mean near 102 rad/s, not near 28.
    assert np.median(bw) < 40.0
    assert abs(mass.mean() - 1.0) < 4 * 0.4 / math.sqrt(12 * len(mass))
    assert set(solver) == {"daqp", "osqp"}
    # Each point has its own run seed; the controllers of a point share it.
    assert len({r.seed for r in a.runs}) == 400
    assert all(r1.seed == r2.seed for r1, r2 in zip(a.runs[::2], a.runs[1::2], strict=True))


def test_a_keys_draws_do_not_depend_on_the_other_keys_or_on_the_seed_only_by_chance():
    from trms_sim.sweep import VarySpec

    v = VarySpec(key="plant.mismatch.mass_factor", distribution="uniform", low=0.8, high=1.2)
    w = VarySpec(key="plant.mismatch.damping_factor", distribution="uniform", low=0.8, high=1.2)
    assert random_values(v, 7, 50) == random_values(v, 7, 50)
    assert random_values(v, 7, 50) != random_values(v, 8, 50)
    assert random_values(v, 7, 50) != random_values(w, 7, 50)  # per-key streams
    assert random_values(v, 7, 10) == random_values(v, 7, 50)[:10]


def test_a_fixed_run_seed_is_kept(tmp_path):
    path = grid_file(
        tmp_path,
        '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9, 1.1]\n',
        head='set = ["run.seed=5"]\n',
    )
    assert {r.seed for r in load_sweep(path).runs} == {5}
    path = grid_file(tmp_path, '[[sweep.vary]]\nkey = "run.seed"\nvalues = [3, 4]\n')
    assert [r.seed for r in load_sweep(path).runs] == [3, 3, 4, 4]


@pytest.mark.parametrize(
    ("vary", "key"),
    [
        ('[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalue = [1.0]\n', "sweep.vary[0]"),
        ('[[sweep.vary]]\nkey = "plant.mismatch.mas_factor"\nvalues = [1.0]\n', "mas_factor"),
        (
            '[[sweep.vary]]\nkey = "controllers.dob_mpc.parameters.bandwidth"\nvalues = [1.0]\n',
            "bandwidth",
        ),
        ('[[sweep.vary]]\nkey = "controllers.lqr.parameters.x"\nvalues = [1.0]\n', "lqr"),
        (
            '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\ndistribution = "uniform"\n'
            "low = 0.8\nhigh = 1.2\n",
            "sweep.vary[0].distribution",
        ),
        ('[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [-1.0]\n', "mass_factor"),
    ],
    ids=["sweep-key", "config-key", "controller-param", "no-such-controller", "mode", "value"],
)
def test_bad_keys_are_rejected_in_one_line_naming_the_file_and_the_key(tmp_path, vary, key):
    path = grid_file(tmp_path, vary)
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    msg = str(err.value)
    assert str(path) in msg and key in msg
    assert "\n" not in msg


def test_unknown_top_level_and_sweep_table_keys_list_what_is_allowed(tmp_path):
    path = write(tmp_path, f'base = "{STEP}"\nbogus = 1\n[sweep]\nmode = "grid"\n')
    with pytest.raises(ConfigError, match=r"study\.toml: bogus: unknown key; allowed: name"):
        load_sweep(path)
    path = write(tmp_path, f'base = "{STEP}"\n[sweep]\nmode = "grid"\nsample = 3\n')
    with pytest.raises(ConfigError, match=r"sweep\.sample: unknown key; allowed: mode, samples"):
        load_sweep(path)


def test_each_run_is_one_controller_with_its_own_reproducible_config_and_id(tmp_path):
    path = grid_file(
        tmp_path, '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9]\n'
    )
    sw = load_sweep(path, SHORT)
    assert [r.controller for r in sw.runs] == ["impc", "dob_mpc"]
    assert len({r.run_id for r in sw.runs}) == 2
    for r in sw.runs:
        cfg = tomllib.loads(r.config_toml)
        assert [c["type"] for c in cfg["controllers"]] == [r.controller]
        assert cfg["run"]["duration_s"] == 0.3 and cfg["run"]["seed"] == r.seed
    # The id is the hash of the resolved config: a new duration is a new run.
    assert load_sweep(path, ["run.duration_s=0.4"]).runs[0].run_id != sw.runs[0].run_id
    assert load_sweep(path, SHORT).runs[0].run_id == sw.runs[0].run_id
    assert len(load_sweep(path, SHORT, limit=1).runs) == 1


# ---------------------------------------------------------------------------- execution
def test_a_sweep_on_two_workers_gives_the_metrics_of_the_same_runs_in_process(tmp_path, client):
    path = grid_file(
        tmp_path, '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.85, 1.15]\n'
    )
    sw = load_sweep(path, SHORT)
    result = run_sweep(sw, tmp_path / "out", client=client)
    assert result.n_executed == 4 and result.status_counts["ok"] == 4
    for run in sw.runs:
        rec = json.loads((result.out_dir / "runs" / f"{run.run_id}.json").read_text())
        assert rec["pid"] != os.getpid()  # it ran on a worker
        # The task a worker got, here in a process whose BLAS pool has two threads, as a
        # user's has by default (the suite's own have one: tests/conftest.py): run_one must
        # limit it to the worker's one thread itself.
        with threadpool_limits(limits=2, user_api="blas"):
            local = run_one(spec_dict(run, sw.name, record=False))
        assert local["status"] == rec["status"] == "ok"
        # Identical to the last bit (through the records' strict JSON, which writes an
        # undefined metric, NaN, as null), wall-clock fields aside.
        local_m = json.loads(jsonio.dumps(local["metrics"]))
        assert same(deterministic(local_m), deterministic(rec["metrics"]))
        assert rec["metrics"]["rmse"]["x2"] > 0


def test_a_failing_run_is_recorded_with_its_error_and_the_others_complete(tmp_path, client):
    path = grid_file(
        tmp_path,
        '[[sweep.vary]]\nkey = "plant.model"\nvalues = ["trms", "/no/such/model.xml"]\n'
        '[[sweep.vary]]\nkey = "plant.initial_rates_rad_s"\nvalues = [[0.0, 0.0], [200.0, 0.0]]\n',
    )
    sw = load_sweep(path, SHORT)
    result = run_sweep(sw, tmp_path / "out", client=client)
    assert result.status_counts == {"ok": 2, "diverged": 2, "failed": 4}
    recs = [json.loads(p.read_text()) for p in (result.out_dir / "runs").glob("*.json")]
    assert len(recs) == 8
    for rec in recs:
        assert rec["status"] in STATUSES
        if rec["varied"]["plant.model"] != "trms":
            assert rec["status"] == "failed" and rec["metrics"] is None
            assert "/no/such/model.xml" in rec["error"]
        elif rec["varied"]["plant.initial_rates_rad_s"][0] == 200.0:
            assert rec["status"] == "diverged" and "exceeds" in rec["error"]
            assert rec["metrics"]["status"] == "diverged"
        else:
            assert rec["status"] == "ok" and rec["error"] is None
    # The table has a row per run, failures included, with their errors.
    table = pq.read_table(result.results_parquet).to_pylist()
    assert len(table) == 8
    assert sum(r["status"] == "failed" and "model" in r["error"] for r in table) == 4


def test_running_again_resumes_and_reruns_only_missing_runs(tmp_path, client):
    path = grid_file(
        tmp_path, '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9, 1.1]\n'
    )
    sw = load_sweep(path, SHORT)
    out = tmp_path / "out"
    first = run_sweep(sw, out, client=client)
    assert (first.n_executed, first.n_skipped) == (4, 0)
    stamps = {p.name: p.stat().st_mtime_ns for p in (first.out_dir / "runs").iterdir()}
    again = run_sweep(sw, out, client=client)
    assert (again.n_executed, again.n_skipped) == (0, 4)
    assert {p.name: p.stat().st_mtime_ns for p in (first.out_dir / "runs").iterdir()} == stamps
    (first.out_dir / "runs" / f"{sw.runs[2].run_id}.json").unlink()
    done = []
    third = run_sweep(sw, out, client=client, on_done=done.append)
    assert (third.n_executed, third.n_skipped) == (1, 3)
    assert [r["run_id"] for r in done] == [sw.runs[2].run_id]
    assert len(pq.read_table(third.results_parquet)) == 4
    # No temporary files are left behind by the atomic writes; only the (released) lock file
    # stays, as filelock leaves it on purpose (deleting it would race with a next taker).
    assert [p.name for p in first.out_dir.rglob(".*")] == [LOCK_NAME]


def test_the_table_has_flat_metric_columns_the_varied_keys_and_the_run_facts(tmp_path):
    path = grid_file(
        tmp_path, '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [1.05]\n'
    )
    sw = load_sweep(path, SHORT)
    result = run_sweep(sw, tmp_path / "out")  # in-process: the same records, no cluster
    table = pq.read_table(result.results_parquet)
    cols = table.column_names
    for c in ("run_id", "controller", "status", "error", "seed", "plant.mismatch.mass_factor"):
        assert c in cols
    for c in ("rmse.x1", "rmse.x2", "saturation_fraction.u1", "d_rmse.d1", "compute_time_s.p99"):
        assert c in cols
    rows = table.to_pylist()
    assert [r["controller"] for r in rows] == ["impc", "dob_mpc"]
    assert rows[0]["d_rmse.d1"] is None and rows[1]["d_rmse.d1"] >= 0  # the IMPC has no d̂
    assert json.loads(table.schema.metadata[b"trms_sweep"])["keys"] == sw.keys
    csv = result.results_csv.read_text().splitlines()
    assert len(csv) == 3 and '"rmse.x1"' in csv[0]


def _distributed_log_level() -> int:
    import logging

    return logging.getLogger("distributed").getEffectiveLevel()


def _hold_a_worker(started: str, release: str) -> bool:
    """A task that says it has begun, then stays inside the worker until it is released."""
    from distributed import Event

    Event(started).set()
    return bool(Event(release).wait(timeout=HANG_S))


def test_closing_a_local_cluster_mid_run_mutes_distributeds_logs_in_its_workers_and_here():
    import logging

    from distributed import Client, Event

    names = ("distributed", "tornado", "asyncio")
    before = {n: logging.getLogger(n).level for n in names}
    cluster = start_local_cluster(2)
    c = Client(cluster)
    try:
        # The workers start with errors shown (a heartbeat's failure included).
        assert all(v <= logging.ERROR for v in c.run(_distributed_log_level).values())
        # A worker inside a task, as after Ctrl-C: it stays there until this test releases it,
        # so "mid-run" is a state, not a guess at how long a task takes.
        started, release = Event("held-started", client=c), Event("held-release", client=c)
        busy = c.submit(_hold_a_worker, started.name, release.name, pure=False)
        assert started.wait(timeout=HANG_S), "the held task never began"
        quiet_local_shutdown(c)
        levels = c.run(_distributed_log_level)
        assert len(levels) == 2 and all(v > logging.CRITICAL for v in levels.values())
        assert _distributed_log_level() > logging.CRITICAL
        assert not busy.done()  # muted while the run went on, not after it ended
        release.set()
        assert busy.result(timeout=HANG_S) is True  # it was released, not timed out
    finally:
        c.close()
        cluster.close()
        for n, level in before.items():
            logging.getLogger(n).setLevel(level)


# ---------------------------------------------------------------------------- CLI
def test_the_cli_runs_a_limited_sweep_and_reports_it(tmp_path, client):
    path = grid_file(
        tmp_path, '[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [0.9, 1.0, 1.1]\n'
    )
    out = tmp_path / "out"
    runner = CliRunner()
    args = ["sweep", str(path), "--scheduler", client.scheduler.address, "-o", str(out)]
    res = runner.invoke(app, [*args, "--limit", "3", "--set", SHORT[0], "--record"])
    assert res.exit_code == 0, res.output
    runs = out / "study" / "runs"
    assert len(list(runs.glob("*.json"))) == 3
    assert len(list(runs.glob("*.rrd"))) == 3 and len(list(runs.glob("*.npz"))) == 3
    assert "3 run(s) now, 0 already done; 3 ok" in res.output
    res = runner.invoke(app, [*args, "--limit", "3", "--set", SHORT[0]])
    assert res.exit_code == 0 and "0 run(s) now, 3 already done" in res.output
    res = runner.invoke(app, ["sweep-report", str(out / "study"), "-o", str(tmp_path / "png")])
    assert res.exit_code == 0, res.output
    pngs = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert pngs == ["distributions.png", "vs_plant.mismatch.mass_factor.png"]
    assert all((tmp_path / "png" / p).stat().st_size > 10_000 for p in pngs)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (f'base = "{STEP}"\n[sweep]\nmode = "grids"\n', "sweep.mode"),
        ('base = "nowhere.toml"\n[sweep]\nmode = "grid"\n', "nowhere.toml: no such file"),
    ],
    ids=["bad-mode", "missing-base"],
)
def test_a_bad_sweep_file_exits_2_with_one_line(tmp_path, text, needle):
    text += '[[sweep.vary]]\nkey = "run.seed"\nvalues = [1]\n'
    path = write(tmp_path, text)
    res = CliRunner().invoke(app, ["sweep", str(path), "--workers", "0", "-o", str(tmp_path)])
    assert res.exit_code == 2
    err = res.stderr.strip()
    assert err.startswith("error: ") and "\n" not in err
    assert str(path) in err and needle in err


def test_sweep_report_on_a_folder_without_results_exits_2(tmp_path):
    res = CliRunner().invoke(app, ["sweep-report", str(tmp_path)])
    assert res.exit_code == 2
    assert res.stderr.strip() == f"error: {tmp_path}: no results.parquet (run `trms sweep` first)"


def test_the_robustness_summary_counts_and_pairs_the_runs_of_the_table(tmp_path):
    from tools import robustness as gen

    study = gen.STUDIES["robustness"]
    sw = load_sweep(study, ["run.duration_s=1.0"], limit=8)  # 4 points x 2 controllers
    result = run_sweep(sw, tmp_path)
    text, top = gen.summarise(result.results_parquet.parent, study)
    # The independent count, from the per-run JSON records; a point's two runs share its seed.
    runs = result.results_parquet.parent / "runs"
    recs = [json.loads(p.read_text()) for p in runs.glob("*.json")]
    assert len(recs) == 8
    ok = {(r["controller"], r["seed"]): r["metrics"]["rmse"] for r in recs if r["status"] == "ok"}
    pts = sorted({p for _, p in ok if ("impc", p) in ok and ("dob_mpc", p) in ok})
    for a in ("x1", "x2"):
        lower = sum(ok[("dob_mpc", p)][a] < ok[("impc", p)][a] for p in pts)
        assert f"| DOB-MPC | RMSE {a} | {len(pts)} | {lower} ({lower / len(pts):.0%}) |" in text
    n_ok = {c: sum(1 for k in ok if k[0] == c) for c in ("impc", "dob_mpc")}
    assert f"| IMPC | 4 | {n_ok['impc']} |" in text
    assert f"| DOB-MPC | 4 | {n_ok['dob_mpc']} |" in text
    rhos = [float(v) for v in re.findall(r"\| ([+-]\d\.\d\d)", text)]
    assert rhos and all(-1.0 <= v <= 1.0 for v in rhos)
    assert top in sw.keys


def _strict(text: str):
    """Parse JSON as a strict parser does: bare NaN / Infinity are an error."""

    def reject(name: str):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def test_every_json_a_sweep_writes_is_strict_even_for_a_run_that_diverges_at_t_0(tmp_path):
    # x2 starts beyond its limit (pi/2 rad): both runs diverge at t = 0, with no metric values.
    path = grid_file(
        tmp_path,
        '[[sweep.vary]]\nkey = "run.seed"\nvalues = [1]\n',
        head='set = ["plant.initial_angles_rad=[0.0, 1.6]"]\n',
    )
    result = run_sweep(load_sweep(path, SHORT), tmp_path / "out")
    assert result.status_counts["diverged"] == 2
    records = sorted((result.out_dir / "runs").glob("*.json"))
    assert len(records) == 2
    for rec_path in records:
        rec = _strict(rec_path.read_text())
        assert rec["status"] == "diverged" and "t = 0.000 s" in rec["error"]
        assert rec["metrics"]["rmse"]["x1"] is None  # no sample before the divergence
    _strict((result.out_dir / "sweep.json").read_text())
    meta = pq.read_table(result.results_parquet).schema.metadata[b"trms_sweep"]
    _strict(meta.decode())

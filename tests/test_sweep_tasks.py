"""The tasks of sweeps and tunes on Dask (trms_sim.sweep.tasks): a worker that dies takes only
the run that killed it, and a batch steps on the threads its task may use.

The cluster is a real LocalCluster of 2 one-thread workers, with Dask's allowed failures at 0,
so that a task is declared lost (``KilledWorker``) at its first dead worker rather than after
four (the loop handles both the same way; the test only saves restarts). Dask then also
declares lost the tasks queued on the dead worker behind the one it ran: the loop submits
those again as they were (they logged no start). The truth for the runs that complete is the
same run alone in this process, with batching off.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import mujoco.batch
import pytest

from tests.support.dask_probes import (
    BATCH_THREADS_TOPIC,
    KEY,
    CountBatchThreadsOnWorkers,
    CountedBatch,
    RegisterOnWorkers,
    register_here,
)
from tests.test_sweep_batches import worst_metric
from trms_sim import jsonio
from trms_sim.controller import unregister
from trms_sim.sweep import load_sweep, run_group, run_sweep, run_tasks, spec_dict
from trms_sim.tune.search import run_tune
from trms_sim.tune.spec import load_tune

ROOT = Path(__file__).resolve().parent.parent
STEP = ROOT / "experiments" / "paper_step.toml"
DURATION_S = 0.3


@pytest.fixture(scope="module")
def crashing():
    register_here()
    yield
    unregister(KEY)


@pytest.fixture(scope="module")
def client(crashing):
    import dask
    from distributed import Client

    from trms_sim.sweep import quiet_local_shutdown, start_local_cluster

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        cluster = start_local_cluster(2)
        c = Client(cluster)
        c.register_plugin(RegisterOnWorkers())
        yield c
        quiet_local_shutdown(c)
        c.close()
        cluster.close()


def crashing_base(tmp_path: Path) -> Path:
    """paper_step with the crashing controller, ``DURATION_S`` long."""
    text = STEP.read_text()
    text = text[: text.index("[[controllers]]")] + f'[[controllers]]\ntype = "{KEY}"\n'
    path = tmp_path / "crash.toml"
    path.write_text(text)
    return path


def records(out_dir: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in (out_dir / "runs").glob("*.json")}


def test_a_run_that_kills_its_worker_fails_alone_and_the_rest_of_its_batch_completes(
    tmp_path, client
):
    crashing_base(tmp_path)
    path = tmp_path / "study.toml"
    path.write_text(
        'base = "crash.toml"\n[sweep]\nmode = "grid"\n'
        '[[sweep.vary]]\nkey = "controllers.0.parameters.crash_at_s"\n'
        "values = [99.0, 98.0, 0.1, 97.0]\n"
    )
    sw = load_sweep(path, [f"run.duration_s={DURATION_S}"])
    result = run_sweep(sw, tmp_path / "out", client=client)
    assert "4 of 4 run(s) in 2 lockstep batch(es)" in result.batching
    got = records(result.out_dir)
    assert len(got) == 4
    key = "controllers.0.parameters.crash_at_s"
    crashers = {r for r, rec in got.items() if rec["varied"][key] < DURATION_S}
    assert len(crashers) == 1
    # The batch mates of the run that kills its worker complete; the run fails, and says why.
    assert {r: rec["status"] for r, rec in got.items() if r not in crashers} == dict.fromkeys(
        set(got) - crashers, "ok"
    )
    for run_id, rec in got.items():
        if run_id in crashers:
            assert rec["status"] == "failed" and rec["metrics"] is None
            assert "crashes its worker" in rec["error"] and "KilledWorker" in rec["error"]
            assert "its batch of 2 had lost its worker too" in rec["error"]
            assert rec["worker_lost"] is True
        else:
            assert "worker_lost" not in rec
    assert result.status_counts == {"ok": 3, "diverged": 0, "failed": 1}
    assert {r["run_id"] for r in result.failed} == crashers
    # The runs that completed, run again alone here with batching off (the crashers are left
    # out: in this process they would end the test), give the same metrics.
    for run in sw.unique_runs:
        if run.run_id in crashers:
            continue
        (alone,) = run_group([spec_dict(run, sw.name, False)])
        want = json.loads(jsonio.dumps(alone["metrics"]))  # as its record file holds it
        assert worst_metric(got[run.run_id]["metrics"], want) <= 1e-12


TUNE = """
name = "crashy"
base = "crash.toml"
set = ["run.duration_s=DURATION"]

[controller]
type = "KEY"

[search]
sampler = "random"
trials = 4
seed = 0
evaluate_defaults = false

[[search.parameters]]
name = "crash_at_s"
low = 0.05
high = 0.55

[[objective]]
metric = "iae"
axes = ["x1"]
weight = 1.0
"""


def test_a_tune_trial_whose_run_kills_its_worker_fails_and_its_batch_mates_are_told(
    tmp_path, client
):
    crashing_base(tmp_path)
    path = tmp_path / "crashy.toml"
    path.write_text(TUNE.replace("DURATION", str(DURATION_S)).replace("KEY", KEY))
    tune = load_tune(path, [])
    result = run_tune(tune, tmp_path / "out", client=client, batch_size=4)
    import pyarrow.parquet as pq

    rows = pq.read_table(result.out_dir / "trials.parquet").to_pylist()
    assert len(rows) == 4
    # A trial crashes its worker exactly when its crash time falls inside the run.
    want = ["failed" if r["crash_at_s"] < DURATION_S else "ok" for r in rows]
    assert [r["status"] for r in rows] == want
    assert "failed" in want and "ok" in want  # the seed's draws show both cases
    for r in rows:
        if r["status"] == "failed":
            assert "crashes its worker" in r["error"]
        else:
            assert math.isfinite(r["objective"]) and r["error"] is None


def mass_specs(tmp_path: Path, n: int) -> list[dict]:
    """``n`` short runs (the crashing controller, never crashing) of other masses: one batch."""
    values = ", ".join(f"{0.9 + 0.05 * i:.2f}" for i in range(n))
    path = tmp_path / "masses.toml"
    path.write_text(
        f'base = "{crashing_base(tmp_path)}"\n[sweep]\nmode = "grid"\n'
        f'[[sweep.vary]]\nkey = "plant.mismatch.mass_factor"\nvalues = [{values}]\n'
    )
    sw = load_sweep(path, ["run.duration_s=0.2"])
    return [spec_dict(run, sw.name, False) for run in sw.unique_runs]


def test_a_batch_on_a_one_thread_dask_worker_steps_on_one_thread(tmp_path, client):
    assert set(client.nthreads().values()) == {1}
    client.register_plugin(CountBatchThreadsOnWorkers())
    got: list[dict] = []
    run_tasks([mass_specs(tmp_path, 3)], got.append, client)
    assert [r["status"] for r in got] == ["ok"] * 3
    assert {r["batch_size"] for r in got} == {3}
    # MuJoCo's own count of the batch's threads, logged on the worker that stepped it.
    assert [m for _, m in client.get_events(BATCH_THREADS_TOPIC)] == [1]


def test_a_batch_run_in_this_process_steps_on_the_cores_this_process_may_use(
    tmp_path, monkeypatch, crashing
):
    monkeypatch.setattr(mujoco.batch, "Batch", CountedBatch)
    monkeypatch.setattr(CountedBatch, "made", [])
    got: list[dict] = []
    run_tasks([mass_specs(tmp_path, 2)], got.append, None)
    assert {r["batch_size"] for r in got} == {2}
    assert CountedBatch.made == [len(os.sched_getaffinity(0))]

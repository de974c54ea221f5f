"""A sweep in lockstep batches against the same sweep run by run, on the same local workers.

The study is a shipped sweep file (``experiments/sweeps/gust_rejection.toml`` by default:
200 random mismatch and gust draws on ``gust_hold``, 10 s each, IMPC, DOB-MPC and the
offset-free DOB-MPC: 600 runs). It runs twice on one ``LocalCluster`` of ``--workers``
processes (warmed up first: a short run alone and a short batch on each), into fresh
folders: with the default lockstep batches
(:data:`trms_sim.sweep.DEFAULT_BATCH_SIZE`) and with batching off (``batch_size=1``, every
run its own task through the per-run engine). ``--order`` says which goes first; the 1-min
load average is kept before and after each. The two sets of records are then compared: the
same statuses and errors, and every metric equal to 1e-12 relative (wall-clock metrics
aside), or the benchmark fails.

Run from the repository root::

    python -m benchmarks.bench_sweep_batches                     # the JSON and the docs block
    python -m benchmarks.bench_sweep_batches --limit 60 --set run.duration_s=2 --no-docs

Writes ``benchmarks/results/bench_sweep_batches.json`` and the generated block
``sweep-batches`` in ``docs/sweeps.md``, and prints it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
COMMAND = "python -m benchmarks.bench_sweep_batches"
WALL_CLOCK = ("compute_time_s", "deadline_misses")


def worst(a: Any, b: Any) -> float:
    """The largest |a − b| / max(1, |b|) over two metric trees (NaN == NaN); inf on mismatch."""
    if isinstance(b, dict):
        if not isinstance(a, dict) or a.keys() != b.keys():
            return math.inf
        return max((worst(a[k], b[k]) for k in b if k not in WALL_CLOCK), default=0.0)
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
        return abs(a - b) / max(1.0, abs(b))
    return 0.0 if a == b else math.inf


def timed(sweep: Any, client: Any, batch_size: int, out: Path) -> dict[str, Any]:
    """Run the sweep into ``out``; return its wall time, load, counts and records."""
    from trms_sim.sweep import run_sweep

    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    res = run_sweep(sweep, out, client=client, batch_size=batch_size)
    wall = time.perf_counter() - t0
    recs = {p.stem: json.loads(p.read_text()) for p in (res.out_dir / "runs").glob("*.json")}
    return {
        "batch_size": batch_size,
        "wall_s": wall,
        "load_before": load0,
        "load_after": os.getloadavg()[0],
        "status_counts": res.status_counts,
        "batching": res.batching,
        # The runs' CPU time in the workers: what the load cannot stretch (a batched record
        # holds its share of its batch's).
        "cpu_s": sum(float(r.get("cpu_time_s") or 0.0) for r in recs.values()),
        "records": recs,
    }


def warm_up(client: Any, sweep: Any) -> None:
    """Run a short run alone and a short batch of two on every worker (imports, compiles)."""
    import tomllib

    from trms_sim.config import dump_toml
    from trms_sim.sweep import run_group, spec_dict

    specs = []
    for run in sweep.runs[:2]:
        spec = spec_dict(run, "warmup", False)
        data = tomllib.loads(spec["config_toml"])
        data["run"]["duration_s"] = 0.2
        specs.append(dict(spec, config_toml=dump_toml(data)))
    futs = []
    for w in client.scheduler_info()["workers"]:
        for group in ([specs[0]], specs):
            futs.append(
                client.submit(run_group, group, workers=[w], pure=False, allow_other_workers=False)
            )
    client.gather(futs)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Measure, compare, write the JSON and the docs block."""
    from distributed import Client

    from benchmarks.bench_sweep import machine
    from trms_sim.sweep import DEFAULT_BATCH_SIZE, load_sweep, start_local_cluster

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--sweep", type=Path, default=ROOT / "experiments" / "sweeps" / "gust_rejection.toml"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="only the first N runs")
    ap.add_argument("--set", dest="set_", action="append", default=[], help="key=value")
    ap.add_argument("--order", choices=("batched-first", "alone-first"), default="batched-first")
    ap.add_argument(
        "--json", type=Path, default=ROOT / "benchmarks" / "results" / "bench_sweep_batches.json"
    )
    ap.add_argument("--docs", type=Path, default=ROOT / "docs" / "sweeps.md")
    ap.add_argument("--no-docs", action="store_true")
    args = ap.parse_args(argv)
    sweep = load_sweep(args.sweep, args.set_, args.limit)
    facts = machine()  # before the runs: the commit that runs, not one made meanwhile
    sizes = [DEFAULT_BATCH_SIZE, 1]
    if args.order == "alone-first":
        sizes.reverse()
    cluster = start_local_cluster(args.workers)
    client = Client(cluster)
    try:
        warm_up(client, sweep)
        with tempfile.TemporaryDirectory() as tmp:
            modes = {n: timed(sweep, client, n, Path(tmp) / f"b{n}") for n in sizes}
    finally:
        client.close()
        cluster.close()
    batched, alone = modes[DEFAULT_BATCH_SIZE], modes[1]
    got, want = batched.pop("records"), alone.pop("records")
    same_status = got.keys() == want.keys() and all(
        (got[k]["status"], got[k]["error"]) == (w["status"], w["error"]) for k, w in want.items()
    )
    diff = max((worst(got[k]["metrics"], w["metrics"]) for k, w in want.items()), default=0.0)
    doc = {
        "benchmark": "bench_sweep_batches",
        "command": COMMAND,
        "sweep": str(args.sweep.resolve().relative_to(ROOT))
        if args.sweep.resolve().is_relative_to(ROOT)
        else str(args.sweep),
        "set": args.set_,
        "runs": len(sweep.runs),
        "workers": args.workers,
        "order": args.order,
        "batched": batched,
        "alone": alone,
        "ratio_alone_over_batched": alone["wall_s"] / batched["wall_s"],
        "same_statuses": same_status,
        "worst_metric_difference": diff,
        "machine": facts,
    }
    from benchmarks.common import publish_results

    publish_results(
        doc,
        markdown(doc),
        json_path=args.json,
        docs=None if args.no_docs else args.docs,
        block="sweep-batches",
        command=COMMAND,
    )
    if not same_status or diff > 1e-12:
        raise SystemExit(f"batched records differ from the per-run ones (worst {diff:.3g})")
    return doc


def markdown(doc: dict[str, Any]) -> str:
    """The docs block: the two wall times, their ratio, the load, the agreement."""
    from tools.docgen import markdown_table

    rows = []
    for name, m in (("lockstep batches", doc["batched"]), ("run by run", doc["alone"])):
        c = m["status_counts"]
        rows.append([
            f"{name} (batch size {m['batch_size']})", f"{m['wall_s']:.1f}",
            f"{m['load_before']:.1f} / {m['load_after']:.1f}",
            f"{c['ok']} / {c['diverged']} / {c['failed']}",
        ])  # fmt: skip
    header = ["mode", f"{doc['runs']} runs: wall time [s]", "1-min load before / after",
              "ok / diverged / failed"]  # fmt: skip
    mc = doc["machine"]
    extra = f" with {', '.join(doc['set'])}" if doc["set"] else ""
    return "\n".join([
        markdown_table(header, rows),
        "",
        f"Run by run over batched: {doc['ratio_alone_over_batched']:.2f}x in wall time"
        + (
            f", {doc['alone']['cpu_s'] / doc['batched']['cpu_s']:.2f}x in the runs' CPU time "
            f"({doc['alone']['cpu_s']:.0f} s against {doc['batched']['cpu_s']:.0f} s)"
            if doc["batched"].get("cpu_s")
            else ""
        )
        + f", on {doc['workers']} "
        f"local workers, {doc['order']}. {doc['batched']['batching']}. Every record agrees: "
        f"the same statuses and errors, metrics within {doc['worst_metric_difference']:.1g} "
        "relative (wall-clock metrics aside).",
        "",
        f"Study: {doc['sweep']}{extra}. Machine: {mc.get('cpu')}, {mc.get('cores')} cores; "
        f"trms-sim {mc.get('trms_sim')} ({mc.get('commit')}). The machine is shared: the load "
        "says how much; the ratio is of two runs minutes apart on the same cluster.",
    ])  # fmt: skip


if __name__ == "__main__":
    main()

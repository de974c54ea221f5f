"""Sweep throughput: runs per second in-process and on 1 and 2 local Dask workers.

The study is fixed: the paper step scenario at its full 10 s, a grid of 4 beam-mass factors
(0.9, 0.95, 1.05, 1.1) times both controllers (impc, dob_mpc), so 8 runs. Each mode runs the
study ``--repeats`` times into a fresh output folder (nothing resumed) after a warm-up run
per worker (imports, first MuJoCo compile), and the median wall time is reported; cluster
start-up is timed separately. The repeats are interleaved across the modes, so drifting load
from other processes spreads over all of them; each run's CPU time is kept beside its wall
time. From the 1-worker rate it estimates what a 10,000-run study of the same mix costs.
Every run goes alone (``batch_size=1``): the per-run engine's throughput; the same study's
runs in lockstep batches are ``benchmarks.bench_sweep_batches``.

Run from the repository root::

    python -m benchmarks.bench_sweep            # writes the JSON and the docs/sweeps.md table

Writes ``benchmarks/results/bench_sweep.json`` and the generated block ``sweep-benchmark`` in
``docs/sweeps.md``, and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from distributed import Client

    from trms_sim.sweep import Sweep

ROOT = Path(__file__).resolve().parent.parent
COMMAND = "python -m benchmarks.bench_sweep"
N_STUDY = 10_000
STUDY = """name = "bench"
description = "Benchmark: paper step scenario, 4 beam-mass factors x both controllers."
base = "{base}"
set = ["run.seed=0"]

[sweep]
mode = "grid"

[[sweep.vary]]
key = "plant.mismatch.mass_factor"
values = [0.9, 0.95, 1.05, 1.1]
"""


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import dask
    import distributed
    import mujoco
    import numpy

    from trms_sim import __version__

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
        # Uncommitted changes to the code that runs (not to docs or to other benchmarks).
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "trms_sim", "controllers"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        ).stdout.strip()
        commit += "+dirty" if dirty else ""
    except OSError:
        commit = ""
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "mujoco": mujoco.__version__,
        "dask": dask.__version__,
        "distributed": distributed.__version__,
        "trms_sim": __version__,
        "commit": commit,
    }


def warm_up(client: Client, sweep: Sweep) -> None:
    """Run one short run on every worker so imports and first compiles are not timed."""
    from trms_sim.sweep import run_one, spec_dict

    spec = spec_dict(sweep.runs[0], "warmup", False)
    spec["config_toml"] = spec["config_toml"].replace("duration_s = 10.0", "duration_s = 0.2")
    workers = list(client.scheduler_info()["workers"])
    futs = [
        client.submit(run_one, spec, workers=[w], pure=False, allow_other_workers=False)
        for w in workers
    ]
    client.gather(futs)


class Mode:
    """One way of running the study: in-process (0 workers) or a LocalCluster of N workers."""

    def __init__(self, workers: int, sweep: Sweep) -> None:
        from distributed import Client

        from trms_sim.sweep import run_one, spec_dict, start_local_cluster

        self.workers = workers
        self.cluster = self.client = None
        self.startup_s = 0.0
        self.times: list[float] = []
        self.per_run: dict[str, list[tuple[float, float]]] = {}
        self.loads: list[float] = []
        if workers > 0:
            t0 = time.perf_counter()
            self.cluster = start_local_cluster(workers)
            self.client = Client(self.cluster)
            self.startup_s = time.perf_counter() - t0
            warm_up(self.client, sweep)
        else:
            spec = spec_dict(sweep.runs[0], "warmup", False)
            spec["config_toml"] = spec["config_toml"].replace(
                "duration_s = 10.0", "duration_s = 0.2"
            )
            run_one(spec)

    def once(self, sweep: Sweep) -> None:
        """Run the whole study once into a fresh folder and keep its timings."""
        from trms_sim.sweep import run_sweep

        self.loads.append(os.getloadavg()[0])
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            # Batching off: this is the per-run throughput (one run a task); lockstep batches
            # are measured by benchmarks.bench_sweep_batches.
            result = run_sweep(sweep, Path(tmp), client=self.client, batch_size=1)
            self.times.append(time.perf_counter() - t0)
            assert result.status_counts["ok"] == len(sweep.runs), result.status_counts
            for p in (result.out_dir / "runs").glob("*.json"):
                rec = json.loads(p.read_text())
                self.per_run.setdefault(rec["controller"], []).append(
                    (rec["wall_time_s"], rec["cpu_time_s"])
                )

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def summary(self, n_runs: int) -> dict:
        med = statistics.median(self.times)
        return {
            "workers": self.workers,
            "startup_s": self.startup_s,
            "wall_times_s": self.times,
            "median_s": med,
            "min_s": min(self.times),
            "runs_per_s": n_runs / med,
            "run_wall_s_by_controller": {
                k: statistics.median(w for w, _ in v) for k, v in self.per_run.items()
            },
            "run_cpu_s_by_controller": {
                k: statistics.median(c for _, c in v) for k, v in self.per_run.items()
            },
            "load_average_1min": self.loads,
        }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="repeats per mode (median)")
    ap.add_argument(
        "--json", type=Path, default=ROOT / "benchmarks" / "results" / "bench_sweep.json"
    )
    ap.add_argument("--docs", type=Path, default=ROOT / "docs" / "sweeps.md")
    ap.add_argument("--no-docs", action="store_true", help="do not rewrite the docs table")
    ap.add_argument(
        "--from-json",
        type=Path,
        help="re-render a saved result (e.g. one measured on a quiet machine) without measuring",
    )
    args = ap.parse_args(argv)
    if args.from_json is not None:
        doc = json.loads(args.from_json.read_text())
        return publish(doc, args)

    from trms_sim.sweep import load_sweep

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(STUDY.format(base=ROOT / "experiments" / "paper_step.toml"))
        sweep = load_sweep(path)
        runners = []
        try:
            for w in (0, 1, 2):
                runners.append(Mode(w, sweep))
            # Interleaved repeats: load from other processes drifts; this spreads it evenly.
            for _ in range(args.repeats):
                for m in runners:
                    m.once(sweep)
        finally:
            for m in reversed(runners):  # LIFO: each cluster restores the log level it found
                m.close()
        modes = [m.summary(len(sweep.runs)) for m in runners]

    one, two = modes[1], modes[2]
    per_worker = one["runs_per_s"]  # 1 worker: the per-worker rate, Dask overhead included
    worker_hours = N_STUDY / per_worker / 3600
    # The same from CPU time per run (controllers in equal parts): what a dedicated core costs.
    cpu = [statistics.mean(m["run_cpu_s_by_controller"].values()) for m in modes]
    cpu_per_run = statistics.median(cpu)
    doc = {
        "benchmark": "bench_sweep",
        "study": {
            "scenario": "paper_step (10 s simulated, 1 kHz physics and control)",
            "runs": len(sweep.runs),
            "controllers": ["impc", "dob_mpc"],
            "varied": "plant.mismatch.mass_factor in (0.9, 0.95, 1.05, 1.1)",
        },
        "repeats": args.repeats,
        "machine": machine(),
        "modes": modes,
        "speedup_2_vs_1": two["runs_per_s"] / one["runs_per_s"],
        "parallel_efficiency_2": two["runs_per_s"] / (2 * one["runs_per_s"]),
        "estimate_10k": {
            "runs": N_STUDY,
            "runs_per_s_per_worker": per_worker,
            "worker_hours": worker_hours,
            "assumption": (
                "the same mix (paper_step, 10 s, impc and dob_mpc in equal parts) on workers "
                "as fast as one worker here (a core each, 1 thread), scaling linearly: runs are "
                "independent, and a task costs the scheduler about 1 ms against "
                f"{1000 / per_worker:.0f} ms per run here; a 20 s scenario (the circle) "
                "costs about twice as much"
            ),
            "wall_h_on_32_workers": worker_hours / 32,
            "cpu_s_per_run": cpu_per_run,
            "cpu_hours": N_STUDY * cpu_per_run / 3600,
        },
    }
    return publish(doc, args)


def publish(doc: dict, args: argparse.Namespace) -> dict:
    """Write the result JSON, print the Markdown table and put it in the docs."""
    from benchmarks.common import publish_results

    publish_results(
        doc,
        markdown(doc),
        json_path=args.json,
        docs=None if args.no_docs else args.docs,
        block="sweep-benchmark",
        command=COMMAND,
        write_json=args.from_json is None or args.from_json.resolve() != args.json.resolve(),
    )
    return doc


def markdown(doc: dict) -> str:
    from tools.docgen import markdown_table

    rows = []
    for m in doc["modes"]:
        w = m["workers"]
        label = "in-process (--workers 0)" if w == 0 else f"{w} worker{'s' if w > 1 else ''}"
        rw, rc = m["run_wall_s_by_controller"], m["run_cpu_s_by_controller"]
        nan = float("nan")
        rows.append(
            [
                label,
                f"{m['median_s']:.2f} ({m['min_s']:.2f})",
                f"{m['runs_per_s']:.2f}",
                f"{m['runs_per_s'] / max(1, m['workers']):.2f}",
                f"{rw.get('impc', nan):.2f} / {rw.get('dob_mpc', nan):.2f}",
                f"{rc.get('impc', nan):.2f} / {rc.get('dob_mpc', nan):.2f}",
                "–" if m["workers"] == 0 else f"{m['startup_s']:.1f}",
            ]
        )
    header = [
        "mode",
        f"{doc['study']['runs']} runs: wall time, median (min) of {doc['repeats']} [s]",
        "runs/s",
        "runs/s per worker",
        "one run wall, impc / dob_mpc [s]",
        "one run CPU, impc / dob_mpc [s]",
        "cluster start [s]",
    ]
    mc = doc["machine"]
    est = doc["estimate_10k"]
    lines = [
        markdown_table(header, rows),
        "",
        f"2 workers vs 1: {doc['speedup_2_vs_1']:.2f}x "
        f"(parallel efficiency {doc['parallel_efficiency_2']:.0%}).",
        f"A {est['runs']:,}-run study of this mix: {est['worker_hours']:.1f} worker-hours at "
        f"{est['runs_per_s_per_worker']:.2f} runs/s per worker, about "
        f"{est['wall_h_on_32_workers'] * 60:.0f} min on 32 workers "
        f"({est['cpu_hours']:.1f} h from the CPU time per run, {est['cpu_s_per_run']:.2f} s). "
        f"Assumption: {est['assumption']}.",
        "",
        f"Study: {doc['study']['scenario']}, {doc['study']['varied']}, both controllers. "
        f"Machine: {mc['cpu']}, {mc['cores']} cores, {mc['os']}; Python {mc['python']}, "
        f"numpy {mc['numpy']}, MuJoCo {mc['mujoco']}, dask {mc['dask']}, "
        f"distributed {mc['distributed']}, trms-sim {mc['trms_sim']} ({mc['commit']}). "
        "Repeats interleaved across the modes; 1-min load average before the repeats: "
        + ", ".join(f"{statistics.median(m['load_average_1min']):.1f}" for m in doc["modes"])
        + " (the machine is shared; a run's wall time above its CPU time is time it waited "
        "for a core).",
    ]
    if doc.get("note"):
        lines += ["", f"Note: {doc['note']}"]
    return "\n".join(lines)


if __name__ == "__main__":
    main()

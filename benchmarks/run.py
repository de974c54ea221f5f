"""Run every benchmark in one process and write ``results.json`` (and ``docs/performance.md``).

Usage, from the repository root::

    python -m benchmarks.run --out benchmarks/results.json --docs docs/performance.md
    python -m benchmarks.run --quick --out runs/bench-quick.json     # CI: well under a minute

One process, so that every ratio (controller vs bare loop, ours vs the peers, 1 vs default
BLAS threads) is between numbers measured minutes apart on the same machine state; repeats
of timed configurations are interleaved so that drifting load spreads over all of them.
The memory probes and ``trms run`` are subprocesses started from this run.

BLAS: the timed in-process sections run with the BLAS pools limited to one thread
(``--blas-threads``; threadpoolctl), as a control loop should; one section measures the same
controllers with the default pool size, to show whether it matters.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from benchmarks.common import (
    FULL,
    QUICK,
    ROOT,
    Log,
    Settings,
    blas_info,
    blas_threads,
    clean,
    environment,
    quiet_stdout,
)


def _log(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _cpu_s() -> float:
    """Return the CPU time [s] of this process and of the children it has waited for."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _sweep_results() -> dict[str, Any]:
    """Return the sweep benchmark's last results (``benchmarks.bench_sweep``), if present."""
    path = ROOT / "benchmarks" / "results" / "bench_sweep.json"
    if not path.exists():
        return {"available": False, "path": str(path.relative_to(ROOT))}
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return {"available": False, "error": str(exc)}
    modes = [
        {
            "workers": m.get("workers"),
            "runs_per_s": m.get("runs_per_s"),
            "median_s": m.get("median_s"),
            "wall_times_s": m.get("wall_times_s"),
        }
        for m in doc.get("modes", [])
    ]
    # The overhead of running on Dask: the wall time the workers held, over the CPU time the
    # runs themselves took (each controller's median run, times its runs in the study).
    overhead = None
    two = [m for m in doc.get("modes", []) if m.get("workers") == 2]
    n_runs = (doc.get("study") or {}).get("runs")
    cpu = two[0].get("run_cpu_s_by_controller") if two else None
    overhead_fastest = None
    if two and n_runs and cpu:
        per_run = sum(cpu.values()) / len(cpu)
        overhead = two[0]["median_s"] * 2 / (n_runs * per_run)
        if two[0].get("wall_times_s"):
            overhead_fastest = min(two[0]["wall_times_s"]) * 2 / (n_runs * per_run)
    return {
        "available": True,
        "path": str(path.relative_to(ROOT)),
        "study": doc.get("study", {}),
        "repeats": doc.get("repeats"),
        "machine": doc.get("machine", {}),
        "modes": modes,
        "speedup_2_vs_1": doc.get("speedup_2_vs_1"),
        "overhead_2_workers": overhead,
        "overhead_2_workers_fastest_repeat": overhead_fastest,
    }


def _results_file(name: str) -> dict[str, Any]:
    """Return a stand-alone benchmark's last results, ``benchmarks/results/<name>``, if present.

    ``bench_batch.json`` (``benchmarks.bench_batch``) and ``bench_env_vector.json``
    (``benchmarks.bench_env --vector-out``) are written by their own commands; the results
    document copies them, and their captions date them.
    """
    path = ROOT / "benchmarks" / "results" / name
    if not path.exists():
        return {"available": False, "path": str(path.relative_to(ROOT))}
    try:
        doc: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return {"available": False, "error": str(exc)}
    return {"available": True, "path": str(path.relative_to(ROOT)), **doc}


def _environment_with_blas(command: str, blas: int | None) -> tuple[dict[str, Any], int | None]:
    """Return the run's environment record and the BLAS pool's default thread count (None: no
    pool the benchmarks can limit, so the BLAS check is skipped)."""
    env = environment(command)
    pools = [p for p in blas_info() if p.get("internal_api") in ("openblas", "mkl", "blis")]
    default_threads = pools[0]["num_threads"] if pools else None
    env["blas_threads_timed"] = blas if pools else None
    env["blas_threads_default"] = default_threads
    return env, default_threads


def _quick_imports(doc: dict[str, Any], settings: Settings) -> float | None:
    """Return the quick mode's import time [s], the profile's ``-X importtime`` process (timed
    once for both sections); None in the full run, which times the imports in ``e2e`` too."""
    if not settings.quick or not isinstance(doc.get("profile"), dict):
        return None
    wall: float | None = doc["profile"].get("imports", {}).get("process_wall_s")
    return wall


def run_all(settings: Settings, blas: int | None, command: str, log: Log = _log) -> dict[str, Any]:
    """Run every section; return the results document (not yet cleaned for JSON)."""
    from benchmarks.bench_env import run_env
    from benchmarks.layers import run_blas_check, run_gc_check, run_layers
    from benchmarks.peers import run_peers
    from benchmarks.process import run_e2e, run_memory
    from benchmarks.profiles import run_profile
    from benchmarks.rig import run_rig
    from benchmarks.scaling import run_scaling
    from benchmarks.solvers import run_solvers
    from benchmarks.targets import evaluate

    env, default_threads = _environment_with_blas(command, blas)
    doc: dict[str, Any] = {"quick": settings.quick, "repeats": settings.repeats, "environment": env}
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    t_all = time.perf_counter()

    failed: dict[str, str] = {}

    def section(name: str, fn: Callable[[], Any], default: Any = None) -> Any:
        # One failing section (a peer library, a subprocess) must not lose the others' minutes
        # of measurements: it is recorded, the run goes on, and main() exits non-zero.
        t0, c0 = time.perf_counter(), _cpu_s()
        log(f"section {name} ...")
        try:
            out = fn()
        except Exception:  # noqa: BLE001
            failed[name] = traceback.format_exc()
            log(f"section {name} FAILED:\n{failed[name]}")
            out = {"error": failed[name].strip().splitlines()[-1]} if default is None else default
        timings[name], cpu[name] = time.perf_counter() - t0, _cpu_s() - c0
        log(f"section {name}: {timings[name]:.1f} s wall, {cpu[name]:.1f} s CPU")
        return out

    with blas_threads(blas), quiet_stdout():
        doc.update(section("layers", lambda: run_layers(settings, log), {}))
        doc["solvers"], data = section(
            "solvers", lambda: run_solvers(settings, log), ({"error": "failed"}, None)
        )
        if data is None:
            doc["peers"] = {"skipped": "the solver section failed: no reference replay"}
        else:
            doc["peers"] = section("peers", lambda: run_peers(data, settings, log))
        doc["scaling"] = section("scaling", lambda: run_scaling(settings, log))
        doc["gc"] = section("gc", lambda: run_gc_check(settings, log))
        doc["rig"] = section("rig", lambda: run_rig(settings, log))
    doc["blas_threads"] = section("blas", lambda: run_blas_check(settings, default_threads, log))
    doc["env"] = section("env", lambda: run_env(settings, log))
    doc["profile"] = section("profile", lambda: run_profile(settings, log))
    doc["memory"] = section("memory", lambda: run_memory(settings, log))
    doc["e2e"] = section("e2e", lambda: run_e2e(settings, log, _quick_imports(doc, settings)))
    doc["sweeps"] = _sweep_results()
    doc["batch"] = _results_file("bench_batch.json")
    doc["vector_env"] = _results_file("bench_env_vector.json")
    doc["targets"] = section("targets", lambda: evaluate(doc), [])
    doc["failed_sections"] = failed
    env["load_average_end"] = list(os.getloadavg())
    env |= {"section_seconds": timings, "section_cpu_s": cpu}  # cpu: children's included
    env["total_seconds"] = time.perf_counter() - t_all
    return doc


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Parse the command line, run the benchmarks, write the JSON (and the docs)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny variant for CI (no peers)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results.json")
    ap.add_argument("--docs", type=Path, default=None, help="rewrite this Markdown's blocks")
    ap.add_argument("--repeats", type=int, default=None, help="override the repeats")
    ap.add_argument("--no-peers", action="store_true", help="skip cvxpy and do-mpc")
    ap.add_argument(
        "--from-json",
        type=Path,
        default=None,
        help="measure nothing: rewrite --docs from this results file",
    )
    ap.add_argument(
        "--blas-threads",
        default="1",
        help="BLAS threads for the timed sections: a number, or 'default' (no limit)",
    )
    args = ap.parse_args(argv)
    if args.from_json is not None:
        from benchmarks.report import write_docs
        from benchmarks.targets import evaluate

        doc: dict[str, Any] = json.loads(args.from_json.read_text())
        # The sweep section is a copy of bench_sweep.json: when that file is still the same
        # measurement (the same commit), copy it again, so newer fields of the copy show.
        fresh = _sweep_results()
        commit = (doc.get("sweeps") or {}).get("machine", {}).get("commit")
        if fresh.get("available") and fresh.get("machine", {}).get("commit") == commit:
            doc["sweeps"] = fresh
        doc["batch"] = _results_file("bench_batch.json")  # copies, as the sweeps
        doc["vector_env"] = _results_file("bench_env_vector.json")
        doc["targets"] = evaluate(doc)  # the targets' wording may be newer than the file
        write_docs(doc, args.docs or ROOT / "docs" / "performance.md")
        return doc
    settings = QUICK if args.quick else FULL
    if args.repeats is not None or args.no_peers:
        from dataclasses import replace

        settings = replace(
            settings,
            repeats=args.repeats or settings.repeats,
            peers=settings.peers and not args.no_peers,
        )
    blas = None if args.blas_threads == "default" else int(args.blas_threads)
    command = "python -m benchmarks.run " + " ".join(argv if argv is not None else sys.argv[1:])
    # clean() rebuilds a mapping as a dict, so the document stays a dict.
    doc = cast(dict[str, Any], clean(run_all(settings, blas, command.strip())))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    _log(f"wrote {args.out}")
    if doc["failed_sections"]:
        _log(f"sections failed: {', '.join(doc['failed_sections'])}; the docs are left as they are")
        raise SystemExit(1)
    if args.docs is not None:
        from benchmarks.report import write_docs

        write_docs(doc, args.docs)
        _log(f"rewrote the generated blocks of {args.docs}")
    return doc


if __name__ == "__main__":
    main()

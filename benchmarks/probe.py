"""Memory probes, one fresh process per configuration: ``python -m benchmarks.probe ...``.

A fresh process per configuration keeps the numbers clean: nothing that an earlier
configuration allocated (or that the allocator kept) is counted. Each probe prints one JSON
line on stdout. Sizes in MiB:

* ``rss_baseline_MiB``: resident set after the imports and set-up, before the measured work;
* ``maxrss_MiB``: the process's peak resident set (``VmHWM``), after the work;
* ``growth_MiB``: the difference, what the work itself added at its peak;
* ``tracemalloc_peak_MiB`` (``run`` only): the peak of Python/numpy allocations during a
  second, identical run under ``tracemalloc`` (Rust and C allocations, e.g. Rerun's, are not
  traced; the resident-set numbers count them).

Commands:

* ``build --horizon N``: build the IMPC with horizon N;
* ``run --controller KEY [--record] [--set key=value ...]``: build and run the step scenario
  for one controller, with or without a Rerun recording to a temporary file;
* ``forked``: a JSON list of such command lines on stdin, each run in a child forked after
  the imports (:func:`run_probes` with ``shared``); one JSON list on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def _maxrss_mib() -> float:
    # VmHWM, not getrusage's ru_maxrss: a child started by fork + exec inherits the parent's
    # ru_maxrss (this benchmark's own, far larger), while VmHWM belongs to the new image.
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _build(args: argparse.Namespace) -> dict[str, Any]:
    from trms_sim.controller import make
    from trms_sim.model import nominal_model

    nom = nominal_model()
    make("impc", nom, {"horizon_steps": 1})  # warm every lazy import and code path first
    base = _rss_mib()
    ctrl = make("impc", nom, {"horizon_steps": args.horizon})
    peak = _maxrss_mib()
    del ctrl
    return {"rss_baseline_MiB": base, "maxrss_MiB": peak, "growth_MiB": peak - base}


def _run(args: argparse.Namespace) -> dict[str, Any]:
    from trms_sim.config import load_experiment
    from trms_sim.experiment import run_controller
    from trms_sim.recording import Recorder  # imported by `trms run` whether it records or not

    exp, _ = load_experiment(ROOT / "experiments" / "paper_step.toml", args.set)
    cc = next(c for c in exp.controllers if c.name == args.controller)
    with tempfile.TemporaryDirectory(prefix="trms-probe-") as tmp:

        def once(tag: str) -> int:
            rec = None
            path = Path(tmp) / f"{tag}.rrd"
            if args.record:
                rec = Recorder(path, recording_name=f"probe/{cc.name}", rig_rate_hz=50.0)
            traj = run_controller(exp, cc, recorder=rec)
            if traj.status != "ok":
                raise SystemExit(f"probe run diverged: {traj.failure}")
            return path.stat().st_size if path.exists() else 0

        base = _rss_mib()
        size = once("plain")
        peak = _maxrss_mib()
        tracemalloc.start()
        once("traced")
        _, traced_peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return {
        "rss_baseline_MiB": base,
        "maxrss_MiB": peak,
        "growth_MiB": peak - base,
        "tracemalloc_peak_MiB": traced_peak / 2**20,
        "rrd_bytes": size,
    }


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description="memory probe, one configuration per process")
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build")
    b.add_argument("--horizon", type=int, required=True)
    r = sub.add_parser("run")
    r.add_argument("--controller", required=True)
    r.add_argument("--record", action="store_true")
    r.add_argument("--set", action="append", default=[])
    sub.add_parser("forked", help="read a JSON list of probe command lines on stdin")
    return ap


def _probe(args: argparse.Namespace) -> dict[str, Any]:
    return _build(args) if args.cmd == "build" else _run(args)


def _forked(argvs: list[list[str]]) -> list[dict[str, Any]]:
    """Run each probe command line in a child forked from this process once it has imported
    what every probe imports: each child's resident set starts as this process's, and its
    baseline and peak are its own (``VmHWM`` is per process); no child sees another's work."""
    import trms_sim.config
    import trms_sim.controller
    import trms_sim.experiment
    import trms_sim.model
    import trms_sim.recording  # noqa: F401 - imported before the fork, once for every child

    results = []
    for argv in argvs:
        args = _parser().parse_args(argv)
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: one probe, its JSON on the pipe, no cleanup of the parent's
            os.close(r)
            code = 0
            try:
                os.write(w, json.dumps(_probe(args)).encode())
            except BaseException as exc:  # noqa: BLE001 - reported by the parent
                os.write(w, json.dumps({"error": repr(exc)}).encode())
                code = 1
            os._exit(code)
        os.close(w)
        with os.fdopen(r, "rb") as f:
            text = f.read().decode()
        _, status = os.waitpid(pid, 0)
        result = json.loads(text) if text else {"error": f"probe {argv} died ({status})"}
        if "error" in result or os.waitstatus_to_exitcode(status) != 0:
            raise SystemExit(f"probe {argv} failed: {result.get('error')}")
        results.append(result)
    return results


def main(argv: list[str] | None = None) -> None:
    """Parse the probe command, run it, print its JSON line."""
    args = _parser().parse_args(argv)
    if args.cmd == "forked":
        print(json.dumps(_forked(json.loads(sys.stdin.read()))))
    else:
        print(json.dumps(_probe(args)))


def run_probe(args: list[str], stdin: str | None = None) -> Any:
    """Run a probe in a fresh interpreter (this one's) and return its JSON result."""
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.probe", *args],
        cwd=ROOT,
        input=stdin,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"probe {args} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_probes(argvs: list[list[str]], *, shared: bool = False) -> list[dict[str, Any]]:
    """Run the probes, each in a fresh interpreter, or with ``shared`` each in a child forked
    from one interpreter after the imports (the quick mode: one start-up for all of them)."""
    if shared:
        results: list[dict[str, Any]] = run_probe(["forked"], stdin=json.dumps(argvs))
        return results
    return [run_probe(a) for a in argvs]


if __name__ == "__main__":
    main()

"""The test suite's wall time, on this machine as it is and under an added CPU load.

Runs ``make test``'s pytest command (``python -m pytest -q -n auto --dist loadfile``) once per
``--load`` value. For a load of N it first starts N busy-loop processes (``while True: pass``)
and ends them, by their ids, when the suite has finished. The load average (the kernel's 1-min
figure, what ``uptime`` prints first) is sampled every 5 s during the suite; its mean and
maximum are reported beside the start value, because other processes share the machine and
the "quiet" measurement is as quiet as the machine happens to be.

Run from the repository root::

    python -m benchmarks.suite_time --load 0 8     # quiet, then 8 busy loops

Each measurement goes into ``benchmarks/results/suite_time.json`` (keyed by the load), and the
generated block ``suite-time`` of ``docs/testing.md`` is rewritten from that file; pytest's
whole output goes to ``runs/suite_time/load-<N>.log``, and the CPU time of each test file
(with the ``trms`` runs and other processes its tests waited for; the plugin
``tests/support/cpu_report.py``) to ``runs/suite_time/cpu-by-file-<N>.txt``.

To see only where the suite's CPU goes, without touching the JSON or the docs::

    python -m benchmarks.suite_time --cpu-only -- -n 2 tests/test_rig.py   # pytest's arguments
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tests.support import cpu_report
from tools.docgen import markdown_table, replace_block

ROOT = Path(__file__).resolve().parent.parent
COMMAND = "python -m benchmarks.suite_time --load 0 8"
PYTEST_ARGS = ["-m", "pytest", "-q", "-n", "auto", "--dist", "loadfile"]
"""``make test``'s pytest command after ``.venv/bin/python`` (the Makefile's ``test`` target)."""
UNSET = ("PYTHONDONTWRITEBYTECODE",)
"""What the Makefile's ``test`` target takes out of the environment (``env -u``): the suite
writes and reuses bytecode wherever it runs."""
DURATIONS = ["--durations=25"]
"""Added to the measured command only, so that the log names the slowest tests (it changes
nothing that runs)."""
RESULTS = ROOT / "benchmarks" / "results" / "suite_time.json"
DOC = ROOT / "docs" / "testing.md"
LOGS = ROOT / "runs" / "suite_time"
"""Where each measurement's pytest output goes (``load-<N>.log``; runs/ is not committed)."""
CPU_PLUGIN = ["-p", "tests.support.cpu_report"]
"""Added to the measured command: the per-test CPU table (it records, it changes nothing)."""
SAMPLE_S = 5.0
"""How often the load average is read during the suite [s]."""


@contextmanager
def busy_loops(n: int) -> Iterator[list[int]]:
    """Run ``n`` busy-loop Python processes for the duration of the block; yield their ids."""
    procs = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
        for _ in range(n)
    ]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


class LoadSampler(threading.Thread):
    """Read the 1-min load average every :data:`SAMPLE_S` seconds until stopped."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[float] = []
        self._stop_event = threading.Event()

    def run(self) -> None:  # noqa: D102
        while not self._stop_event.wait(SAMPLE_S):
            self.samples.append(os.getloadavg()[0])

    def stop(self) -> list[float]:
        """Stop sampling; return the samples (1-min load averages)."""
        self._stop_event.set()
        self.join()
        return self.samples


def summary_line(output: str) -> str:
    """Return pytest's final summary (``612 passed, 3 skipped in 301.2s``), or ``"?"``."""
    found = re.findall(r"^=*\s*(\d+ (?:passed|failed|error).*?)\s*=*$", output, re.M)
    return found[-1] if found else "?"


def run_pytest(args: list[str], report: Path) -> subprocess.CompletedProcess[str]:
    """Run pytest with ``args`` as ``make test`` does, the CPU plugin writing into ``report``."""
    env = {k: v for k, v in os.environ.items() if k not in UNSET}
    env[cpu_report.ENV] = str(report)
    for old in report.glob("cpu-*.tsv"):
        old.unlink()
    return subprocess.run(
        [sys.executable, *args, *CPU_PLUGIN], cwd=ROOT, env=env, capture_output=True, text=True
    )


def write_cpu_table(report: Path, out: Path) -> float:
    """Write the per-file CPU table of ``report``'s tables into ``out``; return the total [s]."""
    rows = cpu_report.summarise(report)
    total = sum(seconds for _file, seconds, _n in rows)
    lines = [f"{'CPU s':>8} {'share':>6} {'tests':>5}  file"]
    lines += [f"{s:8.1f} {s / total:6.1%} {n:5d}  {f}" for f, s, n in rows]
    lines.append(f"{total:8.1f} {1:6.0%} {sum(n for *_, n in rows):5d}  total")
    out.write_text("\n".join(lines) + "\n")
    return total


def measure(load: int) -> dict[str, Any]:
    """Run the suite once with ``load`` busy loops beside it; return what was measured.

    Returns:
        ``wall_s`` (the suite's wall time [s]), ``returncode``, ``summary`` (pytest's last
        line), the 1-min load average at the start and its mean and maximum during the run,
        the busy-loop count, the command, the machine and the time of the measurement.
    """
    with busy_loops(load):
        if load:
            time.sleep(60.0)  # lets the 1-min load average rise to what the suite meets
        start_load = os.getloadavg()[0]
        sampler = LoadSampler()
        sampler.start()
        t0 = time.perf_counter()
        cpu0 = os.times()
        proc = run_pytest([*PYTEST_ARGS, *DURATIONS], LOGS / f"cpu-{load}")
        wall_s = time.perf_counter() - t0
        cpu1 = os.times()
        # The CPU time of the suite and every process it waited for (workers, `trms` runs):
        # what the suite costs whatever the load, which sets its wall time under a load.
        cpu_s = (cpu1.children_user - cpu0.children_user) + (
            cpu1.children_system - cpu0.children_system
        )
        samples = sampler.stop() or [os.getloadavg()[0]]
    LOGS.mkdir(parents=True, exist_ok=True)  # pytest's whole report, for a failure's diagnosis
    (LOGS / f"load-{load}.log").write_text(proc.stdout + proc.stderr)
    write_cpu_table(LOGS / f"cpu-{load}", LOGS / f"cpu-by-file-{load}.txt")
    return {
        "busy_loops": load,
        "wall_s": round(wall_s, 1),
        "cpu_s": round(cpu_s, 1),
        "returncode": proc.returncode,
        "summary": summary_line(proc.stdout),
        "load_start": round(start_load, 2),
        "load_mean": round(statistics.fmean(samples), 2),
        "load_max": round(max(samples), 2),
        "command": " ".join([".venv/bin/python", *PYTEST_ARGS]),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "when": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip(),
        "failures": re.findall(r"^(?:FAILED|ERROR) .*$", proc.stdout, re.M),
    }


def render(results: dict[str, dict[str, Any]]) -> str:
    """Return the Markdown block: one row per load, then the failures if there were any."""
    rows = []
    for key in sorted(results, key=int):
        r = results[key]
        label = "as found" if r["busy_loops"] == 0 else f"+ {r['busy_loops']} busy loops"
        rows.append(
            [
                label,
                f"{r['load_start']:.1f} / {r['load_mean']:.1f} / {r['load_max']:.1f}",
                f"{r['wall_s'] / 60:.1f} min ({r['wall_s']:.0f} s)",
                f"{r['cpu_s'] / 60:.1f} min" if "cpu_s" in r else "not measured",
                r["summary"],
                f"{r['when']}, {r.get('commit') or 'commit not recorded'}",
            ]
        )
    any_r = next(iter(results.values()))
    lines = [
        f"`{any_r['command']}` on {any_r['cpus']} CPUs, Python {any_r['python']}.",
        "",
        markdown_table(
            [
                "machine",
                "load average: start / mean / max",
                "wall time",
                "CPU time (all processes)",
                "pytest",
                "measured at",
            ],
            rows,
        ),
    ]
    failed = [(k, f) for k, r in results.items() for f in r["failures"]]
    if failed:
        lines += ["", "Failures:", ""] + [f"- load {k}: `{f}`" for k, f in failed]
    return "\n".join(lines)


def cpu_only(pytest_args: list[str]) -> int:
    """Run pytest once with ``pytest_args``; write and print the per-file CPU table."""
    LOGS.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    proc = run_pytest(["-m", "pytest", "-q", *pytest_args], LOGS / "cpu")
    (LOGS / "cpu.log").write_text(proc.stdout + proc.stderr)
    total = write_cpu_table(LOGS / "cpu", LOGS / "cpu-by-file.txt")
    print((LOGS / "cpu-by-file.txt").read_text(), end="")
    print(
        f"{summary_line(proc.stdout)}; {time.perf_counter() - t0:.0f} s wall, {total:.0f} s CPU "
        f"in tests; load {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    )
    return proc.returncode


def main(argv: list[str] | None = None) -> int:
    """Measure the suite at each ``--load``, store it, rewrite the docs block; 0 if all passed."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load", type=int, nargs="+", default=[0, 8], help="busy loops beside it")
    ap.add_argument("--docs", type=Path, default=DOC, help="the Markdown file to update")
    ap.add_argument(
        "--cpu-only",
        action="store_true",
        help="only run pytest with the arguments after -- and write the per-file CPU table "
        "to runs/suite_time/cpu-by-file.txt; no JSON, no docs",
    )
    argv = sys.argv[1:] if argv is None else argv
    cut = argv.index("--") if "--" in argv else len(argv)
    args, pytest_args = ap.parse_args(argv[:cut]), argv[cut + 1 :]
    if args.cpu_only:
        return cpu_only(pytest_args)
    results: dict[str, dict[str, Any]] = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    worst = 0
    for load in args.load:
        r = measure(load)
        print(f"load {load}: {r['wall_s']:.0f} s, {r['summary']}, load avg {r['load_mean']}")
        results[str(load)] = r
        worst = max(worst, r["returncode"])
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(results, indent=2) + "\n")
        replace_block(args.docs, "suite-time", render(results), COMMAND)
    return worst


if __name__ == "__main__":
    raise SystemExit(main())

"""The suite's timing measures the command ``make test`` runs (docs/testing.md's table)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_suite_time_runs_the_pytest_command_and_environment_of_make_test():
    from benchmarks.suite_time import PYTEST_ARGS, UNSET

    text = (ROOT / "Makefile").read_text()
    match = re.search(r"^test: .*\n((?:\t.*\n)+)", text, re.MULTILINE)
    assert match, "the Makefile has a test target with a recipe"
    recipe = [line.strip() for line in match.group(1).splitlines()]
    unset = " ".join(f"-u {name}" for name in UNSET)
    assert recipe == [f"env {unset} $(BIN)/python {' '.join(PYTEST_ARGS)}"]


def test_a_process_a_test_starts_takes_ctrl_c_even_when_the_suite_was_started_ignoring_it() -> None:
    # A background `make test &` or a CI job starts the suite with SIGINT ignored; conftest.py
    # undoes that so that the Ctrl-C tests' `trms` processes receive their SIGINT. On such a
    # run this fails without conftest's handler (SigIgn bit 1, SIGINT, set in the child).
    code = "print(next(l for l in open('/proc/self/status') if l.startswith('SigIgn')))"
    line = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    ignored = int(line.split()[1], 16)
    assert ignored & (1 << (signal.SIGINT - 1)) == 0, line


def test_the_cpu_report_counts_each_tests_own_cpu_and_that_of_the_processes_it_waited_for(
    tmp_path,
):
    # A test that waits for a child which burns CPU, and one that burns none: the first's
    # line must hold at least the CPU time the child measured of itself, the second's almost
    # nothing, and the table sums them per file (tests/support/cpu_report.py).
    from tests.support import cpu_report

    burn = (
        "import time\\nt = time.process_time()\\n"
        "while time.process_time() - t < 0.5: pass\\nprint(time.process_time())"
    )
    (tmp_path / "test_cpu_probe.py").write_text(
        "import subprocess, sys\n"
        "def test_child():\n"
        f"    out = subprocess.run([sys.executable, '-c', '{burn}'], capture_output=True,"
        " text=True, check=True)\n"
        f"    open({str(tmp_path / 'child_cpu.txt')!r}, 'w').write(out.stdout)\n"
        "def test_idle():\n"
        "    pass\n"
    )
    report = tmp_path / "report"
    env = {**os.environ, cpu_report.ENV: str(report)}
    res = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
         "-p", "tests.support.cpu_report", "--rootdir", str(tmp_path), str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    child_s = float((tmp_path / "child_cpu.txt").read_text())
    lines = [ln.split("\t") for t in report.glob("cpu-*.tsv") for ln in t.read_text().splitlines()]
    by_test = {nodeid.split("::")[-1]: float(s) for _file, nodeid, s in lines}
    assert child_s >= 0.5
    assert by_test["test_child"] >= child_s, by_test
    assert by_test["test_idle"] < 0.1, by_test
    rows = {file: (total, n) for file, total, n in cpu_report.summarise(report)}
    assert rows["test_cpu_probe.py"] == (
        pytest.approx(by_test["test_child"] + by_test["test_idle"], abs=1e-9),
        2,
    )

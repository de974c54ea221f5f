"""The suite's timing measures the command ``make test`` runs (docs/testing.md's table)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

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

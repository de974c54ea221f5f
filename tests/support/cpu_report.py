"""A pytest plugin that writes the CPU time of every test, with the processes it waited for.

Enabled with ``-p tests.support.cpu_report`` and an output folder in the environment variable
:data:`ENV` (``benchmarks/suite_time.py`` does both). Each pytest process (the controller and
every xdist worker) appends one line per test to ``<folder>/cpu-<pid>.tsv``: the test file,
the test's id, and the CPU seconds (user + system) of this process and of the children it
waited for (``resource.getrusage`` of ``RUSAGE_SELF`` and ``RUSAGE_CHILDREN``) from the start
of the test's set-up to the end of its teardown. A module-scoped fixture is counted in the
test that set it up and the one whose teardown ended it, so the file's sum holds it. What a
worker spends before its first test (start-up, collection) goes into a line of its own,
``<collection>``. :func:`summarise` adds the lines up per file.

A child that was never waited for (a process left running) is not counted; the suite's tests
wait for what they start.
"""

from __future__ import annotations

import os
import resource
from collections import defaultdict
from collections.abc import Generator
from pathlib import Path

import pytest

ENV = "TRMS_CPU_REPORT_DIR"
"""The folder the per-process tables go into; without it the plugin records nothing."""
COLLECTION = "<collection>"
"""The file name under which a process's time before its first test is reported."""


def cpu_s() -> float:
    """Return this process's CPU time and that of the children it waited for [s]."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


class _Recorder:
    """Appends ``file<TAB>test id<TAB>CPU seconds`` lines to this process's table."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / f"cpu-{os.getpid()}.tsv"
        self.first = True

    def write(self, file: str, nodeid: str, seconds: float) -> None:
        with self.path.open("a") as out:
            out.write(f"{file}\t{nodeid}\t{seconds:.3f}\n")


_recorder: _Recorder | None = None


def pytest_configure(config: pytest.Config) -> None:
    """Start recording if :data:`ENV` names a folder."""
    global _recorder
    folder = os.environ.get(ENV)
    if folder:
        _recorder = _Recorder(Path(folder))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Generator:
    """Time one test's set-up, call and teardown (the time before the first goes to collection)."""
    if _recorder is None:
        return (yield)
    t0 = cpu_s()
    if _recorder.first:
        _recorder.first = False
        _recorder.write(COLLECTION, COLLECTION, t0)
    result = yield
    _recorder.write(item.location[0], item.nodeid, cpu_s() - t0)
    return result


def summarise(folder: Path) -> list[tuple[str, float, int]]:
    """Return ``(file, CPU seconds, tests)`` per test file, the costliest first."""
    cpu: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    for table in sorted(folder.glob("cpu-*.tsv")):
        for line in table.read_text().splitlines():
            file, _nodeid, seconds = line.split("\t")
            cpu[file] += float(seconds)
            count[file] += 1
    return sorted(((f, cpu[f], count[f]) for f in cpu), key=lambda row: -row[1])

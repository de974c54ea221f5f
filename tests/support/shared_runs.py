"""Closed-loop runs that two test files read, made once per test session.

Under ``pytest -n auto --dist loadfile`` each file runs on a worker of its own, so a module
fixture of one file cannot serve another. The paper scenarios' runs (both scenarios, the
paper's controllers and the offset-free DOB-MPC, as ``docs/reproduction.md`` has them) are
read by ``tests/test_docs_current.py`` (the page's tables) and ``tests/test_regression.py``
(the pinned RMSE and IAE of the paper's two controllers). The first worker that asks runs
them into a folder that every worker of the session shares (the parent of the workers' base
temporary folders, as pytest-xdist's documentation does it), holding a lock on it; every
reader, that worker included, then reads the saved runs back, as the page's generator does
with ``reuse``. The runs are deterministic (``run_controller`` pins BLAS to one thread), so
which worker ran them changes nothing a test reads; a new session starts a new folder.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import Any

import pytest


def shared_folder(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """Return ``name``, a folder every worker of this test session shares (one per session)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # pytest-of-<user>/pytest-<n>/, the session's, beside popen-gw<i>/
    folder = root / name
    folder.mkdir(exist_ok=True)
    return folder


def paper_results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Return the paper scenarios' :class:`tools.reproduction.analysis.ScenarioResult` by
    scenario, run once per session (see the module's docstring)."""
    from tools.reproduction import document as doc
    from tools.reproduction.analysis import run_scenario

    folder = shared_folder(tmp_path_factory, "paper-runs")
    with (folder / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        done = folder / ".done"  # written once both scenarios have run whole
        if not done.exists():
            for s in doc.PAPER_SCENARIOS:
                run_scenario(s, folder, log=lambda _: None)
            done.touch()
        # Every reader, the worker that ran them included, reads the same saved runs.
        quiet = lambda _: None  # noqa: E731
        return {s: run_scenario(s, folder, reuse=True, log=quiet) for s in doc.PAPER_SCENARIOS}

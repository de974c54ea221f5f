"""Where the time goes: cProfile of the closed loop, and the imports of a ``trms run``.

Two profiles, for the page's "where to look" (issue 17):

* ``loops``: :mod:`cProfile` of ``run_closed_loop`` on the step scenario with the zero
  controller and with each real controller, the top functions by their own time. cProfile
  slows a Python loop down by itself (every call is traced), so the shares, not the totals,
  are what to read; the timed layers of section 2 give the real per-step costs.
* ``imports``: ``python -X importtime`` of the modules a ``trms run`` imports, the top-level
  packages by their cumulative import time (one fresh process).
"""

from __future__ import annotations

import cProfile
import pstats
import re
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchmarks.common import Log, Settings, ZeroController, load
from benchmarks.layers import NO_LIMITS, closed_loop
from benchmarks.process import RUN_IMPORTS
from trms_sim.trajectory import Trajectory

__all__ = ["run_profile"]

TOP = 12
"""Functions (and packages) listed per profile."""


def _where(func: tuple[str, int, str]) -> str:
    path, line, name = func
    if path == "~":  # a C function: its name says what it is
        return name
    parts = Path(path).parts
    for root in ("trms_sim", "controllers", "benchmarks", "site-packages"):
        if root in parts:
            rel = Path(*parts[parts.index(root) + (root == "site-packages") :])
            return f"{rel.as_posix()}:{line}({name})"
    return f"{Path(path).name}:{line}({name})"


def _profile_run(go: Callable[[], Trajectory]) -> dict[str, Any]:
    # CPU time, not cProfile's default wall clock: on a loaded machine a function preempted
    # mid-call is charged the time it waited for a core, which reorders the top rows at random
    # (the quick benchmark's "a step function is among the top" check failed so at load 15).
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    traj = go()
    prof.disable()
    stats = pstats.Stats(prof)
    total = stats.total_tt  # type: ignore[attr-defined]
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:TOP]  # type: ignore[attr-defined]
    return {
        "status": traj.status,
        "total_s": total,
        "top": [
            {
                "function": _where(func),
                "calls": int(nc),
                "own_s": tt,
                "own_share": tt / total if total else None,
                "cumulative_s": ct,
            }
            for func, (_cc, nc, tt, ct, _callers) in rows
        ],
    }


def profile_loops(settings: Settings, log: Log) -> dict[str, Any]:
    """cProfile the step scenario's loop with u = 0 and with each controller."""
    from trms_sim.experiment import build_controller

    exp = load("paper_step", settings.scenarios["paper_step"])
    out: dict[str, Any] = {}
    log("profile: run_closed_loop, u = 0")
    out["loop_zero"] = _profile_run(lambda: closed_loop(exp, ZeroController(), NO_LIMITS)())
    for key in ("impc", "dob_mpc"):
        log(f"profile: run_closed_loop + {key}")
        cc = next(c for c in exp.controllers if c.name == key)
        go = closed_loop(exp, build_controller(exp, cc))
        out[key] = _profile_run(go)
    return out


_LINE = re.compile(r"^import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)$")


def profile_imports() -> dict[str, Any]:
    """``python -X importtime`` of a run's imports: the top-level packages, slowest first."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", RUN_IMPORTS],
        capture_output=True,
        text=True,
        check=True,
    )
    wall_s = time.perf_counter() - t0
    top: dict[str, int] = {}
    for line in proc.stderr.splitlines():
        m = _LINE.match(line)
        if m is None:
            continue
        _self_us, cum_us, indent, name = m.groups()
        if len(indent) == 1:  # a module imported at the top level (not by another import)
            root = name.split(".")[0]
            top[root] = top.get(root, 0) + int(cum_us)
    rows = sorted(top.items(), key=lambda kv: kv[1], reverse=True)
    return {
        "imports": RUN_IMPORTS,
        "total_s": sum(top.values()) / 1e6,
        "process_wall_s": wall_s,  # the whole process: start-up, the imports, the exit
        "top": [{"package": k, "cumulative_s": v / 1e6} for k, v in rows[:TOP]],
    }


def run_profile(settings: Settings, log: Log) -> dict[str, Any]:
    """The ``profile`` section of ``make bench``: both profiles."""
    return {"loops": profile_loops(settings, log), "imports": profile_imports()}

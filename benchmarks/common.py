"""Shared pieces of the benchmarks: settings, statistics, the machine, small helpers."""

from __future__ import annotations

import contextlib
import importlib.metadata as md
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trms_sim.config import Experiment, load_experiment
from trms_sim.controller import Controller

ROOT = Path(__file__).resolve().parent.parent
EXPERIMENTS = ROOT / "experiments"
DEADLINE_S = 1e-3
"""The control period of the paper's rig: a controller call must finish within it [s]."""

RERUN_FIXED = "rerun: import, one log to a file, exit"
"""The e2e label of the process that prices Rerun alone (:mod:`benchmarks.process`)."""

Log = Callable[[str], None]
"""A section's progress logger: takes one line of text (``benchmarks.run`` prints it)."""


@dataclass(frozen=True)
class Settings:
    """What one benchmark run measures, and how much of it.

    Attributes:
        quick: the CI variant (short runs, small N, one repeat, no peers).
        repeats: repeats of every timed configuration (the median is reported).
        scenarios: experiment name -> config overrides (``key=value``) applied to it.
        horizons: the horizons N of the scaling table.
        scaling_segment_s: simulated time of the step scenario timed per N [s].
        peers: run the cvxpy and do-mpc peers.
        peer_spread: steps of the peers' sample spread over the whole step run (chunks of 50).
        peer_window: size of the peers' contiguous sample from the first constrained step.
        e2e_repeats: repeats of the ``trms run`` subprocess.
        e2e_args: extra arguments of ``trms run`` (quick mode shortens the run).
        osqp_tolerances: OSQP eps candidates for the solver comparison, loosest first.
        rig_scenarios: rig experiment name -> overrides, for the rig's budgets
            (:mod:`benchmarks.rig`).
        solver_variants: the labels of the solver comparison's variants to replay (None: all
            of :func:`benchmarks.solvers.variants`).
        shared_probes: run a section's memory probes in one process, each configuration in a
            child forked after the imports (:func:`benchmarks.probe.run_probes`), instead of
            one fresh interpreter each: the quick mode's saving of every probe's imports.
        memory_overrides: overrides of the memory probes' runs after the step scenario's own.
    """

    quick: bool
    repeats: int
    scenarios: dict[str, tuple[str, ...]]
    horizons: tuple[int, ...]
    scaling_segment_s: float
    peers: bool
    peer_spread: int
    peer_window: int
    e2e_repeats: int
    e2e_args: tuple[str, ...] = field(default_factory=tuple)
    osqp_tolerances: tuple[float, ...] = (1e-6, 1e-8, 1e-9, 1e-10)
    rig_scenarios: dict[str, tuple[str, ...]] = field(
        default_factory=lambda: {"rig_step": (), "rig_circle": ()}
    )
    solver_variants: tuple[str, ...] | None = None
    shared_probes: bool = False
    memory_overrides: tuple[str, ...] = ()


FULL = Settings(
    quick=False,
    repeats=5,
    scenarios={"paper_step": (), "paper_circle": ()},
    horizons=(25, 50, 100, 200, 400),
    scaling_segment_s=3.0,
    peers=True,
    peer_spread=400,
    peer_window=300,
    e2e_repeats=5,
)

# The quick variant moves the step scenario's steps into its first 0.6 s, so the constrained
# solver paths (DAQP, OSQP, cold-start guess) still run in a 0.6 s simulation.
_QUICK_STEP = (
    "run.duration_s=0.6",
    "references.x1.parameters.times_s=[0.1, 0.4]",
    "references.x2.parameters.times_s=[0.15, 0.45]",
)
QUICK = Settings(
    quick=True,
    repeats=1,
    scenarios={"paper_step": _QUICK_STEP, "paper_circle": ("run.duration_s=0.3",)},
    horizons=(10, 20),
    scaling_segment_s=0.3,
    peers=False,
    peer_spread=0,
    peer_window=0,
    e2e_repeats=1,
    e2e_args=("--duration", "0.2"),
    osqp_tolerances=(1e-6,),
    # 1 s of the step scenario: 20 updates at the 50 ms period, 100 at the LQI's 10 ms.
    rig_scenarios={"rig_step": ("run.duration_s=1.0",)},
    # Each solver path once (DAQP and OSQP; the shortcut, the split and the saturated shortcut
    # each off once): the full run's other four variants combine these switches.
    solver_variants=("daqp", "daqp no-saturated", "daqp no-shortcut", "daqp no-split", "osqp"),
    shared_probes=True,
    # The memory probes run the step twice each (once under tracemalloc): 0.2 s of it, the
    # first pair of steps included, is a run of every part whose memory they report.
    memory_overrides=("run.duration_s=0.2",),
)


def load(name: str, overrides: Sequence[str] = ()) -> Experiment:
    """Load ``experiments/<name>.toml`` with ``key=value`` overrides."""
    exp, _ = load_experiment(EXPERIMENTS / f"{name}.toml", list(overrides))
    return exp


def per_step_stats(times_s: np.ndarray, deadline_s: float = DEADLINE_S) -> dict[str, float]:
    """Summarise per-call compute times [s] in µs: p50, p90, p99, max, max after the first.

    ``misses`` counts calls over the deadline (the first call included), ``misses_after_first``
    the same without it: the first call pays cold caches and lazy set-up, once per run.
    """
    t = np.asarray(times_s, dtype=float)
    t = t[np.isfinite(t)] * 1e6
    if len(t) == 0:
        return {"n": 0}
    rest = t[1:] if len(t) > 1 else t
    return {
        "n": int(len(t)),
        "mean_us": float(t.mean()),
        "p50_us": float(np.percentile(t, 50)),
        "p90_us": float(np.percentile(t, 90)),
        "p99_us": float(np.percentile(t, 99)),
        "max_us": float(t.max()),
        "first_us": float(t[0]),
        "max_after_first_us": float(rest.max()),
        "misses": int(np.count_nonzero(t > deadline_s * 1e6)),
        "misses_after_first": int(np.count_nonzero(rest > deadline_s * 1e6)),
    }


_HOST_A = np.random.default_rng(0).standard_normal((100, 100))
_HOST_V = np.random.default_rng(1).standard_normal(100)


def host_speed_us(batches: int = 5, per_batch: int = 400) -> float:
    """Time a fixed 100×100 matrix-vector product now; return the median per product [µs].

    The shared host runs the same code at visibly different speeds from one second to the
    next; timed just before a run, this tells at which speed the run went, so rows of one
    table can be compared.
    """
    A, v, perf = _HOST_A, _HOST_V, time.perf_counter
    out = np.empty(100)
    t = []
    for _ in range(batches):
        t0 = perf()
        for _ in range(per_batch):
            np.dot(A, v, out=out)
        t.append((perf() - t0) / per_batch)
    return float(np.median(t) * 1e6)


def median_of(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Return the per-key median of a list of flat stat dicts (numbers only; others from run 0).

    Besides the medians, ``worst_max_after_first_us`` and ``total_misses`` keep the worst case
    over the repeats, which a median hides.
    """
    if not runs:
        return {}
    out: dict[str, Any] = {}
    for key, v0 in runs[0].items():
        vals = [r[key] for r in runs if key in r]
        if isinstance(v0, bool) or not isinstance(v0, int | float):
            out[key] = v0
        else:
            out[key] = float(statistics.median(vals))
    if "max_after_first_us" in runs[0]:
        out["worst_max_after_first_us"] = float(max(r["max_after_first_us"] for r in runs))
    if "misses_after_first" in runs[0]:
        out["total_misses_after_first"] = int(sum(r["misses_after_first"] for r in runs))
    out["repeats"] = len(runs)
    return out


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Send file descriptor 1 to /dev/null inside the block.

    OSQP's C code prints "Polishing not needed" on every interior solve, and IPOPT prints a
    banner, whatever their verbosity settings; the benchmark's own log goes to stderr.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """Call ``fn``; return (its result, wall time [s], process CPU time [s], all threads)."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


class ZeroController(Controller):
    """A controller that computes nothing: u = 0. It prices the loop around a controller."""

    key = "zero"

    def __init__(self) -> None:
        from trms_sim.model import nominal_model

        super().__init__(nominal_model(), None)
        self._u = np.zeros(2)

    def reset(self, y0: np.ndarray | None = None) -> None:
        """Nothing to reset."""

    def step(self, t: float, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return u = (0, 0) [N]."""
        return self._u.copy()  # a copy, like the real controllers return

    def telemetry(self) -> Mapping[str, float]:
        """No telemetry."""
        return {}


def _version(dist: str) -> str | None:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return None


def cpu_model() -> str:
    """Return the CPU model name from /proc/cpuinfo (or platform's guess)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def blas_info() -> list[dict[str, Any]]:
    """Return threadpoolctl's view of the BLAS/OpenMP pools (empty if it is not installed)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    keep = ("internal_api", "version", "architecture", "num_threads", "threading_layer")
    return [{k: p.get(k) for k in keep} for p in threadpool_info()]


@contextlib.contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Limit the BLAS pools to ``n`` threads inside the block (None: leave them as they are).

    Without threadpoolctl the block runs unchanged; :func:`blas_info` then reports nothing.
    """
    if n is None:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=n, user_api="blas"):
        yield


def environment(command: str) -> dict[str, Any]:
    """Return the machine, the versions and the command, for every table's caption."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        commit = ""
    versions = {
        name: _version(dist)
        for name, dist in (
            ("numpy", "numpy"),
            ("scipy", "scipy"),
            ("mujoco", "mujoco"),
            ("daqp", "daqp"),
            ("osqp", "osqp"),
            ("rerun", "rerun-sdk"),
            ("cvxpy", "cvxpy"),
            ("clarabel", "clarabel"),
            ("do-mpc", "do-mpc"),
            ("casadi", "casadi"),
            ("threadpoolctl", "threadpoolctl"),
            ("trms-sim", "trms-sim"),
        )
    }
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "versions": versions,
        "blas": blas_info(),
        "env": {
            k: os.environ.get(k)
            for k in ("OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
        },
        "load_average_start": list(os.getloadavg()),
        "commit": commit,
        "command": command,
        "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "executable": sys.executable,
    }


def clean(obj: Any) -> Any:
    """Return ``obj`` with numpy scalars as Python numbers and non-finite floats as None."""
    if isinstance(obj, Mapping):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def publish_results(
    doc: dict[str, Any],
    text: str,
    *,
    json_path: Path,
    docs: Path | None,
    block: str,
    command: str,
    write_json: bool = True,
) -> None:
    """Write a stand-alone benchmark's results: ``doc`` as JSON, ``text`` printed and put in
    the generated block ``block`` of ``docs`` (None: no docs), regenerated by ``command``.

    ``write_json`` False: the document was read from ``json_path`` itself (a re-render), so
    the file is left as it is.
    """
    if write_json:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(doc, indent=2) + "\n")
    print(text)
    if docs is not None:
        from tools.docgen import replace_block

        replace_block(docs, block, text, command)

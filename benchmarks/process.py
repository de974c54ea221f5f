"""Whole processes: ``trms run`` end to end, and peak memory per configuration.

``trms run experiments/paper_step.toml`` is timed as a user sees it: a new process, Python's
start-up and every import included, both controllers run, recorded (``.rrd``), their metrics
and ``.npz`` trajectories written. Beside it, to show where the time goes: ``trms --version``
(interpreter + CLI start-up), the imports a run needs, and the same run with ``--no-record``.
The subprocesses get this process's environment unchanged (BLAS threads at their default).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.common import RERUN_FIXED, ROOT, Log, Settings
from benchmarks.probe import run_probes

RUN_IMPORTS = (
    "import mujoco, numpy, trms_sim.cli, trms_sim.experiment, trms_sim.recording, "
    "controllers.impc, controllers.dob_mpc"
)


RERUN_ALONE = (
    "import rerun as rr; r = rr.RecordingStream('bench'); r.save({path!r}); "
    "r.log('a', rr.Scalars([1.0])); r.flush()"
)


def _trms() -> list[str]:
    exe = Path(sys.executable).with_name("trms")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "from trms_sim.cli import app; app()"]


def _wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall


def run_e2e(settings: Settings, log: Log, imports_wall_s: float | None = None) -> dict[str, Any]:
    """Time ``trms run experiments/paper_step.toml`` and its parts; medians over the repeats.

    ``imports_wall_s``: in the quick mode, the profile section's ``python -X importtime`` run
    of the same imports [s] (its ``process_wall_s``) stands for the timed imports, which are
    then not run again (one process of every import less; the full run times its own).
    """
    trms = _trms()
    cfg = "experiments/paper_step.toml"
    with tempfile.TemporaryDirectory(prefix="trms-e2e-") as tmp:
        cmds = {
            "trms --version": [*trms, "--version"],
            "imports of a run": [sys.executable, "-c", RUN_IMPORTS],
            "trms run --no-record": [
                *trms,
                "run",
                cfg,
                "--out",
                tmp,
                "-q",
                "--no-record",
                *settings.e2e_args,
            ],
            "trms run": [*trms, "run", cfg, "--out", tmp, "-q", *settings.e2e_args],
            # What any recorded run pays for Rerun before it logs a sample of its own: the
            # import, the first log (pyarrow's first conversion) and the exit.
            RERUN_FIXED: [sys.executable, "-c", RERUN_ALONE.format(path=str(Path(tmp) / "x.rrd"))],
        }
        _wall(cmds["trms --version"])  # warm the OS file cache: every repeat then alike
        walls: dict[str, list[float]] = {k: [] for k in cmds}
        if imports_wall_s is not None:
            walls["imports of a run"] = [imports_wall_s] * settings.e2e_repeats
            del cmds["imports of a run"]
        for rep in range(settings.e2e_repeats):
            log(f"trms run end to end, repeat {rep + 1}/{settings.e2e_repeats}")
            for label, cmd in cmds.items():
                walls[label].append(_wall(cmd))
        written = sorted(p.name for p in (Path(tmp) / "paper_step").iterdir())
    return {
        "command": f"trms run {cfg}"
        + (" " + " ".join(settings.e2e_args) if settings.e2e_args else ""),
        "repeats": settings.e2e_repeats,
        "outputs": written,
        "wall_s": {k: statistics.median(v) for k, v in walls.items()},
        "wall_runs_s": walls,
    }


def run_memory(settings: Settings, log: Log) -> dict[str, Any]:
    """Peak memory of one step-scenario run per controller, recorded and not, one process each."""
    scenario = (*settings.scenarios["paper_step"], *settings.memory_overrides)
    overrides = [a for o in scenario for a in ("--set", o)]
    argvs: dict[str, list[str]] = {}
    for key in ("impc", "dob_mpc"):
        for record in (False, True):
            label = f"{key}{'+record' if record else ''}"
            record_arg = ["--record"] if record else []
            argvs[label] = ["run", "--controller", key, *overrides, *record_arg]
    log(f"memory probes: {', '.join(argvs)}")
    results = run_probes(list(argvs.values()), shared=settings.shared_probes)
    return dict(zip(argvs, results, strict=True))

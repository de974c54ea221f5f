"""Lockstep batches against the physics floor: N gust_hold runs batched vs bare ``mujoco.rollout``.

Usage, from the repository root::

    python -m benchmarks.bench_batch                     # N = 1000, both controllers
    python -m benchmarks.bench_batch --runs 64 --duration-s 2 --out runs/bench_batch.json

The runs are the gust_rejection study's (``trms_sim/experiments/sweeps/gust_rejection.toml``):
its random mismatch and gust draws on ``gust_hold``, one controller type at a time, run by
:func:`trms_sim.batch.run_batch` in batches of ``--batch`` plants. The floor, measured in the
same process minutes apart and interleaved with the batched runs: ``mujoco.rollout`` stepping
the same N plants (their own models, mismatch included) for the same simulated time with
u = 0, on the same thread pool. Issue 24's targets at N = 1000 on 2 cores: DOB-MPC ≤ 1.5×
the floor, IMPC ≤ 3× (wall time). The process CPU time of both is kept too: on a shared
machine the wall ratio moves with the other jobs' load, the CPU ratio much less.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from threadpoolctl import threadpool_limits

from trms_sim.batch import LockstepPool, run_batch
from trms_sim.config import parse_experiment
from trms_sim.controller import Controller
from trms_sim.experiment import build_controller, build_plant, build_references
from trms_sim.loop import DivergenceLimits
from trms_sim.plant import Plant
from trms_sim.sweep.expand import load_sweep

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "trms_sim" / "experiments" / "sweeps" / "gust_rejection.toml"


class Member:
    """One run of the study, built as a single run builds it (trms_sim.experiment)."""

    def __init__(
        self,
        config_toml: str,
        base_dir: Path,
        duration_s: float | None,
        controller: dict[str, Any] | None = None,
    ) -> None:
        import tomllib

        data = tomllib.loads(config_toml)
        if duration_s is not None:
            data["run"]["duration_s"] = duration_s
        if controller is not None:  # another controller on the same plant
            data["controllers"] = [controller]
        exp = parse_experiment(data, "gust_rejection run")
        self.exp = exp
        self.cc = exp.controllers[0]
        self.base_dir = base_dir
        pc = exp.plant
        self.x0 = np.array([*pc.initial_angles_rad, *pc.initial_rates_rad_s])
        run = exp.run
        self.limits = DivergenceLimits(
            run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s
        )

    def plant(self) -> Plant:
        """A fresh plant of this run."""
        return build_plant(self.exp, self.base_dir)

    def controller(self) -> Controller:
        """A fresh controller of this run."""
        return build_controller(self.exp, self.cc, self.base_dir)

    def design_key(self) -> str:
        """What the controller's design depends on: its config, the period, the plant's model.

        Not the plant's mismatch, disturbances or noise: the controllers are designed on the
        nominal model (and the plant's model file, timestep and rig), never on those.
        """
        pc = self.exp.plant
        return repr(
            (self.cc.type, self.cc.parameters, self.exp.control_period_steps, pc.timestep_s,
             pc.model, pc.rig)
        )  # fmt: skip

    def references(self) -> Any:
        """The run's references."""
        return build_references(self.exp, self.base_dir)


def study_members(
    controller: str,
    n: int,
    duration_s: float | None = None,
    label: str | None = None,
    replace: dict[str, Any] | None = None,
) -> list[Member]:
    """Return the first ``n`` runs of the gust_rejection study for one controller.

    Args:
        controller: its type (``dob_mpc``, ``impc``); ``label`` picks one label of that type
            (default: the label equal to the type).
        n: how many (the study's ``sweep.samples`` is raised to reach them).
        duration_s: a shorter run than the study's 10 s, for tests.
        replace: a controller table (``{"type": "lqi"}``) run instead of the study's.
    """
    import re
    import tempfile

    # The study with more samples: the same seed draws the same first points.
    text = re.sub(r"(?m)^samples = \d+", f"samples = {max(n, 1)}", STUDY.read_text())
    text = text.replace(
        'base = "../gust_hold.toml"', f'base = "{STUDY.parent.parent / "gust_hold.toml"}"'
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / STUDY.name
        path.write_text(text)
        sweep = load_sweep(path)
    label = label or controller
    runs = [r for r in sweep.runs if r.controller == label][:n]
    return [Member(r.config_toml, Path(r.base_dir), duration_s, replace) for r in runs]


def shared_controllers(members: list[Member]) -> list[Controller]:
    """The members' controllers, one instance per design where the batch allows sharing."""
    made: dict[str, Controller] = {}
    out = []
    for g in members:
        key = g.design_key()
        c = made.get(key)
        if c is None:
            c = g.controller()
            if c.shares_in_batch():
                made[key] = c
        out.append(c)
    return out


def batched(members: list[Member], pools: list[LockstepPool], batch: int) -> list[Any]:
    """Run the members through run_batch in batches of ``batch``; return (status, metrics) each.

    One batch at a time per pool; with several pools (each on the calling thread,
    ``nthread = 0``) the batches run in as many Python threads, which meet only in the
    GIL: no per-step hand-over between threads, which a loaded machine makes costly.
    """
    from concurrent.futures import ThreadPoolExecutor

    groups = [members[a : a + batch] for a in range(0, len(members), batch)]

    from trms_sim.metrics import metrics
    from trms_sim.model import nominal_model
    from trms_sim.params import TABLE1

    lim = nominal_model(TABLE1)

    def one(group: list[Member], pool: LockstepPool) -> list[Any]:
        exp = group[0].exp
        res = run_batch(
            [g.plant() for g in group],
            shared_controllers(group),
            [g.references() for g in group],
            exp.run.duration_s,
            control_period_steps=exp.control_period_steps,
            x0=[g.x0 for g in group],
            limits=group[0].limits,
            pool=pool,
        )
        # What a sweep keeps of a run: its status and metrics (the arrays are let go).
        return [(t.status, metrics(t, lim.u_min, lim.u_max)) for t in res.trajectories]

    if len(pools) == 1:
        return [t for g in groups for t in one(g, pools[0])]
    with ThreadPoolExecutor(len(pools)) as ex:
        futures = [ex.submit(one, g, pools[i % len(pools)]) for i, g in enumerate(groups)]
        return [t for f in futures for t in f.result()]


def floor(members: list[Member], pool: LockstepPool, batch: int) -> tuple[float, float]:
    """Step the members' plants with u = 0 for their duration on ``pool``; return wall, CPU [s].

    Only the rollout calls are timed (the plants are built outside): the physics alone. The
    CPU time is the process's, every thread of the pool included.
    """
    wall = cpu = 0.0
    for a in range(0, len(members), batch):
        group = members[a : a + batch]
        plants = [g.plant() for g in group]
        exp = group[0].exp
        n = int(round(exp.run.duration_s / plants[0].timestep))
        spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        S0 = np.empty((len(plants), mujoco.mj_stateSize(plants[0].model, spec)))
        for i, (p, g) in enumerate(zip(plants, group, strict=True)):
            p.reset(x0=g.x0)
            mujoco.mj_getState(p.model, p.data, S0[i], spec)
        ctrl = np.zeros((len(plants), n, plants[0].model.nu))
        t0, c0 = time.perf_counter(), time.process_time()
        pool.rollout.rollout([p.model for p in plants], pool.data, S0, ctrl, nstep=n)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
    return wall, cpu


TARGETS = {"dob_mpc": 1.5, "impc": 3.0}
"""Issue 24's targets: the batched wall time over the floor's, at N = 1000 on 2 cores."""


def _loadavg() -> float | None:
    """The 1-minute load average, or None where /proc is not there."""
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _machine() -> dict[str, Any]:
    """Where and when: the commit, the cores, the load at the start, the UTC time."""
    import os
    import subprocess

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
            check=False,
        ).stdout.strip() or None  # fmt: skip
    except OSError:
        commit = None
    return {
        "commit": commit, "cores": len(os.sched_getaffinity(0)), "loadavg_start": _loadavg(),
        "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()), "mujoco": mujoco.__version__,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Measure batched runs against the rollout floor; print and write the results."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000, help="N runs per controller")
    ap.add_argument(
        "--batch", type=int, default=250,
        help="plants per lockstep batch (a 10 s DOB-MPC batch of 100 holds ~0.3 GB of records, "
        "and as much again while its trajectories are made)",
    )  # fmt: skip
    ap.add_argument("--threads", type=int, default=2, help="cores to use")
    ap.add_argument(
        "--mode", choices=("pool", "threads"), default="threads",
        help="pool: one batch at a time on a rollout pool of --threads threads; threads: "
        "--threads batches at once, each stepping on its own Python thread",
    )  # fmt: skip
    ap.add_argument("--duration-s", type=float, default=None, help="shorter runs [s]")
    ap.add_argument("--controllers", default="dob_mpc,impc")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_batch.json"
    )
    args = ap.parse_args(argv)
    doc: dict[str, Any] = {
        "runs": args.runs, "batch": args.batch, "threads": args.threads, "mode": args.mode,
        "duration_s": args.duration_s or 10.0, "controllers": {},
        "targets": TARGETS, "machine": _machine(),
    }  # fmt: skip
    with threadpool_limits(limits=1, user_api="blas"):
        for ctrl in args.controllers.split(","):
            members = study_members(ctrl, args.runs, args.duration_s)
            m0 = members[0].plant().model
            floor_pool = LockstepPool(m0, args.threads)
            if args.mode == "pool":
                pools = [floor_pool]
            else:
                pools = [LockstepPool(m0, 0) for _ in range(args.threads)]
            floors, walls, floor_cpu, cpus, diverged = [], [], [], [], 0
            try:
                for _ in range(args.repeats):  # interleaved: drifting load hits both
                    fw, fc = floor(members, floor_pool, args.batch)
                    floors.append(fw)
                    floor_cpu.append(fc)
                    t0, c0 = time.perf_counter(), time.process_time()
                    trajs = batched(members, pools, args.batch)
                    walls.append(time.perf_counter() - t0)
                    cpus.append(time.process_time() - c0)
                    diverged = sum(status != "ok" for status, _ in trajs)
            finally:
                for p in {id(p): p for p in [floor_pool, *pools]}.values():
                    p.close()
            f, w = min(floors), min(walls)
            doc["controllers"][ctrl] = {
                "floor_s": floors, "batched_s": walls, "ratio": w / f, "diverged": diverged,
                "floor_cpu_s": floor_cpu, "batched_cpu_s": cpus,
                "cpu_ratio": min(cpus) / min(floor_cpu),
            }  # fmt: skip
            print(
                f"{ctrl}: {len(members)} runs, batched {w:.2f} s, floor {f:.2f} s "
                f"(mujoco.rollout, u = 0, {args.threads} threads; mode {args.mode}): {w / f:.2f}x; "
                f"{diverged} diverged; CPU {min(cpus):.2f} s vs {min(floor_cpu):.2f} s: "
                f"{min(cpus) / min(floor_cpu):.2f}x",
                file=sys.stderr,
            )
    doc["machine"]["loadavg_end"] = _loadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    return doc


if __name__ == "__main__":
    main()

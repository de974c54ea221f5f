"""Lockstep batches of a sweep's or a tune's runs: which runs go together, and the batch task.

Runs that :func:`trms_sim.batch.run_batch` can advance in lockstep are grouped
automatically (:func:`plan_batches`), and each group is one task (:func:`run_group`) for the
in-process loop or a Dask worker, in place of one task per run. A run goes into a batch with
the others of its key (:func:`batch_key`): the same model file, timestep and ``[plant.rig]``
(a batch shares one MJCF structure and one timestep), the same controller entry (type and
label), control period, duration and divergence limits. Within a batch the runs may differ
in anything per plant or per controller: the mismatch factors (each plant has its own
MuJoCo model), the seeds, the sensor noise, the disturbances and their draws, the initial
state, the references, and the controller's parameters (each member is built with its own;
a vectorised batch keeps per-member gains, and a class that cannot batch them steps its
members one by one, with the same results).

A run goes alone, through the per-run engine (:func:`trms_sim.sweep.records.run_one`),
when the batch cannot take it, with the reason counted in :attr:`BatchPlan.alone`: it is
recorded (``--record``: a recording is made by the per-run engine), its latency is not
``"none"``, its plant is a rig (the rig's motors, thrust and Stribeck friction are applied
in Python between ``mj_step1`` and ``mj_step2`` every step, which ``mujoco.rollout`` cannot
do) or has other sensors than the batch reads, its config or plant cannot be built (it then
fails alone, as it would per run), or no other run shares its key.

Each record of a batch is what the run alone gives: its status, error, traceback and
metrics from the member's trajectory, equal to the per-run trajectory to 1e-12
(``tests/test_sweep_batches.py``), wall-clock metrics aside. A member that diverges, or
whose controller raises, ends alone and the batch goes on; a member that cannot be built, or
a batch that cannot run at all, is run alone instead. ``wall_time_s`` and ``cpu_time_s`` of
a batched record are its batch's divided by its ``batch_size``.
"""

from __future__ import annotations

import json
import os
import socket
import time
import tomllib
from collections import Counter
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trms_sim.sweep.records import new_record, record_outcome, run_one

__all__ = [
    "DEFAULT_BATCH_SIZE",
    "BatchPlan",
    "batch_key",
    "batch_trajectories",
    "plan_batches",
    "run_group",
]

DEFAULT_BATCH_SIZE = 50
"""Runs per lockstep batch by default. A 10 s batch of 50 DOB-MPC runs holds ~0.35 GB of
arrays on its worker; past a few dozen members the per-instant Python cost is spread thin."""

Spec = Mapping[str, Any]


@dataclass
class BatchPlan:
    """The tasks of a set of runs: each a batch of runs or one run alone.

    Attributes:
        groups: the tasks, each a list of run specs (one spec: it runs alone).
        alone: why runs go alone: each reason and how many runs it sent alone.
    """

    groups: list[list[Spec]]
    alone: dict[str, int] = field(default_factory=dict)

    @property
    def n_batches(self) -> int:
        """The tasks that are batches (two runs or more)."""
        return sum(len(g) > 1 for g in self.groups)

    @property
    def n_batched(self) -> int:
        """The runs that run in a batch."""
        return sum(len(g) for g in self.groups if len(g) > 1)

    def summary(self) -> str:
        """One line: how many runs go in how many batches, and why the others go alone."""
        n = sum(len(g) for g in self.groups)
        text = f"{self.n_batched} of {n} run(s) in {self.n_batches} lockstep batch(es)"
        if self.alone:
            why = "; ".join(f"{k}: {v}" for k, v in self.alone.items())
            text += f"; alone: {why}"
        return text


def _structure(spec: Spec, exp: Any, cache: dict[Hashable, tuple[str | None, str]]) -> Any:
    """Return (reason it cannot batch or None, the model's resolved path) for a run's plant.

    One plant is built per (model, timestep, rig, folder) and checked as a batch would check
    it (:func:`trms_sim.batch.check_batchable`); mismatch, noise and disturbances do not
    change what is checked.
    """
    pc = exp.plant
    rig = None if pc.rig is None else pc.rig.model_dump_json()
    key = (pc.model, pc.timestep_s, rig, spec["base_dir"])
    if key not in cache:
        from trms_sim.batch import check_batchable
        from trms_sim.experiment import build_plant

        try:
            plant = build_plant(exp, Path(spec["base_dir"]))
        except Exception:  # it fails alone, as it would per run
            cache[key] = ("its plant cannot be built", "")
            return cache[key]
        try:
            check_batchable([plant])
        except ValueError as exc:
            cache[key] = (str(exc), "")
            return cache[key]
        cache[key] = (None, str(plant.path))
    return cache[key]


def batch_key(
    spec: Spec, cache: dict[Hashable, tuple[str | None, str]] | None = None
) -> tuple[Hashable | None, str | None]:
    """Return (the run's batch key, None), or (None, why it must run alone).

    Args:
        spec: the run (:func:`trms_sim.sweep.records.spec_dict`).
        cache: the plant checks already made (filled here), shared across the runs of a plan.
    """
    from trms_sim.config import parse_experiment

    if spec.get("record"):
        return None, "recorded (--record: the per-run engine writes the recording)"
    try:
        exp = parse_experiment(tomllib.loads(spec["config_toml"]), f"run {spec['run_id']}")
    except Exception:  # it fails alone, as it would per run
        return None, "its config does not validate"
    run = exp.run
    if run.latency != "none":
        return None, f"run.latency = {run.latency!r} (a batch acts at the control instants)"
    why, model = _structure(spec, exp, {} if cache is None else cache)
    if why is not None:
        return None, why
    cc = exp.controllers[0]
    limits = (run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s)
    return (
        model, exp.plant.timestep_s, exp.plant.rig is not None, exp.control_period_steps,
        run.duration_s, limits, cc.type, cc.name,
    ), None  # fmt: skip


def _split(members: list[Spec], parts: int) -> list[list[Spec]]:
    """Split ``members`` into ``parts`` runs of consecutive members, sizes within one."""
    q, r = divmod(len(members), parts)
    out, a = [], 0
    for i in range(parts):
        b = a + q + (i < r)
        out.append(members[a:b])
        a = b
    return out


def plan_batches(specs: Sequence[Spec], batch_size: int, workers: int = 1) -> BatchPlan:
    """Group runs into lockstep batches of at most ``batch_size``; the rest go alone.

    Args:
        specs: the runs to execute, in the order their records are wanted.
        batch_size: the most runs per batch; 1 runs every run alone (batching off).
        workers: the workers that will take the tasks: a group is split so that there are
            at least this many tasks when it can be (a single batch would leave the others
            idle).

    Returns:
        The plan; its tasks come in the order of their first run.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be at least 1, got {batch_size}")
    alone: Counter[str] = Counter()
    keyed: dict[Hashable, list[Spec]] = {}
    order: list[tuple[int, Hashable | None, Spec]] = []
    cache: dict[Hashable, tuple[str | None, str]] = {}
    for i, spec in enumerate(specs):
        key, why = (None, "batching is off (batch size 1)") if batch_size == 1 else (
            batch_key(spec, cache)
        )  # fmt: skip
        if key is None:
            alone[why or ""] += 1
            order.append((i, None, spec))
            continue
        if key not in keyed:
            keyed[key] = []
            order.append((i, key, spec))
        keyed[key].append(spec)
    chunks: dict[Hashable, list[list[Spec]]] = {}
    for key, members in keyed.items():
        if len(members) == 1:
            alone["no other run shares its model, controller, period and duration"] += 1
        chunks[key] = _split(members, -(-len(members) // batch_size))
    _spread(chunks, workers - sum(key is None for _, key, _ in order))
    groups: list[list[Spec]] = []
    for _, key, spec in order:
        groups.extend([[spec]] if key is None else chunks[key])
    return BatchPlan(groups, dict(alone))


def _spread(chunks: dict[Hashable, list[list[Spec]]], workers: int) -> None:
    """Split the largest batches until there are ``workers`` batches, or none to split."""
    while chunks and sum(len(c) for c in chunks.values()) < workers:
        key, size = max(
            ((k, max(len(g) for g in c)) for k, c in chunks.items()), key=lambda kv: kv[1]
        )
        if size < 2:
            return
        members = [s for g in chunks[key] for s in g]
        chunks[key] = _split(members, len(chunks[key]) + 1)


# ---------------------------------------------------------------------------- the task
@dataclass
class _Member:
    """One run of a batch, built as :func:`trms_sim.experiment.run_controller` builds it."""

    spec: Spec
    exp: Any
    plant: Any
    references: Any


def _design_key(m: _Member) -> str:
    """Return what a controller's design depends on: its entry, period and model file.

    Not the plant's mismatch, disturbances or noise: controllers are designed on the nominal
    model or on :func:`trms_sim.design.design_model` (model file, timestep, rig), never on
    those.
    """
    exp, cc = m.exp, m.exp.controllers[0]
    pc = exp.plant
    rig = None if pc.rig is None else pc.rig.model_dump_json()
    return json.dumps(
        [cc.type, cc.parameters, exp.control_period_steps, pc.timestep_s, pc.model, rig,
         m.spec["base_dir"]], sort_keys=True, default=repr,
    )  # fmt: skip


def _build(spec: Spec) -> _Member | None:
    """Build a run's plant and references; None when that fails (it then runs alone)."""
    from trms_sim.config import parse_experiment
    from trms_sim.experiment import build_plant, build_references

    try:
        exp = parse_experiment(tomllib.loads(spec["config_toml"]), f"run {spec['run_id']}")
        base = Path(spec["base_dir"])
        return _Member(spec, exp, build_plant(exp, base), build_references(exp, base))
    except Exception:  # run alone, it fails there with the per-run record
        return None


def _controllers(members: list[_Member], share: bool) -> list[Any] | None:
    """Build the members' controllers, with ``share`` one per design where the batch may share.

    None when one cannot be built (every member then runs alone: the one that failed gets
    its per-run record, the others are not worth a batch rebuilt around it).
    """
    from trms_sim.experiment import build_controller

    made: dict[str, Any] = {}
    out = []
    try:
        for m in members:
            key = _design_key(m)
            c = made.get(key)
            if c is None:
                c = build_controller(m.exp, m.exp.controllers[0], Path(m.spec["base_dir"]))
                if share and c.shares_in_batch():
                    made[key] = c
            out.append(c)
    except Exception:
        return None
    return out


def _controller_batch(members: list[_Member]) -> Any:
    """Return the members' :class:`~trms_sim.controller.ControllerBatch`, or None.

    Shared designs first; a class whose batch for these members is the looping default (it
    needs K distinct instances) or refuses them gets distinct instances once more.
    """
    for share in (True, False):
        ctrls = _controllers(members, share)
        if ctrls is None:
            return None
        try:
            return type(ctrls[0]).batched(ctrls)
        except Exception:  # e.g. gains of another shape per member: they run alone
            continue
    return None


def _lockstep(members: list[_Member], nthread: int) -> list[Any] | None:
    """Run the members as one lockstep batch on ``nthread`` threads; their trajectories, or None.

    None when the batch cannot run (its members then run alone).
    """
    from trms_sim.batch import run_batch
    from trms_sim.experiment import divergence_limits, initial_state, run_meta

    batch = _controller_batch(members)
    if batch is None:
        return None
    exp = members[0].exp
    try:
        res = run_batch(
            [m.plant for m in members], batch, [m.references for m in members],
            exp.run.duration_s, control_period_steps=exp.control_period_steps,
            x0=[initial_state(m.exp) for m in members], limits=divergence_limits(exp),
            metas=[run_meta(m.exp, m.exp.controllers[0], m.spec["config_toml"])
                   for m in members],
            nthread=nthread,
        )  # fmt: skip
    except Exception:  # the batch could not run: its members run alone, from scratch
        return None
    return res.trajectories


def batch_trajectories(specs: Sequence[Spec], nthread: int = 1) -> list[Any | None]:
    """Run the runs as one lockstep batch; return each run's trajectory (None: run it alone).

    ``nthread``: the threads MuJoCo steps the batch on, counting the caller's (1: this one).

    None where its plant or references could not be made; every one None when the batch
    could not run (a controller could not be built, or the members cannot batch together).

    The trajectories are :func:`trms_sim.batch.run_batch`'s, each member built as
    :func:`trms_sim.experiment.run_controller` builds its run (one BLAS thread, the same meta).
    """
    from threadpoolctl import threadpool_limits

    # One BLAS thread, as run_controller: the same floats as a run in any process.
    with threadpool_limits(limits=1, user_api="blas"):
        built = [_build(s) for s in specs]
        members = [m for m in built if m is not None]
        trajs = _lockstep(members, nthread) if len(members) > 1 else None
    if trajs is None:
        return [None] * len(specs)
    got = iter(trajs)
    return [None if m is None else next(got) for m in built]


def run_group(specs: Sequence[Spec], nthread: int = 1) -> list[dict[str, Any]]:
    """Run a task of :func:`plan_batches` (the Dask task); return a record per run, in order.

    ``nthread``: the threads a batch steps on, counting the caller's: 1 in a Dask task (a
    worker runs one task per thread), the cores this process may use when it runs alone.

    One spec runs alone (:func:`~trms_sim.sweep.records.run_one`); several run as one
    lockstep batch (:func:`batch_trajectories`), and a run the batch could not take runs
    alone after it. Never raises: a run that fails is a failed record, as per run.
    """
    if len(specs) == 1:
        return [run_one(specs[0])]
    t0, c0 = time.perf_counter(), time.process_time()
    trajs = batch_trajectories(specs, nthread)
    host, pid = socket.gethostname(), os.getpid()
    recs: list[dict[str, Any] | None] = []
    for spec, traj in zip(specs, trajs, strict=True):
        rec = None
        if traj is not None:
            rec = new_record(spec, host=host, pid=pid)
            try:
                record_outcome(rec, traj)
            except Exception:  # its metrics failed: it runs alone, which words it
                rec = None
        recs.append(rec)
    done = [r for r in recs if r is not None]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    for rec in done:
        rec.update(wall_time_s=wall / len(done), cpu_time_s=cpu / len(done))
        rec["batch_size"] = len(done)
    return [run_one(s) if r is None else r for s, r in zip(specs, recs, strict=True)]

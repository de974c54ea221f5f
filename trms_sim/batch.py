"""`run_batch`: K closed loops in lockstep, the physics of all K in one MuJoCo call per step.

K plants of one MJCF structure (each its own :class:`~trms_sim.plant.Plant`, so its own
mismatch, sensor noise stream, disturbances and reference) advance together: per control
instant the K controllers run as one :class:`~trms_sim.controller.ControllerBatch` call, then
MuJoCo's own lockstep stepper, ``mujoco.batch.Batch``, steps all K plants to the next instant
(one model with the fields the mismatch scales expanded per plant, the K states kept in its
rows between calls, on ``nthread`` threads counting the caller's; it releases the GIL while it
steps). Each member's trajectory is what :func:`trms_sim.loop.run_closed_loop` gives for that
plant and controller alone (bit for bit where the batch's controller computes each member's
products with the member's own BLAS calls, as the shipped vectorised ones do), and a member
that diverges, or whose controller raises, ends alone.

What the runner reads from the plant objects rather than re-deriving: their reset state and
first measurement (:meth:`Plant.reset`, :meth:`Plant.measure`), their noise
(:meth:`Plant.corrupt`, the same stream), their disturbance torques (:meth:`Plant.torque_block`,
the same blocks), their input limits, and the true lumped disturbance
(:meth:`Plant.disturbance_from`). What it needs of the model, and checks: no rig (the rig's
motors run in Python per step), the angle and rate sensors are MuJoCo ``jointpos`` and
``jointvel`` sensors of the two hinges (so the measurement at an instant is the state's
qpos/qvel) and the thrust sensors ``actuatorfrc`` sensors of the two rotors, none with a cutoff.

Not supported (use the per-run loop): a recorder, stored predictions, latency other than
``"none"``.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import mujoco
import mujoco.batch
import mujoco.rollout
import numpy as np

from trms_sim.controller import Controller, ControllerBatch, Predictive
from trms_sim.engine.checks import check_period
from trms_sim.engine.closed_loop import run_facts
from trms_sim.engine.limits import BAD_WARNINGS
from trms_sim.loop import DivergenceLimits, runaway_cause
from trms_sim.plant import Plant
from trms_sim.trajectory import Trajectory

__all__ = ["BatchResult", "LockstepPool", "check_batchable", "run_batch"]

References = Callable[[np.ndarray], np.ndarray]
"""A function of the times t [s], shape (n,), returning (r1, r2) [rad], shape (n, 2)."""

_S = mujoco.mjtState


@dataclass
class BatchResult:
    """What :func:`run_batch` returns: per member, its trajectory and what ended it.

    Attributes:
        trajectories: member i's :class:`Trajectory` (``status`` ``"ok"``, ``"diverged"`` or
            ``"failed"``: its controller raised or returned an invalid input).
        errors: member i's controller exception (traceback attached), or None.
        wall_s: the batch's wall time [s].
    """

    trajectories: list[Trajectory]
    errors: list[BaseException | None] = field(default_factory=list)
    wall_s: float = 0.0


class LockstepPool:
    """The threads a batch steps on, and a persistent ``mujoco.rollout`` pool of as many.

    :func:`run_batch` steps on ``nthread`` threads (its ``mujoco.batch.Batch``, made per
    batch, counts the caller's among them; 0 or 1: the calling thread only, so that several
    batches can run at once in Python threads). The ``rollout`` pool, with one ``MjData`` per
    thread, is for callers that roll plants out themselves (the benchmark's floor).

    Args:
        model: a model of the plants' structure (the data are made from it).
        nthread: threads; the machine's cores by default (0 steps on the calling thread).
    """

    def __init__(self, model: mujoco.MjModel, nthread: int | None = None) -> None:
        self.nthread = len(os.sched_getaffinity(0)) if nthread is None else int(nthread)
        self.rollout = mujoco.rollout.Rollout(nthread=self.nthread)
        self.data = [mujoco.MjData(model) for _ in range(max(1, self.nthread))]

    def close(self) -> None:
        """Stop the threads."""
        self.rollout.close()

    def __enter__(self) -> LockstepPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_batchable(plants: Sequence[Plant]) -> None:
    """Raise ValueError unless ``plants`` can run in lockstep (see the module docstring)."""
    if not plants:
        raise ValueError("a batch needs at least one plant")
    p0 = plants[0]
    m0 = p0.model
    for p in plants:
        m = p.model
        if p.rig is not None:
            raise ValueError(
                f"{p.path}: a rig plant cannot run in a batch (its motors step in Python)"
            )
        if (m.nq, m.nv, m.nu, m.na, m.nsensordata) != (m0.nq, m0.nv, m0.nu, m0.na, m0.nsensordata):
            raise ValueError(f"{p.path}: the plants of a batch must share one model structure")
        if p.timestep != p0.timestep:
            raise ValueError("the plants of a batch must share one timestep")
        want = [
            (mujoco.mjtSensor.mjSENS_JOINTPOS, p.joint_ids[0]),
            (mujoco.mjtSensor.mjSENS_JOINTPOS, p.joint_ids[1]),
            (mujoco.mjtSensor.mjSENS_JOINTVEL, p.joint_ids[0]),
            (mujoco.mjtSensor.mjSENS_JOINTVEL, p.joint_ids[1]),
            (mujoco.mjtSensor.mjSENS_ACTUATORFRC, p.actuator_ids[0]),
            (mujoco.mjtSensor.mjSENS_ACTUATORFRC, p.actuator_ids[1]),
        ]
        sids = [int(np.flatnonzero(m.sensor_adr == a)[0]) for a in p.sensor_adr]
        got = [(int(m.sensor_type[s]), int(m.sensor_objid[s])) for s in sids]
        if got != [(int(t), int(o)) for t, o in want] or np.any(m.sensor_cutoff[sids] != 0):
            raise ValueError(
                f"{p.path}: a batch needs jointpos, jointvel and actuatorfrc sensors without "
                "cutoff for (x1, x2), (x3, x4) and (F1, F2)"
            )


class _Members:
    """The per-member bookkeeping of a batch: which are running and where each stopped."""

    def __init__(self, K: int, n: int) -> None:
        self.running = np.ones(K, dtype=bool)
        self.nrunning = K
        self.stop = np.full(K, n)  # physics steps kept
        self.stop_j = np.zeros(K, dtype=int)  # control instants kept
        self.failure: list[str | None] = [None] * K

    def end(self, i: int, k: int, j: int, why: str) -> None:
        self.running[i] = False
        self.nrunning -= 1
        self.stop[i] = k
        self.stop_j[i] = j
        self.failure[i] = why


def run_batch(
    plants: Sequence[Plant],
    controllers: Sequence[Controller] | ControllerBatch,
    references: Sequence[References],
    duration_s: float,
    *,
    control_period_steps: int = 1,
    x0: Sequence[np.ndarray | None] | None = None,
    seeds: Sequence[int | None] | None = None,
    limits: DivergenceLimits | None = None,
    metas: Sequence[dict[str, object]] | None = None,
    pool: LockstepPool | None = None,
    nthread: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BatchResult:
    """Run K closed loops in lockstep for ``duration_s``; member i as ``run_closed_loop`` would.

    Args:
        plants: the K plants (one model structure, no rig; :func:`check_batchable`).
        controllers: the K controllers (batched by their class's ``batched``), or a batch.
        references: per member, (r1, r2) [rad] as a function of time.
        duration_s: simulated time [s]; round(duration_s / dt) physics steps.
        control_period_steps: the controllers run every this many physics steps (>= 1).
        x0: per member, the initial state (x1, x2, x3, x4) [rad, rad/s] (rest if None).
        seeds: per member, the measurement-noise seed of its plant reset.
        limits: the divergence limits, shared.
        metas: per member, the provenance stored in its trajectory.
        pool: a :class:`LockstepPool` to reuse (one is made and closed otherwise); the
            batch steps on its number of threads.
        nthread: without a pool, the threads the batch steps on, counting the caller's (1:
            the calling thread only, as in a Dask task); None: every core this process may
            use. Give it wherever other batches or workers share the cores.
        progress: called as progress(steps_done, steps_total).

    Returns:
        A :class:`BatchResult`; a member that diverged or whose controller raised has
        ``status`` ``"diverged"`` or ``"failed"`` and ``failure`` as the per-run loop words it.
    """
    started = time.perf_counter()
    check_batchable(plants)
    period = check_period(control_period_steps)  # the engine's own check
    batch = (
        controllers
        if isinstance(controllers, ControllerBatch)
        else type(controllers[0]).batched(list(controllers))
    )
    if batch.K != len(plants) or len(references) != len(plants):
        raise ValueError(f"{len(plants)} plants need as many controllers and references")
    if pool is not None:
        nthread = pool.nthread
    elif nthread is None:
        nthread = len(os.sched_getaffinity(0))
    run = _Lockstep(plants, batch, references, duration_s, period, limits, nthread)
    run.start(x0, seeds)
    k = 0
    while k < run.n:
        steps = min(period, run.n - k)
        run.instant(k)
        run.advance(k, steps)
        k += steps
        if progress is not None:
            progress(k, run.n)
    trajs = run.trajectories(metas)
    return BatchResult(trajs, list(batch.errors), time.perf_counter() - started)


_INTEGRATION = int(_S.mjSTATE_INTEGRATION)
_BAD_IDS = sorted(int(w) for w in BAD_WARNINGS)
_BAD = slice(_BAD_IDS[0], _BAD_IDS[-1] + 1)  # the warnings that end a run: a view, not a copy
_RECORD = ("qpos", "qvel", "sensordata")
if list(range(_BAD.start, _BAD.stop)) != _BAD_IDS:
    raise ImportError("MuJoCo's unstable-simulation warnings are no longer contiguous")


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """Return ``index`` as a slice when it is an increasing run of integers, else itself."""
    idx = np.asarray(index, dtype=int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


class _Physics:
    """The K plants' physics as one ``mujoco.batch.Batch``: MuJoCo's own lockstep stepper.

    One copy of the first plant's model with the fields the mismatch scales
    (:attr:`Plant.MISMATCH_FIELDS`) expanded per plant, so each simulation runs on its
    plant's model field for field (one model in the cache, not K: K distinct models make a
    lockstep step up to ~4x the same step of one long rollout). The state of simulation i
    starts as plant i's after its reset; the batch keeps it between calls.
    """

    def __init__(self, plants: Sequence[Plant], nthread: int) -> None:
        m0 = plants[0].model
        K = len(plants)
        # Batch counts the calling thread among its threads, and reads 0 as "all cores".
        self.sim = mujoco.batch.Batch(m0, K, nthread=max(1, nthread))
        for name in Plant.MISMATCH_FIELDS:
            values = np.stack([getattr(p.model, name) for p in plants])
            if not np.all(values == getattr(m0, name)):
                self.sim.expand(name)[...] = values
        sim = self.sim
        self.ctrl, self.qfrc = sim.bind("ctrl"), sim.bind("qfrc_applied")
        self.qpos, self.qvel, self.sens = sim.bind("qpos"), sim.bind("qvel"), sim.bind("sensordata")
        self.bad = sim.warning[:, _BAD, 1]  # live: the counters of the last call

    def load(self, plants: Sequence[Plant]) -> None:
        """Take over each plant's current state (after its reset) as its simulation's."""
        for i, p in enumerate(plants):
            mujoco.mj_getState(p.model, p.data, self.sim.state[i], _INTEGRATION)


class _Lockstep:
    """One batch's run: its histories (time-major, one step of all K contiguous), stepped on.

    :meth:`instant` is a control instant (divergence, measurement, controller, records);
    :meth:`advance` the physics to the next one; :meth:`trajectory` a member's result.
    Per step, a few numpy calls on (K, ·) arrays: the fast paths assume every member runs
    and is finite, and fall back to per-member work only when one is not.
    """

    def __init__(
        self,
        plants: Sequence[Plant],
        batch: ControllerBatch,
        references: Sequence[References],
        duration_s: float,
        period: int,
        limits: DivergenceLimits | None,
        nthread: int,
    ) -> None:
        self.plants, self.batch, self.period = list(plants), batch, period
        self.limits = limits or DivergenceLimits()
        K = self.K = len(plants)
        p0 = plants[0]
        self.dt = dt = p0.timestep
        self.n = n = int(round(duration_s / dt))
        if n < 1:
            raise ValueError(f"duration_s = {duration_s} is shorter than one physics step ({dt} s)")
        self.m = m = (n + period - 1) // period
        self.t_list = (np.arange(n) * dt).tolist()
        self.R = np.empty((n, K, 2))  # time-major: one instant's K references contiguous
        self.r_member: list[np.ndarray] = []
        for i, ref in enumerate(references):
            r = np.asarray(ref(np.arange(n) * dt), dtype=float)
            if r.shape != (n, 2) or not np.all(np.isfinite(r)):
                raise ValueError("references must return finite values of shape (n, 2)")
            self.R[:, i] = r
            self.r_member.append(r)
        self.phys = _Physics(plants, nthread)
        # Column indices as slices where they are ranges: a view, not numpy's fancy indexing.
        self.qadr, self.dadr = _as_slice(p0.qpos_adr), _as_slice(p0.dof_adr)
        self.c_thrust = _as_slice(p0.sensor_adr[4:6])
        self.c_ctrl = _as_slice(np.asarray(p0.actuator_ids))
        self.ctrl_order = np.argsort(np.asarray(p0.actuator_ids))
        self.lo = np.stack([p.ctrl_low for p in plants])
        self.hi = np.stack([p.ctrl_high for p in plants])
        self.noisy = [i for i, p in enumerate(plants) if p.corrupts]
        self.disturbed = [i for i, p in enumerate(plants) if p.disturbances]
        self._histories(n, m, K, p0.model.nv)
        self.mem = _Members(K, n)
        lim = self.limits
        self.lim = np.array([lim.max_abs_x1_rad, lim.max_abs_x2_rad]
                            + [lim.max_abs_rate_rad_s] * 2)  # fmt: skip
        self.Y = np.empty((K, 6))
        self.U = np.zeros((K, 2))
        self._abs = np.empty((K, 4))
        self._ok = np.empty((K, 4), dtype=bool)
        self.j = 0
        # Once per run: a runtime-checkable Protocol's isinstance costs ~0.5 ms a call.
        self.planner = isinstance(batch.members[0], Predictive)

    def _histories(self, n: int, m: int, K: int, nv: int) -> None:
        """Allocate the run's records, time-major: a step writes one contiguous row of K.

        (Member-major, each step would write K strided rows per record, ~K cache lines
        each; the members' columns are gathered once at the end instead, in blocks,
        :meth:`trajectories`.) Every row is written before it is read (np.empty): a step
        records all K members, the ended ones too (their trajectories are cut where they
        ended).
        """
        self.X = np.empty((n + 1, K, 4))  # x1..x4 after each step (row 0: the reset state)
        self.TH = np.empty((n, K, 2))  # the thrust sensors over each step
        self.UA = np.empty((n, K, 2))  # the input applied (clipped)
        self.UCMD = np.empty((n, K, 2))
        self.TAU: np.ndarray | None = None
        if self.disturbed:
            self.TAU = tau = np.zeros((n, K, nv))
            nblock = Plant.TORQUE_BLOCK_STEPS
            for k0 in range(0, n, nblock):
                # Each plant's own blocks, in its run's order (a random gust draws them in turn).
                stop = min(n, k0 + nblock)
                for i in self.disturbed:
                    tau[k0:stop, i] = self.plants[i].torque_block(k0)[: stop - k0]
        self.YH = np.empty((m, K, 6))
        self.CT = np.empty((m, K))
        self.tel_names = [f.name for f in self.batch.telemetry_fields]
        self.TEL = np.empty((m, K, len(self.tel_names)))
        self.XH: np.ndarray | None = None
        self.DH: np.ndarray | None = None

    def start(self, x0: Sequence[np.ndarray | None] | None, seeds: Any) -> None:
        """Reset each plant as a single run does and read its first measurement from it."""
        for i, p in enumerate(self.plants):
            p.reset(x0=None if x0 is None else x0[i], seed=None if seeds is None else seeds[i])
            self.Y[i] = p.measure()
            self.X[0, i] = p.state
        self.phys.load(self.plants)
        self.thrust_last = self.Y[:, 4:6].copy()  # the thrust sensors before the first step
        self.batch.reset(self.Y)

    def _runaway(self, k: int, j: int) -> None:
        """End the running members whose state at step k is beyond the limits."""
        x = self.X[k]
        ok = np.less_equal(np.abs(x, out=self._abs), self.lim, out=self._ok)  # NaN: not ok
        if ok.all():
            return
        bad = self.mem.running & ~ok.all(axis=1)
        for i in np.flatnonzero(bad).tolist():
            self.mem.end(i, k, j, runaway_cause(self.t_list[k], x[i], self.limits))
            self.batch.retire(i)

    def instant(self, k: int) -> None:
        """Control instant k: divergence, measurement, the controllers, their records."""
        mem, batch, j = self.mem, self.batch, self.j
        self._runaway(k, j)
        Y = self.YH[j]  # the measurement is built in its record row (no copy afterwards)
        if k == 0:
            Y[...] = self.Y
        else:
            Y[:, :4] = self.X[k]
            Y[:, 4:6] = self.thrust_last
            for i in self.noisy:
                if mem.running[i]:
                    self.plants[i].corrupt(Y[i])
        t0 = time.perf_counter()
        U = batch.step_batch(self.t_list[k], Y, self.R[k])
        ct = (time.perf_counter() - t0) / max(1, mem.nrunning)
        if np.count_nonzero(batch.active) != mem.nrunning or not np.isfinite(U).all():
            self._failed(k, U)
        self.CT[j] = ct
        self._record(j)
        self.j = j + 1
        # An ended member's row: anything finite (its plant steps on, unrecorded).
        self.U = U if mem.nrunning == self.K else np.where(mem.running[:, None], U, 0.0)

    def _failed(self, k: int, U: np.ndarray) -> None:
        """End the members whose controller raised or returned a non-finite input at k."""
        mem, batch, j, t = self.mem, self.batch, self.j, self.t_list[k]
        # A member whose controller raised was retired by the batch itself.
        for i in np.flatnonzero(mem.running & ~batch.active).tolist():
            err = batch.errors[i]
            if err is not None:
                why = f"the controller raised {err.__class__.__name__}: {err}"
                mem.end(i, k, j, f"t = {t:.3f} s: {why}")
        finite = np.all(np.isfinite(U), axis=1)
        for i in np.flatnonzero(mem.running & ~finite).tolist():
            got = f"u must be 2 finite numbers (u1, u2), got {U[i].tolist()!r}"
            mem.end(i, k, j, f"t = {t:.3f} s: the controller returned an invalid input: {got}")
            batch.retire(i)

    def _record(self, j: int) -> None:
        """Keep the controllers' telemetry and estimates of instant j."""
        batch = self.batch
        batch.record_telemetry(self.TEL[j])
        xh = batch.x_hat_batch
        if xh is not None:  # NaN before a batch's first estimate, as the per-run loop's
            self.XH = np.full((self.m, self.K, 4), np.nan) if self.XH is None else self.XH
            self.XH[j] = xh
            dh = batch.d_hat_batch
            if dh is not None:
                self.DH = np.full((self.m, self.K, 2), np.nan) if self.DH is None else self.DH
                self.DH[j] = dh

    def advance(self, k: int, steps: int) -> None:
        """Step all K plants from step k for ``steps`` steps under the held inputs."""
        phys, mem = self.phys, self.mem
        u = self.UA[k]  # the clipped input, made in its record row
        np.minimum(np.maximum(self.U, self.lo, out=u), self.hi, out=u)
        self.UCMD[k : k + steps] = self.U
        if steps > 1:
            self.UA[k + 1 : k + steps] = u
        tau = None if self.TAU is None else self.TAU[k : k + steps]
        if steps == 1:
            phys.ctrl[:, self.c_ctrl] = u
            if tau is not None:
                phys.qfrc[...] = tau[0]
            phys.sim.step()
            self.X[k + 1, :, :2] = phys.qpos[:, self.qadr]
            self.X[k + 1, :, 2:] = phys.qvel[:, self.dadr]
            self.TH[k] = phys.sens[:, self.c_thrust]
        else:
            self._roll(k, steps, u, tau)
        if np.count_nonzero(phys.bad):  # MuJoCo found a simulation unstable: that member ends
            why = "MuJoCo reported an unstable simulation"
            for i in np.flatnonzero(mem.running & phys.bad.any(axis=1)).tolist():
                mem.end(i, k, self.j, f"t = {self.t_list[k]:.3f} s: {why}")
                self.batch.retire(i)
        self.thrust_last = self.TH[k + steps - 1]

    def _roll(self, k: int, steps: int, u: np.ndarray, tau: np.ndarray | None) -> None:
        """Advance ``steps`` > 1 steps in one batch rollout, recording each; check runaways."""
        phys, K = self.phys, self.K
        spec = int(_S.mjSTATE_CTRL)
        ctl = np.broadcast_to(u[:, None, self.ctrl_order], (K, steps, 2))
        if tau is not None:
            spec |= int(_S.mjSTATE_QFRC_APPLIED)
            ctl = np.concatenate([ctl, tau.transpose(1, 0, 2)], axis=2)
        out = phys.sim.rollout(steps, control=ctl, control_spec=spec, record=_RECORD)
        self.X[k + 1 : k + 1 + steps, :, :2] = out["qpos"][:, :, self.qadr].swapaxes(0, 1)
        self.X[k + 1 : k + 1 + steps, :, 2:] = out["qvel"][:, :, self.dadr].swapaxes(0, 1)
        self.TH[k : k + steps] = out["sensordata"][:, :, self.c_thrust].swapaxes(0, 1)
        for s in range(1, steps):  # runaway between instants ends a member there
            self._runaway(k + s, self.j)

    def trajectories(self, metas: Sequence[dict[str, object]] | None) -> list[Trajectory]:
        """Return the members' trajectories, laid out as ``run_closed_loop`` lays out a run.

        The time-major histories are turned member-major a block of members at a time: one
        strided copy per record and block, whose rows are then each member's, contiguous.
        """
        self.mem.stop_j[self.mem.running] = self.m
        out = []
        for i0 in range(0, self.K, _BLOCK):
            i1 = min(self.K, i0 + _BLOCK)
            block = {
                name: None if a is None else np.ascontiguousarray(a[:, i0:i1].swapaxes(0, 1))
                for name, a in (("X", self.X), ("TH", self.TH), ("UA", self.UA),
                                ("UCMD", self.UCMD), ("TAU", self.TAU), ("YH", self.YH),
                                ("CT", self.CT), ("TEL", self.TEL), ("XH", self.XH),
                                ("DH", self.DH))
            }  # fmt: skip
            for i in range(i0, i1):
                meta = metas[i] if metas is not None else {}
                rows = {k: _row(a, i - i0, k not in _RECOPIED) for k, a in block.items()}
                out.append(_member(i, self, meta, rows))
        return out


_BLOCK = 64
"""Members per block when the histories are turned member-major (64 rows of a record)."""


_RECOPIED = frozenset({"X", "TAU", "TEL"})
"""The records :func:`_member` copies out of its rows itself (a first copy would be waste)."""


def _row(a: np.ndarray | None, b: int, copy: bool = True) -> np.ndarray | None:
    """Row b of a block: a copy, since a trajectory kept must not hold its block alive.

    ``copy=False`` for the records :func:`_member` copies out again (a view of the block).
    """
    if a is None:
        return None
    row: np.ndarray = a[b]
    return row.copy() if copy else row


def _member(
    i: int, run: _Lockstep, meta: dict[str, object], h: dict[str, np.ndarray | None]
) -> Trajectory:
    """Member i's trajectory from its rows ``h`` of the histories, as the per-run loop's."""
    n, m, plant, batch = run.n, run.m, run.plants[i], run.batch
    xs = cast(np.ndarray, h["X"])
    x = xs[:n].copy()
    v = xs[:, 2:]
    u_app = cast(np.ndarray, h["UA"])
    qacc = (v[1:] - v[:-1]) / run.dt
    tau_all = h["TAU"]
    tau = (
        np.ascontiguousarray(tau_all[:, plant.dof_adr])
        if tau_all is not None and plant.disturbances
        else np.zeros((n, 2))
    )
    tel_rows = cast(np.ndarray, h["TEL"])
    tel = {k: tel_rows[:, f].copy() for f, k in enumerate(run.tel_names)}
    cost = None
    if run.planner:  # as the loop: the cost a controller declares as telemetry, else NaN
        cost = tel["cost"].copy() if "cost" in tel else np.full(m, np.nan)
    traj = Trajectory(
        t=np.arange(n) * run.dt,
        x=x,
        r=run.r_member[i],
        u_cmd=cast(np.ndarray, h["UCMD"]),
        u_applied=u_app,
        thrust=cast(np.ndarray, h["TH"]),
        d_true=plant.disturbance_from(qacc, x, u_app),
        tau_ext=tau,
        ctrl_index=np.arange(m) * run.period,
        y=cast(np.ndarray, h["YH"]),
        compute_time_s=cast(np.ndarray, h["CT"]),
        telemetry=tel,
        dt=run.dt,
        control_period_s=run.period * run.dt,
        meta={**meta, **run_facts(plant, batch.members[i])},  # its own update period
        telemetry_fields=batch.telemetry_fields,
        x_hat=h["XH"],
        d_hat=h["DH"],
        cost=cost,
    )
    failure = run.mem.failure[i]
    if failure is not None:
        traj = traj.truncated(int(run.mem.stop[i]))
        # As the engine words it: the controller's fault is "failed" (with its traceback),
        # the plant's runaway "diverged".
        by_controller = "the controller r" in failure
        traj.status = "failed" if by_controller else "diverged"
        traj.failure = failure
        err = batch.errors[i] if i < len(batch.errors) else None
        if err is not None:
            traj.meta["traceback"] = "".join(traceback.format_exception(err))
    return traj

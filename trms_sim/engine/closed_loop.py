"""`ClosedLoop`: plant, sensors, controller, references and disturbances, advanced stepwise.

Per physics step k (time t_k = k·dt): when k is a control instant, the controller reads the
sensors (they describe the state at t_k) and returns u, which is then held (zero-order hold)
until the next control instant; the plant advances one step under the held u. The engine
pauses between steps with the state at t_k read and checked, so it can be advanced by
:meth:`ClosedLoop.step` or :meth:`ClosedLoop.run` and resumed. Without a controller it pauses
at every control instant until :meth:`ClosedLoop.act` is given the command (the Gymnasium
environment is that agent). Its samples go to a :class:`~trms_sim.engine.buffer.TrajectoryBuffer`
and, chunk by chunk, to its sinks (the recorder, progress).

The per-step work is what MuJoCo cannot do for it: read the state, hold the command, step.
What happens once per control instant (the controller and what it reports) is in its own
methods, the part a batched engine replaces.
"""

from __future__ import annotations

import math
import operator
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from trms_sim.controller import Controller, Predictive, StateEstimator, TelemetryField
from trms_sim.engine.buffer import Chunk, TrajectoryBuffer
from trms_sim.engine.checks import (
    as_input,
    check_period,
    check_prediction_rate,
    check_references,
    latency_steps,
    run_steps,
)
from trms_sim.engine.limits import BAD_WARNINGS, DivergenceLimits, runaway_cause
from trms_sim.engine.sinks import Sink, send
from trms_sim.plant import Plant
from trms_sim.trajectory import Trajectory

__all__ = ["ClosedLoop", "References"]

References = Callable[[np.ndarray], np.ndarray]
"""A function of the times t [s], shape (n,), returning (r1, r2) [rad], shape (n, 2)."""

_perf = time.perf_counter


class ClosedLoop:
    """One closed-loop run, built ready at t = 0 and advanced by :meth:`step` or :meth:`run`.

    Building it resets the plant to ``x0`` (rest if None) with the noise ``seed``, reads the
    sensors once for the controller's ``reset``, allocates the trajectory and starts the sinks.

    Args:
        plant: the plant (with its sensors and disturbances).
        controller: the controller, or None: an agent gives each command by :meth:`act`.
        references: (r1, r2) [rad] as a function of time, evaluated once on the whole grid.
        duration_s: simulated time [s]; the run has round(duration_s / dt) physics steps.
        control_period_steps: the controller runs every this many physics steps (>= 1).
        x0: initial state (x1, x2, x3, x4) [rad, rad/s].
        seed: measurement-noise seed for the plant reset.
        limits: divergence limits.
        sinks: receive the trajectory in chunks as the run goes, and its outcome at the end.
        chunk_s: simulated time between sends to the sinks [s].
        meta: provenance stored in the trajectory (and so in a recording).
        latency: ``"none"`` (a command acts at its control instant), ``"measured"`` (after
            the controller's measured compute time rounded up to physics steps; not
            deterministic) or a time [s] (rounded up to physics steps). Until it acts, the
            previous command holds.
        prediction_rate_hz: how often the plan of a :class:`~trms_sim.controller.Predictive`
            controller is stored [Hz] (at least this rate, on control instants; 0 stores
            none). Its cost is stored at every control instant whose plan is read.
        on_step: called after every physics step, before its checks, with the plant in the
            state the step ends in (the Gymnasium env's reward reads it there).

    Attributes:
        k: physics steps done (the state at t_k is read); n: the run's physics steps.
        status: ``"ok"`` while running and after a complete run, ``"diverged"`` (the plant
            ran away or MuJoCo went unstable, or the run was interrupted) or ``"failed"``
            (the controller raised or returned no valid command); ``failure`` says where and
            why, and ``traceback`` holds the controller's traceback when it raised.
    """

    def __init__(
        self,
        plant: Plant,
        controller: Controller | None,
        references: References,
        duration_s: float,
        *,
        control_period_steps: int = 1,
        x0: np.ndarray | Sequence[float] | None = None,
        seed: int | None = None,
        limits: DivergenceLimits | None = None,
        sinks: Sequence[Sink] = (),
        chunk_s: float = 0.5,
        meta: dict[str, Any] | None = None,
        latency: str | float = "none",
        prediction_rate_hz: float = 0.0,
        on_step: Callable[[], None] | None = None,
    ) -> None:
        self.period = check_period(control_period_steps)
        self.limits = limits or DivergenceLimits()
        self.dt = dt = plant.timestep
        self.n = n = run_steps(duration_s, dt)
        self._fixed_lag = latency_steps(latency, dt)
        t = np.arange(n) * dt
        self._r = check_references(references(t), n)
        check_prediction_rate(prediction_rate_hz)
        self.plant, self.controller = plant, controller
        plant.reset(x0=x0, seed=seed)
        self.y_reset = plant.measure()
        if controller is not None:
            controller.reset(self.y_reset)
        self._read_contract(controller)
        self.buffer = TrajectoryBuffer(
            plant,
            self._r,
            self.period,
            self.fields,
            estimator=self._estimator is not None,
            has_d_hat=self._has_d_hat,
            planner=self._planner,
            prediction_rate_hz=prediction_rate_hz,
            meta={**(meta or {}), **run_facts(plant, controller)},
        )
        self.sinks = tuple(sinks)
        for sink in self.sinks:
            sink.start(self.buffer.traj, plant.model)
        self._t_list: list[float] = t.tolist()  # Python floats for t and the failure messages
        self._chunk = max(1, int(round(chunk_s / dt)))
        self._warnings = [plant.data.warning[w] for w in BAD_WARNINGS]
        self._on_step = on_step
        self._begin()

    def _begin(self, keep_views: bool = False) -> None:
        """Set the run's own state to t = 0 (the plant already reset), and read the state."""
        self.status = "ok"
        self.failure: str | None = None
        self.traceback: str | None = None
        self.k = 0  # physics steps done
        self.j = 0  # control instants done
        self._next_ctrl = 0  # the next control instant, in physics steps
        self._ul = [0.0, 0.0]  # the held command (u1, u2) [N], as Python floats
        self._pending: deque[tuple[int, list[float]]] = deque()  # (step it acts at, command)
        self._n_stored = 0  # plans stored
        self._sent = [0] * len(self.sinks)  # physics steps handed to each sink
        self._y: np.ndarray | None = None  # the agent's measurement at the pending instant
        self._t_sensed = 0.0
        self._finished: Trajectory | None = None
        self._ch = Chunk(0, 0)
        if not keep_views:
            self._views = self._fast_views()
        self._read_state()

    def restart(
        self,
        x0: np.ndarray | Sequence[float] | None = None,
        *,
        seed: int | None = None,
        references: References | None = None,
        on_step: Callable[[], None] | None = None,
    ) -> None:
        """Start the run again at t = 0 on the same plant, reusing the trajectory's arrays.

        For an agent's episodes one after another (the Gymnasium env's reset): the plant is
        reset to ``x0`` with the noise ``seed`` as at construction, ``references`` (None: the
        same) and ``on_step`` replace the run's, and the previous run's trajectory is
        overwritten as the new run goes. Only a run without sinks restarts.
        """
        if self.sinks:
            raise RuntimeError("restart() is for a run without sinks; build a new ClosedLoop")
        if references is not None:
            self._r = check_references(references(np.arange(self.n) * self.dt), self.n)
            self.buffer.traj.r = self._r
        self.plant.reset(x0=x0, seed=seed)
        self.y_reset = self.plant.measure()
        if self.controller is not None:
            self.controller.reset(self.y_reset)
        # The views bound for _hold are the same plant's, limits and sizes: kept unless the
        # hook changed (rebinding them is a fifth of an env reset's own cost).
        keep = on_step is self._on_step
        self._on_step = on_step
        self._begin(keep_views=keep)

    def _read_contract(self, controller: Controller | None) -> None:
        """Read the controller's contract once: its telemetry and which protocols it has."""
        fields: tuple[TelemetryField, ...] = tuple(getattr(controller, "telemetry_fields", ()))
        if not fields and controller is not None:
            # A duck-typed controller (not a Controller subclass) declares nothing: its keys,
            # unit unknown, so that what it reports is still kept.
            fields = tuple(TelemetryField(k, "", "(undeclared)") for k in controller.telemetry())
        self.fields = fields
        names = [f.name for f in fields]
        self._n_tel = len(names)
        # One C call per control instant gathers the telemetry in its declared order.
        self._gather = operator.itemgetter(*names) if len(names) > 1 else None
        self._name0 = names[0] if len(names) == 1 else ""
        # A runtime-Protocol isinstance costs ~0.1 ms: skipped for an agent (the env's reset).
        agent = controller is None
        self._estimator = (
            None if agent or not isinstance(controller, StateEstimator) else controller
        )
        self._has_d_hat = self._estimator is not None and self._estimator.d_hat is not None
        self._planner = None if agent or not isinstance(controller, Predictive) else controller

    # ------------------------------------------------------------------------ advancing
    @property
    def done(self) -> bool:
        """Whether the run has ended (all its steps done, or stopped by a failure)."""
        return self.failure is not None or self.k >= self.n

    @property
    def awaiting_action(self) -> bool:
        """Whether the run waits at a control instant for :meth:`act` (no controller)."""
        return self.controller is None and not self.done and self.k == self._next_ctrl

    @property
    def time_s(self) -> float:
        """Simulated time of the current instant [s]."""
        return self.k * self.dt

    def step(self) -> None:
        """Advance one physics step (a control instant's controller call included)."""
        if not self.done:
            self._advance(self.k + 1)

    def advance(self, steps: int) -> None:
        """Advance ``steps`` physics steps.

        Fewer at the end of the run, at a failure and, without a controller, at the next
        control instant.
        """
        if not self.done:
            self._advance(min(self.n, self.k + steps))

    def run(self, until_s: float | None = None) -> None:
        """Advance to ``until_s`` [s] (rounded to physics steps; None: the end of the run).

        It stops earlier at a failure, and, without a controller, at the next control instant.
        """
        stop = self.n if until_s is None else min(self.n, int(round(until_s / self.dt)))
        if stop > self.k and not self.done:
            self._advance(stop)

    def _advance(self, stop: int) -> None:
        """Run from step ``self.k`` to ``stop`` (<= n), a failure or an agent's next instant.

        Without a controller it stops at the next control instant. Control instants and the
        commands that come due (under latency) are handled here; the physics steps between
        them, under one held command, in :meth:`_hold`.
        """
        pending = self._pending
        while self.k < stop and self.failure is None:
            k = self.k
            if k == self._next_ctrl:
                if self.controller is None:
                    break  # the agent's command for this instant comes through act()
                self._next_ctrl = k + self.period
                if not self._control(k):
                    break
            while pending and pending[0][0] <= k:
                self._ul = pending.popleft()[1]
            self._hold(min(stop, self._next_ctrl, pending[0][0] if pending else stop))

    def _fast_views(self) -> tuple[Any, ...]:
        """Return the plant's live views and the run's constants, bound once for ``_hold``."""
        plant = self.plant
        buf = plant.buffers
        volt = buf.motor_voltage if buf.motor_voltage is not None else np.zeros(2)
        i1, i2 = (int(i) for i in plant.qpos_adr)
        j3, j4 = (int(i) for i in plant.dof_adr)
        lim = self.limits
        return (
            plant,
            (buf.qpos, buf.qvel, buf.u_applied, buf.thrust, volt),
            (self.buffer.rotors, bool(plant.disturbances), self._on_step),
            tuple(self._warnings),
            (i1, i2, j3, j4),
            (lim.max_abs_x1_rad, lim.max_abs_x2_rad, lim.max_abs_rate_rad_s),
            (self.n, self._chunk),
        )

    def _hold(self, stop: int) -> None:
        """Step the plant from ``self.k`` to ``stop`` under the held command, or to a failure.

        Scalar Python on the plant's live views, inline: numpy's per-call cost on 2-vectors,
        or a method call per step, would be much of a physics step. ``self.k`` moves with each
        step, so an interrupt anywhere leaves the engine consistent (:meth:`finish` keeps the
        steps done). This is the part a batched engine hands to ``mujoco.rollout``.
        """
        plant, views, flags, warnings, adr, lims, sizes = self._views
        qpos, qvel, u_applied, thrust, volt = views
        rotors, has_dist, on_step = flags
        w0, w1, w2 = warnings
        i1, i2, j3, j4 = adr
        lim1, lim2, limv = lims
        n, chunk = sizes
        k, ul, ch = self.k, self._ul, self._ch
        uc_ext, ua_ext, th_ext = ch.uc.extend, ch.ua.extend, ch.th.extend
        vo_ext, tau_add = ch.vo.extend, ch.tau.append
        while k < stop:
            uc_ext(ul)
            if has_dist:
                tau_add(plant.external_torque())
            try:
                plant.step(ul)
            except ValueError as exc:
                self._fail(k, f"the controller returned an invalid input: {exc}", "failed")
                return
            ua_ext(u_applied.tolist())
            th_ext(thrust.tolist())
            if rotors:
                vo_ext(volt.tolist())
            if on_step is not None:
                on_step()
            if w0.number or w1.number or w2.number:
                self._fail(k, "MuJoCo reported an unstable simulation", "diverged")
                return
            k += 1
            self.k = k
            if k == n:
                return  # the final velocity is read by finish()
            qp_k = qpos.tolist()
            qv_k = qvel.tolist()
            ch.qp.extend(qp_k)
            ch.qv.extend(qv_k)
            if k - ch.start == chunk:
                self._next_chunk(ch, k, qp_k, qv_k)
                ch = self._ch
                uc_ext, ua_ext, th_ext = ch.uc.extend, ch.ua.extend, ch.th.extend
                vo_ext, tau_add = ch.vo.extend, ch.tau.append
            # Python floats: cheaper to compare than numpy scalars.
            x1, x2, x3, x4 = qp_k[i1], qp_k[i2], qv_k[j3], qv_k[j4]
            if not (abs(x1) <= lim1 and abs(x2) <= lim2 and abs(x3) <= limv and abs(x4) <= limv):
                self._runaway(k, [x1, x2, x3, x4])
                return

    def _read_state(self) -> None:
        """Keep the state at step ``self.k`` (the first step of a chunk) and check it."""
        _, views, _, _, adr, lims, _ = self._views  # bound once: this runs at every reset
        qp_k = views[0].tolist()
        qv_k = views[1].tolist()
        self._ch.qp.extend(qp_k)
        self._ch.qv.extend(qv_k)
        i1, i2, j3, j4 = adr
        lim1, lim2, limv = lims
        x1, x2, x3, x4 = x = [qp_k[i1], qp_k[i2], qv_k[j3], qv_k[j4]]
        if not (abs(x1) <= lim1 and abs(x2) <= lim2 and abs(x3) <= limv and abs(x4) <= limv):
            self._runaway(self.k, x)

    def _runaway(self, k: int, x: list[float]) -> None:
        self.failure = runaway_cause(self._t_list[k], np.array(x), self.limits)
        self.status = "diverged"

    def _next_chunk(self, ch: Chunk, k: int, qp_k: list[float], qv_k: list[float]) -> None:
        """Write the complete chunk [ch.start, k) and start the next one at step k.

        Its last acceleration needs step k's state. The name ``_ch`` is rebound in one step,
        so an interrupt leaves it on a chunk either whole or written.
        """
        self.buffer.flush(ch, k, self.j, None)
        self._ch = Chunk(k, self.j, qp_k, qv_k)
        traj, sent = self.buffer.traj, self._sent
        for i, sink in enumerate(self.sinks):
            # The send and the note of it in one statement: no line between them where an
            # interrupt would leave a range sent twice, or not at all.
            sent[i] = send(sink, traj, sent[i], k)

    # ------------------------------------------------------------------------ control instants
    def _control(self, k: int) -> bool:
        """Read the sensors, call the controller, and take its command; False on a failure."""
        controller = self.controller
        assert controller is not None
        y = self.plant.measure()
        t0 = _perf()
        try:
            u_out = controller.step(self._t_list[k], y, self._r[k])
        except Exception as exc:  # a controller bug must not lose the run so far
            self.traceback = traceback.format_exc()
            self._fail(k, f"the controller raised {exc.__class__.__name__}: {exc}", "failed")
            return False
        ct = _perf() - t0
        return self._command(k, y, u_out, ct)

    def _command(self, k: int, y: np.ndarray, u_out: Any, ct: float) -> bool:
        """Hold (or queue, under latency) the command ``u_out`` [N] of control instant k."""
        checked = as_input(u_out)
        if isinstance(checked, str):  # wrong shape or type: a controller bug too
            self._fail(k, f"the controller returned {checked}", "failed")
            return False
        fixed = self._fixed_lag
        lag = math.ceil(ct / self.dt) if fixed is None else fixed
        if lag == 0:
            self._ul = checked.tolist()
        else:
            self._pending.append((k + lag, checked.tolist()))
        ch = self._ch
        ch.y.append(y)
        ch.ct.append(ct)
        if self._n_tel:
            self._store_telemetry(ch)
        if self._estimator is not None:
            self._store_estimate(self.j)
        if self._planner is not None:
            self._store_plan(self.j)
        self.j += 1
        return True

    def _store_telemetry(self, ch: Chunk) -> None:
        assert self.controller is not None
        tel = self.controller.telemetry()
        if self._gather is not None:
            ch.tel.extend(self._gather(tel))
        else:
            ch.tel.append(tel[self._name0])

    def _store_estimate(self, j: int) -> None:
        est = self._estimator
        assert est is not None
        self.buffer.XH[j] = est.x_hat
        if self._has_d_hat:
            self.buffer.DH[j] = est.d_hat

    def _store_plan(self, j: int) -> None:
        b = self.buffer
        if not b.pred_every or j % b.pred_every:
            return
        assert self._planner is not None
        plan = self._planner.prediction()
        if plan is not None:
            i = self._n_stored
            b.PT[i] = plan.t_s
            b.PU[i] = plan.u
            b.PY[i] = plan.y
            b.COST[j] = plan.cost
            self._n_stored = i + 1

    def _fail(self, k: int, cause: str, status: str) -> None:
        self.failure = f"t = {self._t_list[k]:.3f} s: {cause}"
        self.status = status

    # ------------------------------------------------------------------------ an agent's commands
    def sense(self) -> np.ndarray:
        """Read the sensors at the control instant the run waits at (no controller).

        Returns the measurement (x1, x2, x3, x4, F1, F2) the agent acts on, read as a
        controller would read it (the same draw of the sensor noise).
        """
        if not self.awaiting_action:
            raise RuntimeError("sense() is for a run without a controller, at a control instant")
        if self._y is None:
            self._y = self.plant.measure()
            self._t_sensed = _perf()
        return self._y

    def act(self, u: Any) -> bool:
        """Give the command (u1, u2) [N] of the control instant the run waits at.

        Its compute time is the agent's, from :meth:`sense` to here. Returns False when the
        command is invalid (the run then ends as ``"failed"``).
        """
        y = self.sense()
        ct = _perf() - self._t_sensed
        self._y = None
        self._next_ctrl += self.period
        return self._command(self.k, y, u, ct)

    # ------------------------------------------------------------------------ the end
    def finish(self, *, early_status: str = "diverged", abandon: bool = False) -> Trajectory:
        """End the run where it stands; send the rest and the outcome to the sinks, close them.

        Idempotent. A run that stopped before its end without a failure (an exception, an
        interrupt, or a caller that stops early) gets ``early_status``: ``"diverged"`` with
        ``failure`` saying it was interrupted, or ``"ok"`` (the trajectory so far, cut short,
        is a complete result). Everything up to the last
        completed step is kept. ``abandon`` drops what the sinks hold instead (a sink's
        ``abandon()``, else its ``close()``): a run not worth keeping.

        Returns:
            The trajectory, truncated to the steps done.
        """
        if self._finished is not None:
            return self._finished
        traj = self._keep(early_status)
        self._finished = traj
        stop, sent = len(traj.t), self._sent
        for i, sink in enumerate(self.sinks):
            if abandon:
                getattr(sink, "abandon", sink.close)()
                continue
            if stop > sent[i]:
                sent[i] = send(sink, traj, sent[i], stop)
            sink.finish(traj.status, traj.failure)
            sink.close()
        return traj

    def _keep(self, early_status: str) -> Trajectory:
        """Write what is pending into the arrays and cut them to the steps done."""
        stop, ch, b = self.k, self._ch, self.buffer
        nv = b.nv
        # The velocity after the last kept step: the one read into the chunk at step `stop`
        # when it got that far, else the plant's (the run ended, or stopped before reading).
        qv_ahead = stop < self.n and (stop - ch.start + 1) * nv <= len(ch.qv)
        b.flush(ch, stop, self.j, None if qv_ahead else self.plant.buffers.qvel.tolist())
        traj = b.traj
        if b.n_pred and self._n_stored < b.n_pred:  # plans never made (None, or ended early)
            traj.prediction_t = b.PT[: self._n_stored]
            traj.prediction_u = b.PU[: self._n_stored]
            traj.prediction_y = b.PY[: self._n_stored]
        if self.failure is not None or stop < self.n:
            traj = traj.truncated(stop)
            if self.failure is None and early_status != "ok":
                self.status = early_status
                self.failure = f"t = {stop * self.dt:.3f} s: the run was interrupted"
            traj.status, traj.failure = self.status, self.failure
            if self.traceback is not None:
                traj.meta["traceback"] = self.traceback
        return traj


def run_facts(plant: Plant, controller: Controller | None) -> dict[str, Any]:
    """Return what the metrics must judge the run against, stored in the trajectory's meta.

    ``input_limits``: the plant's own input range ((u1_low, u2_low), (u1_high, u2_high)) [N or
    V], so that saturation is counted against ±2.5 V on the rig, not the paper's ±15 N;
    ``input_unit``: the unit of u, ``"V"`` or ``"N"`` (:attr:`Plant.input_unit`), which the
    metrics' units, the figures' labels and their limit lines follow.
    ``controller_update_period_s``: the controller's own update period [s] when it updates
    slower than the loop calls it (it holds its input in between), so that its deadline is
    that period, not the loop's.
    """
    facts: dict[str, Any] = {
        "input_limits": [[float(v) for v in plant.ctrl_low], [float(v) for v in plant.ctrl_high]],
        "input_unit": plant.input_unit,
    }
    period = getattr(controller, "update_period_s", None)
    if period is not None:
        facts["controller_update_period_s"] = float(period)
    return facts

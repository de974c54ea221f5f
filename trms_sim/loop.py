"""`run_closed_loop`: the one closed-loop function, and the only caller of a recorder.

Per physics step k (time t_k = k·dt): when k is a control instant, the controller reads the
sensors (they describe the state at t_k) and returns u, which is then held (zero-order hold)
until the next control instant; the plant advances one step under the held u. The CLI, the
Python API and the sweeps all run through this function.
"""

from __future__ import annotations

import math
import operator
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import numpy as np

from trms_sim.controller import Controller, Predictive, StateEstimator, TelemetryField
from trms_sim.plant import Plant
from trms_sim.trajectory import Trajectory

__all__ = ["DivergenceLimits", "RecorderLike", "run_closed_loop"]

References = Callable[[np.ndarray], np.ndarray]
"""A function of the times t [s], shape (n,), returning (r1, r2) [rad], shape (n, 2)."""


@dataclass(frozen=True)
class DivergenceLimits:
    """When a run counts as diverged: a runaway angle or rate (a non-finite state always does).

    Attributes:
        max_abs_x1_rad: |x1| above this [rad].
        max_abs_x2_rad: |x2| above this [rad].
        max_abs_rate_rad_s: |x3| or |x4| above this [rad/s].
    """

    max_abs_x1_rad: float = 4 * math.pi
    max_abs_x2_rad: float = math.pi / 2
    max_abs_rate_rad_s: float = 100.0


class RecorderLike(Protocol):
    """What the loop needs from a recorder (see :class:`trms_sim.recording.Recorder`)."""

    def start(  # noqa: D102
        self, traj: Trajectory, model: mujoco.MjModel | None = None
    ) -> None: ...
    def log(self, traj: Trajectory, start: int, stop: int) -> None: ...  # noqa: D102
    def finish(self, status: str, failure: str | None) -> None: ...  # noqa: D102
    def close(self) -> None: ...  # noqa: D102


_BAD_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    references: References,
    duration_s: float,
    *,
    control_period_steps: int = 1,
    x0: np.ndarray | None = None,
    seed: int | None = None,
    limits: DivergenceLimits | None = None,
    recorder: RecorderLike | None = None,
    chunk_s: float = 0.5,
    progress: Callable[[int, int], None] | None = None,
    meta: dict[str, Any] | None = None,
    latency: str | float = "none",
    prediction_rate_hz: float = 0.0,
) -> Trajectory:
    """Run plant and controller in closed loop for ``duration_s`` and return the trajectory.

    Args:
        plant: the plant; it is reset to ``x0`` (rest if None) with the noise ``seed``.
        controller: it is reset with the first measurement.
        references: (r1, r2) [rad] as a function of time, evaluated once on the whole grid.
        duration_s: simulated time [s]; the run has round(duration_s / dt) physics steps.
        control_period_steps: the controller runs every this many physics steps (>= 1).
        x0: initial state (x1, x2, x3, x4) [rad, rad/s].
        seed: measurement-noise seed for the plant reset.
        limits: divergence limits.
        recorder: receives the trajectory in chunks as the run goes, and at the end.
        chunk_s: simulated time between recorder sends and progress calls [s].
        progress: called as progress(steps_done, steps_total).
        meta: provenance stored in the trajectory and the recording.
        latency: ``"none"`` (a command acts at its control instant), ``"measured"`` (it acts
            after the controller's measured compute time rounded up to physics steps; not
            deterministic) or a time [s] (rounded up to physics steps). Until it acts, the
            previous command holds.
        prediction_rate_hz: how often the plan of a :class:`~trms_sim.controller.Predictive`
            controller is stored [Hz] (at least this rate, on control instants; 0, the
            default here, stores none; experiments pass ``recording.prediction_rate_hz``).
            Its cost is stored at every control instant whose plan is read.

    Returns:
        The trajectory. A run that diverges, or whose controller raises, stops there with
        ``status == "diverged"`` and ``failure`` naming the time and the cause; everything up
        to that point is kept (and recorded).
    """
    if control_period_steps < 1 or int(control_period_steps) != control_period_steps:
        raise ValueError(
            f"control_period_steps must be a whole number >= 1, got {control_period_steps}"
        )
    limits = limits or DivergenceLimits()
    dt = plant.timestep
    n = int(round(duration_s / dt))
    if n < 1:
        raise ValueError(f"duration_s = {duration_s} is shorter than one physics step ({dt} s)")
    period = int(control_period_steps)
    m = (n + period - 1) // period
    measured = latency == "measured"
    if not measured and latency != "none":
        if isinstance(latency, str) or not (math.isfinite(latency) and latency >= 0):
            raise ValueError(
                f"latency must be 'none', 'measured' or a time >= 0 [s], got {latency!r}"
            )
    fixed_lag = 0 if measured or latency == "none" else math.ceil(float(latency) / dt - 1e-9)
    pending: deque[tuple[int, list[float]]] = deque()  # (step it acts at, command)
    t = np.arange(n) * dt
    r = np.asarray(references(t), dtype=float)
    if r.shape != (n, 2) or not np.all(np.isfinite(r)):
        raise ValueError("references must return finite values of shape (n, 2)")

    if not (math.isfinite(prediction_rate_hz) and prediction_rate_hz >= 0):
        raise ValueError(f"prediction_rate_hz must be >= 0 [Hz], got {prediction_rate_hz!r}")

    plant.reset(x0=x0, seed=seed)
    y = plant.measure()
    controller.reset(y)
    # The contract, read once: the declared telemetry, and which protocols the controller has.
    fields: tuple[TelemetryField, ...] = tuple(getattr(controller, "telemetry_fields", ()))
    if not fields:
        # A duck-typed controller (not a Controller subclass) declares nothing: its keys, unit
        # unknown, so that what it reports is still kept.
        fields = tuple(TelemetryField(k, "", "(undeclared)") for k in controller.telemetry())
    tel_names = [f.name for f in fields]
    estimator = controller if isinstance(controller, StateEstimator) else None
    has_d_hat = estimator is not None and estimator.d_hat is not None
    planner = controller if isinstance(controller, Predictive) else None
    control_period_s = period * dt
    if planner is not None and prediction_rate_hz > 0:
        # Every `pred_every`-th controller call: at least the requested rate.
        pred_every = max(1, int(math.floor(1.0 / (prediction_rate_hz * control_period_s) + 1e-9)))
        horizon = int(planner.horizon_steps)
        n_pred = (m + pred_every - 1) // pred_every
    else:
        pred_every, horizon, n_pred = 0, 0, 0
    buf = plant.buffers
    rotors = buf.rotor_speed_index is not None
    # Preallocated columns, filled in place; the unused ones are empty and never touched.
    XH = np.full((m if estimator is not None else 0, 4), np.nan)
    DH = np.full((m if has_d_hat else 0, 2), np.nan)
    COST = np.full(m if planner is not None else 0, np.nan)
    PT = np.full(n_pred, np.nan)
    PU = np.full((n_pred, horizon, 2), np.nan)
    PY = np.full((n_pred, horizon, 2), np.nan)
    n_rig = n if rotors else 0
    OMEGA, ANGLE, VOLT = (np.full((n_rig, 2), np.nan) for _ in range(3))
    traj = Trajectory(
        t=t,
        x=np.full((n, 4), np.nan),
        r=r,
        u_cmd=np.full((n, 2), np.nan),
        u_applied=np.full((n, 2), np.nan),
        thrust=np.full((n, 2), np.nan),
        d_true=np.full((n, 2), np.nan),
        tau_ext=np.zeros((n, 2)),
        ctrl_index=np.arange(m) * period,
        y=np.full((m, 6), np.nan),
        compute_time_s=np.full(m, np.nan),
        telemetry={k: np.full(m, np.nan) for k in tel_names},
        dt=dt,
        control_period_s=control_period_s,
        meta=dict(meta or {}),
        telemetry_fields=fields,
        x_hat=XH if estimator is not None else None,
        d_hat=DH if has_d_hat else None,
        cost=COST if planner is not None else None,
        rotor_speed=OMEGA if rotors else None,
        rotor_angle=ANGLE if rotors else None,
        motor_voltage=VOLT if rotors else None,
        prediction_t=PT if n_pred else None,
        prediction_u=PU if n_pred else None,
        prediction_y=PY if n_pred else None,
        prediction_Ts=float(control_period_s) if n_pred else None,
    )
    chunk = max(1, int(round(chunk_s / dt)))
    if recorder is not None:
        recorder.start(traj, plant.model)

    # Per step the loop extends flat lists of Python floats (a list extend costs a fraction of
    # a numpy row assignment, and keeps nothing the garbage collector tracks; see _Chunk) and
    # turns each chunk into the trajectory's arrays in a few vectorised calls: the state as
    # MuJoCo's whole qpos and qvel (x, and on the rig the rotor angles and speeds, are columns
    # of them), and the hinges' acceleration as integrated, (v_{k+1} − v_k)/h, from
    # consecutive velocities. Every float is copied, never
    # recomputed differently, so the arrays hold what per-step assignment would (bit for bit).
    d = plant.data
    qpos_adr, dof_adr = plant.qpos_adr, plant.dof_adr
    n_stored = 0  # predictions stored
    w_idx, a_idx = buf.rotor_speed_index, buf.rotor_angle_index
    volt = buf.motor_voltage if buf.motor_voltage is not None else np.zeros(2)
    X, U_cmd, U_app, TH, D, TAU, Y, CT = (
        traj.x,
        traj.u_cmd,
        traj.u_applied,
        traj.thrust,
        traj.d_true,
        traj.tau_ext,
        traj.y,
        traj.compute_time_s,
    )
    warnings = [d.warning[w] for w in _BAD_WARNINGS]
    u_applied, thrust = buf.u_applied, buf.thrust
    qpos, qvel = buf.qpos, buf.qvel
    nq, nv = len(qpos), len(qvel)
    i1, i2 = (int(i) for i in qpos_adr)
    j3, j4 = (int(i) for i in dof_adr)
    has_dist = bool(plant.disturbances)
    lim1, lim2, limv = limits.max_abs_x1_rad, limits.max_abs_x2_rad, limits.max_abs_rate_rad_s
    perf = time.perf_counter
    t_list = t.tolist()  # Python floats for the controller's t and the failure messages
    n_tel = len(tel_names)
    # One C call per control instant gathers the telemetry in its declared order.
    gather = operator.itemgetter(*tel_names) if n_tel > 1 else None
    name0 = tel_names[0] if n_tel == 1 else ""

    def flush(ch: _Chunk, upto: int, j_upto: int, v_next: list[float] | None) -> None:
        """Write steps [ch.start, upto) and control instants [ch.j_start, j_upto) of ``ch``.

        It only writes into the arrays, so running it again on the same chunk (after an
        interrupt inside it) writes the same values again.
        """
        c = upto - ch.start
        if c > 0:
            rows = slice(ch.start, upto)
            qp = np.array(ch.qp[: c * nq]).reshape(c, nq)
            v_ahead = ch.qv[c * nv : (c + 1) * nv] if v_next is None else v_next
            qv = np.array(ch.qv[: c * nv] + v_ahead).reshape(c + 1, nv)
            X[rows, :2] = qp[:, qpos_adr]
            X[rows, 2:] = qv[:c, dof_adr]
            U_cmd[rows] = np.reshape(ch.uc[: 2 * c], (c, 2))
            U_app[rows] = np.reshape(ch.ua[: 2 * c], (c, 2))
            TH[rows] = np.reshape(ch.th[: 2 * c], (c, 2))
            qacc = (qv[1:, dof_adr] - qv[:-1, dof_adr]) / dt
            if has_dist:
                TAU[rows] = ch.tau[:c]
            if rotors:
                OMEGA[rows] = qv[:c, w_idx]
                ANGLE[rows] = qp[:, a_idx]
                VOLT[rows] = np.reshape(ch.vo[: 2 * c], (c, 2))
            D[rows] = plant.disturbance_from(qacc, X[rows], U_app[rows])
        cj = j_upto - ch.j_start
        if cj > 0:
            ctrl_rows = slice(ch.j_start, j_upto)
            Y[ctrl_rows] = ch.y[:cj]
            CT[ctrl_rows] = ch.ct[:cj]
            if n_tel:
                values = np.reshape(ch.tel[: cj * n_tel], (cj, n_tel))
                for i, name in enumerate(tel_names):
                    traj.telemetry[name][ctrl_rows] = values[:, i]
                if planner is not None and "cost" in traj.telemetry:
                    # A controller that declares its cost as telemetry reports it at every call.
                    COST[ctrl_rows] = traj.telemetry["cost"][ctrl_rows]

    # The rows of the current chunk; per step the loop extends its flat lists through these
    # bound methods, which are rebound when a new chunk replaces it.
    ch = _Chunk(0, 0)
    qp_ext, qv_ext, uc_ext, ua_ext, th_ext, vo_ext, tau_add = ch.step_appends()
    y_add, ct_add, tel_ext = ch.ctrl_appends()
    ul = [0.0, 0.0]  # the held command (u1, u2) [N], as Python floats
    failure: str | None = None
    sent = 0  # physics steps handed to the recorder
    next_ctrl = 0  # the next control instant, in physics steps
    k = 0
    j = 0
    try:
        for k in range(n):
            qp_k = qpos.tolist()
            qv_k = qvel.tolist()
            qp_ext(qp_k)
            qv_ext(qv_k)
            if k - ch.start == chunk:
                # The chunk [ch.start, k) is complete (its last acceleration needs this
                # state). The next chunk starts with step k's state; the name `ch` is rebound
                # in one step, so an interrupt leaves it on a chunk either whole or written.
                flush(ch, k, j, None)
                ch = _Chunk(k, j, qp_k, qv_k)
                qp_ext, qv_ext, uc_ext, ua_ext, th_ext, vo_ext, tau_add = ch.step_appends()
                y_add, ct_add, tel_ext = ch.ctrl_appends()
                if recorder is not None:
                    recorder.log(traj, sent, k)
                    sent = k
                if progress is not None:
                    progress(k, n)
            x1 = qp_k[i1]  # Python floats: cheaper to compare than numpy scalars
            x2 = qp_k[i2]
            x3 = qv_k[j3]
            x4 = qv_k[j4]
            if not (abs(x1) <= lim1 and abs(x2) <= lim2 and abs(x3) <= limv and abs(x4) <= limv):
                failure = runaway_cause(t_list[k], np.array([x1, x2, x3, x4]), limits)
                break
            if k == next_ctrl:
                next_ctrl += period
                y = plant.measure()
                t0 = perf()
                try:
                    u_out = controller.step(t_list[k], y, r[k])
                except Exception as exc:  # a controller bug must not lose the run so far
                    failure = (
                        f"t = {t_list[k]:.3f} s: the controller raised "
                        f"{exc.__class__.__name__}: {exc}"
                    )
                    break
                ct = perf() - t0
                checked = _as_input(u_out)
                if isinstance(checked, str):  # wrong shape or type: a controller bug too
                    failure = f"t = {t_list[k]:.3f} s: the controller returned {checked}"
                    break
                lag = math.ceil(ct / dt) if measured else fixed_lag
                if lag == 0:
                    ul = checked.tolist()
                else:
                    pending.append((k + lag, checked.tolist()))
                y_add(y)
                ct_add(ct)
                if n_tel:
                    tel = controller.telemetry()
                    if gather is not None:
                        tel_ext(gather(tel))
                    else:
                        tel_ext((tel[name0],))
                if estimator is not None:
                    XH[j] = estimator.x_hat
                    if has_d_hat:
                        DH[j] = estimator.d_hat
                if planner is not None and pred_every and j % pred_every == 0:
                    plan = planner.prediction()
                    if plan is not None:
                        PT[n_stored] = plan.t_s
                        PU[n_stored] = plan.u
                        PY[n_stored] = plan.y
                        COST[j] = plan.cost
                        n_stored += 1
                j += 1
            while pending and pending[0][0] <= k:
                ul = pending.popleft()[1]
            uc_ext(ul)
            if has_dist:
                tau_add(plant.external_torque())
            try:
                plant.step(ul)
            except ValueError as exc:
                failure = f"t = {t_list[k]:.3f} s: the controller returned an invalid input: {exc}"
                break
            ua_ext(u_applied.tolist())
            th_ext(thrust.tolist())
            if rotors:
                vo_ext(volt.tolist())
            if warnings[0].number or warnings[1].number or warnings[2].number:
                failure = f"t = {t_list[k]:.3f} s: MuJoCo reported an unstable simulation"
                break
        else:
            k = n
    finally:
        # Whatever happened, keep (and record) everything up to the last completed step. A
        # run that ended normally has the final velocity still to read; one that stopped at
        # step k read the state at k at the top of that iteration.
        stop = k
        # The velocity after the last kept step: read now when the run ended normally, else
        # the one read at the top of step `stop` (when it got that far; before that read
        # nothing had moved the state).
        qv_ahead = (stop - ch.start + 1) * nv <= len(ch.qv)
        flush(ch, stop, j, None if stop < n and qv_ahead else qvel.tolist())
        if n_pred and n_stored < n_pred:  # plans never made (None, or the run ended early)
            traj.prediction_t = PT[:n_stored]
            traj.prediction_u = PU[:n_stored]
            traj.prediction_y = PY[:n_stored]
        if failure is not None or stop < n:
            traj = traj.truncated(stop)
            traj.status = "diverged"
            traj.failure = failure or f"t = {stop * dt:.3f} s: the run was interrupted"
        if recorder is not None:
            if stop > sent:
                recorder.log(traj, sent, stop)
            recorder.finish(traj.status, traj.failure)
            recorder.close()
    if progress is not None:
        progress(n, n)
    return traj


class _Chunk:
    """The loop's per-step values (flat Python lists) until they are written into the arrays.

    They run from physics step ``start`` and control instant ``j_start`` on. Flat lists of
    floats, extended per step: a list kept per step would be a new container for the cyclic
    garbage collector, whose collections (milliseconds on this process's heap) would then
    land inside the controller's timed calls.
    """

    __slots__ = ("start", "j_start", "qp", "qv", "uc", "ua", "th", "vo", "tau", "y", "ct", "tel")

    def __init__(
        self,
        start: int,
        j_start: int,
        qp0: list[float] | None = None,
        qv0: list[float] | None = None,
    ) -> None:
        self.start, self.j_start = start, j_start
        self.qp: list[float] = [] if qp0 is None else list(qp0)  # MuJoCo's qpos, nq per step
        self.qv: list[float] = [] if qv0 is None else list(qv0)  # qvel, nv per step (one ahead)
        self.uc: list[float] = []  # u_cmd, 2 per step
        self.ua: list[float] = []  # u_applied
        self.th: list[float] = []  # thrust
        self.vo: list[float] = []  # motor voltage (rig)
        self.tau: list[np.ndarray] = []  # external torque, an array per step
        self.y: list[np.ndarray] = []  # per control instant: the measurement
        self.ct: list[float] = []  # compute time [s]
        self.tel: list[float] = []  # telemetry values in declared order, n_tel per instant

    def step_appends(self) -> tuple[Callable[[Any], None], ...]:
        """Return the ``extend`` methods of the per-step lists (``append`` for ``tau``)."""
        return (
            self.qp.extend,
            self.qv.extend,
            self.uc.extend,
            self.ua.extend,
            self.th.extend,
            self.vo.extend,
            self.tau.append,
        )

    def ctrl_appends(self) -> tuple[Callable[[Any], None], ...]:
        """Return the ``append`` methods of ``y`` and ``ct`` and ``tel.extend``."""
        return self.y.append, self.ct.append, self.tel.extend


def _as_input(u: Any) -> np.ndarray | str:
    """Return u as a float array of shape (2,), or a sentence saying why it is not one.

    Checked once per controller call, so a wrong return ends the run as diverged with its
    cause instead of a traceback from the assignment into the input column.
    """
    if type(u) is np.ndarray and u.shape == (2,) and u.dtype == np.float64:
        return u  # the common case, without a copy
    try:
        arr = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError):
        text = repr(u)
        text = text if len(text) <= 60 else text[:57] + "..."
        return f"u = {text} ({type(u).__name__}), expected 2 numbers (u1, u2) [N]"
    if arr.shape != (2,):
        return f"u of shape {arr.shape}, expected (2,)"
    return arr


def runaway_cause(t: float, x: np.ndarray, lim: DivergenceLimits) -> str:
    """Return why state ``x`` [rad, rad/s] at time ``t`` [s] ends a run under ``lim``, or "".

    The one divergence rule, shared by the loop and the Gymnasium env: a non-finite state, or
    an angle or rate beyond its limit.
    """
    if not np.all(np.isfinite(x)):
        return f"t = {t:.3f} s: the state is not finite ({x.tolist()})"
    checks = [
        ("|x1|", abs(x[0]), lim.max_abs_x1_rad, "rad"),
        ("|x2|", abs(x[1]), lim.max_abs_x2_rad, "rad"),
        ("|x3|", abs(x[2]), lim.max_abs_rate_rad_s, "rad/s"),
        ("|x4|", abs(x[3]), lim.max_abs_rate_rad_s, "rad/s"),
    ]
    for name, value, limit, unit in checks:
        if value > limit:
            return f"t = {t:.3f} s: runaway, {name} = {value:.3g} {unit} exceeds {limit:.3g} {unit}"
    return f"t = {t:.3f} s: the state left its limits"

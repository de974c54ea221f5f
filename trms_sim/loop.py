"""`run_closed_loop`: the one closed-loop function, and the only caller of a recorder.

Per physics step k (time t_k = k·dt): when k is a control instant, the controller reads the
sensors (they describe the state at t_k) and returns u, which is then held (zero-order hold)
until the next control instant; the plant advances one step under the held u. The CLI, the
Python API and the sweeps all run through this function.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import numpy as np

from controllers.base import Controller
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

    def start(self, meta: dict[str, Any], telemetry_names: list[str]) -> None: ...  # noqa: D102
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
    t = np.arange(n) * dt
    r = np.asarray(references(t), dtype=float)
    if r.shape != (n, 2) or not np.all(np.isfinite(r)):
        raise ValueError("references must return finite values of shape (n, 2)")

    plant.reset(x0=x0, seed=seed)
    y = plant.measure()
    controller.reset(y)
    tel_names = list(controller.telemetry())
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
        control_period_s=period * dt,
        meta=dict(meta or {}),
    )
    tel_block = np.full((m, len(tel_names)), np.nan)
    chunk = max(1, int(round(chunk_s / dt)))
    if recorder is not None:
        recorder.start(traj.meta, tel_names)

    # Local names: attribute look-ups dominate a 1 kHz Python loop.
    d = plant.data
    qpos_adr, dof_adr = plant._qsl, plant._dsl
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
    # The plant's internal buffers, read in place; d_true is computed per chunk, vectorised.
    u_applied, qacc_last, actuator_force = plant._u_applied, plant._qacc_start, d.actuator_force
    qpos, qvel = d.qpos, d.qvel
    QACC = np.full((n, 2), np.nan)
    has_dist = bool(plant.disturbances)
    lim1, lim2, limv = limits.max_abs_x1_rad, limits.max_abs_x2_rad, limits.max_abs_rate_rad_s
    perf = time.perf_counter
    u = np.zeros(2)
    failure: str | None = None
    sent = 0  # physics steps handed to the recorder
    done = 0  # physics steps whose d_true is computed
    k = 0
    j = 0
    try:
        for k in range(n):
            xk = X[k]
            xk[:2] = qpos[qpos_adr]
            xk[2:] = qvel[dof_adr]
            x1, x2, x3, x4 = xk.tolist()  # Python floats: cheaper to compare than numpy scalars
            if not (abs(x1) <= lim1 and abs(x2) <= lim2 and abs(x3) <= limv and abs(x4) <= limv):
                failure = _runaway_cause(t[k], xk, limits)
                break
            if k % period == 0:
                y = plant.measure()
                t0 = perf()
                try:
                    u = controller.step(t[k], y, r[k])
                except Exception as exc:  # a controller bug must not lose the run so far
                    failure = (
                        f"t = {t[k]:.3f} s: the controller raised {exc.__class__.__name__}: {exc}"
                    )
                    break
                CT[j] = perf() - t0
                Y[j] = y
                tel = controller.telemetry()
                tel_block[j] = [tel[name] for name in tel_names]
                j += 1
            U_cmd[k] = u
            if has_dist:
                TAU[k] = plant.external_torque()
            try:
                plant.step(u)
            except ValueError as exc:
                failure = f"t = {t[k]:.3f} s: the controller returned an invalid input: {exc}"
                break
            U_app[k] = u_applied
            QACC[k] = qacc_last
            TH[k] = actuator_force
            if warnings[0].number or warnings[1].number or warnings[2].number:
                failure = f"t = {t[k]:.3f} s: MuJoCo reported an unstable simulation"
                break
            if (k + 1) % chunk == 0:
                _flush(traj, tel_block, tel_names, j)
                D[done : k + 1] = plant.disturbance_from(
                    QACC[done : k + 1], X[done : k + 1], U_app[done : k + 1]
                )
                done = k + 1
                if recorder is not None:
                    recorder.log(traj, sent, k + 1)
                    sent = k + 1
                if progress is not None:
                    progress(k + 1, n)
        else:
            k = n
    finally:
        # Whatever happened, keep (and record) everything up to the last completed step.
        stop = k
        _flush(traj, tel_block, tel_names, j)
        D[done:stop] = plant.disturbance_from(QACC[done:stop], X[done:stop], U_app[done:stop])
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


def _flush(traj: Trajectory, block: np.ndarray, names: list[str], j: int) -> None:
    for i, name in enumerate(names):
        traj.telemetry[name][:j] = block[:j, i]


def _runaway_cause(t: float, x: np.ndarray, lim: DivergenceLimits) -> str:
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

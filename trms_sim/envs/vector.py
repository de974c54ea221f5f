"""`TRMSVectorEnv`: K copies of :class:`~trms_sim.envs.TRMSEnv` stepped in lockstep natively.

``gymnasium.make_vec("trms_sim/TRMS-v0", num_envs=K)`` (the registered
``vector_entry_point``; ``vectorization_mode="sync"`` still gives Gymnasium's
``SyncVectorEnv`` of K single envs). One :meth:`TRMSVectorEnv.step` advances the K plants one
control period each through one ``mujoco.rollout`` call on a persistent thread pool
(:class:`~trms_sim.batch.LockstepPool`, one ``MjData`` per thread, the K states kept in one
array), and computes the rewards, divergence checks, constraint report and observations of
all K as arrays. Only what is per copy by nature stays in Python per copy: a reset (the
copy's run seed, its random references and gusts, its plant reset), the sensor noise draw of
a noisy config, a disturbed config's check of its window of sampled torques (a new block
every 4096 physics steps) and the message of a copy that terminates.

Copy i gives what a ``TRMSEnv`` of the same arguments gives with the same seeds and actions,
bit for bit: observations, rewards, terminations, truncations (``max_episode_steps`` as
Gymnasium's ``TimeLimit``) and ``info`` (the keys of ``TRMSEnv.step`` and ``reset``, batched
with ``_key`` masks as Gymnasium's vector envs batch them). It autoresets in Gymnasium's
default ``next-step`` mode (``metadata["autoreset_mode"]``): the step after a copy's episode
ended resets that copy (reward 0, no termination). ``reset(seed=s)`` seeds copy i with
``s + i``; an unseeded reset draws each copy's run seed from its own ``np_random``
(OS entropy when never seeded): the copies differ. ``options={"reset_mask": mask}`` resets
only the copies ``mask`` selects.

Not supported: rendering, and plants the batch cannot step (the rig: its motors run in
Python per step; :func:`~trms_sim.batch.check_batchable` says why).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from trms_sim.batch import LockstepPool, check_batchable
from trms_sim.engine import runaway_cause
from trms_sim.envs.trms_env import DEFAULT_CONFIG, TRMSEnv
from trms_sim.lockstep import STATE_SPEC, LockstepLayout, rollout_steps
from trms_sim.plant import Plant

__all__ = ["TRMSVectorEnv"]

_BLOCK = Plant.TORQUE_BLOCK_STEPS


class TRMSVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """K TRMS envs of one config, stepped in lockstep on the batched engine (module doc).

    Args:
        num_envs: K, the copies.
        config, overrides, base_dir: as :class:`~trms_sim.envs.TRMSEnv` takes them.
        max_episode_steps: env steps after which a copy is truncated (Gymnasium's
            ``TimeLimit``); None: only the config's ``run.duration_s`` truncates.
        autoreset_mode: ``"NextStep"`` (:class:`gymnasium.vector.AutoresetMode`), the only
            mode supported.
        nthread: the rollout pool's threads; the machine's cores by default.
        **env_kwargs: the other keywords of :class:`~trms_sim.envs.TRMSEnv` (control period,
            reward weights, dtype).

    Attributes:
        members: the K :class:`~trms_sim.envs.TRMSEnv` that hold each copy's plant, seed
            and references; they are reset here, never stepped.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        config: str | Path = DEFAULT_CONFIG,
        *,
        overrides: Sequence[str] = (),
        base_dir: str | Path | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        nthread: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if AutoresetMode(autoreset_mode) is not AutoresetMode.NEXT_STEP:
            raise ValueError(f"autoreset_mode {autoreset_mode!r}: only 'NextStep' is supported")
        if env_kwargs.get("render_mode") is not None:
            raise ValueError("TRMSVectorEnv does not render; use TRMSEnv for frames")
        first = TRMSEnv(config, overrides=overrides, base_dir=base_dir, **env_kwargs)
        self.members = [first] + [
            TRMSEnv(first.experiment, base_dir=first.base_dir, **env_kwargs)
            for _ in range(int(num_envs) - 1)
        ]
        check_batchable([m.plant for m in self.members])
        self.num_envs = K = len(self.members)
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(first.observation_space, K)
        self.action_space = batch_space(first.action_space, K)
        self.metadata = {**self.metadata, "render_fps": first.metadata["render_fps"]}
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.period, self.n, self.dt = first.control_period_steps, first.n_steps, first.dt
        self.pool = LockstepPool(first.plant.model, nthread)
        self._models = [m.plant.model for m in self.members]
        self._layout = LockstepLayout.of(first.plant)
        self._allocate()

    def _allocate(self) -> None:
        """Allocate the K copies' arrays and read the task's constants once."""
        K, P, L, first = self.num_envs, self.period, self._layout, self.members[0]
        self.STATE = np.zeros((K, L.ns))  # each copy's full physics state now
        self._S = np.empty((K, P, L.ns))  # the rollout's states and sensors of a period
        self._D = np.empty((K, P, L.nsd))
        self._CTRL = np.zeros((K, P, L.nu + L.nv))
        self.REF = np.stack([m.references for m in self.members])  # (K, n + 1, 2) [rad]
        self.k = np.zeros(K, dtype=np.int64)  # physics steps done
        self._elapsed = np.zeros(K, dtype=np.int64)  # env steps done (TimeLimit's count)
        self._thrust = np.zeros((K, 2))  # the thrust sensors' truth of the last step [N]
        self._u_prev = np.zeros((K, 2))  # the last clipped action (the copy starts at rest)
        self._u_app = np.zeros((K, 2))  # the input applied over the last physics step
        self._y = np.zeros((K, 6))  # the measurement the observation holds
        self._fail0: list[str | None] = [None] * K  # a copy that starts beyond its limits
        self._fail0_mask = np.zeros(K, dtype=bool)
        self._autoreset = np.zeros(K, dtype=bool)
        self._started = False
        self._ar_k, self._ar_p = np.arange(K), np.arange(P)
        self._lo = first.plant.ctrl_low.astype(float)
        self._hi = first.plant.ctrl_high.astype(float)
        lim = first.limits
        self._lim = np.array(
            [lim.max_abs_x1_rad, lim.max_abs_x2_rad, lim.max_abs_rate_rad_s, lim.max_abs_rate_rad_s]
        )
        self._noisy = [i for i, m in enumerate(self.members) if m.plant.corrupts]
        self._disturbed = [i for i, m in enumerate(self.members) if m.plant.disturbances]
        if self._disturbed and P > _BLOCK:
            raise ValueError(f"a control period over {_BLOCK} physics steps with disturbances")
        # Per copy a window of its sampled torques [N·m] (none without disturbances).
        self._TQ = np.zeros((K, 2 * _BLOCK if self._disturbed else 0, L.nv))
        self._w0 = np.zeros(K, dtype=np.int64)  # the window's first physics step
        self._wn = np.zeros(K, dtype=np.int64)  # its rows filled
        self._next_block = np.zeros(K, dtype=np.int64)  # the next block's first step

    # ------------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the copies (all, or ``options["reset_mask"]``'s); return (obs, info).

        Args:
            seed: None (each copy draws its run seed), an int s (copy i gets s + i) or one
                seed per copy.
            options: ``{"x0": (x1, x2, x3, x4)}`` for every copy reset [rad, rad/s];
                ``{"reset_mask": bool array (K,)}`` resets only the copies it selects.
        """
        K = self.num_envs
        if isinstance(seed, np.integer):  # a seed drawn with numpy (rng.integers) is one int
            seed = int(seed)
        super().reset(seed=seed if isinstance(seed, int) else None)
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + i for i in range(K)]
        else:
            seeds = list(seed)
            if len(seeds) != K:
                raise ValueError(f"{len(seeds)} seeds for {K} copies")
        opts = dict(options or {})
        mask = np.asarray(opts.pop("reset_mask", np.ones(K, dtype=bool)))
        if mask.shape != (K,) or mask.dtype != np.bool_ or not mask.any():
            raise ValueError(f"options['reset_mask'] must be a bool array ({K},), not all False")
        x0 = opts.get("x0")
        idx = np.flatnonzero(mask)
        info = _reset_info(K)
        for i in idx.tolist():
            self._reset_copy(i, seeds[i], x0, info)
        self._autoreset[idx] = False
        self._started = True
        return self._observe(), _masked(info, idx)

    def _reset_copy(self, i: int, seed: int | None, x0: Any, info: dict[str, Any]) -> None:
        """Start copy i's episode as ``TRMSEnv.reset`` starts it, writing its reset info."""
        m = self.members[i]
        run_seed = m._run_seed(seed)
        m._reseed(run_seed)
        plant = m.plant
        plant.reset(x0=m.x0 if x0 is None else x0, seed=m._measurement_seed())
        y_reset = plant.measure()  # the read the engine hands a controller's reset
        mujoco.mj_getState(plant.model, plant.data, self.STATE[i], STATE_SPEC)
        x = self.STATE[i, self._layout.cx]
        # The engine checks the state it starts from.
        ok = bool(np.all(np.abs(x) <= self._lim))
        self._fail0[i] = None if ok else runaway_cause(0.0, x, m.limits)
        self._fail0_mask[i] = not ok
        self._y[i] = plant.measure()
        self._thrust[i] = plant.data.sensordata[self._layout.c_thrust]
        if m._seeded:
            self.REF[i] = m.references
        self.k[i] = 0
        self._elapsed[i] = 0
        self._u_prev[i] = 0.0
        self._u_app[i] = 0.0
        if plant.disturbances:
            self._wn[i] = self._w0[i] = self._next_block[i] = 0
        info["t"][i] = 0.0
        info["x"][i] = x
        info["seed"][i] = run_seed
        info["y_reset"][i] = y_reset

    # ------------------------------------------------------------------------ step
    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold each copy's action (u1, u2) [N] for one control period; return the 5-tuple.

        Copies whose episode ended at the last step are reset instead (next-step autoreset).

        Raises:
            ValueError: ``actions`` is not (K, 2) finite numbers.
            RuntimeError: a step before the first reset.
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        K = self.num_envs
        u = np.asarray(actions, dtype=np.float64)
        if u.shape != (K, 2) or not np.all(np.isfinite(u)):
            raise ValueError(f"actions must be ({K}, 2) finite thrusts (u1, u2) [N], got {u!r}")
        again = np.flatnonzero(self._autoreset)
        go = np.flatnonzero(~self._autoreset)
        info: dict[str, Any] = {}
        rewards = np.zeros(K)
        terminated = np.zeros(K, dtype=bool)
        truncated = np.zeros(K, dtype=bool)
        if go.size:
            self._advance(u, go, rewards, terminated, truncated, info)
        if again.size:
            rinfo = _reset_info(K)
            for i in again.tolist():
                self._reset_copy(i, None, None, rinfo)
            _merge(info, _masked(rinfo, again))
        self._autoreset = terminated | truncated
        return self._observe(), rewards, terminated, truncated, info

    def _advance(
        self,
        u: np.ndarray,
        go: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        info: dict[str, Any],
    ) -> None:
        """Step the copies ``go`` one period under ``u``; fill their results in place."""
        L, P, n = self._layout, self.period, self.n
        k0 = self.k.copy()
        uc = np.minimum(np.maximum(u, self._lo), self._hi)  # what the plant applies
        # A copy the engine ended at its start runs no physics.
        avail = np.where(self._fail0_mask, 0, np.minimum(P, n - k0))
        self._CTRL[:, :, L.c_ctrl] = uc[:, None, :]
        if self._disturbed:
            self._torques(k0, avail)
        rollout_steps(self.pool, self._models, self.STATE, self._CTRL, self._S, self._D)
        X = self._S[:, :, L.cx]  # (K, P, 4), the state after each physics step
        count, failed, unstable = self._ends(X, avail)
        cost = self._period_cost(X, uc, k0, count)
        reward = self.members[0].reward
        r = reward.step_rewards(cost, uc - self._u_prev)
        # The copies stepped take the period's last state, sensors and input.
        moved = go[count[go] > 0]
        last = count[moved] - 1
        self.STATE[moved] = self._S[moved, last]
        self._thrust[moved] = self._D[moved, last][:, L.c_thrust]
        self._u_app[moved] = uc[moved]
        self._u_prev[go] = uc[go]
        k = self.k
        k[go] = k0[go] + count[go]
        self._elapsed[go] += 1
        x = self.STATE[:, L.cx]
        self._y[go] = np.concatenate([x[go], self._thrust[go]], axis=1)
        for i in self._noisy:
            if self._autoreset[i]:
                continue  # reset below: its reset reads the sensors
            self.members[i].plant.corrupt(self._y[i])
        ended = self._failures(go, k, x, failed, unstable)
        term = np.zeros(self.num_envs, dtype=bool)
        term[list(ended)] = True
        left = -((k - n) // P)  # the steps not run: ceil((n - k) / P)
        pen = left * reward.worst_step_reward
        r = np.where(term, r + pen, r)
        trunc = ~term & (k >= n)
        if self.max_episode_steps is not None:
            trunc |= self._elapsed >= self.max_episode_steps  # TimeLimit's rule
        rewards[go], terminated[go], truncated[go] = r[go], term[go], trunc[go]
        _merge(info, self._step_info(go, u, x, ended, pen))

    def _torques(self, k0: np.ndarray, avail: np.ndarray) -> None:
        """Write each disturbed copy's external forces of the period into the controls.

        The same blocks of 4096 steps the plant samples (:meth:`Plant.torque_block`), asked
        for in the same order; each copy keeps a window of them.
        """
        for i in self._disturbed:
            need = int(k0[i] + avail[i])
            while self._w0[i] + self._wn[i] < need:
                plant = self.members[i].plant
                start = int(k0[i] - self._w0[i])
                tail = self._TQ[i, start : self._wn[i]].copy()
                block = plant.torque_block(int(self._next_block[i]))
                self._TQ[i, : len(tail)] = tail
                self._TQ[i, len(tail) : len(tail) + _BLOCK] = block
                self._w0[i] = k0[i]
                self._wn[i] = len(tail) + _BLOCK
                self._next_block[i] += _BLOCK
        rows = np.minimum((k0 - self._w0)[:, None] + self._ar_p, self._wn[:, None] - 1)
        rows = np.maximum(rows, 0)
        self._CTRL[:, :, self._layout.nu :] = self._TQ[self._ar_k[:, None], rows]

    def _ends(self, X: np.ndarray, avail: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the physics steps each copy keeps, whether it failed, and if by MuJoCo.

        As the engine: a step that MuJoCo found unstable (it resets the data, so its time
        does not advance) or whose state is beyond the limits ends the run, that step counted.
        """
        L = self._layout
        valid = self._ar_p[None, :] < avail[:, None]
        time = self._S[:, :, L.c_time]
        before = np.concatenate([self.STATE[:, None, L.c_time], time[:, :-1]], axis=1)
        unstable = ~(time > before) & valid
        bad = (unstable | ~np.all(np.abs(X) <= self._lim, axis=2)) & valid
        first = np.argmax(bad, axis=1)
        failed = bad.any(axis=1)
        count = np.where(failed, first + 1, avail)
        return count, failed, unstable[self._ar_k, np.maximum(count - 1, 0)] & failed

    def _period_cost(
        self, X: np.ndarray, uc: np.ndarray, k0: np.ndarray, count: np.ndarray
    ) -> np.ndarray:
        """Return each copy's mean physics cost c_i over the steps it ran (the env's sum).

        The terms in the env's order, and summed step after step as the env sums them: the
        same floating-point result.
        """
        i1, i2, q1, q2, p1, p2 = self.members[0].reward.physics_terms()
        rows = np.minimum(k0[:, None] + 1 + self._ar_p, self.n)
        R = self.REF[self._ar_k[:, None], rows]
        e1, e2 = X[:, :, 0] - R[:, :, 0], X[:, :, 1] - R[:, :, 1]
        a0, a1 = uc[:, 0:1], uc[:, 1:2]
        # fmin(1, nan) is 1, as the env's min(1.0, nan): a lost state is the largest error.
        term = (
            q1 * np.fmin(1.0, e1 * e1 * i1)
            + q2 * np.fmin(1.0, e2 * e2 * i2)
            + p1 * a0 * a0
            + p2 * a1 * a1
        )
        cost = np.zeros(self.num_envs)
        for s in range(self.period):
            cost = np.where(s < count, cost + term[:, s], cost)
        mean: np.ndarray = cost / np.maximum(1.0, count)
        return mean

    def _failures(
        self,
        go: np.ndarray,
        k: np.ndarray,
        x: np.ndarray,
        failed: np.ndarray,
        unstable: np.ndarray,
    ) -> dict[int, str]:
        """Return the copies of ``go`` that terminated at this step, with the env's reason."""
        out: dict[int, str] = {}
        for i in go[(failed | self._fail0_mask)[go]].tolist():
            first = self._fail0[i]
            if first is not None:
                out[i] = first
            elif unstable[i]:  # the engine words it at the step's start
                t = float((k[i] - 1) * self.dt)
                out[i] = f"t = {t:.3f} s: MuJoCo reported an unstable simulation"
            else:
                out[i] = runaway_cause(float(k[i] * self.dt), x[i], self.members[i].limits)
        return out

    def _step_info(
        self,
        go: np.ndarray,
        u: np.ndarray,
        x: np.ndarray,
        ended: dict[int, str],
        pen: np.ndarray,
    ) -> dict[str, Any]:
        """Return the batched ``TRMSEnv.step`` info of the copies ``go`` (Gymnasium's masks)."""
        K, lo, hi, lim = self.num_envs, self._lo, self._hi, self._lim
        g = np.concatenate(
            [
                (u[:, 0] - hi[0])[:, None],
                (lo[0] - u[:, 0])[:, None],
                (u[:, 1] - hi[1])[:, None],
                (lo[1] - u[:, 1])[:, None],
                np.abs(x) - lim,
            ],
            axis=1,
        )
        violated = np.any(g > 0, axis=1) | ~np.all(np.isfinite(g), axis=1)
        info: dict[str, Any] = {
            "t": self.k * self.dt,
            "x": x.copy(),
            "u_applied": self._u_app.copy(),
            "constraint_values": g,
            "constraint_violation": violated.astype(int),
            "input_saturated": (g[:, [0, 2]] > 0) | (g[:, [1, 3]] > 0),
        }
        out = _masked(info, go)
        if ended:
            idx = np.array(sorted(ended))
            failure = np.full(K, None, dtype=object)
            for i, why in ended.items():
                failure[i] = why
            out.update(_masked({"failure": failure, "termination_penalty": pen * 1.0}, idx))
        return out

    def _observe(self) -> np.ndarray:
        """Return the K observations: the measurement, then the references at the instant."""
        obs = np.empty((self.num_envs, 8), dtype=self.single_observation_space.dtype)
        obs[:, :6] = self._y
        obs[:, 6:] = self.REF[self._ar_k, self.k]
        return obs

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the rollout pool and close the members."""
        self.pool.close()
        for m in self.members:
            m.close()


def _reset_info(K: int) -> dict[str, Any]:
    """Return the arrays of the batched ``TRMSEnv.reset`` info, to fill per copy."""
    return {
        "t": np.zeros(K),
        "x": np.zeros((K, 4)),
        "seed": np.zeros(K, dtype=int),
        "y_reset": np.zeros((K, 6)),
    }


def _masked(info: dict[str, Any], idx: np.ndarray) -> dict[str, Any]:
    """Return ``info`` with the rows not in ``idx`` zeroed (None) and Gymnasium's masks."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        mask = np.zeros(len(value), dtype=bool)
        mask[idx] = True
        if len(idx) == len(value):  # every copy: nothing to blank (the usual step)
            out[key], out[f"_{key}"] = value, mask
            continue
        fill = None if value.dtype == object else 0
        kept = np.asarray(np.where(mask.reshape(-1, *[1] * (value.ndim - 1)), value, fill))
        out[key], out[f"_{key}"] = kept.astype(value.dtype, copy=False), mask
    return out


def _merge(into: dict[str, Any], more: dict[str, Any]) -> None:
    """Merge batched infos of disjoint copies (a key both have: rows by the masks)."""
    for key, value in more.items():
        if key.startswith("_") or key not in into:
            into[key] = value if key not in into else into[key] | value
            continue
        mask = more[f"_{key}"]
        into[key] = np.where(mask.reshape(-1, *[1] * (value.ndim - 1)), value, into[key])

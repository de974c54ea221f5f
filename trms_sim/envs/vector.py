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
with ``_key`` masks as Gymnasium's vector envs batch them). It autoresets in each of the
modes of :class:`gymnasium.vector.AutoresetMode` (``autoreset_mode=``, declared in
``metadata["autoreset_mode"]``), as Gymnasium's ``SyncVectorEnv`` does:

* ``NextStep`` (the default): the step after a copy's episode ended resets that copy
  (reward 0, no termination, its action ignored);
* ``SameStep``: the step that ends an episode resets the copy at once; it returns the new
  episode's first observation and reset info, the last observation and step info under
  ``info["final_obs"]`` and ``info["final_info"]``;
* ``Disabled``: no autoreset; a copy whose episode ended must be reset with
  ``reset(options={"reset_mask": mask})`` before the next step (else RuntimeError).

Seeding, as Gymnasium's vector envs seed their sub-envs: ``reset(seed=s)`` resets copy i as
``TRMSEnv.reset(seed=s + i)`` (its run seed and its ``np_random``); an unseeded reset draws
each copy's run seed from its own ``np_random`` (OS entropy when never seeded): the copies
differ. ``options={"reset_mask": mask}`` resets only the copies ``mask`` selects.

The env pickles and deep-copies (``pickle``, ``copy.deepcopy``): the copy rebuilds the MuJoCo
objects and the thread pool, takes the K states, the generators where they are and each
copy's noise stream and gust path as far as they were drawn, and continues as the original.

Not supported: rendering, and the rig (``[plant.rig]``, ``plant.model = "trms_rig"``): its
motors and input delay run in Python between ``mj_step1`` and ``mj_step2``, which
``mujoco.rollout`` does not call; :class:`TRMSVectorEnv` refuses it with a
:class:`VectorEnvInputError` (use :class:`~trms_sim.envs.TRMSEnv`, or
``gymnasium.make_vec(..., vectorization_mode="sync")``).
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
from trms_sim.envs.constraints import constraint_report, limit_vector
from trms_sim.envs.trms_env import DEFAULT_CONFIG, TRMSEnv
from trms_sim.errors import BadInputError
from trms_sim.lockstep import STATE_SPEC, LockstepLayout, rollout_steps
from trms_sim.plant import Plant

__all__ = ["TRMSVectorEnv", "VectorEnvInputError"]

_BLOCK = Plant.TORQUE_BLOCK_STEPS

_COPIED = (
    "STATE", "REF", "k", "_elapsed", "_thrust", "_u_prev", "_u_app", "_y", "_fail0_mask",
    "_autoreset", "_live", "_reads", "_TQ", "_w0", "_wn", "_next_block",
)  # fmt: skip
"""The arrays that hold the K copies' episodes: what a pickled copy takes as they are."""


class VectorEnvInputError(BadInputError, ValueError):
    """A :class:`TRMSVectorEnv` argument or config that is not allowed, and what is."""


class TRMSVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """K TRMS envs of one config, stepped in lockstep on the batched engine (module doc).

    Args:
        num_envs: K, the copies.
        config, overrides, base_dir: as :class:`~trms_sim.envs.TRMSEnv` takes them.
        max_episode_steps: env steps after which a copy is truncated (Gymnasium's
            ``TimeLimit``); None: only the config's ``run.duration_s`` truncates.
        autoreset_mode: a :class:`gymnasium.vector.AutoresetMode` or its value
            (``"NextStep"``, the default, ``"SameStep"``, ``"Disabled"``); see the module doc.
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
        # What rebuilds the env in __setstate__ (pickling, deepcopy).
        self._init_kwargs: dict[str, Any] = {
            "num_envs": num_envs, "config": config, "overrides": overrides,
            "base_dir": base_dir, "max_episode_steps": max_episode_steps,
            "autoreset_mode": autoreset_mode, "nthread": nthread, **env_kwargs,
        }  # fmt: skip
        if int(num_envs) < 1:
            raise VectorEnvInputError(f"num_envs must be >= 1, got {num_envs}")
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        if env_kwargs.get("render_mode") is not None:
            raise VectorEnvInputError("TRMSVectorEnv does not render; use TRMSEnv for frames")
        first = TRMSEnv(config, overrides=overrides, base_dir=base_dir, **env_kwargs)
        _refuse_rig(first)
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
        self.metadata = {
            **self.metadata,
            "render_fps": first.metadata["render_fps"],
            "autoreset_mode": self.autoreset_mode,
        }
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
        self._live = np.zeros(K, dtype=bool)  # the copy was reset at least once
        self._x0: list[np.ndarray | None] = [None] * K  # each episode's x0 option (a copy's)
        self._reads = np.zeros(K, dtype=np.int64)  # noisy sensor reads since the copy's reset
        self._started = False
        self._ar_k, self._ar_p = np.arange(K), np.arange(P)
        self._lo = first.plant.ctrl_low.astype(float)
        self._hi = first.plant.ctrl_high.astype(float)
        self._lim = limit_vector(first.limits)
        self._noisy = np.array([m.plant.corrupts for m in self.members])
        self._disturbed = np.flatnonzero([bool(m.plant.disturbances) for m in self.members])
        if self._disturbed.size and P > _BLOCK:
            raise ValueError(f"a control period over {_BLOCK} physics steps with disturbances")
        # Per copy a window of its sampled torques [N·m] (none without disturbances).
        self._TQ = np.zeros((K, 2 * _BLOCK if self._disturbed.size else 0, L.nv))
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
        self._x0[i] = None if x0 is None else np.array(x0, dtype=float)
        plant = self._restart_copy(i, run_seed)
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
        self._reads[i] = 2  # the two reads above
        self._live[i] = True
        self._u_prev[i] = 0.0
        self._u_app[i] = 0.0
        if plant.disturbances:
            self._wn[i] = self._w0[i] = self._next_block[i] = 0
        info["t"][i] = 0.0
        info["x"][i] = x
        info["seed"][i] = run_seed
        info["y_reset"][i] = y_reset

    def _restart_copy(self, i: int, run_seed: int) -> Plant:
        """Give copy i run seed ``run_seed`` and reset its plant to its episode's x0."""
        m = self.members[i]
        m._reseed(run_seed)
        x0 = self._x0[i]
        m.plant.reset(x0=m.x0 if x0 is None else x0, seed=m._measurement_seed())
        return m.plant

    # ------------------------------------------------------------------------ step
    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Hold each copy's action (u1, u2) [N] for one control period; return the 5-tuple.

        Copies whose episode ended are reset as ``autoreset_mode`` says (module doc).

        Raises:
            ValueError: ``actions`` is not (K, 2) finite numbers.
            RuntimeError: a step before the first reset, or (``Disabled``) a step of a copy
                whose episode ended and that was not reset.
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        K = self.num_envs
        u = np.asarray(actions, dtype=np.float64)
        if u.shape != (K, 2) or not np.all(np.isfinite(u)):
            raise ValueError(f"actions must be ({K}, 2) finite thrusts (u1, u2) [N], got {u!r}")
        next_step = self.autoreset_mode is AutoresetMode.NEXT_STEP
        if not next_step and self._autoreset.any():  # only Disabled leaves ended copies
            ended = np.flatnonzero(self._autoreset).tolist()
            raise RuntimeError(
                f"the episodes of copies {ended} ended (autoreset_mode Disabled): reset them "
                "with reset(options={'reset_mask': mask}) before the next step"
            )
        go = np.flatnonzero(~self._autoreset)
        info: dict[str, Any] = {}
        rewards = np.zeros(K)
        terminated = np.zeros(K, dtype=bool)
        truncated = np.zeros(K, dtype=bool)
        if go.size:
            self._advance(u, go, rewards, terminated, truncated, info)
        done = terminated | truncated
        if next_step:
            again = np.flatnonzero(self._autoreset)
            if again.size:
                _merge(info, self._reset_copies(again))
            self._autoreset = done
        elif self.autoreset_mode is AutoresetMode.SAME_STEP and done.any():
            info = self._same_step_reset(done, info)
        else:
            self._autoreset = done
        return self._observe(), rewards, terminated, truncated, info

    def _reset_copies(self, idx: np.ndarray) -> dict[str, Any]:
        """Reset the copies ``idx`` unseeded (an autoreset); return their batched reset info."""
        rinfo = _reset_info(self.num_envs)
        for i in idx.tolist():
            self._reset_copy(i, None, None, rinfo)
        return _masked(rinfo, idx)

    def _same_step_reset(self, done: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        """Reset the copies ``done`` now; return the info of a same-step autoreset.

        As Gymnasium's ``SyncVectorEnv``: a copy that ended reports its reset info, its
        last observation and step info go under ``final_obs`` and ``final_info``.
        """
        last = self._observe()
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done).tolist():
            final_obs[i] = last[i]
        out = _restrict(info, ~done)
        _merge(out, self._reset_copies(np.flatnonzero(done)))
        out["final_obs"], out["_final_obs"] = final_obs, done.copy()
        out["final_info"], out["_final_info"] = _restrict(info, done), done.copy()
        return out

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
        if self._disturbed.size:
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
        # Each noisy copy draws its read's noise from its own stream (per copy by nature);
        # a copy reset below is not read here: its reset reads the sensors.
        noisy = np.flatnonzero(self._noisy & ~self._autoreset)
        for i in noisy.tolist():
            self.members[i].plant.corrupt(self._y[i])
        self._reads[noisy] += 1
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
        need = k0 + avail
        d = self._disturbed
        # Only a copy whose window ends inside the period refills it (every ~4096 steps).
        for i in d[self._w0[d] + self._wn[d] < need[d]].tolist():
            while self._w0[i] + self._wn[i] < need[i]:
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
        for s in range(self.period):  # in place where the copy ran step s
            np.add(cost, term[:, s], out=cost, where=s < count)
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
        K = self.num_envs
        info: dict[str, Any] = {
            "t": self.k * self.dt,
            "x": x,  # a new array (fancy-indexed from the states)
            "u_applied": self._u_app.copy(),
            **constraint_report(u, x, self._lo, self._hi, self._lim),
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

    # ------------------------------------------------------------------------ copies
    def __getstate__(self) -> dict[str, Any]:
        """Return what rebuilds the env: its arguments, generators and the K copies' arrays.

        MuJoCo's objects and the thread pool are not copied but rebuilt. Each copy's noise
        stream and gust path are copied as how far they were drawn (reads, blocks), replayed
        from the copy's run seed: their generators are the plant's own.
        """
        return {
            "init": self._init_kwargs,
            "np_random": _rng_state(self._np_random, self._np_random_seed),
            "members": [
                (_rng_state(m._np_random, m._np_random_seed), m._run_seed_now) for m in self.members
            ],
            "arrays": {name: np.copy(getattr(self, name)) for name in _COPIED},
            "x0": [None if x is None else x.copy() for x in self._x0],
            "fail0": list(self._fail0),
            "started": self._started,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild the env and bring every copy to where the original's is, bit for bit."""
        self.__init__(**state["init"])  # type: ignore[misc]
        self._np_random, self._np_random_seed = _rng_from(state["np_random"])
        for name, value in state["arrays"].items():
            setattr(self, name, value)
        self._x0, self._fail0 = state["x0"], state["fail0"]
        self._started = state["started"]
        for i, (rng, run_seed) in enumerate(state["members"]):
            m = self.members[i]
            m._np_random, m._np_random_seed = _rng_from(rng)
            if self._live[i]:
                self._replay(i, run_seed)

    def _replay(self, i: int, run_seed: int) -> None:
        """Redraw copy i's noise reads and gust blocks since its reset, as the original did."""
        plant = self._restart_copy(i, run_seed)
        if self._noisy[i]:
            y = np.zeros(len(self._y[i]))
            for _ in range(int(self._reads[i])):
                plant.corrupt(y)
        for start in range(0, int(self._next_block[i]), _BLOCK):
            plant.torque_block(start)  # a random gust's path grows as it is asked for


def _reset_info(K: int) -> dict[str, Any]:
    """Return the arrays of the batched ``TRMSEnv.reset`` info, to fill per copy."""
    return {
        "t": np.zeros(K),
        "x": np.zeros((K, 4)),
        "seed": np.zeros(K, dtype=int),
        "y_reset": np.zeros((K, 6)),
    }


def _autoreset_mode(mode: str | AutoresetMode) -> AutoresetMode:
    """Return ``mode`` as an :class:`AutoresetMode`; VectorEnvInputError if it is none."""
    try:
        return AutoresetMode(mode)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in AutoresetMode)
        raise VectorEnvInputError(f"autoreset_mode {mode!r} unknown; allowed: {allowed}") from None


def _refuse_rig(env: TRMSEnv) -> None:
    """Raise VectorEnvInputError if ``env``'s plant is the rig (no batch steps it)."""
    if env.plant.rig is None:
        return
    raise VectorEnvInputError(
        f"plant.rig (plant.model = {env.experiment.plant.model!r}): TRMSVectorEnv cannot step "
        "the rig, whose motors and input delay run in Python between mj_step1 and mj_step2 "
        "(mujoco.rollout does not call them); allowed: a plant without [plant.rig]; for the "
        "rig use TRMSEnv, or gymnasium.make_vec(..., vectorization_mode='sync')"
    )


def _rng_state(rng: np.random.Generator | None, seed: int | None) -> Any:
    """Return a generator's state and seed for :func:`_rng_from` (None: never made)."""
    return None if rng is None else (rng.bit_generator.state, seed)


def _rng_from(state: Any) -> tuple[np.random.Generator | None, int | None]:
    """Return the generator and seed :func:`_rng_state` saved (PCG64, Gymnasium's)."""
    if state is None:
        return None, None
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = state[0]
    return rng, state[1]


def _blank(value: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Return ``value`` with the rows ``mask`` leaves out zeroed (None), as Gymnasium fills."""
    fill: Any = None if value.dtype == object else 0
    kept = np.asarray(np.where(mask.reshape(-1, *[1] * (value.ndim - 1)), value, fill))
    return kept.astype(value.dtype, copy=False)


def _masked(info: dict[str, Any], idx: np.ndarray) -> dict[str, Any]:
    """Return ``info`` with the rows not in ``idx`` zeroed (None) and Gymnasium's masks."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        mask = np.zeros(len(value), dtype=bool)
        mask[idx] = True
        # Every copy (the usual step): nothing to blank.
        out[key] = value if len(idx) == len(value) else _blank(value, mask)
        out[f"_{key}"] = mask
    return out


def _restrict(info: dict[str, Any], keep: np.ndarray) -> dict[str, Any]:
    """Return the batched ``info`` of the copies ``keep`` only (a key none has is left out)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info[f"_{key}"] & keep
        if mask.any():
            out[key], out[f"_{key}"] = _blank(value, mask), mask
    return out


def _merge(into: dict[str, Any], more: dict[str, Any]) -> None:
    """Merge batched infos of disjoint copies (a key both have: rows by the masks)."""
    for key, value in more.items():
        if key.startswith("_") or key not in into:
            into[key] = value if key not in into else into[key] | value
            continue
        mask = more[f"_{key}"]
        into[key] = np.where(mask.reshape(-1, *[1] * (value.ndim - 1)), value, into[key])

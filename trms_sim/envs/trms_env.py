"""`TRMSEnv`: the MuJoCo TRMS as a Gymnasium environment, built from an experiment config.

The environment is the closed-loop engine of ``trms run`` (:class:`trms_sim.engine.ClosedLoop`)
with the agent in the controller's place: the same plant (model, timestep, mismatch, sensors,
disturbances), the same references and the same divergence limits as ``trms run`` on that
config. One :meth:`TRMSEnv.step` is one control period (the action repeat): the action is held
(zero-order hold) over ``control_period_steps`` physics steps, then the sensors are read. The
period is ``control_period_s=``, else the config's ``env.control_period_s``, else its
``run.control_period_s``, else :data:`DEFAULT_CONTROL_PERIOD_S` (10 ms). With
:class:`~trms_sim.envs.RecordEpisode` the engine records the episode live.

Spaces (all SI, radians):

* **action** ``Box(u_min, u_max, (2,))``, float32 by default: the plant's inputs (u1, u2) in
  its unit (:attr:`Plant.input_unit <trms_sim.plant.Plant.input_unit>`): thrust commands [N]
  on the paper's plant, bounded by the model's actuator ``ctrlrange`` (±15 N); the control
  voltages [V] on the laboratory rig (``plant.model = "trms_rig"`` with ``[plant.rig]``, as
  ``experiments/rig_step.toml``), bounded by ±2.5 V. The plant clips whatever lies outside.
* **observation** ``Box(-inf, inf, (8,))``, float32 (``dtype=np.float64`` for doubles),
  :data:`OBSERVATION_LABELS`:
  ``[x1, x2, x3, x4, F1, F2, r1, r2]``: what the sensors read (angles [rad], rates [rad/s],
  the rotor thrusts delivered over the last physics step [N], with the config's bias, noise and
  quantisation), then the references for x1 and x2 at the same instant [rad].

Reward per step (:class:`~trms_sim.envs.reward.TrackingReward`, the config's ``[env]``
table): minus the normalised squared tracking error of the true angles, saturating at the
``error_scale_rad`` errors, plus small terms on the applied input and on the change of the
action, all relative to their bounds and weighted so that one step's reward lies in [−1, 0].
An episode that ends in divergence is charged −1 (the worst step) for every step it did not
run, on its last step: crashing early never returns more than staying up.

Episode: it is truncated when the config's ``run.duration_s`` has elapsed, and terminated when
the run diverges by the loop's rules (a state beyond ``run.max_abs_*``, or MuJoCo reporting an
unstable simulation); ``info["failure"]`` then says why, in the loop's words. ``info`` reports
the constraints as safe-control-gym does: ``constraint_values`` (g ≤ 0 holds; see
:data:`CONSTRAINT_LABELS`) and ``constraint_violation`` (1 when any is > 0).

Seeding: the measurement noise, the random gusts and any random reference are seeded from one
run seed, as in ``trms run``: ``reset(seed=s)`` runs the episode with run seed ``s`` (so
``reset(seed=config run.seed)`` reproduces the ``trms run`` plant exactly); an unseeded reset
draws a new run seed from the env's ``np_random``, which Gymnasium seeds from OS entropy when
the env was never seeded: the copies of a vector env differ.

The plant, its MuJoCo model and data, references that no seed changes and (for an episode
not recorded) the engine with its trajectory arrays are built once and reused across
resets. The env pickles and deep-copies: the copy rebuilds the MuJoCo objects
and replays the episode's actions so far, arriving at the same state bit for bit, and takes
the original's ``np_random`` where it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from trms_sim import signals
from trms_sim.assets import experiment_path
from trms_sim.config import Experiment, load_experiment
from trms_sim.engine import ClosedLoop, DivergenceLimits, Sink, runaway_cause
from trms_sim.engine.checks import check_references
from trms_sim.envs.constraints import CONSTRAINT_LABELS, constraint_report, limit_vector
from trms_sim.envs.reward import TrackingReward
from trms_sim.experiment import build_disturbances, build_plant, build_references, derived_seed
from trms_sim.plant import MEASUREMENT_LABELS
from trms_sim.quantities import whole_steps

__all__ = [
    "CONSTRAINT_LABELS",
    "DEFAULT_CONFIG",
    "DEFAULT_CONTROL_PERIOD_S",
    "OBSERVATION_LABELS",
    "RIG_DEFAULT_CONFIG",
    "TRMSEnv",
    "episode_steps",
]

OBSERVATION_LABELS = (*MEASUREMENT_LABELS, "r1", "r2")
"""The observation vector: measured x1, x2 [rad], x3, x4 [rad/s], F1, F2 [N]; r1, r2 [rad]."""

RUN_SEED_BOUND = 2**31 - 1
"""An unseeded reset's run seed is ``np_random.integers(RUN_SEED_BOUND)``: in [0, 2**31 - 1)."""

DEFAULT_CONTROL_PERIOD_S = 0.01
"""The env step when neither the env, ``[env]`` nor ``[run]`` gives a control period [s]."""

DEFAULT_CONFIG = experiment_path("paper_step")
"""The config ``gymnasium.make("trms_sim/TRMS-v0")`` uses without ``config=``: the paper step
(the shipped experiment, in a checkout or inside the installed package)."""
RIG_DEFAULT_CONFIG = experiment_path("rig_step")
"""The config of ``trms_sim/TRMSRig-v0``: steps on the laboratory rig (trms_rig; actions in V)."""


class TRMSEnv(gym.Env[np.ndarray, np.ndarray]):
    """The TRMS plant of an experiment config as a Gymnasium environment (see the module doc).

    Args:
        config: an experiment TOML file, the name of a shipped experiment (``"gust"``, as
            ``trms list`` shows them), or an already validated :class:`Experiment`.
        overrides: ``dotted.key=value`` overrides of the file, as ``trms run --set`` takes.
        base_dir: where relative files of an :class:`Experiment` are resolved (a file's own
            folder for a path).
        control_period_s: the env step [s], a whole multiple of the physics step; None: the
            config's ``env.control_period_s``, else ``run.control_period_s``, else 10 ms.
        error_scale_rad, tracking_weights, effort_weights, rate_weights: the reward's
            (:class:`~trms_sim.envs.reward.TrackingReward`); None: the config's ``[env]``.
        dtype: of the observation and action spaces, ``np.float32`` (default) or
            ``np.float64``.
        render_mode: None or ``"rgb_array"``.
        camera: the MJCF camera :meth:`render` draws from (``front``, ``iso``, ``top``).
        width, height: frame size [pixels].

    Attributes:
        experiment: the validated config (with the current episode's run seed).
        plant: the plant, built once.
        reward: the :class:`~trms_sim.envs.reward.TrackingReward`.
        control_period_steps: physics steps per env step.
        dt: physics timestep [s]; ``control_period_s`` = dt · control_period_steps.
        max_episode_steps: env steps in a whole episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        config: str | Path | Experiment = DEFAULT_CONFIG,
        *,
        overrides: Sequence[str] = (),
        base_dir: str | Path | None = None,
        control_period_s: float | None = None,
        error_scale_rad: Sequence[float] | None = None,
        tracking_weights: Sequence[float] | None = None,
        effort_weights: Sequence[float] | None = None,
        rate_weights: Sequence[float] | None = None,
        dtype: Any = np.float32,
        render_mode: str | None = None,
        camera: str = "iso",
        width: int = 480,
        height: int = 360,
    ) -> None:
        # What rebuilds the env in __setstate__ (pickling, deepcopy).
        self._init_kwargs: dict[str, Any] = {
            k: v for k, v in locals().items() if k not in ("self", "__class__")
        }
        if isinstance(config, Experiment):
            if overrides:
                raise ValueError("overrides apply to a config file, not to an Experiment")
            self._experiment = config
            self.base_dir = Path(base_dir) if base_dir is not None else Path(".")
        else:
            # A shipped experiment's name ("gust") works as on the command line, from any folder.
            path = experiment_path(config)
            self._experiment, _ = load_experiment(path, list(overrides))
            self.base_dir = Path(base_dir) if base_dir is not None else path.parent
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} unknown; allowed: None, 'rgb_array'")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        exp = self._experiment
        self._run_seed_now = self._config_seed = exp.run.seed
        self._seeded = _seed_dependent(exp)
        self.plant = build_plant(exp, self.base_dir)
        self._noise_active = self.plant.measurement.active  # fixed by the config
        self.dt = self.plant.timestep
        self.control_period_steps = _period_steps(
            control_period_s, exp.env.control_period_s, exp.run.control_period_s, self.dt
        )
        self.control_period_s = self.control_period_steps * self.dt
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.control_period_s}
        self.n_steps = int(round(exp.run.duration_s / self.dt))
        self.max_episode_steps = math.ceil(self.n_steps / self.control_period_steps)
        self._t = np.arange(self.n_steps + 1) * self.dt
        self._references = build_references(exp, self.base_dir)
        self._set_references()
        self._build_task(error_scale_rad, tracking_weights, effort_weights, rate_weights)
        cam = mujoco.mj_name2id(self.plant.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0:
            names = [self.plant.model.camera(i).name for i in range(self.plant.model.ncam)]
            raise ValueError(f"the model has no camera {camera!r}; it has {names}")
        self.camera = camera
        self._renderer: Any = None
        self._k = 0
        self._done = True
        self.loop: ClosedLoop | None = None
        self._spare: ClosedLoop | None = None  # an ended engine without sinks, to restart
        self._cost = [0.0, 0.0]  # the period's summed physics cost c_i, and its step count
        self._u_prev = [0.0, 0.0]  # the previous clipped action (the engine starts at rest)
        self._episode: tuple[int, Any] | None = None  # (run seed, x0) of the current episode
        self._actions: list[tuple[float, float]] = []  # its actions so far (for a copy)
        self._integrand = self._reward_integrand()  # rebuilt only with the references
        self.recorder_factory: Callable[[], Sink] | None = None
        """Called at every reset for a sink that records the episode live (RecordEpisode)."""

    # ------------------------------------------------------------------------ building
    def _build_task(self, *weights: Sequence[float] | None) -> None:
        """Build the reward, the divergence limits and the spaces from the config."""
        exp = self.experiment
        env = exp.env
        low, high = self.plant.ctrl_low.astype(float), self.plant.ctrl_high.astype(float)
        scale, track, effort, rate = weights
        self.reward = TrackingReward(
            error_scale_rad=_pick(scale, env.error_scale_rad),
            tracking_weights=_pick(track, env.tracking_weights),
            effort_weights=_pick(effort, env.effort_weights),
            rate_weights=_pick(rate, env.rate_weights),
            u_low=(float(low[0]), float(low[1])),
            u_high=(float(high[0]), float(high[1])),
        )
        run = exp.run
        self.limits = DivergenceLimits(
            run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s
        )
        self._lim = limit_vector(self.limits)  # (|x1|, |x2|, |x3|, |x4|) bounds
        self._lim_list = self._lim.tolist()  # as Python floats, for the scalar check
        self.x0 = np.array([*exp.plant.initial_angles_rad, *exp.plant.initial_rates_rad_s])
        self._bounds = low, high
        self._low, self._high = low.tolist(), high.tolist()
        self.action_space = gym.spaces.Box(
            low=low.astype(self.dtype), high=high.astype(self.dtype), dtype=self.dtype
        )
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(len(OBSERVATION_LABELS),), dtype=self.dtype
        )

    def _reseed(self, seed: int) -> None:
        """Make the experiment's run seed ``seed``: rebuild only what that seed changes.

        The MuJoCo plant is kept, and so are references and disturbances that no seed
        changes. Random ones are rebuilt at every reset, the same seed's too: a random gust
        draws a longer path as it is asked for later times, and the path's draw depends on
        its length, so a reused gust would not reproduce a fresh run. The measurement noise
        is reseeded by the engine's plant reset.
        """
        self._run_seed_now = int(seed)
        if not self._seeded:
            return  # the config with this seed is made when asked for (``experiment``)
        exp = self.experiment
        self.plant.disturbances = tuple(build_disturbances(exp, self.base_dir))
        self._references = build_references(exp, self.base_dir)
        self._set_references()
        self._integrand = self._reward_integrand()

    def _set_references(self) -> None:
        # Also at the episode's end, for the last observation; checked as the engine checks.
        self._r = check_references(self._references(self._t), self.n_steps + 1)
        self._r_rows = self._r.tolist()  # Python floats, read per physics step

    def _measurement_seed(self) -> int:
        """Return the noise seed of the current run seed, as ``build_plant`` derives it."""
        own = self._experiment.plant.measurement.seed
        if own is not None:
            return own
        if not self._noise_active:
            return 0  # no noise to seed (and SeedSequence costs ~0.1 ms of a reset)
        return derived_seed(self._run_seed_now, 0)

    @property
    def experiment(self) -> Experiment:
        """The validated config with the current episode's run seed (made when first read).

        A reset only notes the seed: copying the pydantic config costs ~0.05 ms, half of
        what a reset may cost beyond the model's own.
        """
        exp = self._experiment
        if exp.run.seed != self._run_seed_now:
            run = exp.run.model_copy(update={"seed": self._run_seed_now})
            exp = self._experiment = exp.model_copy(update={"run": run})
        return exp

    # ------------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at the config's initial state; return (observation, info).

        Args:
            seed: the episode's run seed (noise, gusts, random references); see the module doc.
            options: ``{"x0": (x1, x2, x3, x4)}`` overrides the initial state [rad, rad/s].

        ``info["y_reset"]`` is the sensor read the loop hands a controller's ``reset`` before
        the first step, taken (as the loop takes it) just before the observation's read.
        """
        run_seed = self._run_seed(seed)
        x0 = None if not options or options.get("x0") is None else options["x0"]
        return self._start(run_seed, x0)

    def _run_seed(self, seed: int | None) -> int:
        """Seed ``np_random`` as ``gym.Env.reset`` does; return the episode's run seed."""
        super().reset(seed=seed)
        if seed is not None:
            return int(seed)
        # np_random: seeded from OS entropy if the env never was (Gymnasium's rule). One draw
        # per reset, as Gymnasium's MuJoCo envs draw their reset noise from it: after n
        # unseeded resets np_random is n draws on from where reset(seed=s) put it.
        return int(self.np_random.integers(RUN_SEED_BOUND))

    def _start(self, run_seed: int, x0: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode with run seed ``run_seed`` from ``x0`` (None: the config's)."""
        self.end_episode()
        self._reseed(run_seed)
        sinks = [self.recorder_factory()] if self.recorder_factory is not None else []
        start = self.x0 if x0 is None else x0
        spare, self._spare = self._spare, None
        if spare is not None and not sinks:
            # The last unrecorded episode's engine, restarted: no per-episode allocation.
            spare.restart(
                start,
                seed=self._measurement_seed(),
                references=(lambda t: self._r[: len(t)]) if self._seeded else None,
                on_step=self._integrand,
            )
            self.loop = spare
        else:
            self.loop = ClosedLoop(
                self.plant,
                None,  # the agent acts through step()
                lambda t: self._r[: len(t)],
                self.experiment.run.duration_s,
                control_period_steps=self.control_period_steps,
                x0=start,
                seed=self._measurement_seed(),
                limits=self.limits,
                sinks=sinks,
                chunk_s=self.experiment.recording.chunk_s,
                meta=self._meta() if sinks else None,
                on_step=self._integrand,
            )
        y_reset = self.loop.y_reset.copy()
        self._k = 0
        self._done = False
        self._u_prev = [0.0, 0.0]
        self._episode = (run_seed, None if x0 is None else np.array(x0, dtype=float))
        self._actions = []
        return self._observe(), {
            "t": 0.0,
            "x": self.plant.state,
            "seed": run_seed,
            "y_reset": y_reset,
        }

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` (u1, u2) [N; V on the rig] for one control period; return the 5-tuple.

        Raises:
            ValueError: the action is not two finite numbers.
            RuntimeError: a step after the episode ended (or before the first reset).
        """
        if self._done or self.loop is None:
            raise RuntimeError("the episode has ended (or not started): call reset() first")
        u = _action(action)
        self._actions.append(u)
        loop = self.loop
        cost = self._cost
        cost[0] = cost[1] = 0.0
        k0 = self._steps = loop.k
        loop.act(np.array(u))
        loop.advance(self.control_period_steps)
        k = self._k = self._steps  # the physics steps done, the one that went unstable included
        x = self.plant.state
        buf = self.plant.buffers
        failure = loop.failure
        if failure is None and k >= self.n_steps and k > k0:
            # The engine checks each state the run goes on from; the env also the final one.
            lim1, lim2, lim3, lim4 = self._lim_list
            x1, x2, x3, x4 = x.tolist()
            if not (abs(x1) <= lim1 and abs(x2) <= lim2 and abs(x3) <= lim3 and abs(x4) <= lim4):
                failure = runaway_cause(k * self.dt, x, self.limits)
        terminated = failure is not None
        truncated = not terminated and k >= self.n_steps
        self._done = terminated or truncated
        lo, hi = self._low, self._high
        uc = [min(max(u[0], lo[0]), hi[0]), min(max(u[1], lo[1]), hi[1])]
        du = (uc[0] - self._u_prev[0], uc[1] - self._u_prev[1])
        self._u_prev = uc
        reward = self.reward.step_reward(cost[0] / max(1.0, cost[1]), du)
        info: dict[str, Any] = {
            "t": k * self.dt,
            "x": x,
            "u_applied": buf.u_applied.copy(),
            **constraint_report(np.array(u), x, *self._bounds, self._lim),
        }
        if terminated:
            info["failure"] = failure
            # Every step not run is charged the worst step's reward: crashing never pays.
            left = math.ceil((self.n_steps - k) / self.control_period_steps)
            info["termination_penalty"] = left * self.reward.worst_step_reward
            reward += info["termination_penalty"]
        obs = self._observe()
        if self._done:
            self.end_episode()
        return obs, float(reward), terminated, truncated, info

    def end_episode(self) -> None:
        """End the episode in progress, if any: its live recording is written and closed.

        An episode cut short (by a ``reset`` or ``close``) is recorded up to where it stopped;
        one without a step leaves no recording.
        """
        loop, self.loop = self.loop, None
        if loop is None:
            return
        if not loop.sinks:
            # Nothing reads an unrecorded episode's trajectory: the next reset restarts it.
            self._spare = loop
            return
        loop.finish(early_status="ok", abandon=loop.k == 0 and not loop.done)

    def _reward_integrand(self) -> Callable[[], None]:
        """Return the engine's per-step hook, which adds a physics step's cost c_i.

        Scalar Python on the plant's live views, as in the engine: the error at the state the
        step ends in, the input as applied after clipping (the formula of
        :meth:`TrackingReward.physics_cost`, inlined).
        """
        i1, i2, q1, q2, p1, p2 = self.reward.physics_terms()
        r, cost = self._r_rows, self._cost
        buf = self.plant.buffers
        qpos, qsl, applied = buf.qpos, buf.x12_index, buf.u_applied

        def integrand() -> None:
            self._steps += 1
            x1, x2 = qpos[qsl].tolist()
            a0, a1 = applied.tolist()
            r1, r2 = r[self._steps]
            e1, e2 = x1 - r1, x2 - r2
            # min(1.0, nan) is 1.0: a state MuJoCo lost counts as the largest error.
            cost[0] += (
                q1 * min(1.0, e1 * e1 * i1)
                + q2 * min(1.0, e2 * e2 * i2)
                + p1 * a0 * a0
                + p2 * a1 * a1
            )
            cost[1] += 1.0

        return integrand

    def _meta(self) -> dict[str, Any]:
        """Provenance of the episode's recording, as ``trms run`` writes it."""
        from trms_sim import __version__
        from trms_sim.config import dump_toml, resolved_config

        exp = self.experiment
        return {
            "experiment": exp.name,
            "description": exp.description,
            "controller": "agent",
            "controller_type": "gymnasium agent (recorded live)",
            "seed": exp.run.seed,
            "version": __version__,
            # The config the episode ran (its seed included): it alone rebuilds the plant.
            "config_toml": dump_toml(resolved_config(exp, self.base_dir)),
            "latency": "none",
            "deterministic": True,
        }

    def render(self) -> np.ndarray | None:
        """Return an RGB frame (height, width, 3), uint8, from the MJCF camera ``camera``.

        None when ``render_mode`` is None. Rendering is offscreen: set ``MUJOCO_GL=egl`` (or
        ``osmesa``) on a machine without a display.
        """
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.plant.model, self.height, self.width)
        self._renderer.update_scene(self.plant.data, camera=self.camera)
        frame: np.ndarray = self._renderer.render()
        return frame

    def close(self) -> None:
        """End the episode in progress (see :meth:`end_episode`); release the renderer."""
        self.end_episode()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------------ copies
    def __getstate__(self) -> dict[str, Any]:
        """Return what rebuilds the env: its arguments, its ``np_random``, the episode so far.

        MuJoCo's objects, the engine and a renderer are not copied but rebuilt; a live
        recording (``recorder_factory``) stays with the original.
        """
        rng = self._np_random
        return {
            "init": self._init_kwargs,
            "np_random": None if rng is None else rng.bit_generator.state,
            "np_random_seed": self._np_random_seed,
            "episode": None if self._done else self._episode,
            "actions": list(self._actions),
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild the env and replay its episode's actions: the same state, bit for bit."""
        self.__init__(**state["init"])  # type: ignore[misc]
        if state["episode"] is not None:
            seed, x0 = state["episode"]
            self._start(seed, x0)
            for u in state["actions"]:
                self.step(np.array(u))
        if state["np_random"] is not None:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = state["np_random"]
            self._np_random = rng
            self._np_random_seed = state["np_random_seed"]

    # ------------------------------------------------------------------------ helpers
    def _observe(self) -> np.ndarray:
        obs = np.empty(len(OBSERVATION_LABELS), dtype=self.dtype)
        loop = self.loop
        # The read the agent acts on is the engine's at its control instant; after the last
        # step, a read of the final state.
        obs[:6] = (
            loop.sense() if loop is not None and loop.awaiting_action else self.plant.measure()
        )
        obs[6:] = self._r[self._k]
        return obs

    @property
    def time(self) -> float:
        """Simulated time of the current instant [s]."""
        return self._k * self.dt

    @property
    def references(self) -> np.ndarray:
        """(r1, r2) [rad] at every physics step of the episode and at its end, (n + 1, 2)."""
        return self._r.copy()


def _action(action: Any) -> tuple[float, float]:
    """Return ``action`` as two finite floats (u1, u2) [N or V]; ValueError otherwise."""
    try:
        if len(action) != 2:
            raise TypeError
        u = (float(action[0]), float(action[1]))
    except (TypeError, ValueError):
        raise ValueError(
            f"the action must be 2 finite thrusts (u1, u2) [N], got {action!r}"
        ) from None
    if not (math.isfinite(u[0]) and math.isfinite(u[1])):
        raise ValueError(f"the action must be 2 finite thrusts (u1, u2) [N], got {action!r}")
    return u


def episode_steps(config: str | Path) -> int:
    """Return the env steps of a whole episode of ``config`` at its env step (registration).

    Read from the TOML alone: validating the experiment would load the controller plugins,
    which importing ``trms_sim.envs`` must not do.
    """
    import tomllib

    data = tomllib.loads(experiment_path(config).read_text())
    run, plant, env = (data.get(k, {}) for k in ("run", "plant", "env"))
    dt = float(plant.get("timestep_s", 0.001))
    period = _period_steps(None, env.get("control_period_s"), run.get("control_period_s"), dt)
    return math.ceil(int(round(float(run["duration_s"]) / dt)) / period)


def _pick(given: Sequence[float] | None, config: tuple[float, float]) -> tuple[float, float]:
    """Return the keyword's pair if given, else the config's (checked by TrackingReward)."""
    if given is None:
        return config
    w = np.broadcast_to(np.asarray(given, dtype=float), (2,))
    return float(w[0]), float(w[1])


def _period_steps(
    given_s: float | None, env_s: float | None, run_s: float | None, dt: float
) -> int:
    """Return the env step in physics steps: the first period given [s], else 10 ms."""
    given = [p for p in (given_s, env_s, run_s) if p is not None]
    period = given[0] if given else DEFAULT_CONTROL_PERIOD_S
    steps = whole_steps(period, dt)  # the config's test of a period, for the env's too
    if steps is None:
        raise ValueError(
            f"control_period_s = {period} s is not a whole multiple of the timestep {dt} s"
        )
    return steps


def _seed_dependent(exp: Experiment) -> bool:
    """Whether a reference or disturbance of ``exp`` is random (rebuilt for each run seed)."""
    comps = [exp.references.x1, exp.references.x2, *exp.disturbances]
    return any(
        c is not None and issubclass(signals.SIGNALS[c.type], signals.RunSeeded) for c in comps
    )

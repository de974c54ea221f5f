"""The Gymnasium environment against the closed loop `trms run` uses, on the same configs.

The truth for the env is :func:`trms_sim.experiment.run_controller` (what `trms run` runs): a
controller driven through the env, action = its u from the observation, must give the same
states and inputs, to 1e-9, with and without noisy sensors and with a control period of
several physics steps.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="needs the gym extra: pip install -e '.[gym]'")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from tests.support.components import require  # noqa: E402
from trms_sim.assets import EXPERIMENTS_DIR  # noqa: E402
from trms_sim.config import ConfigError, load_experiment  # noqa: E402
from trms_sim.envs import ENV_ID, OBSERVATION_LABELS, RIG_ENV_ID, TRMSEnv  # noqa: E402
from trms_sim.experiment import build_controller, run_controller  # noqa: E402
from trms_sim.loop import DivergenceLimits, run_closed_loop  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
EXP = ROOT / "experiments"


def _drive(env: TRMSEnv, controller, seed: int | None = None):
    """Run ``controller`` through the env for a whole episode; return states, inputs, rewards."""
    obs, info = env.reset(seed=seed)
    controller.reset(info["y_reset"])
    xs, us, rewards = [info["x"]], [], []
    done = False
    while not done:
        u = np.array(controller.step(env.unwrapped.time, obs[:6], obs[6:]), dtype=float)
        obs, reward, terminated, truncated, info = env.step(u)
        xs.append(info["x"])
        us.append(u)
        rewards.append(reward)
        done = terminated or truncated
    return np.array(xs), np.array(us), np.array(rewards), terminated, info


@pytest.mark.parametrize(
    ("config", "overrides"),
    [
        ("paper_step.toml", ["run.duration_s=4.0"]),
        # Noisy, quantised sensors, and one env step = 2 physics steps (zero-order hold).
        ("noisy_sensors.toml", ["run.duration_s=2.0", "run.control_period_s=0.002"]),
        # The rig plant: rotor dynamics, ω|ω| thrust, cable, friction; its IMPC is designed on
        # the rig's own linearisation (nominal = "plant"), updating every 50 ms: 20 updates.
        ("rig_step.toml", ["run.duration_s=1.0"]),
    ],
)
def test_the_impc_through_the_env_follows_the_trms_run_trajectory(config, overrides):
    path = EXP / config
    exp, _ = load_experiment(path, overrides)
    (cc,) = [c for c in exp.controllers if c.name == "impc"]  # on the rig: nominal = "plant"
    truth = run_controller(exp, cc, base_dir=path.parent)
    assert truth.status == "ok"
    period = exp.control_period_steps
    env = TRMSEnv(
        path,
        overrides=overrides,
        control_period_s=period * exp.plant.timestep_s,
        dtype=np.float64,
    )
    assert env.control_period_steps == period
    with threadpool_limits(limits=1, user_api="blas"):  # as run_controller builds and runs it
        xs, us, _, terminated, _ = _drive(env, build_controller(exp, cc), seed=exp.run.seed)
    n = len(truth.t)
    assert not terminated and len(us) == math.ceil(n / period)
    # The env's state after step j is the loop's state at physics step (j + 1)·period.
    idx = np.arange(len(xs)) * period
    inside = idx < n
    np.testing.assert_allclose(xs[inside], truth.x[idx[inside]], rtol=0, atol=1e-9)
    np.testing.assert_allclose(us, truth.u_cmd[::period], rtol=0, atol=1e-9)
    held = np.repeat(np.clip(us, env.action_space.low, env.action_space.high), period, axis=0)
    np.testing.assert_allclose(held[:n], truth.u_applied, rtol=0, atol=1e-9)


def test_the_env_passes_gymnasiums_environment_checker():
    env = TRMSEnv(EXP / "noisy_sensors.toml", overrides=["run.duration_s=0.5"])
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (len(OBSERVATION_LABELS),) == (8,)
    np.testing.assert_array_equal(env.action_space.low, [-15.0, -15.0])
    np.testing.assert_array_equal(env.action_space.high, [15.0, 15.0])


def test_the_env_is_registered_under_its_gymnasium_id():
    env = gym.make(ENV_ID, config=str(EXP / "gust.toml"))
    assert isinstance(env.unwrapped, TRMSEnv)
    assert env.unwrapped.experiment.name == "gust"
    env.close()
    # The module:id form imports the package itself.
    env2 = gym.make("trms_sim.envs:trms_sim/TRMS-v0")
    assert env2.unwrapped.experiment.name == "paper_step"


def test_a_shipped_experiments_name_makes_the_env_from_any_folder(tmp_path, monkeypatch):
    # As `trms run gust` does: the name resolves to the shipped file, not to the working folder.
    monkeypatch.chdir(tmp_path)
    env = gym.make(ENV_ID, config="gust")
    try:
        expected, _ = load_experiment(EXPERIMENTS_DIR / "gust.toml")
        assert env.unwrapped.experiment == expected
        assert env.unwrapped.base_dir == EXPERIMENTS_DIR
    finally:
        env.close()
    with pytest.raises(ConfigError, match="no_such_experiment: no such file"):
        gym.make(ENV_ID, config="no_such_experiment")


def test_the_rig_env_is_registered_on_the_rig_step_and_passes_the_checker():
    env = gym.make(RIG_ENV_ID, overrides=["run.duration_s=0.3"])
    base = env.unwrapped
    assert isinstance(base, TRMSEnv) and base.experiment.name == "rig_step"
    assert base.experiment.plant.model == "trms_rig" and base.plant.rig is not None
    check_env(base, skip_render_check=True)
    env.close()


def _random_episode(env: TRMSEnv, seed: int, steps: int, action_seed: int = 7) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-2.0, 2.0, 2))
        out.append(obs)
    return np.array(out)


def test_a_seeded_reset_reproduces_the_sensor_noise_and_a_new_seed_changes_it():
    env = TRMSEnv(EXP / "noisy_sensors.toml", overrides=["run.duration_s=1.0"])
    a = _random_episode(env, seed=3, steps=20)
    b = _random_episode(env, seed=3, steps=20)
    c = _random_episode(env, seed=4, steps=20)
    np.testing.assert_array_equal(a, b)
    # The rate gyros have 0.02 rad/s noise: another seed gives other reads almost everywhere.
    assert np.mean(a[:, 2] != c[:, 2]) > 0.9


def test_a_seeded_reset_reproduces_the_random_gusts_and_a_new_seed_changes_them():
    # gust.toml's Ornstein-Uhlenbeck gusts start at 8 s; a short episode past it. Unactuated,
    # the beam swings down past the pitch limit, which is lifted here: the gusts do not care.
    env = TRMSEnv(EXP / "gust.toml", overrides=["run.duration_s=8.6", "run.max_abs_x2_rad=1e3"])

    def torques(seed: int) -> np.ndarray:
        env.reset(seed=seed)
        tau, done = [], False
        while not done:
            tau.append(env.plant.external_torque())
            _, _, terminated, truncated, _ = env.step(np.zeros(2))
            done = terminated or truncated
        assert not terminated
        return np.array(tau)

    a, b, c = torques(5), torques(5), torques(6)
    np.testing.assert_array_equal(a, b)
    late = np.arange(len(a)) * env.control_period_s >= 8.0
    assert np.all(a[late] != 0.0)
    assert np.mean(a[late] != c[late]) > 0.9
    # The 1 - cos gusts before 8 s are deterministic: the same for every seed.
    np.testing.assert_array_equal(a[~late], c[~late])


def test_unseeded_resets_draw_new_seeds_and_the_copies_of_a_vector_env_differ():
    env = TRMSEnv(EXP / "noisy_sensors.toml", overrides=["run.duration_s=0.1"])
    seeds = {env.reset()[1]["seed"] for _ in range(5)}
    assert len(seeds) == 5
    # Gymnasium's rule: an env never seeded draws from OS entropy, so its copies differ.
    vec = gym.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="sync",
        config=str(EXP / "noisy_sensors.toml"),
        overrides=["run.duration_s=0.1"],
    )
    obs, info = vec.reset()
    assert len(set(info["seed"].tolist())) == 3
    # The rate gyros' noise (0.02 rad/s) makes the first reads differ between the copies.
    assert len({float(v) for v in obs[:, 2]}) == 3
    # Seeded, the copies get seed, seed + 1, ...: reproducible.
    obs_a, _ = vec.reset(seed=11)
    obs_b, _ = vec.reset(seed=11)
    np.testing.assert_array_equal(obs_a, obs_b)
    vec.close()


class _Constant:
    """A controller that always commands the same thrusts (the loop only calls these three)."""

    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)

    def reset(self, y0=None):
        pass

    def step(self, t, y, r):
        return self.u

    def telemetry(self):
        return {}


def test_a_divergent_episode_terminates_where_the_loop_declares_divergence():
    overrides = ["run.duration_s=5.0", "run.max_abs_x2_rad=0.3"]
    env = TRMSEnv(EXP / "paper_step.toml", overrides=overrides, control_period_s=0.001)
    u = np.array([0.0, 15.0])  # full tail thrust: the pitch runs away
    xs, us, rewards, terminated, info = _drive(env, _Constant(u))
    assert terminated, "a runaway pitch must end the episode"
    assert "runaway, |x2|" in info["failure"]
    assert abs(xs[-1][1]) > 0.3 and np.all(np.abs(xs[:-1, 1]) <= 0.3)
    assert np.all((rewards[:-1] < 0) & (rewards[:-1] >= -1.0))
    # The last step is charged -1 for each of the steps the crash left unrun.
    left = env.max_episode_steps - len(us)
    assert left > 0 and info["termination_penalty"] == -left
    assert -left - 1.0 <= rewards[-1] <= -left
    assert info["constraint_violation"] == 1 and info["constraint_values"][5] > 0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(u)
    # The loop on the same plant and limits stops at the same physics step, for the same cause.
    exp = env.experiment
    run = exp.run
    traj = run_closed_loop(
        env.plant,
        _Constant(u),
        lambda t: np.zeros((len(t), 2)),
        run.duration_s,
        x0=np.zeros(4),
        limits=DivergenceLimits(run.max_abs_x1_rad, run.max_abs_x2_rad, run.max_abs_rate_rad_s),
    )
    assert traj.status == "diverged"
    assert traj.failure == info["failure"]
    assert len(traj.t) == len(us)


@pytest.mark.parametrize("where", ["keywords", "config"])
def test_the_reward_is_the_normalised_error_effort_and_rate_cost_of_the_period(where):
    scale, q, rho, kappa = (0.2, 0.4), (2.0, 0.5), (0.01, 0.03), (0.05, 0.02)
    over = ["run.duration_s=2.5", "run.control_period_s=0.005"]
    if where == "keywords":
        env = TRMSEnv(
            EXP / "paper_step.toml",
            overrides=over,
            error_scale_rad=scale,
            tracking_weights=q,
            effort_weights=rho,
            rate_weights=kappa,
        )
    else:  # the config's [env] table
        over += [
            f"env.error_scale_rad={list(scale)}",
            f"env.tracking_weights={list(q)}",
            f"env.effort_weights={list(rho)}",
            f"env.rate_weights={list(kappa)}",
        ]
        env = TRMSEnv(EXP / "paper_step.toml", overrides=over)
    assert env.reward.tracking_weights == q and env.reward.rate_weights == kappa
    assert env.control_period_steps == 5  # the config's run.control_period_s
    env.reset(seed=0)
    from trms_sim.experiment import build_plant

    total = sum(q) + sum(rho) + sum(kappa)
    u_prev = np.zeros(2)
    # 20 (clipped) actions, one beyond the +-15 N bound; recomputed by replaying the
    # five physics steps of each on a plant of its own.
    plant = build_plant(env.experiment)
    plant.reset(x0=env.plant.state)
    rng = np.random.default_rng(1)
    for j in range(20):
        u = np.array([20.0, -3.0]) if j == 4 else rng.uniform(-4.0, 4.0, 2)
        _, reward, *_ = env.step(u)
        uc = np.clip(u, -15.0, 15.0)
        cost = 0.0
        for _ in range(5):
            plant.step(u)
            x = plant.state
            e = x[:2]  # the references are 0 until 2 s
            cost += (
                q[0] * min(1.0, (e[0] / scale[0]) ** 2)
                + q[1] * min(1.0, (e[1] / scale[1]) ** 2)
                + rho[0] * (uc[0] / 15.0) ** 2
                + rho[1] * (uc[1] / 15.0) ** 2
            ) / 5
        du = (uc - u_prev) / 30.0
        cost += kappa[0] * du[0] ** 2 + kappa[1] * du[1] ** 2
        u_prev = uc
        assert reward == pytest.approx(-cost / total, rel=1e-12)
        assert -1.0 <= reward <= 0.0


@pytest.mark.system_component("mujoco_gl")
def test_render_gives_rgb_frames_of_the_rig_from_the_models_cameras():
    require("mujoco_gl")  # offscreen GL for MuJoCo: EGL here (tests/conftest.py sets MUJOCO_GL)
    env = TRMSEnv(EXP / "paper_step.toml", render_mode="rgb_array", camera="front")
    env.reset()
    frame0 = env.render()
    assert frame0.shape == (360, 480, 3) and frame0.dtype == np.uint8
    for _ in range(200):
        _, _, terminated, _, _ = env.step(np.array([0.0, 15.0]))  # the beam pitches up
        if terminated:
            break
    assert abs(env.plant.state[1]) > 0.3
    frame1 = env.render()
    # The scene is lit and drawn (not a blank frame), and the moving beam changes the picture.
    assert frame0.std() > 10
    assert np.mean(np.any(frame0 != frame1, axis=-1)) > 0.005
    env.close()


# ------------------------------------------------------------------ the recorder wrapper
def _record_impc(tmp_path, config: str, overrides: list[str]):
    """Drive the IMPC through RecordEpisode(TRMSEnv); return the wrapper and the env states."""
    from trms_sim.envs import RecordEpisode

    path = EXP / config
    exp, _ = load_experiment(path, overrides)
    (cc,) = [c for c in exp.controllers if c.name == "impc"]
    env = RecordEpisode(
        TRMSEnv(path, overrides=overrides, control_period_s=0.001, dtype=np.float64),
        tmp_path / "episodes",
    )
    with threadpool_limits(limits=1, user_api="blas"):
        xs, *_ = _drive(env, build_controller(exp, cc), seed=exp.run.seed)
    return env, exp, cc, xs


@pytest.mark.parametrize(
    ("config", "overrides"),
    [
        ("paper_step.toml", ["run.duration_s=2.5"]),
        # Noisy sensors and random gusts: the replay must see the agent's noise and gusts.
        ("gust.toml", ["run.duration_s=1.0", "plant.measurement.x1.noise_std=0.001"]),
    ],
)
def test_a_recorded_episode_holds_the_entities_and_the_trajectory_of_trms_run(
    tmp_path, config, overrides
):
    from trms_sim import recording as rc

    env, exp, cc, xs = _record_impc(tmp_path, config, overrides)
    (path,) = env.paths
    # The same episode as `trms run` of the same config with the same controller.
    rec_path = tmp_path / "impc.rrd"
    rec = rc.Recorder(rec_path, recording_name="impc")
    truth = run_controller(exp, cc, base_dir=EXP, recorder=rec)
    got, want = rc.read_contents(path), rc.read_contents(rec_path)
    # Every entity of the run but the controller's own (its telemetry, estimates, plans).
    own = ("controller/", "estimate/", "disturbance/estimate/", "prediction/")
    run_entities = {e for e in want.entities if not e.startswith(own)}
    assert run_entities <= set(got.entities)
    # Recorded live by the same engine on the same plant and commands: the same floats.
    for i in range(4):
        t, x = got.scalars[f"plant/state/x{i + 1}"]
        np.testing.assert_allclose(t, truth.t, atol=1e-9)
        np.testing.assert_array_equal(x, truth.x[:, i])
    for i in range(2):
        _, d = got.scalars[f"disturbance/true/d{i + 1}"]
        np.testing.assert_allclose(d, truth.d_true[:, i], rtol=0, atol=1e-12)
    # And it is the env's own episode: its state after each env step.
    np.testing.assert_allclose(xs[1:-1, 0], truth.x[1:, 0], rtol=0, atol=1e-9)


def test_an_episode_cut_short_by_a_reset_is_recorded_up_to_where_it_stopped(tmp_path):
    from trms_sim import recording as rc
    from trms_sim.envs import RecordEpisode

    env = RecordEpisode(
        TRMSEnv(EXP / "paper_step.toml", overrides=["run.duration_s=1.0"], control_period_s=0.001),
        tmp_path,
    )
    env.reset(seed=3)
    for _ in range(120):
        env.step(np.array([1.0, -2.0]))
    env.reset(seed=4)  # the first episode ends here, after 120 of its 1000 steps
    env.close()  # and the second, with no step, writes nothing
    (path,) = env.paths
    got = rc.read_contents(path)
    t, u = got.scalars["input/commanded/u1"]
    assert len(t) == 120 and t[-1] == pytest.approx(0.119, abs=1e-9)
    np.testing.assert_array_equal(u, 1.0)


class _Keeper:
    """A sink that keeps what the engine sends it."""

    def __init__(self):
        self.traj, self.logged, self.finished = None, [], None

    def start(self, traj, model=None):
        self.traj = traj

    def log(self, traj, start, stop):
        self.logged.append((start, stop))
        self.x = traj.x[start:stop].copy()

    def finish(self, status, failure):
        self.finished = (status, failure)

    def close(self):
        pass


def test_the_env_sends_an_episode_to_its_recorder_live_as_it_runs():
    # No replay: the engine the env steps hands each finished chunk (0.5 s) to the recorder
    # while the episode runs, and those rows are the states the agent's steps reached.
    env = TRMSEnv(EXP / "paper_step.toml", overrides=["run.duration_s=1.0"], control_period_s=0.001)
    keeper = _Keeper()
    env.recorder_factory = lambda: keeper
    _, info = env.reset(seed=5)
    xs = [info["x"]]
    for _ in range(600):
        _, _, terminated, truncated, info = env.step(np.array([1.0, -2.0]))
        xs.append(info["x"])
    assert not (terminated or truncated) and keeper.finished is None
    assert keeper.logged == [(0, 500)]
    np.testing.assert_array_equal(keeper.x, np.array(xs[:500]))
    for _ in range(400):
        *_, terminated, truncated, _ = env.step(np.array([1.0, -2.0]))
    assert truncated and keeper.finished == ("ok", None)
    assert keeper.logged == [(0, 500), (500, 1000)]


# ------------------------------------------------------------------ the reward cannot be gamed
def _episode_return(env: TRMSEnv, policy, reset=None) -> tuple[float, bool]:
    obs, info = env.reset(seed=0)
    if reset is not None:
        reset(info)
    total, done, terminated = 0.0, False, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += reward
        done = terminated or truncated
    return total, terminated


def test_the_shipped_controllers_outscore_every_constant_saturated_and_crashing_policy():
    # The whole paper step (10 s) at the env's default step (10 ms), each controller built
    # for that period as `trms run` builds it, fed the env's observation.
    from scipy.optimize import minimize

    from trms_sim.envs import ControllerPolicy

    over = ["run.control_period_s=0.01"]
    exp, _ = load_experiment(EXP / "paper_step.toml", over)
    env = TRMSEnv(EXP / "paper_step.toml", dtype=np.float64)
    assert env.control_period_steps == exp.control_period_steps == 10
    shipped = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for cc in exp.controllers:  # the IMPC and the DOB-MPC
            policy = ControllerPolicy(build_controller(exp, cc), env)
            shipped[cc.name], crashed = _episode_return(env, policy, policy.reset)
            assert not crashed
    worst_shipped = min(shipped.values())

    def constant(u):
        return _episode_return(env, lambda obs: np.asarray(u, dtype=float))[0]

    # Constants on a grid over the whole action box (its corners: the saturated ones)...
    grid = np.linspace(-15.0, 15.0, 5)
    best_grid = max(constant((a, b)) for a in grid for b in grid)
    # ... and the best constant a search finds, from the grid's best neighbourhood.
    res = minimize(
        lambda u: -constant(np.clip(u, -15, 15)),
        x0=[0.0, -2.5],
        method="Nelder-Mead",
        options={"maxfev": 20, "initial_simplex": [[0, -2.5], [3, -2.5], [0, 0.5]]},
    )
    best_constant = max(best_grid, -res.fun)
    # Saturated feedback: full thrust towards the reference on each axis (bang-bang).
    bang, _ = _episode_return(env, lambda o: 15.0 * np.sign(o[6:] - o[:2]))
    # The gaming policy: full tail thrust, the beam crashes at once.
    crash, crashed = _episode_return(env, lambda o: np.array([0.0, 15.0]))
    assert crashed
    n = env.max_episode_steps
    # Every step's reward lies in [-1, 0], so returns lie in [-n, 0]; the controllers keep
    # a mean step reward above -0.05, everything else scores far below them.
    assert -0.05 * n < worst_shipped < 0
    assert best_constant < worst_shipped - 0.3 * n
    assert bang < worst_shipped and crash < worst_shipped
    # Crashing is charged the worst reward for every step it skipped: at most the worst
    # return, -n, plus what it got before crashing (<= 0).
    assert crash <= -n + 20  # it crashed within the first 20 steps


def test_an_episode_that_crashes_never_returns_more_than_it_would_staying_up_at_worst():
    # Whenever a policy crashes, its return is at most that of having stayed up with the
    # worst step reward (-1) to the end: charged -1 for each step it did not run.
    env = TRMSEnv(EXP / "paper_step.toml", overrides=["run.duration_s=3.0"])
    rng = np.random.default_rng(3)
    for u2 in (15.0, -15.0, 8.0):
        env.reset(seed=0)
        total, k, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, info = env.step(np.array([rng.uniform(-15, 15), u2]))
            total += reward
            k += 1
            done = terminated or truncated
            if not done:
                assert -1.0 <= reward <= 0.0
        assert terminated, f"u2 = {u2} N was expected to crash the beam"
        assert total <= -(env.max_episode_steps - k) + 1e-12


# ------------------------------------------------------------------ Gymnasium's own checks
def test_the_spaces_are_float32_by_default_and_float64_on_request_and_both_pass_the_checker():
    for dtype in (np.float32, np.float64):
        env = TRMSEnv(EXP / "noisy_sensors.toml", overrides=["run.duration_s=0.5"], dtype=dtype)
        assert env.action_space.dtype == env.observation_space.dtype == dtype
        obs, _ = env.reset(seed=1)
        assert obs.dtype == dtype
        check_env(env, skip_render_check=True)
    assert TRMSEnv(EXP / "paper_step.toml").observation_space.dtype == np.float32


def test_the_env_step_is_the_action_repeat_of_10_ms_and_the_registry_knows_the_episode():
    env = gym.make(ENV_ID)
    base = env.unwrapped
    # paper_step.toml gives no control period: the env's default, 10 physics steps of 1 ms.
    assert base.control_period_steps == 10 and base.control_period_s == pytest.approx(0.01)
    assert env.metadata["render_fps"] == pytest.approx(100.0)
    assert env.spec.max_episode_steps == base.max_episode_steps == 1000
    assert gym.spec(RIG_ENV_ID).max_episode_steps == 4000  # rig_step: 40 s
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["t"] == pytest.approx(0.01, abs=1e-12)
    with pytest.raises(ValueError, match="whole multiple"):
        TRMSEnv(EXP / "paper_step.toml", control_period_s=0.0015)


def test_the_same_seed_and_actions_give_equal_data_as_gymnasiums_determinism_test_asks():
    from gymnasium.utils.env_checker import data_equivalence
    from gymnasium.utils.env_match import check_environments_match

    def make():
        return gym.make(ENV_ID, config="gust", overrides=["run.duration_s=9.0"])

    a, b = make(), make()
    check_environments_match(a, b, num_steps=300, seed=4, info_comparison="equivalence")
    # And by hand, with Gymnasium's data_equivalence, the first 30 steps' full 5-tuples.
    ra, rb = a.reset(seed=7), b.reset(seed=7)
    assert data_equivalence(ra, rb, exact=True)
    a.action_space.seed(7)
    for _ in range(30):
        u = a.action_space.sample() * 0.2
        assert data_equivalence(a.step(u), b.step(u), exact=True)


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_a_copy_of_an_env_mid_episode_continues_exactly_as_the_original(how):
    import copy
    import pickle

    from gymnasium.utils.env_checker import data_equivalence

    # Noisy sensors: the copy must also continue the noise stream where the original is.
    env = TRMSEnv("gust", overrides=["run.duration_s=9.0", "plant.measurement.x1.noise_std=0.001"])
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    hover = np.array([0.0, -2.54])  # about the tail thrust that holds the beam level [N]

    def action():
        return hover + rng.uniform(-0.5, 0.5, 2)

    for _ in range(40):
        env.step(action())
    twin = pickle.loads(pickle.dumps(env)) if how == "pickle" else copy.deepcopy(env)
    assert twin.plant is not env.plant and twin.plant.model is not env.plant.model
    np.testing.assert_array_equal(twin.plant.state, env.plant.state)
    for _ in range(60):
        u = action()
        out = env.step(u)
        assert not (out[2] or out[3])
        assert data_equivalence(out, twin.step(u), exact=True)
    # The unseeded reset draws the same next run seed from the copied np_random.
    assert env.reset()[1]["seed"] == twin.reset()[1]["seed"]


def test_info_reports_input_saturation_and_the_angle_limits_as_constraints():
    from trms_sim.envs import CONSTRAINT_LABELS

    env = TRMSEnv(EXP / "paper_step.toml", overrides=["run.max_abs_x2_rad=0.3"])
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([20.0, -3.0]))  # u1 beyond its 15 N bound
    g = info["constraint_values"]
    assert len(g) == len(CONSTRAINT_LABELS) == 8
    assert g[0] == pytest.approx(5.0) and g[1] == pytest.approx(-35.0)
    assert info["constraint_violation"] == 1
    np.testing.assert_array_equal(info["input_saturated"], [True, False])
    np.testing.assert_allclose(g[4:6], np.abs(info["x"][:2]) - [4 * math.pi, 0.3], atol=1e-12)
    _, _, _, _, info = env.step(np.array([1.0, -3.0]))
    assert info["constraint_violation"] == 0 and np.all(info["constraint_values"] <= 0)


def test_the_vectorised_reward_formula_gives_the_rewards_the_env_paid_step_by_step():
    # At one physics step per env step every state the reward reads is in info["x"]: the
    # reward's vectorised form (TrackingReward.episode_rewards) on the whole episode, and its
    # scalar form (physics_cost, rate_cost) per step, equal what the env paid.
    env = TRMSEnv(EXP / "paper_step.toml", overrides=["run.duration_s=2.5"], control_period_s=0.001)
    env.reset(seed=0)
    rng = np.random.default_rng(5)
    xs, ua, acts, rewards = [], [], [], []
    for _ in range(2500):
        u = np.array([rng.uniform(-20, 20), -2.54 + rng.uniform(-1, 1)])
        _, reward, terminated, truncated, info = env.step(u)
        assert not terminated
        xs.append(info["x"][:2])
        ua.append(info["u_applied"])
        acts.append(np.clip(u, -15, 15))
        rewards.append(reward)
    r = env.references[1:]
    want = env.reward.episode_rewards(np.array(xs), r, np.array(ua), np.array(acts), 1)
    np.testing.assert_allclose(rewards, want, rtol=1e-12, atol=1e-15)
    rw = env.reward
    du = np.array(acts[7]) - np.array(acts[6])
    one = -(rw.physics_cost(xs[7] - r[7], ua[7]) + rw.rate_cost(du)) / rw.total_weight
    assert rewards[7] == pytest.approx(one, rel=1e-12)


@pytest.mark.parametrize("config", ["noisy_sensors", "gust"])
def test_an_episode_after_reused_resets_equals_the_same_episode_of_a_fresh_env(config):
    # The env restarts its plant and engine at each reset instead of rebuilding them: an
    # episode after a cut-short one and a crashed one must be a fresh env's, bit for bit.
    from gymnasium.utils.env_checker import data_equivalence

    over = ["run.duration_s=9.0"]
    used, fresh = TRMSEnv(config, overrides=over), TRMSEnv(config, overrides=over)
    used.reset(seed=3)
    for _ in range(10):
        used.step(np.array([1.0, -2.0]))
    used.reset(seed=4)
    terminated = False
    while not terminated:  # full tail thrust: the beam crashes
        terminated = used.step(np.array([0.0, 15.0]))[2]
    assert data_equivalence(used.reset(seed=5), fresh.reset(seed=5), exact=True)
    rng = np.random.default_rng(2)
    for _ in range(50):
        u = np.array([0.0, -2.54]) + rng.uniform(-0.5, 0.5, 2)
        assert data_equivalence(used.step(u), fresh.step(u), exact=True)


def test_a_copy_made_between_unseeded_resets_draws_the_same_next_run_seeds():
    import copy
    import pickle

    env = TRMSEnv(overrides=["run.duration_s=0.1"])
    env.reset(seed=3)
    first = [env.reset()[1]["seed"] for _ in range(3)]  # from the generator reset(seed=3) made
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    ahead = [env.reset()[1]["seed"] for _ in range(70)]
    for twin in twins:
        assert [twin.reset()[1]["seed"] for _ in range(70)] == ahead
    # Seeded again, the same seeds come again; all 73 differ from one another.
    env.reset(seed=3)
    assert [env.reset()[1]["seed"] for _ in range(3)] == first
    assert len(set(first + ahead)) == 73


def test_an_unseeded_reset_draws_one_run_seed_from_np_random_as_gymnasiums_envs_use_it():
    # Gymnasium's convention: reset(seed=s) makes np_random = seeding.np_random(s); reset()
    # keeps it and the env draws what its episode needs from it. The truth is Gymnasium's
    # own seeding utility: each unseeded reset is one integers(2**31 - 1) draw further.
    from gymnasium.utils import seeding

    from trms_sim.envs.trms_env import RUN_SEED_BOUND

    env = TRMSEnv(overrides=["run.duration_s=0.1"])
    env.reset(seed=3)
    truth, seed = seeding.np_random(3)
    assert env.np_random_seed == seed == 3
    assert env.np_random.bit_generator.state == truth.bit_generator.state
    for _ in range(5):
        want = int(truth.integers(RUN_SEED_BOUND))
        assert env.reset()[1]["seed"] == want
        # np_random stands exactly where one draw leaves it: nothing drawn ahead.
        assert env.np_random.bit_generator.state == truth.bit_generator.state
    # A draw the user makes from np_random between resets moves the next run seed with it.
    env.np_random.random()
    truth.random()
    assert env.reset()[1]["seed"] == int(truth.integers(RUN_SEED_BOUND))


def test_the_rig_env_takes_control_voltages_within_2_5_v_and_steps_as_the_rig_plant_does():
    # The truth: the same config's rig plant stepped directly (Plant.step, 10 physics steps
    # per 10 ms env step, the voltage clipped to the rig's ±2.5 V), from the same state.
    from trms_sim.experiment import build_plant

    env = TRMSEnv("rig_step", overrides=["run.duration_s=0.5"])
    plant = build_plant(env.experiment, env.base_dir)
    assert env.plant.input_unit == plant.input_unit == "V"
    np.testing.assert_array_equal(env.action_space.low, [-2.5, -2.5])
    np.testing.assert_array_equal(env.action_space.high, [2.5, 2.5])
    assert env.action_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    plant.reset(x0=env.x0, seed=env._measurement_seed())
    np.testing.assert_array_equal(info["y_reset"], plant.measure())
    rng = np.random.default_rng(1)
    for _ in range(env.max_episode_steps):
        u = rng.uniform(-3.0, 3.0, 2)  # beyond ±2.5 V at times: the plant clips
        obs, _, terminated, truncated, info = env.step(u.astype(np.float32))
        u_env = u.astype(np.float32).astype(float)
        for _ in range(env.control_period_steps):
            plant.step(u_env)
        np.testing.assert_allclose(info["x"], plant.state, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(info["u_applied"], np.clip(u_env, -2.5, 2.5))
        np.testing.assert_array_equal(info["input_saturated"], np.abs(u_env) > 2.5)
        np.testing.assert_allclose(obs[:6], plant.measure(), rtol=0, atol=1e-6)  # float32
        assert not terminated
    assert truncated
    # The rotor speeds respond to the voltages: the rig's motors ran, not a thrust model.
    assert np.all(np.isfinite(plant.rotor_speed)) and np.any(plant.rotor_speed != 0.0)


def test_the_env_and_the_batch_refuse_a_control_period_by_the_engines_one_check():
    from trms_sim.batch import run_batch
    from trms_sim.engine.checks import LoopInputError, check_period
    from trms_sim.plant import Plant

    for bad in (0, 2.5):
        with pytest.raises(LoopInputError) as engine:
            check_period(bad)
        with pytest.raises(LoopInputError) as batch:
            run_batch([Plant("trms")], [object()], [lambda t: t], 1.0, control_period_steps=bad)
        assert str(batch.value) == str(engine.value)
    # The env's period in seconds: the config's test of a whole multiple of the timestep.
    with pytest.raises(ValueError, match="whole multiple of the timestep 0.001 s"):
        TRMSEnv(control_period_s=0.0015)
    with pytest.raises(ConfigError, match="run.control_period_s: 0.0015 s is not a whole"):
        TRMSEnv(overrides=["run.control_period_s=0.0015"])

"""The native vector env (`TRMSVectorEnv`) against K single envs under Gymnasium's own vector env.

The truth is Gymnasium's ``SyncVectorEnv`` of K ``gymnasium.make`` envs (its own autoreset,
``TimeLimit`` and info batching): the native env, stepped with the same seeds and actions,
must give the same 5-tuples exactly (``data_equivalence(..., exact=True)``, the check
Gymnasium's own vector tests use between its vector implementations), across terminations,
truncations and autoresets.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium", reason="needs the gym extra: pip install -e '.[gym]'")

from gymnasium.utils.env_checker import data_equivalence  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402

from trms_sim.envs import ENV_ID, RIG_ENV_ID, TRMSVectorEnv  # noqa: E402
from trms_sim.envs.vector import VectorEnvInputError  # noqa: E402
from trms_sim.errors import BadInputError  # noqa: E402

EXP = Path(__file__).resolve().parent.parent / "experiments"


def _pair(k: int, **kwargs):
    native = gym.make_vec(ENV_ID, num_envs=k, vectorization_mode="vector_entry_point", **kwargs)
    sync = gym.make_vec(ENV_ID, num_envs=k, vectorization_mode="sync", **kwargs)
    return native, sync


def _differences(a, b) -> list[str]:
    names = ["obs", "rewards", "terminations", "truncations"]
    pairs = zip(names[: len(a) - 1], a[:-1], b[:-1], strict=True)  # all but the info
    out = [n for n, x, y in pairs if not data_equivalence(x, y, exact=True)]
    info_a, info_b = a[-1], b[-1]
    for key in sorted(set(info_a) | set(info_b)):
        if not data_equivalence(info_a.get(key), info_b.get(key), exact=True):
            out.append(f"info[{key!r}]")
    return out


def _compare(native, sync, steps: int, k: int, crash_every: int) -> dict[str, int]:
    """Step both with the same random (some saturated, some crashing) actions; count the ends."""
    rng = np.random.default_rng(3)
    assert _differences(native.reset(seed=5), sync.reset(seed=5)) == []
    ends = {"terminated": 0, "truncated": 0}
    for t in range(steps):
        act = rng.uniform(-4.0, 4.0, (k, 2)).astype(np.float32)
        act[t % k] *= 5.0  # beyond the ±15 N actuator range: the plant clips, info says so
        if crash_every and t % crash_every == 0:
            act[:, 1] = 15.0  # full tail thrust: the pitch runs away, episodes terminate
        a, b = native.step(act), sync.step(act)
        assert _differences(a, b) == [], f"step {t}"
        ends["terminated"] += int(a[2].sum())
        ends["truncated"] += int(a[3].sum())
    return ends


@pytest.mark.parametrize(
    "config, overrides, max_steps, steps, crash_every",
    [
        # The paper step: crashes terminate copies mid-period, short episodes truncate.
        ("paper_step", ["run.duration_s=0.3"], None, 90, 7),
        # Noisy sensors (a noise draw per read) and Gymnasium's TimeLimit before the end.
        ("noisy_sensors", ["run.duration_s=0.5"], 23, 60, 4),
        # Random gusts (rebuilt per run seed) past a 4096-step block of sampled torques.
        (
            "gust",
            ["run.duration_s=4.3", "run.max_abs_x2_rad=1e3", "run.max_abs_rate_rad_s=1e6"],
            None,
            440,
            0,
        ),
    ],
)
def test_the_native_vector_env_equals_k_single_envs_with_the_same_seeds_and_actions(
    config, overrides, max_steps, steps, crash_every
):
    k = 3
    kwargs = {"config": config, "overrides": overrides}
    if max_steps is not None:
        kwargs["max_episode_steps"] = max_steps
    native, sync = _pair(k, **kwargs)
    assert isinstance(native.unwrapped, TRMSVectorEnv)
    ends = _compare(native, sync, steps, k, crash_every)
    # The comparison covered the episode ends it claims to (else it proves less).
    assert ends["truncated"] >= k
    if crash_every:
        assert ends["terminated"] >= 1
    native.close()
    sync.close()


def test_make_vec_gives_the_native_env_with_float32_spaces_and_next_step_autoreset():
    vec = gym.make_vec(ENV_ID, num_envs=4, overrides=["run.duration_s=0.1"])
    env = vec.unwrapped
    assert isinstance(env, TRMSVectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.single_observation_space.dtype == np.float32
    assert env.single_action_space.dtype == np.float32
    assert env.observation_space.shape == (4, 8) and env.action_space.shape == (4, 2)
    obs, _ = vec.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    obs, rew, term, trunc, _ = vec.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert rew.dtype == np.float64 and term.dtype == np.bool_ and trunc.dtype == np.bool_
    assert np.all((rew <= 0.0) & (rew >= -1.0))
    vec.close()


def test_unseeded_resets_of_the_native_vector_env_differ_between_copies_and_seeded_repeat():
    vec = gym.make_vec(ENV_ID, num_envs=3, config="noisy_sensors", overrides=["run.duration_s=0.1"])
    obs, info = vec.reset()
    assert len(set(info["seed"].tolist())) == 3
    # The rate gyros' noise (0.02 rad/s) makes the first reads differ between the copies.
    assert len({float(v) for v in obs[:, 2]}) == 3
    a, b = vec.reset(seed=11), vec.reset(seed=11)
    assert data_equivalence(a, b, exact=True)
    assert a[1]["seed"].tolist() == [11, 12, 13]
    # A seed drawn with numpy is one seed too, as a Python int is (not a list of seeds).
    c = vec.reset(seed=np.int64(11))
    assert data_equivalence(a, c, exact=True)
    vec.close()


def test_a_reset_mask_resets_only_the_copies_it_selects():
    vec = TRMSVectorEnv(3, "noisy_sensors", overrides=["run.duration_s=0.2"])
    vec.reset(seed=0)
    for _ in range(4):
        obs, *_ = vec.step(np.full((3, 2), 2.0, dtype=np.float32))
    mask = np.array([False, True, False])
    obs2, info = vec.reset(seed=[None, 40, None], options={"reset_mask": mask})
    assert info["_seed"].tolist() == [False, True, False] and info["seed"][1] == 40
    np.testing.assert_array_equal(obs2[[0, 2]], obs[[0, 2]])  # the others did not move
    assert vec.k.tolist() == [40, 0, 40]
    vec.close()


def test_bad_actions_are_refused_with_a_clear_error():
    vec = TRMSVectorEnv(2, overrides=["run.duration_s=0.1"])
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 2)))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(2, 2\) finite"):
        vec.step(np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"\(2, 2\) finite"):
        vec.step(np.zeros((3, 2)))
    vec.close()
    with pytest.raises(VectorEnvInputError, match="autoreset_mode 'next' unknown; allowed: "):
        TRMSVectorEnv(2, autoreset_mode="next")


def test_the_vector_env_refuses_the_rig_naming_the_config_key_and_what_is_allowed():
    # The rig's motors step in Python between mj_step1 and mj_step2: no rollout steps them.
    with pytest.raises(VectorEnvInputError) as err:
        TRMSVectorEnv(2, str(EXP / "rig_step.toml"))
    msg = str(err.value)
    assert isinstance(err.value, BadInputError)  # the CLI's exit code 2: bad input
    assert "\n" not in msg
    assert msg.startswith("plant.rig (plant.model = 'trms_rig'): TRMSVectorEnv cannot step")
    assert "allowed: a plant without [plant.rig]" in msg
    assert "vectorization_mode='sync'" in msg
    with pytest.raises(gym.error.Error, match="vector entry point"):
        gym.make_vec(RIG_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    # What the message offers works: Gymnasium's SyncVectorEnv of single rig envs.
    sync = gym.make_vec(RIG_ENV_ID, num_envs=2, vectorization_mode="sync")
    obs, _ = sync.reset(seed=0)
    obs, *_ = sync.step(np.full((2, 2), 2.5, dtype=np.float32))
    assert obs.shape == (2, 8) and np.all(np.isfinite(obs))
    sync.close()


_MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED]


def _mode_pair(k: int, mode: AutoresetMode, **kwargs):
    native = gym.make_vec(
        ENV_ID, num_envs=k, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    sync = gym.make_vec(
        ENV_ID,
        num_envs=k,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
        **kwargs,
    )
    return native, sync


@pytest.mark.parametrize("mode", _MODES, ids=lambda m: m.value)
@pytest.mark.parametrize(
    "config, overrides, max_steps",
    [
        ("paper_step", ["run.duration_s=0.3"], None),  # crashes mid-period and truncations
        ("noisy_sensors", ["run.duration_s=0.5"], 23),  # a noise draw per read; TimeLimit
    ],
)
def test_every_autoreset_mode_gives_gymnasiums_sync_vector_env_results_exactly(
    mode, config, overrides, max_steps
):
    # The truth: SyncVectorEnv of K TRMSEnv in the same mode, the same seeds and actions;
    # the tolerance: none (data_equivalence exact, bit for bit, info and final_info included).
    k = 3
    kwargs = {"config": config, "overrides": overrides}
    if max_steps is not None:
        kwargs["max_episode_steps"] = max_steps
    native, sync = _mode_pair(k, mode, **kwargs)
    assert native.unwrapped.metadata["autoreset_mode"] is mode
    assert sync.metadata["autoreset_mode"] is mode
    assert _differences(native.reset(seed=5), sync.reset(seed=5)) == []
    rng = np.random.default_rng(3)
    ends = 0
    for t in range(70):
        act = rng.uniform(-4.0, 4.0, (k, 2)).astype(np.float32)
        if t % 6 == 0:
            act[:, 1] = 15.0  # full tail thrust: the pitch runs away, episodes terminate
        a, b = native.step(act), sync.step(act)
        assert _differences(a, b) == [], f"step {t}"
        done = a[2] | a[3]
        ends += int(done.sum())
        if mode is AutoresetMode.SAME_STEP and done.any():
            assert a[4]["_final_obs"].tolist() == done.tolist()
            assert "final_info" in a[4] and a[4]["seed"][done].size == done.sum()
        if mode is AutoresetMode.DISABLED and done.any():
            # No autoreset: a step before the reset is refused (SyncVectorEnv asserts).
            with pytest.raises(RuntimeError, match="reset_mask"):
                native.step(act)
            opts = {"reset_mask": done}
            ra = native.reset(options=dict(opts))
            rb = sync.reset(options=dict(opts))
            assert _differences(ra, rb) == [], f"reset after step {t}"
    assert ends >= k  # the comparison went through the episode ends it claims to
    native.close()
    sync.close()


def test_a_vector_env_seeded_with_one_int_seeds_copy_i_with_seed_plus_i_as_gymnasium_does():
    # Gymnasium's SyncVectorEnv resets sub-env i with seed + i, and an unseeded (auto)reset
    # draws from the sub-env's own np_random: the native env's copies must hold the same
    # generators at the same positions, step after step.
    k = 3
    native, sync = _pair(k, config="noisy_sensors", overrides=["run.duration_s=0.05"])
    _, ia = native.reset(seed=21)
    _, ib = sync.reset(seed=21)
    assert ia["seed"].tolist() == ib["seed"].tolist() == [21, 22, 23]

    def states(vec):
        envs = vec.unwrapped.members if vec is native else [e.unwrapped for e in vec.envs]
        return [e.np_random.bit_generator.state for e in envs]

    assert states(native) == states(sync)
    seeds = set()
    for _ in range(20):  # 5 env steps an episode: 3 autoresets of every copy
        a = native.step(np.zeros((k, 2), dtype=np.float32))
        assert _differences(a, sync.step(np.zeros((k, 2), dtype=np.float32))) == []
        assert states(native) == states(sync)
        if "seed" in a[4]:
            seeds.update(a[4]["seed"][a[4]["_seed"]].tolist())
    assert len(seeds) == 3 * k  # the autoresets' run seeds all differ
    native.close()
    sync.close()


def test_a_copy_of_the_vector_env_mid_episode_continues_exactly_as_the_original():
    import copy
    import pickle

    # Random gusts from 8 s, sampled in blocks of 4096 steps on a path whose draw depends on
    # how it grew, and sensor noise: the copies must continue both streams where the
    # original is, and the autoreset's np_random draw.
    over = [
        "run.duration_s=12.4",
        "run.max_abs_x2_rad=1e3",
        "run.max_abs_rate_rad_s=1e6",
        "plant.measurement.x1.noise_std=0.001",
    ]
    k = 2
    env = TRMSVectorEnv(k, "gust", overrides=over)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    hover = np.array([0.0, -2.54])  # about the tail thrust that holds the beam level [N]

    def action():
        return (hover + rng.uniform(-0.5, 0.5, (k, 2))).astype(np.float32)

    for _ in range(830):  # to 8.3 s: the third block (from 8.192 s) drawn, the fourth not
        env.step(action())
    twins = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    for twin in twins:
        assert twin.pool is not env.pool and twin.members[0].plant is not env.members[0].plant
        np.testing.assert_array_equal(twin.STATE, env.STATE)
    ends = 0
    for t in range(420):  # past 12.288 s (the fourth block), the truncation and an autoreset
        u = action()
        a = env.step(u)
        for twin in twins:
            assert data_equivalence(a, twin.step(u), exact=True), f"step {t}"
        ends += int(a[3].sum())
    assert ends == k
    for vec in [env, *twins]:
        vec.close()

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


def test_bad_actions_and_a_rig_plant_are_refused_with_a_clear_error():
    vec = TRMSVectorEnv(2, overrides=["run.duration_s=0.1"])
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 2)))
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(2, 2\) finite"):
        vec.step(np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"\(2, 2\) finite"):
        vec.step(np.zeros((3, 2)))
    vec.close()
    with pytest.raises(ValueError, match="rig plant cannot run in a batch"):
        TRMSVectorEnv(2, str(EXP / "rig_step.toml"))
    with pytest.raises(gym.error.Error, match="vector entry point"):
        gym.make_vec(RIG_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")

"""Gymnasium environments of the TRMS (``pip install trms-sim[gym]``).

Importing this package registers ``trms_sim/TRMS-v0`` (:class:`TRMSEnv` on the paper step) and
``trms_sim/TRMSRig-v0`` (the same on the rig plant, ``experiments/rig_step.toml``); both take
``config=`` for any other experiment: a TOML file, or a shipped experiment's name as
``trms run`` takes them (``config="gust"``, from any folder).
``gymnasium.make_vec("trms_sim/TRMS-v0", num_envs=K)`` gives the native vector env
:class:`TRMSVectorEnv` (K plants in lockstep on ``mujoco.rollout``). Gymnasium 1.x has
no plugin entry points any more (0.26-0.29 had the ``gymnasium.envs`` group); its
``module:id`` form imports the package itself, so without an import either works::

    gymnasium.make("trms_sim.envs:trms_sim/TRMS-v0", config="gust")
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # the core install has no gymnasium: say which extra brings it
    raise ImportError(
        "trms_sim.envs needs the 'gym' extra (Gymnasium): pip install trms-sim[gym]"
    ) from exc

from trms_sim.envs.policy import ControllerPolicy
from trms_sim.envs.record import RecordEpisode
from trms_sim.envs.reward import TrackingReward
from trms_sim.envs.trms_env import (
    CONSTRAINT_LABELS,
    DEFAULT_CONFIG,
    DEFAULT_CONTROL_PERIOD_S,
    OBSERVATION_LABELS,
    RIG_DEFAULT_CONFIG,
    TRMSEnv,
    episode_steps,
)
from trms_sim.envs.vector import TRMSVectorEnv

__all__ = [
    "ENV_ID",
    "RIG_ENV_ID",
    "TRMSEnv",
    "TRMSVectorEnv",
    "OBSERVATION_LABELS",
    "DEFAULT_CONFIG",
    "RIG_DEFAULT_CONFIG",
    "register_envs",
    "RecordEpisode",
    "ControllerPolicy",
    "TrackingReward",
    "CONSTRAINT_LABELS",
    "DEFAULT_CONTROL_PERIOD_S",
]

ENV_ID = "trms_sim/TRMS-v0"
"""The Gymnasium id of :class:`TRMSEnv` on the paper's plant (``experiments/paper_step.toml``)."""
RIG_ENV_ID = "trms_sim/TRMSRig-v0"
"""The Gymnasium id of :class:`TRMSEnv` on the rig plant (``experiments/rig_step.toml``)."""


def register_envs() -> None:
    """Register both ids with Gymnasium (idempotent: a second call is a no-op).

    ``max_episode_steps`` is the default config's episode at its env step (paper step:
    10 s / 10 ms = 1000); give ``gymnasium.make(..., max_episode_steps=None)`` (or the
    episode's own length) with a ``config=`` of another duration. The env also truncates
    itself at ``run.duration_s``.
    """
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="trms_sim.envs.trms_env:TRMSEnv",
            vector_entry_point="trms_sim.envs.vector:TRMSVectorEnv",
            max_episode_steps=episode_steps(DEFAULT_CONFIG),
        )
    if RIG_ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=RIG_ENV_ID,
            entry_point="trms_sim.envs.trms_env:TRMSEnv",
            kwargs={"config": str(RIG_DEFAULT_CONFIG)},
            max_episode_steps=episode_steps(RIG_DEFAULT_CONFIG),
        )


register_envs()

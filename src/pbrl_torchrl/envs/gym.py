"""Gymnasium environments for a population, through TorchRL's ``GymWrapper``.

One ``SyncVectorEnv`` holds ``n_members * envs_per_member`` copies; member ``i`` owns the
contiguous block ``[i * k, (i + 1) * k)`` (see :func:`pbrl_torchrl.population.as_member_major`).
``SyncVectorEnv`` rather than ``GymEnv(num_envs=...)``'s ``AsyncVectorEnv``: on a 2-core machine the
subprocess round trips cost more than they parallelise (measured in ``benchmarks/``).
"""

from __future__ import annotations

import logging
import warnings

import gymnasium as gym
from torchrl.envs import (
    ActionScaling,
    Compose,
    DoubleToFloat,
    EnvBase,
    GymWrapper,
    RewardSum,
    StepCounter,
    TransformedEnv,
)


def make_gym_env(env_id: str, *, num_envs: int, device: str = "cpu", seed: int | None = None, **make_kwargs) -> EnvBase:
    """A TorchRL env over ``num_envs`` gymnasium ``env_id`` copies, float32 observations, with
    ``episode_reward`` and ``step_count`` tracked for fitness and logging. Continuous actions are
    scaled from [-1, 1]; a ``Discrete`` space's are one-hot (TorchRL's ``OneHot``, PPO only)."""
    discrete = _check_actions(env_id, gym.make(env_id, **make_kwargs))
    vector = gym.vector.SyncVectorEnv(
        [lambda: gym.make(env_id, **make_kwargs) for _ in range(num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    # GymWrapper announces its automatic info-spec probe at INFO level on every construction.
    torchrl_logger = logging.getLogger("torchrl")
    previous = torchrl_logger.level
    torchrl_logger.setLevel(logging.WARNING)
    try:
        base = GymWrapper(vector, device=device)
    finally:
        torchrl_logger.setLevel(previous)
    with warnings.catch_warnings():  # torchrl notes that it unwraps nested TransformedEnvs; nothing is nested here
        warnings.filterwarnings("ignore", message="Nested TransformedEnvs")
        scaling = [] if discrete else [ActionScaling()]
        env = TransformedEnv(base, Compose(DoubleToFloat(), *scaling, RewardSum(), StepCounter()))
    if seed is not None:
        env.set_seed(seed)
    return env


def _check_actions(env_id: str, probe) -> bool:
    """Whether the action space is ``Discrete`` (one-hot actions); otherwise it must be a bounded
    ``Box``, which the policies reach from [-1, 1]."""
    import numpy as np

    try:
        space = probe.action_space
    finally:
        probe.close()
    if isinstance(space, gym.spaces.Discrete):
        return True
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(
            f"gym:{env_id} has a {type(space).__name__} action space ({space}); supported are continuous "
            "(Box) action spaces, which PPO, SAC and DDPG reach from [-1, 1], and Discrete ones (PPO)"
        )
    if not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
        raise ValueError(
            f"gym:{env_id} has an unbounded action space ({space}); actions are scaled from [-1, 1], "
            "so every action dimension needs finite bounds"
        )
    return False

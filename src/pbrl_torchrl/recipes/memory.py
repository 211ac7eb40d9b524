"""Refuse a run that cannot fit in memory before allocating it, with the estimate in the message.

Without this, ``population.size=10**7`` builds envs for most of a minute and dies in a
``MemoryError`` (or the OOM killer). The estimate is deliberately simple and on the high side:

- envs: ``n * k`` times a per-env cost measured on this machine (RSS growth per env after a short
  rollout, 2026-12-16): gymnasium MuJoCo envs ~1.1 MiB each (every env owns its model and data),
  gymnasium classic-control envs ~7 KiB, the batched engine 10-40 KiB (Humanoid the largest);
- networks: per member, every parameter 5 times (weights, gradient, two Adam moments, a spare for
  targets and copies), 4 bytes each;
- the rollout batch: ``n * k * horizon`` frames of observations, next observations, actions and a
  handful of scalars, held about 3 times (collector output, advantages, minibatches);
- off-policy replay: ``n * buffer_size`` transitions of observation, next observation, action and
  scalars.
"""

from __future__ import annotations

from dataclasses import dataclass

from pbrl_torchrl.objectives.settings import OffPolicySettings
from pbrl_torchrl.recipes.config import ConfigError, RunConfig

__all__ = ["MemoryEstimate", "available_bytes", "check_env_memory", "check_population_memory", "env_bytes_per_env"]

_MIB = 2**20
_GYM_MUJOCO_IDS = (
    "Ant",
    "HalfCheetah",
    "Hopper",
    "Humanoid",
    "InvertedDoublePendulum",
    "InvertedPendulum",
    "Pusher",
    "Reacher",
    "Swimmer",
    "Walker2d",
)


def available_bytes() -> int:
    """Memory this process can still allocate without swapping (``MemAvailable``)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import os

    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def env_bytes_per_env(env_name: str) -> int:
    if env_name.startswith("gym:"):
        return int(1.2 * _MIB) if env_name[4:].startswith(_GYM_MUJOCO_IDS) else 16 * 1024
    if env_name.startswith("dmc:"):
        return int(1.2 * _MIB)  # one MuJoCo physics per env, like gymnasium's MuJoCo envs
    return 64 * 1024


@dataclass
class MemoryEstimate:
    parts: dict[str, int]

    @property
    def total(self) -> int:
        return sum(self.parts.values())

    def describe(self) -> str:
        return ", ".join(f"{k} {_gib(v)}" for k, v in self.parts.items() if v)


def _gib(b: float) -> str:
    return f"{b / 2**30:.2f} GiB" if b >= 2**28 else f"{b / _MIB:.0f} MiB"


def _refuse_if_too_big(estimate: MemoryEstimate, what: str) -> None:
    free = available_bytes()
    if estimate.total > 0.9 * free:
        raise ConfigError(
            f"{what} needs about {_gib(estimate.total)} ({estimate.describe()}) but this machine has "
            f"{_gib(free)} available; reduce population.size, env.envs_per_member, the horizon, the "
            "network widths or the replay buffer_size"
        )


def check_env_memory(cfg: RunConfig) -> None:
    """Before the envs are built: ``n * k`` envs must fit."""
    n, k = cfg.population.size, cfg.env.envs_per_member
    _refuse_if_too_big(
        MemoryEstimate({"envs": n * k * env_bytes_per_env(cfg.env.name)}),
        f"population.size={n} x env.envs_per_member={k} envs",
    )


def _mlp_params(sizes: list[int]) -> int:
    return sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))


def population_estimate(cfg: RunConfig, obs_dim: int, action_dim: int) -> MemoryEstimate:
    n, k, s = cfg.population.size, cfg.env.envs_per_member, cfg.algorithm_settings
    hidden = list(s.hidden)
    off_policy = isinstance(s, OffPolicySettings)  # by the section's type: plugin algorithms are sized too
    if not off_policy:  # an actor and a state-value critic, as PPO
        params = _mlp_params([obs_dim, *hidden, action_dim]) + _mlp_params([obs_dim, *hidden, 1])
    else:
        actor = _mlp_params([obs_dim, *hidden, 2 * action_dim])
        critic = _mlp_params([obs_dim + action_dim, *hidden, 1])
        params = 2 * actor + 4 * critic  # online and target actor, two critics and their targets
    frames = n * k * cfg.horizon
    parts = {
        "networks": n * params * 5 * 4,
        "rollout": frames * (2 * obs_dim + 3 * action_dim + 16) * 4 * 3,
    }
    if off_policy:
        parts["replay"] = n * s.buffer_size * (2 * obs_dim + action_dim + 8) * 4
    return MemoryEstimate(parts)


def check_population_memory(cfg: RunConfig, obs_dim: int, action_dim: int) -> None:
    """After the envs are built (their dims known), before the population is: it must fit too."""
    _refuse_if_too_big(population_estimate(cfg, obs_dim, action_dim), f"the {cfg.algorithm} population")

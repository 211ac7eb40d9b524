"""Deterministic evaluation of a population: what ranks members (``population.fitness.source:
evaluation``), what ``pbrl export --member best`` picks and what a campaign finally scores.

``evaluate_members`` plays one deterministic episode per env, ``episodes_per_member`` envs per
member, all in one batched env. The rest of this module is the fitness source built on it.

Training episodes are played with each member's exploration noise (PPO's Gaussian, DDPG's
action noise, SAC's sampling), so a fitness measured on them favours the member with the least
noise: the campaigns in docs/results.md saw PBT drive PPO's actor_variance and DDPG's sigma_min
to the floors of their ranges. This evaluator scores what the exported policy will do instead.

At every evolution each member plays ``population.fitness.episodes`` episodes with its
deterministic policy (``algo.policy(deterministic=True)``: PPO's mean action, SAC's tanh of the
mean, DDPG's actor without noise), in fresh envs of the run's task. All members play the same
episode seeds (common random numbers: the ranking compares policies, not start states), and each
evolution draws new ones, so PBT cannot overfit one set of starts. The seeds are far from the
training seeds and from the campaigns' final evaluation seed (1000003), which stays held out.
The RNG streams are restored afterwards: an evaluation changes nothing in the training.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import torch

from pbrl_torchrl.recipes.rng import rng_state, set_rng_state

__all__ = ["FITNESS_EVALUATION_SEED", "DeterministicFitness", "episode_step_limit", "evaluate_members", "fitness_seed"]


@torch.no_grad()
def evaluate_members(
    algo, cfg, episodes_per_member: int = 16, seed: int = 0, env_kwargs: dict | None = None
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """``(success rate or None, mean episode return)`` per member: one deterministic episode in
    each of ``episodes_per_member`` envs seeded by ``seed``. The success rate is None where the
    task declares no success key (gymnasium, dm_control, the locomotion tasks)."""
    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.envs.registry import task_info
    from pbrl_torchrl.recipes.builders import env_kwargs as task_kwargs

    name = cfg.env.name
    n = algo.num_members
    env = make_env(name, num_envs=n * episodes_per_member, seed=seed, **dict(task_kwargs(cfg), **(env_kwargs or {})))
    policy = algo.policy(deterministic=True)
    td = env.reset()
    key = task_info(name).get("success_key")
    score = torch.zeros(n * episodes_per_member)
    ret = torch.zeros(n * episodes_per_member)
    ended = torch.zeros(n * episodes_per_member, dtype=torch.bool)
    for _ in range(episode_step_limit(env, name)):
        td = policy(td)
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        done = nxt["done"].flatten() & ~ended
        if key is not None:
            score = torch.where(done, nxt.get(key).flatten().float(), score)
        episode_return = nxt.get("episode_reward", None)  # every shipped env tracks it; a plugin env may not
        if episode_return is not None:
            ret = torch.where(done, episode_return.flatten().float(), ret)
        ended |= done
        if bool(ended.all()):
            break
    env.close()
    rates = (score > 0).float().reshape(n, -1).mean(1) if key is not None else None
    return rates, ret.reshape(n, -1).mean(1)


def episode_step_limit(env, name: str, default: int = 100_000) -> int:
    """Steps after which every episode of ``env`` has ended: the engine's time limit, the
    gymnasium spec's ``max_episode_steps``, else ``default`` (loops stop once all episodes end)."""
    base = getattr(env, "base_env", env)
    limit = getattr(base, "max_episode_steps", None)
    if isinstance(limit, int):
        return limit
    if name.startswith("gym:"):
        import gymnasium as gym

        return gym.spec(name[4:]).max_episode_steps or default
    return default


#: offset of the per-evolution evaluation seeds from the run's env seed
FITNESS_EVALUATION_SEED = 2_000_000


def fitness_seed(env_seed: int, evolution: int) -> int:
    """The episode seed of evolution number ``evolution`` (0-based) of a run whose envs use ``env_seed``."""
    return FITNESS_EVALUATION_SEED + int(env_seed) + int(evolution)


class DeterministicFitness:
    """``() -> [n] float64``: every member's mean return over ``episodes`` deterministic episodes.

    Args:
        algo: the population (this process's members).
        cfg: the config that built ``algo`` (over ranks: the rank's own, whose env seed is the
            whole run's plus a rank stride, so every rank must be given the run's ``env_seed``).
        episodes: episodes per member.
        env_seed: the whole run's env seed (the same on every rank).
        evolution: ``() -> int``, the number of evolutions so far (a resumed run continues the seeds).
    """

    def __init__(self, algo: Any, cfg: Any, episodes: int, env_seed: int, evolution: Callable[[], int]) -> None:
        self.algo = algo
        self.cfg = cfg
        self.episodes = int(episodes)
        self.env_seed = int(env_seed)
        self.evolution = evolution
        self.last_seconds = 0.0

    def __call__(self) -> torch.Tensor:
        start = time.perf_counter()
        saved = rng_state()
        try:
            _, returns = evaluate_members(self.algo, self.cfg, self.episodes, seed=fitness_seed(self.env_seed, self.evolution()))
        finally:
            set_rng_state(saved)
        self.last_seconds = time.perf_counter() - start
        return returns.double()

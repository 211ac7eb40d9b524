"""``population.fitness.source: evaluation``: members ranked by deterministic episodes, not training ones.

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

from typing import Any, Callable

import torch

from pbrl_torchrl.recipes.rng import rng_state, set_rng_state

__all__ = ["FITNESS_EVALUATION_SEED", "DeterministicFitness", "fitness_seed"]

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
        import time

        from pbrl_torchrl.deploy.export import evaluate_members

        start = time.perf_counter()
        saved = rng_state()
        try:
            _, returns = evaluate_members(self.algo, self.cfg, self.episodes, seed=fitness_seed(self.env_seed, self.evolution()))
        finally:
            set_rng_state(saved)
        self.last_seconds = time.perf_counter() - start
        return returns.double()

"""Deterministic evaluation of a population: what ranks members (``population.fitness.source:
evaluation``), what ``pbrl export --member best`` picks and what a campaign finally scores.

``evaluate_members`` plays one deterministic episode per env, ``episodes_per_member`` envs per
member, all in one batched env (``play_episodes``, which ``pbrl evaluate`` plays too). The rest of
this module is the fitness source built on it.

Training episodes are played with each member's exploration noise (PPO's Gaussian, DDPG's
action noise, SAC's sampling), so a fitness measured on them favours the member with the least
noise: the campaigns in docs/results.md saw PBT drive PPO's actor_variance and DDPG's sigma_min
to the floors of their ranges. This evaluator scores what the exported policy will do instead.

At every evolution each member plays ``population.fitness.episodes`` episodes with its
deterministic policy (``algo.policy(deterministic=True)``: PPO's mean action, SAC's tanh of the
mean, DDPG's actor without noise), in envs of the run's task built at the first evaluation and
reset with each evolution's seeds (``EvaluationEnvs``). All members play the same
episode seeds (common random numbers: the ranking compares policies, not start states), and each
evolution draws new ones, so PBT cannot overfit one set of starts. The seeds are far from the
training seeds and from the campaigns' final evaluation seed (1000003), which stays held out.
The RNG streams are restored afterwards: an evaluation changes nothing in the training.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from pbrl_torchrl.recipes.rng import rng_state, set_rng_state

__all__ = [
    "END_RANKING_OFFSET",
    "FITNESS_EVALUATION_SEED",
    "DeterministicFitness",
    "EvaluationEnvs",
    "end_ranking_seed",
    "episode_step_limit",
    "evaluate_members",
    "fitness_seed",
    "play_episodes",
    "succeeded",
]


def succeeded(success: torch.Tensor) -> torch.Tensor:
    """Which episodes count as a success: the task's success value at the episode's end is above 0
    (a flag, or Shadow Hand's count of consecutive successes). The one threshold that the fitness,
    ``pbrl export --member best`` and ``pbrl evaluate``'s table share."""
    return success > 0


@torch.no_grad()
def evaluate_members(
    algo,
    cfg,
    episodes_per_member: int = 16,
    seed: int = 0,
    env_kwargs: dict | None = None,
    envs: EvaluationEnvs | None = None,
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """``(success rate or None, mean episode return in float64)`` per member (on the CPU): one deterministic
    episode in each of ``episodes_per_member`` envs seeded by ``seed``. The success rate is None
    where the task declares no success key (gymnasium, dm_control, the locomotion tasks).

    The envs are on the run's training device and physics (``env.device``,
    ``env.physics``), where the population's weights already are: a GPU run evaluates on its GPU
    instead of stepping ``n * episodes_per_member`` CPU simulations at every evolution.
    ``envs``: an :class:`EvaluationEnvs` to play in (kept open), instead of envs built for this call."""
    from pbrl_torchrl.envs.registry import task_info

    name = cfg.env.name
    own = envs is None
    if own:
        envs = EvaluationEnvs(cfg, algo.num_members * episodes_per_member, env_kwargs)
    try:
        env = envs.seeded(seed)
        success, returns = play_episodes(
            env, algo.policy(deterministic=True), task_info(name).get("success_key"), episode_step_limit(env, name)
        )
    finally:
        if own:
            envs.close()
    per_member = algo.num_members, episodes_per_member
    rates = succeeded(success).float().reshape(per_member).mean(1) if success is not None else None
    return rates, returns.reshape(per_member).mean(1)


class EvaluationEnvs:
    """The envs of repeated evaluations (one per evolution), built once and reused where a reused
    env plays exactly the episodes a fresh one seeded alike would (tests/population/test_fitness_evaluation.py):

    - a batched-engine task (``env_state``) is put back in the state it was built in, task state
      (a terrain curriculum) and randomized model fields included, then seeded;
    - a gymnasium env is seeded: TorchRL's ``set_seed`` is ``reset(seed=)``, which reseeds every
      copy as construction does.

    Others are built anew for each seed: dm_control's seeds are fixed when an env is built, and a
    plugin's env promises nothing about reseeding."""

    def __init__(self, cfg: Any, num_envs: int, env_kwargs: dict | None = None) -> None:
        self.cfg, self.num_envs, self.env_kwargs = cfg, int(num_envs), env_kwargs or {}
        self.env: Any = None
        self._built_state: dict | None = None  # an engine env's state right after construction
        self.builds = 0

    def _reusable(self) -> bool:
        base = getattr(self.env, "base_env", self.env)
        return hasattr(base, "load_env_state") or self.cfg.env.name.startswith("gym:")

    def seeded(self, seed: int) -> Any:
        """The envs, about to play the episodes of ``seed`` from their next ``reset()``."""
        if self.env is not None and self._reusable():
            if self._built_state is not None:
                self.env.load_env_state(self._built_state, continue_episodes=False)
            self.env.set_seed(seed)
            return self.env
        from pbrl_torchrl.envs import make_env
        from pbrl_torchrl.recipes.builders import training_env_kwargs

        self.close()
        kwargs = dict(training_env_kwargs(self.cfg), **self.env_kwargs)
        self.env = make_env(self.cfg.env.name, num_envs=self.num_envs, seed=seed, **kwargs)
        self.builds += 1
        if hasattr(self.env, "env_state"):
            self._built_state = self.env.env_state()
        return self.env

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
        self.env, self._built_state = None, None


@torch.no_grad()
def play_episodes(
    env, act: Callable, success_key: str | None, max_steps: int
) -> tuple[torch.Tensor | None, torch.Tensor]:
    """One episode in each env of ``env``, actions from ``act`` (a TensorDict module: ``td`` ->
    ``td`` with ``"action"``): per env, on the CPU, the value of ``success_key`` at the episode's
    end (None without a key) and the episode's return, summed in float64 from ``next/reward`` so
    any env works, including a plugin's without ``episode_reward``. Envs whose episode has ended
    keep stepping (auto-reset) until all have, or until ``max_steps``."""
    td = env.reset()
    num_envs, device = td.batch_size.numel(), env.device
    score = torch.zeros(num_envs, device=device)
    returns = torch.zeros(num_envs, dtype=torch.float64, device=device)
    ended = torch.zeros(num_envs, dtype=torch.bool, device=device)
    for _ in range(max_steps):
        out, td = env.step_and_maybe_reset(act(td))
        nxt = out["next"]
        returns += torch.where(ended, 0.0, nxt["reward"].flatten().double())
        done = nxt["done"].flatten() & ~ended
        if success_key is not None:
            score = torch.where(done, nxt.get(success_key).flatten().float(), score)
        ended |= done
        if bool(ended.all()):
            break
    return (score.cpu() if success_key is not None else None), returns.cpu()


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


#: offset, from the evolutions' seeds, of the end-of-run ranking's seed (one seed per env seed, so
#: PBT, random search and successive halving runs of one env seed rank on the same starts)
END_RANKING_OFFSET = 1_000_000


def fitness_seed(env_seed: int, evolution: int) -> int:
    """The episode seed of evolution number ``evolution`` (0-based) of a run whose envs use ``env_seed``."""
    return FITNESS_EVALUATION_SEED + int(env_seed) + int(evolution)


def end_ranking_seed(env_seed: int) -> int:
    """The episode seed of the end-of-run ranking of a run whose envs use ``env_seed``: apart from
    every evolution's (fewer than a million evolutions) and from the campaigns' final scoring seed."""
    return fitness_seed(env_seed, END_RANKING_OFFSET)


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
        self.envs = EvaluationEnvs(cfg, algo.num_members * self.episodes)  # built at the first evaluation

    def __call__(self, at_end: bool = False) -> torch.Tensor:
        """``at_end``: the end-of-run ranking's episodes (:func:`end_ranking_seed`) instead of the
        next evolution's."""
        start = time.perf_counter()
        saved = rng_state()
        seed = end_ranking_seed(self.env_seed) if at_end else fitness_seed(self.env_seed, self.evolution())
        try:
            _, returns = evaluate_members(self.algo, self.cfg, self.episodes, seed=seed, envs=self.envs)
        finally:
            set_rng_state(saved)
        self.last_seconds = time.perf_counter() - start
        return returns.double()


class EpisodeFitness:
    """The package's default fitness for a loop of your own: ``() -> [n] float64``, every member's
    mean return over ``episodes`` deterministic episodes (the policy's mean action), on new seeds
    at each call, with torch's RNG state put back afterwards so training draws what it would have.

    ``env`` holds ``n * episodes`` envs, built once: member ``i`` plays envs
    ``[i * episodes, (i + 1) * episodes)``, as the collection layout (``make_env(name,
    num_envs=n * episodes)``). Pass it as ``PopulationTrainer(..., evaluator=EpisodeFitness(algo,
    env))``: ranked by training episodes instead, which are played with exploration noise, the
    ranking favours the least noisy member (docs/results.md, "Which fitness ranks members").
    """

    def __init__(self, algo: Any, env: Any, episodes: int = 4, *, seed: int = FITNESS_EVALUATION_SEED) -> None:
        envs = int(env.batch_size.numel())
        if episodes < 1 or envs != algo.num_members * episodes:
            raise ValueError(
                f"EpisodeFitness needs num_members * episodes = {algo.num_members} x {episodes} envs, got {envs}"
            )
        self.algo, self.env, self.episodes, self.seed = algo, env, int(episodes), int(seed)
        self.calls = 0
        self.policy = algo.policy(deterministic=True)
        self.max_steps = episode_step_limit(env, "")

    def __call__(self) -> torch.Tensor:
        saved = rng_state()
        try:
            self.env.set_seed(self.seed + self.calls)
            self.calls += 1
            with torch.no_grad():
                _, returns = play_episodes(self.env, self.policy, None, self.max_steps)
        finally:
            set_rng_state(saved)
        return returns.view(self.algo.num_members, self.episodes).mean(1).double()

"""EpisodeFitness: the evaluation fitness for a loop of your own, checked against gymnasium's own
Pendulum played by each member's exported module."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.modules.member_policy import member_module
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import PerturbMutation, PopulationTrainer
from pbrl_torchrl.recipes.evaluation import EpisodeFitness

N, EPISODES, SEED = 2, 2, 123


@pytest.fixture(scope="module")
def population():
    env = make_env("gym:Pendulum-v1", num_envs=N * EPISODES, seed=0)
    torch.manual_seed(0)
    return PopulationPPO(AlgorithmSpec.from_env(env, N, PPOSettings(hidden=[8]))), env


def gymnasium_return(module, seed: int) -> float:
    """One deterministic Pendulum-v1 episode in gymnasium itself (actions scaled from [-1, 1] to
    [-2, 2], as make_env's ActionScaling does; TorchRL's set_seed resets once with the seed, the
    episode starts at the next reset)."""
    env = gym.make("Pendulum-v1")
    env.reset(seed=seed)
    obs, _ = env.reset()
    total = 0.0
    for _ in range(200):
        action = module(torch.as_tensor(obs, dtype=torch.float32)).clamp(-1, 1).detach().numpy()
        obs, reward, terminated, truncated, _ = env.step(2 * action.astype(np.float64))
        total += reward
        if terminated or truncated:
            break
    return total


def test_each_member_is_scored_on_its_own_envs_as_gymnasium_plays_them(population):
    algo, env = population
    fitness = EpisodeFitness(algo, env, EPISODES, seed=SEED)
    before = torch.random.get_rng_state()
    got = fitness()
    assert torch.equal(torch.random.get_rng_state(), before)  # training draws what it would have
    want = [
        np.mean([gymnasium_return(member_module(algo, i), SEED + i * EPISODES + e) for e in range(EPISODES)])
        for i in range(N)
    ]
    torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float64), rtol=1e-6, atol=1e-4)
    assert not torch.equal(fitness(), got)  # the next call plays new seeds


def test_it_ranks_a_population_trainer_and_a_wrong_env_size_is_refused(population):
    algo, env = population
    pbt = PopulationTrainer(
        algo, algo.space, PerturbMutation(), n_start=0, n_evo=1, evaluator=EpisodeFitness(algo, env, EPISODES)
    )
    assert pbt.fitness.source == "evaluation"
    with pytest.raises(ValueError, match=r"needs num_members \* episodes = 2 x 3 envs, got 4"):
        EpisodeFitness(algo, env, 3)

"""PBRL-PPO learns a discrete-action task: over three seeds, the shipped CartPole recipe on a
small budget (6k env steps per member, about 15 s a seed on one core) ends far above a random
policy in every seed, in its end-of-run deterministic evaluation."""

import pytest
import torch

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.recipes.config import load_config
from pbrl_torchrl.recipes.train import train


def random_policy_returns(episodes: int = 40) -> torch.Tensor:
    env = make_env("gym:CartPole-v1", num_envs=episodes, seed=123)
    torch.manual_seed(0)
    rollout = env.rollout(500, break_when_any_done=False)  # the spec's random actions
    done = rollout["next", "done"].squeeze(-1)
    first_end = done.float().argmax(dim=1)  # the first episode of each env
    return (first_end + 1).float()  # CartPole pays 1 per step


@pytest.mark.slow
def test_pbrl_ppo_beats_a_random_policy_on_cartpole_in_every_seed(tmp_path):
    random_returns = random_policy_returns()
    assert 10 < random_returns.mean() < 40  # CartPole's random policy: about 22
    finals = []
    for seed in (0, 1, 2):
        cfg = load_config(
            "configs/ppo/cartpole.yaml",
            [
                f"seed={seed}",
                "train.total_env_steps=6144",
                f"train.run_dir={tmp_path}",
                f"name=cartpole_{seed}",
                "train.progress=false",
                "train.checkpoint_every=0",
            ],
        )
        summary = train(cfg)
        assert summary.evolutions >= 1
        finals.append(torch.tensor(summary.fitness, dtype=torch.float64))
    population_means = torch.stack([f.mean() for f in finals])
    best = torch.stack([f.max() for f in finals])
    # every seed's population, on average, far above random; its best above any random episode seen
    assert (population_means > 3 * random_returns.mean()).all(), population_means
    assert (best > random_returns.max()).all(), (best, random_returns.max())

"""The engine's own episode return / length outputs agree with TorchRL's RewardSum / StepCounter."""

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, RewardSum, StepCounter, TransformedEnv

from pbrl_torchrl.envs import make_env


def test_episode_return_and_length_at_done_match_torchrl_transforms():
    env = make_env("halfcheetah", num_envs=3, seed=0, max_episode_steps=7)
    env = TransformedEnv(
        env, Compose(RewardSum(in_keys=["reward"], out_keys=["ref_return"]), StepCounter(step_count_key="ref_steps"))
    )
    collector = Collector(env, None, frames_per_batch=3 * 20, total_frames=3 * 20)
    batch = next(iter(collector))
    collector.shutdown()
    nxt = batch["next"]
    done = nxt["done"].squeeze(-1)
    assert done.sum() == 6  # episodes of 7 steps in 20 steps, 3 envs
    assert torch.equal(nxt["step_count"][done], torch.full_like(nxt["step_count"][done], 7))
    assert torch.equal(nxt["step_count"], nxt["ref_steps"])
    torch.testing.assert_close(nxt["episode_reward"], nxt["ref_return"], rtol=1e-5, atol=1e-5)

"""Synthetic member-major PPO batches shared by tests."""

import torch
from tensordict import TensorDict

N, OBS, ACT, K, T = 4, 3, 2, 4, 16


def random_batch(seed, n=N, obs=OBS, act=ACT):
    g = torch.Generator().manual_seed(seed)
    observation = torch.randn(n, K, T, obs, generator=g) * 3 + 1
    return TensorDict(
        {
            "observation": observation,
            "action": torch.randn(n, K, T, act, generator=g),
            "action_log_prob": torch.randn(n, K, T, generator=g) - 2,
            "next": {
                "observation": observation + 0.1,
                "reward": torch.randn(n, K, T, 1, generator=g),
                "done": torch.zeros(n, K, T, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, K, T, 1, dtype=torch.bool),
            },
        },
        [n, K, T],
    )


def loss_batch(seed: int, n: int, batch: int, obs: int, act: int) -> TensorDict:
    """A ``[n, batch]`` sample as PPO's loss reads it (advantages and value targets already computed)."""
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, batch, obs, generator=g),
            "action": torch.randn(n, batch, act, generator=g),
            "action_log_prob": torch.randn(n, batch, generator=g) - 3,
            "advantage": torch.randn(n, batch, 1, generator=g),
            "value_target": torch.randn(n, batch, 1, generator=g),
        },
        [n, batch],
    )

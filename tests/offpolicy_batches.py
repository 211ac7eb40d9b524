"""Synthetic prepared off-policy batches shared by the SAC and DDPG oracle tests."""

import torch
from tensordict import TensorDict


def nstep_batch(seed: int, n: int, batch: int, obs: int, act: int) -> TensorDict:
    """A prepared ``[n, batch]`` sample in the replay's n-step format (mixed 1..3-step bootstraps,
    some terminated, some truncated)."""
    g = torch.Generator().manual_seed(seed)
    term = torch.rand(n, batch, 1, generator=g) < 0.2
    trunc = (torch.rand(n, batch, 1, generator=g) < 0.2) & ~term
    return TensorDict(
        {
            "observation": torch.randn(n, batch, obs, generator=g),
            "action": torch.rand(n, batch, act, generator=g) * 2 - 1,
            "steps_to_next_obs": torch.randint(1, 4, (n, batch, 1), generator=g),
            "next": {
                "observation": torch.randn(n, batch, obs, generator=g),
                "reward": torch.randn(n, batch, 1, generator=g),
                "done": term | trunc,
                "terminated": term,
                "truncated": trunc,
            },
        },
        [n, batch],
    )


def collected_batch(seed: int, n: int, k: int, obs: int, act: int) -> TensorDict:
    """One collected step of ``n * k`` envs ``[n * k, 1]`` (member blocks), as an off-policy
    population's ``update`` takes it: some episodes done, half of those terminated."""
    g = torch.Generator().manual_seed(seed)
    observation = torch.randn(n * k, 1, obs, generator=g) * 2 + 1
    done = torch.rand(n * k, 1, 1, generator=g) < 0.3
    return TensorDict(
        {
            "observation": observation,
            "action": torch.rand(n * k, 1, act, generator=g) * 2 - 1,
            "next": {
                "observation": observation + 0.5,
                "reward": torch.randn(n * k, 1, 1, generator=g),
                "done": done,
                "terminated": done & (torch.rand(n * k, 1, 1, generator=g) < 0.5),
            },
        },
        [n * k, 1],
    )

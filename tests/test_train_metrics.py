"""Env metrics the training loop logs per member: batch means and episode-end values of task info."""

import math

import torch
from tensordict import TensorDict

from pbrl_torchrl.logging.metrics import env_metrics as _env_metrics


def test_episode_end_info_is_the_mean_over_finished_episodes():
    n, k, T = 2, 2, 3  # flat [n*k, T] batch, member i owns envs [i*k, (i+1)*k)
    done = torch.zeros(n * k, T, 1, dtype=torch.bool)
    success = torch.zeros(n * k, T, 1)
    done[0, 2] = done[1, 1] = True  # member 0: two episodes end
    success[0, 2] = 1.0  # ... one of them a success
    success[1, 0] = 1.0  # a success flag on a step that is not an episode end does not count
    success[2, 1] = 1.0  # member 1: no episode ends
    terms = torch.arange(n * k * T, dtype=torch.float32).reshape(n * k, T, 1)
    batch = TensorDict(
        {"next": {"done": done, "info": {"success": success}, "reward_terms": {"reach": terms}}}, [n * k, T]
    )
    m = _env_metrics(batch, n)
    torch.testing.assert_close(m["info/success"], torch.tensor([2 / 6, 1 / 6]))
    assert m["episode_end/success"][0].item() == 0.5
    assert math.isnan(m["episode_end/success"][1].item())
    torch.testing.assert_close(m["reward_terms/reach"], torch.tensor([2.5, 8.5]))
    assert "episode_end/reach" not in m  # reward terms are per-step quantities only

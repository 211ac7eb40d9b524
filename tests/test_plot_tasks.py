"""The paper-style figure: one panel per task, baseline vs population curves in each."""

import matplotlib.image as mpimg
import numpy as np
import torch

from pbrl_torchrl.logging import RunLogger
from pbrl_torchrl.plotting import plot_runs, plot_tasks


def write_run(path, offset):
    with RunLogger(path, num_members=2, flush_every=5) as logger:
        for it in range(1, 11):
            logger.log_member_scalars(
                it, it * 100, {"episode_return": torch.tensor([offset + it, offset + 2 * it], dtype=torch.float32)}
            )
    return path


def test_one_panel_per_task(tmp_path):
    runs = {name: write_run(tmp_path / f"{name}.rrd", off) for name, off in [("a", 0.0), ("b", 5.0), ("c", -3.0)]}
    single = plot_runs({"PPO": [runs["a"]]}, out=tmp_path / "one.png")
    double = plot_tasks(
        {"humanoid": {"PPO": [runs["a"]], "PBRL": [runs["b"]]}, "ant": {"PPO": [runs["c"]]}}, out=tmp_path / "two.png"
    )
    one, two = mpimg.imread(single), mpimg.imread(double)
    assert two.shape[1] == 2 * one.shape[1] and two.shape[0] == one.shape[0]
    left, right = two[:, : one.shape[1]], two[:, one.shape[1] :]
    for panel in (left, right):  # both panels have drawn content, not just blank canvas
        assert len(np.unique(panel.reshape(-1, panel.shape[-1]), axis=0)) > 20

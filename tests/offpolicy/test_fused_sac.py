"""The fused PBRL-SAC loss (objectives/fused_sac.py) against TorchRL's SACLoss under vmap: the
same loss values, gradients and, after 3 full updates, parameters (1e-5), with per-member
learning rates, target entropies and alphas, for each critic distance and activation, and with
the random draws in the same order (both paths run from the same global RNG state)."""

import pytest
import torch
from fused_oracle import ACT, OBS, K, N, assert_fused_matches_reference, batch, perturb_targets_

from pbrl_torchrl.objectives.fused_sac import FusedSACLoss
from pbrl_torchrl.objectives.sac import PopulationSAC, sac_hyperparameter_space
from pbrl_torchrl.objectives.settings import SACSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec


def make(fused, **kw):
    space = sac_hyperparameter_space(target_entropy=(-4.0, -1.0, -3.0))
    hp = space.sample(N, torch.Generator().manual_seed(1))  # different lrs and target entropies
    settings = SACSettings(
        hidden=[16, 16], batch_size=32, buffer_size=60, warmup_steps=2, epochs=2, fused_update=fused, **kw
    )
    algo = PopulationSAC(AlgorithmSpec(N, OBS, ACT, settings, hp, envs_per_member=K, space=space, seed=0))
    perturb_targets_(algo)
    with torch.no_grad():  # members with different alphas
        algo.params["log_alpha"].add_(torch.linspace(-1.0, 0.5, N))
    return algo


CASES = [
    {},
    {"loss_function": "smooth_l1", "activation": "relu"},
    {"loss_function": "l1", "activation": "tanh"},
    {"reward_scale": 0.1, "n_step": 1, "log_std_min": -2.0, "log_std_max": 1.0},
]


@pytest.mark.parametrize("kw", CASES, ids=["l2_elu", "smooth_l1_relu", "l1_tanh", "nstep1_scaled_logstd"])
def test_fused_sac_equals_the_vmapped_torchrl_loss(kw):
    fused, ref = make(True, **kw), make(False, **kw)
    assert isinstance(fused.update_loss, FusedSACLoss) and ref.update_loss is ref.loss
    assert_fused_matches_reference(fused, ref, ("loss_actor", "loss_qvalue", "loss_alpha", "alpha"))


def test_a_different_draw_changes_the_loss():
    """The match above depends on the shared draw: from another RNG state the actor loss differs."""
    algo = make(True)
    for i in range(6):
        algo.update(batch(i))
    sample = algo.prepare(algo.replay.sample(32, generator=torch.Generator().manual_seed(9)))
    torch.manual_seed(7)
    a = algo.update_loss(sample)["loss_actor"]
    torch.manual_seed(8)
    b = algo.update_loss(sample)["loss_actor"]
    assert not torch.allclose(a, b)


def test_sac_can_force_the_torchrl_path():
    algo = make(False)
    assert algo.update_loss is algo.loss

"""The fused PBRL-DDPG loss (objectives/fused_td3.py) against TorchRL's TD3Loss under vmap: the
same loss values, gradients and, after 3 full updates, parameters (1e-5), with per-member
hyperparameters, for each critic distance and activation, with and without target smoothing."""

import pytest
import torch
from fused_oracle import ACT, OBS, K, N, assert_fused_matches_reference, perturb_targets_

from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.fused_td3 import FusedTD3Loss
from pbrl_torchrl.objectives.spec import AlgorithmSpec


def make(fused, **kw):
    space = ddpg_hyperparameter_space()
    hp = space.sample(N, torch.Generator().manual_seed(1))  # different learning rates per member
    settings = DDPGSettings(
        hidden=[16, 16], batch_size=32, buffer_size=60, warmup_steps=2, epochs=2, fused_update=fused, **kw
    )
    algo = PopulationDDPG(AlgorithmSpec(N, OBS, ACT, settings, hp, envs_per_member=K, space=space, seed=0))
    perturb_targets_(algo)
    return algo


CASES = [
    {},
    {"loss_function": "smooth_l1", "activation": "relu"},
    {"loss_function": "l1", "activation": "tanh"},
    {"target_policy_smoothing": True, "policy_noise": 0.3, "noise_clip": 0.4},
    {"reward_scale": 0.1, "n_step": 1},
]


@pytest.mark.parametrize("kw", CASES, ids=["td3_l2_elu", "smooth_l1_relu", "l1_tanh", "smoothing", "nstep1_scaled"])
def test_fused_td3_equals_the_vmapped_torchrl_loss(kw):
    fused, ref = make(True, **kw), make(False, **kw)
    assert isinstance(fused.update_loss, FusedTD3Loss) and ref.update_loss is ref.loss
    assert_fused_matches_reference(fused, ref, ("loss_actor", "loss_qvalue", "q_value", "target_value"))


def test_single_critic_ddpg_keeps_the_torchrl_path():
    algo = make(True, double_q=False)
    assert algo.update_loss is algo.loss

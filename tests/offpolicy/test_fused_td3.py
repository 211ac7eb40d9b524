"""The fused PBRL-DDPG loss (objectives/fused_td3.py) against TorchRL's TD3Loss under vmap: the
same loss values, gradients and, after 3 full updates, parameters (1e-5), with per-member
hyperparameters, for each critic distance and activation, with and without target smoothing."""

import pytest
import torch
from tensordict import TensorDict

from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.fused_td3 import FusedTD3Loss

N, K, OBS, ACT = 4, 2, 5, 3


def make(fused, **kw):
    space = ddpg_hyperparameter_space()
    hp = space.sample(N, torch.Generator().manual_seed(1))  # different learning rates per member
    settings = DDPGSettings(hidden=[16, 16], batch_size=32, buffer_size=60, warmup_steps=2, epochs=2, fused_update=fused, **kw)
    algo = PopulationDDPG(N, OBS, ACT, K, settings, hp, space=space, seed=0)
    with torch.no_grad():  # targets that differ from the online networks
        g = torch.Generator().manual_seed(5)
        for key, value in algo.params.items(True, True):
            if isinstance(key, tuple) and key[0].startswith("target_"):
                value.add_(0.05 * torch.randn(value.shape, generator=g))
    return algo


def batch(seed):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N * K, 1, OBS, generator=g)
    done = torch.rand(N * K, 1, 1, generator=g) < 0.25
    term = done & (torch.rand(N * K, 1, 1, generator=g) < 0.5)
    return TensorDict({"observation": obs, "action": torch.rand(N * K, 1, ACT, generator=g) * 2 - 1,
                       "next": {"observation": obs + 0.3, "reward": torch.randn(N * K, 1, 1, generator=g), "done": done,
                                "terminated": term}}, [N * K, 1])


CASES = [{}, {"loss_function": "smooth_l1", "activation": "relu"}, {"loss_function": "l1", "activation": "tanh"},
         {"target_policy_smoothing": True, "policy_noise": 0.3, "noise_clip": 0.4}, {"reward_scale": 0.1, "n_step": 1}]


@pytest.mark.parametrize("kw", CASES, ids=["td3_l2_elu", "smooth_l1_relu", "l1_tanh", "smoothing", "nstep1_scaled"])
def test_fused_td3_equals_the_vmapped_torchrl_loss(kw):
    fused, ref = make(True, **kw), make(False, **kw)
    assert isinstance(fused.update_loss, FusedTD3Loss) and ref.update_loss is ref.loss
    for i in range(6):  # fills the replay past the warm-up; both draw the same samples
        torch.manual_seed(100 + i)
        fused.update(batch(i))
        torch.manual_seed(100 + i)
        ref.update(batch(i))
    assert fused.gradient_steps == ref.gradient_steps > 0
    # one step's loss values and gradients on the same prepared sample
    sample = fused.prepare(fused.replay.sample(32, generator=torch.Generator().manual_seed(9)))
    torch.manual_seed(7)
    out_f = fused.update_loss(sample)
    torch.manual_seed(7)
    out_r = ref.update_loss(sample.clone())
    for key in ("loss_actor", "loss_qvalue", "q_value", "target_value"):
        torch.testing.assert_close(out_f[key], out_r[key], rtol=1e-5, atol=1e-5, msg=key)
    grads = []
    for algo, out in ((fused, out_f), (ref, out_r)):
        for opt in algo.optimizers.values():
            opt.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"]).sum().backward()
        grads.append([p.grad.clone() for opt in algo.optimizers.values() for p in opt.params])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    # parameters after 3 more full updates (gradient steps, Adam, soft targets)
    for i in range(6, 9):
        torch.manual_seed(100 + i)
        fused.update(batch(i))
        torch.manual_seed(100 + i)
        ref.update(batch(i))
    for key, value in ref.params.items(True, True):
        torch.testing.assert_close(fused.params.get(key), value, rtol=1e-5, atol=1e-5, msg=str(key))


def test_single_critic_ddpg_keeps_the_torchrl_path():
    algo = make(True, double_q=False)
    assert algo.update_loss is algo.loss

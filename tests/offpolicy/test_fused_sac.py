"""The fused PBRL-SAC loss (objectives/fused_sac.py) against TorchRL's SACLoss under vmap: the
same loss values, gradients and, after 3 full updates, parameters (1e-5), with per-member learning
rates and target entropies, for each critic distance and activation, and with the random draws
in the same order (both paths are run from the same global RNG state)."""

import pytest
import torch
from tensordict import TensorDict

from pbrl_torchrl.objectives.fused_sac import FusedSACLoss
from pbrl_torchrl.objectives.sac import PopulationSAC, sac_hyperparameter_space
from pbrl_torchrl.objectives.settings import SACSettings

N, K, OBS, ACT = 4, 2, 5, 3


def make(fused, **kw):
    space = sac_hyperparameter_space(target_entropy=(-4.0, -1.0, -3.0))
    hp = space.sample(N, torch.Generator().manual_seed(1))  # different lrs and target entropies
    settings = SACSettings(hidden=[16, 16], batch_size=32, buffer_size=60, warmup_steps=2, epochs=2, fused_update=fused, **kw)
    algo = PopulationSAC(N, OBS, ACT, K, settings, hp, space=space, seed=0)
    with torch.no_grad():  # targets that differ from the online critics, members with different alphas
        g = torch.Generator().manual_seed(5)
        for key, value in algo.params.items(True, True):
            if isinstance(key, tuple) and key[0].startswith("target_"):
                value.add_(0.05 * torch.randn(value.shape, generator=g))
        algo.params["log_alpha"].add_(torch.linspace(-1.0, 0.5, N))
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
         {"reward_scale": 0.1, "n_step": 1, "log_std_min": -2.0, "log_std_max": 1.0}]


@pytest.mark.parametrize("kw", CASES, ids=["l2_elu", "smooth_l1_relu", "l1_tanh", "nstep1_scaled_logstd"])
def test_fused_sac_equals_the_vmapped_torchrl_loss(kw):
    fused, ref = make(True, **kw), make(False, **kw)
    assert isinstance(fused.update_loss, FusedSACLoss) and ref.update_loss is ref.loss
    for i in range(6):  # fills the replay past the warm-up; both draw the same samples and noise
        torch.manual_seed(100 + i)
        fused.update(batch(i))
        torch.manual_seed(100 + i)
        ref.update(batch(i))
    assert fused.gradient_steps == ref.gradient_steps > 0
    # one step's loss values and gradients on the same prepared sample, from the same RNG state
    sample = fused.prepare(fused.replay.sample(32, generator=torch.Generator().manual_seed(9)))
    torch.manual_seed(7)
    out_f = fused.update_loss(sample)
    torch.manual_seed(7)
    out_r = ref.update_loss(sample.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha"):
        torch.testing.assert_close(out_f[key], out_r[key], rtol=1e-5, atol=1e-5, msg=key)
    grads = []
    for algo, out in ((fused, out_f), (ref, out_r)):
        for opt in algo.optimizers.values():
            opt.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).sum().backward()
        grads.append([p.grad.clone() for opt in algo.optimizers.values() for p in opt.params])
    assert len(grads[0]) == len(grads[1]) > 0
    for a, b in zip(*grads):
        assert a.abs().sum() > 0  # every parameter group gets a gradient
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    # parameters after 3 more full updates (gradient steps, three Adams, soft targets)
    for i in range(6, 9):
        torch.manual_seed(100 + i)
        fused.update(batch(i))
        torch.manual_seed(100 + i)
        ref.update(batch(i))
    for key, value in ref.params.items(True, True):
        torch.testing.assert_close(fused.params.get(key), value, rtol=1e-5, atol=1e-5, msg=str(key))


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

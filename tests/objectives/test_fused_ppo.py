"""Oracle: the fused PPO loss (batched matmuls) equals the vmapped TorchRL ClipPPOLoss path:
loss values, gradients, and every parameter after 3 full update() calls, for the fixed variance
and the learned log-std, with per-member coefficients; and a member's gradient stays its own."""

import pytest
import torch
from ppo_batches import random_batch
from tensordict import TensorDict

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec

N, OBS, ACT, B = 4, 3, 2, 64
KEYS = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx", "clip_fraction")


def make(fused, action_std="fixed", loss_critic_type="l2", normalize_advantage=True, activation="elu"):
    hp = TensorDict(
        {
            "kl_threshold": torch.tensor([0.008, 0.01, 0.012, 0.016], dtype=torch.float64),
            "entropy_coeff": torch.tensor([1e-4, 3e-3, 1e-2, 5e-2], dtype=torch.float64),
            "actor_variance": torch.tensor([0.3, 0.5, 0.8, 1.0], dtype=torch.float64),
        },
        [N],
    )
    settings = PPOSettings(
        hidden=[16, 8],
        minibatch_size=32,
        epochs=2,
        action_std=action_std,
        fused_update=fused,
        loss_critic_type=loss_critic_type,
        normalize_advantage=normalize_advantage,
        activation=activation,
        critic_coeff=0.7,
    )
    return PopulationPPO(
        AlgorithmSpec(N, OBS, ACT, settings, hp, space=ppo_hyperparameter_space(action_std=action_std), seed=0)
    )


def minibatch(seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(N, B, OBS, generator=g),
            "action": torch.randn(N, B, ACT, generator=g),
            "action_log_prob": torch.randn(N, B, generator=g) - 3,
            "advantage": torch.randn(N, B, 1, generator=g) * 2 + 0.3,
            "value_target": torch.randn(N, B, 1, generator=g),
        },
        [N, B],
    )


CASES = [
    dict(),
    dict(action_std="learned"),
    dict(loss_critic_type="smooth_l1", activation="tanh"),
    dict(normalize_advantage=False, activation="relu", loss_critic_type="l1"),
]


@pytest.mark.parametrize("case", CASES, ids=["fixed", "learned", "smooth_l1-tanh", "raw-adv-relu-l1"])
def test_fused_loss_and_gradients_equal_the_vmapped_torchrl_loss(case):
    fused, ref = make(True, **case), make(False, **case)
    data = minibatch()
    outs, grads = [], []
    for algo in (fused, ref):
        out = algo.minibatch_loss(data)
        (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).sum().backward()
        outs.append(out)
        grads.append(
            {k: p.grad.clone() for k, p in algo.params.items(True, True) if getattr(p, "grad", None) is not None}
        )
    assert type(fused.minibatch_loss).__name__ == "FusedPPOLoss" and ref.minibatch_loss is ref.loss
    for key in KEYS:
        torch.testing.assert_close(outs[0][key], outs[1][key], atol=1e-5, rtol=1e-5, msg=key)
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) >= 12
    for key in grads[1]:
        torch.testing.assert_close(grads[0][key], grads[1][key], atol=1e-5, rtol=1e-4, msg=str(key))


@pytest.mark.parametrize("action_std", ["fixed", "learned"])
def test_three_full_updates_give_the_same_parameters(action_std):
    fused, ref = make(True, action_std), make(False, action_std)
    for i in range(3):
        m_fused, m_ref = fused.update(random_batch(i)), ref.update(random_batch(i))
    for key in ("loss_objective", "loss_critic", "kl_approx", "grad_norm", "lr"):
        torch.testing.assert_close(m_fused[key].double(), m_ref[key].double(), atol=1e-5, rtol=1e-4, msg=key)
    for key, p in ref.params.items(True, True):
        torch.testing.assert_close(fused.params.get(key), p, atol=1e-5, rtol=1e-5, msg=str(key))
    assert fused.optimizer.lr.tolist() == pytest.approx(ref.optimizer.lr.tolist())


def test_a_members_fused_gradient_touches_only_its_own_weights():
    algo = make(True)
    out = algo.minibatch_loss(minibatch(1))
    (out["loss_objective"][2] + out["loss_critic"][2]).backward()
    touched = 0
    for key, p in algo.params.items(True, True):
        if getattr(p, "grad", None) is None:
            continue
        assert torch.count_nonzero(p.grad[[0, 1, 3]]) == 0, key
        assert torch.count_nonzero(p.grad[2]) > 0, key
        touched += 1
    assert touched == 12  # 6 actor + 6 critic tensors

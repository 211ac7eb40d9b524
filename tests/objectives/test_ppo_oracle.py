"""Oracle: the vmapped population loss on member i == TorchRL's ClipPPOLoss for member i alone."""

import pytest
import torch
from ppo_batches import loss_batch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec

N, OBS, ACT, B = 4, 5, 3, 64


def make_population(normalize_advantage=True):
    space = ppo_hyperparameter_space()
    hp = TensorDict(
        {
            "kl_threshold": torch.tensor([0.008, 0.01, 0.012, 0.016], dtype=torch.float64),
            "entropy_coeff": torch.tensor([1e-4, 3e-4, 6e-4, 1e-3], dtype=torch.float64),
            "actor_variance": torch.tensor([0.3, 0.5, 0.8, 1.0], dtype=torch.float64),
        },
        [N],
    )
    settings = PPOSettings(hidden=[16, 16], critic_coeff=0.7, normalize_advantage=normalize_advantage)
    return PopulationPPO(AlgorithmSpec(N, OBS, ACT, settings, hp, space=space, seed=0))


def reference_loss(ppo, i):
    """A fresh TorchRL ClipPPOLoss (with its own entropy bonus) holding member i's weights."""
    member = ppo.loss.member_networks(i)
    variance = float(ppo.hyperparameters["actor_variance"][i])
    coeff = float(ppo.hyperparameters["entropy_coeff"][i])
    ref = ClipPPOLoss(
        member["actor_network"],
        member["critic_network"],
        clip_epsilon=0.2,
        entropy_bonus=True,
        entropy_coeff=coeff,
        critic_coeff=0.7,
        loss_critic_type="l2",
        normalize_advantage=ppo.settings.normalize_advantage,
    )
    assert abs(float(member["actor_network"].module[0].module[1].variance) - variance) < 1e-7
    return ref


@pytest.mark.parametrize("normalize_advantage", [True, False])
def test_population_loss_matches_torchrl_per_member(normalize_advantage):
    ppo = make_population(normalize_advantage)
    data = loss_batch(0, N, B, OBS, ACT)
    out = ppo.loss(data)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    total.sum().backward()
    stacked_grads = {
        k: p.grad.clone() for k, p in ppo.loss.params.items(True, True) if getattr(p, "grad", None) is not None
    }
    assert stacked_grads, "no gradient reached the stacked parameters"
    for i in range(N):
        ref = reference_loss(ppo, i)
        ref_out = ref(data[i])
        for key in ("loss_objective", "loss_critic", "loss_entropy"):
            torch.testing.assert_close(
                out[key][i], ref_out[key].reshape(()), atol=1e-5, rtol=1e-5, msg=f"member {i} {key}"
            )
        ref_total = ref_out["loss_objective"] + ref_out["loss_critic"] + ref_out["loss_entropy"]
        ref_total.backward()
        ref_params = TensorDict.from_module(ref)
        for key, grad in stacked_grads.items():
            ref_p = ref_params.get(key)
            assert ref_p.grad is not None, key
            torch.testing.assert_close(grad[i], ref_p.grad, atol=1e-5, rtol=1e-4, msg=f"member {i} grad {key}")


def test_members_have_their_own_coefficients_and_weights():
    ppo = make_population()
    params = ppo.loss.params
    assert params["entropy_coeff"].tolist() == pytest.approx([1e-4, 3e-4, 6e-4, 1e-3])
    w = [v for k, v in params.items(True, True) if k[-1] == "weight"][0]
    assert not torch.equal(w[0], w[1])


def test_gradient_of_one_member_does_not_touch_others():
    ppo = make_population()
    data = loss_batch(0, N, B, OBS, ACT)
    out = ppo.loss(data)
    (out["loss_objective"][2] + out["loss_critic"][2]).backward()  # member 2's actor and critic
    touched = []
    for key, p in ppo.loss.params.items(True, True):
        if getattr(p, "grad", None) is None:
            continue
        others = torch.cat([p.grad[j].flatten() for j in (0, 1, 3)])
        assert torch.count_nonzero(others) == 0, key
        assert torch.count_nonzero(p.grad[2]) > 0, key  # every trained tensor of member 2 moved
        touched.append(key[0])
    assert {"actor_network_params", "critic_network_params"} <= set(touched)

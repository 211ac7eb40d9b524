"""PPO's action noise: the fixed variance (the paper's) vs a learned state-independent log-std.

Oracle: with ``ppo.action_std: learned`` the vmapped population loss of member i equals TorchRL's
own ``ClipPPOLoss`` (entropy bonus on) holding member i's weights, values and gradients, the
log-std's gradient included. And the claim behind freezing ``entropy_coeff`` under the fixed
variance: it changes no gradient there, while it does under the learned log-std."""

import math

import pytest
import torch
from ppo_batches import loss_batch, random_batch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import exploit_

N, OBS, ACT, B = 3, 5, 2, 48


def make_ppo(action_std="learned", entropy=(1e-3, 5e-3, 1e-2), seed=0, **kw):
    hp = TensorDict(
        {
            "kl_threshold": torch.tensor([0.008, 0.01, 0.016], dtype=torch.float64),
            "entropy_coeff": torch.tensor(entropy, dtype=torch.float64),
            "actor_variance": torch.tensor([0.3, 0.6, 1.0], dtype=torch.float64),
        },
        [N],
    )
    settings = PPOSettings(hidden=[16], action_std=action_std, critic_coeff=0.5, **kw)
    return PopulationPPO(
        AlgorithmSpec(N, OBS, ACT, settings, hp, space=ppo_hyperparameter_space(action_std=action_std), seed=seed)
    )


def stacked_grads(ppo, data):
    out = ppo.loss(data)
    (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).sum().backward()
    return out, {
        k: p.grad.clone() for k, p in ppo.loss.params.items(True, True) if getattr(p, "grad", None) is not None
    }


def test_learned_log_std_starts_at_the_members_variance():
    ppo = make_ppo()
    log_std = ppo.params.get(ppo._variance_key)
    assert log_std.shape == (N, ACT) and log_std.requires_grad
    torch.testing.assert_close(log_std.detach().exp() ** 2, torch.tensor([[0.3] * ACT, [0.6] * ACT, [1.0] * ACT]))


def test_learned_std_loss_and_gradients_match_torchrl_clip_ppo_loss():
    ppo = make_ppo()
    data = loss_batch(0, N, B, OBS, ACT)
    out, grads = stacked_grads(ppo, data)
    assert any(k[-1] == "log_std" for k in grads), "the log-std got no gradient"
    for i in range(N):
        member = ppo.loss.member_networks(i)
        ref = ClipPPOLoss(
            member["actor_network"],
            member["critic_network"],
            clip_epsilon=0.2,
            entropy_bonus=True,
            entropy_coeff=float(ppo.hyperparameters["entropy_coeff"][i]),
            critic_coeff=0.5,
            loss_critic_type="l2",
            normalize_advantage=ppo.settings.normalize_advantage,
        )
        ref_out = ref(data[i])
        for key in ("loss_objective", "loss_critic", "loss_entropy"):
            torch.testing.assert_close(
                out[key][i], ref_out[key].reshape(()), atol=1e-5, rtol=1e-5, msg=f"member {i} {key}"
            )
        (ref_out["loss_objective"] + ref_out["loss_critic"] + ref_out["loss_entropy"]).backward()
        ref_params = TensorDict.from_module(ref)
        for key, grad in grads.items():
            torch.testing.assert_close(
                grad[i], ref_params.get(key).grad, atol=1e-5, rtol=1e-4, msg=f"member {i} grad {key}"
            )


@pytest.mark.parametrize("action_std,acts", [("fixed", False), ("learned", True)])
def test_entropy_coefficient_changes_gradients_only_with_a_learned_std(action_std, acts):
    data = loss_batch(1, N, B, OBS, ACT)
    _, low = stacked_grads(make_ppo(action_std, entropy=(1e-4, 1e-4, 1e-4)), data)
    _, high = stacked_grads(make_ppo(action_std, entropy=(0.5, 0.5, 0.5)), data)
    same = all(torch.equal(low[k], high[k]) for k in low)
    assert same is not acts


def test_the_mutated_set_follows_the_action_noise():
    assert ppo_hyperparameter_space(action_std="fixed").mutable_names == ["kl_threshold", "actor_variance"]
    assert ppo_hyperparameter_space(action_std="learned").mutable_names == ["kl_threshold", "entropy_coeff"]


def test_exploit_copies_the_learned_log_std_and_mutation_does_not_overwrite_it():
    ppo = make_ppo(minibatch_size=16, epochs=1)
    for i in range(2):  # the log-stds move away from their initial values
        ppo.update(random_batch(i, n=N, obs=OBS, act=ACT))
    log_std = ppo.params.get(ppo._variance_key)
    before = log_std.detach().clone()
    assert not torch.allclose(before[2], torch.full((ACT,), 0.5 * math.log(1.0)))
    new_hp = ppo.hyperparameters[[2]].clone()
    new_hp["actor_variance"].fill_(0.42)  # an initial-value hyperparameter: must not reach the log-std
    exploit_(ppo, torch.tensor([0]), torch.tensor([2]), new_hp)
    after = ppo.params.get(ppo._variance_key).detach()
    assert torch.equal(after[0], before[2]) and torch.equal(after[1:], before[1:])
    loc, scale = ppo.actor_mean_and_scale(torch.zeros(N, 1, OBS))
    torch.testing.assert_close(scale[0, 0], before[2].exp())

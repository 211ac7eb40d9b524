"""Oracle: the vmapped PBRL-DDPG population on member i == TorchRL's TD3Loss (double Q, with and
without target policy smoothing) or DDPGLoss (one critic) for member i alone, values, gradients
and three full optimisation steps (Adam with member i's learning rates, SoftUpdate). The smoothing
noise is drawn under ``vmap(randomness="same")``, so seeding the global RNG identically gives the
reference the same noise (see tests/offpolicy/test_sac_oracle.py)."""

import pytest
import torch
from offpolicy_batches import nstep_batch
from tensordict import TensorDict
from torchrl.objectives import DDPGLoss, SoftUpdate, TD3Loss, ValueEstimators

from pbrl_torchrl.objectives.ddpg import (
    DDPGSettings,
    PopulationDDPG,
    ddpg_hyperparameter_space,
    make_deterministic_actor,
)
from pbrl_torchrl.objectives.offpolicy import make_q_critic
from pbrl_torchrl.objectives.spec import AlgorithmSpec

N, OBS, ACT, K, B, GAMMA = 3, 4, 2, 2, 40, 0.9
HIDDEN = [16, 16]
HP = {
    "actor_lr": [1e-4, 4e-4, 1e-3],
    "critic_lr": [3e-4, 7e-4, 1e-3],
    "sigma_min": [0.01, 0.05, 0.1],
    "sigma_max": [0.5, 0.75, 1.0],
}
VARIANTS = {
    "td3_no_smoothing": dict(double_q=True, target_policy_smoothing=False),
    "td3_smoothing": dict(double_q=True, target_policy_smoothing=True, policy_noise=0.3, noise_clip=0.4),
    "ddpg_single_critic": dict(double_q=False),
}


def make_population(variant):
    hp = TensorDict({k: torch.tensor(v, dtype=torch.float64) for k, v in HP.items()}, [N])
    settings = DDPGSettings(
        hidden=HIDDEN, activation="elu", batch_size=B, buffer_size=200, gamma=GAMMA, **VARIANTS[variant]
    )
    ddpg = PopulationDDPG(
        AlgorithmSpec(N, OBS, ACT, settings, hp, envs_per_member=K, space=ddpg_hyperparameter_space(), seed=0)
    )
    with torch.no_grad():
        g = torch.Generator().manual_seed(5)
        for target, _ in ddpg._target_pairs:
            target.add_(0.05 * torch.randn(target.shape, generator=g))
    return ddpg


def reference(ddpg, i, variant):
    """Plain TorchRL loss + Adam (member i's lrs) + SoftUpdate, holding member i's weights."""
    v = VARIANTS[variant]
    actor = make_deterministic_actor(OBS, ACT, HIDDEN, "elu")
    critic = make_q_critic(OBS, ACT, HIDDEN, "elu")
    if v["double_q"]:
        ref = TD3Loss(
            actor,
            critic,
            bounds=(-1.0, 1.0),
            num_qvalue_nets=2,
            policy_noise=v.get("policy_noise", 0.2) if v["target_policy_smoothing"] else 0.0,
            noise_clip=v.get("noise_clip", 0.5),
            loss_function="l2",
        )
        critic_key = "qvalue_network_params"
    else:
        ref = DDPGLoss(actor, critic, loss_function="l2", delay_actor=True, delay_value=True)
        critic_key = "value_network_params"
    ref.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    updater = SoftUpdate(ref, tau=ddpg.settings.tau)  # before the copy: it initialises targets from the online nets
    ref_params = TensorDict.from_module(ref)
    keys = [k for k in ref_params.keys(True, True) if k[0].endswith("network_params")]
    assert len(keys) == len([k for k in ddpg.params.keys(True, True) if k[0].endswith("network_params")])
    for key in keys:
        ref_params.get(key).data.copy_(ddpg.params.get(key)[i])
    opts = [
        torch.optim.Adam(list(ref.actor_network_params.values(True, True)), lr=HP["actor_lr"][i], foreach=False),
        torch.optim.Adam(list(getattr(ref, critic_key).values(True, True)), lr=HP["critic_lr"][i], foreach=False),
    ]
    return ref, opts, updater, keys


def critic_loss(out):
    return out["loss_qvalue"] if "loss_qvalue" in out.keys() else out["loss_value"]


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_population_ddpg_loss_matches_torchrl_per_member(variant):
    ddpg = make_population(variant)
    data = nstep_batch(0, N, B, OBS, ACT)
    torch.manual_seed(77)
    out = ddpg.loss(data.clone())
    (out["loss_actor"] + out["loss_qvalue"]).sum().backward()
    grads = {k: p.grad.clone() for k, p in ddpg.params.items(True, True) if getattr(p, "grad", None) is not None}
    assert {k[0] for k in grads} == {"actor_network_params", ddpg.critic_key}
    for i in range(N):
        ref, _, _, _ = reference(ddpg, i, variant)
        torch.manual_seed(77)
        ref_out = ref(data[i].clone())
        torch.testing.assert_close(
            out["loss_actor"][i], ref_out["loss_actor"], atol=1e-5, rtol=1e-5, msg=f"{variant} member {i} actor"
        )
        torch.testing.assert_close(
            out["loss_qvalue"][i], critic_loss(ref_out), atol=1e-5, rtol=1e-5, msg=f"{variant} member {i} critic"
        )
        torch.testing.assert_close(out["q_value"][i], ref_out["pred_value"].mean(), atol=1e-5, rtol=1e-5)
        (ref_out["loss_actor"] + critic_loss(ref_out)).backward()
        ref_params = TensorDict.from_module(ref)
        for key, grad in grads.items():
            torch.testing.assert_close(
                grad[i], ref_params.get(key).grad, atol=1e-5, rtol=1e-4, msg=f"{variant} member {i} grad {key}"
            )


@pytest.mark.parametrize("variant", ["td3_smoothing", "ddpg_single_critic"])
def test_gradient_steps_match_torchrl_loss_adam_and_softupdate(variant):
    ddpg = make_population(variant)
    refs = [reference(ddpg, i, variant) for i in range(N)]
    for step in range(3):
        data = nstep_batch(20 + step, N, B, OBS, ACT)
        torch.manual_seed(300 + step)
        ddpg.gradient_step(data.clone())
        for i, (ref, opts, updater, _) in enumerate(refs):
            torch.manual_seed(300 + step)
            out = ref(data[i].clone())
            for opt in opts:
                opt.zero_grad()
            (out["loss_actor"] + critic_loss(out)).backward()
            for opt in opts:
                opt.step()
            updater.step()
    for i, (ref, _, _, keys) in enumerate(refs):
        ref_params = TensorDict.from_module(ref)
        for key in keys:  # online and target weights
            torch.testing.assert_close(
                ddpg.params.get(key)[i],
                ref_params.get(key).data,
                atol=1e-5,
                rtol=1e-4,
                msg=f"{variant} member {i} {key} after 3 steps",
            )

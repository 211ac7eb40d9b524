"""Oracle: the vmapped PBRL-SAC population on member i == TorchRL's SACLoss for member i alone.

The reference is a fresh ``SACLoss`` built from fresh networks, with member i's target entropy and
alpha passed to its constructor and member i's (online and target) weights copied in. SAC samples
actions inside the loss; the population runs the loss under ``vmap(randomness="same")``, which
draws each random tensor once with the per-member shape, exactly the draw a single-member loss
makes. Seeding the global RNG identically before the population call and before each reference
call therefore gives every member the reference's noise, so values and gradients must agree to
float32 rounding. (The flip side, documented in objectives/sac.py: within one gradient step the
members share that draw.)
"""

import math

import pytest
import torch
from offpolicy_batches import nstep_batch
from tensordict import TensorDict
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from pbrl_torchrl.objectives.offpolicy import make_q_critic
from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, make_tanh_normal_actor, sac_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec

N, OBS, ACT, K, B, GAMMA = 3, 5, 2, 2, 48, 0.9
HIDDEN = [16, 16]
HP = {
    "actor_lr": [1e-4, 5e-4, 1e-3],
    "critic_lr": [2e-4, 6e-4, 9e-4],
    "target_entropy": [-20.0, -15.0, -10.0],
}
LOG_ALPHA = [0.0, -0.7, 0.4]


def make_population():
    hp = TensorDict({k: torch.tensor(v, dtype=torch.float64) for k, v in HP.items()}, [N])
    settings = SACSettings(hidden=HIDDEN, activation="elu", batch_size=B, buffer_size=200, gamma=GAMMA)
    sac = PopulationSAC(
        AlgorithmSpec(N, OBS, ACT, settings, hp, envs_per_member=K, space=sac_hyperparameter_space(), seed=0)
    )
    with torch.no_grad():
        sac.params["log_alpha"].copy_(torch.tensor(LOG_ALPHA))
        g = torch.Generator().manual_seed(3)
        for target, _ in sac._target_pairs:  # targets different from the online critics
            target.add_(0.05 * torch.randn(target.shape, generator=g))
    return sac


def reference_loss(sac, i, with_updater=False):
    """Plain TorchRL: a fresh SACLoss with member i's coefficients and (copied) weights, and
    optionally its SoftUpdate (built first: constructing it copies the online weights into the targets)."""
    actor = make_tanh_normal_actor(OBS, ACT, HIDDEN, "elu")
    critic = make_q_critic(OBS, ACT, HIDDEN, "elu")
    ref = SACLoss(
        actor,
        critic,
        num_qvalue_nets=2,
        loss_function="l2",
        alpha_init=math.exp(LOG_ALPHA[i]),
        target_entropy=HP["target_entropy"][i],
    )
    ref.make_value_estimator(ValueEstimators.TD0, gamma=GAMMA)
    updater = SoftUpdate(ref, tau=sac.settings.tau) if with_updater else None
    ref_params = TensorDict.from_module(ref)
    copied = 0
    for key in ref_params.keys(True, True):
        if key[0].endswith("network_params"):
            ref_params.get(key).data.copy_(sac.params.get(key)[i])
            copied += 1
    assert copied == len([k for k in sac.params.keys(True, True) if k[0].endswith("network_params")])
    # the population's per-member coefficient tensors hold exactly what the reference was built with
    assert sac.params["_target_entropy"][i].item() == pytest.approx(float(ref.target_entropy))
    assert sac.params["log_alpha"][i].item() == pytest.approx(ref.log_alpha.item(), abs=1e-6)
    return (ref, updater) if with_updater else ref


def test_population_sac_loss_matches_torchrl_per_member_values_and_gradients():
    sac = make_population()
    data = nstep_batch(0, N, B, OBS, ACT)
    torch.manual_seed(1234)
    out = sac.loss(data.clone())
    (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).sum().backward()
    grads = {k: p.grad.clone() for k, p in sac.params.items(True, True) if getattr(p, "grad", None) is not None}
    assert any(k[0] == "actor_network_params" for k in grads if isinstance(k, tuple))
    assert any(k[0] == "qvalue_network_params" for k in grads if isinstance(k, tuple))
    assert "log_alpha" in grads
    for i in range(N):
        ref = reference_loss(sac, i)
        torch.manual_seed(1234)
        ref_out = ref(data[i].clone())
        for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
            torch.testing.assert_close(out[key][i], ref_out[key], atol=1e-5, rtol=1e-5, msg=f"member {i} {key}")
        torch.testing.assert_close(out["alpha"][i], ref_out["alpha"], atol=1e-6, rtol=1e-6)
        (ref_out["loss_actor"] + ref_out["loss_qvalue"] + ref_out["loss_alpha"]).backward()
        ref_params = TensorDict.from_module(ref)
        for key, grad in grads.items():
            ref_grad = ref_params.get(key).grad
            assert ref_grad is not None, key
            torch.testing.assert_close(grad[i], ref_grad, atol=1e-5, rtol=1e-4, msg=f"member {i} grad {key}")


def test_gradient_steps_match_torchrl_loss_adam_and_softupdate():
    """Three full steps (loss, backward, actor/critic/alpha Adam with member i's lrs, soft target
    update) against TorchRL's SACLoss + torch.optim.Adam + SoftUpdate for each member."""
    sac = make_population()
    refs, opts, updaters = [], [], []
    for i in range(N):
        ref, updater = reference_loss(sac, i, with_updater=True)
        refs.append(ref)
        opts.append(
            [
                torch.optim.Adam(
                    list(ref.actor_network_params.values(True, True)), lr=HP["actor_lr"][i], foreach=False
                ),
                torch.optim.Adam(
                    list(ref.qvalue_network_params.values(True, True)), lr=HP["critic_lr"][i], foreach=False
                ),
                torch.optim.Adam([ref.log_alpha], lr=0.005, foreach=False),
            ]
        )
        updaters.append(updater)
    for step in range(3):
        data = nstep_batch(10 + step, N, B, OBS, ACT)
        torch.manual_seed(100 + step)
        sac.gradient_step(data.clone())
        for i in range(N):
            torch.manual_seed(100 + step)
            out = refs[i](data[i].clone())
            for opt in opts[i]:
                opt.zero_grad()
            (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
            for opt in opts[i]:
                opt.step()
            updaters[i].step()
    for i in range(N):
        ref_params = TensorDict.from_module(refs[i])
        for key in ref_params.keys(True, True):
            if key[0].endswith("network_params") or key == "log_alpha":
                torch.testing.assert_close(
                    sac.params.get(key)[i],
                    ref_params.get(key).data,
                    atol=1e-5,
                    rtol=1e-4,
                    msg=f"member {i} {key} after 3 steps",
                )
    assert torch.equal(sac.optimizers["actor"].state["step"], torch.full((N,), 3.0, dtype=torch.float64))


def test_collection_policy_is_a_tanh_normal_sample_of_each_members_actor():
    sac = make_population()
    obs = torch.randn(N * K, OBS)
    sac.replay.written = sac.settings.warmup_steps  # past the warm-up
    policy = sac.policy()
    g_state = sac.generator.get_state()
    action = policy(TensorDict({"observation": obs}, [N * K]))["action"]
    assert action.shape == (N * K, ACT) and action.abs().max() <= 1
    det = sac.policy(deterministic=True)(TensorDict({"observation": obs}, [N * K]))["action"]
    sac.generator.set_state(g_state)
    eps = torch.randn(N, K, ACT, generator=sac.generator)
    for i in range(N):
        ref = reference_loss(sac, i)
        with ref.actor_network_params.to_module(ref.actor_network):
            td = ref.actor_network.module[0](TensorDict({"observation": obs[i * K : (i + 1) * K]}, [K]))
        loc, scale = td["loc"], td["scale"]
        assert scale.log().min() >= -5 - 1e-5 and scale.log().max() <= 5 + 1e-5
        torch.testing.assert_close(det[i * K : (i + 1) * K], torch.tanh(loc))
        torch.testing.assert_close(action[i * K : (i + 1) * K], torch.tanh(loc + scale * eps[i]))


def test_target_entropy_hyperparameter_reaches_the_loss_and_alpha_moves_toward_it():
    sac = make_population()
    sac.hyperparameters["target_entropy"][1] = -12.5
    sac.apply_hyperparameters()
    assert sac.params["_target_entropy"][1].item() == -12.5
    data = nstep_batch(1, N, B, OBS, ACT)
    torch.manual_seed(0)
    out = sac.loss(data)
    out["loss_alpha"].sum().backward()
    # d loss_alpha / d log_alpha = -(log_prob + target_entropy): with target entropy far below the
    # policy's entropy, alpha must decrease (positive gradient) for every member
    assert torch.all(sac.params["log_alpha"].grad > 0)

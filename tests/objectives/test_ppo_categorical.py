"""PBRL-PPO with discrete actions: member i's loss is TorchRL's ``ClipPPOLoss`` over a
``OneHotCategorical`` actor holding member i's weights (its entropy bonus included); the
collection policy draws one-hot actions with the right log-probabilities; a failed member cannot
stop its envs; CartPole comes through ``make_env`` one-hot; the off-policy algorithms refuse it."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.modules.policy import categorical_actor
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.ppo_categorical import categorical_entropy, sample_one_hot
from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec

N, OBS, ACTIONS, B = 4, 5, 3, 64


def population(**kw):
    space = ppo_hyperparameter_space(discrete=True)
    hp = space.sample(N, torch.Generator().manual_seed(0))
    settings = PPOSettings(hidden=[16, 16], **kw)
    return PopulationPPO(AlgorithmSpec(N, OBS, ACTIONS, settings, hp, space=space, seed=0, discrete_actions=True))


def one_hot_batch(seed):
    g = torch.Generator().manual_seed(seed)
    index = torch.randint(0, ACTIONS, (N, B), generator=g)
    return TensorDict(
        {
            "observation": torch.randn(N, B, OBS, generator=g),
            "action": torch.nn.functional.one_hot(index, ACTIONS),
            "action_log_prob": torch.log(torch.rand(N, B, generator=g) * 0.6 + 0.2),
            "advantage": torch.randn(N, B, 1, generator=g),
            "value_target": torch.randn(N, B, 1, generator=g),
        },
        [N, B],
    )


def test_the_space_has_no_variance_and_mutates_the_entropy_coefficient():
    ppo = population()
    assert ppo.space.names == ["kl_threshold", "entropy_coeff"]
    assert ppo.space.mutable_names == ["kl_threshold", "entropy_coeff"]
    assert ppo.update_path == "torchrl"


def test_population_loss_matches_torchrl_clip_ppo_loss_with_its_entropy_bonus_per_member():
    ppo = population()
    data = one_hot_batch(0)
    out = ppo.loss(data)
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    total.sum().backward()
    for i in range(N):
        member = ppo.loss.member_networks(i)
        reference = ClipPPOLoss(
            member["actor_network"],
            member["critic_network"],
            entropy_bonus=True,
            entropy_coeff=float(ppo.hyperparameters["entropy_coeff"][i]),
            loss_critic_type="l2",
            normalize_advantage=True,
        )
        ref = reference(data[i])
        for key in ("loss_objective", "loss_critic", "loss_entropy"):
            torch.testing.assert_close(out[key][i], ref[key].reshape(()), atol=1e-5, rtol=1e-5, msg=f"{i} {key}")
        (ref["loss_objective"] + ref["loss_critic"] + ref["loss_entropy"]).backward()
        stacked = ppo.loss.params.get(("actor_network_params", "module", "0", "module", "0", "weight"))
        torch.testing.assert_close(
            stacked.grad[i], member["actor_network"].module[0].module[0].weight.grad, atol=1e-5, rtol=1e-4
        )


def test_the_policy_draws_one_hot_actions_with_their_log_probabilities():
    ppo = population()
    obs = torch.randn(N * 6, OBS)
    td = ppo.policy()(TensorDict({"observation": obs}, [N * 6]))
    action, logits = td["action"], td["logits"]
    assert action.dtype == torch.int64 and torch.equal(action.sum(-1), torch.ones(N * 6, dtype=torch.int64))
    expected = torch.log_softmax(logits, -1).gather(-1, action.argmax(-1, keepdim=True)).squeeze(-1)
    torch.testing.assert_close(td["action_log_prob"], expected)
    deterministic = ppo.policy(deterministic=True)(TensorDict({"observation": obs}, [N * 6]))
    assert torch.equal(deterministic["action"].argmax(-1), logits.argmax(-1))
    members = ppo.normalizer.normalize(obs.reshape(N, 6, OBS))
    for i in range(N):  # the exported member plays the deterministic action
        assert torch.equal(ppo.member_actor(i)(members[i]).argmax(-1), logits.reshape(N, 6, -1)[i].argmax(-1))


def test_a_member_with_non_finite_logits_still_hands_its_envs_valid_actions():
    logits = torch.tensor([[0.0, 2.0, -1.0], [float("nan"), 30.0, 0.0]]).repeat(2000, 1)
    torch.manual_seed(0)
    action, log_prob = sample_one_hot(logits, deterministic=False, dtype=torch.int64)
    assert torch.equal(action.sum(-1), torch.ones(4000, dtype=torch.int64))
    assert torch.isfinite(log_prob[0::2]).all() and not torch.isfinite(log_prob[1::2]).any()
    shares = action[1::2].float().mean(0)  # the broken rows draw uniformly, not by their finite logits
    assert (shares - 1 / 3).abs().max() < 0.05, shares


def test_a_learned_log_std_is_refused_for_discrete_actions():
    with pytest.raises(ValueError, match=r"^ppo.action_std: 'learned' sets a Gaussian's log-std"):
        population(action_std="learned")


def test_categorical_entropy_is_torchs():
    logits = torch.randn(7, 4)
    expected = torch.distributions.Categorical(logits=logits).entropy()
    torch.testing.assert_close(categorical_entropy(logits), expected)


def test_cartpole_comes_one_hot_through_make_env_and_from_env_reads_it():
    env = make_env("gym:CartPole-v1", num_envs=4, seed=0)
    spec = AlgorithmSpec.from_env(env, 2, PPOSettings(hidden=[8]))
    assert (spec.discrete_actions, spec.action_dim, spec.obs_dim, spec.envs_per_member) == (True, 2, 4, 2)
    ppo = PopulationPPO(spec)
    rollout = env.rollout(5, ppo.policy())
    assert rollout["action"].shape == (4, 5, 2)
    with pytest.raises(ValueError, match="discrete actions are PPO's only"):
        PopulationSAC(AlgorithmSpec.from_env(env, 2, SACSettings(hidden=[8])))


def test_a_users_logits_network_is_checked_against_the_number_of_actions():
    with pytest.raises(ValueError, match=r"it must give \[2, 3\] \(the logits of the actions\)"):
        PopulationPPO(
            AlgorithmSpec(
                N,
                OBS,
                ACTIONS,
                PPOSettings(hidden=[8]),
                discrete_actions=True,
                actor_network=lambda: torch.nn.Linear(OBS, 2),
            )
        )
    actor = categorical_actor(torch.nn.Linear(OBS, ACTIONS))
    assert actor(TensorDict({"observation": torch.randn(3, OBS)}, [3]))["action"].shape == (3, ACTIONS)

"""A PPO population of the user's own networks (``AlgorithmSpec(actor_network=...,
critic_network=...)``): built per member under the member's seed, trained with TorchRL's
``ClipPPOLoss`` under vmap (bit-identical to the reference path when the networks are the
package's MLPs), exploited leaf by leaf, copied back out as plain and TensorDict modules, and
refused in one line when it cannot work."""

import pytest
import torch
from offpolicy_batches import collected_batch
from ppo_batches import loss_batch, random_batch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import ClipPPOLoss

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.modules.member_policy import member_module, member_policy
from pbrl_torchrl.modules.policy import make_mlp
from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec
from pbrl_torchrl.population import exploit_
from pbrl_torchrl.population.hyperparameters import Hyperparameter, HyperparameterSpace

N, OBS, ACT = 4, 3, 2


class LayerNormActor(nn.Module):
    """Not an MLP the fused loss knows: a LayerNorm between the layers."""

    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(OBS, 16), nn.LayerNorm(16), nn.Tanh())
        self.out = nn.Linear(16, ACT)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(x))


def settings(**kw):
    return PPOSettings(hidden=[8, 8], horizon=16, minibatch_size=16, epochs=2, **kw)


def population(space=None, hp=None, **networks):
    space = space or ppo_hyperparameter_space()
    hp = hp if hp is not None else space.sample(N, torch.Generator().manual_seed(0))
    return PopulationPPO(AlgorithmSpec(N, OBS, ACT, settings(), hp, space=space, seed=0, **networks))


def train(ppo, iterations=3):
    for i in range(iterations):
        ppo.update(random_batch(i, n=N, obs=OBS, act=ACT))
    return ppo


def test_the_package_mlps_given_as_user_networks_train_bit_identically_to_the_reference_path():
    space = ppo_hyperparameter_space()
    hp = space.sample(N, torch.Generator().manual_seed(0))
    reference = train(PopulationPPO(AlgorithmSpec(N, OBS, ACT, settings(fused_update=False), hp, space=space, seed=0)))
    user = train(
        population(
            space,
            hp,
            actor_network=lambda: make_mlp(OBS, ACT, [8, 8], "elu"),
            critic_network=lambda: make_mlp(OBS, 1, [8, 8], "elu"),
        )
    )
    assert (reference.update_path, user.update_path) == ("torchrl", "torchrl")
    assert list(reference.params.keys(True, True)) == list(user.params.keys(True, True))
    for key, value in reference.params.items(True, True):
        assert torch.equal(value, user.params.get(key)), key
    obs = torch.randn(5, OBS)
    assert torch.equal(user.member_actor(2)(obs), reference.member_actor(2)(obs))


def test_a_module_is_reinitialised_per_member_and_the_default_stays_fused():
    ppo = population(actor_network=LayerNormActor())
    weight = ppo.params.get(("actor_network_params", "module", "0", "module", "0", "body", "0", "weight"))
    assert not torch.equal(weight[0], weight[1])
    assert population().update_path == "fused"
    assert ppo.update_path == "torchrl"


def test_user_networks_learn_from_their_own_data_and_exploit_leaf_by_leaf():
    ppo = train(population(actor_network=LayerNormActor()))
    before = ppo.params.clone()
    assert not torch.equal(
        before.get(("actor_network_params", "module", "0", "module", "0", "out", "weight"))[0],
        population(actor_network=LayerNormActor()).params.get(
            ("actor_network_params", "module", "0", "module", "0", "out", "weight")
        )[0],
    )  # it trained
    child_hp = ppo.hyperparameters[[2]].clone()
    exploit_(ppo, torch.tensor([0]), torch.tensor([2]), child_hp)
    for key, value in ppo.params.items(True, True):
        assert torch.equal(value[0], before.get(key)[2]), key  # the child is the parent
        for untouched in (1, 2, 3):
            assert torch.equal(value[untouched], before.get(key)[untouched]), key
    for key, value in ppo.optimizer.state.items(True, True):
        assert torch.equal(value[0], value[2]), key


def test_a_member_copied_out_acts_as_the_population_does():
    ppo = train(population(actor_network=LayerNormActor()))
    obs = torch.randn(N, 1, OBS) * 2
    loc, _ = ppo.actor_mean_and_scale(ppo.normalizer.normalize(obs))
    for i in range(N):
        module = member_module(ppo, i)
        torch.testing.assert_close(module(obs[i]), loc[i], atol=1e-6, rtol=1e-6)
        out = member_policy(ppo, i)(TensorDict({"observation": obs[i]}, [1]))
        torch.testing.assert_close(out["action"], loc[i], atol=1e-6, rtol=1e-6)


def test_member_policy_runs_a_torchrl_rollout():
    env = make_env("gym:Pendulum-v1", num_envs=2, seed=0)
    ppo = PopulationPPO(AlgorithmSpec.from_env(env, 2, settings(), actor_network=lambda: nn.Linear(3, 1)))
    rollout = make_env("gym:Pendulum-v1", num_envs=1, seed=1).rollout(6, member_policy(ppo, 1))
    assert rollout["action"].shape == (1, 6, 1) and torch.isfinite(rollout["next", "reward"]).all()


def test_a_tuned_coefficient_reaches_the_loss_of_user_networks():
    space = HyperparameterSpace([*ppo_hyperparameter_space(), Hyperparameter("clip_epsilon", 0.05, 0.4, 0.2)])
    hp = space.defaults(N)
    hp["clip_epsilon"] = torch.tensor([0.05, 0.1, 0.2, 0.4], dtype=torch.float64)
    ppo = population(space, hp, actor_network=LayerNormActor())
    data = loss_batch(0, N, 64, OBS, ACT)
    out = ppo.minibatch_loss(data)
    for i in range(N):
        member = ppo.loss.member_networks(i)
        reference = ClipPPOLoss(
            member["actor_network"],
            member["critic_network"],
            clip_epsilon=float(hp["clip_epsilon"][i]),
            entropy_bonus=False,
            normalize_advantage=True,
        )(data[i])
        for key in ("loss_objective", "clip_fraction"):
            torch.testing.assert_close(out[key][i], reference[key].mean().reshape(()), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    ("networks", "message"),
    [
        (
            {"actor_network": lambda: nn.Linear(OBS, 5)},
            r"^actor_network maps a \[2, 3\] observation batch to \(2, 5\); it must give \[2, 2\] \(the Gaussian's mean\)$",
        ),
        (
            {"critic_network": lambda: nn.Linear(OBS, 2)},
            r"^critic_network maps a \[2, 3\] observation batch to \(2, 2\); it must give \[2, 1\] \(the state value\)$",
        ),
        (
            {"actor_network": lambda: nn.Linear(7, ACT)},
            r"^actor_network fails on a \[2, 3\] observation batch",
        ),
    ],
)
def test_a_network_of_the_wrong_size_is_refused_in_one_line(networks, message):
    with pytest.raises(ValueError, match=message):
        population(**networks)


def test_a_module_that_cannot_be_reinitialised_is_refused():
    class Frozen(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.w = nn.Parameter(torch.zeros(OBS, ACT))

        def forward(self, x):
            return x @ self.w

    with pytest.raises(ValueError, match=r"parameter 'w' of Frozen is reset by no submodule's reset_parameters"):
        population(actor_network=Frozen())

    class HalfReset(nn.Module):  # its Linear resets; its own gain would start equal in every member
        def __init__(self) -> None:
            super().__init__()
            self.linear = nn.Linear(OBS, ACT)
            self.gain = nn.Parameter(torch.randn(ACT))

        def forward(self, x):
            return self.linear(x) * self.gain

    with pytest.raises(ValueError, match=r"^actor_network: parameter 'gain' of HalfReset .*lambda: HalfReset"):
        population(actor_network=HalfReset())
    ppo = population(actor_network=lambda: HalfReset())  # built per member: every parameter drawn anew
    gain = ppo.params.get(("actor_network_params", "module", "0", "module", "0", "gain"))
    assert not torch.equal(gain[0], gain[1])


OFF_POLICY = {
    "sac": (PopulationSAC, SACSettings, sac_hyperparameter_space, 2 * ACT),
    "ddpg": (PopulationDDPG, DDPGSettings, ddpg_hyperparameter_space, ACT),
}
K = 2


class QNetwork(nn.Module):
    """A user's Q network: (observation, action) -> value, a LayerNorm inside."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(OBS + ACT, 16), nn.LayerNorm(16), nn.Tanh(), nn.Linear(16, 1))

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], -1))


def off_policy(algorithm, fused=True, **networks):
    cls, settings_cls, space_fn, _ = OFF_POLICY[algorithm]
    settings = settings_cls(hidden=[8, 8], batch_size=16, buffer_size=60, warmup_steps=2, epochs=2, fused_update=fused)
    space = space_fn()
    hp = space.sample(N, torch.Generator().manual_seed(0))
    return cls(AlgorithmSpec(N, OBS, ACT, settings, hp, space=space, envs_per_member=K, seed=0, **networks))


def train_off_policy(algo):
    for i in range(8):
        algo.update(collected_batch(i, N, K, OBS, ACT))
    return algo


@pytest.mark.parametrize("algorithm", list(OFF_POLICY))
def test_off_policy_user_networks_of_the_package_mlps_train_as_the_reference_path(algorithm):
    out = OFF_POLICY[algorithm][3]
    reference = train_off_policy(off_policy(algorithm, fused=False))  # built and trained before the other:
    user = off_policy(  # the TorchRL losses draw from torch's global RNG
        algorithm,
        actor_network=lambda: make_mlp(OBS, out, [8, 8], "elu"),
        critic_network=lambda: make_mlp(OBS + ACT, 1, [8, 8], "elu"),
    )
    train_off_policy(user)
    assert (reference.update_path, user.update_path, off_policy(algorithm).update_path) == (
        "torchrl",
        "torchrl",
        "fused",
    )
    for key, value in reference.params.items(True, True):
        assert torch.equal(value, user.params.get(key)), key
    obs = torch.randn(5, OBS)
    assert torch.equal(user.member_actor(2)(obs), reference.member_actor(2)(obs))


@pytest.mark.parametrize("algorithm", list(OFF_POLICY))
def test_off_policy_user_networks_train_exploit_and_act_as_copied_out(algorithm):
    out = OFF_POLICY[algorithm][3]
    actor = lambda: nn.Sequential(nn.Linear(OBS, 16), nn.LayerNorm(16), nn.Tanh(), nn.Linear(16, out))  # noqa: E731
    algo = train_off_policy(off_policy(algorithm, actor_network=actor, critic_network=QNetwork()))
    assert algo.gradient_steps > 0 and not algo.failed.any()
    before = algo.params.clone()
    exploit_(algo, torch.tensor([1]), torch.tensor([3]), algo.hyperparameters[[3]].clone())
    for key, value in algo.params.items(True, True):
        assert torch.equal(value[1], before.get(key)[3]), key
        assert torch.equal(value[0], before.get(key)[0]), key
    obs = torch.randn(N, 5, OBS)
    acted = algo.act(obs, deterministic=True)
    for i in range(N):
        torch.testing.assert_close(algo.member_actor(i)(obs[i]), acted[i], atol=1e-6, rtol=1e-6)


def test_a_q_network_of_the_wrong_size_is_refused_in_one_line():
    with pytest.raises(
        ValueError,
        match=r"^critic_network maps \(observation \[2, 3\], action \[2, 2\]\) to \(2, 2\); it must give \[2, 1\] \(the Q value\)$",
    ):
        off_policy("sac", critic_network=lambda: make_mlp(OBS + ACT, 2, [8], "elu"))
    with pytest.raises(
        ValueError, match=r"^actor_network maps a \[2, 3\] observation batch to \(2, 2\); it must give \[2, 4\]"
    ):
        off_policy("sac", actor_network=lambda: nn.Linear(OBS, ACT))

"""AlgorithmSpec: one construction value for every population algorithm, sizes from the env."""

import warnings

import pytest
import torch
from torchrl.envs import GymEnv, StepCounter, TransformedEnv

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC
from pbrl_torchrl.objectives.settings import SACSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec


def test_from_env_takes_the_sizes_and_the_envs_per_member_from_the_env():
    env = make_env("gym:Pendulum-v1", num_envs=8, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the package's env acts in [-1, 1]: nothing to say
        spec = AlgorithmSpec.from_env(env, 4, PPOSettings(hidden=[8]))
    assert (spec.num_members, spec.obs_dim, spec.action_dim, spec.envs_per_member) == (4, 3, 1, 2)
    with pytest.raises(ValueError, match="8 envs, not a multiple of num_members=3"):
        AlgorithmSpec.from_env(env, 3, PPOSettings())


def test_an_env_acting_outside_unit_bounds_is_named():
    env = TransformedEnv(GymEnv("Pendulum-v1"), StepCounter())  # actions in [-2, 2]
    with pytest.warns(UserWarning, match=r"action bounds are \[-2, 2\], not \[-1, 1\]"):
        AlgorithmSpec.from_env(env, 1, PPOSettings())


def test_the_space_and_its_defaults_fill_what_the_spec_leaves_out():
    ppo = PopulationPPO(AlgorithmSpec(3, 4, 2, PPOSettings(hidden=[8], action_std="learned")))
    assert ppo.space.names == ppo_hyperparameter_space(action_std="learned").names
    torch.testing.assert_close(ppo.hyperparameters["kl_threshold"], ppo.space.defaults(3)["kl_threshold"])
    sac = PopulationSAC(AlgorithmSpec(2, 4, 2, SACSettings(hidden=[8], buffer_size=16), envs_per_member=3))
    assert sac.envs_per_member == 3 and sac.spec.envs_per_member == 3


@pytest.mark.parametrize("field,value", [("num_members", 0), ("obs_dim", 2.5), ("envs_per_member", True)])
def test_bad_sizes_are_refused_by_name(field, value):
    sizes = {"num_members": 2, "obs_dim": 3, "action_dim": 1, "envs_per_member": 1, field: value}
    with pytest.raises(ValueError, match=f"AlgorithmSpec.{field} must be a positive integer, got {value!r}"):
        AlgorithmSpec(
            sizes["num_members"],
            sizes["obs_dim"],
            sizes["action_dim"],
            PPOSettings(),
            envs_per_member=sizes["envs_per_member"],
        )


def test_an_env_the_networks_cannot_take_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"actions are Categorical .*one-hot OneHot spec's actions"):
        AlgorithmSpec.from_env(GymEnv("CartPole-v1", categorical_action_encoding=True), 1, PPOSettings())
    assert AlgorithmSpec.from_env(GymEnv("CartPole-v1"), 1, PPOSettings()).discrete_actions  # one-hot: PPO takes it
    with pytest.raises(ValueError, match=r"'observation' is shaped \(2, 3\) per env: .*FlattenObservation"):
        AlgorithmSpec.from_env(_ImageEnv(), 1, PPOSettings())


class _ImageEnv:
    """The spec surface from_env reads, of an env with [2, 3] observations."""

    batch_size = torch.Size([])

    def __init__(self):
        from torchrl.data import Bounded, Composite, Unbounded

        self.observation_spec = Composite(observation=Unbounded(shape=(2, 3)))
        self.full_action_spec = Composite(action=Bounded(-1.0, 1.0, shape=(2,)))

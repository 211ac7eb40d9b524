"""Rolling fitness windows: the last K episodes, the last W env steps, or since the last evolution."""

import pytest
import torch
from tensordict import TensorDict

from pbrl_torchrl.population import (
    FitnessTracker,
    Hyperparameter,
    HyperparameterSpace,
    PerturbMutation,
    PopulationTrainer,
)


def ends(member, returns):
    return torch.tensor(member), torch.tensor(returns, dtype=torch.float64)


def test_episode_window_is_the_mean_of_the_last_k_episodes():
    f = FitnessTracker(2, "episodes", 3)
    f.observe(*ends([0, 0, 1], [1.0, 2.0, 10.0]))
    assert f.fitness().tolist() == [1.5, 10.0]
    f.observe(*ends([0, 0, 0], [3.0, 4.0, 5.0]))  # member 0's last three: 3, 4, 5
    assert f.fitness().tolist() == [4.0, 10.0]


def test_env_step_window_forgets_episodes_older_than_w_steps():
    f = FitnessTracker(2, "env_steps", 100)
    f.observe(*ends([0, 1], [1.0, 2.0]), env_steps=50)
    f.observe(*ends([0], [3.0]), env_steps=120)  # the batch at 50 is still inside (50 > 120 - 100)
    assert f.fitness().tolist() == [2.0, 2.0]
    f.observe(*ends([0], [5.0]), env_steps=160)  # now 50 left the window: member 0 -> mean(3, 5)
    assert f.fitness()[0].item() == 4.0
    assert f.fitness()[1].item() == 2.0  # nothing in member 1's window: its previous value
    f.close_window()
    f.env_steps = 10_000  # everything left the window
    assert f.fitness().tolist() == [4.0, 2.0]


def test_rolling_windows_roll_on_across_an_evolution_and_children_inherit_the_parent_window():
    f = FitnessTracker(2, "episodes", 4)
    f.observe(*ends([0, 0, 1, 1], [1.0, 3.0, 10.0, 20.0]))
    assert f.close_window().tolist() == [2.0, 15.0]
    assert f.fitness().tolist() == [2.0, 15.0]  # not cleared
    f.inherit(torch.tensor([0]), torch.tensor([1]))
    assert f.fitness().tolist() == [15.0, 15.0]
    f.observe(*ends([0, 0], [0.0, 0.0]))  # the child's own episodes push the parent's out
    assert f.fitness()[0].item() == 7.5


def test_evolution_window_clears_at_each_evolution():
    f = FitnessTracker(1, "evolution")
    f.observe(*ends([0], [1.0]))
    f.close_window()
    f.observe(*ends([0], [9.0]))
    assert f.fitness().item() == 9.0


def test_late_learner_ranks_first_under_a_rolling_window_and_last_since_step_0():
    """The issue's case: member 0 starts worse and ends better; 'since step 0' ranks it last."""
    rolling, since_start = FitnessTracker(2, "episodes", 2), FitnessTracker(2, "evolution")
    early = ends([0, 0, 0, 0, 1, 1, 1, 1], [-100.0, -100.0, -100.0, -100.0, 0.0, 0.0, 0.0, 0.0])
    late = ends([0, 0, 1, 1], [50.0, 50.0, 10.0, 10.0])
    for f in (rolling, since_start):
        f.observe(*early)
        f.observe(*late)
    assert int(rolling.fitness().argmax()) == 0
    assert int(since_start.fitness().argmax()) == 1


def test_trainer_feeds_episodes_in_the_order_they_ended():
    """Two episodes end in one batch, the later one in env 0: the K = 1 window keeps the later one."""
    members = type("M", (), {})()
    members.num_members = 1
    members.hyperparameters = TensorDict({"x": torch.ones(1, dtype=torch.float64)}, [1])
    space = HyperparameterSpace([Hyperparameter("x", 0.1, 10.0, 1.0)])
    pbt = PopulationTrainer(members, space, PerturbMutation(), n_start=10**9, n_evo=10, fitness_size=1)
    done = torch.zeros(1, 2, 5, 1, dtype=torch.bool)
    ret = torch.zeros(1, 2, 5, 1)
    done[0, 0, 4], ret[0, 0, 4] = True, 7.0  # env 0 ends last (t = 4)
    done[0, 1, 1], ret[0, 1, 1] = True, 3.0  # env 1 ends first (t = 1)
    pbt.observe(TensorDict({"next": {"done": done, "episode_reward": ret}}, [1, 2, 5]))
    assert pbt.fitness.fitness().item() == 7.0


def test_state_round_trip_and_mismatched_window_is_refused():
    f = FitnessTracker(2, "env_steps", 50)
    f.observe(*ends([0, 1], [1.0, 2.0]), env_steps=10)
    g = FitnessTracker(2, "env_steps", 50)
    g.load_state_dict(f.state_dict())
    assert g.fitness().tolist() == f.fitness().tolist() and g.env_steps == 10
    with pytest.raises(ValueError, match="fitness window is 'env_steps'"):
        FitnessTracker(2, "episodes", 50).load_state_dict(f.state_dict())


def test_bad_window_names_the_allowed_values():
    with pytest.raises(ValueError, match="'episodes', 'env_steps', 'evolution'"):
        FitnessTracker(2, "recent")

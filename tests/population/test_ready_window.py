"""The ready window (population.ready_after_episodes, population.ready_after_env_steps) and the child window (population.fitness.child_window)."""

import torch
from tensordict import TensorDict

from pbrl_torchrl.population import (
    FitnessTracker,
    Hyperparameter,
    HyperparameterSpace,
    PerturbMutation,
    PopulationTrainer,
)
from pbrl_torchrl.population.selection import plan_exploit

SPACE = HyperparameterSpace([Hyperparameter("x", 0.1, 100.0, 1.0)])


class ToyMembers:
    def __init__(self, n):
        self.num_members = n
        self.hyperparameters = TensorDict({"x": torch.linspace(1, 2, n, dtype=torch.float64)}, [n])
        self.weights = TensorDict({"w": torch.arange(n, dtype=torch.float32)}, [n])

    def member_state(self):
        return {"weights": self.weights}

    def apply_hyperparameters(self):
        pass


def one_episode_each(returns):
    """A member-major batch of 1 env x 4 steps per member; every member finishes one episode."""
    n = len(returns)
    done = torch.zeros(n, 1, 4, 1, dtype=torch.bool)
    ret = torch.zeros(n, 1, 4, 1)
    done[:, 0, 3] = True
    ret[:, 0, 3, 0] = torch.as_tensor(returns, dtype=torch.float32)
    return TensorDict({"next": {"done": done, "episode_reward": ret}}, [n, 1, 4])


def test_an_all_ready_mask_gives_the_plan_and_draws_of_no_mask():
    fitness = torch.tensor([3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0])
    a, b = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    plain = plan_exploit(fitness, 0.25, a)
    masked = plan_exploit(fitness, 0.25, b, ready=torch.ones(8, dtype=torch.bool))
    for field in ("ranking", "top", "bottom", "children", "parents"):
        assert torch.equal(getattr(plain, field), getattr(masked, field))
    assert torch.equal(a.get_state(), b.get_state())


def test_members_not_ready_are_neither_replaced_nor_copied():
    torch.manual_seed(0)
    n = 8

    def run(ready_episodes):
        pbt = PopulationTrainer(
            ToyMembers(n),
            SPACE,
            PerturbMutation(),
            n_start=0,
            n_evo=4,
            seed=5,
            fitness_window="episodes",
            fitness_size=2,
            ready_episodes=ready_episodes,
        )
        returns = torch.Generator().manual_seed(1)
        episodes_since = {}  # child -> episodes finished since it was replaced
        used_fresh = 0
        plans = 0
        for _ in range(40):  # an evolution after every batch, one episode per member per batch
            for m in episodes_since:
                episodes_since[m] += 1
            plan = pbt.step(one_episode_each(torch.rand(n, generator=returns) * 10))
            if plan is None or len(plan) == 0:
                continue
            plans += 1
            # a member replaced fewer than 3 episodes ago, chosen again as a child or as a parent
            used_fresh += sum(episodes_since.get(m, 3) < 3 for m in plan.children.tolist() + plan.parents.tolist())
            for m in plan.children.tolist():
                episodes_since[m] = 0
        return plans, used_fresh

    plans, used_fresh = run(ready_episodes=3)
    assert plans >= 20 and used_fresh == 0
    # the same run without a window does use members replaced fewer than 3 episodes ago
    plans_off, used_fresh_off = run(ready_episodes=0)
    assert plans_off == 40 and used_fresh_off > 0


def test_ready_env_steps_window_and_checkpoint_round_trip():
    f = FitnessTracker(4, "episodes", 5, ready_env_steps=100)
    f.env_steps = 50
    f.restart(torch.tensor([1]))
    assert f.ready().tolist() == [True, False, True, True]
    f.env_steps = 149
    restored = FitnessTracker(4, "episodes", 5, ready_env_steps=100)
    restored.load_state_dict(f.state_dict())
    assert restored.ready().tolist() == [True, False, True, True]
    restored.env_steps = 150
    assert restored.ready().all()


def test_no_ready_window_keeps_the_checkpoint_keys_it_always_had():
    assert set(FitnessTracker(4, "episodes", 5).state_dict()) == {
        "last_fitness",
        "evaluated",
        "failed",
        "recent",
        "window",
        "size",
        "source",
        "env_steps",
    }


def test_child_window_inherit_keeps_the_parent_episodes_and_empty_drops_them():
    for window in ("episodes", "env_steps", "evolution"):
        inherit = FitnessTracker(2, window, 100)
        empty = FitnessTracker(2, window, 100, child_window="empty")
        for f in (inherit, empty):
            f.observe(torch.tensor([0, 1, 1]), torch.tensor([1.0, 10.0, 20.0], dtype=torch.float64), env_steps=10)
            if window != "evolution":  # the evolution window closes (empties) at the evolution itself
                f.inherit(torch.tensor([0]), torch.tensor([1]))
            else:
                f.close_window()
                f.inherit(torch.tensor([0]), torch.tensor([1]))
            assert f.fitness().tolist() == [15.0, 15.0]  # the parent's, before the child's own episode
            f.observe(torch.tensor([0]), torch.tensor([3.0], dtype=torch.float64), env_steps=20)
        if window == "evolution":  # nothing left to inherit: both are the child's own episode
            assert inherit.fitness()[0].item() == empty.fitness()[0].item() == 3.0
        else:
            assert inherit.fitness()[0].item() == (10.0 + 20.0 + 3.0) / 3  # the parent's two episodes and its own
            assert empty.fitness()[0].item() == 3.0  # its own episode only

"""N_start / N_evo counting in per-member env steps, fitness windows, lineage records."""

import torch
from tensordict import TensorDict

from pbrl_torchrl.population import Hyperparameter, HyperparameterSpace, PerturbMutation, PopulationTrainer


class ToyMembers:
    """A minimal PopulationMembers: one weight per member, hp 'x' mirrored into 'sink'."""

    def __init__(self, n):
        self.num_members = n
        self.hyperparameters = TensorDict({"x": torch.arange(1, n + 1, dtype=torch.float64)}, [n])
        self.weights = TensorDict({"w": torch.arange(n, dtype=torch.float32) * 10}, [n])
        self.sink = torch.zeros(n, dtype=torch.float64)
        self.applied = 0

    def member_state(self):
        return {"weights": self.weights}

    def apply_hyperparameters(self):
        self.sink.copy_(self.hyperparameters["x"])
        self.applied += 1


SPACE = HyperparameterSpace([Hyperparameter("x", 0.1, 100.0, 1.0)])


def batch(n, envs, T, returns=None, done_at=None):
    """Member-major batch; if given, episode ``returns[i]`` finishes at time ``done_at`` for member i."""
    done = torch.zeros(n, envs, T, 1, dtype=torch.bool)
    ret = torch.zeros(n, envs, T, 1)
    if returns is not None:
        done[:, 0, done_at] = True
        ret[:, 0, done_at, 0] = torch.as_tensor(returns, dtype=torch.float32)
    return TensorDict({"next": {"done": done, "episode_reward": ret}}, [n, envs, T])


def test_evolves_when_per_member_steps_cross_multiples_after_start():
    members = ToyMembers(4)
    pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=100, n_evo=50, seed=0)
    evolved_at = []
    for _ in range(8):  # 30 steps per member per batch: 2 envs x 15 steps
        plan = pbt.step(batch(4, 2, 15, returns=[1, 2, 3, 4], done_at=3))
        if plan is not None:
            evolved_at.append(pbt.env_steps)
    # steps: 30 60 90 120 150 180 210 240 -> crossings of 50-multiples after 100: 120 (100), 150, 210
    assert evolved_at == [120, 150, 210]
    assert pbt.num_evolutions == 3


def test_flat_batches_count_per_member_steps():
    members = ToyMembers(4)
    pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=0, n_evo=10**9)
    flat = batch(4, 3, 10).reshape(12, 10)
    pbt.step(flat)
    assert pbt.env_steps == 30  # 3 envs x 10 steps per member, not 120


def test_exploit_copies_state_and_writes_mutated_hyperparameters():
    members = ToyMembers(4)
    events = []
    pbt = PopulationTrainer(
        members, SPACE, PerturbMutation(), n_start=0, n_evo=10, seed=1, on_event=lambda *e: events.append(e)
    )
    plan = pbt.step(batch(4, 1, 10, returns=[5.0, -1.0, 9.0, 2.0], done_at=0))
    assert plan.children.tolist() == [1] and plan.parents.tolist() == [2]
    assert members.weights["w"].tolist() == [0.0, 20.0, 20.0, 30.0]
    new_x = members.hyperparameters["x"][1].item()
    assert 3 * 0.8 <= new_x <= 3 * 1.2 and new_x != 3.0
    assert members.sink[1].item() == new_x  # written where it takes effect
    assert members.hyperparameters["x"][[0, 2, 3]].tolist() == [1.0, 3.0, 4.0]
    (event,) = pbt.lineage.events
    assert (event.child, event.parent, event.child_fitness, event.parent_fitness) == (1, 2, -1.0, 9.0)
    assert event.old_hyperparameters == {"x": 2.0} and event.new_hyperparameters == {"x": new_x}
    assert len(events) == 1 and "member 1" in events[0][2] and "<- member 2" in events[0][2]


def test_member_without_finished_episode_keeps_previous_fitness():
    members = ToyMembers(4)
    pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=0, n_evo=10, seed=0, fitness_window="evolution")
    pbt.step(batch(4, 1, 10, returns=[1.0, 2.0, 3.0, 4.0], done_at=0))
    # second window: member 3 finishes nothing, others do
    b = batch(4, 1, 10, returns=[10.0, 20.0, 30.0, 0.0], done_at=0)
    b["next", "done"][3] = False
    pbt.observe(b)
    fit = pbt.fitness.fitness()
    assert fit[3].item() == 4.0  # previous window's value, not 0
    assert fit[:3].tolist() == [10.0, 20.0, 30.0]


def test_window_mean_over_all_episodes_since_last_evolution():
    members = ToyMembers(2)
    pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=10**9, n_evo=10, fitness_window="evolution")
    pbt.observe(batch(2, 1, 5, returns=[1.0, 4.0], done_at=1))
    pbt.observe(batch(2, 1, 5, returns=[3.0, 8.0], done_at=2))
    assert pbt.fitness.fitness().tolist() == [2.0, 6.0]


def test_disabled_population_never_evolves():
    members = ToyMembers(4)
    pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=0, n_evo=1, enabled=False)
    for _ in range(5):
        assert pbt.step(batch(4, 1, 10, returns=[1, 2, 3, 4], done_at=0)) is None
    assert members.weights["w"].tolist() == [0.0, 10.0, 20.0, 30.0]
    single = PopulationTrainer(ToyMembers(1), SPACE, PerturbMutation(), n_start=0, n_evo=1)
    assert single.step(batch(1, 1, 10, returns=[1], done_at=0)) is None


def test_failed_member_is_replaced_first():
    members = ToyMembers(4)
    pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=0, n_evo=10, seed=0)
    pbt.mark_failed(torch.tensor([False, False, False, True]))
    plan = pbt.step(batch(4, 1, 10, returns=[1.0, 2.0, 3.0, 100.0], done_at=0))
    assert plan.children.tolist() == [3]
    assert not pbt.fitness.failed.any()


def test_state_dict_round_trip_continues_identically():
    def run(split):
        members = ToyMembers(4)
        pbt = PopulationTrainer(members, SPACE, PerturbMutation(), n_start=0, n_evo=10, seed=3)
        for i in range(6):
            if i == split:
                state = pbt.state_dict()
                members2 = ToyMembers(4)
                members2.weights = members.weights.clone()
                members2.hyperparameters = members.hyperparameters.clone()
                pbt = PopulationTrainer(members2, SPACE, PerturbMutation(), n_start=0, n_evo=10, seed=99)
                pbt.load_state_dict(state)
                members = members2
            pbt.step(batch(4, 1, 10, returns=[float(i), 2.0 * i, -i, 0.5], done_at=0))
        return members.hyperparameters["x"].clone(), members.weights["w"].clone()

    a, b = run(split=-1), run(split=3)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


def test_a_batch_without_episode_returns_is_refused_where_they_are_the_fitness():
    """A TorchRL env without RewardSum gives batches with no ('next', 'episode_reward'): ranked
    by training episodes, every fitness would stay NaN and no evolution would ever happen, so the
    first such batch is refused with the fix; with an evaluator the batch is fine."""
    import pytest

    no_returns = batch(4, 2, 15).exclude(("next", "episode_reward"))
    pbt = PopulationTrainer(ToyMembers(4), SPACE, PerturbMutation(), n_start=0, n_evo=30)
    with pytest.raises(KeyError, match=r"RewardSum\(\)"):
        pbt.step(no_returns)
    evaluated = PopulationTrainer(
        ToyMembers(4), SPACE, PerturbMutation(), n_start=0, n_evo=30, evaluator=lambda: torch.arange(4.0)
    )
    assert evaluated.step(no_returns) is not None  # ranked by the evaluator's returns

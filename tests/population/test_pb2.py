"""PB2 (population.mutation: pb2) on a synthetic problem: a 2-D optimum that drifts over time."""

import math

import torch
from tensordict import TensorDict

from pbrl_torchrl.population import Hyperparameter, HyperparameterSpace, PerturbMutation
from pbrl_torchrl.population.pb2 import PB2Mutation, from_unit, to_unit
from pbrl_torchrl.population.selection import plan_exploit

# a linear key and a log-scale key spanning three decades
SPACE = HyperparameterSpace([Hyperparameter("a", 0.0, 1.0, 0.5), Hyperparameter("b", 1e-4, 1e-1, 1e-3, scale="log")])
N, EVOLUTIONS = 8, 10


def optimum(t):
    """The best point in unit coordinates (b in log space) drifts from (0.25, 0.75) to (0.75, 0.25)."""
    s = t / EVOLUTIONS
    return torch.tensor([0.25 + 0.5 * s, 0.75 - 0.5 * s], dtype=torch.float64)


def run(mutation, seed):
    """Cheap fake training: each interval a member's fitness grows by 1 - |its point - optimum|^2 * 4
    (plus noise); exploit copies the parent's fitness. Returns the mean distance of the children's
    new points to the optimum over the second half of the evolutions, and every chosen point."""
    gen = torch.Generator().manual_seed(seed)
    noise = torch.Generator().manual_seed(1000 + seed)
    hp = SPACE.sample(N, gen)
    fitness = torch.zeros(N, dtype=torch.float64)
    distances, chosen = [], []
    for t in range(EVOLUTIONS):
        unit = to_unit(torch.stack([hp["a"], hp["b"]], 1), SPACE, ["a", "b"])
        fitness = (
            fitness
            + 1
            - 4 * ((unit - optimum(t)) ** 2).sum(1)
            + 0.05 * torch.randn(N, generator=noise, dtype=torch.float64)
        )
        plan = plan_exploit(fitness, 0.25, gen)
        mutation.observe(t * 1000, hp, fitness, plan, SPACE)
        new = mutation(hp[plan.parents].clone(), SPACE, gen)
        mutation.pop_notes()
        fitness[plan.children] = fitness[plan.parents]
        for k in ("a", "b"):
            hp.get(k)[plan.children] = new.get(k)
        chosen.append(new)
        if t >= EVOLUTIONS // 2:
            new_unit = to_unit(torch.stack([new["a"], new["b"]], 1), SPACE, ["a", "b"])
            distances.append(float(((new_unit - optimum(t + 1)) ** 2).sum(1).sqrt().mean()))
    return sum(distances) / len(distances), chosen


def test_pb2_tracks_a_drifting_optimum_better_than_perturb_over_20_seeds():
    pb2, perturb = [], []
    for seed in range(20):
        pb2.append(run(PB2Mutation(candidates=64), seed)[0])
        perturb.append(run(PerturbMutation(), seed)[0])
    diff = torch.tensor(pb2) - torch.tensor(perturb)
    wins = int((diff < 0).sum())
    # paired: PB2's children land nearer the moving optimum in most seeds (sign test, p < 0.01 at 16/20)
    # and on average by a margin of more than 2 standard errors
    assert wins >= 16, (wins, pb2, perturb)
    assert diff.mean() < -2 * diff.std() / math.sqrt(len(diff)), diff


def test_pb2_never_leaves_the_bounds_and_moves_log_keys_in_log_space():
    _, chosen = run(PB2Mutation(candidates=64), seed=3)
    values = TensorDict.cat(chosen)
    assert (values["a"] >= 0).all() and (values["a"] <= 1).all()
    assert (values["b"] >= 1e-4).all() and (values["b"] <= 1e-1).all()
    # log space: points spread over the decades (uniform in b itself would put ~90% above 1e-2)
    assert (values["b"] < 1e-2).float().mean() > 0.3
    unit = torch.tensor([[0.0, 0.0], [0.5, 0.5], [1.0, 1.0]], dtype=torch.float64)
    back = from_unit(unit, SPACE, ["a", "b"])
    assert torch.allclose(back[:, 1], torch.tensor([1e-4, math.sqrt(1e-4 * 1e-1), 1e-1], dtype=torch.float64))
    assert torch.allclose(to_unit(back, SPACE, ["a", "b"]), unit)


def test_pb2_falls_back_to_perturb_until_it_has_history_and_says_so():
    pb2 = PB2Mutation()
    hp = SPACE.sample(N, torch.Generator().manual_seed(0))
    plan = plan_exploit(torch.arange(N, dtype=torch.float64), 0.25, torch.Generator().manual_seed(0))
    pb2.observe(0, hp, torch.arange(N, dtype=torch.float64), plan, SPACE)
    a, b = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    first = pb2(hp[plan.parents].clone(), SPACE, a)
    (note,) = pb2.pop_notes()
    assert "perturb" in note and "0 interval" in note
    perturbed = PerturbMutation()(hp[plan.parents].clone(), SPACE, b)
    assert torch.equal(first["a"], perturbed["a"]) and torch.equal(first["b"], perturbed["b"])


def test_pb2_history_survives_a_checkpoint_and_every_rank_decides_the_same():
    import io

    mutation = PB2Mutation(candidates=64)
    run(mutation, seed=5)  # fills the history
    assert len(mutation.rows) >= mutation.min_rows
    buffer = io.BytesIO()
    torch.save(mutation.state_dict(), buffer)
    buffer.seek(0)
    restored = PB2Mutation(candidates=64)
    restored.load_state_dict(torch.load(buffer, weights_only=True))
    parents = SPACE.sample(2, torch.Generator().manual_seed(9))
    # the original, the restored copy, and a second "rank" holding the same gathered state and generator
    decisions = []
    for m in (mutation, restored, PB2Mutation(candidates=64)):
        if not m.rows:
            m.load_state_dict(mutation.state_dict())
        out = m(parents.clone(), SPACE, torch.Generator().manual_seed(11))
        assert not m.pop_notes()  # the GP decided
        decisions.append(torch.stack([out["a"], out["b"]]))
    assert torch.equal(decisions[0], decisions[1]) and torch.equal(decisions[0], decisions[2])
    # the batch's children are not all one point
    assert not torch.equal(decisions[0][:, 0], decisions[0][:, 1])


def test_a_resumed_population_trainer_with_pb2_continues_bit_identically():
    import io

    from pbrl_torchrl.population import PopulationTrainer

    class Members:
        def __init__(self):
            self.num_members = N
            self.hyperparameters = SPACE.sample(N, torch.Generator().manual_seed(2))
            self.weights = TensorDict({"w": torch.zeros(N)}, [N])

        def member_state(self):
            return {"weights": self.weights}

        def apply_hyperparameters(self):
            pass

    def batch(members, t):
        """One episode per member whose return rewards nearness to the drifting optimum."""
        unit = to_unit(torch.stack([members.hyperparameters["a"], members.hyperparameters["b"]], 1), SPACE, ["a", "b"])
        ret = 1 - 4 * ((unit - optimum(t)) ** 2).sum(1)
        done = torch.ones(N, 1, 1, 1, dtype=torch.bool)
        return TensorDict({"next": {"done": done, "episode_reward": ret.float().view(N, 1, 1, 1)}}, [N, 1, 1])

    def trainer():
        members = Members()
        events = []
        return (
            members,
            PopulationTrainer(
                members,
                SPACE,
                PB2Mutation(candidates=32),
                n_start=0,
                n_evo=1,
                seed=4,
                fitness_window="evolution",
                on_event=lambda *e: events.append(e[2]),
            ),
            events,
        )

    members, pbt, events = trainer()
    for t in range(6):
        pbt.step(batch(members, t))
    assert any("explores by perturb" in e for e in events)  # the first evolutions, before any history
    buffer = io.BytesIO()
    torch.save({"pbt": pbt.state_dict(), "hp": members.hyperparameters.to_dict()}, buffer)
    for t in range(6, 9):
        pbt.step(batch(members, t))
    assert len(pbt.mutation.rows) >= pbt.mutation.min_rows and not any("explores by perturb" in e for e in events[-3:])
    buffer.seek(0)
    saved = torch.load(buffer, weights_only=True)
    members2, pbt2, _ = trainer()
    for k, v in saved["hp"].items():
        members2.hyperparameters.set(k, v)
    pbt2.load_state_dict(saved["pbt"])
    for t in range(6, 9):
        pbt2.step(batch(members2, t))
    assert torch.equal(members.hyperparameters["a"], members2.hyperparameters["a"])
    assert torch.equal(members.hyperparameters["b"], members2.hyperparameters["b"])

"""The spawned ranks of tests/population/test_distributed_pb2.py (imported by name in each process):
PB2's explore and the ready window over 2 gloo ranks, against the same population in one process."""

from __future__ import annotations

import torch
import torch.distributed as dist
from dist_workers import _group, _leaves, _make, join

N = 4  # two members per rank
ROUNDS = 6  # evolutions
STEPS = 100  # per-member env steps between evolutions
READY_EPISODES = 2  # a child sits out the evolution after its replacement (one episode per round)


def _returns(round_: int, hp: dict[str, torch.Tensor]) -> torch.Tensor:
    """Every member's episode return this round: highest near a point of the space, plus noise
    (seeded by the round: the same on every rank and in the one-process reference)."""
    g = torch.Generator().manual_seed(1000 + round_)
    kl = (hp["kl_threshold"] - 0.008) / 0.008
    var = (hp["actor_variance"] - 0.3) / 0.7
    return -10.0 * ((kl - 0.7) ** 2 + (var - 0.2) ** 2) + 0.5 * torch.randn(N, generator=g, dtype=torch.float64)


def pb2_and_ready_window_agree(rank: int, world: int, store: str, out: str) -> None:
    """6 evolutions of a PPO population of 4 (2 per rank) with ``population.mutation=pb2`` and
    ``ready_after_episodes=2``, and the same population in one process: each rank's lineage (who
    replaced whom, old and new hyperparameters), PB2 history and every member's hyperparameters
    equal the one-process run's at every evolution, so both ranks decide the same; rank 0 also
    compares the ranks' own records directly and writes what the test checks further to ``out``."""
    from pbrl_torchrl.population import PopulationTrainer
    from pbrl_torchrl.population.pb2 import PB2Mutation

    join(rank, world, store)
    group = _group(N, rank, world)
    lo, hi = group.lo, group.hi
    full, mine = _make("ppo", N, 0), _make("ppo", hi - lo, lo)
    prior = full.space.sample(N, torch.Generator().manual_seed(5))  # diverse starting points for the GP
    for key in full.hyperparameters.keys():
        full.hyperparameters[key].copy_(prior[key])
    full.apply_hyperparameters()
    full_leaves = _leaves(full)
    for key, leaf in _leaves(mine).items():
        leaf.data.copy_(full_leaves[key].data[lo:hi])
    for key in mine.hyperparameters.keys():
        mine.hyperparameters[key].copy_(full.hyperparameters[key][lo:hi])
    mine.apply_hyperparameters()

    kwargs = dict(n_start=0, n_evo=1, quantile=0.25, seed=3, fitness_size=1, ready_episodes=READY_EPISODES)
    notes: list[str] = []
    ref = PopulationTrainer(full, full.space, PB2Mutation(), **kwargs)
    dpt = PopulationTrainer(
        mine, mine.space, PB2Mutation(), group=group, on_event=lambda i, s, text: notes.append(text), **kwargs
    )
    plans = []
    for round_ in range(ROUNDS):
        for trainer in (ref, dpt):
            trainer.env_steps += STEPS  # PB2's time axis
            trainer.fitness.env_steps = trainer.env_steps
        returns = _returns(round_, {k: full.hyperparameters[k] for k in full.hyperparameters.keys()})
        ref.fitness.observe(torch.arange(N), returns)
        dpt.fitness.observe(torch.arange(hi - lo), returns[lo:hi])
        ready, fitness = ref.fitness.ready().clone(), ref.fitness.fitness().clone()
        plan_ref, plan = ref.evolve(), dpt.evolve()
        assert torch.equal(plan.children, plan_ref.children) and torch.equal(plan.parents, plan_ref.parents), round_
        for key in mine.hyperparameters.keys():  # the children's explored values, on their own rank
            assert torch.equal(
                mine.hyperparameters[key], full.hyperparameters[key][lo:hi].to(mine.hyperparameters[key].dtype)
            ), (round_, key)
        plans.append(
            {
                "children": plan.children.tolist(),
                "parents": plan.parents.tolist(),
                "ready": ready.tolist(),
                "fitness": fitness.tolist(),
                "hyperparameters": {k: full.hyperparameters[k].tolist() for k in full.hyperparameters.keys()},
            }
        )
    assert [e.__dict__ for e in dpt.lineage.events] == [e.__dict__ for e in ref.lineage.events]
    assert dpt.mutation.state_dict()["rows"] == ref.mutation.state_dict()["rows"]
    assert torch.equal(dpt.generator.get_state(), ref.generator.get_state())
    # every rank's own record of the run, side by side
    record = {
        "lineage": [e.__dict__ for e in dpt.lineage.events],
        "pb2": dpt.mutation.state_dict(),
        "generator": dpt.generator.get_state(),
        "hyperparameters": {k: mine.hyperparameters[k].tolist() for k in mine.hyperparameters.keys()},
    }
    records = group.all_gather_object(record, "comparing the ranks' records")
    if rank == 0:
        a, b = records
        assert a["lineage"] == b["lineage"] and len(a["lineage"]) >= 2
        assert a["pb2"]["rows"] == b["pb2"]["rows"] and a["pb2"]["previous"] is not None
        for key in ("children", "parents", "fitness"):
            assert torch.equal(a["pb2"]["previous"][key], b["pb2"]["previous"][key]), key
        assert torch.equal(a["pb2"]["keeping"], b["pb2"]["keeping"]) and torch.equal(a["generator"], b["generator"])
        joined = {k: a["hyperparameters"][k] + b["hyperparameters"][k] for k in a["hyperparameters"]}
        assert joined == plans[-1]["hyperparameters"]
        torch.save({"plans": plans, "notes": notes, "lineage": a["lineage"], "rows": len(a["pb2"]["rows"])}, out)
    dist.destroy_process_group()

"""Worker functions for the torch.distributed tests (spawned processes import them by name).

Each worker joins a gloo world through a file store, runs its checks and raises on failure
(``torch.multiprocessing`` re-raises a worker's exception in the test)."""

from __future__ import annotations

import os
from datetime import timedelta

import torch
import torch.distributed as dist
from tensordict import TensorDict

from pbrl_torchrl.objectives.spec import AlgorithmSpec

N_FULL = 4


def join(rank: int, world: int, store: str, timeout_s: float = 60.0) -> None:
    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo", init_method=f"file://{store}", rank=rank, world_size=world, timeout=timedelta(seconds=timeout_s)
    )


def _group(n: int, rank: int, world: int):
    from pbrl_torchrl.population.distributed import MemberSlices, PopulationGroup

    return PopulationGroup(MemberSlices(n, world), rank)


# -- plan agreement and generic member states over 4 ranks --------------------------------------
def plans_and_states(rank: int, world: int, store: str) -> None:
    """Uneven slices (n = 6 over 4 ranks: 2, 2, 1, 1): every rank computes the one-process plan
    under ties and NaN fitness, and a transfer of mixed-dtype member state is bit-exact."""
    from pbrl_torchrl.population.distributed import PlanMismatchError
    from pbrl_torchrl.population.selection import plan_exploit

    join(rank, world, store)
    n = 6
    group = _group(n, rank, world)
    fitness_cases = [
        torch.tensor([1.0, 1.0, 1.0, 1.0, 1.0, 1.0], dtype=torch.float64),  # all tied
        torch.tensor([float("nan"), 3.0, 3.0, float("nan"), -1.0, 3.0], dtype=torch.float64),  # ties and NaN
        torch.tensor([float("-inf"), 5.0, float("nan"), 2.0, 2.0, 9.0], dtype=torch.float64),  # a failed member
    ]
    for case, fitness in enumerate(fitness_cases):
        gathered = group.all_gather_rows(fitness[group.lo : group.hi])
        assert torch.equal(gathered.isnan(), fitness.isnan()) and torch.equal(
            gathered.nan_to_num(), fitness.nan_to_num()
        ), case
        expected = plan_exploit(fitness, 0.34, torch.Generator().manual_seed(11 + case))
        plan = plan_exploit(gathered, 0.34, torch.Generator().manual_seed(11 + case))
        group.check_agreement(torch.cat([plan.ranking, plan.children, plan.parents]), "the plan")
        assert torch.equal(plan.children, expected.children) and torch.equal(plan.parents, expected.parents), case
    # different generators must be caught, on every rank
    plan = plan_exploit(fitness_cases[0], 0.34, torch.Generator().manual_seed(rank))
    try:
        group.check_agreement(torch.cat([plan.ranking, plan.children, plan.parents]), "the plan")
    except PlanMismatchError as err:
        assert "disagree" in str(err)
    else:
        raise AssertionError("ranks with different generators agreed on a plan")

    # member state of several dtypes, including a transposed (non-contiguous) view
    def member_rows(members):
        g = [torch.Generator().manual_seed(100 + int(m)) for m in members]
        return {
            "f32": torch.stack([torch.randn(3, 2, generator=x) for x in g]),
            "f64": torch.stack([torch.randn(5, generator=x, dtype=torch.float64) for x in g]),
            "i64": torch.stack([torch.randint(-9, 9, (4,), generator=x) for x in g]),
            "flag": torch.stack([torch.rand(3, generator=x) > 0.5 for x in g]),
        }

    mine = torch.arange(group.lo, group.hi)
    rows = member_rows(mine)
    ring = (
        torch.stack([torch.randn(7, generator=torch.Generator().manual_seed(500 + int(m))) for m in mine])
        .t()
        .contiguous()
    )
    states = {"td": TensorDict(rows, batch_size=[len(mine)]), "ring": ring.t()}  # ring: [n_r, 7] view of [7, n_r]
    children, parents = (
        torch.tensor([5, 0, 3]),
        torch.tensor([1, 4, 2]),
    )  # 1->5 (r0->r3), 4->0 (r2->r0), 2->3 (r1->r1: local)
    before = {k: v.clone() for k, v in rows.items()}
    ring_before = states["ring"].clone()
    stats = group.exchange_members_(states, children, parents)
    full = member_rows(torch.arange(n))
    full_ring = torch.stack([torch.randn(7, generator=torch.Generator().manual_seed(500 + m)) for m in range(n)])
    for local, member in enumerate(mine.tolist()):
        source = dict(zip(children.tolist(), parents.tolist())).get(member)
        for key in rows:
            want = full[key][source] if source is not None else before[key][local]
            assert torch.equal(states["td"][key][local], want), (rank, member, key)
        want_ring = full_ring[source] if source is not None else ring_before[local]
        assert torch.equal(states["ring"][local], want_ring), (rank, member, "ring")
    assert (stats["bytes_sent"] > 0) == (rank in (0, 2)), stats
    assert (stats["bytes_received"] > 0) == (rank in (0, 3)), stats
    dist.destroy_process_group()


# -- PPO and SAC: a slice per rank against one process holding everyone ----------------------------
def _make(kind: str, n: int, seed: int):
    from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
    from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space

    if kind == "ppo":
        space = ppo_hyperparameter_space()
        return PopulationPPO(
            AlgorithmSpec(
                n,
                3,
                2,
                PPOSettings(hidden=[8, 8], minibatch_size=16, epochs=1),
                space.defaults(n),
                space=space,
                seed=seed,
            )
        )
    space = sac_hyperparameter_space()
    settings = SACSettings(hidden=[8, 8], batch_size=8, buffer_size=40, warmup_steps=2, epochs=1)
    return PopulationSAC(AlgorithmSpec(n, 3, 2, settings, space.defaults(n), envs_per_member=2, space=space, seed=seed))


def _batch(kind: str, seed: int, n: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    k, t = (2, 8) if kind == "ppo" else (2, 1)
    obs = torch.randn(n * k, t, 3, generator=g)
    done = torch.rand(n * k, t, 1, generator=g) < 0.2
    data = {
        "observation": obs,
        "action": torch.rand(n * k, t, 2, generator=g) * 2 - 1,
        "next": {
            "observation": obs + 0.1,
            "reward": torch.randn(n * k, t, 1, generator=g),
            "done": done,
            "terminated": done,
        },
    }
    if kind == "ppo":
        data["action_log_prob"] = torch.randn(n * k, t, generator=g) - 2
    return TensorDict(data, [n * k, t])


def _leaves(algo):
    from pbrl_torchrl.population.distributed import _leaves as leaves

    return dict(leaves(algo.member_state()))


def exploit_matches_one_process(rank: int, world: int, store: str, kind: str) -> None:
    """A population of 4 on 2 ranks evolves exactly like the same population in one process:
    the same lineage, and every member's whole state (weights, optimizer, normalizer, faults,
    replay for SAC, fitness window) bit-identical to the one-process member after two
    evolutions whose parents and children live on different ranks."""
    from pbrl_torchrl.population import PopulationTrainer
    from pbrl_torchrl.population.mutation import PerturbMutation

    join(rank, world, store)
    group = _group(N_FULL, rank, world)
    lo, hi = group.lo, group.hi
    full, mine = _make(kind, N_FULL, 0), _make(kind, hi - lo, lo)
    for i in range(4):  # some learning, so optimizer moments, statistics and replay are non-trivial
        torch.manual_seed(100 + i)  # SAC samples actions from the global RNG: the same reference on every rank
        full.update(_batch(kind, i, N_FULL))
        mine.update(_batch(kind, i, N_FULL)[lo * 2 : hi * 2])
    # the slice holds exactly the one-process population's rows (its own update drew other random
    # minibatches: members' learning depends on the layout's random streams, see docs/distributed.md)
    full_leaves, my_leaves = _leaves(full), _leaves(mine)
    assert full_leaves.keys() == my_leaves.keys()
    for key, leaf in my_leaves.items():
        leaf.data.copy_(full_leaves[key].data[lo:hi])
    for key in mine.hyperparameters.keys():
        mine.hyperparameters[key].copy_(full.hyperparameters[key][lo:hi])
    mine.apply_hyperparameters()

    kwargs = dict(n_start=0, n_evo=1, quantile=0.5, seed=7)
    ref = PopulationTrainer(full, full.space, PerturbMutation(), **kwargs)
    dpt = PopulationTrainer(mine, mine.space, PerturbMutation(), group=group, **kwargs)
    for evolution, returns in enumerate(([10.0, 9.0, 1.0, 0.0], [0.0, 1.0, 9.0, 10.0])):
        ret = torch.tensor(returns, dtype=torch.float64)
        ref.fitness.observe(torch.arange(N_FULL), ret + 0.5 * evolution)
        dpt.fitness.observe(torch.arange(hi - lo), (ret + 0.5 * evolution)[lo:hi])
        snapshot = {k: v.clone() for k, v in _leaves(full).items()}
        plan_ref, plan = ref.evolve(), dpt.evolve()
        assert torch.equal(plan.children, plan_ref.children) and torch.equal(plan.parents, plan_ref.parents)
        owners = {int(c) // 2 != int(p) // 2 for c, p in zip(plan.children, plan.parents)}
        assert owners == {True}, "every pair of these evolutions crosses ranks"
        for key, leaf in _leaves(mine).items():
            assert torch.equal(leaf, _leaves(full)[key][lo:hi]), (evolution, key)
        # a child is its parent's pre-evolution state (checked on the child's rank), except where
        # the mutated hyperparameters act
        for c, p in zip(plan.children.tolist(), plan.parents.tolist()):
            if lo <= c < hi:
                for key, leaf in _leaves(mine).items():
                    if any(
                        sink in key
                        for sink in ("entropy_coeff", "variance", "target_entropy", "_actor/lr", "_critic/lr")
                    ):
                        continue
                    assert torch.equal(leaf[c - lo], snapshot[key][p]), (evolution, key)
        for key in mine.hyperparameters.keys():
            assert torch.equal(mine.hyperparameters[key], full.hyperparameters[key][lo:hi]), key
        assert torch.equal(dpt.fitness.fitness(), ref.fitness.fitness()[lo:hi])
    assert [e.__dict__ for e in dpt.lineage.events] == [e.__dict__ for e in ref.lineage.events]
    # the mutated hyperparameters act where they should on this rank
    if kind == "sac":
        assert torch.equal(mine.optimizers["actor"].lr, mine.hyperparameters["actor_lr"])
    else:
        torch.testing.assert_close(mine.params["entropy_coeff"].double(), mine.hyperparameters["entropy_coeff"])
    dist.destroy_process_group()


# -- a dead peer -----------------------------------------------------------------------------------
def peer_dies(rank: int, world: int, store: str, out: str) -> None:
    """Rank 1 dies abruptly; rank 0's next collective raises PeerLostError (at the latest at the
    process group's 20 s timeout) instead of hanging."""
    from pbrl_torchrl.population.distributed import PeerLostError

    join(rank, world, store, timeout_s=20.0)
    group = _group(2, rank, world)
    group.barrier()
    if rank == 1:
        os._exit(9)
    try:
        group.all_gather_rows(torch.zeros(1))
    except PeerLostError as err:
        with open(out, "w") as f:
            f.write(str(err))
        os._exit(0)
    raise AssertionError("the collective with a dead peer returned")


def nccl_exchange(rank: int, world: int, store: str) -> None:
    """Two GPUs: a member's state moves from cuda:0 to cuda:1 over nccl, bit for bit."""
    from pbrl_torchrl.population.distributed import MemberSlices, PopulationGroup

    torch.cuda.set_device(rank)
    dist.init_process_group(
        "nccl", init_method=f"file://{store}", rank=rank, world_size=world, timeout=timedelta(seconds=60)
    )
    group = PopulationGroup(MemberSlices(4, 2), rank, device=f"cuda:{rank}")
    g = torch.Generator().manual_seed(rank)
    states = {
        "w": torch.randn(2, 64, 32, generator=g).cuda(),
        "step": torch.arange(2, dtype=torch.float64).cuda() + 10 * rank,
    }
    before = {k: v.clone() for k, v in states.items()}
    peers = group.all_gather_object({k: v.cpu() for k, v in states.items()})  # to check what arrives
    group.exchange_members_(states, torch.tensor([3, 0]), torch.tensor([1, 2]))  # 1 -> 3 (r0 -> r1), 2 -> 0 (r1 -> r0)
    if rank == 0:
        assert torch.equal(states["w"][0].cpu(), peers[1]["w"][0]) and torch.equal(states["w"][1], before["w"][1])
    else:
        assert torch.equal(states["w"][1].cpu(), peers[0]["w"][1]) and torch.equal(states["w"][0], before["w"][0])
    dist.destroy_process_group()

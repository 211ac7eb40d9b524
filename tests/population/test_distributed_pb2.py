"""PB2's explore and the ready window over 2 torch.distributed ranks (gloo, spawned from pytest):
both ranks take the one-process population's decisions, with PB2 past its perturb fallback and the
ready window keeping a fresh child out of the next evolution."""

import dist_pb2_workers
import torch
import torch.multiprocessing as mp


def test_pb2_and_the_ready_window_decide_the_same_on_both_ranks(tmp_path):
    out = tmp_path / "rank0.pt"
    mp.start_processes(
        dist_pb2_workers.pb2_and_ready_window_agree,
        args=(2, str(tmp_path / "store"), str(out)),
        nprocs=2,
        start_method="spawn",
        join=True,
    )
    seen = torch.load(out, weights_only=False)
    plans, notes = seen["plans"], seen["notes"]
    assert len(plans) == dist_pb2_workers.ROUNDS and len(seen["lineage"]) >= 2
    # PB2 fell back to perturb only while its history was short (the first evolution has none),
    # then the GP chose: at least 4 evolutions with a GP decision, on a history of more rows than it needs
    fallbacks = [n for n in notes if "explores by perturb" in n]
    assert 1 <= len(fallbacks) <= 2 and len(plans) - len(fallbacks) >= 4, notes
    assert seen["rows"] >= 4 * (len(plans) - 2)
    # the ready window: a child of one evolution is neither replaced nor a parent at the next ...
    decided = 0
    for before, now in zip(plans, plans[1:]):
        for child in before["children"]:
            assert not now["ready"][child] and child not in now["children"] + now["parents"], (before, now)
        # ... and that changed a decision: a member it protected ranked first or last
        fitness = now["fitness"]
        protected = [m for m in range(len(fitness)) if not now["ready"][m]]
        decided += any(fitness[m] in (max(fitness), min(fitness)) for m in protected)
    assert decided >= 1

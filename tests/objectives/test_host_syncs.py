"""No host round trip inside PPO's epoch loop: every `bool(tensor)`, `.item()`, `.tolist()`,
`int()`/`float()` of a tensor would be a device sync on a GPU. Counted with a TorchFunctionMode
on the CPU: the count of a whole update must not grow with the number of optimisation steps."""

import traceback

import pytest
import torch
from ppo_batches import N, random_batch
from torch.overrides import TorchFunctionMode

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec

SYNCS = {
    torch.Tensor.__bool__,
    torch.Tensor.item,
    torch.Tensor.tolist,
    torch.Tensor.__int__,
    torch.Tensor.__float__,
    torch.Tensor.__index__,
    torch.Tensor.nonzero,
    torch.Tensor.any,
    torch.Tensor.all,
}


class CountSyncs(TorchFunctionMode):
    """Records each sync-forcing call with the innermost frame of this package that made it."""

    def __init__(self):
        super().__init__()
        self.calls: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func in SYNCS and func not in (torch.Tensor.any, torch.Tensor.all):
            frames = [
                f for f in traceback.extract_stack()[:-1] if "/pbrl_torchrl/" in f.filename or "/torchrl/" in f.filename
            ]
            last = frames[-1] if frames else None  # the innermost frame of this package or of TorchRL
            where = (
                "?"
                if last is None
                else (
                    f"{last.filename.split('/pbrl_torchrl/')[-1]}:{last.lineno}"
                    if "/pbrl_torchrl/" in last.filename
                    else f"torchrl/{last.filename.split('/torchrl/')[-1]}:{last.lineno}"
                )
            )
            self.calls.append(f"{func.__name__} {where}")
        return func(*args, **(kwargs or {}))


def syncs_of_update(epochs: int, fused: bool, poison: bool = False) -> list[str]:
    space = ppo_hyperparameter_space()
    ppo = PopulationPPO(
        AlgorithmSpec(
            N,
            3,
            2,
            PPOSettings(hidden=[8, 8], minibatch_size=16, epochs=epochs, fused_update=fused),
            space.defaults(N),
            space=space,
            seed=0,
        )
    )
    batch = random_batch(0)
    if poison:  # a member whose data is NaN: the masked paths run too
        batch["next", "reward"][1] = float("nan")
    ppo.update(random_batch(1))  # warm: lazy initialisations happen once
    counter = CountSyncs()
    with counter:
        ppo.update(batch)
    return counter.calls


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "torchrl"])
@pytest.mark.parametrize("poison", [False, True], ids=["healthy", "one_failed"])
def test_host_syncs_do_not_grow_with_optimisation_steps(fused, poison):
    one, four = syncs_of_update(1, fused, poison), syncs_of_update(4, fused, poison)
    # 4 minibatches per epoch: 4 vs 16 optimisation steps, and the same syncs (all outside the loop)
    assert len(four) == len(one), (one, four)


@pytest.mark.parametrize("kind,fused", [("sac", True), ("sac", False), ("ddpg", True)])
def test_off_policy_gradient_steps_make_no_host_sync_of_their_own(kind, fused):
    """The off-policy update's own code (losses' wiring, clipping, fault masks, Adam, targets) has
    no sync per gradient step. What remains per step is outside it and counted here so a new one
    shows: the replay's truncation branch (data/replay.py, one per sample) and, on SAC's TorchRL
    path only, TorchRL's TanhNormal construction (the fused SAC step builds no distribution)."""
    import dist_workers

    from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
    from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space

    def calls(epochs):
        if kind == "sac":
            space = sac_hyperparameter_space()
            algo = PopulationSAC(
                AlgorithmSpec(
                    N,
                    3,
                    2,
                    SACSettings(
                        hidden=[8, 8], batch_size=8, buffer_size=40, warmup_steps=2, epochs=epochs, fused_update=fused
                    ),
                    space.defaults(N),
                    envs_per_member=2,
                    space=space,
                )
            )
        else:
            space = ddpg_hyperparameter_space()
            algo = PopulationDDPG(
                AlgorithmSpec(
                    N,
                    3,
                    2,
                    DDPGSettings(hidden=[8, 8], batch_size=8, buffer_size=40, warmup_steps=2, epochs=epochs),
                    space.defaults(N),
                    envs_per_member=2,
                    space=space,
                )
            )
        for i in range(4):
            algo.update(dist_workers._batch("sac", i, N))
        counter = CountSyncs()
        with counter:
            algo.update(dist_workers._batch("sac", 9, N))
        return counter.calls

    one, three = calls(1), calls(3)
    per_step = [c for c in three if c not in one or three.count(c) != one.count(c)]
    assert not [c for c in per_step if "objectives/" in c], per_step
    allowed = {"data/replay.py"} | (
        {"torchrl/modules/distributions/continuous.py"} if kind == "sac" and not fused else set()
    )
    assert {c.split(" ", 1)[1].split(":")[0] for c in per_step} <= allowed, per_step

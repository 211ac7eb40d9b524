"""No host round trip inside PPO's epoch loop: every `bool(tensor)`, `.item()`, `.tolist()`,
`int()`/`float()` of a tensor would be a device sync on a GPU. Counted with a TorchFunctionMode
on the CPU: the count of a whole update must not grow with the number of optimisation steps."""

import pytest
import torch
from torch.overrides import TorchFunctionMode

from pbrl_torchrl.objectives.ppo import PopulationPPO, PPOSettings, ppo_hyperparameter_space

from ppo_batches import N, random_batch

SYNCS = {torch.Tensor.__bool__, torch.Tensor.item, torch.Tensor.tolist, torch.Tensor.__int__, torch.Tensor.__float__,
         torch.Tensor.__index__, torch.Tensor.nonzero, torch.Tensor.any, torch.Tensor.all}


class CountSyncs(TorchFunctionMode):
    def __init__(self):
        super().__init__()
        self.calls: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if func in SYNCS and func not in (torch.Tensor.any, torch.Tensor.all):
            self.calls.append(getattr(func, "__name__", str(func)))
        return func(*args, **(kwargs or {}))


def syncs_of_update(epochs: int, fused: bool, poison: bool = False) -> list[str]:
    space = ppo_hyperparameter_space()
    ppo = PopulationPPO(N, 3, 2, PPOSettings(hidden=[8, 8], minibatch_size=16, epochs=epochs, fused_update=fused),
                        space.defaults(N), space=space, seed=0)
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

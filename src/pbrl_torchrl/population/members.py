"""The contract between the PBT loop and an algorithm's stacked population state.

An algorithm (PPO, SAC, DDPG) keeps every piece of per-member state in tensors whose leading
dimension is the member index: parameters, target parameters, optimizer moments and step counts,
normalizer statistics, adaptive learning rates, replay storage. Exploit is then one indexed copy
along that dimension, identical for every algorithm.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase


@runtime_checkable
class PopulationMembers(Protocol):
    """What :class:`~pbrl_torchrl.population.pbt.PopulationTrainer` needs from an algorithm."""

    num_members: int
    hyperparameters: TensorDict  # batch [n], one entry per mutable hyperparameter

    def member_state(self) -> Mapping[str, TensorDictBase | torch.Tensor]:
        """Every per-member tensor collection (leading dim = member) that exploit must copy."""
        ...

    def apply_hyperparameters(self) -> None:
        """Writes ``self.hyperparameters`` wherever each value takes effect (loss, optimizer, policy...)."""
        ...


def copy_members_(state: TensorDictBase | torch.Tensor, src: torch.Tensor, dst: torch.Tensor) -> None:
    """In place: member ``dst[j]`` becomes an exact copy of member ``src[j]``; other rows untouched.

    The source rows are gathered before any write, so overlapping ``src``/``dst`` stay correct.
    """
    src = torch.as_tensor(src, dtype=torch.long)
    dst = torch.as_tensor(dst, dtype=torch.long)
    if src.numel() == 0:
        return
    if isinstance(state, torch.Tensor):
        data = state.data
        data[dst.to(data.device)] = data[src.to(data.device)].clone()
        return

    def _copy(leaf: torch.Tensor) -> None:
        data = leaf.data
        data[dst.to(data.device)] = data[src.to(data.device)].clone()

    state.apply(_copy, filter_empty=True)


def exploit_(
    members: PopulationMembers, children: torch.Tensor, parents: torch.Tensor, new_hyperparameters: TensorDict
) -> None:
    """Copies every per-member state of ``parents`` into ``children``, then writes the children's
    mutated hyperparameters and pushes them to where they take effect."""
    if children.numel() != parents.numel():
        raise ValueError(f"children ({children.numel()}) and parents ({parents.numel()}) differ in length")
    if set(children.tolist()) & set(parents.tolist()):
        raise ValueError(
            f"a member cannot be both child and parent: children={children.tolist()}, parents={parents.tolist()}"
        )
    for name, state in members.member_state().items():
        leading = state.batch_size[0] if isinstance(state, TensorDictBase) else state.shape[0]
        if leading != members.num_members:
            raise ValueError(f"member state {name!r} has leading size {leading}, expected {members.num_members}")
        copy_members_(state, parents, children)
    for key in new_hyperparameters.keys():
        members.hyperparameters.get(key)[children] = new_hyperparameters.get(key).to(
            members.hyperparameters.get(key).dtype
        )
    members.apply_hyperparameters()

"""A user's own networks as population members.

A population algorithm built with ``AlgorithmSpec(..., actor_network=..., critic_network=...)``
builds each member's copy here, under that member's seed (as it builds its own MLPs), checks its
input and output sizes once, and copies a trained member back out into a plain module. Members are
then stacked and trained with TorchRL's loss under ``vmap`` (the fused batched-matmul losses only
know the package's MLPs).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import nn

__all__ = ["UserNetwork", "build_member_network", "check_output_size", "copy_member_state_"]

#: a network as a user gives it: a module (deep-copied and re-initialised per member) or a
#: zero-argument function that builds one (called once per member)
UserNetwork = nn.Module | Callable[[], nn.Module]


def build_member_network(given: UserNetwork, role: str) -> nn.Module:
    """A fresh copy of ``given`` for one member, drawn from torch's RNG as the caller seeded it.

    A function is called; a module is deep-copied and every submodule's ``reset_parameters()``
    called, so members start from independent weights. A parameter no ``reset_parameters()``
    owns would start equal in every member, so such a module is refused, naming ``role`` and
    the parameter."""
    if isinstance(given, nn.Module):
        network = copy.deepcopy(given)
        resettable = [m for m in network.modules() if callable(getattr(m, "reset_parameters", None))]
        owned = {id(p) for m in resettable for p in m.parameters(recurse=False)}
        unowned = [name for name, p in network.named_parameters() if id(p) not in owned]
        if not resettable or unowned:
            what = f"parameter {unowned[0]!r}" if unowned else "no parameter"
            raise ValueError(
                f"{role}: {what} of {type(given).__name__} is reset by no submodule's reset_parameters(), so every "
                f"member would start with the same value; pass a function that builds it "
                f"({role}=lambda: {type(given).__name__}(...))"
            )
        for module in resettable:
            module.reset_parameters()
        return network
    if callable(given):
        network = given()
        if not isinstance(network, nn.Module):
            raise TypeError(f"{role}: the function returned {type(network).__name__}, not a torch.nn.Module")
        return network
    raise TypeError(f"{role} must be a torch.nn.Module or a function returning one, got {type(given).__name__}")


def check_output_size(
    network: nn.Module, role: str, in_features: int | tuple[int, int], out_features: int, what: str
) -> None:
    """Runs ``network`` once on zero inputs (a ``[2, in_features]`` observation batch, or for a
    Q network an ``(observation, action)`` pair of batches) and refuses an output that is not
    ``[2, out_features]``, in one line naming ``role`` and what the algorithm reads from it."""
    sizes = in_features if isinstance(in_features, tuple) else (in_features,)
    fed = (
        f"a [2, {sizes[0]}] observation batch"
        if len(sizes) == 1
        else f"(observation [2, {sizes[0]}], action [2, {sizes[1]}])"
    )
    try:
        with torch.no_grad():
            out = network(*(torch.zeros(2, size) for size in sizes))
    except Exception as err:  # noqa: BLE001 - re-raised with what the algorithm fed it
        raise ValueError(f"{role} fails on {fed}: {err}") from err
    shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
    if shape != (2, out_features):
        raise ValueError(f"{role} maps {fed} to {shape}; it must give [2, {out_features}] ({what})")


def copy_member_state_(network: nn.Module, stacked, member: int) -> nn.Module:
    """Copies member ``member``'s parameters and buffers from ``stacked`` (a member-stacked
    TensorDict in ``network``'s layout) into ``network``, in place; returns it."""
    with torch.no_grad():
        for name, tensor in [*network.named_parameters(), *network.named_buffers()]:
            tensor.copy_(stacked.get(tuple(name.split(".")))[member])
    return network

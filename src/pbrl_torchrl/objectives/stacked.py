"""Running one TorchRL loss module over a stacked population with ``torch.vmap``.

``n`` independently initialised copies of a loss module are stacked with
``TensorDict.from_modules(..., as_module=True)``: every parameter and buffer (including the loss
coefficients TorchRL stores as scalar buffers) gains a leading member dimension. The forward pass
vmaps ``params.to_module(base)`` over (member params, member data), so member ``i``'s loss is
exactly TorchRL's loss evaluated with member ``i``'s weights and coefficients on member ``i``'s data.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule


class StackedLoss(nn.Module):
    """A population of ``len(losses)`` copies of one TorchRL loss, evaluated with ``vmap``.

    Args:
        losses: identically structured loss modules (one per member; they may differ in their
            initial weights and coefficient buffers).
        reduce: ``reduce(out, data, params)`` maps one member's raw loss output (with
            ``reduction="none"``), its data and its parameters to the scalars to return; it runs
            inside ``vmap`` (read coefficients from ``params``, not from module attributes).
        randomness: ``vmap`` randomness mode ("same" is required by TorchRL's in-place samplers).
    """

    def __init__(
        self,
        losses: Sequence[LossModule],
        reduce: Callable[[TensorDictBase, TensorDictBase], TensorDictBase],
        *,
        randomness: str = "same",
    ) -> None:
        super().__init__()
        if len(losses) < 1:
            raise ValueError("StackedLoss needs at least one loss module")
        self.num_members = len(losses)
        self.params = TensorDict.from_modules(*losses, as_module=True)
        # The template the stacked parameters are swapped into; its own tensors are never trained.
        self.base = copy.deepcopy(losses[0])
        self._reduce = reduce
        self.randomness = randomness
        self._vmapped = torch.vmap(self._member_forward, (0, 0), randomness=randomness)

    def _member_forward(self, params: TensorDictBase, data: TensorDictBase) -> TensorDictBase:
        with params.to_module(self.base):
            out = self.base(data)
        return self._reduce(out, data, params)

    def forward(self, data: TensorDictBase) -> TensorDictBase:
        """``data`` has batch ``[n, ...]``; returns a TensorDict of batch ``[n]``."""
        if data.batch_size[0] != self.num_members:
            raise ValueError(f"data leading dim {data.batch_size[0]} != number of members {self.num_members}")
        return self._vmapped(self.params, data)

    def trainable_parameters(self) -> list[torch.Tensor]:
        """The stacked tensors that require gradients (loss coefficient buffers excluded)."""
        return [p for p in self.params.values(True, True) if isinstance(p, nn.Parameter) and p.requires_grad]

    def member_networks(self, member: int) -> dict[str, nn.Module]:
        """Standalone copies of the loss's networks (``actor_network``, ``critic_network``...)
        holding member ``member``'s current weights and buffers, e.g. to build a reference loss."""
        networks = {}
        member_params = self.params[member].detach().clone()
        for key in member_params.keys():
            if isinstance(key, str) and key.endswith("_params") and not key.startswith("target_"):
                name = key[: -len("_params")]
                module = copy.deepcopy(getattr(self.base, name))
                member_params[key].to_module(module)
                networks[name] = module
        return networks


def find_key(params: TensorDictBase, suffix: str, under: str | None = None) -> tuple[str, ...]:
    """The unique nested key of ``params`` ending in ``suffix`` (optionally below ``under``)."""
    hits = [
        k if isinstance(k, tuple) else (k,)
        for k in params.keys(True, True)
        if (k[-1] if isinstance(k, tuple) else k) == suffix
        and (under is None or (isinstance(k, tuple) and k[0] == under))
    ]
    if len(hits) != 1:
        raise KeyError(f"expected exactly one key ending in {suffix!r} (under {under!r}), found {hits}")
    return hits[0]

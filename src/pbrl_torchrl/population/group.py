"""The process group of a population: the member layout over ranks, and the collectives of PBT.

A one-process run is the world of one (:meth:`PopulationGroup.single`, a :class:`LocalGroup`):
the same calls, answered locally, so the loop and the PBT hook never ask "is there a group?".

The n members are cut into R contiguous slices (uneven allowed: the first ``n % R`` ranks hold one
more). Each rank trains its slice as an ordinary vectorized population of ``n_r`` members; only
the PBT step talks to the other ranks:

- fitness and hyperparameters are gathered (``all_gather``), so every rank sees the whole
  population and computes the same exploit plan from the same seeded generator (checked);
- each (child, parent) pair is applied where it lives: an indexed copy when both are on one rank,
  otherwise the parent's owner packs every ``member_state()`` row of the parents it sends to one
  rank into a single byte buffer (one message per ordered rank pair per evolution) and the child's
  owner unpacks it into the children's rows.

No transport of our own: ``torch.distributed`` point-to-point ops (gloo on CPU, nccl on GPU).
Every collective is wrapped so that a peer that died or hung becomes a :class:`PeerLostError`
naming the operation, within the process group's timeout, instead of a hang.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
import torch.distributed as dist
from tensordict import TensorDict, TensorDictBase

from pbrl_torchrl.errors import PbrlError
from pbrl_torchrl.population.members import PopulationMembers, copy_members_, exploit_

if TYPE_CHECKING:
    from pbrl_torchrl.population.fitness import FitnessTracker

MemberState = Mapping[str, TensorDictBase | torch.Tensor]


class PeerLostError(PbrlError, RuntimeError):
    """A collective failed: another rank stopped, crashed or did not answer within the timeout."""


class PlanMismatchError(PbrlError, RuntimeError):
    """Ranks computed different exploit plans (their PBT generators or fitness diverged)."""


@dataclass(frozen=True)
class MemberSlices:
    """Which global members each rank holds: contiguous rows, the first ``n % R`` ranks one more."""

    num_members: int
    world_size: int

    def __post_init__(self) -> None:
        if self.world_size < 1:
            raise ValueError(f"world size must be >= 1, got {self.world_size}")
        if self.num_members < self.world_size:
            raise ValueError(
                f"population.size ({self.num_members}) must be >= the number of ranks ({self.world_size}): "
                "every rank holds at least one member"
            )

    def bounds(self, rank: int) -> tuple[int, int]:
        """``[lo, hi)``: the global member indices rank ``rank`` holds."""
        base, extra = divmod(self.num_members, self.world_size)
        lo = rank * base + min(rank, extra)
        return lo, lo + base + (1 if rank < extra else 0)

    def size(self, rank: int) -> int:
        lo, hi = self.bounds(rank)
        return hi - lo

    @property
    def max_size(self) -> int:
        return self.size(0)

    def owner(self, member: int) -> int:
        for rank in range(self.world_size):
            lo, hi = self.bounds(rank)
            if lo <= member < hi:
                return rank
        raise IndexError(f"member {member} is outside the population of {self.num_members}")

    def all_bounds(self) -> list[tuple[int, int]]:
        return [self.bounds(r) for r in range(self.world_size)]

    def owners(self) -> torch.Tensor:
        """``[n]``: the rank of every member."""
        return torch.repeat_interleave(
            torch.arange(self.world_size), torch.tensor([self.size(r) for r in range(self.world_size)])
        )


class PopulationGroup:
    """This process's place in a distributed population, and the few collectives PBT needs.

    Args:
        slices: the member layout over the ranks.
        rank: this process's rank.
        device: where tensors sent over ``backend`` must live (``cpu`` for gloo, ``cuda:i`` for nccl).
        group: the process group (default: the world).
    """

    def __init__(
        self, slices: MemberSlices, rank: int, *, device: str | torch.device = "cpu", group: Any = None
    ) -> None:
        if not 0 <= rank < slices.world_size:
            raise ValueError(f"rank {rank} is outside a world of {slices.world_size}")
        self.slices = slices
        self.rank = rank
        self.world_size = slices.world_size
        self.device = torch.device(device)
        self.group = group
        self.lo, self.hi = slices.bounds(rank)
        #: seconds this rank spent inside collectives (including waiting for slower ranks), per operation
        self.seconds_by: dict[str, float] = {}
        # transfer buffers kept between evolutions (same sizes each time: no page faults again)
        self._buffers: dict[tuple[str, int], torch.Tensor] = {}

    @classmethod
    def single(cls, num_members: int) -> LocalGroup:
        """The world of one: every member in this process, every collective answered locally."""
        return LocalGroup(num_members)

    @property
    def num_local(self) -> int:
        return self.hi - self.lo

    @property
    def num_members(self) -> int:
        """The whole population's size (every rank's members)."""
        return self.slices.num_members

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that logs, holds the run folder's lock and writes run-level files."""
        return self.rank == 0

    def on_main(self, what: str, fn: Callable[[], Any]) -> Any:
        """Runs ``fn()`` on rank 0 and shares its result with every rank; a :class:`PbrlError`
        it raises is raised on every rank (the others as ``rank 0: <message>``)."""
        result, error = None, None
        if self.is_main:
            try:
                result = fn()
            except PbrlError as err:
                error = err
        shared = self.broadcast_object(
            (result, None if error is None else (type(error).__name__, str(error))), what=what
        )
        if error is not None:
            raise error
        if shared[1] is not None:
            raise PbrlError(f"rank 0: {shared[1][1]}")
        return shared[0]

    def _call(self, what: str, fn: Callable[[], Any]) -> Any:
        start = time.perf_counter()
        try:
            return fn()
        except (RuntimeError, ValueError) as err:  # gloo/nccl: closed connections, timeouts (DistBackendError)
            if isinstance(err, PbrlError):
                raise
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise PeerLostError(
                f"rank {self.rank}/{self.world_size}: {what} failed: another rank stopped or did not "
                f"answer in time ({first}); the run resumes from its last complete checkpoint "
                "(`pbrl train --resume RUN`, or torchrun --max-restarts)"
            ) from None
        finally:
            self.seconds_by[what] = self.seconds_by.get(what, 0.0) + time.perf_counter() - start

    @property
    def seconds(self) -> float:
        return sum(self.seconds_by.values())

    # -- collectives ------------------------------------------------------------------------
    def barrier(self, what: str = "barrier") -> None:
        # a tiny all_reduce rather than dist.barrier(): nccl's barrier guesses a device, this does not
        flag = torch.zeros(1, device=self.device)
        self._call(what, lambda: dist.all_reduce(flag, group=self.group))

    def all_gather_rows(self, local: torch.Tensor, what: str = "all_gather") -> torch.Tensor:
        """Per-member values ``[n_r, ...]`` of every rank -> ``[n, ...]`` in global member order."""
        if local.shape[0] != self.num_local:
            raise ValueError(f"expected {self.num_local} rows on rank {self.rank}, got {tuple(local.shape)}")
        pad = self.slices.max_size
        send = torch.zeros((pad, *local.shape[1:]), dtype=local.dtype, device=self.device)
        send[: local.shape[0]] = local.to(self.device)
        parts = [torch.empty_like(send) for _ in range(self.world_size)]
        self._call(what, lambda: dist.all_gather(parts, send, group=self.group))
        rows = [parts[r][: self.slices.size(r)] for r in range(self.world_size)]
        return torch.cat(rows).to(local.device)

    def all_gather_members(self, local: TensorDictBase, what: str = "all_gather") -> TensorDict:
        """A member-major TensorDict ``[n_r]`` of every rank -> ``[n]`` (keys gathered in sorted order)."""
        out = {key: self.all_gather_rows(local.get(key), what) for key in sorted(local.keys(True, True))}
        return TensorDict(out, batch_size=[self.slices.num_members])

    def all_gather_object(self, obj: Any, what: str = "all_gather_object") -> list:
        out: list = [None] * self.world_size
        self._call(what, lambda: dist.all_gather_object(out, obj, group=self.group))
        return out

    def broadcast_object(self, obj: Any, src: int = 0, what: str = "broadcast") -> Any:
        box = [obj]
        self._call(what, lambda: dist.broadcast_object_list(box, src=src, group=self.group))
        return box[0]

    def check_agreement(self, value: torch.Tensor, what: str) -> None:
        """Raises :class:`PlanMismatchError` unless every rank holds the same ``value`` (1-D integers)."""
        value = value.reshape(-1).long()
        sizes = self.all_gather_object(int(value.numel()), f"{what} (agreement)")
        if len(set(sizes)) == 1:
            gathered = self.all_gather_rows_equal(value, what)
            if all(torch.equal(g, value) for g in gathered):
                return
        raise PlanMismatchError(
            f"rank {self.rank}: ranks disagree on {what} (their PBT generators or gathered fitness differ); "
            "every rank must run the same config and seed"
        )

    def all_gather_rows_equal(self, value: torch.Tensor, what: str) -> list[torch.Tensor]:
        send = value.to(self.device)
        parts = [torch.empty_like(send) for _ in range(self.world_size)]
        self._call(what, lambda: dist.all_gather(parts, send, group=self.group))
        return [p.cpu() for p in parts]

    def gather_member_scalars(self, scalars: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-member scalars ``[n_r]`` of every rank -> ``[n]`` (one object collective). A key some
        rank lacks this time (an info key no episode of its slice reported) is NaN there."""
        mine = {k: torch.as_tensor(v).detach().double().cpu().reshape(-1) for k, v in scalars.items()}
        parts = self.all_gather_object(mine, "gathering per-member scalars for the log")
        keys = list(dict.fromkeys(k for part in parts for k in part))
        out = {}
        for key in keys:
            rows = [
                part.get(key, torch.full((self.slices.size(r),), float("nan"), dtype=torch.float64))
                for r, part in enumerate(parts)
            ]
            out[key] = torch.cat(rows)
        return out

    def collective_seconds(self) -> list[dict[str, float]]:
        """Every rank's :attr:`seconds_by` (for the run summary)."""
        return self.all_gather_object(dict(self.seconds_by), "gathering collective times")

    def shutdown(self) -> None:
        """Waits for every rank, then destroys the process group before the interpreter exits. Left
        to the interpreter's teardown, a rank that finished first sometimes died of a C++ abort
        ("terminate called without an active exception", exit -6) in gloo's destructor, and
        torchrun counted the finished run as failed."""
        self.barrier("finishing the run")
        dist.destroy_process_group()

    # -- exploit across ranks -----------------------------------------------------------------
    def exploit_(
        self,
        members: PopulationMembers,
        fitness: FitnessTracker,
        children: torch.Tensor,
        parents: torch.Tensor,
        new: TensorDictBase,
    ) -> dict[str, int]:
        """Applies an exploit plan (global indices) to this rank's members: every member-state row
        and fitness window of ``parents`` into ``children`` (across ranks where they live apart),
        then the children's ``new`` hyperparameters. Returns bytes sent and received here."""
        states = {**members.member_state(), "fitness": fitness.member_state()}
        transfer = self.exchange_members_(states, children, parents)
        mine = (children >= self.lo) & (children < self.hi)
        local = children[mine] - self.lo
        hp = members.hyperparameters
        for key in new.keys():
            hp.get(key)[local] = new.get(key)[mine].to(hp.get(key).dtype)
        members.apply_hyperparameters()
        fitness.restart(local)  # the window and fallback value came with the state
        return transfer

    def exchange_members_(self, states: MemberState, children: torch.Tensor, parents: torch.Tensor) -> dict[str, int]:
        """``child[j] <- parent[j]`` (global indices) for every entry of ``states`` (this rank's
        member-major state, ``[n_r, ...]``). Pairs within a rank are indexed copies; for pairs across
        ranks one packed buffer travels per (sender, receiver). Returns bytes sent and received here.

        Children and parents are disjoint (the plan guarantees it), so reading parents and writing
        children never overlap, whatever order the messages arrive in."""
        children, parents = children.long().cpu(), parents.long().cpu()
        owner = self.slices.owners()
        local_pairs = (owner[children] == self.rank) & (owner[parents] == self.rank)
        if local_pairs.any():
            src, dst = parents[local_pairs] - self.lo, children[local_pairs] - self.lo
            for _, leaf in _leaves(states):
                copy_members_(leaf, src, dst)
        sends, recvs, sent, received = [], [], 0, 0
        for peer in range(self.world_size):
            if peer == self.rank:
                continue
            out = (owner[parents] == self.rank) & (owner[children] == peer)
            if out.any():  # parents here, children there
                buffer = pack_rows(states, parents[out] - self.lo, self._buffers.get(("send", peer))).to(self.device)
                self._buffers[("send", peer)] = buffer
                sends.append((peer, buffer))
                sent += buffer.numel()
            into = (owner[children] == self.rank) & (owner[parents] == peer)
            if into.any():
                rows = children[into] - self.lo
                size = packed_size(states, rows.numel())
                buffer = self._buffers.get(("recv", peer))
                if buffer is None or buffer.numel() != size:
                    buffer = torch.empty(size, dtype=torch.uint8, device=self.device)
                self._buffers[("recv", peer)] = buffer
                recvs.append((peer, rows, buffer))
        works = []

        def _post() -> None:
            for peer, buffer in sends:
                works.append(dist.isend(buffer, peer, group=self.group))
            for peer, _, buffer in recvs:
                works.append(dist.irecv(buffer, peer, group=self.group))
            for work in works:
                work.wait()

        self._call("the exploit's member transfer", _post)
        for _, rows, buffer in recvs:
            unpack_rows_(states, rows, buffer)
            received += buffer.numel()
        return {"bytes_sent": sent, "bytes_received": received}


class LocalGroup(PopulationGroup):
    """The world of one (a one-process run): rank 0 of 1, holding every member. Its collectives
    return this process's own values unchanged and cost nothing, so a one-process run computes
    exactly what it computed before groups existed (bit for bit)."""

    def __init__(self, num_members: int) -> None:
        super().__init__(MemberSlices(num_members, 1), 0)

    def _call(self, what: str, fn: Callable[[], Any]) -> Any:  # nothing to time: no peer to wait for
        return fn()

    def barrier(self, what: str = "barrier") -> None:
        pass

    def all_gather_rows(self, local: torch.Tensor, what: str = "all_gather") -> torch.Tensor:
        if local.shape[0] != self.num_local:
            raise ValueError(f"expected {self.num_local} rows, got {tuple(local.shape)}")
        return local

    def all_gather_members(self, local: TensorDictBase, what: str = "all_gather") -> TensorDictBase:
        return local

    def all_gather_object(self, obj: Any, what: str = "all_gather_object") -> list:
        return [obj]

    def broadcast_object(self, obj: Any, src: int = 0, what: str = "broadcast") -> Any:
        return obj

    def check_agreement(self, value: torch.Tensor, what: str) -> None:
        pass

    def on_main(self, what: str, fn: Callable[[], Any]) -> Any:
        return fn()

    def gather_member_scalars(self, scalars: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return dict(scalars)

    def collective_seconds(self) -> list[dict[str, float]]:
        return []  # no collectives in one process

    def shutdown(self) -> None:
        pass  # no process group was created

    def exploit_(
        self,
        members: PopulationMembers,
        fitness: FitnessTracker,
        children: torch.Tensor,
        parents: torch.Tensor,
        new: TensorDictBase,
    ) -> dict[str, int]:
        exploit_(members, children, parents, new)
        fitness.inherit(children, parents)
        return {"bytes_sent": 0, "bytes_received": 0}


# -- packing member rows into one byte buffer ---------------------------------------------------
def _leaves(states: MemberState) -> list[tuple[str, torch.Tensor]]:
    """Every per-member tensor, in an order every rank agrees on (sorted names and keys)."""
    leaves = []
    for name in sorted(states):
        state = states[name]
        if isinstance(state, torch.Tensor):
            leaves.append((name, state))
        elif isinstance(state, TensorDictBase):
            leaves += [(f"{name}/{key}", state.get(key)) for key in sorted(state.keys(True, True), key=str)]
        else:  # a plain mapping of member-major tensors
            leaves += [(f"{name}/{key}", leaf) for key, leaf in _leaves(state)]
    return leaves


_ALIGN = 8  # each leaf starts at a multiple of 8 bytes, so it can be viewed as float64 in place


def _padded(nbytes: int) -> int:
    return -(-nbytes // _ALIGN) * _ALIGN


def packed_size(states: MemberState, rows: int) -> int:
    """Bytes of :func:`pack_rows` for ``rows`` members (every rank's slice has the same row shapes)."""
    return sum(_padded(rows * leaf[0].numel() * leaf.element_size()) for _, leaf in _leaves(states))


def _typed(buffer: torch.Tensor, offset: int, leaf: torch.Tensor, rows: int) -> torch.Tensor:
    """The bytes of ``rows`` members of ``leaf`` inside ``buffer``, viewed as ``leaf``'s dtype and shape."""
    count = rows * leaf[0].numel() * leaf.element_size()
    return buffer[offset : offset + count].view(leaf.dtype).view(rows, *leaf.shape[1:])


def pack_rows(states: MemberState, rows: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """The ``rows`` members of every leaf, as one flat ``uint8`` buffer (bit-exact for any dtype).

    Each leaf's rows are gathered straight into the buffer (``index_select(out=)``: one copy);
    ``out`` reuses a buffer of the right size (a fresh one costs its page faults every time)."""
    leaves = _leaves(states)
    device = leaves[0][1].device if leaves else torch.device("cpu")
    size = packed_size(states, rows.numel())
    buffer = (
        out
        if out is not None and out.numel() == size and out.device == device
        else torch.empty(size, dtype=torch.uint8, device=device)
    )
    offset = 0
    for _, leaf in leaves:
        torch.index_select(leaf.data, 0, rows.to(leaf.device), out=_typed(buffer, offset, leaf, rows.numel()))
        offset += _padded(rows.numel() * leaf[0].numel() * leaf.element_size())
    return buffer


def unpack_rows_(states: MemberState, rows: torch.Tensor, buffer: torch.Tensor) -> None:
    """Writes a :func:`pack_rows` buffer into the ``rows`` members of every leaf, in place."""
    if buffer.numel() != packed_size(states, rows.numel()):
        raise ValueError(
            f"member buffer has {buffer.numel()} bytes, this rank's state needs {packed_size(states, rows.numel())}"
        )
    offset = 0
    for _, leaf in _leaves(states):
        chunk = _typed(buffer, offset, leaf, rows.numel()).to(leaf.device)
        leaf.data.index_copy_(0, rows.to(leaf.device), chunk)
        offset += _padded(rows.numel() * leaf[0].numel() * leaf.element_size())

"""Per-member replay for an off-policy population, in one TorchRL storage.

Layout
------
One :class:`torchrl.data.LazyTensorStorage` whose elements are *time steps of the whole
population*: each element is a TensorDict of batch ``[n, k]`` (members x envs per member), so the
storage holds ``[C, n, k, ...]`` tensors, time-major, with ``C = ceil(capacity / k)`` time steps
(``capacity`` transitions per member). All members write one element per env step together, so
the ring cursor and fill level are shared, while every member's transitions stay in its own slice
``[:, i]``.

Stored once per step: ``observation``, ``action``, ``reward``, ``terminated``, ``truncated``. The
next observation of step ``t`` is the observation stored at ``t + 1`` for the same env, except
when step ``t`` ended the episode: then ``t + 1`` holds the reset observation. After a
*termination* the next observation is never used (no bootstrap); after a *truncation* it is, so
the true final observations of truncated steps go to a small per-member side ring
(``final_observation``, sized by ``final_obs_fraction``; time limits make truncations rare). Each
side entry is keyed by the global step id and env of its transition, so a lookup can never return
another transition's observation; an entry overwritten before its transition left the main ring
is counted in ``lost_final_obs`` and that transition is treated as terminal. A truncation without a
usable successor (non-finite final observation, or ``("next", "info", "unstable")`` from the
batched engine, which resets an unstable simulation in place) is stored as a termination.

Sampling
--------
:meth:`PopulationReplayBuffer.sample` draws, for every member independently, ``batch_size``
uniform (time, env) pairs of that member's own slice and returns the n-step transitions as a
``[n, batch_size]`` TensorDict in TorchRL's multi-step format (see
:mod:`pbrl_torchrl.data.nstep`).

Exploit
-------
:meth:`member_state` exposes the filled part of the storage as member-major *views*
(``[n, S, k, ...]``, sharing memory with the storage) plus the side ring, so the generic
:func:`~pbrl_torchrl.population.exploit_` copies a parent's whole replay into a child in place
with the same indexed copy it uses for weights.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage

from pbrl_torchrl.checkpoint import to_plain
from pbrl_torchrl.data.nstep import nstep_returns
from pbrl_torchrl.population.layout import as_member_major

STEP_KEYS = ("observation", "action", "reward", "terminated", "truncated")


class PopulationReplayBuffer:
    """``n`` replay buffers of ``capacity`` transitions each, stored time-major as ``[C, n, k]`` steps.

    Args:
        num_members: population size ``n``.
        envs_per_member: ``k``; member ``i`` owns envs ``[i * k, (i + 1) * k)`` of the flat env batch.
        obs_dim: flat observation size.
        action_dim: flat action size.
        capacity: transitions per member (rounded up to a whole number of env steps).
        n_step: length of the return windows drawn by :meth:`sample`.
        gamma: discount of the n-step returns.
        final_obs_fraction: side-ring size for final observations of truncated steps, as a fraction
            of ``capacity`` (at least ``k`` entries). 0.02 covers time limits down to ~50 steps.
        obs_dtype: storage dtype of observations (float32 keeps them exact).
        device: where the storage lives.
    """

    def __init__(
        self,
        num_members: int,
        envs_per_member: int,
        obs_dim: int,
        action_dim: int,
        capacity: int,
        *,
        n_step: int = 3,
        gamma: float = 0.99,
        final_obs_fraction: float = 0.02,
        obs_dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
    ) -> None:
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if capacity < envs_per_member * (n_step + 1):
            raise ValueError(
                f"capacity {capacity} must hold at least n_step + 1 = {n_step + 1} steps of {envs_per_member} envs"
            )
        if not 0 < final_obs_fraction <= 1:
            raise ValueError(f"final_obs_fraction must be in (0, 1], got {final_obs_fraction}")
        self.num_members = n = num_members
        self.envs_per_member = k = envs_per_member
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.n_step = n_step
        self.gamma = gamma
        self.device = torch.device(device)
        self.steps_capacity = math.ceil(capacity / k)
        self.storage = LazyTensorStorage(self.steps_capacity, device=self.device)
        # Allocate [C, n, k, ...] now (torch.empty: pages are only committed when written), so the
        # member views exist from the start; set_cursor=False leaves the storage's length at 0.
        self.storage.set(0, self._step_template(obs_dtype), set_cursor=False)
        self.final_capacity = max(k, math.ceil(final_obs_fraction * self.steps_capacity * k))
        f = self.final_capacity
        self.finals = TensorDict(
            {
                "observation": torch.zeros(n, f, obs_dim, dtype=obs_dtype, device=self.device),
                "owner": torch.full((n, f), -1, dtype=torch.int64, device=self.device),  # step_id * k + env
                "cursor": torch.zeros(n, dtype=torch.int64, device=self.device),
                "lost_final_obs": torch.zeros(n, dtype=torch.int64, device=self.device),
            },
            batch_size=[n],
        )
        self.written = 0  # env steps (time steps of the whole population) ever written

    def _step_template(self, obs_dtype: torch.dtype) -> TensorDict:
        n, k = self.num_members, self.envs_per_member
        return TensorDict(
            {
                "observation": torch.zeros(n, k, self.obs_dim, dtype=obs_dtype),
                "action": torch.zeros(n, k, self.action_dim),
                "reward": torch.zeros(n, k, 1),
                "terminated": torch.zeros(n, k, 1, dtype=torch.bool),
                "truncated": torch.zeros(n, k, 1, dtype=torch.bool),
            },
            batch_size=[n, k],
            device=self.device,
        )

    # -- bookkeeping ---------------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Time steps currently held (each is ``k`` transitions per member)."""
        return min(self.written, self.steps_capacity)

    def __len__(self) -> int:
        """Transitions per member currently held."""
        return self.size * self.envs_per_member

    def can_sample(self) -> bool:
        return self.size >= self.n_step + 1

    @property
    def _data(self) -> TensorDictBase:
        return self.storage._storage  # the [C, n, k] TensorDict TorchRL allocated

    def bytes_per_transition(self) -> float:
        """Storage bytes per transition per member, side ring included (amortized)."""
        main = sum(t.element_size() * t[0, 0, 0].numel() for t in self._data.values(True, True))
        side = sum(t.element_size() * t[0].numel() for t in self.finals.values(True, True)) / (
            self.steps_capacity * self.envs_per_member
        )
        return main + side

    # -- writing -------------------------------------------------------------------------------
    @torch.no_grad()
    def extend(self, batch: TensorDictBase) -> None:
        """Appends a collected batch (flat ``[n * k, T]`` or member-major ``[n, k, T]``)."""
        data = as_member_major(batch, self.num_members)
        if data.batch_dims == 2:  # a single step without a time dimension
            data = data.unsqueeze(-1)
        n, k, horizon = data.batch_size
        if k != self.envs_per_member:
            raise ValueError(f"batch has {k} envs per member, the replay was built for {self.envs_per_member}")
        obs = data.get("observation")
        nxt = data.get("next")
        terminated = nxt.get("terminated").reshape(n, k, horizon, 1).bool()
        done = nxt.get("done").reshape(n, k, horizon, 1).bool()
        truncated = done & ~terminated
        if truncated.any():
            # An episode cut short without a usable successor state is stored as terminal (no
            # bootstrap): a non-finite final observation, or an engine reset after an unstable
            # simulation (its "final" observation is the reset state, not a successor).
            final_ok = torch.isfinite(nxt.get("observation")).all(-1, keepdim=True)
            unstable = nxt.get(("info", "unstable"), None)
            if unstable is not None:
                final_ok = final_ok & ~unstable.reshape(n, k, horizon, 1).bool()
            terminated = terminated | (truncated & ~final_ok)
            truncated = truncated & final_ok
        step = TensorDict(
            {
                "observation": obs,
                "action": data.get("action"),
                "reward": nxt.get("reward").reshape(n, k, horizon, 1),
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=[n, k, horizon],
        )
        step = step.permute(2, 0, 1).to(self.device)  # [T, n, k]
        positions = (self.written + torch.arange(horizon)) % self.steps_capacity
        self.storage.set(positions, step.contiguous())
        if truncated.any():
            final_obs = nxt.get("observation")
            for t in range(horizon):
                self._store_finals(truncated[:, :, t, 0], final_obs[:, :, t], self.written + t)
        self.written += horizon

    def _store_finals(self, mask: torch.Tensor, final_obs: torch.Tensor, step_id: int) -> None:
        """Side ring: the true final observations of the truncated transitions of one time step."""
        member, env = mask.nonzero(as_tuple=True)
        if member.numel() == 0:
            return
        member, env = member.to(self.device), env.to(self.device)
        counts = torch.bincount(member, minlength=self.num_members)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(member.numel(), device=self.device) - starts[member]
        slot = (self.finals["cursor"][member] + rank) % self.final_capacity
        self.finals["observation"][member, slot] = final_obs[member, env].to(
            self.device, self.finals["observation"].dtype
        )
        self.finals["owner"][member, slot] = step_id * self.envs_per_member + env
        self.finals["cursor"].add_(counts)

    # -- sampling ------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> TensorDict:
        """``[n, batch_size]`` n-step transitions; member ``i``'s come only from its own slice.

        Keys: ``observation``, ``action``, ``("next", "observation")``, ``("next", "reward")``
        (discounted n-step sum), ``("next", "done"/"terminated"/"truncated")`` and
        ``steps_to_next_obs`` (read by TorchRL's TD(0) estimator as the bootstrap's discount power).
        """
        if not self.can_sample():
            raise RuntimeError(
                f"replay holds {self.size} steps; sampling {self.n_step}-step returns needs {self.n_step + 1}"
            )
        n, k, steps = self.num_members, self.envs_per_member, self.n_step
        size = self.size
        oldest = self.written - size  # step id of the oldest stored step
        # uniform over starts whose whole window (and the observation after it) is stored
        start = torch.randint(0, size - steps, (n, batch_size), generator=generator).to(self.device)
        env = torch.randint(0, k, (n, batch_size), generator=generator).to(self.device)
        member = torch.arange(n, device=self.device).unsqueeze(1)
        window = start.unsqueeze(-1) + torch.arange(steps + 1, device=self.device)  # logical [n, B, N + 1]
        pos = (oldest + window) % self.steps_capacity
        data = self._data
        w_pos, w_member, w_env = pos[..., :steps], member.unsqueeze(-1), env.unsqueeze(-1)
        reward = data["reward"][w_pos, w_member, w_env, 0]
        terminated = data["terminated"][w_pos, w_member, w_env, 0]
        truncated = data["truncated"][w_pos, w_member, w_env, 0]
        ret = nstep_returns(reward, terminated, truncated, self.gamma)
        first = pos[..., 0]
        next_pos = pos.gather(-1, ret.steps.unsqueeze(-1)).squeeze(-1)
        obs = data["observation"][first, member, env]
        next_obs = data["observation"][next_pos, member, env]
        term, trunc = ret.terminated, ret.truncated
        if trunc.any():
            next_obs, term, trunc = self._final_observations(next_obs, term, trunc, oldest + start + ret.end, env)
        return TensorDict(
            {
                "observation": obs,
                "action": data["action"][first, member, env],
                "steps_to_next_obs": ret.steps.unsqueeze(-1),
                "next": {
                    "observation": next_obs,
                    "reward": ret.returns.unsqueeze(-1),
                    "done": (term | trunc).unsqueeze(-1),
                    "terminated": term.unsqueeze(-1),
                    "truncated": trunc.unsqueeze(-1),
                },
            },
            batch_size=[n, batch_size],
            device=self.device,
        )

    def _final_observations(self, next_obs, term, trunc, end_step_id, env):
        """Replaces the reset observation after a truncation by the stored final observation."""
        m, b = trunc.nonzero(as_tuple=True)
        owner = end_step_id[m, b] * self.envs_per_member + env[m, b]
        match = self.finals["owner"][m] == owner.unsqueeze(1)  # [Q, F]; ids are unique, so <= 1 hit
        found = match.any(1)
        slot = match.to(torch.int8).argmax(1)
        next_obs = next_obs.clone()
        next_obs[m[found], b[found]] = self.finals["observation"][m[found], slot[found]].to(next_obs.dtype)
        if not bool(found.all()):
            lost_m, lost_b = m[~found], b[~found]
            term, trunc = term.clone(), trunc.clone()
            term[lost_m, lost_b] = True  # no final observation left: do not bootstrap
            trunc[lost_m, lost_b] = False
            self.finals["lost_final_obs"].index_add_(0, lost_m, torch.ones_like(lost_m))
        return next_obs, term, trunc

    # -- population state ----------------------------------------------------------------------
    def member_state(self) -> dict[str, TensorDict]:
        """Member-major views of the filled storage (``[n, S, k, ...]``) and the side ring.

        Views share memory with the storage: an indexed in-place copy along their first dimension
        (what :func:`~pbrl_torchrl.population.copy_members_` does) copies whole member buffers.
        """
        size = self.size
        views = {key: leaf[:size].transpose(0, 1) for key, leaf in self._data.items(True, True)}
        return {
            "replay": TensorDict(views, batch_size=[self.num_members]),
            "replay_final_obs": self.finals,
        }

    def state_dict(self, include_data: bool = False) -> dict:
        """Plain tensors. ``include_data`` adds the stored transitions (large: ``len * bytes_per_transition``
        per member) as zero-copy views of the live storage: a checkpoint adds no second copy of the
        replay to memory, and writes only the filled rows. Save the state before the next ``extend``."""
        state = {"written": torch.tensor(self.written), "finals": to_plain(self.finals)}
        if include_data:
            state["data"] = to_plain(self._data[: self.size], copy=False)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restores a :meth:`state_dict`; without stored data the buffer restarts empty."""
        if "data" not in state:
            self.written = 0
            self.storage._len = 0  # TorchRL's fill level (read by storage.get); the cursor is ours
            self.finals["owner"].fill_(-1)
            self.finals["cursor"].zero_()
            return
        self.written = int(state["written"])
        size = self.size
        for key, value in state["data"].items():
            self._data[key][:size].copy_(value)
        self.storage._len = size
        for key, value in state["finals"].items():
            self.finals[key].copy_(value)

"""MujocoBatchEnv: a TorchRL ``EnvBase`` over B MuJoCo simulations of one task, batch [B] or [n, k]."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pbrl_torchrl.envs.engine.backends import check_backend, make_physics
from pbrl_torchrl.envs.engine.task import Task


def resolve_batch_shape(num_envs: int, batch_shape: Sequence[int] | None) -> torch.Size:
    """``[num_envs]``, or ``batch_shape`` checked to hold exactly ``num_envs`` envs (one ``-1`` is inferred)."""
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    if batch_shape is None:
        return torch.Size([num_envs])
    shape = [int(d) for d in batch_shape]
    if not shape or shape.count(-1) > 1 or any(d < 1 and d != -1 for d in shape):
        raise ValueError(f"batch_shape must be positive sizes with at most one -1, got {tuple(batch_shape)}")
    if -1 in shape:
        known = math.prod(d for d in shape if d != -1)
        if num_envs % known:
            raise ValueError(f"num_envs={num_envs} does not divide into batch_shape {tuple(batch_shape)}")
        shape[shape.index(-1)] = num_envs // known
    if math.prod(shape) != num_envs:
        raise ValueError(
            f"batch_shape {tuple(shape)} holds {math.prod(shape)} envs but num_envs={num_envs}; "
            f"for n members use (n, num_envs // n) with n dividing num_envs, or (n, -1)"
        )
    return torch.Size(shape)


class MujocoBatchEnv(EnvBase):
    """B simulations of ``task`` stepped together on all cores; outputs are TorchRL-standard keys.

    Args:
        task: the :class:`~pbrl_torchrl.envs.engine.task.Task` (model, observation, reward, ...).
        num_envs: B, the number of simulations.
        device: where outputs live. ``backend="mjbatch"``: physics runs on the CPU (one transfer
            per step otherwise); ``"warp"``: physics runs there too (``cpu`` or ``cuda[:i]``).
        seed: seeds the reset noise (same seed and actions give the same rollout); default draws
            one from torch's global RNG.
        frame_skip: physics substeps per step (default: the task's).
        nthread: simulation threads (default: every CPU this process may use).
        batch_shape: e.g. ``(n_members, envs_per_member)`` whose product is ``num_envs``.
        backend: ``"mjbatch"`` (CPU ``mujoco.batch``, default) or ``"warp"`` (MuJoCo Warp).
        warp_model: with ``"mjbatch"``, simulate the model as edited for MuJoCo Warp
            (``model_changes`` lists the edits), i.e. the same physics as ``backend="warp"``.
        physics_kwargs: extra backend options (``"warp"``: ``nconmax``, ``njmax`` per world).

    Output keys (under ``"next"`` after ``step``): ``observation`` float32, ``reward`` (…, 1),
    ``done``/``terminated``/``truncated`` (…, 1) bool (``truncated`` at ``task.max_episode_steps``),
    ``("reward_terms", name)`` (…, 1) float32 per task term, ``("info", "unstable")`` (…, 1) bool.

    An env whose simulation goes unstable (MuJoCo error or warning, non-finite state or output) is
    reset to the model defaults at once and reported with ``truncated=True``, reward 0 and
    ``("info", "unstable")=True``; ``unstable_count`` counts these events. Actions are not
    clipped, as in gymnasium (MuJoCo clamps controls of ctrl-limited actuators internally).
    """

    # Substeps run inside Batch.step(nstep=frame_skip); stop TorchRL from adding a FrameSkipTransform.
    _has_frame_skip = True

    def __init__(
        self,
        task: Task,
        num_envs: int,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        frame_skip: int | None = None,
        nthread: int | None = None,
        batch_shape: Sequence[int] | None = None,
        backend: str = "mjbatch",
        warp_model: bool = False,
        physics_kwargs: dict | None = None,
    ) -> None:
        shape = resolve_batch_shape(num_envs, batch_shape)
        super().__init__(device=device, batch_size=shape)
        self.task = task
        self.num_envs = num_envs
        self.frame_skip = int(task.frame_skip if frame_skip is None else frame_skip)
        if self.frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip}")
        self.max_episode_steps = int(task.max_episode_steps)
        self.backend = check_backend(backend)
        self.mj_model, self.physics, self.model_changes = make_physics(
            task, num_envs, self.backend, self.device, nthread, warp_model, physics_kwargs
        )
        pdev = self.physics.device
        task.num_envs = num_envs  # tasks size their per-env buffers in setup()
        task.setup(self.mj_model, pdev)
        self.dt = float(self.mj_model.opt.timestep) * self.frame_skip
        self._init_action_map()
        self._generator = torch.Generator(device=pdev)
        self._step_count = torch.zeros(num_envs, dtype=torch.long, device=pdev)
        self._episode_return = torch.zeros(num_envs, dtype=torch.float64, device=pdev)
        self._resume_pending = False
        self.unstable_per_env = torch.zeros(num_envs, dtype=torch.long, device=pdev)
        self.physics.reset(None)
        self.physics.forward(None)
        self._last_obs = task.observation(self.physics.views).to(torch.float32)  # (B, obs_dim), as last output
        self._make_specs(int(self._last_obs.shape[-1]))
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # -- setup -----------------------------------------------------------------------------
    def _init_action_map(self) -> None:
        m, pdev = self.mj_model, self.physics.device
        self.action_mode = self.task.action_mode
        limited = np.asarray(m.actuator_ctrllimited, dtype=bool)
        lo, hi = (torch.as_tensor(c.copy(), dtype=torch.float64, device=pdev) for c in m.actuator_ctrlrange.T)
        if self.action_mode == "unit":
            if not limited.all():
                raise ValueError("action_mode='unit' needs every actuator to have a ctrlrange")
            self._ctrl_mid, self._ctrl_half = (hi + lo) / 2, (hi - lo) / 2
        elif self.action_mode != "ctrlrange":
            raise ValueError(f"action_mode must be 'ctrlrange' or 'unit', got {self.action_mode!r}")
        self._ctrl_limited = bool(limited.all())
        self._ctrl_low, self._ctrl_high = lo, hi

    def _make_specs(self, obs_dim: int) -> None:
        bs, dev, nu = self.batch_size, self.device, self.mj_model.nu
        if self.action_mode == "unit":
            self.action_spec = Bounded(-1.0, 1.0, shape=(*bs, nu), dtype=torch.float32, device=dev)
        elif self._ctrl_limited:  # gymnasium's Box(ctrlrange), as float32
            low = self._ctrl_low.to(torch.float32).expand(*bs, nu)
            high = self._ctrl_high.to(torch.float32).expand(*bs, nu)
            self.action_spec = Bounded(low.to(dev), high.to(dev), shape=(*bs, nu), dtype=torch.float32, device=dev)
        else:
            self.action_spec = Unbounded(shape=(*bs, nu), dtype=torch.float32, device=dev)

        def flag() -> Categorical:
            return Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=dev)

        def scalar() -> Unbounded:
            return Unbounded(shape=(*bs, 1), dtype=torch.float32, device=dev)

        self.observation_spec = Composite(
            observation=Unbounded(shape=(*bs, obs_dim), dtype=torch.float32, device=dev),
            reward_terms=Composite({k: scalar() for k in self.task.reward_terms}, shape=bs, device=dev),
            info=Composite(unstable=flag(), **{k: scalar() for k in self.task.info_keys}, shape=bs, device=dev),
            # running return and length of the current episode (as RewardSum / StepCounter give),
            # kept by the env so that a checkpoint of the env holds them
            episode_reward=scalar(),
            step_count=Unbounded(shape=(*bs, 1), dtype=torch.int64, device=dev),
            shape=bs,
            device=dev,
        )
        self.reward_spec = scalar()
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=bs, device=dev)

    # -- TorchRL hooks -----------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._generator.manual_seed(int(seed))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        partial = tensordict.get("_step", None)
        if partial is not None and not bool(partial.all()):
            raise NotImplementedError(
                "MujocoBatchEnv steps every env together; partial '_step' masks are not supported"
            )
        action = self._check_action(tensordict.get("action"))
        task, views = self.task, self.physics.views
        if self.action_mode == "unit":
            views["ctrl"].copy_(self._ctrl_mid + self._ctrl_half * action)
        else:
            views["ctrl"].copy_(action)
        pre = task.pre_step(views)
        unstable = self.physics.step(self.frame_skip)
        return self._finish_step(action, pre, unstable)

    def _finish_step(self, action: torch.Tensor, pre, unstable: torch.Tensor) -> TensorDictBase:
        """After the physics: observation, reward, termination, instability quarantine, episode
        counters and the output TensorDict (shared by subclasses that step the physics differently)."""
        task, views = self.task, self.physics.views
        obs = task.observation(views)
        reward, terms = task.reward(views, pre, action, self.dt)
        terminated = task.terminated(views)
        unstable |= ~torch.isfinite(obs).all(1) | ~torch.isfinite(reward)
        if bool(unstable.any()):
            obs, reward, terms, terminated = self._quarantine(unstable, obs, reward, terms, terminated)
        self._step_count += 1
        self._episode_return += reward
        truncated = (self._step_count >= self.max_episode_steps) | unstable
        return self._output(obs, reward, terms, terminated, truncated, unstable)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        env_ids = self._ids_to_reset(tensordict)
        if self._resume_pending and env_ids is None:  # first full reset after load_env_state
            self._resume_pending = False
            return self._resume_output()
        if env_ids is None or env_ids.numel():
            self._reset_envs(env_ids)
        return self._reset_output(env_ids)

    # -- public extras -----------------------------------------------------------------------
    @property
    def unstable_count(self) -> int:
        """How many times any env went unstable and was reset (all envs, since construction)."""
        return int(self.unstable_per_env.sum())

    def set_physics_state(
        self,
        qpos: torch.Tensor | np.ndarray,
        qvel: torch.Tensor | np.ndarray,
        env_ids: Sequence[int] | torch.Tensor | None = None,
    ) -> TensorDictBase:
        """Sets ``qpos``/``qvel`` of ``env_ids`` (all if None) and runs ``mj_forward``, as gymnasium's ``set_state``.

        Returns the reset-style output (``observation`` etc.) for the whole batch. Episode step
        counters are unchanged. Post-step fields such as ``cfrc_ext`` read zero until the next step.
        """
        pdev = self.physics.device
        ids = None if env_ids is None else torch.as_tensor(env_ids, dtype=torch.long, device=pdev).reshape(-1)
        n = self.num_envs if ids is None else ids.numel()
        m = self.mj_model
        qpos = torch.as_tensor(qpos, dtype=torch.float64, device=pdev).reshape(n, m.nq)
        qvel = torch.as_tensor(qvel, dtype=torch.float64, device=pdev).reshape(n, m.nv)
        self._write_state(ids, qpos, qvel)
        self.physics.forward(ids)
        return self._reset_output(ids)

    def env_state(self) -> dict:
        """Everything the next steps depend on, as plain tensors (for run checkpoints): the physics
        integration state, episode counters and returns, the last observation, the reset-noise
        generator, and the task's own state if it has any (``task.state_dict()``)."""
        task_state = self.task.state_dict()
        return {
            "physics": self.physics.get_state(),
            "step_count": self._step_count.clone(),
            "episode_return": self._episode_return.clone(),
            "last_obs": self._last_obs.clone(),
            "generator": self._generator.get_state(),
            "unstable_per_env": self.unstable_per_env.clone(),
            "task": task_state,
        }

    def load_env_state(self, state: dict, continue_episodes: bool = True) -> None:
        """Restores :meth:`env_state`; the next full ``reset()`` (e.g. a new collector's first one)
        then continues the saved episodes instead of starting new ones (``continue_episodes=False``:
        it starts new ones, as after construction; the fitness evaluation reuses its env so).

        The exposed output views (body positions, sensors, ...) are put back as the saved step
        left them (not recomputed at the restored ``qpos``), so the continued run is bit-identical.
        """
        if state["last_obs"].shape != self._last_obs.shape:
            raise ValueError(
                f"env state is for {tuple(state['last_obs'].shape)} observations, this env has {tuple(self._last_obs.shape)}"
            )
        self.physics.set_state(state["physics"])
        self._step_count.copy_(state["step_count"])
        self._episode_return.copy_(state["episode_return"])
        self._last_obs = state["last_obs"].clone()
        self._generator.set_state(state["generator"])
        self.unstable_per_env.copy_(state["unstable_per_env"])
        if state.get("task") is not None:
            self.task.load_state_dict(state["task"])
        self._resume_pending = continue_episodes

    def _resume_output(self) -> TensorDictBase:
        b, pdev = self.num_envs, self.physics.device
        no = torch.zeros(b, dtype=torch.bool, device=pdev)
        zero = torch.zeros(b, dtype=torch.float64, device=pdev)
        return self._output(self._last_obs.clone(), None, {k: zero for k in self.task.reward_terms}, no, no, no)

    # -- internals ---------------------------------------------------------------------------
    def _check_action(self, action: torch.Tensor | None) -> torch.Tensor:
        expected = self.action_spec.shape
        if action is None:
            raise ValueError(f"missing 'action' entry; expected a tensor of shape {tuple(expected)}")
        if action.shape != expected:
            raise ValueError(
                f"action must have shape {tuple(expected)} (batch {tuple(self.batch_size)} x "
                f"{self.mj_model.nu} actuators), got {tuple(action.shape)}"
            )
        flat = action.to(self.physics.device, torch.float64).reshape(self.num_envs, -1)
        finite = torch.isfinite(flat).all(1)
        if not bool(finite.all()):
            bad = (~finite).nonzero().squeeze(1)[:8].tolist()
            raise ValueError(
                f"action contains NaN or inf (flat env indices {bad}); expected finite values of shape {tuple(expected)}"
            )
        return flat

    def _quarantine(self, unstable, obs, reward, terms, terminated):
        """Resets the unstable envs to model defaults and masks their outputs; others are untouched."""
        ids = unstable.nonzero().squeeze(1)
        self.physics.reset(ids)
        self.physics.forward(ids)
        self.unstable_per_env[ids] += 1
        fresh = self.task.observation(self.physics.views)
        obs = torch.where(unstable[:, None], fresh, obs)
        zero = torch.zeros((), dtype=reward.dtype, device=reward.device)
        reward = torch.where(unstable, zero, reward)
        terms = {k: torch.where(unstable, zero, v) for k, v in terms.items()}
        return obs, reward, terms, terminated & ~unstable

    def _ids_to_reset(self, tensordict: TensorDictBase | None) -> torch.Tensor | None:
        if tensordict is None or "_reset" not in tensordict.keys():
            return None
        mask = tensordict.get("_reset").to(self.physics.device).reshape(self.num_envs)
        if bool(mask.all()):
            return None
        return mask.nonzero().squeeze(1)

    def _reset_envs(self, env_ids: torch.Tensor | None) -> None:
        self.physics.reset(env_ids)
        n = self.num_envs if env_ids is None else env_ids.numel()
        qpos, qvel = self.task.reset_state(n, self._generator)
        self._write_state(env_ids, qpos, qvel)
        ids = torch.arange(self.num_envs, device=self.physics.device) if env_ids is None else env_ids
        self.task.randomize(self.physics, ids, self._generator)
        self.physics.forward(env_ids)
        if env_ids is None:
            self._step_count.zero_()
            self._episode_return.zero_()
        else:
            self._step_count[env_ids] = 0
            self._episode_return[env_ids] = 0.0

    def _write_state(self, env_ids: torch.Tensor | None, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        views = self.physics.views
        if env_ids is None:
            views["qpos"].copy_(qpos)
            views["qvel"].copy_(qvel)
        else:
            views["qpos"][env_ids] = qpos
            views["qvel"][env_ids] = qvel

    def _output(self, obs, reward, terms, terminated, truncated, unstable) -> TensorDictBase:
        """Packs flat (B, ...) results into the batch-shaped output TensorDict on ``self.device``."""
        bs = self.batch_size

        def col(x: torch.Tensor) -> torch.Tensor:
            return x.reshape(*bs, 1)

        if set(terms) != set(self.task.reward_terms):
            raise RuntimeError(f"task returned reward terms {sorted(terms)}, declared {sorted(self.task.reward_terms)}")
        obs = obs.to(torch.float32)
        self._last_obs = obs.clone()  # not aliased with the output, which callers may edit in place
        data = {
            "observation": obs.reshape(*bs, -1),
            "reward_terms": {k: col(v.to(torch.float32)) for k, v in terms.items()},
            "terminated": col(terminated),
            "truncated": col(truncated),
            "done": col(terminated | truncated),
            "info": {"unstable": col(unstable), **self._task_info()},
            "episode_reward": col(self._episode_return.to(torch.float32)),
            "step_count": col(self._step_count.clone()),  # a copy: the auto-reset zeroes the live counter
        }
        if reward is not None:  # None for reset outputs, which carry no reward
            data["reward"] = col(reward.to(torch.float32))
        out = TensorDict(data, batch_size=bs, device=self.physics.device)
        if self.device is not None and self.device != self.physics.device:
            out = out.consolidate().to(self.device, non_blocking=True)  # one transfer for every leaf
        return out

    def _task_info(self) -> dict[str, torch.Tensor]:
        if not self.task.info_keys:
            return {}
        info = self.task.info(self.physics.views)
        return {k: info[k].to(torch.float32).reshape(*self.batch_size, 1) for k in self.task.info_keys}

    def _reset_output(self, env_ids: torch.Tensor | None) -> TensorDictBase:
        """Reset-style output; the observation is recomputed only for ``env_ids`` (all if None)."""
        self.task.observed_ids = env_ids  # tasks with per-env buffers read these rows
        if env_ids is None:
            obs = self.task.observation(self.physics.views)
        else:  # the others still hold their last output's observation
            obs = self._last_obs.clone()
            views = {k: v[env_ids] for k, v in self.physics.views.items()}
            obs[env_ids] = self.task.observation(views).to(obs.dtype)
        b, pdev = self.num_envs, self.physics.device
        no = torch.zeros(b, dtype=torch.bool, device=pdev)
        zero = torch.zeros(b, dtype=torch.float64, device=pdev)
        return self._output(obs, None, {k: zero for k in self.task.reward_terms}, no, no, no)

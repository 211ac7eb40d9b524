"""Turns a Task class into a registry factory, so ``make_env("humanoid", num_envs=..., **kw)`` works."""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable

import torch

from pbrl_torchrl.envs.engine.env import MujocoBatchEnv
from pbrl_torchrl.envs.engine.task import Task

_ENV_ARGS = frozenset(inspect.signature(MujocoBatchEnv.__init__).parameters) - {
    "self",
    "task",
    "num_envs",
    "device",
    "seed",
}


def task_env_factory(task_cls: type[Task]) -> Callable[..., MujocoBatchEnv]:
    """A factory taking ``num_envs``, ``device``, ``seed``, MujocoBatchEnv's options and the task's fields.

    The one way every built-in task becomes an env: the env class is the task's ``env_class``
    (``MujocoBatchEnv``, or ``ManipulationEnv`` for manipulation tasks)."""

    def factory(
        *, num_envs: int, device: str | torch.device = "cpu", seed: int | None = None, **kwargs
    ) -> MujocoBatchEnv:
        env_kwargs = {k: kwargs.pop(k) for k in list(kwargs) if k in _ENV_ARGS}
        overrides = {}
        if dataclasses.is_dataclass(task_cls):
            known = {f.name for f in dataclasses.fields(task_cls)}
            if "action_mode" in kwargs and "action_mode" not in known:  # a Task class attribute every task has
                overrides["action_mode"] = kwargs.pop("action_mode")
            unknown = sorted(set(kwargs) - known)
            if unknown:
                raise ValueError(
                    f"unknown option(s) {unknown} for {task_cls.__name__}; "
                    f"env options: {sorted(_ENV_ARGS)}, task options: {sorted(known)}"
                )
        task = task_cls(**kwargs)
        for name, value in overrides.items():
            setattr(task, name, value)
        env_class = getattr(task_cls, "env_class", None) or MujocoBatchEnv
        return env_class(task, num_envs, device=device, seed=seed, **env_kwargs)

    factory.__name__ = f"make_{task_cls.__name__}"
    factory.__doc__ = f"Builds a MujocoBatchEnv running {task_cls.__name__}."
    return factory

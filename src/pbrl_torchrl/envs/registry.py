"""Name -> env factory registry, so configs and users name tasks by string.

Three families of names:
- registered task names (``"humanoid"``, ``"ant"``, ...) built by the batched MuJoCo engine;
- ``"gym:<gymnasium id>"`` (e.g. ``"gym:Pendulum-v1"``), built through TorchRL's ``GymEnv``;
- ``"dmc:<domain>-<task>"`` (e.g. ``"dmc:cheetah-run"``), the DeepMind Control Suite through
  TorchRL's ``DMControlEnv`` (``envs/dmc.py``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Callable, Protocol

if TYPE_CHECKING:  # torchrl is imported by the factories, not here: checking a name stays instant
    from torchrl.envs import EnvBase


class EnvFactory(Protocol):
    def __call__(self, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase: ...


_REGISTRY: dict[str, EnvFactory] = {}

#: The built-in batched-engine tasks and the module whose ``register_env`` call registers each.
#: A module is imported when its task is first built, so checking a config's env name imports
#: neither MuJoCo nor torch (``tests/envs/test_registry.py`` checks this table against what the
#: modules register). Tasks of your own need no entry: ``@register_env`` is enough.
BUILTIN_TASKS: dict[str, str] = {
    "ant": "pbrl_torchrl.envs.tasks.ant",
    "halfcheetah": "pbrl_torchrl.envs.tasks.halfcheetah",
    "humanoid": "pbrl_torchrl.envs.tasks.humanoid",
    "quadruped_terrain": "pbrl_torchrl.envs.tasks.quadruped_terrain",
    "franka_nut_pick": "pbrl_torchrl.envs.tasks.franka_nut_pick",
    "shadow_hand": "pbrl_torchrl.envs.tasks.shadow_hand",
}


def register_env(name: str) -> Callable[[EnvFactory], EnvFactory]:
    """Decorator registering ``factory`` under ``name`` (lower-case, unique)."""

    def decorator(factory: EnvFactory) -> EnvFactory:
        key = name.lower()
        if key in _REGISTRY and _REGISTRY[key] is not factory:
            raise ValueError(f"env name {name!r} is already registered")
        _REGISTRY[key] = factory
        return factory

    return decorator


def registered_envs() -> list[str]:
    """Sorted names accepted by :func:`make_env` (besides ``gym:<id>`` and ``dmc:<domain>-<task>``)."""
    return sorted(set(_REGISTRY) | set(BUILTIN_TASKS))


def check_env_name(name: str) -> None:
    """Raises ``ValueError`` naming the valid choices if ``name`` is not a buildable env."""
    if name.startswith("gym:"):
        import gymnasium as gym

        try:
            gym.spec(name[len("gym:"):])
        except gym.error.Error as err:
            raise ValueError(f"unknown gymnasium env id {name[len('gym:'):]!r}: {err}") from None
        return
    if name.startswith("dmc:"):
        from pbrl_torchrl.envs.dmc import parse_dmc_name  # imports dm_control (and MuJoCo), not torch

        parse_dmc_name(name[len("dmc:"):])
        return
    if name.lower() not in _REGISTRY and name.lower() not in BUILTIN_TASKS:
        import difflib

        close = difflib.get_close_matches(name.lower(), registered_envs(), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"unknown env {name!r}{hint}; registered: {registered_envs()} or 'gym:<gymnasium id>' (e.g. 'gym:Pendulum-v1')"
            " or 'dmc:<domain>-<task>' (e.g. 'dmc:cheetah-run')"
        )


def make_env(name: str, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase:
    """Builds the env called ``name`` with a flat batch of ``num_envs`` environments."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    check_env_name(name)
    if name.startswith("gym:"):
        from pbrl_torchrl.envs.gym import make_gym_env

        return make_gym_env(name[len("gym:"):], num_envs=num_envs, device=device, seed=seed, **kwargs)
    if name.startswith("dmc:"):
        from pbrl_torchrl.envs.dmc import make_dmc_env

        return make_dmc_env(name[len("dmc:"):], num_envs=num_envs, device=device, seed=seed, **kwargs)
    key = name.lower()
    if key not in _REGISTRY:
        importlib.import_module(BUILTIN_TASKS[key])  # its register_env call fills the registry
    factory = _REGISTRY[key]
    return factory(num_envs=num_envs, device=device, seed=seed, **kwargs)

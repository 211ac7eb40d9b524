"""Name -> env factory registry, so configs and users name tasks by string.

Two families of names:
- registered task names (``"humanoid"``, ``"ant"``, ...) built by the batched MuJoCo engine;
- ``"gym:<gymnasium id>"`` (e.g. ``"gym:Pendulum-v1"``), built through TorchRL's ``GymEnv``.
"""

from __future__ import annotations

from typing import Callable, Protocol

from torchrl.envs import EnvBase


class EnvFactory(Protocol):
    def __call__(self, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase: ...


_REGISTRY: dict[str, EnvFactory] = {}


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
    """Sorted names accepted by :func:`make_env` (besides ``gym:<id>``)."""
    _import_builtin_tasks()
    return sorted(_REGISTRY)


def check_env_name(name: str) -> None:
    """Raises ``ValueError`` naming the valid choices if ``name`` is not a buildable env."""
    if name.startswith("gym:"):
        import gymnasium as gym

        try:
            gym.spec(name[len("gym:"):])
        except gym.error.Error as err:
            raise ValueError(f"unknown gymnasium env id {name[len('gym:'):]!r}: {err}") from None
        return
    _import_builtin_tasks()
    if name.lower() not in _REGISTRY:
        raise ValueError(
            f"unknown env {name!r}; registered: {sorted(_REGISTRY)} or 'gym:<gymnasium id>' (e.g. 'gym:Pendulum-v1')"
        )


def make_env(name: str, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase:
    """Builds the env called ``name`` with a flat batch of ``num_envs`` environments."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    check_env_name(name)
    if name.startswith("gym:"):
        from pbrl_torchrl.envs.gym import make_gym_env

        return make_gym_env(name[len("gym:"):], num_envs=num_envs, device=device, seed=seed, **kwargs)
    factory = _REGISTRY[name.lower()]
    return factory(num_envs=num_envs, device=device, seed=seed, **kwargs)


def _import_builtin_tasks() -> None:
    """Imports the modules whose ``@register_env`` decorators fill the registry."""
    try:
        import pbrl_torchrl.envs.tasks  # noqa: F401  (registers the batched-engine tasks)
    except ImportError as err:  # pragma: no cover - only while the engine is absent
        if "pbrl_torchrl.envs.tasks" not in str(err):
            raise

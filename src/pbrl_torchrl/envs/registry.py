"""Name -> env factory registry, so configs and users name tasks by string.

Three families of names:
- registered task names (``"humanoid"``, ``"ant"``, ...) built by the batched MuJoCo engine;
- ``"gym:<gymnasium id>"`` (e.g. ``"gym:Pendulum-v1"``), built through TorchRL's ``GymEnv``;
- ``"dmc:<domain>-<task>"`` (e.g. ``"dmc:cheetah-run"``), the DeepMind Control Suite through
  TorchRL's ``DMControlEnv`` (``envs/dmc.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

from pbrl_torchrl.registry import TASKS

if TYPE_CHECKING:  # torchrl is imported by the factories, not here: checking a name stays instant
    from torchrl.envs import EnvBase


def is_engine_task(name: str) -> bool:
    """Whether ``name`` is a registered task (the batched engine's, or a plugin's) rather than a
    ``gym:`` or ``dmc:`` env: registered tasks act in [-1, 1] themselves, may run on MuJoCo Warp,
    declare their success key and deployment variant, and are drawn in rollout views."""
    return not name.startswith(("gym:", "dmc:"))


class EnvFactory(Protocol):
    def __call__(self, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase: ...


def register_env(
    name: str, *, success_key: tuple[str, ...] | None = None, deployment: dict | None = None
) -> Callable[[EnvFactory], EnvFactory]:
    """Decorator registering ``factory`` under ``name`` (case-insensitive, unique), with what the
    task declares about itself:

    - ``success_key``: the ``("next", ...)`` entry that scores an episode at its end (e.g.
      ``("info", "success")``); export's ``--member best`` and ``pbrl evaluate`` rank by it, and
      fall back to the episode return for tasks without one.
    - ``deployment``: the task options of its deployment variant (``pbrl evaluate``), e.g.
      observation noise and action latency for a real cell.
    """
    return TASKS.register(name, success_key=success_key, deployment=dict(deployment or {}))


def task_info(name: str) -> dict:
    """What the task ``name`` declared when it registered (``success_key``, ``deployment``);
    empty for the ``gym:`` and ``dmc:`` families."""
    return dict(TASKS.get(name).meta) if is_engine_task(name) else {}


def registered_envs() -> list[str]:
    """Sorted names accepted by :func:`make_env` (besides ``gym:<id>`` and ``dmc:<domain>-<task>``)."""
    return TASKS.names()


def check_env_name(name: str) -> None:
    """Raises ``ValueError`` naming the valid choices if ``name`` is not a buildable env."""
    if name.startswith("gym:"):
        import gymnasium as gym

        try:
            gym.spec(name[len("gym:") :])
        except gym.error.Error as err:
            raise ValueError(f"unknown gymnasium env id {name[len('gym:') :]!r}: {err}") from None
        return
    if name.startswith("dmc:"):
        from pbrl_torchrl.envs.dmc import parse_dmc_name  # imports dm_control (and MuJoCo), not torch

        parse_dmc_name(name[len("dmc:") :])
        return
    TASKS.check(name)


def make_env(name: str, *, num_envs: int, device: str = "cpu", seed: int | None = None, **kwargs) -> EnvBase:
    """Builds the env called ``name`` with a flat batch of ``num_envs`` environments."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    check_env_name(name)
    if name.startswith("gym:"):
        from pbrl_torchrl.envs.gym import make_gym_env

        return make_gym_env(name[len("gym:") :], num_envs=num_envs, device=device, seed=seed, **kwargs)
    if name.startswith("dmc:"):
        from pbrl_torchrl.envs.dmc import make_dmc_env

        return make_dmc_env(name[len("dmc:") :], num_envs=num_envs, device=device, seed=seed, **kwargs)
    factory = TASKS.get(name).obj
    return factory(num_envs=num_envs, device=device, seed=seed, **kwargs)

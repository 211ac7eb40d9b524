"""Algorithm name -> builder, so the training loop stays algorithm-agnostic.

A builder takes the validated config and the env and returns a
:class:`~pbrl_torchrl.population.algorithm.PopulationAlgorithm`. Register one where it is
defined, with the class of its config section::

    @register_algorithm("td3", config=TD3Config)
    def build_td3(cfg: RunConfig, env: EnvBase) -> PopulationAlgorithm: ...

A recipe then says ``algorithm: td3`` and holds a ``td3:`` section (``plugins: [my_td3]`` imports
the module first). This module imports nothing heavy: the config layer checks algorithm names
with it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pbrl_torchrl.registry import ALGORITHMS

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

    from pbrl_torchrl.population.algorithm import PopulationAlgorithm
    from pbrl_torchrl.recipes.config import RunConfig

Builder = Callable[["RunConfig", "EnvBase"], "PopulationAlgorithm"]

__all__ = ["Builder", "build_algorithm", "register_algorithm"]


def register_algorithm(name: str, *, config: type) -> Callable[[Builder], Builder]:
    """Decorator registering ``builder`` as algorithm ``name`` with config section class ``config``."""
    return ALGORITHMS.register(name, config=config)


def build_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationAlgorithm:
    builder: Any = ALGORITHMS.get(cfg.algorithm).obj
    return builder(cfg, env)

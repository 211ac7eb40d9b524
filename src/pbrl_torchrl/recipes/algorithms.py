"""Algorithm name -> builder, so the training loop stays algorithm-agnostic.

A builder takes the validated config and the env and returns a
:class:`~pbrl_torchrl.population.algorithm.PopulationAlgorithm`.
"""

from __future__ import annotations

import importlib
from typing import Callable

from torchrl.envs import EnvBase

from pbrl_torchrl.population.algorithm import PopulationAlgorithm
from pbrl_torchrl.recipes.config import ConfigError, RunConfig

Builder = Callable[[RunConfig, EnvBase], PopulationAlgorithm]

_BUILDERS: dict[str, str] = {
    "ppo": "pbrl_torchrl.recipes.builders:build_ppo_algorithm",
    "sac": "pbrl_torchrl.recipes.offpolicy:build_sac_algorithm",
    "ddpg": "pbrl_torchrl.recipes.offpolicy:build_ddpg_algorithm",
}


def build_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationAlgorithm:
    target = _BUILDERS.get(cfg.algorithm)
    if target is None:
        raise ConfigError(f"algorithm must be one of {sorted(_BUILDERS)}, got {cfg.algorithm!r}")
    module, func = target.split(":")
    builder: Builder = getattr(importlib.import_module(module), func)
    return builder(cfg, env)

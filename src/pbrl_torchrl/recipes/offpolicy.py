"""Config -> PBRL-SAC / PBRL-DDPG populations (registered as algorithms ``sac`` and ``ddpg``)."""

from __future__ import annotations

from torchrl.envs import EnvBase

from pbrl_torchrl.objectives.ddpg import PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC, sac_hyperparameter_space
from pbrl_torchrl.objectives.settings import DDPGSettings, SACSettings
from pbrl_torchrl.recipes.algorithms import register_algorithm
from pbrl_torchrl.recipes.builders import algorithm_spec
from pbrl_torchrl.recipes.config import RunConfig


# The config sections are the settings dataclasses (checked when the config is read); the
# populations take them as they are.
@register_algorithm("sac", config=SACSettings)
def build_sac_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationSAC:
    return PopulationSAC(algorithm_spec(cfg, env, cfg.sac, sac_hyperparameter_space()))


@register_algorithm("ddpg", config=DDPGSettings)
def build_ddpg_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationDDPG:
    return PopulationDDPG(algorithm_spec(cfg, env, cfg.ddpg, ddpg_hyperparameter_space()))

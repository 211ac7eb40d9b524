"""Config -> PBRL-SAC / PBRL-DDPG populations (registered as algorithms ``sac`` and ``ddpg``)."""

from __future__ import annotations

from torchrl.envs import EnvBase

from pbrl_torchrl.objectives.ddpg import PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC, sac_hyperparameter_space
from pbrl_torchrl.objectives.settings import DDPGSettings, SACSettings
from pbrl_torchrl.recipes.algorithms import register_algorithm
from pbrl_torchrl.recipes.builders import apply_space_overrides, env_dims, initial_hyperparameters
from pbrl_torchrl.recipes.config import RunConfig


def _population(cls, cfg: RunConfig, env: EnvBase, settings, space):
    """``cls`` (PopulationSAC / PopulationDDPG) with the config's space overrides and initial draws."""
    space = apply_space_overrides(space, cfg.population)
    hp = initial_hyperparameters(space, cfg.population, cfg.seed)
    obs_dim, action_dim = env_dims(env)
    return cls(
        cfg.population.size,
        obs_dim,
        action_dim,
        cfg.env.envs_per_member,
        settings,
        hp,
        space=space,
        seed=cfg.seed,
        device=cfg.env.device,
    )


# The config sections are the settings dataclasses (checked when the config is read); the
# populations take them as they are.
@register_algorithm("sac", config=SACSettings)
def build_sac_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationSAC:
    return _population(PopulationSAC, cfg, env, cfg.sac, sac_hyperparameter_space())


@register_algorithm("ddpg", config=DDPGSettings)
def build_ddpg_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationDDPG:
    return _population(PopulationDDPG, cfg, env, cfg.ddpg, ddpg_hyperparameter_space())

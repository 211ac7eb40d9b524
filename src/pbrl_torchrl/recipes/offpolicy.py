"""Config -> PBRL-SAC / PBRL-DDPG populations (registered as ``sac`` and ``ddpg`` in
:mod:`pbrl_torchrl.recipes.algorithms`)."""

from __future__ import annotations

import dataclasses

from torchrl.envs import EnvBase

from pbrl_torchrl.objectives.ddpg import DDPGSettings, PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.sac import PopulationSAC, SACSettings, sac_hyperparameter_space
from pbrl_torchrl.recipes.builders import apply_space_overrides, env_dims, initial_hyperparameters
from pbrl_torchrl.recipes.config import ConfigError, RunConfig


def _settings(cls, section, name: str):
    """The settings dataclass filled from the config section's fields of the same names."""
    fields = {f.name for f in dataclasses.fields(cls)}
    values = {key: getattr(section, key) for key in fields if hasattr(section, key)}
    settings = cls(**values)
    if not 0 < settings.final_obs_fraction <= 1:
        raise ConfigError(f"{name}.final_obs_fraction must be in (0, 1], got {settings.final_obs_fraction}")
    if settings.metrics_batch < 1:
        raise ConfigError(f"{name}.metrics_batch must be >= 1, got {settings.metrics_batch}")
    if settings.reward_scale <= 0:
        raise ConfigError(f"{name}.reward_scale must be > 0, got {settings.reward_scale}")
    return settings


def _check_buffer(cfg: RunConfig, settings, name: str) -> None:
    k = cfg.env.envs_per_member
    if settings.buffer_size < k * (settings.n_step + 1):
        raise ConfigError(
            f"{name}.buffer_size ({settings.buffer_size}) must hold at least n_step + 1 = {settings.n_step + 1} "
            f"env steps of env.envs_per_member = {k} envs"
        )


def _population(cls, cfg: RunConfig, env: EnvBase, settings, space):
    """``cls`` (PopulationSAC / PopulationDDPG) with the config's space overrides and initial draws."""
    space = apply_space_overrides(space, cfg.population)
    hp = initial_hyperparameters(space, cfg.population, cfg.seed)
    obs_dim, action_dim = env_dims(env)
    return cls(cfg.population.size, obs_dim, action_dim, cfg.env.envs_per_member, settings, hp,
               space=space, seed=cfg.seed, device=cfg.env.device)


def build_sac_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationSAC:
    settings = _settings(SACSettings, cfg.sac, "sac")
    if not settings.log_std_min < settings.log_std_max:
        raise ConfigError(f"sac.log_std_min ({settings.log_std_min}) must be < sac.log_std_max ({settings.log_std_max})")
    if settings.initial_alpha <= 0 or settings.alpha_lr <= 0:
        raise ConfigError("sac.initial_alpha and sac.alpha_lr must be > 0")
    _check_buffer(cfg, settings, "sac")
    return _population(PopulationSAC, cfg, env, settings, sac_hyperparameter_space())


def build_ddpg_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationDDPG:
    settings = _settings(DDPGSettings, cfg.ddpg, "ddpg")
    if settings.target_policy_smoothing and not settings.double_q:
        raise ConfigError("ddpg.target_policy_smoothing needs ddpg.double_q=true (TorchRL's DDPGLoss has no smoothing)")
    if settings.policy_noise < 0 or settings.noise_clip < 0:
        raise ConfigError("ddpg.policy_noise and ddpg.noise_clip must be >= 0")
    _check_buffer(cfg, settings, "ddpg")
    return _population(PopulationDDPG, cfg, env, settings, ddpg_hyperparameter_space())

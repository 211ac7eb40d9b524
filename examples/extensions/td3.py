"""A new algorithm in one file: TD3 (DDPG with twin critics and target-policy smoothing) as
`algorithm: td3`, with its own `td3:` config section. Use it with `plugins: [td3.py]` (td3.yaml)."""

from dataclasses import dataclass

from pbrl_torchrl.objectives.ddpg import PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.settings import DDPGSettings
from pbrl_torchrl.recipes.algorithms import register_algorithm
from pbrl_torchrl.recipes.builders import apply_space_overrides, env_dims, initial_hyperparameters


@dataclass
class TD3Config(DDPGSettings):
    """DDPG's settings with TD3's choices as defaults (a subclass only changes defaults)."""

    double_q: bool = True
    target_policy_smoothing: bool = True
    policy_noise: float = 0.2
    noise_clip: float = 0.5


@register_algorithm("td3", config=TD3Config)
def build_td3(cfg, env):
    space = apply_space_overrides(ddpg_hyperparameter_space(), cfg.population)
    hp = initial_hyperparameters(space, cfg.population, cfg.seed)
    obs_dim, action_dim = env_dims(env)
    return PopulationDDPG(
        cfg.population.size,
        obs_dim,
        action_dim,
        cfg.env.envs_per_member,
        cfg.td3,
        hp,
        space=space,
        seed=cfg.seed,
        device=cfg.env.device,
    )

"""A new algorithm in one file: TD3 (DDPG with twin critics and target-policy smoothing) as
`algorithm: td3`, with its own `td3:` config section. Use it with `plugins: [td3.py]` (td3.yaml)."""

from dataclasses import dataclass

from pbrl_torchrl.objectives.ddpg import PopulationDDPG, ddpg_hyperparameter_space
from pbrl_torchrl.objectives.settings import DDPGSettings
from pbrl_torchrl.recipes.algorithms import register_algorithm
from pbrl_torchrl.recipes.builders import algorithm_spec


@dataclass
class TD3Config(DDPGSettings):
    """DDPG's settings with TD3's choices as defaults (a subclass only changes defaults)."""

    double_q: bool = True
    target_policy_smoothing: bool = True
    policy_noise: float = 0.2
    noise_clip: float = 0.5


@register_algorithm("td3", config=TD3Config)
def build_td3(cfg, env):
    # the run's population: its size, seed, device and initial hyperparameters, the env's sizes
    return PopulationDDPG(algorithm_spec(cfg, env, cfg.td3, ddpg_hyperparameter_space()))

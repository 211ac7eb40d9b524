"""Config sections of the off-policy algorithms (the paper's Table II defaults).

The mutated hyperparameters (actor/critic learning rates, SAC target entropy, DDPG noise bounds)
are not here: their ranges and baseline defaults come from the algorithm's hyperparameter space and
are overridden per key under ``population.hyperparameters`` (see ``configs/sac/pendulum.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class SACConfig:
    horizon: int = 1  # env steps per member env per iteration
    hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"
    batch_size: int = 4096  # per member, per gradient step
    buffer_size: int = 1_000_000  # transitions per member
    epochs: int = 4  # gradient steps per iteration
    gamma: float = 0.99
    n_step: int = 3
    tau: float = 0.05
    initial_alpha: float = 1.0
    alpha_lr: float = 0.005
    warmup_steps: int = 32  # per-env steps of uniform random actions
    max_grad_norm: float = 0.0  # 0 = no clipping
    normalize_observations: bool = True
    loss_function: Literal["l2", "l1", "smooth_l1"] = "l2"
    reward_scale: float = 1.0
    log_std_min: float = -5.0
    log_std_max: float = 5.0
    final_obs_fraction: float = 0.02  # side ring for final observations of truncated steps (fraction of buffer_size)
    checkpoint_replay: bool = True  # save the replay contents in checkpoints (large: see docs/offpolicy.md)
    metrics_batch: int = 256  # samples per member for the q-value / entropy diagnostics


@dataclass
class DDPGConfig:
    horizon: int = 1
    hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"
    batch_size: int = 4096
    buffer_size: int = 1_000_000
    epochs: int = 4
    gamma: float = 0.99
    n_step: int = 3
    tau: float = 0.05
    warmup_steps: int = 32
    max_grad_norm: float = 0.0
    normalize_observations: bool = True
    target_policy_smoothing: bool = False  # TD3-style smoothing of the target action
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    double_q: bool = True  # two critics, min in the target (TD3Loss); false: one critic (DDPGLoss)
    loss_function: Literal["l2", "l1", "smooth_l1"] = "l2"
    reward_scale: float = 1.0
    final_obs_fraction: float = 0.02
    checkpoint_replay: bool = True
    metrics_batch: int = 256

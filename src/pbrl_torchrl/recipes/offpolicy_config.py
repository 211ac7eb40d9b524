"""Config sections of the off-policy algorithms (the paper's Table II defaults)."""

from __future__ import annotations

from dataclasses import dataclass, field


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

"""The non-mutated settings of each algorithm, declared once and checked once.

These dataclasses are both the algorithms' constructor arguments and the ``ppo:`` / ``sac:`` /
``ddpg:`` sections of a recipe (a plugin algorithm's section subclasses one of them, or
:class:`AlgorithmSettings`). Every field is declared once: a subclass only redeclares a field to
change its default. This module imports nothing heavy (no torch, no TorchRL) on purpose: a recipe is validated
with it before the seconds-long framework imports, so a typo is reported at once.

Every check runs in ``__post_init__`` and raises ``ValueError("<field> ...")``; the config layer
prefixes the section name (``ppo.clip_epsilon must be > 0, got inf``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

from pbrl_torchrl.checks import check_literals
from pbrl_torchrl.checks import finite as _finite
from pbrl_torchrl.checks import in_range as _in_range
from pbrl_torchrl.checks import non_negative as _non_negative
from pbrl_torchrl.checks import positive as _positive

Activation = Literal["elu", "relu", "tanh"]
LossType = Literal["l2", "l1", "smooth_l1"]
ActionStd = Literal["fixed", "learned"]

__all__ = [
    "AlgorithmSettings",
    "tunable_setting_error",
    "PPOSettings",
    "OffPolicySettings",
    "SACSettings",
    "DDPGSettings",
    "Activation",
    "LossType",
]


def _hidden(name: str, hidden: list[int]) -> None:
    if not hidden or any(not isinstance(h, int) or h < 1 for h in hidden):
        raise ValueError(f"{name} must be a non-empty list of positive layer widths, got {hidden!r}")


@dataclass
class AlgorithmSettings:
    """What every population algorithm has: its rollout length and network, discount, gradient
    clipping and input/reward scaling. Subclasses change defaults by redeclaring a field."""

    #: the names of the algorithm's hyperparameter space, the keys ``population.hyperparameters``
    #: may override: declared here, torch-free, so ``pbrl config`` and ``pbrl train`` refuse an
    #: unknown key alike before any work (tests/test_config_validation.py checks each against the
    #: algorithm's space). None: not declared (a plugin's own), checked when the algorithm is built.
    HYPERPARAMETERS: ClassVar[tuple[str, ...] | None] = None
    #: the settings a run may tune per member as well: ``population.hyperparameters.<name>:
    #: {low, high}`` adds one to the space (its default is the setting's value), and each member's
    #: value is then applied where the loss, the value estimator or the optimizer reads it
    #: (``StackedPopulation.tuned``). Left out of the space, a setting is one number for all.
    TUNABLE_SETTINGS: ClassVar[tuple[str, ...]] = ()
    #: the tunable settings that only start a trained quantity (PPO's initial_lr, which the KL
    #: schedule then adapts; SAC's initial_alpha, a trained log-alpha's start): drawn per member,
    #: inherited by an exploit with the trained state, never mutated
    START_SETTINGS: ClassVar[tuple[str, ...]] = ()

    horizon: int = 1  # env steps per member env per iteration (the training loop's rollout length)
    epochs: int = 4  # optimisation passes per iteration (PPO: over the batch; off-policy: gradient steps)
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    activation: Activation = "elu"
    gamma: float = 0.99
    max_grad_norm: float = 0.0  # 0 = no clipping (off-policy); otherwise per member
    normalize_observations: bool = True
    reward_scale: float = 1.0
    # the update's loss as batched matmuls over the stacked weights where the algorithm has that
    # path (PPO: objectives/fused_ppo.py; SAC: fused_sac.py; DDPG with double_q: fused_td3.py), the
    # same arithmetic and faster; false (or single-critic DDPG): TorchRL's loss under vmap, the reference
    fused_update: bool = True

    def __post_init__(self) -> None:
        _positive("horizon", self.horizon)
        _positive("epochs", self.epochs)
        _hidden("hidden", self.hidden)
        check_literals(self)  # activation, loss types, action_std: the values their Literal types allow
        _in_range("gamma", self.gamma, 0, 1, low_open=True)
        _non_negative("max_grad_norm", self.max_grad_norm)
        _positive("reward_scale", self.reward_scale)


@dataclass
class PPOSettings(AlgorithmSettings):
    """Non-mutated PPO settings (the paper's Table I defaults where it gives them)."""

    HYPERPARAMETERS: ClassVar[tuple[str, ...] | None] = ("kl_threshold", "entropy_coeff", "actor_variance")
    TUNABLE_SETTINGS: ClassVar[tuple[str, ...]] = (
        "clip_epsilon",
        "critic_coeff",
        "gamma",
        "gae_lambda",
        "max_grad_norm",
        "initial_lr",
    )
    START_SETTINGS: ClassVar[tuple[str, ...]] = ("initial_lr",)

    horizon: int = 32
    hidden: list[int] = field(default_factory=lambda: [256, 128, 64])
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    critic_coeff: float = 1.0
    loss_critic_type: LossType = "l2"
    minibatch_size: int = 256  # per member
    max_grad_norm: float = 1.0
    initial_lr: float = 5e-4
    lr_factor: float = 1.5
    min_lr: float = 1e-6
    max_lr: float = 1e-2
    normalize_advantage: bool = True
    # the Gaussian's variance: "fixed" (the paper's: the actor_variance hyperparameter, mutated by
    # PBT; the entropy coefficient then has no gradient and is not mutated) or "learned" (a
    # state-independent log-std initialised from actor_variance; entropy_coeff is mutated)
    action_std: ActionStd = "fixed"

    def __post_init__(self) -> None:
        super().__post_init__()
        _in_range("gae_lambda", self.gae_lambda, 0, 1)
        for name in ("minibatch_size", "clip_epsilon", "max_grad_norm"):
            _positive(name, getattr(self, name))
        _non_negative("critic_coeff", self.critic_coeff)
        for name in ("min_lr", "initial_lr", "max_lr", "lr_factor"):
            _finite(name, getattr(self, name))
        if not 0 < self.min_lr <= self.initial_lr <= self.max_lr:
            raise ValueError(
                f"initial_lr, min_lr, max_lr need 0 < min_lr <= initial_lr <= max_lr, got {self.min_lr}, {self.initial_lr}, {self.max_lr}"
            )
        if not self.lr_factor > 1:
            raise ValueError(f"lr_factor must be > 1, got {self.lr_factor}")


@dataclass
class OffPolicySettings(AlgorithmSettings):
    """Non-mutated settings shared by PBRL-SAC and PBRL-DDPG (the paper's Table II defaults)."""

    TUNABLE_SETTINGS: ClassVar[tuple[str, ...]] = ("gamma", "tau", "max_grad_norm")

    hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    batch_size: int = 4096  # per member, per gradient step
    buffer_size: int = 1_000_000  # transitions per member
    n_step: int = 3
    tau: float = 0.05
    warmup_steps: int = 32  # per-env steps of uniform random actions; updates start after them
    loss_function: LossType = "l2"
    final_obs_fraction: float = 0.02  # side ring for final observations of truncated steps (fraction of buffer_size)
    checkpoint_replay: bool = True  # save the replay contents in checkpoints (large: see docs/offpolicy.md)
    metrics_batch: int = 256  # samples per member for the q-value / entropy diagnostics

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("batch_size", "buffer_size", "n_step", "metrics_batch"):
            _positive(name, getattr(self, name))
        _in_range("tau", self.tau, 0, 1, low_open=True)
        _in_range("final_obs_fraction", self.final_obs_fraction, 0, 1, low_open=True)
        _non_negative("warmup_steps", self.warmup_steps)


@dataclass
class SACSettings(OffPolicySettings):
    HYPERPARAMETERS: ClassVar[tuple[str, ...] | None] = ("actor_lr", "critic_lr", "target_entropy")
    TUNABLE_SETTINGS: ClassVar[tuple[str, ...]] = ("gamma", "tau", "max_grad_norm", "alpha_lr", "initial_alpha")
    START_SETTINGS: ClassVar[tuple[str, ...]] = ("initial_alpha",)

    initial_alpha: float = 1.0
    alpha_lr: float = 0.005
    log_std_min: float = -5.0
    log_std_max: float = 5.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive("initial_alpha", self.initial_alpha)
        _positive("alpha_lr", self.alpha_lr)
        _finite("log_std_min", self.log_std_min)
        _finite("log_std_max", self.log_std_max)
        if not self.log_std_min < self.log_std_max:
            raise ValueError(f"log_std_min ({self.log_std_min}) must be < log_std_max ({self.log_std_max})")


@dataclass
class DDPGSettings(OffPolicySettings):
    HYPERPARAMETERS: ClassVar[tuple[str, ...] | None] = ("actor_lr", "critic_lr", "sigma_min", "sigma_max")

    double_q: bool = True  # two critics, min in the target (TD3Loss); false: one critic (DDPGLoss)
    target_policy_smoothing: bool = False  # TD3-style noise on the target action (needs double_q)
    policy_noise: float = 0.2
    noise_clip: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        _non_negative("policy_noise", self.policy_noise)
        _non_negative("noise_clip", self.noise_clip)
        if self.target_policy_smoothing and not self.double_q:
            raise ValueError("target_policy_smoothing needs double_q=true (TorchRL's DDPGLoss has no smoothing)")


def tunable_setting_error(settings: AlgorithmSettings, name: str, low, high, default, mutate=None) -> str | None:
    """Why ``population.hyperparameters.<name>`` cannot tune setting ``name`` of ``settings`` per
    member over ``[low, high]`` (None: it can). Each bound and the default must be values the
    setting itself accepts (its own ``__post_init__`` check); the default left out is the
    setting's value. Torch-free: the config layer asks before any work."""
    import dataclasses

    current = getattr(settings, name)
    if low is None or high is None:
        return f"a setting tuned per member needs low and high (its value now: {current})"
    if name in type(settings).START_SETTINGS and mutate:
        return (
            f"{name} only starts a trained value: it is drawn per member and inherited, never mutated "
            "(leave out mutate)"
        )
    if name == "max_grad_norm" and low <= 0:
        return f"low must be > 0 when max_grad_norm is tuned per member (0 would stop a member's updates), got {low}"
    default = current if default is None else default
    for label, value in (("low", low), ("high", high), ("default", default)):
        try:
            dataclasses.replace(settings, **{name: value})
        except (ValueError, TypeError) as err:
            return f"{label} {value}: {err}"
    if not low <= default <= high:
        return f"default ({default}; the setting's value when left out) must lie in [low, high] = [{low}, {high}]"
    return None

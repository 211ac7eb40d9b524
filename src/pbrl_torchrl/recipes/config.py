"""Typed run configuration: YAML recipes plus ``key.sub=value`` overrides, checked before any work.

Every section is a dataclass; loading walks the dataclasses, so an unknown key fails with the
closest valid name and a value of the wrong type or out of range fails naming the key and what is
allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml

from pbrl_torchrl.objectives.ppo import PPOSettings
from pbrl_torchrl.recipes.offpolicy_config import DDPGConfig, SACConfig


class ConfigError(ValueError):
    """A configuration key or value is invalid; the message names it and what is allowed."""


@dataclass
class EnvConfig:
    name: str = "gym:Pendulum-v1"
    envs_per_member: int = 8
    device: str = "cpu"
    kwargs: dict = field(default_factory=dict)


@dataclass
class HyperparameterRange:
    low: float
    high: float
    default: float
    scale: Literal["linear", "log"] = "linear"


@dataclass
class PopulationConfig:
    size: int = 4
    evolve: bool = True
    n_start: int = 10_000_000  # per-member env steps (paper: 1e7; Franka nut pick 2e5)
    n_evo: int = 2_000_000  # per-member env steps (paper: 2e6; Franka nut pick 1e5)
    quantile: float = 0.25
    mutation: Literal["perturb", "resample", "dexpbt"] = "perturb"
    clamp: bool = True
    perturb_low: float = 0.8
    perturb_high: float = 1.2
    perturb_discrete: bool = False
    dexpbt_prob: float = 0.5
    dexpbt_mu_min: float = 1.1
    dexpbt_mu_max: float = 1.5
    init: Literal["sample", "default"] = "sample"  # initial hyperparameters: prior draw or defaults
    hyperparameters: dict[str, HyperparameterRange] = field(default_factory=dict)  # overrides of the space


@dataclass
class PPOConfig(PPOSettings):
    """The ``ppo:`` section: every :class:`PPOSettings` field, plus the rollout horizon the loop uses."""

    horizon: int = 32


@dataclass
class TrainConfig:
    total_env_steps: int = 100_000  # per member
    run_dir: str = "runs"
    log_flush_every: int = 25  # iterations buffered per Rerun write (fewer, larger chunks)
    checkpoint_every: int = 50  # iterations; 0 = only at the end
    keep_checkpoints: int = 3  # newest checkpoints kept in <run>/checkpoints
    progress: bool = True
    threads: int = 0  # torch intra-op threads; 0 = leave torch's default
    # Rerun view of the best member's rollout in the run's own .rrd (batched-engine tasks only;
    # each view re-logs the robot's geometry: about 8 MB for the Go1, 10 MB for the Franka scene)
    rollout_view: bool = True  # one view at the end of the run; false turns every view off
    view_every: int = 0  # also every this many iterations; 0 = only at the end
    view_steps: int = 0  # steps per view; 0 = one full episode


@dataclass
class RunConfig:
    name: str = "run"
    seed: int = 0
    algorithm: Literal["ppo", "sac", "ddpg"] = "ppo"
    env: EnvConfig = field(default_factory=EnvConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def validate(self) -> "RunConfig":
        """Range checks that types alone cannot express; raises :class:`ConfigError`."""
        from pbrl_torchrl.envs.registry import check_env_name

        try:
            check_env_name(self.env.name)
        except ValueError as err:
            raise ConfigError(f"env.name: {err}") from None
        _positive(self, "env.envs_per_member", self.env.envs_per_member)
        _positive(self, "population.size", self.population.size)
        if self.population.n_start < 0:
            raise ConfigError(f"population.n_start must be >= 0 (per-member env steps), got {self.population.n_start}")
        _positive(self, "population.n_evo", self.population.n_evo)
        if not 0 < self.population.quantile <= 0.5:
            raise ConfigError(f"population.quantile must be in (0, 0.5], got {self.population.quantile}")
        if not 0 < self.population.perturb_low < self.population.perturb_high:
            raise ConfigError(
                f"population.perturb_low/perturb_high need 0 < low < high, got {self.population.perturb_low}, {self.population.perturb_high}"
            )
        if not 0 <= self.population.dexpbt_prob <= 1:
            raise ConfigError(f"population.dexpbt_prob must be in [0, 1], got {self.population.dexpbt_prob}")
        if not 1 <= self.population.dexpbt_mu_min < self.population.dexpbt_mu_max:
            raise ConfigError("population.dexpbt_mu_min/dexpbt_mu_max need 1 <= mu_min < mu_max")
        for key, r in self.population.hyperparameters.items():
            if not r.low < r.high:
                raise ConfigError(f"population.hyperparameters.{key}: low ({r.low}) must be < high ({r.high})")
            if r.scale == "log" and r.low <= 0:
                raise ConfigError(f"population.hyperparameters.{key}: log scale needs low > 0, got {r.low}")
        if self.algorithm == "ppo":
            self._validate_ppo()
        else:
            self._validate_offpolicy(self.algorithm, getattr(self, self.algorithm))
        _positive(self, "train.total_env_steps", self.train.total_env_steps)
        if self.train.checkpoint_every < 0:
            raise ConfigError(f"train.checkpoint_every must be >= 0, got {self.train.checkpoint_every}")
        _positive(self, "train.log_flush_every", self.train.log_flush_every)
        _positive(self, "train.keep_checkpoints", self.train.keep_checkpoints)
        for key in ("view_every", "view_steps"):
            if getattr(self.train, key) < 0:
                raise ConfigError(f"train.{key} must be >= 0, got {getattr(self.train, key)}")
        return self

    @property
    def horizon(self) -> int:
        """Env steps per member env per iteration, for the configured algorithm."""
        return getattr(self, self.algorithm).horizon

    def _validate_offpolicy(self, name: str, c: SACConfig | DDPGConfig) -> None:
        for key in ("horizon", "batch_size", "buffer_size", "epochs", "n_step"):
            _positive(self, f"{name}.{key}", getattr(c, key))
        if not c.hidden or any(h < 1 for h in c.hidden):
            raise ConfigError(f"{name}.hidden must be a non-empty list of positive layer widths, got {c.hidden}")
        if not 0 < c.tau <= 1:
            raise ConfigError(f"{name}.tau must be in (0, 1], got {c.tau}")
        if not 0 < c.gamma <= 1:
            raise ConfigError(f"{name}.gamma must be in (0, 1], got {c.gamma}")
        if c.warmup_steps < 0 or c.max_grad_norm < 0:
            raise ConfigError(f"{name}.warmup_steps and {name}.max_grad_norm must be >= 0")
        if c.activation not in ("elu", "relu", "tanh"):
            raise ConfigError(f"{name}.activation must be one of 'elu', 'relu', 'tanh'; got {c.activation!r}")

    def _validate_ppo(self) -> None:
        p = self.ppo
        for name in ("horizon", "epochs", "minibatch_size"):
            _positive(self, f"ppo.{name}", getattr(p, name))
        if not p.hidden or any(h < 1 for h in p.hidden):
            raise ConfigError(f"ppo.hidden must be a non-empty list of positive layer widths, got {p.hidden}")
        frames = self.env.envs_per_member * p.horizon
        if p.minibatch_size > frames:
            raise ConfigError(
                f"ppo.minibatch_size ({p.minibatch_size}) exceeds the frames per member per iteration "
                f"(env.envs_per_member * ppo.horizon = {frames})"
            )
        if frames % p.minibatch_size:
            raise ConfigError(
                f"ppo.minibatch_size ({p.minibatch_size}) must divide env.envs_per_member * ppo.horizon ({frames})"
            )
        if not 0 < p.gamma <= 1 or not 0 <= p.gae_lambda <= 1:
            raise ConfigError(f"ppo.gamma must be in (0, 1] and ppo.gae_lambda in [0, 1], got {p.gamma}, {p.gae_lambda}")
        if not 0 < p.min_lr <= p.initial_lr <= p.max_lr:
            raise ConfigError(f"ppo learning rates need 0 < min_lr <= initial_lr <= max_lr, got {p.min_lr}, {p.initial_lr}, {p.max_lr}")
        if p.lr_factor <= 1:
            raise ConfigError(f"ppo.lr_factor must be > 1, got {p.lr_factor}")
        for name in ("clip_epsilon", "max_grad_norm", "reward_scale"):
            _positive(self, f"ppo.{name}", getattr(p, name))


def _positive(cfg: RunConfig, key: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{key} must be > 0, got {value!r}")


# -- building dataclasses from plain data --------------------------------------------------------
def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (list, dict):
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping of {tp.__name__} fields, got {value!r}")
        return _build(tp, value, key)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{key} must be {_type_name(tp)}; got {value!r}")
        return value
    if origin is list:
        (item,) = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list of {_type_name(item)}, got {value!r}")
        return [_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        args = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a mapping, got {value!r}")
        if not args:
            return dict(value)
        return {str(k): _coerce(v, args[1], f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    return value


def _build(cls: type, data: dict, prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {(prefix + '.' if prefix else '') + close[0]!r}?" if close else ""
            raise ConfigError(f"unknown config key {full!r}{hint} Valid keys here: {', '.join(names)}")
        kwargs[key] = _coerce(value, hints[key], full)
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ConfigError(f"{prefix or 'config'}: {err}") from None


def _set_dotted(data: dict, dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {dotted!r}: {k!r} is not a section")
    node[keys[-1]] = value


def parse_overrides(overrides: list[str]) -> list[tuple[str, Any]]:
    """``["ppo.epochs=8", "env.name=gym:Hopper-v5"]`` -> ``[("ppo.epochs", 8), ...]`` (YAML-typed values)."""
    parsed = []
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key.sub=value")
        key, raw = item.split("=", 1)
        parsed.append((key.strip(), yaml.safe_load(raw) if raw.strip() else ""))
    return parsed


def config_from_dict(data: dict) -> RunConfig:
    return _build(RunConfig, data).validate()


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """Reads a recipe YAML (or the defaults when ``path`` is None) and applies overrides."""
    data: dict = {}
    if path is not None:
        path = Path(path)
        if not path.exists():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        loaded = yaml.safe_load(path.read_text()) or {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"config file {str(path)!r} must hold a mapping at top level")
        data = loaded
    for key, value in parse_overrides(overrides or []):
        _set_dotted(data, key, value)
    return config_from_dict(data)


def config_to_dict(cfg: RunConfig) -> dict:
    return dataclasses.asdict(cfg)


def dump_config(cfg: RunConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))

"""Typed run configuration: YAML recipes plus ``key.sub=value`` overrides, checked before any work.

Every section is a dataclass; loading walks the dataclasses, so an unknown key fails with the
closest valid name and a value of the wrong type or out of range fails naming the key and what is
allowed. The algorithm sections *are* the algorithms' settings dataclasses
(:mod:`pbrl_torchrl.objectives.settings`) plus the rollout horizon, so each field is declared and
checked in one place. Nothing here imports torch or TorchRL: a recipe is checked in well under a
second, before the framework imports.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional, get_args, get_origin

import yaml

from pbrl_torchrl.envs.registry import is_engine_task
from pbrl_torchrl.errors import ConfigError, PbrlError  # ConfigError lives in errors.py: plugins.py raises it too
from pbrl_torchrl.objectives.settings import AlgorithmSettings, DDPGSettings, OffPolicySettings, PPOSettings, SACSettings
from pbrl_torchrl.registry import ALGORITHMS, LOGGERS, MUTATIONS


#: a run name is one path component: it names ``<train.run_dir>/<name>`` and nothing else
RUN_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+=-]{0,127}$")
#: devices a config may name (the availability of CUDA is checked when the run starts)
DEVICE_RE = re.compile(r"^(cpu|cuda|cuda:\d+|mps)$")
MAX_SEED = 2**31 - 1  # numpy's seed range is [0, 2**32); members and envs add offsets to the seed


@dataclass
class EnvConfig:
    name: str = "gym:Pendulum-v1"
    envs_per_member: int = 8
    device: str = "cpu"
    kwargs: dict = field(default_factory=dict)
    seed: Optional[int] = None  # seeds the envs; null: the run's seed (weights and envs from one seed)
    # physics backend of the batched-engine tasks: CPU mujoco.batch, or MuJoCo Warp on env.device
    # (docs/engine.md); not named "backend", which is dist.backend's
    physics: Literal["mjbatch", "warp"] = "mjbatch"


@dataclass
class HyperparameterRange:
    low: float
    high: float
    default: float
    scale: Literal["linear", "log"] = "linear"
    mutate: Optional[bool] = None  # None: as the algorithm declares (false: drawn once, inherited, never mutated)


@dataclass
class FitnessConfig:
    # what ranks members: the mean return of their recent episodes (population/fitness.py)
    window: Literal["episodes", "env_steps", "evolution"] = "episodes"  # the last K episodes, the last W env steps, or since the last evolution
    last: int = 100  # K episodes (rl_games' games_to_track, DexPBT's rolling mean) or W env steps per member
    # evaluation (default): at each evolution every member plays `episodes` deterministic episodes
    # (the same seeds for all, new ones each evolution) and those rank; training: the window over
    # training episodes, the paper's choice (played with exploration noise, so ranking on them
    # favours the least noisy member; docs/results.md)
    source: Literal["training", "evaluation"] = "evaluation"
    episodes: int = 4  # deterministic episodes per member per evolution (source: evaluation)


@dataclass
class PopulationConfig:
    size: int = 4
    evolve: bool = True
    # per-member env steps; a value below 1 is a fraction of train.total_env_steps (n_start: 0.2)
    n_start: float = 10_000_000  # paper: 1e7; Franka nut pick 2e5
    n_evo: float = 2_000_000  # paper: 2e6; Franka nut pick 1e5
    fitness: FitnessConfig = field(default_factory=FitnessConfig)
    quantile: float = 0.25
    mutation: str = "perturb"  # a registered mutation scheme: perturb, resample, dexpbt or your own
    clamp: bool = True
    perturb_low: float = 0.8
    perturb_high: float = 1.2
    perturb_discrete: bool = False
    dexpbt_prob: float = 0.5
    dexpbt_mu_min: float = 1.1
    dexpbt_mu_max: float = 1.5
    # initial hyperparameters: auto = prior draws when evolving, the defaults for a baseline (the
    # paper's); sample = prior draws either way (with evolve=false: random search without PBT)
    init: Literal["auto", "sample", "default"] = "auto"
    hyperparameters: dict[str, HyperparameterRange] = field(default_factory=dict)  # overrides of the space


# The algorithm sections are the algorithms' settings (one declaration per field; the names below
# are what recipes and plugins have called them).
PPOConfig, SACConfig, DDPGConfig = PPOSettings, SACSettings, DDPGSettings


@dataclass
class TrainConfig:
    total_env_steps: int = 100_000  # per member
    run_dir: str = "runs"
    log_flush_every: int = 25  # iterations buffered per Rerun write (fewer, larger chunks)
    checkpoint_every: int = 50  # iterations; 0 = only at the end
    keep_checkpoints: int = 3  # newest checkpoints kept in <run>/checkpoints
    progress: bool = True
    # torch intra-op threads; 0 = auto: 1 per process (small networks: a second thread only
    # spin-waits on a loaded 2-core machine, see docs/benchmarks.md "Threads")
    threads: int = 0
    # Rerun view of the best member's rollout in the run's own .rrd (batched-engine tasks only;
    # each view re-logs the robot's geometry: about 8 MB for the Go1, 10 MB for the Franka scene)
    rollout_view: bool = True  # one view at the end of the run; false turns every view off
    view_every: int = 0  # also every this many iterations; 0 = only at the end
    view_steps: int = 0  # steps per view; 0 = one full episode
    logger: str = "rerun"  # a registered run logger: rerun (.rrd, the viewer, rollout views) or csv


@dataclass
class DistConfig:
    # populations over processes (docs/distributed.md). torchrun sets the number of ranks; this
    # section only chooses how they talk, and dist.nproc launches local ranks without torchrun
    nproc: int = 1  # `pbrl train RECIPE dist.nproc=R`: R local ranks through torchrun's launcher
    backend: Literal["auto", "gloo", "nccl"] = "auto"  # auto: nccl when env.device is cuda, else gloo
    timeout_s: float = 300.0  # a collective waiting longer (a dead or hung rank) fails the run with a message
    max_restarts: int = 0  # with dist.nproc: restart every rank from the last complete checkpoint this often


@dataclass
class RunConfig:
    name: str = "run"
    seed: int = 0
    algorithm: str = "ppo"  # a registered algorithm: ppo, sac, ddpg or your own (see plugins)
    env: EnvConfig = field(default_factory=EnvConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    dist: DistConfig = field(default_factory=DistConfig)
    # modules (dotted names, or .py files relative to the recipe) imported before the rest of the
    # recipe is read, so their @register_algorithm / @register_mutation / @register_env run first;
    # which files may be imported: recipes/plugins.py (docs/security.md)
    plugins: list[str] = field(default_factory=list)
    # sections of registered algorithms that are not built in (``td3:`` for ``algorithm: td3``);
    # in YAML they sit at the top level like ``ppo:``
    plugin_sections: dict = field(default_factory=dict)

    @property
    def env_seed(self) -> int:
        """The seed of the run's envs: ``env.seed``, else the run's ``seed``."""
        return self.seed if self.env.seed is None else self.env.seed

    def validate(self) -> "RunConfig":
        """Checks across keys that the sections cannot make alone; raises :class:`ConfigError`.

        The env name is checked last: it may import the task registry (torch, MuJoCo)."""
        if not RUN_NAME_RE.match(self.name) or ".." in self.name:
            raise ConfigError(
                f"name {self.name!r} must be one path component: 1-128 of letters, digits and . _ + = -, "
                "starting with a letter or digit (it names the folder <train.run_dir>/<name>)"
            )
        for key, registry, value in (("algorithm", ALGORITHMS, self.algorithm), ("population.mutation", MUTATIONS, self.population.mutation),
                                     ("train.logger", LOGGERS, self.train.logger)):
            if value not in registry:
                raise ConfigError(f"{key} must be one of {', '.join(repr(n) for n in registry.names())}; got {value!r}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"seed must be in [0, {MAX_SEED}], got {self.seed}")
        if self.env.seed is not None and not 0 <= self.env.seed <= MAX_SEED:
            raise ConfigError(f"env.seed must be null or in [0, {MAX_SEED}], got {self.env.seed}")
        if not DEVICE_RE.match(self.env.device):
            raise ConfigError(f"env.device must be 'cpu', 'cuda', 'cuda:<index>' or 'mps'; got {self.env.device!r}")
        _positive("env.envs_per_member", self.env.envs_per_member)
        if self.env.physics == "warp" and (self.env.device == "mps" or not is_engine_task(self.env.name)):
            raise ConfigError(f"env.physics='warp' runs the batched-engine tasks on env.device 'cpu' or 'cuda[:i]'; "
                              f"got env.name={self.env.name!r}, env.device={self.env.device!r} (use env.physics=mjbatch)")
        pop = self.population
        _positive("population.size", pop.size)
        if pop.n_start < 0:
            raise ConfigError(f"population.n_start must be >= 0 (per-member env steps), got {pop.n_start}")
        _positive("population.n_evo", pop.n_evo)
        total = self.train.total_env_steps
        for key in ("n_start", "n_evo"):  # fractions of the budget become step counts, once
            value = getattr(pop, key)
            if 0 < value < 1:
                value = value * total
            elif value != int(value):
                raise ConfigError(f"population.{key} must be a whole number of env steps or a fraction in (0, 1) "
                                  f"of train.total_env_steps, got {value!r}")
            setattr(pop, key, max(int(value), 1) if key == "n_evo" else int(value))
        _positive("population.fitness.last", pop.fitness.last)
        _positive("population.fitness.episodes", pop.fitness.episodes)
        if not 0 < pop.quantile <= 0.5:
            raise ConfigError(f"population.quantile must be in (0, 0.5], got {pop.quantile}")
        if not 0 < pop.perturb_low < pop.perturb_high:
            raise ConfigError(f"population.perturb_low/perturb_high need 0 < low < high, got {pop.perturb_low}, {pop.perturb_high}")
        if not 0 <= pop.dexpbt_prob <= 1:
            raise ConfigError(f"population.dexpbt_prob must be in [0, 1], got {pop.dexpbt_prob}")
        if not 1 <= pop.dexpbt_mu_min < pop.dexpbt_mu_max:
            raise ConfigError("population.dexpbt_mu_min/dexpbt_mu_max need 1 <= mu_min < mu_max, "
                              f"got {pop.dexpbt_mu_min}, {pop.dexpbt_mu_max}")
        for key, r in pop.hyperparameters.items():
            if not r.low < r.high:
                raise ConfigError(f"population.hyperparameters.{key}: low ({r.low}) must be < high ({r.high})")
            if not r.low <= r.default <= r.high:
                raise ConfigError(f"population.hyperparameters.{key}: default ({r.default}) must lie in [low, high] = [{r.low}, {r.high}]")
            if r.scale == "log" and r.low <= 0:
                raise ConfigError(f"population.hyperparameters.{key}: log scale needs low > 0, got {r.low}")
        self._validate_algorithm()
        t = self.train
        _positive("train.total_env_steps", t.total_env_steps)
        if not t.run_dir:
            raise ConfigError("train.run_dir must be a folder path, got an empty string")
        for key in ("checkpoint_every", "threads", "view_every", "view_steps"):
            if getattr(t, key) < 0:
                raise ConfigError(f"train.{key} must be >= 0, got {getattr(t, key)}")
        _positive("train.log_flush_every", t.log_flush_every)
        _positive("dist.nproc", self.dist.nproc)
        _positive("dist.timeout_s", self.dist.timeout_s)
        if self.dist.max_restarts < 0:
            raise ConfigError(f"dist.max_restarts must be >= 0, got {self.dist.max_restarts}")
        if self.dist.nproc > pop.size:
            raise ConfigError(f"dist.nproc ({self.dist.nproc}) must be <= population.size ({pop.size}): every rank holds at least one member")
        _positive("train.keep_checkpoints", t.keep_checkpoints)
        from pbrl_torchrl.envs.registry import check_env_name

        try:
            check_env_name(self.env.name)
        except ValueError as err:
            raise ConfigError(f"env.name: {err}") from None
        return self

    def __getattr__(self, name: str) -> Any:
        """``cfg.td3`` for the section of a registered plugin algorithm, like ``cfg.ppo``."""
        sections = self.__dict__.get("plugin_sections", {})
        if name in sections:
            return sections[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def horizon(self) -> int:
        """Env steps per member env per iteration, for the configured algorithm."""
        return self.algorithm_settings.horizon

    @property
    def algorithm_settings(self) -> Any:
        """The configured algorithm's section (its settings dataclass)."""
        if self.algorithm in BUILTIN_SECTIONS:
            return getattr(self, self.algorithm)
        if self.algorithm not in self.plugin_sections:  # no section in the recipe: the config class's defaults
            self.plugin_sections[self.algorithm] = ALGORITHMS.meta(self.algorithm, "config")()
        return self.plugin_sections[self.algorithm]

    def _validate_algorithm(self) -> None:
        k = self.env.envs_per_member
        c = self.algorithm_settings
        if not isinstance(c, AlgorithmSettings):
            raise ConfigError(f"{self.algorithm}: its config class {type(c).__name__} must subclass AlgorithmSettings "
                              "(pbrl_torchrl.objectives.settings), which gives the loop its horizon")
        if isinstance(c, PPOSettings):
            p = c
            frames = k * p.horizon
            if p.minibatch_size > frames:
                raise ConfigError(
                    f"ppo.minibatch_size ({p.minibatch_size}) exceeds the frames per member per iteration "
                    f"(env.envs_per_member * ppo.horizon = {frames})"
                )
            if frames % p.minibatch_size:
                raise ConfigError(
                    f"ppo.minibatch_size ({p.minibatch_size}) must divide env.envs_per_member * ppo.horizon ({frames})"
                )
            return
        if isinstance(c, OffPolicySettings) and c.buffer_size < k * (c.n_step + 1):
            raise ConfigError(
                f"{self.algorithm}.buffer_size ({c.buffer_size}) must hold at least n_step + 1 = {c.n_step + 1} "
                f"env steps of env.envs_per_member = {k} envs"
            )

    def notes(self) -> list[str]:
        """Warnings about a valid config that will not do what it seems to (printed at start)."""
        pop, total = self.population, self.train.total_env_steps
        if not pop.evolve:
            return []
        if pop.size == 1:
            return ["population.size=1 cannot evolve (PBT needs at least 2 members): this run trains one member "
                    "without PBT; set population.size >= 2, or population.evolve=false to silence this"]
        if pop.n_start >= total:
            return [f"population.n_start {pop.n_start} >= train.total_env_steps {total}: no evolution will happen"]
        evolutions = total // pop.n_evo - pop.n_start // pop.n_evo
        if evolutions < 2:
            return [f"population.n_start {pop.n_start}, n_evo {pop.n_evo} and train.total_env_steps {total} "
                    f"leave room for about {evolutions} evolution(s): PBT needs several to act"]
        return []


#: algorithms whose section is a RunConfig field; other registered algorithms use plugin_sections
BUILTIN_SECTIONS = ("ppo", "sac", "ddpg")


def _positive(key: str, value: float) -> None:
    if not value > 0:
        raise ConfigError(f"{key} must be > 0, got {value!r}")


# -- building dataclasses from plain data --------------------------------------------------------
def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is typing.Union:
        return " or ".join("null" if a is type(None) else _type_name(a) for a in get_args(tp))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (list, dict):
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


_NUMBER_RE = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def _number(value: Any, key: str, kind: str) -> float | int:
    """A YAML number, or a string YAML 1.1 left unparsed (``1e5``, ``3e-4``), as int or float."""
    if isinstance(value, bool):
        raise ConfigError(f"{key} must be {kind}, got {value!r}")
    if isinstance(value, str) and _NUMBER_RE.match(value.strip()):
        text = value.strip()
        value = int(text) if re.fullmatch(r"[+-]?\d+", text) else float(text)
    if not isinstance(value, (int, float)):
        raise ConfigError(f"{key} must be {kind}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number, got {value!r}")
    return value


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = get_origin(tp)
    if origin is typing.Union:  # Optional[X]
        inner = [a for a in get_args(tp) if a is not type(None)]
        return None if value is None else _coerce(value, inner[0], key)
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
    if origin is dict or tp is dict:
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
        number = _number(value, key, "an integer")
        if isinstance(number, float) and not number.is_integer():
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return int(number)
    if tp is float:
        return float(_number(value, key, "a number"))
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
        if cls is RunConfig and key not in names and isinstance(key, str) and key in ALGORITHMS \
                and ALGORITHMS.get(key).meta.get("config") is not None:  # a plugin algorithm's section
            kwargs.setdefault("plugin_sections", {})[key] = _coerce(value, ALGORITHMS.meta(key, "config"), key)
            continue
        if key == "plugin_sections":
            raise ConfigError("plugin_sections is filled from the registered algorithms' sections; write `<algorithm>:` instead")
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f"; did you mean {(prefix + '.' if prefix else '') + close[0]!r}?" if close else ""
            raise ConfigError(f"unknown config key {full!r}{hint} Valid keys here: {', '.join(names)}")
        kwargs[key] = _coerce(value, hints[key], full)
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ConfigError(f"{prefix or 'config'}: {err}") from None
    except ValueError as err:  # a settings dataclass's own check: "<field> must be ..."
        raise ConfigError(f"{prefix + '.' if prefix else ''}{err}") from None


def _set_dotted(data: dict, dotted: str, value: Any) -> None:
    keys = dotted.split(".")
    if not all(keys):
        raise ConfigError(f"override key {dotted!r} must look like section.key (no empty parts)")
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
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as err:
            raise ConfigError(f"override {item!r}: the value is not valid YAML ({_yaml_problem(err)})") from None
        parsed.append((key.strip(), value))
    return parsed


def _yaml_problem(err: yaml.YAMLError) -> str:
    mark = getattr(err, "problem_mark", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return where + str(getattr(err, "problem", None) or err).strip().splitlines()[0]


def read_yaml_mapping(path: str | Path, what: str = "config file") -> dict:
    """A YAML file that must hold a non-empty mapping; every failure is a :class:`ConfigError` naming the file."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{what} {str(path)!r} does not exist")
    if path.is_dir():
        raise ConfigError(f"{what} {str(path)!r} is a directory; pass a YAML file (e.g. configs/ppo/pendulum.yaml)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {str(path)!r} is not UTF-8 text (a binary file?)") from None
    except OSError as err:
        raise ConfigError(f"{what} {str(path)!r} cannot be read: {err.strerror or err}") from None
    try:
        loaded = yaml.safe_load(text)  # safe_load: tags such as !!python/object are refused, never run
    except yaml.YAMLError as err:
        raise ConfigError(f"{what} {str(path)!r} is not valid YAML: {_yaml_problem(err)}") from None
    if loaded is None:
        raise ConfigError(f"{what} {str(path)!r} is empty; a recipe needs at least one section (see configs/)")
    if not isinstance(loaded, dict):
        raise ConfigError(f"{what} {str(path)!r} must hold a mapping at top level, got {type(loaded).__name__}")
    return loaded


def import_plugins(plugins: Any, base: Path | None = None) -> list[str]:
    """Imports each plugin: a dotted module name, or a ``.py`` file (relative to ``base``), if
    :mod:`pbrl_torchrl.recipes.plugins` allows it (else :class:`ConfigError`), announcing each
    on stderr. Returns them with files resolved (a run's saved config then finds them from anywhere)."""
    from pbrl_torchrl.recipes.plugins import import_plugins as _import_plugins

    return _import_plugins(plugins, base)


def config_from_dict(data: dict, base: Path | None = None) -> RunConfig:
    """A validated :class:`RunConfig` from plain data (a recipe's YAML, a checkpoint's config)."""
    if "plugins" in data:
        data = {**data, "plugins": import_plugins(data["plugins"], base)}
    return _build(RunConfig, data).validate()


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """Reads a recipe YAML (or the defaults when ``path`` is None) and applies overrides."""
    data: dict = read_yaml_mapping(path) if path is not None else {}
    for key, value in parse_overrides(overrides or []):
        _set_dotted(data, key, value)
    return config_from_dict(data, Path(path).parent if path is not None else None)


def config_to_dict(cfg: RunConfig) -> dict:
    """Plain data of ``cfg`` in recipe layout (plugin sections at the top level, like ``ppo:``)."""
    data = dataclasses.asdict(cfg)
    data.update(data.pop("plugin_sections"))
    return data


def dump_config(cfg: RunConfig, path: str | Path) -> None:
    from pbrl_torchrl.atomic import write_text_atomic

    write_text_atomic(Path(path), yaml.safe_dump(config_to_dict(cfg), sort_keys=False))

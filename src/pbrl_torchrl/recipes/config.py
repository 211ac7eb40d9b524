"""Typed run configuration: YAML recipes plus ``key.sub=value`` overrides, checked before any work.

Every section is a dataclass that checks its own values in ``__post_init__`` (and again in
:meth:`RunConfig.validate`, for a config changed after it was built); the loader
(:mod:`pbrl_torchrl.recipes.yaml_loader`) walks the dataclasses, so an unknown key fails with the
closest valid name and a value of the wrong type or out of range fails naming the key and what is
allowed. :meth:`RunConfig.validate` adds the checks across sections; :meth:`RunConfig.resolved`
turns the derived values (a fractional ``population.n_start``) into what the run uses, once, where
a config is loaded. The algorithm sections *are* the algorithms' settings dataclasses
(:mod:`pbrl_torchrl.objectives.settings`) plus the rollout horizon, so each field is declared and
checked in one place. Nothing here imports torch or TorchRL: a recipe is checked in well under a
second, before the framework imports.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from pbrl_torchrl.checks import check_literals, non_negative, positive, subpopulation_frequencies
from pbrl_torchrl.envs.registry import is_engine_task
from pbrl_torchrl.errors import ConfigError  # ConfigError lives in errors.py: plugins.py raises it too
from pbrl_torchrl.objectives.settings import (
    AlgorithmSettings,
    DDPGSettings,
    OffPolicySettings,
    PPOSettings,
    SACSettings,
    tunable_setting_error,
)

# the loader's public names stay importable from here, as before
from pbrl_torchrl.recipes.yaml_loader import build, coerce, parse_overrides, read_yaml_mapping, set_dotted
from pbrl_torchrl.registry import ALGORITHMS, LOGGERS, MUTATIONS

#: a run name is one path component: it names ``<train.run_dir>/<name>`` and nothing else
RUN_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+=-]{0,127}$")
#: devices a config may name (the availability of CUDA is checked when the run starts)
DEVICE_RE = re.compile(r"^(cpu|cuda|cuda:\d+|mps)$")
MAX_SEED = 2**31 - 1  # numpy's seed range is [0, 2**32); members and envs add offsets to the seed
#: make_env arguments the run sets itself (env.envs_per_member, env.seed): env.kwargs may not name them
RESERVED_ENV_KWARGS = ("num_envs", "seed")


class _Section:
    """A config section checks its own values: :meth:`check` raises ``ValueError("<field> ...")``
    (the loader and :meth:`RunConfig.validate` prefix the section's key), at construction and
    whenever the whole config is validated."""

    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        check_literals(self)


def _nested(prefix: str, check) -> None:
    """Runs a nested section's check, naming the field it sits in (``fitness.last must be > 0``)."""
    try:
        check()
    except ValueError as err:
        raise ValueError(f"{prefix}.{err}") from None


def _section_error(key: str, section: _Section) -> None:
    try:
        section.check()
    except ValueError as err:
        raise ConfigError(f"{key}.{err}") from None


@dataclass
class EnvConfig(_Section):
    name: str = "gym:Pendulum-v1"
    envs_per_member: int = 8
    device: str = "cpu"
    kwargs: dict = field(default_factory=dict)
    seed: int | None = None  # seeds the envs; null: the run's seed (weights and envs from one seed)
    # physics backend of the batched-engine tasks: CPU mujoco.batch, or MuJoCo Warp on env.device
    # (docs/engine.md); not named "backend", which is dist.backend's
    physics: Literal["mjbatch", "warp"] = "mjbatch"

    def check(self) -> None:
        super().check()
        positive("envs_per_member", self.envs_per_member)
        if not isinstance(self.device, str) or not DEVICE_RE.match(self.device):
            raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:<index>' or 'mps'; got {self.device!r}")
        if self.seed is not None and not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed must be null or in [0, {MAX_SEED}], got {self.seed}")
        if not isinstance(self.kwargs, dict):
            raise ValueError(f"kwargs must be a mapping of make_env options, got {self.kwargs!r}")
        for key in self.kwargs:
            if not isinstance(key, str):
                raise ValueError(f"kwargs keys must be option names (strings such as action_mode), got {key!r}")
            if key in RESERVED_ENV_KWARGS:
                raise ValueError(
                    f"kwargs may not set {key!r}: the run sets it "
                    f"({'env.envs_per_member' if key == 'num_envs' else 'env.seed'})"
                )
        if self.physics == "warp" and (self.device == "mps" or not is_engine_task(self.name)):
            raise ValueError(
                f"physics='warp' runs the batched-engine tasks on env.device 'cpu' or 'cuda[:i]'; "
                f"got env.name={self.name!r}, env.device={self.device!r} (use env.physics=mjbatch)"
            )


@dataclass
class HyperparameterRange(_Section):
    # an override of one key of the algorithm's space; a field left out (None) keeps the
    # algorithm's value, so population.hyperparameters.kl_threshold.low=0.001 changes the low bound only
    low: float | None = None
    high: float | None = None
    default: float | None = None
    scale: Literal["linear", "log"] | None = None
    mutate: bool | None = None  # None: as the algorithm declares (false: drawn once, inherited, never mutated)


def check_hyperparameter_names(overrides, names, tunable_settings=(), settings=None) -> None:
    """Refuses ``population.hyperparameters`` keys outside the algorithm's space ``names`` and
    the settings it can tune per member, in one line (the config's check and the algorithm's build
    say the same); a tuned setting must give its range (:func:`~pbrl_torchrl.objectives.settings.
    tunable_setting_error`)."""
    unknown = sorted(set(overrides) - set(names) - set(tunable_settings))
    if unknown:
        tunable = f", and tunes the settings {list(tunable_settings)} given low and high" if tunable_settings else ""
        raise ConfigError(
            f"population.hyperparameters: unknown key(s) {unknown}; this algorithm's space has {list(names)}{tunable}"
        )
    if settings is None:
        return
    for name in overrides:
        if name in names:
            continue
        r = overrides[name]
        problem = tunable_setting_error(settings, name, r.low, r.high, r.default, r.mutate)
        if problem:
            raise ConfigError(f"population.hyperparameters.{name}: {problem}")


@dataclass
class FitnessConfig(_Section):
    # what ranks members: the mean return of their recent episodes (population/fitness.py)
    window: Literal["episodes", "env_steps", "evolution"] = (
        "episodes"  # the last K episodes, the last W env steps, or since the last evolution
    )
    last: int = 100  # K episodes (rl_games' games_to_track, DexPBT's rolling mean) or W env steps per member
    # evaluation (default): at each evolution every member plays `episodes` deterministic episodes
    # (the same seeds for all, new ones each evolution) and those rank; training: the window over
    # training episodes, the paper's choice (played with exploration noise, so ranking on them
    # favours the least noisy member; docs/results.md)
    source: Literal["training", "evaluation"] = "evaluation"
    episodes: int = 4  # deterministic episodes per member per evolution (source: evaluation)
    # a replaced member's window: inherit its parent's episodes (they age out one by one), or start
    # empty (its fitness is its parent's until its own first episode)
    child_window: Literal["inherit", "empty"] = "inherit"

    def check(self) -> None:
        super().check()
        positive("last", self.last)
        positive("episodes", self.episodes)


@dataclass
class SubpopulationsConfig(_Section):
    # MF-PBT (docs/pbt.md, "Sub-populations"): one entry per sub-population, each evolving every
    # f x population.n_evo; population.size splits into len(frequencies) equal contiguous
    # sub-populations of >= 2 members. [] (the default): one population evolving every n_evo.
    # Suggested: [1, 3, 6, 12] (the paper's [1, 10, 25, 50] rounds of 1e6 steps, compressed so that
    # the slowest still evolves a few times in this package's runs)
    frequencies: list[int] = field(default_factory=list)  # checked by PopulationConfig, which knows the size


@dataclass
class PopulationConfig(_Section):
    size: int = 4
    evolve: bool = True
    # per-member env steps; a value below 1 is a fraction of train.total_env_steps (n_start: 0.2)
    n_start: float = 10_000_000  # paper: 1e7; Franka nut pick 2e5
    n_evo: float = 2_000_000  # paper: 2e6; Franka nut pick 1e5
    fitness: FitnessConfig = field(default_factory=FitnessConfig)
    # the ready window: a replaced member is neither replaced again nor copied until it has finished
    # this many episodes and trained this many per-member env steps under its new hyperparameters (0: off)
    ready_after_episodes: int = 0
    ready_after_env_steps: int = 0
    quantile: float = 0.25
    # keep an evolution due less than n_evo env steps before the end (its children never train a
    # whole interval, and untrained copies of the best enter the final population); off: skipped
    final_evolution: bool = False
    subpopulations: SubpopulationsConfig = field(default_factory=SubpopulationsConfig)
    # a registered mutation scheme: perturb, resample, dexpbt, pb2, none (selection only: exploits copy,
    # nothing is explored) or your own
    mutation: str = "perturb"
    clamp: bool = True
    perturb_low: float = 0.8
    perturb_high: float = 1.2
    perturb_discrete: bool = False
    dexpbt_prob: float = 0.5
    dexpbt_mu_min: float = 1.1
    dexpbt_mu_max: float = 1.5
    # initial hyperparameters: auto = prior draws when evolving, the defaults for a baseline (the
    # paper's); sample = prior draws either way (with evolve=false: random search without PBT);
    # from_run = members of another run's final checkpoint continue (weights, optimizers,
    # normalizers, replay, hyperparameters, env-step counts): successive halving's next rung
    init: Literal["auto", "sample", "default", "from_run"] = "auto"
    init_run: str = ""  # init=from_run: the run folder (relative: under train.run_dir first, then here)
    # init=from_run: that run's member rows to take, in order, one per member; empty: its best
    # population.size members by its end-of-run ranking (filled in when the run starts)
    init_members: list[int] = field(default_factory=list)
    hyperparameters: dict[str, HyperparameterRange] = field(default_factory=dict)  # overrides of the space

    def check(self) -> None:
        super().check()
        positive("size", self.size)
        if self.n_start < 0:
            raise ValueError(f"n_start must be >= 0 (per-member env steps), got {self.n_start}")
        positive("n_evo", self.n_evo)
        for key in ("n_start", "n_evo"):
            value = getattr(self, key)
            if not 0 < value < 1 and value != int(value):
                raise ValueError(
                    f"{key} must be a whole number of env steps or a fraction in (0, 1) "
                    f"of train.total_env_steps, got {value!r}"
                )
        _nested("fitness", self.fitness.check)
        subpopulation_frequencies("subpopulations.frequencies", self.subpopulations.frequencies, self.size)
        non_negative("ready_after_episodes", self.ready_after_episodes)
        non_negative("ready_after_env_steps", self.ready_after_env_steps)
        if not 0 < self.quantile <= 0.5:
            raise ValueError(f"quantile must be in (0, 0.5], got {self.quantile}")
        if not 0 < self.perturb_low < self.perturb_high:
            raise ValueError(
                f"perturb_low/perturb_high need 0 < low < high, got {self.perturb_low}, {self.perturb_high}"
            )
        if not 0 <= self.dexpbt_prob <= 1:
            raise ValueError(f"dexpbt_prob must be in [0, 1], got {self.dexpbt_prob}")
        if not 1 <= self.dexpbt_mu_min < self.dexpbt_mu_max:
            raise ValueError(
                f"dexpbt_mu_min/dexpbt_mu_max need 1 <= mu_min < mu_max, got {self.dexpbt_mu_min}, {self.dexpbt_mu_max}"
            )
        if self.init == "from_run" and not self.init_run:
            raise ValueError("init_run names the run whose members this one continues: init=from_run needs it, got ''")
        if self.init_run and self.init != "from_run":
            raise ValueError(
                f"init_run names the run whose members this one continues, and goes with init=from_run "
                f"(init is {self.init!r}); got {self.init_run!r}"
            )
        if self.init_members and self.init != "from_run":
            raise ValueError(f"init_members goes with init=from_run, got init={self.init!r}")
        if self.init_members:
            rows = self.init_members
            if not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in rows):
                raise ValueError(f"init_members must be member indices (integers >= 0), got {rows!r}")
            if len(set(rows)) != len(rows) or len(rows) != self.size:
                raise ValueError(
                    f"init_members must name size={self.size} distinct members (one per member of this run), "
                    f"got {rows!r}"
                )
        for key, r in self.hyperparameters.items():
            # what an override gives is checked here; with the algorithm's values for the fields it
            # leaves out, the whole range is checked again when the space is built (recipes/builders.py)
            _nested(f"hyperparameters.{key}", r.check)
            if r.low is not None and r.high is not None and not r.low < r.high:
                raise ValueError(f"hyperparameters.{key}: low ({r.low}) must be < high ({r.high})")
            if r.default is not None and not (
                (r.low is None or r.low <= r.default) and (r.high is None or r.default <= r.high)
            ):
                raise ValueError(
                    f"hyperparameters.{key}: default ({r.default}) must lie in [low, high] = [{r.low}, {r.high}]"
                )
            if r.scale == "log" and r.low is not None and r.low <= 0:
                raise ValueError(f"hyperparameters.{key}: log scale needs low > 0, got {r.low}")

    def resolved(self, total_env_steps: int) -> PopulationConfig:
        """This section with ``n_start``/``n_evo`` as whole env-step counts: a fraction in (0, 1)
        of ``total_env_steps`` becomes that many steps (``n_evo`` at least 1). A copy; a resolved
        section resolves to itself."""
        steps = {}
        for key in ("n_start", "n_evo"):
            value = getattr(self, key)
            if 0 < value < 1:
                value = value * total_env_steps
            steps[key] = max(int(value), 1) if key == "n_evo" else int(value)
        return dataclasses.replace(self, **steps)


# The algorithm sections are the algorithms' settings (one declaration per field).
_DEPRECATED = {"PPOConfig": PPOSettings, "SACConfig": SACSettings, "DDPGConfig": DDPGSettings}


def __getattr__(name: str) -> Any:
    """``PPOConfig``/``SACConfig``/``DDPGConfig``: deprecated names of the algorithms' settings
    classes (``PPOSettings``...), kept for one release."""
    if name in _DEPRECATED:
        import warnings

        new = _DEPRECATED[name].__name__
        warnings.warn(
            f"pbrl_torchrl.recipes.config.{name} is deprecated: use pbrl_torchrl.objectives.settings.{new} "
            "(the same class)",
            DeprecationWarning,
            stacklevel=2,
        )
        return _DEPRECATED[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class TrainConfig(_Section):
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
    # torch.compile of the fused update step (loss, backward, clipping, Adam); "all" also compiles
    # the collection policy's forward. Compiling costs 10-30 s of CPU once per run (more on a
    # loaded machine) and falls back to eager with a warning where it fails; on a CUDA device it
    # asks for CUDA graphs (reduce-overhead). "auto" compiles PPO on CPU where the run plans enough
    # update steps to pay that back, measured per recipe (each algorithm's COMPILE_BREAK_EVEN,
    # objectives/ppo.py; docs/benchmarks.md, "Does compiling pay on a recipe's budget?")
    compile: Literal[False, "auto", "update", "all"] = "auto"

    def check(self) -> None:
        super().check()
        positive("total_env_steps", self.total_env_steps)
        if not self.run_dir:
            raise ValueError("run_dir must be a folder path, got an empty string")
        for key in ("checkpoint_every", "threads", "view_every", "view_steps"):
            non_negative(key, getattr(self, key))
        positive("log_flush_every", self.log_flush_every)
        positive("keep_checkpoints", self.keep_checkpoints)


@dataclass
class DistConfig(_Section):
    # populations over processes (docs/distributed.md). torchrun sets the number of ranks; this
    # section only chooses how they talk, and dist.nproc launches local ranks without torchrun
    nproc: int = 1  # `pbrl train RECIPE dist.nproc=R`: R local ranks through torchrun's launcher
    backend: Literal["auto", "gloo", "nccl"] = "auto"  # auto: nccl when env.device is cuda, else gloo
    timeout_s: float = 300.0  # a collective waiting longer (a dead or hung rank) fails the run with a message
    max_restarts: int = 0  # with dist.nproc: restart every rank from the last complete checkpoint this often

    def check(self) -> None:
        super().check()
        positive("nproc", self.nproc)
        positive("timeout_s", self.timeout_s)
        non_negative("max_restarts", self.max_restarts)


@dataclass
class ReplayConfig(_Section):
    # train fresh agents on a PBT member's hyperparameter schedule (pbrl replay; docs/pbt.md): every
    # member of this run takes the schedule's values at each env step, evolution off
    run: str = ""  # the PBT run folder whose lineage gives the schedule ("": no replay)
    member: str = "best"  # that run's member: best (its final evaluation, else its summary) or an index
    # the schedule itself, filled from the source's lineage when the run starts (and saved with it):
    # [{from_env_steps, member, hyperparameters: {key: value}}], oldest first, the first from 0
    schedule: list[dict] = field(default_factory=list)

    def check(self) -> None:
        super().check()
        if self.member != "best" and not (isinstance(self.member, str) and self.member.isdigit()):
            raise ValueError(f"member must be 'best' or a member index, got {self.member!r}")
        previous = -1
        for i, segment in enumerate(self.schedule):
            problem = None
            if not isinstance(segment, dict) or not isinstance(segment.get("hyperparameters"), dict):
                problem = "is not a mapping with from_env_steps and hyperparameters"
            else:
                start = segment.get("from_env_steps")
                if (
                    not isinstance(start, int)
                    or isinstance(start, bool)
                    or start < max(previous, 0)
                    or (i == 0 and start != 0)
                ):
                    problem = "from_env_steps must be whole env steps, 0 first and never decreasing"
                elif not all(
                    isinstance(k, str) and isinstance(v, (int, float)) and not isinstance(v, bool)
                    for k, v in segment["hyperparameters"].items()
                ):
                    problem = "hyperparameters must map names to numbers"
                previous = start if isinstance(start, int) else previous
            if problem:
                raise ValueError(
                    f"schedule must be a list of {{from_env_steps, member, hyperparameters}} segments (pbrl replay "
                    f"fills it); segment {i} {problem}; got {self.schedule!r}"
                )

    @property
    def enabled(self) -> bool:
        return bool(self.run or self.schedule)


@dataclass
class RunConfig:
    name: str = "run"
    seed: int = 0
    algorithm: str = "ppo"  # a registered algorithm: ppo, sac, ddpg or your own (see plugins)
    env: EnvConfig = field(default_factory=EnvConfig)
    population: PopulationConfig = field(default_factory=PopulationConfig)
    ppo: PPOSettings = field(default_factory=PPOSettings)
    sac: SACSettings = field(default_factory=SACSettings)
    ddpg: DDPGSettings = field(default_factory=DDPGSettings)
    train: TrainConfig = field(default_factory=TrainConfig)
    dist: DistConfig = field(default_factory=DistConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    # modules (dotted names, or .py files relative to the recipe) imported before the rest of the
    # recipe is read, so their @register_algorithm / @register_mutation / @register_env run first;
    # which files may be imported: recipes/plugins.py (docs/security.md)
    plugins: list[str] = field(default_factory=list)
    # sections of registered algorithms that are not built in (``td3:`` for ``algorithm: td3``);
    # in YAML they sit at the top level like ``ppo:``
    plugin_sections: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        # a registered plugin algorithm with no section in the recipe gets its config class's
        # defaults here, when the config is built, so that checking it (validate) changes nothing
        if (
            self.algorithm not in BUILTIN_SECTIONS
            and self.algorithm not in self.plugin_sections
            and self.algorithm in ALGORITHMS
        ):
            config_class = ALGORITHMS.meta(self.algorithm, "config")
            if config_class is not None:
                self.plugin_sections[self.algorithm] = config_class()

    @property
    def env_seed(self) -> int:
        """The seed of the run's envs: ``env.seed``, else the run's ``seed``."""
        return self.seed if self.env.seed is None else self.env.seed

    def validate(self) -> RunConfig:
        """Checks every section again (a config may have been changed since it was built) and
        what no section can check alone; raises :class:`ConfigError`. Changes nothing. A run calls
        it once (:func:`~pbrl_torchrl.recipes.train.train`; a resume's config is checked as it
        loads); a rank's share of the recipe is derived from the checked config, not checked again.

        The env name is checked last: it may import the task registry (torch, MuJoCo)."""
        if not RUN_NAME_RE.match(self.name) or ".." in self.name:
            raise ConfigError(
                f"name {self.name!r} must be one path component: 1-128 of letters, digits and . _ + = -, "
                "starting with a letter or digit (it names the folder <train.run_dir>/<name>)"
            )
        for key, registry, value in (
            ("algorithm", ALGORITHMS, self.algorithm),
            ("population.mutation", MUTATIONS, self.population.mutation),
            ("train.logger", LOGGERS, self.train.logger),
        ):
            # the exact registered name: the registries resolve any case, but a config's value is
            # also compared as written (its section ``ppo:``, a report's variants), so ``PPO`` is refused
            if value not in registry.names():
                hint = f" (names are lower case: {value.lower()!r})" if value in registry else ""
                raise ConfigError(
                    f"{key} must be one of {', '.join(repr(n) for n in registry.names())}; got {value!r}{hint}"
                )
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"seed must be in [0, {MAX_SEED}], got {self.seed}")
        for key in ("env", "population", "train", "dist", "replay"):
            _section_error(key, getattr(self, key))
        if self.replay.enabled and self.population.evolve:
            raise ConfigError(
                "replay.run needs population.evolve=false (a replay follows its schedule with evolution "
                f"off), got {self.replay.run!r}"
                if self.replay.run
                else "replay.schedule needs "
                f"population.evolve=false (a replay follows it with evolution off), got {self.replay.schedule!r}"
            )
        if self.replay.enabled and self.population.init == "from_run":
            raise ConfigError(
                "replay.run trains fresh agents on a schedule; population.init=from_run continues trained "
                "ones: use one or the other"
            )
        self._validate_algorithm()
        if self.dist.nproc > self.population.size:
            raise ConfigError(
                f"dist.nproc ({self.dist.nproc}) must be <= population.size ({self.population.size}): "
                "every rank holds at least one member"
            )
        from pbrl_torchrl.envs.registry import check_env_name

        try:
            check_env_name(self.env.name)
        except ValueError as err:
            raise ConfigError(f"env.name: {err}") from None
        return self

    def resolved(self) -> RunConfig:
        """The config the run uses: derived values made explicit (a fractional
        ``population.n_start``/``n_evo`` becomes that fraction of ``train.total_env_steps``, as a
        whole number of env steps). A copy; resolving a resolved config changes nothing. Called
        once where a config is loaded (:func:`config_from_dict`) and by :func:`~pbrl_torchrl.recipes.train.train`."""
        return dataclasses.replace(self, population=self.population.resolved(self.train.total_env_steps))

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
        if self.algorithm not in self.plugin_sections:  # the algorithm was changed after the config was built
            return ALGORITHMS.meta(self.algorithm, "config")()  # its defaults, not stored: reading changes nothing
        return self.plugin_sections[self.algorithm]

    def _validate_algorithm(self) -> None:
        k = self.env.envs_per_member
        c = self.algorithm_settings
        if not isinstance(c, AlgorithmSettings):
            raise ConfigError(
                f"{self.algorithm}: its config class {type(c).__name__} must subclass AlgorithmSettings "
                "(pbrl_torchrl.objectives.settings), which gives the loop its horizon"
            )
        try:  # the section's own checks, again: the config may have been changed since it was built
            c.__post_init__()
        except ValueError as err:
            raise ConfigError(f"{self.algorithm}.{err}") from None
        names = type(c).HYPERPARAMETERS
        if names is not None:
            check_hyperparameter_names(self.population.hyperparameters, names, type(c).TUNABLE_SETTINGS, c)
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

    def budget_note(self) -> str | None:
        """What a budget that is not a whole number of iterations becomes, when the run trains at
        least 1% more than asked: a run trains whole iterations, so ``train.total_env_steps=64``
        would otherwise train 1,024 steps unannounced. Below 1% (the shipped recipes' rounding,
        150,000 -> 150,528) it stays quiet; ``summary.json`` has the steps trained."""
        per_iteration = self.env.envs_per_member * self.horizon
        total = self.train.total_env_steps
        trained = -(-total // per_iteration) * per_iteration  # math.ceil, exact for ints
        if (trained - total) * BUDGET_NOTE_FROM < total:
            return None
        return (
            f"train.total_env_steps {total} rounds up to {trained} env steps per member: a run trains whole "
            f"iterations of env.envs_per_member {self.env.envs_per_member} x {self.algorithm}.horizon "
            f"{self.horizon} = {per_iteration} env steps"
        )

    def notes(self) -> list[str]:
        """Warnings about a valid config that will not do what it seems to (printed at start)."""
        pop, total = self.population, self.train.total_env_steps
        if not pop.evolve:
            return []
        if pop.size == 1:
            return [
                "population.size=1 cannot evolve (PBT needs at least 2 members): this run trains one member "
                "without PBT; set population.size >= 2, or population.evolve=false to silence this"
            ]
        if pop.n_start >= total:
            return [f"population.n_start {pop.n_start} >= train.total_env_steps {total}: no evolution will happen"]
        evolutions = total // pop.n_evo - pop.n_start // pop.n_evo
        if evolutions < 2:
            return [
                f"population.n_start {pop.n_start}, n_evo {pop.n_evo} and train.total_env_steps {total} "
                f"leave room for about {evolutions} evolution(s): PBT needs several to act"
            ]
        slow = [f for f in pop.subpopulations.frequencies if f > evolutions]
        if slow:
            return [
                f"population.subpopulations.frequencies {slow} exceed the about {evolutions} due points "
                "(population.n_start, n_evo, train.total_env_steps) of this run: those sub-populations never evolve"
            ]
        return []


#: a budget rounded up by at least 1/BUDGET_NOTE_FROM of itself is announced (RunConfig.budget_note)
BUDGET_NOTE_FROM = 100
#: algorithms whose section is a RunConfig field; other registered algorithms use plugin_sections
BUILTIN_SECTIONS = ("ppo", "sac", "ddpg")


def import_plugins(plugins: Any, base: Path | None = None) -> list[str]:
    """Imports each plugin: a dotted module name, or a ``.py`` file (relative to ``base``), if
    :mod:`pbrl_torchrl.recipes.plugins` allows it (else :class:`ConfigError`), announcing each
    on stderr. Returns them with files resolved (a run's saved config then finds them from anywhere)."""
    from pbrl_torchrl.recipes.plugins import import_plugins as _import_plugins

    return _import_plugins(plugins, base)


def _build_run_config(data: dict) -> RunConfig:
    """A :class:`RunConfig` from plain data: the loader, plus the sections of registered plugin
    algorithms (``td3:`` at the top level, like ``ppo:``)."""
    names = {f.name for f in dataclasses.fields(RunConfig)}
    if "plugin_sections" in data:
        raise ConfigError(
            "plugin_sections is filled from the registered algorithms' sections; write `<algorithm>:` instead"
        )
    plugin_sections, rest = {}, {}
    for key, value in data.items():
        if (
            key not in names
            and isinstance(key, str)
            and key in ALGORITHMS.names()  # as registered: a `PPO:` section is an unknown key, not a plugin's
            and ALGORITHMS.get(key).meta.get("config") is not None
        ):
            plugin_sections[key] = coerce(value, ALGORITHMS.meta(key, "config"), key)
        else:
            rest[key] = value
    return build(RunConfig, rest, extra={"plugin_sections": plugin_sections} if plugin_sections else None)


def config_from_dict(data: dict, base: Path | None = None) -> RunConfig:
    """A validated and resolved :class:`RunConfig` from plain data (a recipe's YAML, a checkpoint's config)."""
    if "plugins" in data:
        data = {**data, "plugins": import_plugins(data["plugins"], base)}
    return _build_run_config(data).validate().resolved()


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """Reads a recipe YAML (or the defaults when ``path`` is None) and applies overrides."""
    return _read_config(path, overrides)


#: keys a run's saved config.yaml may lack because it was written before they existed, with the
#: value such a run had: runs before 0.2.0 ranked members by training episodes
KEYS_OLDER_RUNS_LACK = {("population", "fitness", "source"): "training", ("train", "compile"): False}


#: the keys ``pbrl train --resume`` may change: run length, logging and process layout
RESUMABLE_KEYS = (
    "train.total_env_steps",
    "train.progress",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.log_flush_every",
    "train.threads",
    "train.compile",
    "train.rollout_view",
    "train.view_every",
    "train.view_steps",
    "dist.nproc",
    "dist.backend",
    "dist.timeout_s",
    "dist.max_restarts",
)


def check_resume_overrides(overrides: list[str]) -> None:
    """Refuses an override a resume cannot apply (a key outside :data:`RESUMABLE_KEYS`): what
    defines the population comes from the run itself."""
    for item in overrides:
        key = item.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ConfigError(f"cannot change {key!r} when resuming; allowed: {', '.join(RESUMABLE_KEYS)}")


def load_run_config(path: str | Path, overrides: list[str] | None = None) -> RunConfig:
    """A run's saved ``config.yaml`` (a resume): :func:`load_config`, with each key of
    :data:`KEYS_OLDER_RUNS_LACK` that the file lacks set to the value the run had, not today's
    default, so an older run continues as it started."""
    return _read_config(path, overrides, missing=KEYS_OLDER_RUNS_LACK)


def _read_config(
    path: str | Path | None, overrides: list[str] | None, missing: dict[tuple[str, ...], Any] | None = None
) -> RunConfig:
    """What both loaders do: read ``path`` (nothing when None), set each key of ``missing`` the
    file lacks, apply the overrides, then check and resolve (plugins relative to the file)."""
    data: dict = read_yaml_mapping(path) if path is not None else {}
    for keys, value in (missing or {}).items():
        section = data
        for key in keys[:-1]:
            if not isinstance(section.get(key, {}), dict):
                break  # a malformed section: config_from_dict names it
            section = section.setdefault(key, {})
        else:
            section.setdefault(keys[-1], value)
    for key, value in parse_overrides(overrides or []):
        set_dotted(data, key, value)
    return config_from_dict(data, Path(path).parent if path is not None else None)


def config_to_dict(cfg: RunConfig) -> dict:
    """Plain data of ``cfg`` in recipe layout (plugin sections at the top level, like ``ppo:``)."""
    data = dataclasses.asdict(cfg)
    data.update(data.pop("plugin_sections"))
    return data


def dump_config(cfg: RunConfig, path: str | Path) -> None:
    """Writes ``cfg`` as a recipe (atomically): a run's ``config.yaml``, read back by a resume."""
    from pbrl_torchrl.atomic import write_text_atomic

    write_text_atomic(Path(path), yaml.safe_dump(config_to_dict(cfg), sort_keys=False))

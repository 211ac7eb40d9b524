"""Config -> objects: the env, the hyperparameter space, the mutation and the population."""

from __future__ import annotations

import torch
from torchrl.envs import Compose, EnvBase, RewardSum, StepCounter, TransformedEnv

from pbrl_torchrl.envs import is_engine_task, make_env
from pbrl_torchrl.objectives.ppo import PopulationPPO, ppo_hyperparameter_space
from pbrl_torchrl.objectives.settings import PPOSettings
from pbrl_torchrl.objectives.spec import AlgorithmSpec, is_one_hot
from pbrl_torchrl.population import HyperparameterSpace, Mutation
from pbrl_torchrl.population.hyperparameters import Hyperparameter
from pbrl_torchrl.recipes.algorithms import register_algorithm
from pbrl_torchrl.recipes.config import ConfigError, PopulationConfig, RunConfig, check_hyperparameter_names
from pbrl_torchrl.registry import MUTATIONS


def env_kwargs(cfg: RunConfig) -> dict:
    """``make_env`` options of the run's task: the config's ``env.kwargs``, with batched-engine
    tasks acting in [-1, 1] (``action_mode="unit"``) as the policies do."""
    kwargs = dict(cfg.env.kwargs)
    if is_engine_task(cfg.env.name):  # gym: and dmc: envs scale actions with TorchRL's ActionScaling
        kwargs.setdefault("action_mode", "unit")
    if (
        cfg.env.physics == "warp"
    ):  # evaluation envs (rollout view, export) simulate the training physics on the CPU engine
        kwargs.setdefault("warp_model", True)
    return kwargs


def training_env_kwargs(cfg: RunConfig) -> dict:
    """``make_env`` options that simulate the task as the run trains it: :func:`env_kwargs` on the
    training device (``env.device``) and physics backend (``env.physics``). The training envs and the
    fitness evaluation's envs use them, so a GPU run evaluates on its GPU; the rollout view and
    ``pbrl evaluate`` run the CPU engine on the same model (:func:`env_kwargs` alone)."""
    kwargs = env_kwargs(cfg)
    if cfg.env.physics != "mjbatch":
        kwargs["backend"] = cfg.env.physics
    return {"device": cfg.env.device, **kwargs}


def build_env(cfg: RunConfig) -> EnvBase:
    """The population's ``n * k`` envs with actions in [-1, 1] and episode return/length tracking."""
    n, k = cfg.population.size, cfg.env.envs_per_member
    try:
        env = make_env(cfg.env.name, num_envs=n * k, seed=cfg.env_seed, **training_env_kwargs(cfg))
    except (TypeError, ValueError) as err:  # the env refused its name's action space or a kwarg
        given = f" with env.kwargs {cfg.env.kwargs}" if cfg.env.kwargs else ""
        raise ConfigError(f"env.name {cfg.env.name!r}{given}: {err}") from None
    if "episode_reward" not in env.observation_spec.keys():
        env = TransformedEnv(env, Compose(RewardSum(), StepCounter()))
    return env


def env_dims(env: EnvBase) -> tuple[int, int]:
    """(observation size, action size) of a flat-vector env."""
    obs_spec = env.observation_spec.get("observation", None)
    if obs_spec is None:
        raise ConfigError(
            f"env has no 'observation' entry; its observation keys are {list(env.observation_spec.keys())}"
        )
    return int(obs_spec.shape[-1]), int(env.full_action_spec["action"].shape[-1])


def apply_space_overrides(space: HyperparameterSpace, pop: PopulationConfig, settings=None) -> HyperparameterSpace:
    """The algorithm's space with the config's per-key (low, high, default, scale, mutate)
    overrides; a field an override leaves out keeps the algorithm's value. A key naming one of
    ``settings``' ``TUNABLE_SETTINGS`` adds that setting to the space (default: its value; linear;
    mutated unless ``mutate: false``)."""
    specs = []
    tunable = type(settings).TUNABLE_SETTINGS if settings is not None else ()
    check_hyperparameter_names(pop.hyperparameters, space.names, tunable, settings)
    for spec in space:
        r = pop.hyperparameters.get(spec.name)
        if r is None:
            specs.append(spec)
            continue
        try:  # a field the override leaves out keeps the algorithm's value
            low, high, default = (
                (spec.low if r.low is None else r.low),
                (spec.high if r.high is None else r.high),
                (spec.default if r.default is None else r.default),
            )
            scale = spec.scale if r.scale is None else r.scale
            mutable = spec.mutable if r.mutate is None else r.mutate
            specs.append(Hyperparameter(spec.name, low, high, default, scale=scale, mutable=mutable))
        except ValueError as err:
            raise ConfigError(f"population.hyperparameters.{spec.name}: {err}") from None
    for name, r in pop.hyperparameters.items():
        if name in space.names:
            continue
        default = getattr(settings, name) if r.default is None else r.default
        mutable = r.mutate is not False and name not in type(settings).START_SETTINGS
        try:
            specs.append(Hyperparameter(name, r.low, r.high, default, scale=r.scale or "linear", mutable=mutable))
        except ValueError as err:
            raise ConfigError(f"population.hyperparameters.{name}: {err}") from None
    return HyperparameterSpace(specs)


def build_mutation(pop: PopulationConfig) -> Mutation:
    """The registered mutation scheme ``population.mutation``, built from the population section."""
    return MUTATIONS.get(pop.mutation).obj.from_config(pop)


def initial_hyperparameters(space: HyperparameterSpace, pop: PopulationConfig, seed: int):
    """Prior draws for an evolving population (Algorithm 1), the defaults for a baseline
    (``population.init: auto``); ``sample`` / ``default`` force one or the other. ``from_run``:
    the defaults, replaced by the source run's rows when the run starts (recipes/init_run.py)."""
    if pop.init == "sample" or (pop.init == "auto" and pop.evolve):
        return space.sample(pop.size, torch.Generator().manual_seed(seed + 7919))
    return space.defaults(pop.size)


def algorithm_spec(cfg: RunConfig, env: EnvBase, settings, space: HyperparameterSpace) -> AlgorithmSpec:
    """The :class:`AlgorithmSpec` of a run's population: the config's size, seed and device, the
    env's sizes, ``settings`` (the algorithm's config section), ``space`` with the config's
    per-key overrides and the run's initial hyperparameters (what a plugin's builder passes on)."""
    return _spec(cfg, *env_dims(env), settings, space, discrete_actions=is_one_hot(env.full_action_spec["action"]))


def _spec(
    cfg: RunConfig, obs_dim: int, action_dim: int, settings, space: HyperparameterSpace, discrete_actions: bool = False
) -> AlgorithmSpec:
    space = apply_space_overrides(space, cfg.population, settings)
    return AlgorithmSpec(
        cfg.population.size,
        obs_dim,
        action_dim,
        settings,
        initial_hyperparameters(space, cfg.population, cfg.seed),
        space=space,
        envs_per_member=cfg.env.envs_per_member,
        seed=cfg.seed,
        device=cfg.env.device,
        discrete_actions=discrete_actions,
    )


@register_algorithm("ppo", config=PPOSettings)
def build_ppo_algorithm(cfg: RunConfig, env: EnvBase) -> PopulationPPO:
    return build_ppo(cfg, *env_dims(env), discrete_actions=is_one_hot(env.full_action_spec["action"]))[0]


def build_ppo(
    cfg: RunConfig, obs_dim: int, action_dim: int, discrete_actions: bool = False
) -> tuple[PopulationPPO, HyperparameterSpace]:
    # the config section is a PPOSettings (plus the horizon the loop uses)
    space = ppo_hyperparameter_space(action_std=cfg.ppo.action_std, discrete=discrete_actions)
    spec = _spec(cfg, obs_dim, action_dim, cfg.ppo, space, discrete_actions)
    return PopulationPPO(spec), spec.space

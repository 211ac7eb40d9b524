"""Every bad config value fails before any work, naming the key and what is allowed."""

import pytest

from pbrl_torchrl.recipes.config import ConfigError, load_config

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]

BAD = [
    (["population.sise=4"], "unknown config key 'population.sise'; did you mean 'population.size'?"),
    (["ppo.epoch=3"], "did you mean 'ppo.epochs'?"),
    (["trian.total_env_steps=10"], "unknown config key 'trian'; did you mean 'train'?"),
    (["PPO.epochs=3"], "unknown config key 'PPO'; did you mean 'ppo'?"),  # case alone: difflib misses it
    (["population.size=0"], "population.size must be > 0"),
    (["population.size=2.5"], "population.size must be an integer, got 2.5"),
    (["population.size=four"], "population.size must be an integer, got 'four'"),
    (["population.quantile=0.6"], "population.quantile must be in (0, 0.5], got 0.6"),
    (["population.quantile=0"], "population.quantile must be in (0, 0.5], got 0.0"),
    (["population.n_evo=0"], "population.n_evo must be > 0"),
    (["population.n_start=-1"], "population.n_start must be >= 0"),
    (
        ["population.n_evo=1.5"],
        "population.n_evo must be a whole number of env steps or a fraction in (0, 1) of train.total_env_steps, got 1.5",
    ),
    (
        ["population.fitness.window=recent"],
        "population.fitness.window must be one of 'episodes', 'env_steps', 'evolution'; got 'recent'",
    ),
    (["population.fitness.last=0"], "population.fitness.last must be > 0"),
    (
        ["population.mutation=gauss"],
        "population.mutation must be one of 'dexpbt', 'none', 'pb2', 'perturb', 'resample'; got 'gauss'",
    ),
    (["population.ready_after_episodes=-1"], "population.ready_after_episodes must be >= 0, got -1"),
    (
        ["population.fitness.child_window=copy"],
        "population.fitness.child_window must be one of 'inherit', 'empty'; got 'copy'",
    ),
    (
        ["replay.run=runs/x"],
        "replay.run needs population.evolve=false (a replay follows its schedule with evolution off), got 'runs/x'",
    ),
    (
        ["population.init=random"],
        "population.init must be one of 'auto', 'sample', 'default', 'from_run'; got 'random'",
    ),
    (["population.evolve=maybe"], "population.evolve must be true or false, got 'maybe'"),
    (["population.perturb_low=1.3"], "population.perturb_low/perturb_high need 0 < low < high"),
    (["population.dexpbt_prob=1.5"], "population.dexpbt_prob must be in [0, 1], got 1.5"),
    (["population.dexpbt_mu_min=0.9"], "population.dexpbt_mu_min/dexpbt_mu_max need 1 <= mu_min < mu_max"),
    (
        ["population.hyperparameters={kl_threshold: {low: 0.02, high: 0.01, default: 0.01}}"],
        "population.hyperparameters.kl_threshold: low (0.02) must be < high (0.01)",
    ),
    (
        ["population.hyperparameters={entropy_coeff: {low: 0, high: 0.01, default: 0.001, scale: log}}"],
        "log scale needs low > 0",
    ),
    (
        ["population.hyperparameters={entropy_coeff: {low: 0.1, high: 0.2, default: 0.1, scale: exp}}"],
        "scale must be one of 'linear', 'log'; got 'exp'",
    ),
    (
        ["population.hyperparameters={entropy_coeff: {low: 0.1, high: 0.01}}"],
        "population.hyperparameters.entropy_coeff: low (0.1) must be < high",
    ),
    (["env.envs_per_member=0"], "env.envs_per_member must be > 0"),
    (["env.kwargs=[terrain]"], "env.kwargs must be a mapping, got ['terrain']"),
    (["env.kwargs={1: flat}"], "env.kwargs keys must be option names (strings such as action_mode), got 1"),
    (["env.kwargs={seed: 3}"], "env.kwargs may not set 'seed': the run sets it (env.seed)"),
    (["env.name=humanoids"], "env.name: unknown env 'humanoids' (did you mean 'humanoid'?); registered: ["),
    (["env.name=gym:NoSuchEnv-v9"], "env.name: unknown gymnasium env id 'NoSuchEnv-v9'"),
    (["ppo.horizon=0"], "ppo.horizon must be > 0"),
    (["ppo.minibatch_size=100"], "ppo.minibatch_size (100) must divide env.envs_per_member * ppo.horizon"),
    (["ppo.minibatch_size=4096"], "exceeds the frames per member per iteration"),
    (["ppo.hidden=[]"], "ppo.hidden must be a non-empty list of positive layer widths"),
    (["ppo.hidden=64"], "ppo.hidden must be a list of int, got 64"),
    (["ppo.activation=gelu"], "ppo.activation must be one of 'elu', 'relu', 'tanh'; got 'gelu'"),
    (["ppo.gamma=1.5"], "ppo.gamma must be in (0, 1]"),
    (["ppo.initial_lr=0.1"], "ppo.initial_lr, min_lr, max_lr need 0 < min_lr <= initial_lr <= max_lr"),
    (["ppo.lr_factor=1.0"], "ppo.lr_factor must be > 1"),
    (["ppo.clip_epsilon=-0.2"], "ppo.clip_epsilon must be > 0"),
    (["ppo.loss_critic_type=huber"], "ppo.loss_critic_type must be one of 'l2', 'l1', 'smooth_l1'; got 'huber'"),
    (["algorithm=trpo"], "algorithm must be one of 'ddpg', 'ppo', 'sac'; got 'trpo'"),
    # the registries resolve any case, but an upper-case name ran the defaults, not the recipe's ppo: section
    (["algorithm=PPO"], "algorithm must be one of 'ddpg', 'ppo', 'sac'; got 'PPO' (names are lower case: 'ppo')"),
    (
        ["population.mutation=PERTURB"],
        "population.mutation must be one of 'dexpbt', 'none', 'pb2', 'perturb', 'resample'; got 'PERTURB' "
        "(names are lower case: 'perturb')",
    ),
    (["train.logger=CSV"], "train.logger must be one of 'csv', 'rerun'; got 'CSV' (names are lower case: 'csv')"),
    (["algorithm=sac", "sac.tau=0"], "sac.tau must be in (0, 1], got 0.0"),
    (["algorithm=ddpg", "ddpg.batch_size=0"], "ddpg.batch_size must be > 0"),
    (["algorithm=sac", "sac.n_step=0"], "sac.n_step must be > 0"),
    (["train.total_env_steps=0"], "train.total_env_steps must be > 0"),
    (["train.keep_checkpoints=0"], "train.keep_checkpoints must be > 0"),
    (["train.checkpoint_every=-5"], "train.checkpoint_every must be >= 0"),
    (["train.logger=nope"], "train.logger must be one of 'csv', 'rerun'; got 'nope'"),
    (["dist.backend=mpi"], "dist.backend must be one of 'auto', 'gloo', 'nccl'; got 'mpi'"),
    (["dist.timeout_s=0"], "dist.timeout_s must be > 0, got 0.0"),
    (["env.seed=-1"], "env.seed must be null or in [0, 2147483647], got -1"),
    (["seed=1.5"], "seed must be an integer, got 1.5"),
    (["env=gym:Pendulum-v1"], "env must be a mapping of EnvConfig fields"),
    (["ppo.epochs"], "override 'ppo.epochs' must look like key.sub=value"),
]


@pytest.mark.parametrize("overrides,message", BAD, ids=[" ".join(o) for o, _ in BAD])
def test_bad_config_is_rejected_with_a_clear_message(overrides, message):
    with pytest.raises(ConfigError) as err:
        load_config(None, overrides)
    assert message in str(err.value)


def test_the_cases_cover_every_config_section_once_each():
    """Each section of the config (and the top-level keys) is exercised, and no case is listed twice."""
    import dataclasses

    from pbrl_torchrl.recipes.config import RunConfig

    sections = {f.name for f in dataclasses.fields(RunConfig) if dataclasses.is_dataclass(f.default_factory)}
    assert {"env", "population", "ppo", "train", "dist"} <= sections
    sections |= {"algorithm", "seed"}
    covered = {o.split("=")[0].split(".")[0] for overrides, _ in BAD for o in overrides}
    assert sections <= covered, sorted(sections - covered)
    assert len({tuple(o) for o, _ in BAD}) == len(BAD) >= 20


def test_an_upper_case_algorithm_section_is_an_unknown_key_not_a_plugin_section():
    """``PPO:`` was taken for a plugin algorithm's section and ignored; it is refused before training."""
    from pbrl_torchrl.recipes.config import config_from_dict

    with pytest.raises(ConfigError, match="unknown config key 'PPO'"):
        config_from_dict({"algorithm": "ppo", "PPO": {"horizon": 64}})
    assert config_from_dict({"algorithm": "ppo", "ppo": {"horizon": 64}}).algorithm_settings.horizon == 64


def test_missing_config_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="config file '.*nope.yaml' does not exist"):
        load_config(tmp_path / "nope.yaml")


def test_every_shipped_recipe_validates():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "configs"
    recipes = [p for p in root.rglob("*.yaml") if "protocols" not in p.parts]
    assert recipes
    for path in recipes:
        load_config(path)


def test_ppo_config_section_covers_every_ppo_setting():
    import dataclasses

    from pbrl_torchrl.objectives.ppo import PPOSettings
    from pbrl_torchrl.recipes.config import PPOConfig

    settings = {f.name for f in dataclasses.fields(PPOSettings)}
    assert settings <= {f.name for f in dataclasses.fields(PPOConfig)}


def test_schedule_fractions_become_step_counts_of_the_budget():
    cfg = load_config(None, ["train.total_env_steps=150000", "population.n_start=0.2", "population.n_evo=0.1"])
    assert (cfg.population.n_start, cfg.population.n_evo) == (30000, 15000)
    assert isinstance(cfg.population.n_start, int) and cfg.notes() == []
    whole = load_config(None, ["population.n_start=2e5", "population.n_evo=1"])
    assert (whole.population.n_start, whole.population.n_evo) == (200000, 1)


def test_a_budget_that_ends_before_n_start_warns_with_the_numbers():
    cfg = load_config(None, ["train.total_env_steps=150000", "population.n_start=200000"])
    assert cfg.notes() == ["population.n_start 200000 >= train.total_env_steps 150000: no evolution will happen"]


def test_initial_hyperparameters_follow_init():
    from pbrl_torchrl.objectives.ppo import ppo_hyperparameter_space
    from pbrl_torchrl.recipes.builders import initial_hyperparameters

    space = ppo_hyperparameter_space()

    def draw(*overrides):
        cfg = load_config(None, ["population.size=3", *overrides])
        return initial_hyperparameters(space, cfg.population, cfg.seed)["actor_variance"].tolist()

    defaults = [1.0, 1.0, 1.0]
    assert draw() != defaults and draw("population.init=default") == defaults  # auto, evolving: prior draws
    assert draw("population.evolve=false") == defaults  # auto, baseline: the defaults
    assert draw("population.evolve=false", "population.init=sample") == draw()  # random search: the same draws


def test_validate_changes_nothing_and_resolving_is_a_separate_step():
    """validate() may run any number of times; the fractions become step counts in resolved()."""
    from pbrl_torchrl.recipes.config import RunConfig

    cfg = RunConfig()
    cfg.train.total_env_steps, cfg.population.n_start, cfg.population.n_evo = 1000, 0.2, 0.1
    before = repr(cfg)
    assert cfg.validate() is cfg and cfg.validate() is cfg and repr(cfg) == before
    resolved = cfg.resolved()
    assert (resolved.population.n_start, resolved.population.n_evo) == (200, 100) and repr(cfg) == before
    assert repr(resolved.resolved()) == repr(resolved)
    # a plugin algorithm with no section in the recipe: its default section is made when the
    # config is built, not by the first validate()
    from dataclasses import dataclass

    from pbrl_torchrl.objectives.settings import DDPGSettings
    from pbrl_torchrl.recipes.algorithms import register_algorithm

    @dataclass
    class PluginSettings(DDPGSettings):
        pass

    register_algorithm("validate_once_algo", config=PluginSettings)(lambda cfg, env: None)
    plugin = RunConfig(algorithm="validate_once_algo")
    before = repr(plugin)
    assert "PluginSettings" in before and plugin.validate() is plugin and repr(plugin) == before


def test_env_kwargs_are_checked_before_torch_is_imported():
    import subprocess
    import sys

    code = (
        "import sys\nfrom pbrl_torchrl.recipes.config import ConfigError, load_config\n"
        "try:\n    load_config(None, ['env.kwargs={2: x}'])\nexcept ConfigError as err:\n    print(err)\n"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[:2] == ["env.kwargs keys must be option names (strings such as action_mode), got 2", "False"]


def test_a_section_changed_after_loading_is_checked_again_by_validate():
    cfg = load_config(None)
    cfg.population.fitness.last = 0
    with pytest.raises(ConfigError, match=r"population\.fitness\.last must be > 0, got 0"):
        cfg.validate()
    cfg = load_config(None)
    cfg.ppo.activation = "gelu"
    with pytest.raises(ConfigError, match="ppo.activation must be one of 'elu', 'relu', 'tanh'; got 'gelu'"):
        cfg.validate()


def test_every_optional_key_takes_null_and_a_value():
    """Keys typed ``X | None`` (``env.seed``...) load ``null`` as None and a value of ``X`` as itself
    (the config is written with ``X | None``, which ``typing.get_origin`` reports as ``types.UnionType``,
    not ``typing.Union``)."""
    import dataclasses
    import types
    import typing

    from pbrl_torchrl.recipes.config import RunConfig

    union_origins = (typing.Union, types.UnionType)  # found here, not by the loader under test

    sample = {int: "3", float: "0.5", str: "abc"}
    checked = []

    def walk(cls, prefix):
        for f in dataclasses.fields(cls):
            tp = typing.get_type_hints(cls)[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, f"{prefix}{f.name}.")
            elif typing.get_origin(tp) in union_origins and type(None) in typing.get_args(tp):
                (inner,) = [a for a in typing.get_args(tp) if a is not type(None)]
                if inner in sample:
                    checked.append((f"{prefix}{f.name}", inner))

    walk(RunConfig, "")
    assert ("env.seed", int) in checked, checked
    for key, inner in checked:
        section, leaf = key.rsplit(".", 1) if "." in key else ("", key)
        loaded = load_config(None, [f"{key}=null"])
        assert getattr(getattr(loaded, section) if section else loaded, leaf) is None, key
        loaded = load_config(None, [f"{key}={sample[inner]}"])
        assert getattr(getattr(loaded, section) if section else loaded, leaf) == inner(sample[inner]), key


def test_each_algorithm_declares_its_space_names_torch_free():
    """The names a config may override (``AlgorithmSettings.HYPERPARAMETERS``, read before torch
    is imported) are the names of the space each algorithm builds."""
    from pbrl_torchrl.objectives.ddpg import ddpg_hyperparameter_space
    from pbrl_torchrl.objectives.ppo import ppo_hyperparameter_space
    from pbrl_torchrl.objectives.sac import sac_hyperparameter_space
    from pbrl_torchrl.objectives.settings import DDPGSettings, PPOSettings, SACSettings

    for std in ("fixed", "learned"):
        assert tuple(ppo_hyperparameter_space(action_std=std).names) == PPOSettings.HYPERPARAMETERS
    assert tuple(sac_hyperparameter_space().names) == SACSettings.HYPERPARAMETERS
    assert tuple(ddpg_hyperparameter_space().names) == DDPGSettings.HYPERPARAMETERS


@pytest.mark.parametrize("command", ["config", "train"])
def test_an_unknown_hyperparameter_is_refused_alike_by_config_and_train(command, tmp_path, capsys):
    from pbrl_torchrl.cli import main

    try:
        code = main([command, "ppo/pendulum", "population.hyperparameters.lr.low=1e-4", f"train.run_dir={tmp_path}"])
    except SystemExit as exit_info:
        code = exit_info.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code not in (0, None) and len(err) == 1, err
    assert err[0] == (
        f"pbrl {command}: error: population.hyperparameters: unknown key(s) ['lr']; this algorithm's space "
        "has ['kl_threshold', 'entropy_coeff', 'actor_variance'], and tunes the settings ['clip_epsilon', "
        "'critic_coeff', 'gamma', 'gae_lambda', 'max_grad_norm', 'initial_lr'] given low and high"
    )
    assert not any(tmp_path.iterdir())  # refused before any work


TUNED_SETTING_ERRORS = [
    (
        [
            "population.hyperparameters.initial_lr.low=1e-4",
            "population.hyperparameters.initial_lr.high=1e-3",
            "population.hyperparameters.initial_lr.mutate=true",
        ],
        "population.hyperparameters.initial_lr: initial_lr only starts a trained value: it is drawn per member and "
        "inherited, never mutated (leave out mutate)",
    ),
    (
        ["population.hyperparameters.clip_epsilon.low=0.1"],
        "population.hyperparameters.clip_epsilon: a setting tuned per member needs low and high (its value now: 0.2)",
    ),
    (
        ["population.hyperparameters.gamma.low=0.9", "population.hyperparameters.gamma.high=1.5"],
        "population.hyperparameters.gamma: high 1.5: gamma must be in (0, 1], got 1.5",
    ),
    (
        ["population.hyperparameters.clip_epsilon.low=0.3", "population.hyperparameters.clip_epsilon.high=0.4"],
        "population.hyperparameters.clip_epsilon: default (0.2; the setting's value when left out) must lie in "
        "[low, high] = [0.3, 0.4]",
    ),
]


@pytest.mark.parametrize("command", ["config", "train"])
@pytest.mark.parametrize(("overrides", "message"), TUNED_SETTING_ERRORS)
def test_a_tuned_setting_without_a_valid_range_is_refused_alike_by_config_and_train(
    command, overrides, message, tmp_path, capsys
):
    from pbrl_torchrl.cli import main

    try:
        code = main([command, "ppo/pendulum", *overrides, f"train.run_dir={tmp_path}"])
    except SystemExit as exit_info:
        code = exit_info.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code not in (0, None) and err == [f"pbrl {command}: error: {message}"], err
    assert not any(tmp_path.iterdir())


def test_off_policy_max_grad_norm_tuned_per_member_needs_a_positive_low():
    overrides = ["population.hyperparameters.max_grad_norm.low=0", "population.hyperparameters.max_grad_norm.high=1"]
    with pytest.raises(ConfigError, match=r"^population.hyperparameters.max_grad_norm: low must be > 0"):
        load_config(ROOT / "configs/sac/pendulum.yaml", overrides).validate()


def test_a_tuned_setting_joins_the_space_with_the_settings_value_as_default():
    from pbrl_torchrl.objectives.ppo import ppo_hyperparameter_space
    from pbrl_torchrl.recipes.builders import apply_space_overrides

    overrides = ["population.hyperparameters.gamma.low=0.85", "population.hyperparameters.gamma.high=0.97"]
    overrides += ["population.hyperparameters.gamma.scale=log", "population.hyperparameters.critic_coeff.low=0.5"]
    overrides += [
        "population.hyperparameters.critic_coeff.high=2",
        "population.hyperparameters.critic_coeff.mutate=false",
    ]
    cfg = load_config(ROOT / "configs/ppo/pendulum.yaml", overrides).validate()
    space = apply_space_overrides(ppo_hyperparameter_space(), cfg.population, cfg.ppo)
    assert space.names == ["kl_threshold", "entropy_coeff", "actor_variance", "gamma", "critic_coeff"]
    gamma, coeff = space["gamma"], space["critic_coeff"]
    assert (gamma.low, gamma.high, gamma.default, gamma.scale, gamma.mutable) == (
        0.85,
        0.97,
        cfg.ppo.gamma,
        "log",
        True,
    )
    assert (coeff.default, coeff.scale, coeff.mutable) == (cfg.ppo.critic_coeff, "linear", False)
    assert "gamma" in space.mutable_names and "critic_coeff" not in space.mutable_names


def test_a_partial_hyperparameter_override_keeps_the_algorithm_values_for_the_rest():
    from pbrl_torchrl.objectives.ppo import ppo_hyperparameter_space
    from pbrl_torchrl.recipes.builders import apply_space_overrides

    cfg = load_config(
        ROOT / "configs/ppo/pendulum.yaml", ["population.hyperparameters.kl_threshold.low=0.001"]
    ).validate()
    base = ppo_hyperparameter_space()
    space = apply_space_overrides(base, cfg.population)
    got, want = space["kl_threshold"], base["kl_threshold"]
    assert (got.low, got.high, got.default, got.scale, got.mutable) == (
        0.001,
        want.high,
        want.default,
        want.scale,
        want.mutable,
    )
    assert [space[n] for n in space.names if n != "kl_threshold"] == [
        base[n] for n in base.names if n != "kl_threshold"
    ]
    bad = load_config(
        ROOT / "configs/ppo/pendulum.yaml", [f"population.hyperparameters.kl_threshold.low={want.high * 2}"]
    ).validate()
    with pytest.raises(ConfigError, match=r"^population.hyperparameters.kl_threshold: .*low .* must be < high"):
        apply_space_overrides(base, bad.population)

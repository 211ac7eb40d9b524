"""``population.fitness.source: evaluation``: deterministic episodes rank the members at each evolution."""

import pytest
import torch

from pbrl_torchrl.deploy.export import evaluate_members
from pbrl_torchrl.envs import make_env
from pbrl_torchrl.modules.member_policy import member_module
from pbrl_torchrl.population import FitnessTracker
from pbrl_torchrl.recipes.algorithms import build_algorithm
from pbrl_torchrl.recipes.builders import env_kwargs
from pbrl_torchrl.recipes.config import ConfigError, load_config
from pbrl_torchrl.recipes.evaluation import DeterministicFitness, EvaluationEnvs, fitness_seed
from pbrl_torchrl.recipes.rng import rng_state


def ends(member, returns):
    return torch.tensor(member), torch.tensor(returns, dtype=torch.float64)


def test_evaluated_returns_rank_instead_of_the_training_window_and_are_inherited():
    f = FitnessTracker(3, "episodes", 4, source="evaluation")
    f.observe(*ends([0, 1, 2], [10.0, 20.0, 30.0]))
    assert f.fitness().tolist() == [10.0, 20.0, 30.0]  # before the first evaluation: the window
    ranked = f.close_window(torch.tensor([3.0, 1.0, float("nan")]))
    assert ranked.tolist() == [3.0, 1.0, 30.0]  # a member without an evaluation falls back to its window
    f.observe(*ends([0, 1], [-100.0, 500.0]))
    assert f.fitness().tolist()[:2] == [3.0, 1.0]  # between evolutions: the last evaluation, not training
    f.inherit(torch.tensor([1]), torch.tensor([0]))
    assert f.fitness()[1].item() == 3.0
    f.failed[2] = True
    assert f.fitness()[2].item() == float("-inf")


def test_evaluated_state_round_trips_and_a_mismatched_source_is_refused():
    f = FitnessTracker(2, "episodes", 4, source="evaluation")
    f.close_window(torch.tensor([1.5, -2.0]))
    g = FitnessTracker(2, "episodes", 4, source="evaluation")
    g.load_state_dict(f.state_dict())
    assert g.fitness().tolist() == [1.5, -2.0]
    with pytest.raises(ValueError, match="fitness source is 'evaluation'"):
        FitnessTracker(2, "episodes", 4).load_state_dict(f.state_dict())
    with pytest.raises(ValueError, match="needs evaluated returns exactly"):
        FitnessTracker(2).close_window(torch.zeros(2))
    with pytest.raises(ValueError, match="needs evaluated returns exactly"):
        f.close_window()
    with pytest.raises(ValueError, match="'training', 'evaluation'"):
        FitnessTracker(2, source="eval")


def test_config_names_the_fitness_source_and_episode_count():
    with pytest.raises(ConfigError, match="population.fitness.source"):
        load_config(None, ["population.fitness.source=deterministic"])
    with pytest.raises(ConfigError, match="population.fitness.episodes must be > 0"):
        load_config(None, ["population.fitness.episodes=0"])


def small_population(
    seed: int = 0, env: tuple[str, ...] = ("env.name=halfcheetah", "env.kwargs={max_episode_steps: 30}")
):
    cfg = load_config(
        None,
        [*env, "population.size=3", "ppo.hidden=[16,16]", f"seed={seed}", "train.total_env_steps=1000"],
    )
    env = make_env(cfg.env.name, num_envs=3, seed=cfg.seed, **env_kwargs(cfg))
    algo = build_algorithm(cfg, env)
    env.close()
    # a non-trivial observation normalizer per member, so that routing members to envs matters
    algo.normalizer.update(torch.randn(3, 64, algo.obs_dim) * torch.tensor([1.0, 3.0, 0.5]).view(3, 1, 1))
    return cfg, algo


@torch.no_grad()
def test_each_member_is_scored_on_its_own_deterministic_episodes():
    """Oracle: member m's exported policy (``member_module``, the normalizer folded in) stepped by
    hand in member m's block of envs gives the returns the evaluator reports for m."""
    cfg, algo = small_population()
    episodes = 2
    seed = fitness_seed(0, 5)
    got = DeterministicFitness(algo, cfg, episodes, env_seed=0, evolution=lambda: 5)()
    env = make_env(cfg.env.name, num_envs=3 * episodes, seed=seed, **env_kwargs(cfg))
    td = env.reset()
    policies = [member_module(algo, m) for m in range(3)]
    total = torch.zeros(3 * episodes, dtype=torch.float64)
    for _ in range(30):
        obs = td["observation"].reshape(3, episodes, -1)
        td["action"] = torch.cat([policies[m](obs[m]) for m in range(3)])
        td = env.step(td)
        total += td["next", "reward"].flatten().double()
        td = td["next"]
    expected = total.reshape(3, episodes).mean(1)
    # float32 episode sums and the folded normalizer against a float64 sum: 1e-4 relative
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-4)
    assert len(set(got.tolist())) == 3  # the members' scores differ


def tensors(tree, prefix=()):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from tensors(v, prefix + (k,))
    elif isinstance(tree, torch.Tensor):
        yield prefix, tree.clone()


def test_evaluation_changes_neither_the_population_nor_the_rng_streams():
    cfg, algo = small_population()
    before = dict(tensors(algo.state_dict()))
    before_rng = rng_state()
    DeterministicFitness(algo, cfg, 2, env_seed=0, evolution=lambda: 0)()
    after_rng = rng_state()
    assert torch.equal(before_rng["torch"], after_rng["torch"])
    assert before_rng["python"] == after_rng["python"]
    after = dict(tensors(algo.state_dict()))
    assert before.keys() == after.keys() and len(before) > 10  # weights, moments, normalizer, hyperparameters
    for key, value in before.items():
        assert torch.equal(value, after[key]), key


def test_each_evolution_draws_new_episode_seeds_and_every_rank_the_same():
    assert fitness_seed(7, 0) != fitness_seed(7, 1)
    assert fitness_seed(0, 3) == fitness_seed(0, 3)
    cfg, algo = small_population()
    a = DeterministicFitness(algo, cfg, 2, env_seed=0, evolution=lambda: 0)()
    b = DeterministicFitness(algo, cfg, 2, env_seed=0, evolution=lambda: 0)()
    c = DeterministicFitness(algo, cfg, 2, env_seed=0, evolution=lambda: 1)()
    assert torch.equal(a, b) and not torch.equal(a, c)
    rates, returns = evaluate_members(algo, cfg, 2, seed=fitness_seed(0, 0))
    assert rates is None and torch.allclose(returns.double(), a)


EVALUATION_ENVS = {
    "engine": ("env.name=halfcheetah", "env.kwargs={max_episode_steps: 30}"),
    # task state that episodes change: the terrain curriculum's levels
    "engine_curriculum": (
        "env.name=quadruped_terrain",
        "env.kwargs={nthread: 1, episode_length_s: 0.4, max_init_level: 2, terrain: {num_levels: 3, tile_size: 2.0, border: 1.0}}",
    ),
    "gym": ("env.name=gym:Pendulum-v1", "env.kwargs={max_episode_steps: 30}"),
}


@pytest.mark.parametrize("kind", list(EVALUATION_ENVS))
def test_the_evaluation_envs_are_built_once_and_play_what_fresh_envs_play(kind):
    """Each evolution's evaluation reuses the run's evaluation envs (built at the first one), and
    its returns are bit-identical to those of envs built fresh with that evolution's seed."""
    cfg, algo = small_population(env=EVALUATION_ENVS[kind])
    evolution = [0]
    fitness = DeterministicFitness(algo, cfg, 2, env_seed=0, evolution=lambda: evolution[0])
    seen = []
    for evolution[0] in (0, 1, 2):
        got = fitness()
        _, fresh = evaluate_members(algo, cfg, 2, seed=fitness_seed(0, evolution[0]))  # envs built for the call
        assert torch.equal(got, fresh.double()), (evolution[0], got, fresh)
        seen.append(got)
        with torch.no_grad():  # the members change between evolutions, as training changes them
            for p in algo.params.values(True, True):
                p.add_(0.01)
    assert fitness.envs.builds == 1
    assert not torch.equal(seen[0], seen[1])  # other seeds and weights: other episodes


def test_envs_that_cannot_be_reseeded_alike_are_built_for_each_seed(monkeypatch):
    """dm_control fixes its seeds when an env is built: its evaluation envs are built anew."""
    cfg, _ = small_population()
    cfg.env.name, cfg.env.kwargs = "dmc:cheetah-run", {}
    envs = EvaluationEnvs(cfg, 2)
    try:
        a = envs.seeded(1)
        b = envs.seeded(2)
        assert a is not b and envs.builds == 2
    finally:
        envs.close()


@pytest.mark.parametrize("physics", ["mjbatch", "warp"])
def test_the_evaluation_envs_are_built_on_the_training_device_and_physics(physics, monkeypatch):
    """A GPU run's evaluation steps its own device and physics, not a fresh CPU engine: the
    evaluation's env gets the training envs' device and backend (checked here on the CPU; with
    ``warp`` the spy stops before MuJoCo Warp would be needed)."""
    import pbrl_torchrl.envs

    cfg, algo = small_population()
    cfg.env.physics = physics
    real, calls = pbrl_torchrl.envs.make_env, []

    class Stop(Exception):
        pass

    def spy(name, **kwargs):
        calls.append(kwargs)
        if physics == "warp":
            raise Stop
        return real(name, **kwargs)

    monkeypatch.setattr(pbrl_torchrl.envs, "make_env", spy)
    try:
        _, returns = evaluate_members(algo, cfg, 2, seed=3)
    except Stop:
        returns = None
    assert calls[0]["device"] == cfg.env.device and calls[0]["num_envs"] == 3 * 2 and calls[0]["seed"] == 3
    assert calls[0].get("backend", "mjbatch") == physics
    if physics == "mjbatch":
        assert returns.device.type == "cpu" and returns.dtype == torch.float64 and returns.shape == (3,)


def test_every_shipped_recipe_ranks_by_deterministic_episodes():
    """The package's default and every recipe's: fitness from deterministic episodes, with the
    episode count the recipe chose from the measured cost (docs/benchmarks.md)."""
    from pbrl_torchrl.recipes.catalog import recipe_names, recipe_path

    names = [n for n in recipe_names() if not n.startswith("protocols/")]
    assert len(names) >= 28 and load_config(None).population.fitness.source == "evaluation"
    for name in names:
        fitness = load_config(recipe_path(name)).population.fitness
        assert fitness.source == "evaluation" and 1 <= fitness.episodes <= 16, (name, fitness)

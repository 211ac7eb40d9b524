"""Deployment: export round-trip (same actions as the live member), best/worst selection, evaluate table."""

import json
import subprocess
import sys

import pytest
import torch

from pbrl_torchrl.checkpoint import CheckpointManager
from pbrl_torchrl.deploy import format_table, load_exported
from pbrl_torchrl.deploy.cli import evaluate_main, export_main
from pbrl_torchrl.deploy.export import rank_members
from pbrl_torchrl.envs import make_env
from pbrl_torchrl.recipes.builders import build_ppo, env_dims, env_kwargs
from pbrl_torchrl.recipes.config import config_to_dict, load_config


def _dims(cfg) -> tuple[int, int]:
    """(observation, action) sizes of the recipe's task variant (the CPU Franka recipe observes 25)."""
    return env_dims(make_env(cfg.env.name, num_envs=1, seed=0, **env_kwargs(cfg)))


@pytest.fixture
def run_dir(tmp_path):
    cfg = load_config("configs/ppo/franka_nut_pick_cpu.yaml", overrides=["ppo.hidden=[32,16]"])
    obs_dim, act_dim = _dims(cfg)
    ppo, _ = build_ppo(cfg, obs_dim, act_dim)
    g = torch.Generator().manual_seed(0)
    ppo.normalizer.state["mean"].copy_(torch.randn(2, obs_dim, generator=g, dtype=torch.float64))
    ppo.normalizer.state["var"].copy_(torch.rand(2, obs_dim, generator=g, dtype=torch.float64) + 0.1)
    ppo.normalizer.state["count"].fill_(100.0)
    state = {"format": "test", "algorithm_name": "ppo", "config": config_to_dict(cfg), "algorithm": ppo.state_dict()}
    CheckpointManager(tmp_path / "checkpoints").save(state, iteration=1, env_steps=100)
    return tmp_path, ppo


def test_export_round_trip_matches_live_member(run_dir, tmp_path):
    path, ppo = run_dir
    out = tmp_path / "m1.pt2"
    assert export_main([str(path), "--member", "1", "--out", str(out)]) == 0
    policy, meta = load_exported(out)
    assert meta["member"] == 1 and meta["env"] == "franka_nut_pick" and meta["obs_dim"] == ppo.obs_dim
    obs = 3 * torch.randn(2, 5, ppo.obs_dim, generator=torch.Generator().manual_seed(1))
    from tensordict import TensorDict

    live = ppo.policy(deterministic=True)(TensorDict({"observation": obs.clone()}, [2, 5]))["action"]
    torch.testing.assert_close(policy(obs[1]), live[1], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(policy(obs[0]), live[0], atol=1e-3)  # it is member 1, not member 0
    assert policy(obs[1][:1]).shape == (1, 7)  # dynamic batch


def test_exported_file_loads_without_pbrl(run_dir, tmp_path):
    path, ppo = run_dir
    out = tmp_path / "m0.pt2"
    export_main([str(path), "--member", "0", "--out", str(out)])
    code = (
        "import sys, torch; sys.modules['pbrl_torchrl'] = None; sys.modules['torchrl'] = None; "
        f"m = torch.export.load({str(out)!r}).module(); print(tuple(m(torch.zeros(3, {ppo.obs_dim})).shape))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
    )  # a loaded machine is slow to start torch
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "(3, 7)"


def test_best_worst_export_and_deployment_table(run_dir, tmp_path, capsys):
    path, _ = run_dir
    best, worst = tmp_path / "best.pt2", tmp_path / "worst.pt2"
    assert export_main([str(path), "--member", "best", "--episodes", "2", "--out", str(best)]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["agent"] == "best" and len(info["sim_success_rates"]) == 2
    export_main([str(path), "--member", "worst", "--episodes", "2", "--out", str(worst)])
    capsys.readouterr()
    assert evaluate_main([str(best), str(worst), "--trials", "3"]) == 0
    table = capsys.readouterr().out
    assert "| Algorithm" in table and "Successful trials" in table and "Success rate" in table
    assert table.count("/3 ") == 2 and "best" in table and "worst" in table


def test_format_table():
    t = format_table([{"algorithm": "PBRL-PPO", "agent": "best", "successes": 27, "trials": 30}])
    assert t.splitlines()[2] == "| PBRL-PPO  | best  | 27/30             | 90.0%        |"


def test_rollout_view_writes_rrd(run_dir, tmp_path):
    import rerun as rr

    path, _ = run_dir
    out = tmp_path / "m0.pt2"
    export_main([str(path), "--member", "0", "--out", str(out)])
    assert evaluate_main([str(out), "--trials", "2", "--view", str(tmp_path / "views")]) == 0
    rrd = tmp_path / "views" / "m0.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 0
    rr.chunk.RrdReader(str(rrd)).stream().collect()  # a readable recording
    assert rrd.stat().st_size > 20_000  # geometry + 120 steps of transforms and scalars


@pytest.mark.parametrize("algorithm", ["sac", "ddpg"])
def test_offpolicy_export_round_trip_matches_live_member(algorithm, tmp_path):
    """SAC (tanh of the Gaussian mean) and DDPG (the actor) export like PPO: same actions as the
    live member's deterministic policy, normalization folded in."""
    from tensordict import TensorDict

    from pbrl_torchrl.recipes.algorithms import build_algorithm

    cfg = load_config(
        f"configs/{algorithm}/franka_nut_pick_cpu.yaml",
        overrides=[f"{algorithm}.hidden=[32,16]", "env.envs_per_member=2", f"{algorithm}.buffer_size=64"],
    )
    algo = build_algorithm(cfg, make_env("franka_nut_pick", num_envs=1, seed=0, **env_kwargs(cfg)))
    n_obs = algo.obs_dim
    g = torch.Generator().manual_seed(0)
    algo.normalizer.state["mean"].copy_(torch.randn(2, n_obs, generator=g, dtype=torch.float64))
    algo.normalizer.state["var"].copy_(torch.rand(2, n_obs, generator=g, dtype=torch.float64) + 0.1)
    algo.normalizer.state["count"].fill_(100.0)
    state = {
        "format": "test",
        "algorithm_name": algorithm,
        "config": config_to_dict(cfg),
        "algorithm": algo.state_dict(),
    }
    CheckpointManager(tmp_path / "checkpoints").save(state, iteration=1, env_steps=100)
    out = tmp_path / f"{algorithm}.pt2"
    assert export_main([str(tmp_path), "--member", "1", "--out", str(out)]) == 0
    policy, meta = load_exported(out)
    assert meta["algorithm"] == f"PBRL-{algorithm.upper()}" and meta["action_dim"] == 7
    obs = 3 * torch.randn(2, 5, n_obs, generator=torch.Generator().manual_seed(1))
    live = algo.policy(deterministic=True)(TensorDict({"observation": obs.clone()}, [2, 5]))["action"]
    torch.testing.assert_close(policy(obs[1]), live[1], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(policy(obs[0]), live[0], atol=1e-3)


@pytest.mark.parametrize("env_name", ["gym:Pendulum-v1", "halfcheetah"])
def test_best_and_worst_on_tasks_without_a_success_key_rank_by_evaluated_return(env_name, tmp_path, capsys):
    """gymnasium and engine envs have no success key: best/worst are the argmax/argmin of the mean
    deterministic return of the same evaluation (same seed), and the meta says so (no rates)."""
    from pbrl_torchrl.deploy.export import evaluate_members, population_from_state, rank_members
    from pbrl_torchrl.recipes.algorithms import build_algorithm

    cfg = load_config(
        None,
        [
            f"env.name={env_name}",
            "population.size=3",
            "ppo.hidden=[8]",
            "env.envs_per_member=2",
            "ppo.horizon=8",
            "ppo.minibatch_size=16",
        ]
        + (["env.kwargs={max_episode_steps: 20}"] if env_name == "halfcheetah" else []),
    )
    algo = build_algorithm(cfg, make_env(cfg.env.name, num_envs=1, seed=0, **env_kwargs(cfg)))
    state = {"format": "test", "algorithm_name": "ppo", "config": config_to_dict(cfg), "algorithm": algo.state_dict()}
    CheckpointManager(tmp_path / "checkpoints").save(state, iteration=1, env_steps=100)
    rates, returns = evaluate_members(population_from_state(config_to_dict(cfg), state)[1], cfg, 2, seed=0)
    assert rates is None and returns.shape == (3,) and len(set(returns.tolist())) == 3
    assert rank_members(rates, returns) == sorted(range(3), key=lambda i: float(returns[i]))
    for which, expected in (("best", int(returns.argmax())), ("worst", int(returns.argmin()))):
        assert (
            export_main([str(tmp_path), "--member", which, "--episodes", "2", "--out", str(tmp_path / f"{which}.pt2")])
            == 0
        )
        info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert info["member"] == expected and info["sim_success_rates"] is None
        assert info["sim_mean_returns"] == pytest.approx(returns.tolist())


def test_rank_members_uses_success_then_return():
    rates, returns = torch.tensor([1.0, 0.5, 1.0]), torch.tensor([3.0, 9.0, 5.0])
    assert rank_members(rates, returns) == [1, 0, 2]
    assert rank_members(None, returns) == [0, 2, 1]

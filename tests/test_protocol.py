"""The paper's protocol (variants x seeds) is expressible by config and runs end to end."""

from pathlib import Path

import pytest

from pbrl_torchrl.cli import main
from pbrl_torchrl.recipes.config import ConfigError
from pbrl_torchrl.recipes.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[1]


def test_paper_protocol_expands_to_the_paper_runs():
    runs = load_protocol(ROOT / "configs/protocols/paper_ppo_humanoid.yaml").configs()
    sizes = [(variant, cfg.population.size, cfg.population.evolve, cfg.seed) for variant, cfg in runs]
    assert sizes == [
        ("ppo_baseline", 8, False, 0),
        ("pbrl_p4", 4, True, 0),
        ("pbrl_p4", 4, True, 1000),  # SEED_STRIDE: no two runs share a member seed
        ("pbrl_p8", 8, True, 0),
        ("pbrl_p16", 16, True, 0),
    ]
    # every variant trains 8 agents in total except |P| = 16 (the paper's S = (8, 2, 1, 1))
    assert len({cfg.name for _, cfg in runs}) == len(runs)


def test_small_protocol_runs_and_plots(tmp_path, capsys):
    code = main(
        [
            "protocol",
            str(ROOT / "configs/protocols/pendulum_small.yaml"),
            f"train.run_dir={tmp_path}",
            "train.total_env_steps=1024",
            "train.progress=false",
            "env.envs_per_member=4",
            "ppo.minibatch_size=64",
            "--out",
            str(tmp_path / "plots"),
        ]
    )
    assert code == 0
    dirs = sorted(p.name for p in tmp_path.iterdir() if (p / "run.rrd").exists())
    assert dirs == ["pbrl_p2-s0", "pbrl_p2-s1000", "pbrl_p4-s0", "ppo_baseline-s0"]
    assert (tmp_path / "plots" / "episode_return.png").stat().st_size > 1000


def test_protocol_typo_fails_before_any_run(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        f"base: {ROOT / 'configs/ppo/pendulum.yaml'}\nvariants:\n  - {{name: a, overrides: [population.sise=4]}}\n"
    )
    with pytest.raises(ConfigError, match="did you mean 'population.size'"):
        load_protocol(bad).configs()
    bad.write_text("variants: []\n")
    with pytest.raises(ConfigError, match="needs 'base'"):
        load_protocol(bad)

"""PBRL-SAC and PBRL-DDPG learn Pendulum-v1 end to end through ``train()`` (collector, per-member
replay, n-step, PBT with replay-copying exploits, Rerun log): a population of 2 goes from random
(about -1200) to a mean return above -400 within a small budget (each test ~20-40 s on 2 cores)."""

import pytest

from pbrl_torchrl.logging import read_member_scalars
from pbrl_torchrl.recipes.config import load_config
from pbrl_torchrl.recipes.train import train

COMMON = [
    "population.size=2",
    "population.init=default",
    "env.envs_per_member=8",
    "population.n_start=2000",
    "population.n_evo=2000",
    "train.progress=false",
    "train.checkpoint_every=0",
    "train.threads=1",
    "population.hyperparameters.actor_lr.default=0.002",
    "population.hyperparameters.critic_lr.default=0.002",
]


def returns_of(summary):
    df = read_member_scalars(summary.run_dir / "run.rrd")
    return df[df.metric == "episode_return"].sort_values("env_steps"), df


def check_learning(summary, total, window, threshold=-400.0):
    returns, df = returns_of(summary)
    first = returns[returns.env_steps <= 1600].value.mean()  # first episode end (200 steps x 8 envs)
    last = returns[returns.env_steps > total - window].value.mean()
    assert first < -900, f"untrained return should be near random, got {first:.0f}"
    assert last > threshold, (
        f"mean return over the last {window} steps per member is {last:.0f}, not above {threshold:.0f}"
    )
    assert summary.evolutions >= 1
    for metric in ("loss_actor", "loss_qvalue", "q_value", "actor_lr", "critic_lr", "hp/actor_lr"):
        assert (df.metric == metric).any(), f"metric {metric} missing from the run log"
    return df


@pytest.mark.slow
def test_pbrl_sac_learns_pendulum(tmp_path):
    total = 9600
    cfg = load_config(
        "configs/sac/pendulum.yaml",
        COMMON
        + [
            f"train.total_env_steps={total}",
            f"train.run_dir={tmp_path}",
            "population.hyperparameters.target_entropy.default=-2.5",
        ],
    )
    df = check_learning(train(cfg), total, window=1600)
    assert (df.metric == "alpha").any() and (df.metric == "entropy").any()


@pytest.mark.slow
def test_pbrl_ddpg_learns_pendulum(tmp_path):
    total = 8000
    cfg = load_config(
        "configs/ddpg/pendulum.yaml", COMMON + [f"train.total_env_steps={total}", f"train.run_dir={tmp_path}"]
    )
    df = check_learning(train(cfg), total, window=1600)
    assert (df.metric == "sigma_min").any() and (df.metric == "hp/sigma_max").any()

"""Schedule replay: fresh agents follow a PBT member's hyperparameter schedule from its lineage, exactly."""

import csv
import json

import pytest
import yaml

from pbrl_torchrl.cli import main
from pbrl_torchrl.errors import ConfigError
from pbrl_torchrl.population.provenance import values_at
from pbrl_torchrl.recipes.config import config_to_dict, load_config
from pbrl_torchrl.recipes.replay import member_schedule, replay_config

KEYS = ("kl_threshold", "entropy_coeff", "actor_variance")


def hp(kl, ent, var):
    return dict(zip(KEYS, (kl, ent, var)))


# member 2's line: member 0 (initial) -> 1 at step 64 -> 0 at step 100 -> 2 at step 200; 32 steps per
# iteration, so 100 (inside an iteration) takes effect from the iteration that starts at 128
LINEAGE = [
    {
        "iteration": 2,
        "env_steps": 64,
        "child": 1,
        "parent": 0,
        "child_fitness": -900.0,
        "parent_fitness": -500.0,
        "old_hyperparameters": hp(0.015, 1e-3, 0.9),
        "new_hyperparameters": hp(0.0101, 5e-4, 0.61),
    },
    {
        "iteration": 3,
        "env_steps": 100,
        "child": 0,
        "parent": 1,
        "child_fitness": -800.0,
        "parent_fitness": -400.0,
        "old_hyperparameters": hp(0.012, 2e-4, 0.5),
        "new_hyperparameters": hp(0.0133, 5e-4, 0.45),
    },
    {
        "iteration": 6,
        "env_steps": 200,
        "child": 2,
        "parent": 0,
        "child_fitness": -700.0,
        "parent_fitness": -300.0,
        "old_hyperparameters": hp(0.009, 7e-4, 0.8),
        "new_hyperparameters": hp(0.0155, 5e-4, 0.37),
    },
]


@pytest.fixture
def source_run(tmp_path):
    cfg = load_config("configs/ppo/pendulum.yaml", ["population.size=3", "name=src", f"train.run_dir={tmp_path}"])
    run = tmp_path / "src"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))
    (run / "lineage.jsonl").write_text("".join(json.dumps(e) + "\n" for e in LINEAGE))
    (run / "summary.json").write_text(json.dumps({"best_member": 2}))
    return run


def test_the_replay_follows_the_schedule_at_every_iteration(source_run, tmp_path):
    index, history = member_schedule(source_run, "best")
    assert index == 2 and [s["from_env_steps"] for s in history["schedule"]] == [0, 64, 100, 200]
    assert history["ancestors"] == [0, 1, 0, 2]
    assert history["schedule"][0]["hyperparameters"] == hp(0.012, 2e-4, 0.5)  # member 0 before its first replacement
    code = main(
        [
            "replay",
            str(source_run),
            "--member",
            "best",
            "--seeds",
            "2",
            "env.envs_per_member=2",
            "ppo.horizon=16",
            "ppo.minibatch_size=32",
            "ppo.hidden=[16]",
            "train.total_env_steps=320",
            "train.logger=csv",
            "train.rollout_view=false",
            "train.progress=false",
            "population.fitness.source=training",
        ]
    )
    assert code == 0
    out = tmp_path / "src_replay_m2"
    saved = load_config(out / "config.yaml")
    assert saved.replay.schedule == history["schedule"] and not saved.population.evolve and saved.population.size == 2
    seen = {}
    with open(out / "members.csv") as f:
        for row in csv.DictReader(f):
            if row["metric"].startswith("hp/"):
                seen[(int(row["env_steps"]), int(row["member"]), row["metric"][3:])] = float(row["value"])
    steps = sorted({s for s, _, _ in seen})
    assert steps == list(range(32, 321, 32))  # every iteration logged
    for step in steps:  # a row at `step` shows the values the iteration that ended there trained with
        expected = values_at(history["schedule"], step - 32)
        for member in (0, 1):
            assert {k: seen[(step, member, k)] for k in KEYS} == expected, step
    # several changes were replayed: the root's values, then 64's, 100's (from 128) and 200's (from 224)
    assert len({tuple(seen[(s, 0, k)] for k in KEYS) for s in steps}) == 4


def test_replay_refuses_bad_input(source_run):
    with pytest.raises(ConfigError, match="seeds"):
        from argparse import Namespace

        from pbrl_torchrl.cli import _replay

        _replay(Namespace(run=str(source_run), member="best", seeds=0, overrides=[]))
    with pytest.raises(ConfigError, match="replay.run needs population.evolve=false"):
        load_config("configs/ppo/pendulum.yaml", [f"replay.run={source_run}"]).validate()
    with pytest.raises(ConfigError, match="no config.yaml"):
        replay_config(source_run.parent, "best", 2)


@pytest.mark.parametrize("task", ["ppo_halfcheetah", "sac_halfcheetah", "ppo_humanoid"])
def test_the_comparison_protocols_expand_and_their_replay_follows_pbrl_p8(task):
    from pbrl_torchrl.recipes.protocol import load_protocol

    runs = dict(load_protocol(f"configs/protocols/comparison_{task}.yaml").configs())
    assert set(runs) >= {"pbrl_p8", "pbrl_p8_evalfit", "pbrl_p8_pb2", "pbrl_p8_replay"}
    replay, source = runs["pbrl_p8_replay"], runs["pbrl_p8"]
    assert replay.replay.run == source.name and not replay.population.evolve and replay.population.size == 8
    assert replay.train.total_env_steps == source.train.total_env_steps and replay.env == source.env
    assert (
        runs["pbrl_p8_pb2"].population.mutation == "pb2"
        and runs["pbrl_p8_pb2"].population.fitness.source == "evaluation"
    )


def test_the_campaign_starts_a_replay_only_after_its_source(capsys):
    from pbrl_torchrl.experiments.campaign import CampaignRun, _next_ready

    def run(name, after=None):
        return CampaignRun(name, name, "t", "ppo", 8, after is None, "perturb", 0, after=after)

    source, replay, other = run("p8"), run("replay", after="p8"), run("random")
    runs = [replay, source, other]
    todo = list(runs)
    assert _next_ready(todo, runs, print) is source  # the replay waits although it is listed first
    source.status = "running"
    assert _next_ready(todo, runs, print) is other and _next_ready(todo, runs, print) is None
    source.status = "done"
    assert _next_ready(todo, runs, print) is replay and todo == []
    failed_source, orphan = run("q"), run("replay_q", after="q")
    failed_source.status = "failed"
    todo = [orphan]
    assert _next_ready(todo, [failed_source, orphan], print) is None and orphan.status == "failed"
    assert "replay_q: not started" in capsys.readouterr().out

"""A member's provenance (ancestors, hyperparameter schedule, exploits) from the lineage, and its
round trip through `pbrl export` / `pbrl evaluate`."""

import json

import pytest

from pbrl_torchrl.population.provenance import ProvenanceError, member_history, values_at


def event(steps, child, parent, old, new, cf=0.0, pf=1.0):
    return {
        "iteration": steps // 10,
        "env_steps": steps,
        "child": child,
        "parent": parent,
        "child_fitness": cf,
        "parent_fitness": pf,
        "old_hyperparameters": {"x": old},
        "new_hyperparameters": {"x": new},
    }


# 3 members, initial x = 1, 2, 3; member 2's line: 0 (x 1) -> 1 at 100 (x 1.1) -> 2 at 300 (x 1.2)
LINEAGE = [
    event(100, 1, 0, old=2.0, new=1.1),
    event(200, 0, 2, old=1.0, new=3.3),  # member 0 copies the old member 2: not on member 2's line after 300
    event(300, 2, 1, old=3.0, new=1.2),
    event(400, 1, 2, old=1.1, new=1.25),
]


def test_member_history_walks_the_line_back_to_its_root():
    h = member_history(LINEAGE, 2)
    assert h["ancestors"] == [0, 1, 2]
    assert [(s["from_env_steps"], s["member"], s["hyperparameters"]["x"]) for s in h["schedule"]] == [
        (0, 0, 1.0),
        (100, 1, 1.1),
        (300, 2, 1.2),
    ]
    assert [(e["env_steps"], e["child"], e["parent"]) for e in h["exploits"]] == [(100, 1, 0), (300, 2, 1)]
    assert [values_at(h["schedule"], s)["x"] for s in (0, 99, 100, 299, 300, 10_000)] == [1.0, 1.0, 1.1, 1.1, 1.2, 1.2]
    # member 1 at the end: 2's line up to 400, then its own mutated value
    h1 = member_history(LINEAGE, 1)
    assert h1["ancestors"] == [0, 1, 2, 1] and [s["hyperparameters"]["x"] for s in h1["schedule"]] == [
        1.0,
        1.1,
        1.2,
        1.25,
    ]


def test_a_root_never_replaced_needs_its_current_values():
    lineage = [event(100, 1, 0, old=2.0, new=1.1)]  # member 0 never replaced: its x is not in the lineage
    with pytest.raises(ProvenanceError, match="member 0"):
        member_history(lineage, 1)
    h = member_history(lineage, 1, {0: {"x": 1.0}, 1: {"x": 1.1}})
    assert [s["hyperparameters"]["x"] for s in h["schedule"]] == [1.0, 1.1]
    assert member_history([], 0, {0: {"x": 5.0}})["schedule"] == [
        {"from_env_steps": 0, "member": 0, "hyperparameters": {"x": 5.0}}
    ]


@pytest.fixture
def run_with_lineage(tmp_path):
    from pbrl_torchrl.checkpoint import CheckpointManager
    from pbrl_torchrl.recipes.builders import build_ppo
    from pbrl_torchrl.recipes.config import config_to_dict, load_config

    cfg = load_config("configs/ppo/pendulum.yaml", overrides=["population.size=3", "ppo.hidden=[16]"])
    ppo, space = build_ppo(cfg, 3, 1)
    names = space.names
    lineage = []
    for e in LINEAGE:  # the same line, over the algorithm's own keys
        lineage.append(
            {
                **e,
                "old_hyperparameters": {k: e["old_hyperparameters"]["x"] * (i + 1) for i, k in enumerate(names)},
                "new_hyperparameters": {k: e["new_hyperparameters"]["x"] * (i + 1) for i, k in enumerate(names)},
            }
        )
    state = {
        "format": "test",
        "algorithm_name": "ppo",
        "config": config_to_dict(cfg),
        "algorithm": ppo.state_dict(),
        "pbt": {"lineage": lineage},
    }
    CheckpointManager(tmp_path / "run" / "checkpoints").save(state, iteration=1, env_steps=400)
    return tmp_path / "run", lineage


def test_export_stores_the_members_provenance_and_evaluate_prints_it(run_with_lineage, tmp_path, capsys, monkeypatch):
    from pbrl_torchrl.deploy import cli
    from pbrl_torchrl.deploy.export import load_exported

    run, lineage = run_with_lineage
    out = tmp_path / "m2.pt2"
    assert cli.export_main([str(run), "--member", "2", "--out", str(out)]) == 0
    _, meta = load_exported(out)
    assert meta["provenance"] == json.loads(json.dumps(member_history(lineage, 2)))
    assert meta["provenance"]["ancestors"] == [0, 1, 2]
    capsys.readouterr()
    cli.print_provenance(str(out), meta)
    printed = capsys.readouterr().out
    assert "lineage of member 2: member 0 -> member 1 -> member 2" in printed
    assert (
        "at env step 300: member 2 (fitness 0) <- member 1 (fitness 1)" in printed
        and "from env step 100 (member 1)" in printed
    )
    # a line too long for meta.json goes into a sidecar file beside the policy
    monkeypatch.setattr(cli, "PROVENANCE_IN_FILE_BYTES", 10)
    big = tmp_path / "m1.pt2"
    assert cli.export_main([str(run), "--member", "1", "--out", str(big)]) == 0
    _, meta = load_exported(big)
    assert "provenance" not in meta and meta["provenance_file"] == "m1.pt2.provenance.json"
    assert json.loads((tmp_path / "m1.pt2.provenance.json").read_text()) == json.loads(
        json.dumps(member_history(lineage, 1))
    )
    capsys.readouterr()
    cli.print_provenance(str(big), meta)
    assert "lineage of member 1: member 0 -> member 1 -> member 2 -> member 1" in capsys.readouterr().out

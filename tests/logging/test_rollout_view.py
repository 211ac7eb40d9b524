"""Rollout views in the run's own .rrd: the best member's episode drawn beside the learning curves."""

import collections
import json
import math
import warnings

import rerun as rr
import torch

from pbrl_torchrl.checkpoint import CheckpointManager
from pbrl_torchrl.logging.readback import read_events
from pbrl_torchrl.recipes.config import load_config
from pbrl_torchrl.recipes.train import train


def _rollout_rows(path) -> collections.Counter:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = rr.chunk.RrdReader(str(path))
        store = reader.stream(store=reader.recordings()[0]).collect()
    rows = collections.Counter()
    for chunk in store.stream():
        parts = chunk.entity_path.split("/")
        if chunk.entity_path.startswith("/rollout/"):
            depth = 5 if parts[4:5] == ["joint_transforms"] else 4  # per-step joint transforms vs the rest
            rows["/".join(parts[:depth])] += chunk.num_rows
    return rows


def _tiny(tmp_path, name, *overrides):
    cfg = load_config(
        "configs/ppo/halfcheetah.yaml",
        overrides=[
            "env.name=halfcheetah",
            "population.size=2",
            "env.envs_per_member=4",
            "ppo.horizon=16",
            "ppo.minibatch_size=32",
            "ppo.hidden=[16]",
            "train.total_env_steps=256",
            "train.progress=false",
            "train.threads=1",
            "train.checkpoint_every=0",
            f"train.run_dir={tmp_path}",
            f"name={name}",
            *overrides,
        ],
    )
    return train(cfg)


def test_run_rrd_holds_the_best_members_rollout(tmp_path):
    summary = _tiny(tmp_path, "view", "train.view_steps=30", "train.view_every=2")
    rows = _rollout_rows(summary.run_dir / "run.rrd")
    # views at iterations 2 (view_every) and 4 (end of run), each 31 configurations x 9 joints
    for it in (2, 4):
        assert rows[f"/rollout/it{it}/robot/joint_transforms"] == 31 * 9, rows
        assert rows[f"/rollout/it{it}/robot"] > 0  # geometry, logged once
        assert rows[f"/rollout/it{it}/reward"] == 30
        assert rows[f"/rollout/it{it}/reward_terms"] == 2 * 30  # forward and ctrl
    assert not any(k.startswith("/rollout/it1/") or k.startswith("/rollout/it3/") for k in rows)
    events = read_events(summary.run_dir / "run.rrd")
    texts = [t for t in events["text"] if t.startswith("rollout view")]
    assert len(texts) == 2 and f"member {summary.best_member}" in texts[-1] and "rollout/it4" in texts[-1]


def test_views_do_not_change_training(tmp_path):
    evolve = ["population.n_start=64", "population.n_evo=64", "env.kwargs={max_episode_steps: 24}"]
    with_views = _tiny(tmp_path, "a", "train.view_steps=10", "train.view_every=1", *evolve)
    without = _tiny(tmp_path, "b", "train.rollout_view=false", "train.view_every=1", *evolve)
    assert with_views.evolutions == without.evolutions >= 2
    assert all(math.isfinite(f) for f in with_views.fitness)  # 24-step episodes: a real ranking
    assert _rollout_rows(without.run_dir / "run.rrd") == collections.Counter()
    _, a = CheckpointManager(with_views.run_dir / "checkpoints").load_latest()
    _, b = CheckpointManager(without.run_dir / "checkpoints").load_latest()
    # weights, optimizers, normalizers, PBT state, process RNGs, env state
    la = _tensors({k: a[k] for k in ("algorithm", "pbt", "rng", "env")})
    lb = _tensors({k: b[k] for k in ("algorithm", "pbt", "rng", "env")})
    assert la.keys() == lb.keys() and len(la) > 10
    assert json.dumps(a["pbt"]["lineage"]) == json.dumps(b["pbt"]["lineage"])  # NaN-safe
    assert a["rng"]["python"] == b["rng"]["python"]
    for key in la:
        torch.testing.assert_close(la[key], lb[key], rtol=0, atol=0, equal_nan=True, msg=key)


def _tensors(tree, prefix="") -> dict:
    if isinstance(tree, torch.Tensor):
        return {prefix: tree}
    if isinstance(tree, dict):
        return {k: v for key, value in tree.items() for k, v in _tensors(value, f"{prefix}/{key}").items()}
    return {}


def test_gym_runs_have_no_view(tmp_path):
    cfg = load_config(
        "configs/ppo/pendulum.yaml",
        overrides=[
            "population.size=2",
            "env.envs_per_member=2",
            "ppo.horizon=16",
            "ppo.minibatch_size=16",
            "train.total_env_steps=32",
            "train.progress=false",
            "train.checkpoint_every=0",
            f"train.run_dir={tmp_path}",
        ],
    )
    summary = train(cfg)
    assert _rollout_rows(summary.run_dir / "run.rrd") == collections.Counter()


def test_quadruped_rollout_draws_terrain_and_robot(tmp_path):
    from pbrl_torchrl.envs import make_env
    from pbrl_torchrl.logging.rollout import log_rollout

    env = make_env(
        "quadruped_terrain",
        num_envs=1,
        seed=0,
        nthread=1,
        action_mode="unit",
        terrain=dict(num_levels=2, tile_size=2.0, border=1.0),
    )
    rec = rr.RecordingStream("pbrl-test", recording_id="quadruped-view")
    rec.save(str(tmp_path / "q.rrd"))
    summary = log_rollout(rec, lambda obs: torch.zeros(obs.shape[0], 12), env, path="rollout/q", steps=20)
    rec.flush()
    rec.disconnect()
    rows = _rollout_rows(tmp_path / "q.rrd")
    assert rows["/rollout/q/terrain"] == 1 and rows["/rollout/q/robot/joint_transforms"] == 21 * 13
    assert summary.steps == 20 and not summary.done and "terrain_level" in summary.info


def test_a_failing_view_is_reported_and_training_goes_on(tmp_path, monkeypatch):
    import pbrl_torchrl.logging.rollout as rollout

    def broken(*args, **kwargs):
        raise OSError("read-only asset directory")

    monkeypatch.setattr(rollout, "log_rollout", broken)
    summary = _tiny(tmp_path, "broken", "train.view_every=2")
    assert summary.iterations == 4 and (summary.run_dir / "summary.json").is_file()
    events = read_events(summary.run_dir / "run.rrd")
    warn = events[events["text"].str.startswith("rollout view failed")]
    assert len(warn) == 2 and set(warn["level"]) == {"WARN"} and "read-only asset directory" in warn["text"].iloc[0]


def test_resumed_segment_keeps_the_earlier_views_in_its_layout(tmp_path, monkeypatch):
    from pbrl_torchrl.logging.rerun_logger import RunLogger
    from pbrl_torchrl.logging.segments import rollout_paths
    from pbrl_torchrl.recipes.train import resume

    first = _tiny(tmp_path, "seg", "train.view_steps=5", "train.checkpoint_every=2")
    assert rollout_paths(first.run_dir / "run.rrd") == ["/rollout/it4"]
    added = []
    original = RunLogger.add_rollout
    monkeypatch.setattr(RunLogger, "add_rollout", lambda self, p: (added.append(p), original(self, p))[1])
    resume(first.run_dir, ["train.total_env_steps=384"])
    assert added == ["/rollout/it4", "rollout/it6"]  # the earlier view, then this segment's own
    assert rollout_paths(first.run_dir / "run.1.rrd") == ["/rollout/it6"]

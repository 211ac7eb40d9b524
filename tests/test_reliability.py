"""Checkpoints, resume, crash safety, corrupt input and whole-population failure."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pbrl_torchrl.checkpoint import CheckpointError, CheckpointManager, sha256_file
from pbrl_torchrl.logging import read_member_scalars, recording_id
from pbrl_torchrl.objectives.ppo import PopulationPPO
from pbrl_torchrl.recipes.config import ConfigError, load_config
from pbrl_torchrl.recipes.train import PopulationFailedError, resume, train

ROOT = Path(__file__).resolve().parents[1]
SMALL = [
    "env.envs_per_member=4",
    "ppo.horizon=64",
    "ppo.minibatch_size=64",
    "ppo.hidden=[16,16]",
    "train.progress=false",
    "population.n_start=256",
    "population.n_evo=256",
    "train.checkpoint_every=1",
]


def small_run(tmp_path, steps, *extra, name="r"):
    return load_config(
        ROOT / "configs/ppo/pendulum.yaml",
        SMALL + [f"train.total_env_steps={steps}", f"train.run_dir={tmp_path}", f"name={name}", *extra],
    )


def test_checkpoints_rotate_and_resume_continues_the_same_recording(tmp_path, monkeypatch):
    first = train(small_run(tmp_path, 1024))
    run = first.run_dir
    manager = CheckpointManager(run / "checkpoints")
    assert [e["iteration"] for e in manager.entries()] == [2, 3, 4]  # newest 3 of 4 kept
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "ckpt-000000002.pt",
        "ckpt-000000003.pt",
        "ckpt-000000004.pt",
        "manifest.json",
    ]
    _, state = manager.load_latest()
    saved = state["algorithm"]["params"]
    loaded = {}
    original = PopulationPPO.load_state_dict

    def spy(self, saved_state):
        original(self, saved_state)
        loaded["params"] = self.params.clone()

    monkeypatch.setattr(PopulationPPO, "load_state_dict", spy)
    second = resume(run, ["train.total_env_steps=2048"])
    assert second.iterations == 8 and second.env_steps_per_member == 2048
    assert (run / "run.1.rrd").exists() and recording_id(run / "run.rrd") == recording_id(run / "run.1.rrd")
    df = read_member_scalars([run / "run.rrd", run / "run.1.rrd"])
    assert sorted(df[df.metric == "lr"].iteration.unique().tolist()) == list(range(1, 9))
    # the resumed population starts from the newest checkpoint's values (not a fresh init, not an older one)
    weight = ("actor_network_params", "module", "0", "module", "0", "0", "weight")
    node = saved
    for part in weight:
        node = node[part]
    assert node.shape[0] == 4 and torch.equal(loaded["params"][weight], node)  # stacked over members
    assert [e["iteration"] for e in manager.entries()] == [6, 7, 8]  # the resume rotates too


def test_resume_restores_population_state_exactly(tmp_path, monkeypatch):
    run = train(small_run(tmp_path, 512)).run_dir
    _, state = CheckpointManager(run / "checkpoints").load_latest()
    captured = {}
    original = PopulationPPO.load_state_dict

    def spy(self, saved):
        original(self, saved)
        captured["params"] = self.params.clone()
        captured["adam"] = self.optimizer.state.clone()
        captured["hp"] = self.hyperparameters.clone()

    monkeypatch.setattr(PopulationPPO, "load_state_dict", spy)
    resume(run, ["train.total_env_steps=768"])
    for key, value in captured["params"].items(True, True):
        node = state["algorithm"]["params"]
        for part in key if isinstance(key, tuple) else (key,):
            node = node[part]
        assert torch.equal(value, node), key
    assert torch.equal(captured["adam"]["step"], state["algorithm"]["optimizer"]["step"])
    assert torch.equal(captured["adam"]["lr"], state["algorithm"]["optimizer"]["lr"])
    assert torch.equal(captured["hp"]["actor_variance"], state["algorithm"]["hyperparameters"]["actor_variance"])


def corrupt_setup(tmp_path):
    run = train(small_run(tmp_path, 256)).run_dir
    manager = CheckpointManager(run / "checkpoints")
    return run, manager, run / "checkpoints" / manager.entries()[-1]["file"]


def test_truncated_checkpoint_is_refused(tmp_path):
    run, _, path = corrupt_setup(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or altered"):
        resume(run)


def test_tampered_checkpoint_is_refused(tmp_path):
    run, _, path = corrupt_setup(tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256"):
        resume(run)


def test_missing_checkpoint_and_missing_run_are_named(tmp_path):
    run, _, path = corrupt_setup(tmp_path)
    path.unlink()
    with pytest.raises(CheckpointError, match="named by the manifest is missing"):
        resume(run)
    (run / "checkpoints" / "manifest.json").unlink()
    # no manifest and no checkpoint file left: nothing was learned that could be lost, so the run starts over
    assert resume(run).iterations == 1
    with pytest.raises(CheckpointError, match="not a run directory"):
        resume(tmp_path / "nope")


@pytest.mark.parametrize(
    "edit,message",
    [
        (("population", "size", 8), "population.size: checkpoint 4 vs run 8"),
        (("env", "name", "gym:MountainCarContinuous-v0"), "env.name"),
        (("ppo", "hidden", [32, 32]), "ppo.hidden"),
    ],
)
def test_incompatible_config_is_refused(tmp_path, edit, message):
    import yaml

    run, _, _ = corrupt_setup(tmp_path)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    section, key, value = edit
    cfg[section][key] = value
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(CheckpointError, match="incompatible run: .*" + message.replace("[", "\\[").replace("]", "\\]")):
        resume(run)


def test_checkpoint_with_wrong_shapes_or_algorithm_is_refused(tmp_path):
    run, manager, path = corrupt_setup(tmp_path)
    state = torch.load(path, weights_only=True)
    state["config"]["population"]["size"] = 4  # claims compatibility...
    w = state["algorithm"]["params"]["actor_network_params"]["module"]["0"]["module"]["0"]["0"]
    w["weight"] = torch.zeros(4, 16, 5)  # ...but was trained on 5-d observations
    manager.save(state, iteration=99, env_steps=0)
    with pytest.raises(CheckpointError, match="does not fit this run's ppo population: .*shape"):
        resume(run)
    state["format"] = "something.else"
    manager.save(state, iteration=100, env_steps=0)
    with pytest.raises(CheckpointError, match="not a pbrl_torchrl run checkpoint"):
        resume(run)


class Payload:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/pbrl_pwned",))


def test_checkpoint_cannot_run_code(tmp_path):
    run, manager, _ = corrupt_setup(tmp_path)
    evil = run / "checkpoints" / "ckpt-000000050.pt"
    torch.save({"format": "pbrl_torchrl.run.v1", "x": Payload()}, evil)
    entries = manager.entries() + [
        {
            "file": evil.name,
            "iteration": 50,
            "env_steps": 0,
            "sha256": sha256_file(evil),
            "bytes": evil.stat().st_size,
            "written_at": 0,
        }
    ]
    manager._write_manifest(entries)
    Path("/tmp/pbrl_pwned").unlink(missing_ok=True)
    with pytest.raises(CheckpointError, match="cannot be loaded safely"):
        resume(run)
    assert not Path("/tmp/pbrl_pwned").exists()


def test_only_run_length_keys_change_on_resume(tmp_path):
    run, _, _ = corrupt_setup(tmp_path)
    with pytest.raises(ConfigError, match="cannot change 'population.size' when resuming"):
        resume(run, ["population.size=8"])


KILLER = r"""
import sys, time, torch
import pbrl_torchrl.checkpoint as ck
from pbrl_torchrl.recipes.config import load_config
from pbrl_torchrl.recipes.train import train
slow = float(sys.argv[3])
real_save = torch.save
def slow_save(obj, f):
    real_save(obj, f)
    f.flush()
    print("WRITING", flush=True)
    time.sleep(slow)   # the test kills the process here, mid-write, on some runs
ck.torch.save = slow_save
cfg = load_config(sys.argv[1], sys.argv[4:])
train(cfg)
"""


@pytest.mark.parametrize("kill_mid_write", [True, False])
def test_sigkill_at_any_point_then_resume_finishes(tmp_path, kill_mid_write):
    script = tmp_path / "killer.py"
    script.write_text(KILLER)
    overrides = SMALL + [f"train.run_dir={tmp_path}", "name=crash", "train.total_env_steps=4096"]
    proc = subprocess.Popen(
        [
            sys.executable,
            str(script),
            str(ROOT / "configs/ppo/pendulum.yaml"),
            "x",
            "2.0" if kill_mid_write else "0.0",
            *overrides,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    run = tmp_path / "crash"
    if kill_mid_write:
        writes = 0
        for line in proc.stdout:
            writes += line.startswith("WRITING")
            if writes == 3:  # third checkpoint is being written: its temp file exists, unrenamed
                break
    else:
        deadline = time.time() + 120
        while not (run / "checkpoints" / "manifest.json").exists() and time.time() < deadline:
            time.sleep(0.05)
        # somewhere later in training: a short random delay after the first checkpoint (a fixed
        # 0.7-1.7 s let a fast machine finish the whole run first, and the resume had nothing to do)
        time.sleep((hash(str(tmp_path)) % 100) / 200)
    assert proc.poll() is None, "the run finished before the kill: the test would check nothing"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = list((run / "checkpoints").glob(".*.tmp"))
    if kill_mid_write:
        assert partial, "the kill should have left a partial checkpoint behind"
    manager = CheckpointManager(run / "checkpoints")
    entries = manager.entries()
    assert entries, "no complete checkpoint before the kill"
    for e in entries:  # every listed checkpoint is complete and verifies
        manager.load(e)
    summary = resume(run)
    assert summary.env_steps_per_member == 4096
    assert not list((run / "checkpoints").glob(".*.tmp"))
    assert manager.entries()[-1]["iteration"] == 16


def test_whole_population_failure_stops_with_last_good_checkpoint(tmp_path, monkeypatch):
    original = PopulationPPO.prepare
    calls = {"n": 0}

    def poisoned(self, batch):
        calls["n"] += 1
        data = original(self, batch)
        if calls["n"] >= 3:
            data["advantage"] = torch.full_like(data["advantage"], float("nan"))
        return data

    monkeypatch.setattr(PopulationPPO, "prepare", poisoned)
    with pytest.raises(
        PopulationFailedError,
        match="every member of the population failed .* last good checkpoint is .*ckpt-000000002.pt",
    ):
        train(small_run(tmp_path, 2048, name="fail"))
    manager = CheckpointManager(tmp_path / "fail" / "checkpoints")
    entry, state = manager.load_latest()
    assert entry["iteration"] == 2
    assert not any(state["algorithm"]["faults"]["failed"].tolist())

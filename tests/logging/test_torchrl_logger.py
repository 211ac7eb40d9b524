"""RerunLogger: TorchRL's Logger interface -> RunLogger .rrd file -> readback, standalone and under Trainer."""

from __future__ import annotations

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rerun as rr
import torch
from torchrl.collectors import Collector
from torchrl.record.loggers import Logger
from torchrl.trainers import LogScalar, Trainer

from pbrl_torchrl.envs import make_env
from pbrl_torchrl.logging import RerunLogger, RunLogger, read_events, read_member_scalars, read_population_scalars
from pbrl_torchrl.objectives.ppo import PopulationPPO, PopulationPPOStepper, PPOSettings, ppo_hyperparameter_space
from pbrl_torchrl.objectives.spec import AlgorithmSpec


def _rerun_cli() -> str | None:
    cand = Path(sys.executable).parent / "rerun"
    return str(cand) if cand.exists() else shutil.which("rerun")


def _rows(path: Path) -> dict[str, list[dict]]:
    """Every row of the file, per entity, in time order (media are not in readback's tables)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        store = rr.chunk.RrdReader(str(path)).stream().collect()
    out: dict[str, list[dict]] = {}
    for chunk in store.stream():
        out.setdefault(chunk.entity_path, []).extend(chunk.to_record_batch().to_pylist())

    def order(r: dict) -> tuple:
        t = r.get("video_time")
        return r.get("iteration") or 0, 0.0 if t is None else t.total_seconds()

    return {e: sorted(rows, key=order) for e, rows in out.items()}


def _image(row: dict) -> np.ndarray:
    fmt = row["Image:format"][0]
    buf = np.asarray(row["Image:buffer"][0], dtype=np.uint8)
    return buf.reshape(fmt["height"], fmt["width"], -1)


def test_scalars_text_media_round_trip(tmp_path):
    lg = RerunLogger("exp", str(tmp_path), num_members=3, recording_id="rec-1", flush_every=2)
    assert isinstance(lg, Logger) and lg.path == tmp_path / "exp.rrd"
    lg.log_scalar("loss", 0.5, step=10)
    lg.log_scalar("loss", torch.tensor(0.25), step=20)
    lg.log_scalar("r_training", 1.5)  # no step: the call count, as CSVLogger does
    lg.log_scalar("r_training", 2.5)
    lg.log_scalar("('next', 'reward')", -1.0, step=30)  # LogScalar's default name for a tuple key
    lg.log_metrics({"eval/return": torch.tensor(7.0), "per_member": torch.tensor([1.0, 2.0, 3.0])}, step=30)
    lg.log_str("note", "hello", step=20)
    lg.log_hparams({"lr": 1e-3, "net": {"hidden": 64}})
    img = torch.arange(3 * 4 * 5, dtype=torch.uint8).reshape(3, 4, 5)  # C, H, W
    lg.log_image("frame", img, step=10)
    video = torch.randint(0, 255, (1, 3, 3, 4, 5), dtype=torch.uint8)  # N, T, C, H, W (VideoRecorder)
    lg.log_video("clip", video, step=20, fps=10)
    data = torch.tensor([0.0, 0.1, 0.2, 0.9, 1.0])
    lg.log_histogram("acts", data, step=20, bins=2)
    with pytest.raises(ValueError, match="num_members=3"):
        lg.log_scalar("bad", [1.0, 2.0], step=1)
    assert lg.metric_names["('next', 'reward')"] == "next_reward"
    lg.close()
    assert lg.run_logger.closed
    with pytest.raises(RuntimeError):
        lg.log_scalar("loss", 1.0, step=40)

    path = tmp_path / "exp.rrd"
    pop = read_population_scalars(path)
    expected = pd.DataFrame(
        [
            (30, 30, "eval/return", 7.0),
            (10, 10, "loss", 0.5),
            (20, 20, "loss", 0.25),
            (30, 30, "next_reward", -1.0),
            (0, 0, "r_training", 1.5),
            (1, 1, "r_training", 2.5),
        ],
        columns=["iteration", "env_steps", "metric", "value"],
    )
    pd.testing.assert_frame_equal(pop, expected)
    mem = read_member_scalars(path)
    assert mem[["iteration", "env_steps", "metric", "member", "value"]].values.tolist() == [
        [30, 30, "per_member", m, float(m + 1)] for m in range(3)
    ]
    ev = read_events(path)
    assert ev.values.tolist() == [[20, 20, "note: hello", "INFO"]]

    rows = _rows(path)
    hp = rows["/hparams"][0]["TextDocument:text"][0]
    assert "`lr`: 0.001" in hp and "`net.hidden`: 64" in hp
    (frame,) = rows["/images/frame"]
    assert (frame["iteration"], frame["env_steps"]) == (10, 10)
    np.testing.assert_array_equal(_image(frame), img.permute(1, 2, 0).numpy())
    clip = rows["/videos/clip/step_20"]
    assert [r["iteration"] for r in clip] == [20, 20, 20]
    assert [r["video_time"].total_seconds() for r in clip] == pytest.approx([0.0, 0.1, 0.2])
    for t in range(3):
        np.testing.assert_array_equal(_image(clip[t]), video[0, t].permute(1, 2, 0).numpy())
    (hist,) = rows["/histograms/acts"]
    values = hist["BarChart:values"][0]
    assert (hist["iteration"], values["shape"], values["buffer"]) == (20, [2], [3.0, 2.0])
    assert hist["BarChart:abscissa"][0]["buffer"] == pytest.approx([0.25, 0.75])
    assert hist["BarChart:widths"] == pytest.approx([0.5, 0.5])

    if _rerun_cli() is None:
        pytest.skip("the rows read back, but `rerun rrd verify` was not run: no rerun CLI next to python or on PATH")
    res = subprocess.run(
        [_rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60
    )  # the viewer's own loader
    assert res.returncode == 0, res.stdout + res.stderr


def test_wraps_a_run_logger_without_closing_it(tmp_path):
    path = tmp_path / "run.rrd"
    run = RunLogger(path, num_members=2, recording_id="pop")
    lg = RerunLogger.from_run_logger(run, step_map=lambda step: (step // 100, step))
    assert lg.exp_name == "run" and lg.path == path
    run.log_population_scalars(1, 100, {"best_fitness": 3.0})
    lg.log_scalar("r_training", 0.5, step=100)
    lg.log_scalar("lr", [1e-3, 2e-3], step=200)  # one value per member
    lg.close()
    assert not run.closed  # the population run owns its file
    run.log_population_scalars(2, 200, {"best_fitness": 4.0})
    run.close()
    pop = read_population_scalars(path)
    assert pop.values.tolist() == [
        [1, 100, "best_fitness", 3.0],
        [2, 200, "best_fitness", 4.0],
        [1, 100, "r_training", 0.5],
    ]
    mem = read_member_scalars(path)
    assert mem[["iteration", "env_steps", "member", "value"]].values.tolist() == [[2, 200, 0, 1e-3], [2, 200, 1, 2e-3]]


class _SpyLogger(RerunLogger):
    """Records what the Trainer hands the logger, to compare with the file."""

    def __init__(self, *args, **kwargs) -> None:
        self.calls: list[tuple[str, float, int]] = []
        super().__init__(*args, **kwargs)

    def log_scalar(self, name, value, step=None) -> None:
        if not isinstance(value, list):
            self.calls.append((name, float(np.asarray(value)), step))
        super().log_scalar(name, value, step)


def test_torchrl_trainer_logs_into_the_rrd(tmp_path):
    n, k, T, batches = 2, 2, 16, 2
    frames = n * k * T
    env = make_env("gym:Pendulum-v1", num_envs=n * k, seed=0)
    space = ppo_hyperparameter_space()
    ppo = PopulationPPO(
        AlgorithmSpec(
            n,
            3,
            1,
            PPOSettings(hidden=[8], minibatch_size=k * T, epochs=1),
            space.sample(n, torch.Generator().manual_seed(0)),
        )
    )
    collector = Collector(
        env, ppo.policy(), frames_per_batch=frames, total_frames=frames * batches, auto_register_policy_transforms=False
    )
    stepper = PopulationPPOStepper(ppo)
    logger = _SpyLogger("trainer", str(tmp_path), num_members=n)
    trainer = Trainer(
        collector=collector,
        total_frames=frames * batches,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=ppo.loss,
        optimization_stepper=stepper,
        progress_bar=False,
        log_interval=0,
        save_trainer_interval=10**9,
        logger=logger,
    )
    LogScalar(("next", "reward"), "r_training").register(trainer)
    # per-member metrics are skipped by Trainer._log (ndim > 0): log them as member scalars
    trainer.register_op("post_steps", lambda: logger.log_metrics(stepper.last_metrics, step=trainer.collected_frames))
    trainer.train()
    collector.shutdown()
    logger.close()

    path = tmp_path / "trainer.rrd"
    scalar_calls = logger.calls  # the per-member lists are not recorded
    names = {c[0] for c in scalar_calls}
    assert {"r_training", "r_training_std", "optim_steps", "loss_objective"} <= names
    # the Trainer logs every key once per batch at step = collected_frames
    assert sorted(c[2] for c in scalar_calls if c[0] == "r_training") == [frames * (b + 1) for b in range(batches)]
    expected = (
        pd.DataFrame(
            [(s, s, logger.metric_names[nm], v) for nm, v, s in scalar_calls],
            columns=["iteration", "env_steps", "metric", "value"],
        )
        .sort_values(["metric", "iteration"], kind="stable")
        .reset_index(drop=True)
    )
    pd.testing.assert_frame_equal(read_population_scalars(path), expected)

    mem = read_member_scalars(path)
    last = mem[mem["iteration"] == frames * batches]
    for key, vals in stepper.last_metrics.items():
        got = last[last["metric"] == logger.metric_names[key]].sort_values("member")["value"].tolist()
        assert got == vals.tolist(), key

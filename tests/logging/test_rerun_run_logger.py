"""RunLogger -> .rrd -> readback round trips, batching, killed writers.

No __init__.py in this folder on purpose: a test package named ``logging``
would shadow the standard library module.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rerun as rr
import torch

from pbrl_torchrl.logging import (
    RunLogger,
    compact_rrd,
    group_segments,
    next_segment_path,
    read_events,
    read_member_scalars,
    read_population_scalars,
    read_run,
    recording_id,
    segment_paths,
)

N = 3
ITERS = 12


def _member_values(it: int) -> dict[str, np.ndarray]:
    ret = np.array([10.0 * it + m + 0.25 for m in range(N)])
    ret[(it + 1) % N] = np.nan  # one member without a finished episode each iteration
    if it == 4:
        ret[:] = np.nan  # nobody finished: nothing logged for this metric at it=4
    return {
        "episode_return": ret,
        "kl": np.array([1e-3 * (it + 1) * (m + 1) for m in range(N)]),
        "hp/entropy_coeff": np.array([0.01 / (m + 1) + 1e-4 * it for m in range(N)]),
    }


def _expected_members(iters=range(ITERS), steps=lambda it: 1000 * it) -> pd.DataFrame:
    rows = []
    for it in iters:
        for metric, vals in _member_values(it).items():
            for m, v in enumerate(vals):
                if not np.isnan(v):
                    rows.append((it, steps(it), metric, m, float(v)))
    df = pd.DataFrame(rows, columns=["iteration", "env_steps", "metric", "member", "value"])
    return df.sort_values(["metric", "member", "iteration"]).reset_index(drop=True)


def _write_run(path: Path, flush_every: int = 5, recording_id: str = "run-a", iters=range(ITERS), offset=0.0):
    with RunLogger(path, N, recording_id=recording_id, flush_every=flush_every) as lg:
        for it in iters:
            vals = _member_values(it)
            # mix input types: torch float32 tensor, numpy float64, torch float64
            lg.log_member_scalars(
                it,
                1000 * it,
                {
                    "episode_return": torch.tensor(vals["episode_return"] + offset, dtype=torch.float32),
                    "kl": vals["kl"] + offset,
                    "hp/entropy_coeff": torch.tensor(vals["hp/entropy_coeff"] + offset, dtype=torch.float64),
                },
            )
            lg.log_population_scalars(
                it, 1000 * it, {"best_fitness": 10.0 * it + offset, "env_steps_per_s": 5e4 + it, "skip": np.nan}
            )
            if it % 4 == 3:
                lg.log_event(it, 1000 * it, f"exploit: m0 <- m2 at {it}", level="INFO")
        if len(iters):
            lg.log_event(iters[-1], 1000 * iters[-1], "done", level="warning")
    return lg


def test_member_scalars_round_trip_with_nans(tmp_path):
    path = tmp_path / "run.rrd"
    lg = _write_run(path)
    assert list(lg.metrics_seen) == ["episode_return", "kl", "hp/entropy_coeff"]
    assert lg.closed
    got = read_member_scalars(path)
    exp = _expected_members()
    assert list(got.columns) == ["iteration", "env_steps", "metric", "member", "value"]
    assert got["member"].dtype.kind == "i" and got["iteration"].dtype.kind == "i"
    # NaN cells are absent, not NaN rows
    assert not got["value"].isna().any()
    assert len(got) == len(exp)
    pd.testing.assert_frame_equal(got.drop(columns="value"), exp.drop(columns="value"))
    np.testing.assert_allclose(got["value"], exp["value"], rtol=1e-6)  # float32 inputs
    # the all-NaN iteration has no episode_return row at all
    assert not ((got["metric"] == "episode_return") & (got["iteration"] == 4)).any()


def test_population_scalars_and_events(tmp_path):
    path = tmp_path / "run.rrd"
    _write_run(path)
    pop = read_population_scalars(path)
    assert list(pop.columns) == ["iteration", "env_steps", "metric", "value"]
    assert set(pop["metric"]) == {"best_fitness", "env_steps_per_s"}  # "skip" was all NaN
    best = pop[pop["metric"] == "best_fitness"]
    np.testing.assert_array_equal(best["iteration"], np.arange(ITERS))
    np.testing.assert_array_equal(best["env_steps"], 1000 * np.arange(ITERS))
    np.testing.assert_allclose(best["value"], 10.0 * np.arange(ITERS))

    ev = read_events(path)
    assert list(ev.columns) == ["iteration", "env_steps", "text", "level"]
    assert ev["text"].tolist() == [
        "exploit: m0 <- m2 at 3",
        "exploit: m0 <- m2 at 7",
        "exploit: m0 <- m2 at 11",
        "done",
    ]
    assert ev["level"].tolist() == ["INFO", "INFO", "INFO", "WARN"]
    assert ev["iteration"].tolist() == [3, 7, 11, 11]
    assert recording_id(path) == "run-a"


def test_segments_concatenate_and_resume_truncates(tmp_path):
    first = tmp_path / "run.rrd"
    assert next_segment_path(first) == first
    _write_run(first, recording_id="seg")  # iterations 0..11
    second = next_segment_path(first)
    assert second == tmp_path / "run.1.rrd"
    _write_run(second, recording_id="seg", iters=range(8, 16), offset=0.5)  # resumed at 8
    assert next_segment_path(first) == tmp_path / "run.2.rrd"
    assert segment_paths(first) == [first, second]
    assert recording_id(second) == "seg"

    got = read_member_scalars([first, second])
    kl = got[(got["metric"] == "kl") & (got["member"] == 1)]
    np.testing.assert_array_equal(kl["iteration"], np.arange(16))  # no duplicates
    exp = np.array([1e-3 * (it + 1) * 2 + (0.5 if it >= 8 else 0.0) for it in range(16)])
    np.testing.assert_allclose(kl["value"], exp)  # 8..15 come from the resumed segment

    kept = read_member_scalars([first, second], overlap="keep")
    assert len(kept) == len(_expected_members()) + len(_expected_members(range(8, 16)))
    ev = read_events([first, second])
    assert ev["text"].tolist()[:2] == ["exploit: m0 <- m2 at 3", "exploit: m0 <- m2 at 7"]
    assert ev["text"].tolist()[-1] == "done" and ev["iteration"].tolist()[-1] == 15
    both = read_run([first, second])
    assert both["population"]["iteration"].max() == 15

    other = _write_run(tmp_path / "other.rrd", recording_id="other").path
    with pytest.raises(ValueError, match="recording id"):
        read_member_scalars([first, other])
    assert group_segments([first, other, second]) == {"seg": [first, second], "other": [other]}


def _member_chunks(path: Path) -> list:
    """Raw chunks as written (no compaction), temporal member chunks only."""
    stream = rr.chunk.RrdReader(str(path)).stream().filter(content="/members/**", is_static=False)
    return list(stream)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # reading the file while it is written
def test_batching_defers_and_batches(tmp_path):
    path = tmp_path / "run.rrd"
    lg = RunLogger(path, N, recording_id="b", flush_every=5)
    for it in range(5):
        lg.log_member_scalars(it, it, {"kl": np.full(N, float(it))})
    lg._rec.flush()  # rerun's own pipeline is drained: anything sent would now be in the file
    assert _member_chunks(path) == []
    assert read_member_scalars(path).empty
    assert lg.num_flushes == 0

    lg.log_member_scalars(5, 5, {"kl": np.full(N, 5.0)})  # 6th iteration triggers a flush of 0..4
    lg._rec.flush()
    got = read_member_scalars(path)
    assert sorted(set(got["iteration"])) == [0, 1, 2, 3, 4]
    for it in range(6, 20):
        lg.log_member_scalars(it, it, {"kl": np.full(N, float(it))})
    lg.close()
    chunks = _member_chunks(path)
    # 20 iterations / 5 per flush = 4 chunks per member series (unbatched would be 20)
    assert len(chunks) == 4 * N
    assert all(c.num_rows == 5 for c in chunks)
    assert len(read_member_scalars(path)) == 20 * N


def test_explicit_flush_and_validation(tmp_path):
    path = tmp_path / "run.rrd"
    with RunLogger(path, N, flush_every=1000) as lg:
        lg.log_member_scalars(0, 0, {"lr": torch.full((N,), 3e-4)})
        lg.flush()
        assert len(read_member_scalars(path)) == N
        with pytest.raises(ValueError, match="expected 3 values"):
            lg.log_member_scalars(1, 1, {"lr": np.zeros(N + 1)})
        with pytest.raises(ValueError, match="metric name"):
            lg.log_member_scalars(1, 1, {"bad name": np.zeros(N)})
        with pytest.raises(ValueError, match="member name"):
            lg.log_member_scalars(1, 1, {"x/m01": np.zeros(N)})
    with pytest.raises(RuntimeError):
        lg.log_event(2, 2, "after close")


def test_in_place_update_after_logging_is_not_seen(tmp_path):
    path = tmp_path / "run.rrd"
    lr = torch.full((N,), 1.0)
    with RunLogger(path, N) as lg:
        lg.log_member_scalars(0, 0, {"lr": lr})
        lr.mul_(2.0)  # e.g. adaptive lr updated in place before the flush
        lg.log_member_scalars(1, 10, {"lr": lr})
    got = read_member_scalars(path)
    assert got[got["member"] == 0]["value"].tolist() == [1.0, 2.0]


_KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from pbrl_torchrl.logging import RunLogger
    lg = RunLogger(sys.argv[1], 2, recording_id="killed", flush_every=1000)
    for it in range(7):
        lg.log_member_scalars(it, 10 * it, {"episode_return": np.array([it, -it], dtype=float)})
    lg.log_event(6, 60, "before kill")
    lg.flush()
    for it in range(7, 12):  # buffered, never flushed
        lg.log_member_scalars(it, 10 * it, {"episode_return": np.array([it, -it], dtype=float)})
    print("flushed", flush=True)
    time.sleep(60)
    """
)


def test_file_of_killed_writer_reads_back(tmp_path):
    path = tmp_path / "killed.rrd"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "flushed", line
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    got = read_member_scalars(path)
    assert sorted(set(got["iteration"])) == list(range(7))  # what was flushed, nothing else
    np.testing.assert_array_equal(got[got["member"] == 1]["value"], -np.arange(7.0))
    assert read_events(path)["text"].tolist() == ["before kill"]
    assert recording_id(path) == "killed"
    fixed = compact_rrd(path, tmp_path / "fixed.rrd")  # a killed file can be rewritten whole
    pd.testing.assert_frame_equal(read_member_scalars(fixed), got)


def test_disabled_rerun_is_a_quiet_no_op(tmp_path, monkeypatch):
    monkeypatch.setenv("RERUN", "off")  # a user who turned Rerun off
    path = tmp_path / "off.rrd"
    with pytest.warns(RuntimeWarning, match="Rerun is disabled"):
        lg = RunLogger(path, N, flush_every=1)
    assert not lg.enabled
    for it in range(3):
        lg.log_member_scalars(it, it, {"kl": np.zeros(N)})
        lg.log_population_scalars(it, it, {"best": 1.0})
        lg.log_event(it, it, "x")
    lg.flush()
    lg.close()
    assert list(lg.metrics_seen) == ["kl"]
    assert not path.exists()


def test_close_compact_keeps_data_and_merges_chunks(tmp_path):
    plain, packed = tmp_path / "plain.rrd", tmp_path / "packed.rrd"
    for path, compact in ((plain, False), (packed, True)):
        lg = RunLogger(path, N, recording_id="c", flush_every=2)
        for it in range(ITERS):
            lg.log_member_scalars(it, 1000 * it, _member_values(it))
            lg.log_event(it, 1000 * it, f"e{it}")
        lg.close(compact=compact)
    pd.testing.assert_frame_equal(read_member_scalars(packed), read_member_scalars(plain))
    pd.testing.assert_frame_equal(read_events(packed), read_events(plain))
    assert recording_id(packed) == "c"
    assert len(_member_chunks(packed)) == 3 * N  # one per series
    assert len(_member_chunks(plain)) > 5 * 3 * N  # one per series per flush (6 flushes)
    assert packed.stat().st_size < plain.stat().st_size
    assert rr.chunk.RrdReader(str(packed)).blueprints()  # rebuilt blueprint present


def _rerun_cli() -> str | None:
    import shutil

    cand = Path(sys.executable).parent / "rerun"
    return str(cand) if cand.exists() else shutil.which("rerun")


@pytest.mark.skipif(_rerun_cli() is None, reason="rerun CLI not installed")
def test_rerun_cli_verifies_the_file(tmp_path):
    # The viewer's own loader: catches chunks the Python readback would accept but Rerun rejects
    # (e.g. a NaN written as a null float inside a Scalars list).
    path = tmp_path / "run.rrd"
    _write_run(path, flush_every=4)
    res = subprocess.run([_rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "verified without error" in res.stdout + res.stderr


def test_the_old_class_names_still_import_with_a_deprecation_warning():
    import importlib

    import pbrl_torchrl.logging as logging_pkg
    from pbrl_torchrl.logging.csv_logger import CsvRunLog
    from pbrl_torchrl.logging.rerun_logger import RerunRunLog
    from pbrl_torchrl.objectives.settings import PPOSettings

    for module, old, new in [
        (logging_pkg, "RunLogger", RerunRunLog),
        (importlib.import_module("pbrl_torchrl.logging.rerun_logger"), "RunLogger", RerunRunLog),
        (importlib.import_module("pbrl_torchrl.logging.csv_logger"), "CsvRunLogger", CsvRunLog),
        (importlib.import_module("pbrl_torchrl.recipes.config"), "PPOConfig", PPOSettings),
    ]:
        with pytest.warns(DeprecationWarning, match=f"{old} is deprecated: use .*{new.__name__}"):
            assert getattr(module, old) is new

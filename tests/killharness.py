"""Repeated SIGKILLs of a real `pbrl train` / `pbrl train --resume` process, then a check that
nothing was lost: shared by tests/test_kill_resume.py (a few kills) and benchmarks/soak_kills.py
(the full count).

The run is an engine task (`halfcheetah`), so a resume continues bit-identically; every iteration
writes a checkpoint and flushes the log, so kills land inside checkpoint writes, log flushes and
resume start-up alike.
"""

from __future__ import annotations

import json
import random
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
ITERATIONS = 16  # CI's run; benchmarks/soak_kills.py trains longer so that every kill lands in a live run
OVERRIDES = [
    "env.name=halfcheetah",
    "env.envs_per_member=2",
    "population.size=4",
    "ppo.horizon=16",
    "ppo.minibatch_size=16",
    "ppo.epochs=1",
    "ppo.hidden=[16,16]",
    "population.n_start=64",
    "population.n_evo=64",
    "train.checkpoint_every=1",
    "train.log_flush_every=1",
    "train.progress=false",
    "train.rollout_view=false",
    "train.threads=1",
    "env.kwargs={max_episode_steps: 40}",  # episodes end every few iterations: evolutions need finished ones
]
EXPLOIT = re.compile(r"^member \d+ \(fitness")


def command(run_dir: Path, resume: bool, iterations: int = ITERATIONS) -> list[str]:
    cli = [sys.executable, "-m", "pbrl_torchrl.cli", "train"]
    if resume:
        return cli + ["--resume", str(run_dir)]
    return cli + [
        str(ROOT / "configs/ppo/pendulum.yaml"),
        *OVERRIDES,
        f"train.total_env_steps={iterations * 32}",
        f"train.run_dir={run_dir.parent}",
        f"name={run_dir.name}",
    ]


def run_to_end(run_dir: Path, resume: bool, iterations: int = ITERATIONS) -> subprocess.CompletedProcess:
    return subprocess.run(command(run_dir, resume, iterations), cwd=ROOT, capture_output=True, text=True, timeout=900)


@dataclass
class KillLog:
    kills: int = 0  # SIGKILLs that landed: the process died of the signal
    during_startup: int = 0  # ... of them, the moment a new log segment appeared
    moments: list[float] = field(default_factory=list)  # seconds after its start each other kill landed


def newest_checkpoint(run_dir: Path) -> int:
    """The newest iteration the run's manifest lists (0: none yet, or being replaced right now)."""
    try:
        entries = json.loads((run_dir / "checkpoints" / "manifest.json").read_text())["entries"]
        return int(entries[-1]["iteration"]) if entries else 0
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return 0


def kill_repeatedly(
    run_dir: Path, kills: int, seed: int = 0, iterations: int = ITERATIONS, span: float = 9.0
) -> KillLog:
    """Starts the run, SIGKILLs it ``kills`` times (resuming after each), at random moments; every
    third kill waits for the resumed process to create its log segment and kills it right then.
    A kill counts once the process is known to have died of it; a run that finishes first ends
    the loop with fewer kills (the caller checks the count).

    ``span``: seconds a whole run takes on this machine (the caller times one); the random kills
    land in ``[0.05, 0.9] * span`` after a start, or as soon as the manifest lists the second-last
    iteration, whichever is first, so they hit a live process on a fast machine too and a resume
    that has little left to do (a fixed 0.5-9 s window let a fast machine finish the run before
    the second kill)."""
    rng = random.Random(seed)
    log = KillLog()
    while log.kills < kills:
        segments_before = set(run_dir.glob("run*.rrd"))
        started = (run_dir / "config.yaml").exists()  # killed before the run folder was written: start it again
        proc = subprocess.Popen(
            command(run_dir, started, iterations), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        t0 = time.monotonic()
        at_startup = log.kills % 3 == 2
        if at_startup:  # resume start-up: kill as soon as the new segment exists
            while (
                proc.poll() is None
                and not (set(run_dir.glob("run*.rrd")) - segments_before)
                and time.monotonic() - t0 < 120
            ):
                time.sleep(0.005)
            at_startup = bool(set(run_dir.glob("run*.rrd")) - segments_before)
        else:  # somewhere in start-up or training
            deadline = t0 + rng.uniform(0.05, 0.9) * span
            while proc.poll() is None and time.monotonic() < deadline and newest_checkpoint(run_dir) < iterations - 1:
                time.sleep(0.005)
        moment = time.monotonic() - t0
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        stderr = proc.stderr.read().decode()
        proc.stderr.close()
        if proc.returncode == -signal.SIGKILL:  # landed (a process that exited between poll and kill did not)
            log.kills += 1
            if at_startup:
                log.during_startup += 1
            else:
                log.moments.append(moment)
        elif proc.returncode == 0:  # it finished before the kill: the rest of the kills have nothing to hit
            break
        else:
            raise AssertionError(f"the process failed by itself (rc {proc.returncode}):\n{stderr[-3000:]}")
    return log


def final_state(run_dir: Path, iterations: int = ITERATIONS) -> dict:
    from pbrl_torchrl.checkpoint import CheckpointManager

    entry, state = CheckpointManager(run_dir / "checkpoints").load_latest()
    assert entry["iteration"] == iterations, entry
    return state


def assert_same_tree(a, b, where: str = "") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (
            f"{where}: keys {sorted(a)} vs {sorted(b) if isinstance(b, dict) else b}"
        )
        for key in a:
            assert_same_tree(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.shape == b.shape and a.dtype == b.dtype, f"{where}: tensors differ"
        same = torch.equal(a, b) or (
            a.is_floating_point()
            and torch.equal(a.isnan(), b.isnan())
            and torch.equal(a.nan_to_num(0.0), b.nan_to_num(0.0))
        )  # NaN (no fitness yet) == NaN
        assert same, f"{where}: tensors differ"
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), f"{where}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_tree(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and a != a:
        assert isinstance(b, float) and b != b, f"{where}: {a!r} vs {b!r}"
    else:
        assert a == b, f"{where}: {a!r} vs {b!r}"


def check_nothing_lost(killed: Path, reference: Path, iterations: int = ITERATIONS) -> dict:
    """Every iteration once, the lineage complete, the final state bit-identical; returns figures."""
    from pbrl_torchrl.logging import read_events, read_member_scalars

    a, b = final_state(killed, iterations), final_state(reference, iterations)
    for key in ("algorithm", "pbt", "rng", "env", "env_transforms"):
        assert_same_tree(a[key], b[key], key)
    members, ref_members = read_member_scalars(killed), read_member_scalars(reference)
    for member in range(4):
        its = members[(members.metric == "lr") & (members.member == member)].iteration.tolist()
        assert its == list(range(1, iterations + 1)), f"member {member}: iterations {its}"
    key = ["metric", "member", "iteration"]
    left = members.sort_values(key).reset_index(drop=True)
    right = ref_members.sort_values(key).reset_index(drop=True)
    assert left[key + ["env_steps"]].equals(right[key + ["env_steps"]]), (
        "the logged rows differ from the uninterrupted run's"
    )
    assert (left.value.to_numpy() == right.value.to_numpy()).all(), "logged values differ from the uninterrupted run's"
    exploits = [t for t in read_events(killed).text if EXPLOIT.match(t)]
    ref_exploits = [t for t in read_events(reference).text if EXPLOIT.match(t)]
    assert exploits == ref_exploits and exploits, "exploit events in the .rrd differ from the uninterrupted run's"
    lineage = (killed / "lineage.jsonl").read_text().splitlines()
    assert lineage == (reference / "lineage.jsonl").read_text().splitlines()  # the same text (NaN fitness included)
    return {
        "iterations": iterations,
        "exploit_events": len(exploits),
        "lineage_rows": len(lineage),
        "segments": len(list(killed.glob("run*.rrd"))),
    }

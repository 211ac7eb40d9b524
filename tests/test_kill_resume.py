"""Repeated SIGKILLs at random moments (checkpoint writes, log flushes, resume start-up) of a real
`pbrl train` process lose nothing: every iteration is in the log once, the lineage is complete and
the final state is bit-identical to an uninterrupted run. CI runs a handful of kills;
`benchmarks/soak_kills.py` runs 16 (figures in docs/reliability.md). PBRL_KILLS sets the count."""

import os
import time

from killharness import check_nothing_lost, kill_repeatedly, run_to_end


def test_repeated_sigkill_then_resume_loses_nothing(tmp_path):
    reference = tmp_path / "ref" / "run"
    start = time.monotonic()
    result = run_to_end(reference, resume=False)
    span = time.monotonic() - start  # how long a whole run takes here: the kills land inside it
    assert result.returncode == 0, result.stderr[-3000:]

    killed = tmp_path / "killed" / "run"
    requested = int(os.environ.get("PBRL_KILLS", "3"))
    log = kill_repeatedly(killed, kills=requested, seed=1, span=span)
    assert (log.kills, log.during_startup) == (requested, requested // 3), (
        log
    )  # every kill landed; every third at start-up
    result = run_to_end(killed, resume=True)
    assert result.returncode == 0, result.stderr[-3000:]
    figures = check_nothing_lost(killed, reference)
    assert figures["exploit_events"] > 0

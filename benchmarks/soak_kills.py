"""Repeated-SIGKILL soak: a real `pbrl train` process on an engine task is killed at random moments
(start-up, checkpoint writes, log flushes, resume start-up), resumed after each kill, then checked:
every iteration in the log exactly once, the lineage complete, the final state bit-identical to an
uninterrupted run. CI runs the same check with 3 kills (tests/test_kill_resume.py).

    python benchmarks/soak_kills.py --kills 16
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from killharness import check_nothing_lost, kill_repeatedly, run_to_end  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--kills", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--iterations", type=int, default=200, help="long enough that every kill lands in a live run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        reference, killed = Path(tmp) / "ref" / "run", Path(tmp) / "killed" / "run"
        start = time.perf_counter()
        assert run_to_end(reference, resume=False, iterations=args.iterations).returncode == 0
        log = kill_repeatedly(killed, args.kills, seed=args.seed, iterations=args.iterations)
        result = run_to_end(killed, resume=True, iterations=args.iterations)
        assert result.returncode == 0, result.stderr[-3000:]
        figures = check_nothing_lost(killed, reference, args.iterations)
        wall = time.perf_counter() - start
    print(
        f"{log.kills} SIGKILLs ({log.during_startup} the moment a resumed process created its log segment; "
        f"the others {min(log.moments):.1f}-{max(log.moments):.1f} s after start), {wall:.0f} s in all"
    )
    print("| check | result |")
    print("|---|---|")
    print(f"| iterations in the log, each exactly once | {figures['iterations']} of {figures['iterations']} |")
    print(f"| exploit events in the .rrd = uninterrupted run's | {figures['exploit_events']} |")
    print(f"| lineage rows = uninterrupted run's | {figures['lineage_rows']} |")
    print("| final state (weights, optimizers, PBT, RNGs, physics) | bit-identical |")
    print(f"| log segments written | {figures['segments']} |")


if __name__ == "__main__":
    main()

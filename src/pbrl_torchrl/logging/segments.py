"""The segments of a run's Rerun log: ``run.rrd``, then ``run.1.rrd``, ``run.2.rrd``... one per
resume, all with the run's recording id. Finding the next one, the rollout views of earlier ones,
and repairing what a killed process left (empty segments, missing footers)."""

from __future__ import annotations

import warnings
from pathlib import Path

import rerun as rr

from pbrl_torchrl.logging.paths import ROLLOUT_PREFIX

__all__ = ["next_segment_path", "rollout_paths", "has_footer", "repair_segments"]


def next_segment_path(path: str | Path) -> Path:
    """Where a resumed run writes: ``run.rrd`` if free, else the first free ``run.<k>.rrd`` (k >= 1)."""
    path = Path(path)
    if not path.exists():
        return path
    suffix = path.suffix or ".rrd"
    k = 1
    while (cand := path.with_name(f"{path.stem}.{k}{suffix}")).exists():
        k += 1
    return cand


def _rollout_paths(store) -> list[str]:
    found: dict[str, None] = {}
    for chunk in store.stream():
        e = chunk.entity_path
        if e.startswith(ROLLOUT_PREFIX + "/") and "/robot/" in e:
            found.setdefault(e[: e.index("/robot/")], None)
    return list(found)


def rollout_paths(path: str | Path) -> list[str]:
    """Entity paths of the rollout views in an ``.rrd`` file (``/rollout/it<k>``), in file order
    (none for an empty or unreadable file: a segment killed as it started)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        try:
            reader = rr.chunk.RrdReader(str(path))
            recs = reader.recordings()
        except Exception:  # rerun raises RuntimeError/ValueError on short files
            return []
        if not recs:
            return []
        return _rollout_paths(reader.stream(store=recs[0]).collect())


def has_footer(path: str | Path) -> bool:
    """False for a file whose writer was killed (rerun warns it has no footer; ``rerun rrd verify`` fails)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rr.chunk.RrdReader(str(path)).recordings()
    return not any("no footer" in str(w.message) for w in caught)


def repair_segments(run_dir: Path) -> list[str]:
    """Before a resume: every earlier segment of the run is readable and finalized.

    A segment that holds no recording (a process killed as it created it) is removed: it holds no
    data. A segment whose writer was killed has no footer (``rerun rrd verify`` fails on it) and
    is rewritten with one (same recording, same rows). Returns what was done, for the event log."""
    from pbrl_torchrl.logging.readback import readable_segments, segment_paths
    from pbrl_torchrl.logging.rerun_logger import compact_rrd

    notes = []
    segments = segment_paths(run_dir / "run.rrd")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        readable = set(readable_segments(segments))
    for segment in segments:
        if segment not in readable:
            segment.unlink()
            notes.append(f"removed {segment.name}: it held no recording (a start-up that was killed)")
        elif not has_footer(segment):
            compact_rrd(segment)
            notes.append(f"finalized {segment.name}: its writer was killed before writing the footer")
    return notes

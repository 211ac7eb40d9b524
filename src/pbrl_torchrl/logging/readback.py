"""Read the ``.rrd`` files written by :class:`~pbrl_torchrl.logging.RerunRunLog` back into pandas.

Files are read chunk by chunk with ``rr.chunk.RrdReader(path).stream()``, which
also works on a file whose writer was killed (no footer: it reads up to the
last complete message). This needs only ``pyarrow`` (a rerun-sdk dependency);
``ChunkStore.reader()`` would need the optional ``datafusion`` package.

A run folder (``runs/<name>``) or its ``run.rrd`` stands for all its segments. Several paths are treated as consecutive segments of one run, in the order
given (``run.rrd``, ``run.1.rrd``, ... after a resume). With
``overlap="truncate"`` (default), rows of an earlier segment at or after the
first iteration of a later segment are dropped: a resumed run restarts from a
checkpoint and re-logs those iterations, so the later segment is the history
that happened. ``overlap="keep"`` concatenates everything as is.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
import pyarrow as pa

from .paths import EVENTS_PATH, MEMBER_LEAF, MEMBERS_ROOT, POPULATION_ROOT

# the segment listing lives with the other file-level operations; named here too, as before
from .segments import group_segments, open_reader, readable_segments, recording_id, run_segments, segment_paths

__all__ = [
    "read_member_scalars",
    "read_population_scalars",
    "read_events",
    "read_run",
    "recording_id",
    "segment_paths",
    "run_segments",
    "readable_segments",
    "group_segments",
    "RunData",
    "load_runs",
    "logged_metrics",
    "evolution_steps",
]

PathsLike = str | Path | Sequence[str | Path]
Overlap = Literal["truncate", "keep"]

_MEMBER_COLUMNS = ["iteration", "env_steps", "metric", "member", "value"]
_POP_COLUMNS = ["iteration", "env_steps", "metric", "value"]
_EVENT_COLUMNS = ["iteration", "env_steps", "text", "level"]


def _as_paths(paths: PathsLike) -> list[Path]:
    """A run folder or a run's ``run.rrd`` -> all its segments; a list -> those files; unreadable
    segments skipped (with a warning)."""
    if isinstance(paths, (str, Path)):
        return run_segments(paths)
    out = [Path(p) for p in paths]
    if not out:
        raise ValueError("no paths given")
    return readable_segments(out)


def _flat(col: pa.ChunkedArray | pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """A list<...> column with one value per row -> (values, row mask of rows that had one)."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    lengths = col.value_lengths().fill_null(0).to_numpy(zero_copy_only=False)
    ok = lengths == 1
    if not ok.all():
        col = col.filter(pa.array(ok))
    return col.flatten(), ok


def _read_file(path: Path) -> dict[str, pd.DataFrame]:
    """One pass over a file's temporal chunks -> member / population / event frames.

    ``collect()`` compacts the many small chunks of a batched writer (one per
    entity per flush) into a few per entity before they are converted.
    """
    mem: dict[str, list] = {k: [] for k in ("iteration", "env_steps", "metric", "member", "value")}
    pop: dict[str, list] = {k: [] for k in ("iteration", "env_steps", "metric", "value")}
    ev: dict[str, list] = {k: [] for k in ("iteration", "env_steps", "text", "level")}
    # a live or killed writer's file has no footer yet: stream() reads up to the last complete message
    reader = open_reader(path)
    store = reader.stream().filter(is_static=False, has_timeline="iteration").collect()
    for chunk in store.stream():
        entity = chunk.entity_path
        if entity.startswith(MEMBERS_ROOT + "/"):
            kind = "member"
        elif entity.startswith(POPULATION_ROOT + "/"):
            kind = "pop"
        elif entity == EVENTS_PATH:
            kind = "event"
        else:
            continue
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if "env_steps" not in names:
            continue
        iters = rb.column("iteration").to_numpy(zero_copy_only=False).astype(np.int64)
        steps = rb.column("env_steps").to_numpy(zero_copy_only=False).astype(np.int64)
        if kind in ("member", "pop"):
            if "Scalars:scalars" not in names:
                continue
            vals, ok = _flat(rb.column("Scalars:scalars"))
            vals = vals.to_numpy(zero_copy_only=False).astype(np.float64)
            k = len(vals)
            if kind == "member":
                metric, _, leaf = entity[len(MEMBERS_ROOT) + 1 :].rpartition("/")
                m = MEMBER_LEAF.match(leaf)
                if not metric or m is None:
                    continue
                mem["member"].append(np.full(k, int(m.group(1)), dtype=np.int64))
                out = mem
            else:
                metric = entity[len(POPULATION_ROOT) + 1 :]
                out = pop
            out["iteration"].append(iters[ok])
            out["env_steps"].append(steps[ok])
            out["metric"].append(np.full(k, metric, dtype=object))
            out["value"].append(vals)
        else:
            if "TextLog:text" not in names:
                continue
            text, ok = _flat(rb.column("TextLog:text"))
            if "TextLog:level" in names:
                level = [(v[0] if v else "INFO") for v in rb.column("TextLog:level").to_pylist()]
                level = [lv for lv, keep in zip(level, ok) if keep]
            else:
                level = ["INFO"] * len(text)
            ev["iteration"].append(iters[ok])
            ev["env_steps"].append(steps[ok])
            ev["text"].append(np.asarray(text.to_pylist(), dtype=object))
            ev["level"].append(np.asarray(level, dtype=object))

    def frame(parts: dict[str, list], cols: list[str]) -> pd.DataFrame:
        if not parts["iteration"]:
            return _empty(cols)
        return pd.DataFrame({c: np.concatenate(parts[c]) for c in cols})

    return {
        "members": frame(mem, _MEMBER_COLUMNS),
        "population": frame(pop, _POP_COLUMNS),
        "events": frame(ev, _EVENT_COLUMNS),
    }


def _empty(cols: list[str]) -> pd.DataFrame:
    dtypes = {
        "iteration": "int64",
        "env_steps": "int64",
        "metric": "object",
        "member": "int64",
        "value": "float64",
        "text": "object",
        "level": "object",
    }
    return pd.DataFrame({c: pd.Series(dtype=dtypes[c]) for c in cols})


def _sort(df: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    return df.sort_values(keys, kind="stable").reset_index(drop=True)


def read_run(paths: PathsLike, overlap: Overlap = "truncate") -> dict[str, pd.DataFrame]:
    """Read every table of a run (one pass per file): keys ``members``, ``population``, ``events``."""
    if overlap not in ("truncate", "keep"):
        raise ValueError("overlap must be 'truncate' or 'keep'")
    paths = _as_paths(paths)
    if len(paths) > 1:
        ids = {str(p): recording_id(p) for p in paths}
        if len(set(ids.values())) > 1:
            raise ValueError(
                f"segments of one run must share a recording id, got {ids}; use group_segments() to split several runs"
            )
    segs = [_read_file(p) for p in paths]
    if overlap == "truncate" and len(segs) > 1:
        # First iteration of each segment (over all its tables); earlier segments are cut there.
        starts = []
        for seg in segs:
            firsts = [int(df["iteration"].min()) for df in seg.values() if len(df)]
            starts.append(min(firsts) if firsts else None)
        for i in range(len(segs)):
            later = [s for s in starts[i + 1 :] if s is not None]
            if later:
                cut = min(later)
                segs[i] = {k: df[df["iteration"] < cut] for k, df in segs[i].items()}
    out: dict[str, pd.DataFrame] = {}
    for key, cols, sort_keys in (
        ("members", _MEMBER_COLUMNS, ["metric", "member", "iteration"]),
        ("population", _POP_COLUMNS, ["metric", "iteration"]),
        ("events", _EVENT_COLUMNS, ["iteration"]),
    ):
        parts = [seg[key] for seg in segs if len(seg[key])]
        df = pd.concat(parts, ignore_index=True) if parts else _empty(cols)
        out[key] = _sort(df, sort_keys)
    return out


def read_member_scalars(paths: PathsLike, overlap: Overlap = "truncate") -> pd.DataFrame:
    """Long table of per-member scalars: iteration, env_steps, metric, member (int), value."""
    return read_run(paths, overlap)["members"]


def read_population_scalars(paths: PathsLike, overlap: Overlap = "truncate") -> pd.DataFrame:
    """Long table of population scalars: iteration, env_steps, metric, value."""
    return read_run(paths, overlap)["population"]


def read_events(paths: PathsLike, overlap: Overlap = "truncate") -> pd.DataFrame:
    """PBT events in logging order: iteration, env_steps, text, level."""
    return read_run(paths, overlap)["events"]


# -- runs for plots and reports: grouped by recording id, bad segments left out -------------------
@dataclass(frozen=True)
class RunData:
    """One run (one recording id): its readable segments, in order, and their tables."""

    recording_id: str
    paths: tuple[Path, ...]
    members: pd.DataFrame
    events: pd.DataFrame


def _signature(paths: Sequence[Path]) -> tuple[tuple[str, int, int], ...]:
    """Cache key of a read: a file that grew or was rewritten (a live run) is read again."""
    out = []
    for p in paths:
        st = p.stat()
        out.append((str(p.resolve()), st.st_mtime_ns, st.st_size))
    return tuple(out)


@lru_cache(maxsize=64)
def _read_signature(sig: tuple[tuple[str, int, int], ...]) -> dict[str, pd.DataFrame]:
    return read_run([Path(s[0]) for s in sig])


def _read_cached(paths: Sequence[Path]) -> dict[str, pd.DataFrame]:
    """``read_run`` with a small cache: ``pbrl plot`` checks the metric, draws per-run figures
    and the comparison figure from the same files, and each ``.rrd`` should be decoded once.
    Callers must not modify the returned frames."""
    return _read_signature(_signature(paths))


def _reason(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def load_runs(paths: Path | str | Sequence[Path | str]) -> tuple[list[RunData], list[tuple[Path, str]]]:
    """Group ``paths`` into runs by recording id and read each; returns ``(runs, skipped)``.

    ``skipped`` lists ``(path, reason)`` for segments that could not be read (empty or
    cut-off files, a missing file): a plot of what was logged beats no plot, and the
    caller decides how to report them (``pbrl plot`` prints one line each).
    """
    skipped: list[tuple[Path, str]] = []
    groups: dict[str, list[Path]] = {}
    for p in [Path(paths)] if isinstance(paths, (str, Path)) else [Path(q) for q in paths]:
        try:
            rid = recording_id(p)
        except Exception as err:  # any unreadable segment is reported and left out, never fatal
            skipped.append((p, _reason(err)))
            continue
        groups.setdefault(rid, []).append(p)
    runs: list[RunData] = []
    for rid, segs in groups.items():
        try:
            tables = _read_cached(segs)
        except Exception:
            # find the bad segment(s): read one by one, keep the rest in order
            good = []
            for s in segs:
                try:
                    _read_cached([s])
                    good.append(s)
                except Exception as err:
                    skipped.append((s, _reason(err)))
            if not good:
                continue
            try:
                tables = _read_cached(good)
            except Exception as err:
                skipped += [(s, _reason(err)) for s in good]
                continue
            segs = good
        runs.append(RunData(rid, tuple(segs), tables["members"], tables["events"]))
    return runs, skipped


def logged_metrics(runs: Sequence[RunData]) -> list[str]:
    """Sorted names of the per-member metrics logged in ``runs`` (what ``metric=`` can be)."""
    names: set[str] = set()
    for r in runs:
        names.update(r.members["metric"].unique().tolist())
    return sorted(names)


# The exploit event text of LineageEvent.describe(): "member 3 (fitness 1.2) <- member 0 (fitness 4.5); lr: ..."
# One such line per replaced member; one evolution = all of them at one step.
_EXPLOIT_EVENT = re.compile(r"^member \d+ \(fitness [^)]*\) <- member \d+ ")


def evolution_steps(events: pd.DataFrame, x: str = "env_steps") -> np.ndarray:
    """The ``x`` values (``env_steps`` or ``iteration``) of each evolution in an events table.

    An evolution logs one exploit line per replaced member, all at the same step; other
    events (resume, rollout view, member failure) are not evolutions.
    """
    if events is None or len(events) == 0 or x not in events:
        return np.zeros(0)
    is_exploit = events["text"].astype(str).str.match(_EXPLOIT_EVENT)
    return np.unique(events.loc[is_exploit, x].to_numpy(dtype=np.float64))

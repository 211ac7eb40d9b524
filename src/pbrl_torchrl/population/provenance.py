"""A member's provenance from the lineage: its ancestor chain and its hyperparameter schedule.

PBT's answer is not one set of hyperparameters but a schedule: member K trained with its root
ancestor's values until the first exploit on its line, then with each exploit's mutated values.
:func:`member_history` walks the lineage records (``lineage.jsonl``, or a checkpoint's
``pbt.lineage``) backwards from K: the last exploit whose child is the current member gives the
values it trained with since then, and before it the member's line is the parent's. The root's
values are the ``old_hyperparameters`` of its first exploit as a child (a member's values change
only when it is replaced), else, for a member never replaced, its current values
(``final_hyperparameters``). ``pbrl export`` stores the result in the exported file and ``pbrl
replay`` trains fresh agents on the schedule.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence


class ProvenanceError(ValueError):
    """The lineage cannot give this member's schedule (a member index outside it, missing values)."""


def member_history(
    records: Sequence[Mapping], member: int, final_hyperparameters: Mapping[int, Mapping[str, float]] | None = None
) -> dict:
    """``{"member", "ancestors", "schedule", "exploits"}`` of ``member``:

    - ``ancestors``: the members of its line, root first (``member`` last);
    - ``schedule``: segments ``{"from_env_steps", "member", "hyperparameters"}``, oldest first; a
      segment's values hold for the env steps after ``from_env_steps`` (per member) up to the next;
    - ``exploits``: each exploit on the line (env steps, child, parent, both fitnesses), oldest first.

    ``final_hyperparameters``: ``{member: {key: value}}`` now, needed only for a root never replaced.
    """
    events = sorted(enumerate(records), key=lambda e: (int(e[1]["env_steps"]), e[0]))
    events = [e for _, e in events]
    current, before = int(member), float("inf")
    segments, exploits, ancestors = [], [], [int(member)]
    while True:
        last = None
        for e in events:
            if int(e["child"]) == current and int(e["env_steps"]) < before:
                last = e
        if last is None:
            break
        segments.append(
            {
                "from_env_steps": int(last["env_steps"]),
                "member": current,
                "hyperparameters": dict(last["new_hyperparameters"]),
            }
        )
        exploits.append(
            {
                k: last[k]
                for k in ("iteration", "env_steps", "child", "parent", "child_fitness", "parent_fitness")
                if k in last
            }
        )
        current, before = int(last["parent"]), int(last["env_steps"])
        ancestors.append(current)
    first_as_child = [e for e in events if int(e["child"]) == current]
    if first_as_child:
        root = dict(first_as_child[0]["old_hyperparameters"])
    elif final_hyperparameters is not None and current in final_hyperparameters:
        root = dict(final_hyperparameters[current])
    else:
        raise ProvenanceError(
            f"member {current} (the root of member {member}'s line) was never replaced, and its "
            "current hyperparameters were not given: its values are not in the lineage"
        )
    segments.append({"from_env_steps": 0, "member": current, "hyperparameters": root})
    return {"member": int(member), "ancestors": ancestors[::-1], "schedule": segments[::-1], "exploits": exploits[::-1]}


def values_at(schedule: Sequence[Mapping], env_steps: int) -> dict[str, float]:
    """The schedule's hyperparameters for the data collected after ``env_steps`` per-member steps."""
    values = schedule[0]["hyperparameters"]
    for segment in schedule:
        if int(segment["from_env_steps"]) <= env_steps:
            values = segment["hyperparameters"]
    return dict(values)


def describe(history: Mapping) -> list[str]:
    """Readable lines: the line of ancestors, each exploit, and the schedule."""
    lines = [f"lineage of member {history['member']}: " + " -> ".join(f"member {m}" for m in history["ancestors"])]
    for e in history["exploits"]:
        lines.append(
            f"  at env step {e['env_steps']}: member {e['child']} (fitness {e['child_fitness']:.4g}) <- member "
            f"{e['parent']} (fitness {e['parent_fitness']:.4g})"
        )
    for s in history["schedule"]:
        values = ", ".join(f"{k} {v:.4g}" for k, v in s["hyperparameters"].items())
        lines.append(f"  from env step {s['from_env_steps']} (member {s['member']}): {values}")
    return lines

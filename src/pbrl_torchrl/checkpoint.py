"""Atomic checkpoint files: a crash mid-write never leaves a partial file under the final name.

Written with ``torch.save`` to a temporary file in the same directory, fsynced, then renamed over
the destination (``os.replace`` is atomic on POSIX), and the directory is fsynced so the rename
survives a power loss. Loading uses ``torch.load(weights_only=True)``: a checkpoint cannot run code.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase


def to_plain(obj: Any) -> Any:
    """TensorDicts (and nested containers of them) as plain dicts of tensors, for ``weights_only`` loads."""
    if isinstance(obj, TensorDictBase):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_plain(v) for v in obj)
    return obj


def load_plain_into_(target: TensorDictBase, plain: dict) -> None:
    """Copies a :func:`to_plain` dict back into an existing TensorDict in place (shapes must match)."""
    for key, value in plain.items():
        if key not in target.keys():
            raise KeyError(f"checkpoint entry {key!r} has no counterpart in the live state")
        live = target.get(key)
        if isinstance(value, dict):
            load_plain_into_(live, value)
        else:
            if live.shape != value.shape:
                raise ValueError(f"checkpoint entry {key!r} has shape {tuple(value.shape)}, live state {tuple(live.shape)}")
            live.data.copy_(value)


def save_atomic(obj: Any, path: str | Path) -> Path:
    """``torch.save(obj)`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load_checkpoint(path: str | Path) -> Any:
    """Loads a checkpoint safely (``weights_only=True``); a missing file names the path."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    return torch.load(path, map_location="cpu", weights_only=True)

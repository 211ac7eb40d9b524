"""Atomic file writes: a crash mid-write never leaves a partial file under the final name.

The data goes to a temporary file in the same directory, is fsynced, renamed over the destination
(``os.replace`` is atomic on POSIX), and the directory is fsynced so the rename survives a power
loss. Files get the mode every other file of the process gets (``0o666`` less the umask), not
``mkstemp``'s private ``0o600``. Imports nothing heavy: the config layer uses it too.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def _file_mode() -> int:
    mask = os.umask(0)  # reading the umask means setting it; restore it at once
    os.umask(mask)
    return 0o666 & ~mask


def _nearly_full(directory: Path) -> bool:
    try:
        st = os.statvfs(directory)
    except OSError:
        return False
    return st.f_bavail * st.f_frsize < 256 * 1024


def fsync_dir(directory: str | Path) -> None:
    """Makes a rename or a new file in ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | Path, write: Callable[[BinaryIO], object]) -> Path:
    """Runs ``write(file)`` on a temporary file beside ``path``, fsyncs it, renames it over
    ``path`` and fsyncs the directory. On any failure (disk full included) the temporary file is
    removed and ``path`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _file_mode())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        full = _nearly_full(path.parent)
        Path(tmp).unlink(missing_ok=True)
        if full and not isinstance(err, OSError):  # torch.save reports a full disk as a RuntimeError
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from err
        raise
    fsync_dir(path.parent)
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_atomic(path, lambda f: f.write(text.encode()))

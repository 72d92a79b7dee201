"""The one way this service replaces a file: temp file, fsync, rename, fsync of the directory.

Every file the service writes whole (theta_hat checkpoints, the health file, ``--summary-json``,
trajectory CSVs, plots) goes through :func:`atomic_writer`, so a reader, a crash or a power
cut leaves either the old file or the new one, never half of one. Why every step:

- the temporary file is fsynced before the rename: otherwise the rename can reach the disk
  before the data, and after a power cut the new name points at an empty or partial file
  (ext4's delayed allocation on a Raspberry Pi's SD card does exactly that);
- ``os.replace`` is atomic on POSIX for a target in the same directory;
- the directory is fsynced after the rename: otherwise the rename itself may be lost and the
  old file come back.

The cost is two fsyncs per file; the most frequent writer is the health file, once a second.
The .tlog is a stream, not a whole file, and is handled by :class:`mavio.tlog.TlogWriter`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_writer", "write_atomic"]


@contextmanager
def atomic_writer(path: str | os.PathLike[str], mode: str = "w", **open_kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on a clean exit make it ``path`` durably.

    ``mode`` is ``"w"`` (text, UTF-8 unless ``encoding`` is given) or ``"wb"``. On an
    exception the temporary file is removed and ``path`` is left as it was.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_writer: mode must be 'w' or 'wb', found {mode!r}")
    if mode == "w":
        open_kwargs.setdefault("encoding", "utf-8")
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, mode, **open_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def write_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Replace ``path`` by ``text`` (UTF-8) through :func:`atomic_writer`."""
    with atomic_writer(path) as handle:
        handle.write(text)

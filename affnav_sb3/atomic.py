"""Atomic file writes, defined once for every writer in the package.

A file is written to a temporary name in its own folder, flushed to disk, then renamed over the
target with ``os.replace``, so a reader (or a run resumed after a kill) sees the old file or the
new one, never half of one. It sits below every layer, so the simulator's planner cache and the
training checkpoints share it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` for any writer; on success it replaces ``path``, on an
    error it is removed and ``path`` is left as it was.

    :param path: the file to write; its folder is created.
    :param suffix: ending kept on the temporary name, for writers that append their own when it
        is missing (``np.save`` adds ``.npy``, ``np.savez`` ``.npz``, SB3's ``save`` ``.zip``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:  # on disk before the rename, so a crash cannot lose both
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically.

    :param path: the file; its folder is created.
    :param text: the whole content.
    """
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")

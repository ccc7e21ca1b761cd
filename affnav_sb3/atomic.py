"""Atomic file writes and build locks, defined once for every writer in the package.

A file is written to a temporary name in its own folder, flushed to disk, then renamed over the
target with ``os.replace``, so a reader (or a run resumed after a kill) sees the old file or the
new one, never half of one. It sits below every layer, so the simulator's planner cache and the
training checkpoints share it.

Files get the mode that ``open`` would give them (``0o666`` less the umask), not
``mkstemp``'s ``0o600``, so that a dataset can be shared between users. A temporary left by a
killed writer is removed by the next writer of the same file that holds its :func:`build_lock`.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def umask() -> int:
    """The process's umask, read without changing it where Linux reports it (``os.umask`` can
    only be read by setting it, which races with other threads creating files)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """The temporaries that :func:`atomic_path` creates (or a killed writer left) for ``path``."""
    path = Path(path)
    return sorted(path.parent.glob(f".{path.name}.*.tmp*"))


def remove_temporaries(*paths: str | os.PathLike[str]) -> int:
    """Remove every temporary of ``paths``; call it only while holding the lock that all their
    writers take, so that no live writer's file is removed.

    :return: how many were removed.
    """
    n = 0
    for path in paths:
        for tmp in temporaries(path):
            tmp.unlink(missing_ok=True)
            n += 1
    return n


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
    try:
        os.fchmod(fd, 0o666 & ~umask())  # writers reopen the file by name, which keeps its mode
    finally:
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


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 120) -> None:
    """Save a matplotlib figure to ``path`` atomically (its format from the file's suffix), so
    that a killed report never leaves a truncated PNG where the last good one was.

    :param fig: a ``matplotlib.figure.Figure``.
    :param path: the image file; its folder is created.
    :param dpi: its resolution.
    """
    with atomic_path(path, Path(path).suffix) as tmp:
        fig.savefig(tmp, dpi=dpi)


@contextmanager
def build_lock(path: str | os.PathLike[str], wait: bool = True) -> Iterator[bool]:
    """Hold an exclusive lock on the file ``path`` (created), and remove the file on release, so
    that finished builds leave no lock files behind.

    A waiter that wakes up on a lock file that its holder has removed (or replaced) tries again
    on the new one, so two holders never overlap. The lock is released when its process dies.

    :param path: the lock file, such as ``features/.../FloorPlan1_0.lock``.
    :param wait: wait for another holder; with False, yield False at once while one holds it.
    :return: (yields) whether the lock is held: always True when ``wait``.
    """
    path = Path(path)
    while True:
        f = open(path, "a")  # noqa: SIM115 (held for the block)
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            try:
                same = os.stat(path).st_ino == os.fstat(f.fileno()).st_ino
            except FileNotFoundError:
                same = False
        except BlockingIOError:
            f.close()
            yield False
            return
        except BaseException:
            f.close()
            raise
        if same:
            break
        f.close()
    try:
        yield True
    finally:
        try:
            path.unlink(missing_ok=True)  # while still held: a waiter then sees another inode
        finally:
            f.close()

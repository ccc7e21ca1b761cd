"""Run folders, ``<log folder>/<algo>/<env>_<n>/`` as in rl_zoo3: claimed atomically and locked
while their run lives.

A new run claims the next number with an exclusive ``mkdir`` when it starts (before any frozen
network is trained), so two runs started together never share a folder. Each run holds an
``flock`` on the folder's ``.lock`` until it ends (the kernel releases it when the process
dies). A folder that a killed run left before its first step (nothing in it but ``config.yml``
and ``.lock``) is reused by the next run, once no process holds its lock.
"""

from __future__ import annotations

import fcntl
import re
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from affnav_sb3.callbacks import checkpoints
from affnav_sb3.models import UsageError

LOCK = ".lock"
#: What a run killed before its first step leaves in its folder.
LEFTOVERS = {"config.yml", LOCK}


@dataclass
class RunFolder:
    """A claimed run folder, locked until :meth:`release` (or the process's end)."""

    path: Path
    lock: IO

    def release(self) -> None:
        """Give the folder's lock back."""
        self.lock.close()


def _numbered(base: Path, stem: str) -> list[tuple[int, Path]]:
    return sorted(
        (int(m.group(1)), p)
        for p in base.glob(f"{stem}_*")
        if (m := re.fullmatch(rf"{re.escape(stem)}_(\d+)", p.name)) and p.is_dir()
    )


def _try_lock(folder: Path) -> IO | None:
    """The folder's lock, held, or None when another process holds it."""
    f = open(folder / LOCK, "a")  # noqa: SIM115 (held while the run lives)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        return None
    return f


def claim(log_folder: Path, algo: str, env_id: str) -> RunFolder:
    """A new run's folder: a leftover of a killed run, or the next number, made exclusively.

    :param log_folder: ``-f``; the folder is ``log_folder/algo/<env id with - for />_<n>``.
    """
    base = Path(log_folder) / algo
    stem = env_id.replace("/", "-")
    base.mkdir(parents=True, exist_ok=True)
    runs = _numbered(base, stem)
    for _, path in runs:
        if {p.name for p in path.iterdir()} <= LEFTOVERS and (lock := _try_lock(path)):
            if {p.name for p in path.iterdir()} <= LEFTOVERS:  # still empty, now that we hold it
                (path / "config.yml").unlink(missing_ok=True)
                return RunFolder(path, lock)
            lock.close()
    n = (runs[-1][0] if runs else 0) + 1
    while True:
        path = base / f"{stem}_{n}"
        try:
            path.mkdir()
        except FileExistsError:
            n += 1
            continue
        lock = _try_lock(path)
        if lock is not None:  # else another run took it as a leftover first
            return RunFolder(path, lock)
        n += 1


def latest(log_folder: Path, algo: str, env_id: str) -> RunFolder:
    """The latest run's folder, for ``--resume``; refused while another process runs in it."""
    base = Path(log_folder) / algo
    runs = _numbered(base, env_id.replace("/", "-"))
    if not runs:
        raise UsageError(f"--resume: no run of {algo} on {env_id} under {base}")
    path = runs[-1][1]
    lock = _try_lock(path)
    if lock is None:
        raise UsageError(f"--resume: {path} is in use by another run; wait for it to end")
    return RunFolder(path, lock)


def latest_checkpoint(run: Path) -> Path | None:
    """The checkpoint with the most steps in a run folder, or None."""
    ckpts = checkpoints(run)
    return ckpts[-1] if ckpts else None

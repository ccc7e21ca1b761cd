"""What the digest cache saves at a run start: checking a dataset's big files read in full
against looked up by ``stat`` (:data:`affnav_sb3.dataset.store.DIGESTS`).

    python benchmarks/bench_digests.py [--dataset ~/.cache/affnav_sb3/bench] [--gb 2]

It takes the dataset's frame and feature-table files, largest folders first, up to ``--gb``
GB, and times three passes over them, each giving every file's SHA-256:

1. ``read``: every byte read and hashed (what each run start did before the cache);
2. ``record``: the same through ``sha256_file`` with an empty cache in a temporary folder (read,
   hash, and record);
3. ``lookup``: ``sha256_file`` again (a ``stat`` and one sqlite row per file).

The first pass may read from disk and the others from the page cache, so ``read`` against
``lookup`` is the figure, and ``record`` shows what the first run pays. It prints the load
average, and checks that the three passes agree on every digest.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from affnav_sb3.dataset import store


def big_files(dataset: Path, gb: float) -> list[Path]:
    """The dataset's ``.npy`` files under ``frames/`` and ``features/``, up to ``gb`` GB."""
    files = sorted(
        (p for sub in ("frames", "features") for p in (dataset / sub).rglob("*.npy")),
        key=lambda p: -p.stat().st_size,
    )
    chosen, total = [], 0
    for p in files:
        if total >= gb * 1e9:
            break
        chosen.append(p)
        total += p.stat().st_size
    return chosen


def timed(fn, files: list[Path]) -> tuple[float, list[str]]:
    t0 = time.perf_counter()
    digests = [fn(p) for p in files]
    return time.perf_counter() - t0, digests


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, default=store.DEFAULT_ROOT / "bench")
    ap.add_argument("--gb", type=float, default=2.0, help="how much of the dataset to check")
    args = ap.parse_args()
    if not args.gb > 0:  # also NaN
        raise SystemExit(f"error: --gb {args.gb:g}: not a positive size; valid: a number of GB > 0")
    files = big_files(args.dataset.expanduser(), args.gb)
    if not files:
        raise SystemExit(f"error: no frames or feature tables under {args.dataset}")
    size = sum(p.stat().st_size for p in files) / 1e9
    print(f"{len(files)} files, {size:.2f} GB, load average {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        store.DIGESTS, store._DIGEST_DB = Path(tmp) / "digests.sqlite", {}
        t_read, want = timed(store._read_sha256, files)
        t_record, got = timed(store.sha256_file, files)
        t_lookup, again = timed(store.sha256_file, files)
    if not want == got == again:
        raise SystemExit("error: the passes gave different digests")
    for name, t in (("read", t_read), ("record", t_record), ("lookup", t_lookup)):
        print(f"{name:>7}: {t:8.3f} s  ({size / t:8.2f} GB/s)")
    print(f"load average {os.getloadavg()}; read / lookup {t_read / t_lookup:.0f}x")


if __name__ == "__main__":
    main()

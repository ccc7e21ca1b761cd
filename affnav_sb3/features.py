"""Offline frozen features: every cached frame's frozen-network outputs, computed once.

    python -m affnav_sb3.features --model logs/a2c/AffNav-AffordanceNav-v0_1/best_model.zip

SAVN never runs its ResNet while training: it reads one pre-extracted feature map per grid
state. This module does the same for any extractor with the
:class:`~affnav_sb3.extractors.frozen.FrozenFeatures` mixin. It runs the extractor's own
:meth:`network_rows` over every frame of the dataset's frame cache, in the dataset's frame order
(the env's ``frame_index``), and writes one row per frame, one ``.npy`` per scene, beside the
frames. ``train``, ``evaluate`` and ``experiments`` build each scene's rows on first use.

Rows are float32, or float16 with ``train --features table-fp16`` (:data:`TABLE_DTYPES`): half
the disk and page cache (``bench``'s encoder table is 9.1 GB in float32), at a relative rounding
of at most 2**-11 per value. The two are separate tables, in separate folders, and each file's
dtype is checked when it is opened, so one is never read as the other. Either way the extractor
receives float32.

A table holds one frozen network's outputs. It is named and checked by the dataset manifest's
SHA-256 and the network's ``network_key`` (its weights, output layout and frame size), and it
carries a SHA-256 sidecar checked once per process, as the frame cache does. So features of
another classifier or of another dataset version are never read. Extractors that use the same
network share its table. One writer at a time builds a scene's rows, under a file lock; the
others wait and then read them. :meth:`FeatureTable.build_all` puts off a scene that another
process is building, so that two processes that start together split the scenes.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from affnav_sb3.atomic import atomic_path, build_lock
from affnav_sb3.dataset.detections import detector_for_scene
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.frames import CacheBackend
from affnav_sb3.dataset.store import (
    DatasetError,
    build_lock_path,
    build_once,
    derived_roots,
    sha256_file,
    write_atomic,
)
from affnav_sb3.progress_log import ProgressLog

log = logging.getLogger(__name__)
BATCH = 256
_VERIFIED: dict[str, np.ndarray] = {}
#: ``--features`` choices that read a table, and the dtype of its rows.
TABLE_DTYPES = {"table": np.dtype(np.float32), "table-fp16": np.dtype(np.float16)}


def table_dtype(features: str) -> np.dtype:
    """The row dtype of ``--features`` ``features``; ``live`` models are evaluated on float32
    tables, which give their live outputs (``tests/test_frozen.py``).

    :param features: a ``--features`` choice (``table``, ``table-fp16`` or ``live``).
    """
    return TABLE_DTYPES.get(features, TABLE_DTYPES["table"])


def model_table_dtype(model) -> np.dtype:
    """The row dtype of the tables a saved model trained on (float32 for models saved before
    float16 tables, which record no ``features``).

    :param model: a loaded SB3 model (its ``affnav`` record, :func:`affnav_sb3.models.stamp`).
    """
    return table_dtype((getattr(model, "affnav", None) or {}).get("features", "table"))


def table_dirs(
    dataset: str | os.PathLike[str],
    network: str,
    key: str,
    image_size: int,
    dtype: np.dtype = TABLE_DTYPES["table"],
) -> tuple[Path, ...]:
    """Where the table of one (dataset version, frozen network, frame size, dtype) is read
    from, first to last: where it is built, then the read-only dataset folder's own copy (see
    :func:`~affnav_sb3.dataset.store.derived_roots`).

    :param network: the network's name in the extractor (``classifier``, ``encoder``, ...).
    :param key: its ``network_key``.
    :param dtype: its rows' dtype, a value of :data:`TABLE_DTYPES`.
    """
    root = Path(dataset).expanduser().resolve()
    manifest = sha256_file(root / "manifest.json")
    # float32 keeps the name it had before float16 tables existed, so those tables stay valid.
    suffix = "" if np.dtype(dtype) == np.float32 else f"_{np.dtype(dtype).name}"
    name = f"{manifest[:16]}_{network}_{key[:16]}_{image_size}{suffix}"
    return tuple(base / "features" / name for base in derived_roots(root))


class FeatureTable:
    """The ``(n_frames, network_dim)`` rows of one frozen network's outputs, in frame order.

    Stored as one memory-mapped ``.npy`` per scene with a SHA-256 sidecar, built on first use
    of the scene (like the frame cache), so a run that reads a few scenes computes only those.
    Indexing with an integer array gathers rows across scenes.

    :param dataset: dataset folder.
    :param extractor: a features extractor with the ``FrozenFeatures`` mixin.
    :param network: the name of one of its frozen networks.
    :param image_size: the env's frame size.
    :param progress: show a progress bar while a scene is computed.
    :param dtype: the rows' dtype on disk, a value of :data:`TABLE_DTYPES` (rows are read as
        float32).
    """

    def __init__(
        self,
        dataset: str | os.PathLike[str],
        extractor,
        network: str,
        image_size: int = 64,
        progress: bool = True,
        dtype: np.dtype = TABLE_DTYPES["table"],
    ) -> None:
        self.root = Path(dataset).expanduser().resolve()
        self.data = Dataset.load(self.root)
        self.extractor, self.size, self.progress = extractor, int(image_size), progress
        self.network = network
        self.dtype = np.dtype(dtype)
        if self.dtype not in TABLE_DTYPES.values():
            raise ValueError(f"unknown table dtype {self.dtype}; valid: float32, float16")
        self.key = extractor.network_key(network)
        self.folders = table_dirs(self.root, network, self.key, self.size, self.dtype)
        self.folder = self.folders[0]
        self.names = list(self.data.manifest["scenes"])
        self.offsets = np.array([self.data.frame_offsets[n] for n in self.names] + [self.n_frames])
        self._scenes: dict[int, np.ndarray] = {}

    @property
    def n_frames(self) -> int:
        return self.data.n_frames

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_frames, int(self.extractor.network_dim(self.network)))

    ndim = 2

    def __len__(self) -> int:
        return self.n_frames

    def __getitem__(self, index: np.ndarray) -> np.ndarray:
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        out = np.empty((len(index), self.shape[1]), dtype=np.float32)
        which = np.searchsorted(self.offsets, index, side="right") - 1
        for k in np.unique(which):
            sel = which == k
            out[sel] = self.scene(int(k))[index[sel] - self.offsets[k]]
        return out

    def scene(self, k: int) -> np.ndarray:
        """The rows of the ``k``-th scene (manifest order), built and checked on first use."""
        if k not in self._scenes:
            name = self.names[k]
            # A complete table (its sidecar is written last) is read without the lock, so a
            # read-only dataset that holds its tables needs no lock file.
            found = [f / f"{name}.npy" for f in self.folders if (f / f"{name}.sha256").is_file()]
            path = found[0] if found else self.folder / f"{name}.npy"
            if str(path) not in _VERIFIED:
                sha = path.with_suffix(".sha256")
                if not found:
                    self._build_locked(name, path)
                if sha.read_text().split() != [self.key, sha256_file(path)]:
                    raise DatasetError(
                        f"feature table {path} does not match {sha.name}; delete "
                        f"{path.parent} and rerun (tables are rebuilt lazily)"
                    )
                rows = np.load(path, mmap_mode="r")
                if rows.dtype != self.dtype:  # e.g. a float32 file copied into a float16 table
                    raise DatasetError(
                        f"feature table {path} holds {rows.dtype} rows, its folder {self.dtype}; "
                        f"delete {path.parent} and rerun (tables are rebuilt lazily)"
                    )
                _VERIFIED[str(path)] = rows
            self._scenes[k] = _VERIFIED[str(path)]
        return self._scenes[k]

    def _build_locked(self, name: str, path: Path) -> None:
        """Build one scene's rows under its lock: another builder waits, then reads them."""
        sha = path.with_suffix(".sha256")
        build_once(sha, [path], lambda: self._build(name, path), f"the feature table {path}")

    def build_all(self, splits: tuple[str, ...] = ("train", "val", "test")) -> None:
        """Compute (or check) every scene of ``splits`` now, with a progress bar over scenes,
        so that training does not pause at each scene's first visit. A scene that another
        process is building is put off while others are free, and read once it is written:
        two processes that start together split the scenes."""
        todo = [k for k, n in enumerate(self.names) if self.data.scenes[n]["split"] in splits]
        stages = ProgressLog(f"{self.network} feature table", len(todo), log, unit="scene")
        pending = list(todo)
        with tqdm(
            total=len(todo), desc="frozen features", unit="scene", disable=not self.progress
        ) as bar:
            while pending:
                # The next scene that no other process is building; when all are, wait on one.
                k = next((k for k in pending if not self._built_elsewhere(k)), pending[0])
                pending.remove(k)
                self.scene(k)
                bar.update(1)
                stages.step(self.names[k])

    def _built_elsewhere(self, k: int) -> bool:
        """Whether another process holds the build lock of the ``k``-th scene's rows now."""
        name = self.names[k]
        if k in self._scenes or any((f / f"{name}.sha256").is_file() for f in self.folders):
            return False
        lock = build_lock_path(self.folder / f"{name}.sha256")
        if not lock.exists():  # a holder keeps its lock file until it releases it
            return False
        try:
            with build_lock(lock, wait=False) as held:
                return not held
        except OSError:  # e.g. another user's lock file: build_once says so in one line
            return False

    def _build(self, name: str, path: Path) -> None:
        cache = CacheBackend(self.root, self.size, lambda r: detector_for_scene(r, self.data.tools))
        rgb = cache._load(self.data.scenes[name])[0]
        rows = np.empty((len(rgb), self.shape[1]), dtype=self.dtype)
        bar = tqdm(
            total=len(rgb),
            desc=f"{self.network} features {name}",
            unit="frame",
            leave=False,
            disable=not self.progress,
            mininterval=2,
        )
        for i in range(0, len(rgb), BATCH):
            # Exactly what SB3's preprocess_obs hands the extractor: uint8 / 255 as float32.
            x = th.from_numpy(np.array(rgb[i : i + BATCH])).float() / 255.0
            rows[i : i + len(x)] = self.extractor.network_rows(self.network, x).numpy()
            bar.update(len(x))
        bar.close()
        with atomic_path(path, ".npy") as tmp:
            np.save(tmp, rows)
        write_atomic(path.with_suffix(".sha256"), f"{self.key} {sha256_file(path)}\n")
        log.debug("wrote %s (%.1f MB)", path, path.stat().st_size / 1e6)


def attach(
    extractor,
    dataset: str | os.PathLike[str],
    image_size: int = 64,
    progress: bool = True,
    build: tuple[str, ...] = (),
    dtype: np.dtype = TABLE_DTYPES["table"],
) -> list[FeatureTable]:
    """Attach the (lazily built) feature tables of every frozen network of ``extractor``.

    :param build: splits whose scenes are computed now rather than at their first visit.
    :param dtype: the tables' row dtype (:func:`table_dtype` of the run's ``--features``).
    """
    tables = []
    for name in extractor.frozen_networks:
        table = FeatureTable(dataset, extractor, name, image_size, progress, dtype)
        if build:
            table.build_all(build)
        extractor.attach_feature_table(name, table, table.key)
        tables.append(table)
    return tables


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Precompute a model's frozen features.")
    ap.add_argument("--model", type=Path, required=True, help="a saved model.zip")
    ap.add_argument("--dataset", type=Path, help="dataset folder (default: the model's)")
    args = ap.parse_args(argv)
    from affnav_sb3.models import UsageError, load_model, model_dataset

    try:
        model = load_model(args.model)
        dataset = args.dataset or model_dataset(model)
        extractor = model.policy.features_extractor
        if not hasattr(extractor, "frozen_networks"):
            raise UsageError(f"{args.model}'s extractor has no frozen networks")
        size = model.observation_space["rgb"].shape[-1]  # (3, size, size): the one size read
        dtype = model_table_dtype(model)
        tables = attach(extractor, dataset, size, True, ("train", "val", "test"), dtype)
    except (ValueError, FileNotFoundError, DatasetError, UsageError) as e:
        sys.exit(f"error: {e}")
    for t in tables:
        mb = t.shape[0] * t.shape[1] * t.dtype.itemsize / 1e6
        print(
            f"{t.network}: {t.shape[0]} frames x {t.shape[1]} {t.dtype} ({mb:.0f} MB) in {t.folder}"
        )


class FeatureTableCallback(BaseCallback):
    """Attach the offline feature table when training starts: how rl_zoo3 runs (which builds
    the model itself) get the same speed as ``affnav_sb3.train``. Named in the zoo config's
    ``callback`` entry.

    :param dataset: the dataset folder the env reads.
    :param image_size: the env's frame size (None: that of the model's observations).
    :param features: ``table`` (float32 rows) or ``table-fp16`` (:data:`TABLE_DTYPES`).
    """

    def __init__(self, dataset: str, image_size: int | None = None, features: str = "table"):
        super().__init__()
        if features not in TABLE_DTYPES:
            raise ValueError(f"unknown features {features!r}; valid: {', '.join(TABLE_DTYPES)}")
        self.dataset, self.image_size, self.features = dataset, image_size, features

    def _on_training_start(self) -> None:
        extractor = self.model.policy.features_extractor
        if hasattr(extractor, "frozen_networks"):
            dtype = TABLE_DTYPES[self.features]
            size = self.image_size or self.model.observation_space["rgb"].shape[-1]
            attach(extractor, self.dataset, size, dtype=dtype)

    def _on_step(self) -> bool:
        return True


if __name__ == "__main__":
    main()

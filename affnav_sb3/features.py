"""Offline frozen features: every cached frame's frozen-network outputs, computed once.

    python -m affnav_sb3.features --model logs/a2c/AffNav-AffordanceNav-v0_1/best_model.zip

SAVN never runs its ResNet while training: it reads one pre-extracted feature map per grid
state. This module does the same for any extractor with the
:class:`~affnav_sb3.extractors.frozen.FrozenFeatures` mixin. It runs the extractor's own
:meth:`frozen_rows` over every frame of the dataset's frame cache, in the dataset's frame order
(the env's ``frame_index``), and writes one float32 row per frame to a ``.npy`` file beside the
frames. ``train``, ``evaluate`` and ``experiments`` build the table lazily on first use.

A table is named and checked by the dataset manifest's SHA-256 and the extractor's
``frozen_key`` (its frozen weights, output layout and frame size), and it carries a SHA-256
sidecar checked once per process, as the frame cache does. So features of another classifier or
of another dataset version are never read. One writer at a time builds a table, under a file
lock; the others wait and then read it.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import logging
import os
import sys
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from affnav_sb3.benchmark.store import DatasetError, sha256_file, write_atomic
from affnav_sb3.envs.affordance_nav import Dataset
from affnav_sb3.envs.frames import CacheBackend
from affnav_sb3.perception.detector import detector_for_scene

log = logging.getLogger(__name__)
BATCH = 256
_OPEN: dict[str, np.ndarray] = {}


def table_path(dataset: str | os.PathLike[str], key: str, image_size: int) -> Path:
    """Where the table of one (dataset version, frozen networks, frame size) lives.

    :param key: the extractor's ``frozen_key``.
    """
    root = Path(dataset).expanduser().resolve()
    manifest = hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest()
    return root / "features" / f"{manifest[:16]}_{key[:16]}_{image_size}.npy"


def feature_table(
    dataset: str | os.PathLike[str], extractor, image_size: int = 64, progress: bool = True
) -> np.ndarray:
    """The memory-mapped ``(n_frames, frozen_dim)`` table of ``extractor`` on ``dataset``,
    built first if it does not exist yet.

    :param dataset: dataset folder.
    :param extractor: a features extractor with the ``FrozenFeatures`` mixin.
    :param image_size: the env's frame size.
    :param progress: show a progress bar while building.
    """
    path = table_path(dataset, extractor.frozen_key, image_size)
    if str(path) in _OPEN:
        return _OPEN[str(path)]
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second builder waits, then finds the table
        if not path.with_suffix(".json").is_file():
            _build(Path(dataset), extractor, image_size, path, progress)
    meta = json.loads(path.with_suffix(".json").read_text())
    if meta.get("frozen_key") != extractor.frozen_key or sha256_file(path) != meta.get("sha256"):
        raise DatasetError(
            f"feature table {path} does not match its {path.with_suffix('.json').name}; "
            f"delete both and rerun (tables are rebuilt lazily)"
        )
    table = np.load(path, mmap_mode="r")
    _OPEN[str(path)] = table
    return table


def attach(extractor, dataset: str | os.PathLike[str], image_size: int = 64) -> np.ndarray:
    """Build (if needed) and attach the table of ``extractor`` on ``dataset``; return it."""
    table = feature_table(dataset, extractor, image_size)
    extractor.attach_feature_table(table, extractor.frozen_key)
    return table


def _build(root: Path, extractor, size: int, path: Path, progress: bool) -> None:
    data = Dataset.load(root)
    cache = CacheBackend(root, size, lambda rec: detector_for_scene(rec, data.tools))
    tmp = path.with_name(f".tmp.{path.name}")
    out = np.lib.format.open_memmap(
        tmp, mode="w+", dtype=np.float32, shape=(data.n_frames, extractor.frozen_dim)
    )
    bar = tqdm(total=data.n_frames, desc="frozen features", unit="frame", disable=not progress)
    for name in data.manifest["scenes"]:
        rgb = cache._load(data.scenes[name])[0]
        start = data.frame_offsets[name]
        for i in range(0, len(rgb), BATCH):
            # Exactly what SB3's preprocess_obs hands the extractor: uint8 / 255 as float32.
            x = th.as_tensor(np.asarray(rgb[i : i + BATCH])).float() / 255.0
            out[start + i : start + i + len(x)] = extractor.frozen_rows(x).numpy()
            bar.update(len(x))
    bar.close()
    out.flush()
    del out
    os.replace(tmp, path)
    meta = {
        "frozen_key": extractor.frozen_key,
        "layout": {k: list(v) for k, v in extractor.frozen_layout.items()},
        "n_frames": data.n_frames,
        "image_size": size,
        "manifest": str(root / "manifest.json"),
        "sha256": sha256_file(path),
    }
    write_atomic(path.with_suffix(".json"), json.dumps(meta, indent=1) + "\n")
    log.info("wrote %s (%.1f MB)", path, path.stat().st_size / 1e6)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Precompute a model's frozen features.")
    ap.add_argument("--model", type=Path, required=True, help="a saved model.zip")
    ap.add_argument("--dataset", type=Path, help="dataset folder (default: the model's)")
    ap.add_argument("--image-size", type=int, default=64)
    args = ap.parse_args(argv)
    from affnav_sb3.models import load_model, model_dataset

    try:
        model = load_model(args.model)
        dataset = args.dataset or model_dataset(model)
        table = feature_table(dataset, model.policy.features_extractor, args.image_size)
    except (ValueError, FileNotFoundError, DatasetError) as e:
        sys.exit(f"error: {e}")
    mb = table.nbytes / 1e6
    print(f"{table.shape[0]} frames x {table.shape[1]} floats ({mb:.0f} MB)")


if __name__ == "__main__":
    main()


class FeatureTableCallback(BaseCallback):
    """Attach the offline feature table when training starts: how rl_zoo3 runs (which builds
    the model itself) get the same speed as ``affnav_sb3.train``. Named in the zoo config's
    ``callback`` entry.

    :param dataset: the dataset folder the env reads.
    :param image_size: the env's frame size.
    """

    def __init__(self, dataset: str, image_size: int = 64) -> None:
        super().__init__()
        self.dataset, self.image_size = dataset, image_size

    def _on_training_start(self) -> None:
        extractor = self.model.policy.features_extractor
        if hasattr(extractor, "attach_feature_table"):
            attach(extractor, self.dataset, self.image_size)

    def _on_step(self) -> bool:
        return True

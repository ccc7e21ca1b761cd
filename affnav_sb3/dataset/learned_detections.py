"""A learned detector's outputs for every cached frame, stored as data.

The env stays model-agnostic: ``detector="learned"`` reads these rows and never runs a network.
``python -m affnav_sb3.perception.train_detector`` writes them once per (dataset version,
checkpoint, frame size), like the frozen features of :mod:`affnav_sb3.features`:

    DATASET/detections/<manifest sha[:16]>_<checkpoint sha[:16]>_<size>/
        meta.json           tools, checkpoint SHA-256, dataset manifest SHA-256
        <scene>.npy         (n_states, n_tools, 5) float32: confidence, x1, y1, x2, y2
        <scene>.sha256      checked once per process

So rows of another checkpoint or of another dataset version are never read: they live under
another name. A checkpoint trained for another tool list is refused when the rows are written.
They live in the dataset folder beside ``detector.pt`` (76 MB for ``small``), not under
``$AFFNAV_CACHE``: the env reads them but never rebuilds them, as it never builds a dataset.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from affnav_sb3.atomic import atomic_path, build_lock, remove_temporaries
from affnav_sb3.dataset.detections import detector_for_scene
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.frames import CacheBackend
from affnav_sb3.dataset.store import DatasetError, sha256_file, write_atomic
from affnav_sb3.progress_log import ProgressLog

log = logging.getLogger(__name__)

#: The dataset's detector checkpoint, beside its other trained networks.
CHECKPOINT = "detector.pt"
#: The frame side the detector runs on. Rows are normalised and indexed by agent state, so envs
#: of any ``image_size`` and either backend read the same rows.
FRAME_SIZE = 64
BATCH = 512
_VERIFIED: dict[str, np.ndarray] = {}
_SHA: dict[tuple[str, int, int], str] = {}


def checkpoint_sha(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a checkpoint file, memoised per (path, size, mtime) within a process."""
    p = Path(path).resolve()
    st = p.stat()
    key = (str(p), st.st_size, st.st_mtime_ns)
    if key not in _SHA:
        _SHA[key] = sha256_file(p)
    return _SHA[key]


def detections_dir(
    dataset: str | os.PathLike[str], checkpoint: str | os.PathLike[str], size: int = FRAME_SIZE
) -> Path:
    """Where the rows of one (dataset version, checkpoint, frame size) live."""
    root = Path(dataset).expanduser().resolve()
    manifest = sha256_file(root / "manifest.json")
    return root / "detections" / f"{manifest[:16]}_{checkpoint_sha(checkpoint)[:16]}_{size}"


def train_hint(dataset: Path, checkpoint: Path) -> str:
    """The command that trains ``checkpoint`` (or, when trained, stores its rows)."""
    return f"python -m affnav_sb3.perception.train_detector --dataset {dataset} --out {checkpoint}"


def write_detections(
    dataset: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    tools: list[str],
    detect: Callable[[np.ndarray], np.ndarray],
    size: int = FRAME_SIZE,
    progress: bool = True,
) -> Path:
    """Run ``detect`` over every cached frame of the dataset and store its rows (skipping the
    scenes already written), under a file lock so that parallel callers write each scene once.

    :param dataset: the dataset folder.
    :param checkpoint: the detector's checkpoint file (its hash names the folder).
    :param tools: the detector's output rows; must be the dataset's tool list.
    :param detect: ``(B, 3, size, size) uint8 -> (B, n_tools, 5) float32`` rows.
    :return: the folder.
    """
    root = Path(dataset).expanduser().resolve()
    data = Dataset.load(root)
    if list(tools) != list(data.tools):
        raise DatasetError(
            f"{checkpoint} detects {len(tools)} tool types but {root} has {len(data.tools)} "
            f"(or another order); retrain it: {train_hint(root, Path(checkpoint))}"
        )
    folder = detections_dir(root, checkpoint, size)
    folder.mkdir(parents=True, exist_ok=True)
    meta = {
        "tools": list(tools),
        "checkpoint_sha256": checkpoint_sha(checkpoint),
        "manifest_sha256": sha256_file(root / "manifest.json"),
    }
    cache = CacheBackend(
        root, size, lambda r: detector_for_scene(r, data.tools), show_progress=progress
    )
    names = list(data.manifest["scenes"])
    stages = ProgressLog("learned detections", len(names), log, unit="scene")
    with build_lock(folder / "write.lock"):
        for name in tqdm(names, desc="learned detections", unit="scene", disable=not progress):
            path = folder / f"{name}.npy"
            if path.with_suffix(".sha256").is_file():
                stages.step(f"{name} (stored before)")
                continue
            # Holding the lock, no live writer exists: temporaries are a killed run's.
            remove_temporaries(path, path.with_suffix(".sha256"))
            rgb = cache._load(data.scenes[name])[0]
            rows = np.empty((len(rgb), len(tools), 5), dtype=np.float32)
            for i in range(0, len(rgb), BATCH):
                rows[i : i + BATCH] = detect(np.array(rgb[i : i + BATCH]))
            with atomic_path(path, ".npy") as tmp:
                np.save(tmp, rows)
            write_atomic(path.with_suffix(".sha256"), sha256_file(path) + "\n")
            stages.step(name)
        remove_temporaries(folder / "meta.json")
        write_atomic(folder / "meta.json", json.dumps(meta, indent=1) + "\n")
    return folder


class LearnedDetections:
    """Reads the stored rows of one checkpoint (see the module docstring).

    :param data: the dataset.
    :param checkpoint: the detector checkpoint (default ``DATASET/detector.pt``); only its
        bytes are hashed, the model is never loaded.
    :param size: the frame side the detector ran on.
    """

    def __init__(
        self, data: Dataset, checkpoint: str | os.PathLike[str] | None, size: int = FRAME_SIZE
    ):
        self.data = data
        ckpt = Path(checkpoint) if checkpoint else Path(data.root) / CHECKPOINT
        if not ckpt.is_file():
            raise DatasetError(
                f"no detector checkpoint {ckpt} (collect trains it unless --no-detector); "
                f"train one with {train_hint(Path(data.root), ckpt)} (or use detector='gt')"
            )
        self.folder = detections_dir(data.root, ckpt, size)
        meta = self.folder / "meta.json"
        if not meta.is_file():
            raise DatasetError(
                f"no stored detections of {ckpt} for {data.root} at {size}px; write them with "
                f"{train_hint(Path(data.root), ckpt)} (a trained checkpoint is not retrained)"
            )
        tools = json.loads(meta.read_text())["tools"]
        if tools != list(data.tools):
            raise DatasetError(f"{meta}: detections for other tools than {data.root}'s; delete it")
        self._scenes: dict[str, np.ndarray] = {}

    def rows(self, scene: str, state: int) -> np.ndarray:
        """The ``(n_tools, 5)`` rows of one agent state."""
        return np.array(self.scene_rows(scene)[state])

    def scene_rows(self, scene: str) -> np.ndarray:
        """The read-only ``(n_states, n_tools, 5)`` rows of every state of one scene."""
        if scene not in self._scenes:
            path = self.folder / f"{scene}.npy"
            if str(path) not in _VERIFIED:
                sha = path.with_suffix(".sha256")
                if not sha.is_file() or sha.read_text().split() != [sha256_file(path)]:
                    raise DatasetError(
                        f"stored detections {path} are missing or do not match {sha.name}; "
                        f"delete {self.folder} and rerun the detector command"
                    )
                # A plain ndarray view of the map: no np.memmap overhead on every row read.
                _VERIFIED[str(path)] = np.load(path, mmap_mode="r").view(np.ndarray)
            self._scenes[scene] = _VERIFIED[str(path)]
        return self._scenes[scene]


def default_noise() -> dict:
    """The ``"noisy"`` detector's rates (``data/detector_noise.json``, with their source)."""
    from importlib import resources

    text = resources.files("affnav_sb3.dataset").joinpath("data", "detector_noise.json").read_text()
    return {k: v for k, v in json.loads(text).items() if not k.startswith("_")}

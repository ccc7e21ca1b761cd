"""Observation backends: render live in pybullet, or read a pre-rendered, memory-mapped cache.

Both return the same :class:`View` for an agent state; the cache is built from the live renderer,
so its pixels equal the live ones exactly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from affnav_sb3.atomic import atomic_path
from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.dataset.store import (
    DatasetError,
    build_once,
    derived_roots,
    frame_paths,
    sha256_file,
    write_atomic,
)
from affnav_sb3.progress_log import ProgressLog, stderr_is_terminal

log = logging.getLogger(__name__)


@dataclass
class View:
    rgb: np.ndarray  # (3, H, W) uint8
    instance: np.ndarray  # (H, W) int16
    depth: np.ndarray | None = None
    detections: np.ndarray | None = None  # ground truth, precomputed by the cache


class LiveBackend:
    """Renders each state with pybullet; keeps a few scenes open."""

    def __init__(self, size: int, depth: bool = False, max_open: int = 32):
        self.size, self.depth, self.max_open = size, depth, max_open
        self._scenes: dict[str, object] = {}

    def scene(self, record: dict):
        from affnav_sb3.world.build import build_scene

        name = record["scene"]
        if name not in self._scenes:
            if len(self._scenes) >= self.max_open:
                self._scenes.pop(next(iter(self._scenes))).close()
            self._scenes[name] = build_scene(record["floorplan"], record["variant"])
        return self._scenes[name]

    def view(self, record: dict, state: int) -> View:
        scene = self.scene(record)
        f = scene.render(
            grid_for(record["floorplan"]).agent_state(state), self.size, depth=self.depth
        )
        return View(
            np.ascontiguousarray(f.rgb.transpose(2, 0, 1)), f.instance.astype(np.int16), f.depth
        )

    def close(self) -> None:
        for s in self._scenes.values():
            s.close()
        self._scenes.clear()


class CacheBackend:
    """Every agent state of a scene pre-rendered into ``frames/<scene>_<size>.*.npy`` arrays (in
    the dataset folder, or under ``$AFFNAV_CACHE``: :func:`~affnav_sb3.dataset.store.cache_root`),
    memory-mapped, and checked against a SHA-256 sidecar. Missing scenes are rendered lazily,
    one writer per scene under a lock; a read-only dataset's own complete frames are read as
    they are (:func:`~affnav_sb3.dataset.store.derived_roots`).

    :param show_progress: a per-frame bar while a scene renders; by default only on a terminal.
    """

    def __init__(self, dataset: Path, size: int, detector_for, show_progress: bool | None = None):
        self.dataset = Path(dataset)
        self.roots = tuple(base / "frames" for base in derived_roots(dataset))
        self.root = self.roots[0]
        self.size = size
        self.detector_for = detector_for  # record -> GroundTruthDetector
        # A per-frame bar in a log file is a stream of carriage returns: the callers' per-scene
        # ProgressLog lines say it there instead.
        self.show_progress = stderr_is_terminal() if show_progress is None else show_progress
        self._open: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def _paths(self, name: str) -> tuple[Path, ...]:
        return frame_paths(self.dataset, name, self.size, frames=self.root)

    def build(self, record: dict) -> None:
        """Render all states of one scene (what ``collect --frames`` runs)."""
        live = LiveBackend(self.size)
        grid = grid_for(record["floorplan"])
        rgb = np.zeros((grid.n_states, 3, self.size, self.size), dtype=np.uint8)
        inst = np.zeros((grid.n_states, self.size, self.size), dtype=np.int16)
        detect = self.detector_for(record)
        det = np.zeros((grid.n_states, detect.n_rows, 5), dtype=np.float32)
        for s in tqdm(
            range(grid.n_states),
            desc=f"rendering {record['scene']}",
            unit="frame",
            disable=not self.show_progress,
            leave=False,
            mininterval=2,
        ):
            v = live.view(record, s)
            rgb[s], inst[s], det[s] = v.rgb, v.instance, detect(v.instance)
        live.close()
        *paths, p_sha = self._paths(record["scene"])
        self.root.mkdir(parents=True, exist_ok=True)
        for path, arr in zip(paths, (rgb, inst, det)):
            with atomic_path(path, ".npy") as tmp:
                np.save(tmp, arr)
        write_atomic(p_sha, " ".join(sha256_file(p) for p in paths) + "\n")

    def _complete(self, record: dict) -> Path | None:
        """The first frames folder that holds the scene's complete frames, if any."""
        # The sidecar is written last: where it exists, the frames are complete.
        for root in self.roots:
            if frame_paths(self.dataset, record["scene"], self.size, root)[3].exists():
                return root
        return None

    def _load(self, record: dict) -> tuple[np.ndarray, ...]:
        name = record["scene"]
        if name not in self._open:
            found = self._complete(record)
            folder = found or self.root
            *paths, p_sha = frame_paths(self.dataset, name, self.size, folder)
            key = str(paths[0].resolve())
            if key not in _VERIFIED:  # hash once per process; envs then share the memmaps
                if found is None:
                    self._build_locked(record)
                if p_sha.read_text().split() != [sha256_file(p) for p in paths]:
                    raise DatasetError(
                        f"frame cache {paths[0]} does not match {p_sha.name}; delete "
                        f"{p_sha.parent} and rerun (frames are rebuilt lazily)"
                    )
                # Plain ndarray views of the maps: no np.memmap overhead on every frame read.
                _VERIFIED[key] = tuple(np.load(p, mmap_mode="r").view(np.ndarray) for p in paths)
            self._open[name] = _VERIFIED[key]
        return self._open[name]

    def _build_locked(self, record: dict) -> None:
        """Render one scene under its lock: a parallel process waits, then reads the frames."""
        *paths, p_sha = self._paths(record["scene"])
        build_once(p_sha, paths, lambda: self.build(record), f"the frame cache {paths[0]}")

    def view(self, record: dict, state: int) -> View:
        rgb, inst, det = self._load(record)
        return View(np.array(rgb[state]), np.array(inst[state]), detections=np.array(det[state]))

    def close(self) -> None:
        self._open.clear()


_VERIFIED: dict[str, tuple[np.ndarray, ...]] = {}


def _ground_truth_cache(root: Path, size: int, show_progress: bool | None = None):
    """``(dataset, its CacheBackend)``, frames labelled with ground-truth detections."""
    from affnav_sb3.dataset.detections import detector_for_scene
    from affnav_sb3.dataset.folder import Dataset

    data = Dataset.load(root)

    def detect(rec: dict):
        return detector_for_scene(rec, data.tools)

    return data, CacheBackend(root, size, detect, show_progress)


def _render_scene(task: tuple[str, int, str]) -> str:
    """Pool task: render (or find rendered) one scene's frames; another process verifies them."""
    root, size, name = task
    data, cache = _ground_truth_cache(Path(root), size, show_progress=False)
    cache._build_locked(data.scenes[name])
    return name


def render_frames(root: Path, sizes: list[int], workers: int = 1) -> None:
    """Pre-render (or verify) the cache backend's frames of every scene of a dataset.

    :param root: the dataset folder.
    :param sizes: frame sides in pixels.
    :param workers: processes rendering scenes in parallel (pybullet renders on one core).
    """
    for size in sizes:
        data, cache = _ground_truth_cache(root, size)
        records = list(data.scenes.values())
        stages = ProgressLog(f"frame cache {size}px", len(records), log, unit="scene")
        todo = [(str(root), size, r["scene"]) for r in records if cache._complete(r) is None]
        if workers > 1 and todo:
            import multiprocessing as mp

            # Each scene is built under its own lock, so this and any other writer share the work.
            with mp.get_context("spawn").Pool(min(workers, len(todo))) as pool:
                for name in tqdm(
                    pool.imap_unordered(_render_scene, todo),
                    total=len(todo),
                    desc=f"frames {size}px",
                    unit="scene",
                ):
                    stages.step(name)
        pooled = workers > 1 and bool(todo)
        # Renders what is left serially, and verifies every scene once.
        for rec in tqdm(records, desc=f"frames {size}px", unit="scene", disable=pooled):
            cache._load(rec)
            if not pooled:
                stages.step(rec["scene"])

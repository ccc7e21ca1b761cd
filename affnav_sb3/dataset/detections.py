"""Tool-object detectors: one row per tool type, ``[confidence, x1, y1, x2, y2]`` normalised.

:class:`GroundTruthDetector` reads the instance segmentation: per tool type it keeps the instance
with the most pixels (the paper keeps the highest-confidence detection per class). An optional
:class:`DetectorNoise` turns it into a realistic detector, for studies of detection errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from numbers import Real

import numpy as np


@dataclass(frozen=True)
class DetectorNoise:
    """:param miss_rate: probability that a present tool is not reported.
    :param box_jitter: std of the Gaussian added to box corners (image fractions).
    :param false_positive_rate: probability per absent tool type of a spurious random box."""

    miss_rate: float = 0.0
    box_jitter: float = 0.0
    false_positive_rate: float = 0.0

    def __post_init__(self) -> None:
        # numpy compares a rate of 1.5 or -1 without complaint: it would just act as 1 or 0.
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, Real) and not isinstance(value, bool) and math.isfinite(value)
            if f.name == "box_jitter":
                if not ok or value < 0:
                    raise ValueError(
                        f"DetectorNoise.box_jitter must be a finite number >= 0 (a std in image "
                        f"fractions), got {value!r}"
                    )
            elif not ok or not 0 <= value <= 1:
                raise ValueError(
                    f"DetectorNoise.{f.name} must be a probability in [0, 1], got {value!r}"
                )

    def apply(self, det: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        det = det.copy()
        present = det[:, 0] > 0
        miss = present & (rng.random(len(det)) < self.miss_rate)
        det[miss] = 0
        keep = present & ~miss
        if self.box_jitter > 0 and keep.any():
            det[keep, 1:] = np.clip(
                det[keep, 1:] + rng.normal(0, self.box_jitter, (keep.sum(), 4)), 0, 1
            )
            det[keep, 0] = np.clip(1 - rng.random(keep.sum()) * 0.3, 0.05, 1)
        fp = ~present & (rng.random(len(det)) < self.false_positive_rate)
        if fp.any():
            c = rng.random((fp.sum(), 2)) * 0.8
            s = rng.random((fp.sum(), 2)) * 0.2 + 0.05
            det[fp] = np.column_stack([rng.random(fp.sum()) * 0.5 + 0.05, c, np.minimum(c + s, 1)])
        return det.astype(np.float32)


class GroundTruthDetector:
    """Detections from an instance-segmentation frame.

    :param object_rows: for each object id of the scene, its tool-type row or -1.
    """

    def __init__(self, object_rows: np.ndarray, n_rows: int):
        self.rows = np.asarray(object_rows, dtype=np.int64)
        self.n_rows = n_rows

    def __call__(self, instance: np.ndarray) -> np.ndarray:
        h, w = instance.shape
        out = np.zeros((self.n_rows, 5), dtype=np.float32)
        best = np.zeros(self.n_rows, dtype=np.int64)
        ids, counts = np.unique(instance[instance >= 0], return_counts=True)
        for oid, n in zip(ids, counts):
            row = self.rows[oid] if oid < len(self.rows) else -1
            if row < 0 or n <= best[row]:
                continue
            ys, xs = np.nonzero(instance == oid)
            best[row] = n
            out[row] = (1.0, xs.min() / w, ys.min() / h, (xs.max() + 1) / w, (ys.max() + 1) / h)
        return out


def detector_for_scene(record: dict, tools: list[str]) -> GroundTruthDetector:
    """The ground-truth detector of one scene record, with one row per type in ``tools``."""
    index = {t: k for k, t in enumerate(tools)}
    rows = np.full(max(o["id"] for o in record["objects"]) + 1, -1)
    for o in record["objects"]:
        rows[o["id"]] = index.get(o["type"], -1)
    return GroundTruthDetector(rows, len(tools))


def instance_boxes(
    instance: np.ndarray, object_rows: np.ndarray, min_pixels: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Every tool instance of one frame: its tool-type row and pixel box.

    What a detector is trained and scored on (all instances; the env's row per type is the
    largest of them, :class:`GroundTruthDetector`).

    :param instance: ``(H, W)`` instance segmentation (object ids, -1 for none).
    :param object_rows: for each object id of the scene, its tool-type row or -1.
    :param min_pixels: instances with fewer visible pixels are dropped (slivers at the frame's
        edge that no detector can be asked to find).
    :return: ``(rows (n,), boxes (n, 4) as x1, y1, x2, y2 in pixels, exclusive ends)``.
    """
    ids, counts = np.unique(instance[instance >= 0], return_counts=True)
    keep = (counts >= min_pixels) & (ids < len(object_rows))
    ids = ids[keep]
    rows = np.asarray(object_rows)[ids] if len(ids) else np.zeros(0, np.int64)
    ids, rows = ids[rows >= 0], rows[rows >= 0]
    boxes = np.zeros((len(ids), 4), dtype=np.float32)
    for k, oid in enumerate(ids):
        ys, xs = np.nonzero(instance == oid)
        boxes[k] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    return rows.astype(np.int64), boxes

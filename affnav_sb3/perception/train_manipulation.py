"""``python -m affnav_sb3.perception.train_manipulation --dataset DIR --out FILE``.

Trains the manipulation classifier (the paper's ResNet-18 over N_d manipulations) on frames of
the training scenes and reports mAP on the val scenes.

Labels follow the paper: a frame is labelled with the manipulations afforded at the agent's
place, propagated to frames within :data:`LABEL_RADIUS` of a target place, so that an affordance
is recognisable "even from a little further away". A place can afford several manipulations, so
the labels are multi-hot (one sigmoid per manipulation); a frame with none is the negative class.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from affnav_sb3.planning import MANIPULATIONS
from affnav_sb3.progress_log import ProgressLog

log = logging.getLogger(__name__)
LABEL_RADIUS = 0.5  # metres: two grid steps around a target place
FRAME_SIZE = 64
MIN_OBJECT_PIXELS = 4  # an object type is "in view" with at least this many pixels at 64 px


def place_labels(record: dict, radius: float = LABEL_RADIUS) -> np.ndarray:
    """``(n_positions, N_d)`` multi-hot labels of one scene's positions."""
    pos = np.asarray(record["positions"])
    labels = np.zeros((len(pos), len(MANIPULATIONS)), dtype=np.float32)
    for phrase, ks in record["targets"].items():
        if not ks:
            continue
        m = MANIPULATIONS.index(record["affordance_pairs"][phrase][0])
        d = np.linalg.norm(pos[:, None, :] - pos[None, ks, :], axis=-1).min(1)
        labels[d <= radius + 1e-6, m] = 1.0
    return labels


def frames_and_labels(
    dataset: Path, split: str, limit: int, seed: int, labeller=None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample up to ``limit`` (frame, label) pairs from one split's scenes (cached frames).

    :param labeller: ``(record, states, instance_maps) -> (n, C)`` labels; by default the
        manipulation labels of :func:`place_labels`.
    """
    from affnav_sb3.dataset.detections import detector_for_scene
    from affnav_sb3.dataset.episodes import grid_for
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.frames import CacheBackend
    from affnav_sb3.world.scene import HORIZONS, ROTATIONS

    data = Dataset.load(dataset)
    scenes = [r for r in data.scenes.values() if r["split"] == split]
    cache = CacheBackend(Path(dataset), FRAME_SIZE, lambda rec: detector_for_scene(rec, data.tools))
    rng = np.random.default_rng(seed)
    per_state = len(ROTATIONS) * len(HORIZONS)
    xs, ys = [], []
    quota = max(limit // max(len(scenes), 1), 1)
    # A dataset's first trainer renders the frame cache here, minutes per split: say so.
    stages = ProgressLog(f"{split} frames (rendered on first use)", len(scenes), log, "scene")
    for rec in scenes:
        grid = grid_for(rec["floorplan"])
        states = np.sort(rng.choice(grid.n_states, size=min(quota, grid.n_states), replace=False))
        rgb, inst, _ = cache._load(rec)
        xs.append(np.asarray(rgb[states]))
        if labeller is None:
            ys.append(place_labels(rec)[states // per_state])
        else:
            ys.append(labeller(rec, states, np.asarray(inst[states])))
        stages.step(rec["scene"])
    return np.concatenate(xs), np.concatenate(ys)


def object_type_names(dataset: Path) -> list[str]:
    """The object types of a dataset's scenes, sorted: the generic encoder's outputs."""
    from affnav_sb3.dataset.folder import Dataset

    data = Dataset.load(dataset)
    return sorted({o["type"] for r in data.scenes.values() for o in r["objects"]})


def object_labeller(types: list[str], min_pixels: int = MIN_OBJECT_PIXELS):
    """Multi-hot "which object types are in view" labels from instance maps: no affordance or
    manipulation information, as an ImageNet classifier has none."""
    column = {t: k for k, t in enumerate(types)}

    def label(record: dict, states: np.ndarray, instance: np.ndarray) -> np.ndarray:
        cols = np.full(max(o["id"] for o in record["objects"]) + 1, -1)
        for o in record["objects"]:
            cols[o["id"]] = column.get(o["type"], -1)
        out = np.zeros((len(states), len(types)), dtype=np.float32)
        for k, inst in enumerate(instance):
            ids, counts = np.unique(inst[inst >= 0], return_counts=True)
            c = cols[ids[(counts >= min_pixels) & (ids < len(cols))]]
            out[k, c[c >= 0]] = 1.0
        return out

    return label


def run(argv: list[str] | None, task: str) -> None:
    """The CLI of both frozen networks: the manipulation classifier and the generic encoder.

    :param task: ``"manipulation"`` or ``"object_types"``.
    """
    from affnav_sb3.perception.manipulation import save_classifier, train_classifier

    what = "manipulation classifier" if task == "manipulation" else "generic visual encoder"
    ap = argparse.ArgumentParser(description=f"Train the {what}.")
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True, help="checkpoint file (.pt)")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--train-frames", type=int, default=12_000)
    ap.add_argument("--val-frames", type=int, default=3_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = ap.parse_args(argv)
    for flag, value in (("--epochs", args.epochs), ("--train-frames", args.train_frames)):
        if value < 1:
            sys.exit(f"error: {flag} {value}: must be >= 1")
    if args.val_frames < 1:
        sys.exit(f"error: --val-frames {args.val_frames}: must be >= 1 (val mAP picks the epoch)")
    if not (args.dataset / "manifest.json").is_file():
        sys.exit(
            f"error: no dataset at {args.dataset}; build one with: python -m "
            f"affnav_sb3.collect --preset small --out {args.dataset}"
        )
    from affnav_sb3.dataset.store import DatasetError

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:  # a corrupt or truncated dataset file: one line naming it and the command that fixes it
        if task == "manipulation":
            names, labeller = list(MANIPULATIONS), None
        else:
            names = object_type_names(args.dataset)
            labeller = object_labeller(names)
        x, y = frames_and_labels(args.dataset, "train", args.train_frames, args.seed, labeller)
        vx, vy = frames_and_labels(args.dataset, "val", args.val_frames, args.seed + 1, labeller)
    except DatasetError as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")
    print(
        f"{len(x)} train / {len(vx)} val frames; {len(names)} outputs, mean positive share "
        f"{float(y.mean()):.3f}"
    )
    model, metrics = train_classifier(
        x,
        y,
        vx,
        vy,
        epochs=args.epochs,
        seed=args.seed,
        manipulations=names,
        task=task,
        progress=not args.no_progress,
    )
    save_classifier(model, args.out, metrics)
    per = ", ".join(f"{m} {v:.3f}" for m, v in zip(names, metrics["val_ap"]) if v == v)
    print(f"{what}: val mAP {metrics['val_map']:.3f} (AP per output: {per}); saved {args.out}")


def main(argv: list[str] | None = None) -> None:
    run(argv, "manipulation")


if __name__ == "__main__":
    main()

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
import sys
from pathlib import Path

import numpy as np

from affnav_sb3.planning import MANIPULATIONS

LABEL_RADIUS = 0.5  # metres: two grid steps around a target place
FRAME_SIZE = 64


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


def frames_and_labels(dataset: Path, split: str, limit: int, seed: int):
    """Sample up to ``limit`` (frame, label) pairs from one split's scenes (cached frames)."""
    from affnav_sb3.benchmark.episodes import grid_for
    from affnav_sb3.envs.affordance_nav import Dataset
    from affnav_sb3.envs.frames import CacheBackend
    from affnav_sb3.world.scene import HORIZONS, ROTATIONS

    data = Dataset.load(dataset)
    scenes = [r for r in data.scenes.values() if r["split"] == split]
    from affnav_sb3.perception.detector import detector_for_scene

    cache = CacheBackend(Path(dataset), FRAME_SIZE, lambda rec: detector_for_scene(rec, data.tools))
    rng = np.random.default_rng(seed)
    per_state = len(ROTATIONS) * len(HORIZONS)
    xs, ys = [], []
    quota = max(limit // max(len(scenes), 1), 1)
    for rec in scenes:
        grid = grid_for(rec["floorplan"])
        labels = place_labels(rec)
        states = rng.choice(grid.n_states, size=min(quota, grid.n_states), replace=False)
        rgb = cache._load(rec)[0]
        xs.append(np.asarray(rgb[np.sort(states)]))
        ys.append(labels[np.sort(states) // per_state])
    return np.concatenate(xs), np.concatenate(ys)


def main(argv: list[str] | None = None) -> None:
    from affnav_sb3.perception.manipulation import save_classifier, train_classifier

    ap = argparse.ArgumentParser(description="Train the manipulation classifier.")
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True, help="checkpoint file (.pt)")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--train-frames", type=int, default=12_000)
    ap.add_argument("--val-frames", type=int, default=3_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if not (args.dataset / "manifest.json").is_file():
        sys.exit(
            f"error: no dataset at {args.dataset}; build one with: python -m "
            f"affnav_sb3.collect --preset small --out {args.dataset}"
        )
    x, y = frames_and_labels(args.dataset, "train", args.train_frames, args.seed)
    vx, vy = frames_and_labels(args.dataset, "val", args.val_frames, args.seed + 1)
    print(
        f"{len(x)} train / {len(vx)} val frames; positive share per manipulation: "
        + ", ".join(f"{m} {p:.2f}" for m, p in zip(MANIPULATIONS, y.mean(0)))
    )
    model, metrics = train_classifier(
        x, y, vx, vy, epochs=args.epochs, seed=args.seed, manipulations=list(MANIPULATIONS)
    )
    save_classifier(model, args.out, metrics)
    ap_ = ", ".join(f"{m} {v:.3f}" for m, v in zip(MANIPULATIONS, metrics["val_ap"]))
    print(f"val mAP {metrics['val_map']:.3f} (per manipulation: {ap_}); saved {args.out}")


if __name__ == "__main__":
    main()

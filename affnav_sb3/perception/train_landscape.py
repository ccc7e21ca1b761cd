"""``python -m affnav_sb3.perception.train_landscape --dataset DIR --out landscape.pt``.

Trains the INTEXP interaction landscape (:mod:`affnav_sb3.perception.landscape`) on frames of the
training scenes, labelled per pixel by probing the 7 interactions in the simulator
(:mod:`affnav_sb3.dataset.landscape_labels`), and reports per-interaction pixel AP on frames of
the val scenes. Label statistics and metrics are stored in the checkpoint.

The frame cache (``DIR/frames/<scene>_64.*``) is rendered first if some scene lacks it, as
``python -m affnav_sb3.collect ... --frames 64`` would.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

FRAME_SIZE = 64

log = logging.getLogger(__name__)


def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description="Train the INTEXP interaction-landscape UNet.")
    ap.add_argument("--dataset", type=Path, required=True, help="dataset folder")
    ap.add_argument("--out", type=Path, required=True, help="checkpoint file (.pt)")
    ap.add_argument("--frames", type=int, default=3000, help="training frames (>= 1)")
    ap.add_argument("--val-frames", type=int, default=600, help="val frames (>= 1)")
    ap.add_argument("--epochs", type=int, default=5, help="passes over the frames (>= 1)")
    ap.add_argument("--batch-size", type=int, default=32, help="frames per step (>= 1)")
    ap.add_argument("--lr", type=float, default=2e-3, help="AdamW peak learning rate (> 0)")
    ap.add_argument("--seed", type=int, default=0, help="sampling and training seed")
    ap.add_argument(
        "--encoder",
        type=Path,
        help="ManipulationClassifier checkpoint whose ResNet-18 backbone becomes a frozen "
        "encoder (default: train the encoder from scratch)",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap.parse_args(argv)


def _validate(args: argparse.Namespace) -> None:
    """Reject bad input before any expensive work, with a one-line ``error: ...``."""
    for name, lo in (("frames", 1), ("val_frames", 1), ("epochs", 1), ("batch_size", 1)):
        v = getattr(args, name)
        if v < lo:
            flag = "--" + name.replace("_", "-")
            sys.exit(f"error: {flag} must be >= {lo} (valid range: {lo} or more), got {v}")
    if not args.lr > 0:
        sys.exit(f"error: --lr must be > 0, got {args.lr}")
    args.dataset = args.dataset.expanduser()
    if not (args.dataset / "manifest.json").is_file():
        sys.exit(
            f"error: no dataset at {args.dataset} (manifest.json missing); build one with: "
            f"python -m affnav_sb3.collect --preset small --out {args.dataset}"
        )
    if args.encoder is not None:
        from affnav_sb3.perception.manipulation import load_checkpoint

        if not args.encoder.is_file():
            sys.exit(f"error: --encoder {args.encoder} does not exist")
        try:
            load_checkpoint(args.encoder)
        except Exception as e:  # any unreadable file is the same user error
            sys.exit(f"error: --encoder {args.encoder}: {e}")
    if args.out.exists() and args.out.is_dir():
        sys.exit(f"error: --out {args.out} is a folder; give a file name such as landscape.pt")


def _ensure_frames(dataset: Path) -> None:
    from affnav_sb3.dataset import store
    from affnav_sb3.dataset.store import frame_paths

    # The manifest was checked already by the caller; only its scene list is needed here.
    names = store.read_json(dataset, "manifest.json")["scenes"]
    missing = [n for n in names if not frame_paths(dataset, n, FRAME_SIZE)[3].is_file()]
    if missing:
        from affnav_sb3.dataset.frames import render_frames

        log.info("rendering the frame cache of %d scenes first", len(missing))
        render_frames(dataset, [FRAME_SIZE])


def _fmt(shares: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.4f}" for k, v in shares.items())


def main(argv: list[str] | None = None) -> None:
    """Run the CLI (see the module docstring).

    :param argv: arguments (default: ``sys.argv[1:]``).
    """
    args = _parse(argv)
    _validate(args)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    from affnav_sb3.dataset import store
    from affnav_sb3.dataset.landscape_labels import INTERACTIONS, sample_landscape
    from affnav_sb3.dataset.store import sha256_file
    from affnav_sb3.perception.landscape import save_landscape, train_landscape

    t0 = time.perf_counter()
    try:
        _ensure_frames(args.dataset)
        train = sample_landscape(
            args.dataset, "train", args.frames, args.seed, FRAME_SIZE, not args.quiet
        )
        val = sample_landscape(
            args.dataset, "val", args.val_frames, args.seed + 1, FRAME_SIZE, not args.quiet
        )
    except store.DatasetError as e:
        sys.exit(f"error: {e}")
    t_labels = time.perf_counter() - t0
    stats = {"train": train.stats(), "val": val.stats()}
    for split, st in stats.items():
        print(
            f"{split}: {st['frames']} frames, object pixels {st['object_pixel_share']:.3f}; "
            f"positive share of object pixels: {_fmt(st['positive_share_of_object_pixels'])}"
        )
    print(f"labels: {train.probes + val.probes} interaction probes in {t_labels:.1f} s")

    model, metrics = train_landscape(
        train.frames,
        train.labels,
        train.valid,
        val.frames,
        val.labels,
        val.valid,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        interactions=INTERACTIONS,
        encoder=args.encoder,
        seed=args.seed,
        progress=not args.quiet,
    )
    metrics["labels"] = stats
    metrics["label_seconds"] = t_labels
    # The dataset by content, not path: the checkpoint's bytes (and so its SHA-256, which runs
    # record) are then the same on every machine that trains it from the same data.
    metrics["dataset_manifest_sha256"] = sha256_file(args.dataset / "manifest.json")
    metrics["seed"] = args.seed
    metrics["wall_seconds"] = time.perf_counter() - t0
    save_landscape(model, args.out, metrics)
    ap_ = ", ".join(f"{k} {v:.3f}" for k, v in metrics["val_ap"].items())
    print(
        f"val pixel AP per interaction: {ap_}; mean {metrics['val_map']:.3f} "
        f"(best epoch {metrics['best_epoch'] + 1}/{args.epochs}); saved {args.out}"
    )


if __name__ == "__main__":
    main()

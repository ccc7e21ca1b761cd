"""``python -m affnav_sb3.perception.train_detector --dataset D --out det.pt``.

Trains the tool detector (:mod:`affnav_sb3.perception.detector`) on cached frames of the train
scenes, with boxes from the instance segmentation. It picks the epoch with the best val
mAP@[.5:.95] (val scenes are held out), then reports COCO-style metrics on the val scenes,
writes ``det.json`` and a PNG sheet ``det.png``, and stores the detector's rows for every cached
frame as data, which the env reads with ``detector="learned"``.

It is resumable. ``det.pt.partial`` holds the last finished epoch, and the same command
continues from it. A finished ``det.pt`` is never retrained: rerunning the command only writes
the rows that are missing, and refuses training options that differ from the ones ``det.pt``
was trained with (they would be ignored).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import torch as th

from affnav_sb3.dataset.detections import detector_for_scene, instance_boxes
from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.frames import CacheBackend
from affnav_sb3.dataset.learned_detections import write_detections
from affnav_sb3.dataset.store import DatasetError, sha256_file, write_atomic
from affnav_sb3.perception.detector import (
    IOU_THRESHOLDS,
    ToolDetector,
    coco_metrics,
    detector_loss,
    load_detector,
    load_detector_checkpoint,
    row_metrics,
    save_detector,
)
from affnav_sb3.perception.manipulation import (
    _plain,
    checkpoint_sha256,
    load_classifier,
    save_atomic,
)
from affnav_sb3.progress_log import ProgressLog

log = logging.getLogger(__name__)
DEFAULTS = {
    k: v["value"]
    for k, v in json.loads(
        resources.files("affnav_sb3.perception").joinpath("data", "detector.json").read_text()
    ).items()
    if not k.startswith("_")
}
FRAME_SIZE = 64
WARMUP = 100


class DetectionSet:
    """Frames of one split with every tool instance's box and the ground-truth rows.

    :param dataset: dataset folder (its frame cache is read, or rendered on first use).
    :param split: ``"train"`` or ``"val"``.
    :param n: frames, spread evenly over the split's scenes (seeded, without replacement).
    :param seed: sampling seed.
    :param min_pixels: smaller instances are not ground truth.
    """

    def __init__(self, dataset: Path, split: str, n: int, seed: int, min_pixels: int):
        data = Dataset.load(dataset)
        recs = [r for r in data.scenes.values() if r["split"] == split]
        if not recs:
            raise DatasetError(f"{dataset} has no {split} scenes")
        cache = CacheBackend(Path(dataset), FRAME_SIZE, lambda r: detector_for_scene(r, data.tools))
        rng = np.random.default_rng(seed)
        frames, rows, kinds, boxes, owner = [], [], [], [], []
        quota = [n // len(recs) + (k < n % len(recs)) for k in range(len(recs))]
        base = 0
        # Minutes on a fresh dataset (the frame cache is rendered on first use): say so.
        stages = ProgressLog(f"detector {split} frames and boxes", len(recs), log, "scene")
        for rec, q in zip(recs, quota):
            n_states = grid_for(rec["floorplan"]).n_states
            states = np.sort(rng.choice(n_states, size=min(q, n_states), replace=False))
            rgb, inst, det = cache._load(rec)
            object_rows = detector_for_scene(rec, data.tools).rows
            frames.append(np.asarray(rgb[states]))
            rows.append(np.asarray(det[states]))
            for k, s in enumerate(states):
                kind, box = instance_boxes(np.asarray(inst[s]), object_rows, min_pixels)
                kinds.append(kind)
                boxes.append(box)
                owner.append(np.full(len(kind), base + k))
            base += len(states)
            stages.step(rec["scene"])
        self.tools = list(data.tools)
        self.frames = th.from_numpy(np.concatenate(frames))
        self.gt_rows = np.concatenate(rows)
        self.kind = np.concatenate(kinds)
        self.box = np.concatenate(boxes)
        self.owner = np.concatenate(owner)
        self.start = np.searchsorted(self.owner, np.arange(len(self.frames) + 1))

    def __len__(self) -> int:
        return len(self.frames)

    def objects(self, idx: np.ndarray, flip: np.ndarray) -> tuple[th.Tensor, ...]:
        """The instances of frames ``idx`` (batch positions, type rows, pixel boxes), with the
        boxes of flipped frames mirrored."""
        counts = self.start[idx + 1] - self.start[idx]
        sel = np.concatenate([np.arange(self.start[i], self.start[i + 1]) for i in idx])
        pos = np.repeat(np.arange(len(idx)), counts)
        box = self.box[sel.astype(np.int64)].copy()
        f = flip[pos]
        box[f, 0], box[f, 2] = FRAME_SIZE - box[f, 2], FRAME_SIZE - box[f, 0]
        return (
            th.from_numpy(pos),
            th.from_numpy(self.kind[sel.astype(np.int64)]),
            th.from_numpy(box),
        )

    def truth(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i``'s ground truth as ``(type rows, normalised boxes)``."""
        s = slice(self.start[i], self.start[i + 1])
        return self.kind[s], self.box[s] / FRAME_SIZE


@th.no_grad()
def predict(model: ToolDetector, frames: th.Tensor, batch: int = 256):
    """``(rows (N, T, 5), top-k detections per frame)`` in eval mode."""
    was = model.training
    model.eval()
    rows, dets = [], []
    for i in range(0, len(frames), batch):
        heat, box = model(frames[i : i + batch])  # one forward for both decodings
        rows.append(model.decode_rows(heat, box).numpy())
        dets.extend(model.decode_detections(heat, box))
    model.train(was)
    return np.concatenate(rows), dets


def evaluate(model: ToolDetector, val: DetectionSet, key_tools: list[str]) -> dict:
    """COCO-style metrics on ``val``, overall and per tool type, and the env-row metrics."""
    rows, dets = predict(model, val.frames)
    coco = coco_metrics(dets, [val.truth(i) for i in range(len(val))], len(val.tools))
    rowm = row_metrics(rows, val.gt_rows)
    ap, has = coco["ap"], coco["n_gt"] > 0
    per_type = {
        t: {
            "ap50": float(ap[k, 0]),
            "ap": float(np.mean(ap[k])),
            "recall50": float(coco["recall50"][k]),
            "n_val_instances": int(coco["n_gt"][k]),
            "row_recall50": float(rowm["recall50"][k]),
            "row_reported": float(rowm["reported"][k]),
            "row_false_positive": float(rowm["false_positive"][k]),
        }
        for k, t in enumerate(val.tools)
        if has[k]
    }
    return {
        "map50": float(np.mean(ap[has, 0])),
        "map": float(np.mean(ap[has])),
        "iou_thresholds": IOU_THRESHOLDS.tolist(),
        "per_type": per_type,
        "key_tool_recall50": {t: per_type[t]["recall50"] for t in key_tools if t in per_type},
        # The whole-table rates of the env's rows, which the "noisy" detector can be set to.
        "rows": {
            "miss_rate": float(1 - rowm["hits"].sum() / max(rowm["n_present"].sum(), 1)),
            "false_positive_rate": float(
                rowm["false_positives"].sum() / max(rowm["n_absent"].sum(), 1)
            ),
            "corner_error_sd": float(
                np.sqrt(rowm["squared_corner_error"].sum() / max(4 * rowm["hits"].sum(), 1))
            ),
        },
        "val_frames": len(val),
    }


def _lr(step: int, total: int, peak: float) -> float:
    if step < WARMUP:
        return peak * (step + 1) / WARMUP
    return peak * 0.5 * (1 + math.cos(math.pi * (step - WARMUP) / max(total - WARMUP, 1)))


def train(
    train_set: DetectionSet,
    val_set: DetectionSet,
    partial: Path,
    config: dict,
    manifest: str,
    backbone: Path | None,
    progress: bool = True,
) -> tuple[ToolDetector, dict]:
    """Train with resumption from ``partial``; keep the epoch with the best val mAP.

    :param config: the settings that the partial state must match to be resumed.
    """
    from tqdm.auto import tqdm

    th.manual_seed(config["seed"])
    model = ToolDetector(train_set.tools, manifest_sha256=manifest)
    if backbone is not None:
        enc = load_classifier(backbone)
        model.load_backbone(enc.backbone, enc.mean, enc.std)
    opt = th.optim.AdamW(model.parameters(), lr=config["lr"], weight_decay=config["weight_decay"])
    state = {"epoch": 0, "history": [], "best": None, "best_map": -1.0}
    if partial.is_file():
        saved = th.load(partial, map_location="cpu", weights_only=True)
        if saved["config"] != config:
            raise SystemExit(
                f"error: {partial} was started with other settings ({saved['config']}); rerun "
                "with them, or delete it to start again"
            )
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        state = saved["state"]
        log.info("resuming %s after epoch %d", partial, state["epoch"])
    bs, epochs = config["batch_size"], config["epochs"]
    per_epoch = math.ceil(len(train_set) / bs)
    total = per_epoch * epochs
    bar = tqdm(
        total=total,
        initial=state["epoch"] * per_epoch,
        desc="detector",
        unit="batch",
        disable=not progress,
        mininterval=2,
    )
    stages = ProgressLog("detector", epochs, log, done=state["epoch"], enabled=True)
    for epoch in range(state["epoch"], epochs):
        model.train()
        rng = np.random.default_rng([config["seed"], epoch])  # a resumed epoch draws the same
        perm = rng.permutation(len(train_set))
        flips = rng.random(len(train_set)) < 0.5
        t0, losses = time.time(), []
        for b in range(per_epoch):
            idx = perm[b * bs : (b + 1) * bs]
            x = train_set.frames[idx]
            f = th.from_numpy(flips[idx])
            x[f] = x[f].flip(-1)
            pos, kind, box = train_set.objects(idx, flips[idx])
            for g in opt.param_groups:
                g["lr"] = _lr(epoch * per_epoch + b, total, config["lr"])
            heat, reg = model(x)
            focal, l1 = detector_loss(heat, reg, pos, kind, box, FRAME_SIZE)
            loss = focal + l1
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append([focal.item(), l1.item()])
            bar.update(1)
            bar.set_postfix(focal=f"{losses[-1][0]:.3f}", box=f"{losses[-1][1]:.3f}", refresh=False)
        m = evaluate(model, val_set, [])
        focal_mean, l1_mean = np.mean(losses, 0)
        state["history"].append(
            {
                "epoch": epoch + 1,
                "focal": float(focal_mean),
                "box_l1": float(l1_mean),
                "val_map": m["map"],
                "val_map50": m["map50"],
                "seconds": time.time() - t0,
            }
        )
        # One line per epoch, with the time left: the bar is unseen without a terminal.
        stages.step(
            f"focal {focal_mean:.3f} box {l1_mean:.3f} val mAP {m['map']:.3f} "
            f"mAP50 {m['map50']:.3f}"
        )
        if m["map"] > state["best_map"]:
            state["best_map"] = m["map"]
            state["best"] = {k: v.clone() for k, v in model.state_dict().items()}
            state["best_epoch"] = epoch + 1
        state["epoch"] = epoch + 1
        save_atomic(
            {
                "config": config,
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "state": state,
            },
            partial,
        )
    bar.close()
    model.load_state_dict(state["best"])
    return model.eval(), {"history": state["history"], "best_epoch": state["best_epoch"]}


def check_for_dataset(checkpoint: Path, dataset: Path) -> dict:
    """The checkpoint's dict, refused for another dataset version or tool list."""
    payload = load_detector_checkpoint(checkpoint)
    data = Dataset.load(dataset)
    if payload["tools"] != list(data.tools):
        raise DatasetError(
            f"{checkpoint} was trained for {len(payload['tools'])} tool types, {dataset} has "
            f"{len(data.tools)} (or another order); train one for it with --out NEW.pt"
        )
    if payload.get("manifest_sha256") != sha256_file(Path(dataset) / "manifest.json"):
        raise DatasetError(
            f"{checkpoint} was trained on another version of {dataset} (manifest SHA-256 "
            f"differs); train one for this version with --out NEW.pt"
        )
    return payload


def write_sheet(model: ToolDetector, val: DetectionSet, path: Path, n: int = 16) -> Path:
    """A PNG of ``n`` evenly spaced val frames: true boxes green, the env's rows red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    pick = np.linspace(0, len(val) - 1, n).astype(int)
    rows, _ = predict(model, val.frames[pick])
    cols = 4
    fig, axes = plt.subplots(math.ceil(n / cols), cols, figsize=(3 * cols, 3 * math.ceil(n / cols)))
    for ax, i, r in zip(axes.flat, pick, rows):
        ax.imshow(val.frames[i].permute(1, 2, 0).numpy(), extent=(0, 1, 1, 0))
        _, boxes = val.truth(i)
        for x1, y1, x2, y2 in boxes:
            ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec="lime", lw=1))
        for k in np.nonzero(r[:, 0] >= 0.3)[0]:
            c, x1, y1, x2, y2 = r[k]
            ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec="red", lw=1.2))
            ax.text(
                x1,
                y1,
                f"{val.tools[k]} {c:.2f}",
                color="white",
                fontsize=6,
                va="bottom",
                bbox=dict(fc="red", alpha=0.6, pad=0.5, lw=0),
            )
        ax.set_axis_off()
    for ax in list(axes.flat)[n:]:
        ax.set_axis_off()
    fig.suptitle("val frames: ground truth (green), learned rows with confidence >= 0.3 (red)")
    fig.tight_layout()
    with_tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(with_tmp, dpi=110)
    plt.close(fig)
    with_tmp.replace(path)
    return path


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description="Train the tool detector and store its detections.")
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True, help="checkpoint file (.pt)")
    ap.add_argument(
        "--backbone",
        default="auto",
        help="initial backbone: auto (DATASET/visual_encoder.pt, the COCO pre-training "
        "stand-in), none (from scratch) or a classifier/encoder checkpoint",
    )
    for name in ("train_frames", "val_frames", "epochs", "batch_size"):
        ap.add_argument(f"--{name.replace('_', '-')}", type=int, default=DEFAULTS[name])
    ap.add_argument("--lr", type=float, default=DEFAULTS["lr"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--num-threads", type=int, default=2)
    ap.add_argument("--no-precompute", action="store_true", help="do not store the detections")
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return ap


#: The options that shape a detector's training, as its ``metrics["config"]`` records them.
TRAINING_OPTIONS = ("train_frames", "val_frames", "epochs", "batch_size", "lr", "seed")


def given_options(argv: list[str] | None) -> set[str]:
    """The training options (and ``backbone``) that ``argv`` sets, defaults left out.

    :param argv: the command line (None: ``sys.argv``).
    """
    options = (*TRAINING_OPTIONS, "backbone")
    unset = object()  # not a string, so argparse does not convert it as it does defaults
    ap = build_parser()
    ap.set_defaults(**dict.fromkeys(options, unset))
    return {k for k in options if getattr(ap.parse_args(argv), k) is not unset}


def refuse_other_training(
    payload: dict, args: argparse.Namespace, given: set[str], backbone: Path | None
) -> None:
    """Refuse training options that differ from those the existing ``--out`` was trained with:
    a trained checkpoint is reused, never retrained, so they would be ignored.

    :param payload: the checkpoint's dict.
    :param given: :func:`given_options` of the command line.
    :param backbone: the ``--backbone`` checkpoint (None: none).
    """
    stored = payload["metrics"].get("config", {})
    asked = {k: (f"--{k.replace('_', '-')}", getattr(args, k)) for k in TRAINING_OPTIONS}
    asked["backbone_sha256"] = ("--backbone", checkpoint_sha256(backbone) if backbone else None)
    for key, (flag, value) in asked.items():
        name = "backbone" if key == "backbone_sha256" else key
        if name in given and key in stored and stored[key] != value:
            raise ValueError(
                f"{flag} {getattr(args, name)}: {args.out} is trained (its {key} is "
                f"{stored[key]}) and is never retrained; pass another --out, or delete it"
            )


def main(argv: list[str] | None = None) -> Path:
    args = build_parser().parse_args(argv)
    given = given_options(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    progress = not args.no_progress
    for flag in ("train_frames", "val_frames", "epochs", "batch_size", "num_threads"):
        if getattr(args, flag) < 1:
            sys.exit(f"error: --{flag.replace('_', '-')} {getattr(args, flag)}: must be >= 1")
    if not (args.dataset / "manifest.json").is_file():
        sys.exit(
            f"error: no dataset at {args.dataset}; build one with: python -m "
            f"affnav_sb3.collect --preset small --out {args.dataset}"
        )
    backbone = None
    # A trained --out needs no backbone, unless one is given to compare with its record.
    if args.backbone != "none" and (not args.out.is_file() or "backbone" in given):
        backbone = (
            args.dataset / "visual_encoder.pt" if args.backbone == "auto" else Path(args.backbone)
        )
        if not backbone.is_file():
            sys.exit(
                f"error: --backbone {args.backbone}: no such file {backbone}; train it with "
                f"python -m affnav_sb3.perception.train_encoder --dataset {args.dataset} --out "
                f"{backbone}, or pass --backbone none"
            )
    previous = th.get_num_threads()  # train calls this in-process: its own count stands after
    th.set_num_threads(args.num_threads)
    report = args.out.with_suffix(".json")
    try:
        if args.out.is_file():
            payload = check_for_dataset(args.out, args.dataset)
            refuse_other_training(payload, args, given, backbone)
            log.info("%s is trained; not retraining", args.out)
            metrics, trained = payload["metrics"], False
            model = load_detector(args.out)
        else:
            manifest = sha256_file(args.dataset / "manifest.json")
            config = {
                k: getattr(args, k)
                for k in ("train_frames", "val_frames", "epochs", "batch_size", "lr", "seed")
            }
            config |= {
                "weight_decay": DEFAULTS["weight_decay"],
                "min_pixels": DEFAULTS["min_pixels"],
            }
            config["manifest_sha256"] = manifest
            config["backbone_sha256"] = checkpoint_sha256(backbone) if backbone else None
            t0 = time.time()
            train_set = DetectionSet(
                args.dataset, "train", args.train_frames, args.seed, config["min_pixels"]
            )
            val_set = DetectionSet(
                args.dataset, "val", args.val_frames, args.seed + 1, config["min_pixels"]
            )
            log.info(
                "%d train / %d val frames, %d / %d instances, %d tool types",
                len(train_set),
                len(val_set),
                len(train_set.kind),
                len(val_set.kind),
                len(train_set.tools),
            )
            partial = args.out.with_name(args.out.name + ".partial")
            model, fit = train(train_set, val_set, partial, config, manifest, backbone, progress)
            metrics = evaluate(model, val_set, DEFAULTS["key_tools"])
            metrics |= fit | {"train_frames": len(train_set), "seconds": time.time() - t0}
            metrics["config"] = config
            save_detector(model, args.out, metrics)
            write_sheet(model, val_set, args.out.with_suffix(".png"))
            partial.unlink(missing_ok=True)
            partial.with_name(partial.name + ".sha256").unlink(missing_ok=True)  # its record
            trained = True
        if trained or not report.is_file():
            # A checkpoint's metrics have no clock entries (canonical): a report keeps its own.
            write_atomic(report, json.dumps(_plain(metrics), indent=1) + "\n")
        if not args.no_precompute:
            folder = write_detections(
                args.dataset,
                args.out,
                model.tools,
                lambda x: model.rows(th.from_numpy(x)).numpy(),
                FRAME_SIZE,
                progress,
            )
            log.info("detections of every cached frame in %s", folder)
    except (DatasetError, ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")
    finally:
        th.set_num_threads(previous)
    print(
        f"val mAP@0.5 {metrics['map50']:.3f}, mAP@[.5:.95] {metrics['map']:.3f}; recall@0.5 of "
        "key tools: "
        + ", ".join(f"{t} {v:.2f}" for t, v in metrics.get("key_tool_recall50", {}).items())
    )
    print(f"wrote {args.out}, {report} and {args.out.with_suffix('.png')}")
    return args.out


if __name__ == "__main__":
    main()

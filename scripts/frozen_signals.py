"""How well each method's frozen signal says "you are at a target place", per manipulation.

    python scripts/frozen_signals.py --dataset ~/.cache/affnav_sb3/bench \
        --out results/quick-bench/frozen_signals.json

The quick protocol has INTEXP ahead of Ours(ALL), mostly on Put and Store (README, Results).
One hypothesis: our INTEXP landscape is trained on simulator probes from the agent's own
position ("put" = a receptacle in view is reachable, open and has room), which is nearly the
success test of a Put or Store episode. This script measures it, and sets it beside the signal
that OMG's manipulation nodes get, the classifier's P (trained on "a target place of the
manipulation is near", :mod:`affnav_sb3.perception.train_manipulation`).

For every state of the split's scenes at horizon 0 (the cached 64 px frame), a state is a
positive of manipulation m when its position is a target place of any of the scene's
affordances of m. The scores:

- ``landscape/<channel>``: the landscape network's probability map, average-pooled to the
  16 x 16 grid that INTEXP's policy reads (:mod:`affnav_sb3.extractors.intexp`), then its max;
- ``classifier``: the manipulation classifier's P_m.

It prints, per manipulation, the ROC AUC of each score over all the split's states of the
scenes that afford m (0.5: no signal; 1: a perfect "at a target" detector), and writes every
AUC to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch as th

from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.landscape_labels import INTERACTIONS, load_scene_frames
from affnav_sb3.dataset.store import DatasetError
from affnav_sb3.perception.landscape import load_landscape, predict_landscape
from affnav_sb3.perception.manipulation import load_classifier, predict_scores
from affnav_sb3.planning.problem import MANIPULATIONS
from affnav_sb3.world.grid import level_states
from affnav_sb3.world.scene import HORIZONS, ROTATIONS


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """The Mann-Whitney ROC AUC (ties count a half); NaN without both classes.

    :param scores: one score per example, higher = more positive.
    :param labels: one boolean per example.
    """
    labels = np.asarray(labels, dtype=bool)
    n_pos, n_neg = int(labels.sum()), int((~labels).sum())
    if not n_pos or not n_neg:
        return float("nan")
    order = np.argsort(scores, kind="stable")
    ranks = np.empty(len(scores))
    sorted_scores = np.asarray(scores)[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    for f, c in zip(first, counts):
        ranks[order[f : f + c]] = f + (c + 1) / 2
    return float((ranks[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def scene_scores(
    dataset: Path, scene: dict, name: str, landscape, classifier
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Scores and labels of one scene's horizon-0 states.

    :return: ``(scores by name, labels by manipulation)`` (a manipulation the scene does not
        afford has no labels).
    """
    states = level_states(np.arange(len(scene["positions"])))
    rgb, _ = load_scene_frames(dataset, name)
    frames = np.ascontiguousarray(rgb[states])
    with th.no_grad():
        maps = predict_landscape(landscape, frames)
        pooled = th.nn.functional.adaptive_avg_pool2d(maps, 16).amax(dim=(2, 3)).numpy()
    p = predict_scores(classifier, frames)
    scores = {f"landscape/{c}": pooled[:, i] for i, c in enumerate(INTERACTIONS)}
    labels = {}
    for i, m in enumerate(MANIPULATIONS):
        places = {
            t
            for a, (man, _) in scene["affordance_pairs"].items()
            if man == m
            for t in scene["targets"][a]
        }
        if places:
            labels[m] = np.isin(states // (len(ROTATIONS) * len(HORIZONS)), sorted(places))
            scores[f"classifier/{m}"] = p[:, i]
    return scores, labels


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--split", default="test", choices=["train", "val", "test"])
    ap.add_argument("--landscape", type=Path, help="default: DATASET/landscape.pt")
    ap.add_argument("--classifier", type=Path, help="default: DATASET/manipulation_classifier.pt")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    th.set_num_threads(1)
    try:
        data = Dataset.load(args.dataset)
    except DatasetError as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")
    nets = {}  # each network's checkpoint, and the module that trains it
    for flag, given, default, trainer in (
        ("--landscape", args.landscape, "landscape.pt", "train_landscape"),
        ("--classifier", args.classifier, "manipulation_classifier.pt", "train_manipulation"),
    ):
        nets[flag] = given or data.root / default
        if not nets[flag].is_file():
            sys.exit(
                f"error: {flag} {nets[flag]}: no such file; give a checkpoint of "
                f"affnav_sb3.perception.{trainer} (default: DATASET/{default})"
            )
    if args.out and not args.out.parent.is_dir():
        sys.exit(f"error: --out {args.out}: its folder {args.out.parent} does not exist")
    try:
        landscape = load_landscape(nets["--landscape"])
        classifier = load_classifier(nets["--classifier"])
    except ValueError as e:  # another file type, or a newer checkpoint version
        sys.exit(f"error: {e}")
    pooled: dict[str, dict[str, list[np.ndarray]]] = {m: {} for m in MANIPULATIONS}
    for name in data.manifest["scenes"]:
        scene = data.scenes[name]
        if scene["split"] != args.split:
            continue
        scores, labels = scene_scores(data.root, scene, name, landscape, classifier)
        for m, y in labels.items():
            cols = {"labels": y, "classifier": scores[f"classifier/{m}"]}
            cols.update({k: v for k, v in scores.items() if k.startswith("landscape/")})
            for key, v in cols.items():
                pooled[m].setdefault(key, []).append(v)
    result: dict[str, dict[str, float]] = {}
    for m, cols in pooled.items():
        if not cols:  # no scene of the split affords m
            continue
        y = np.concatenate(cols.pop("labels"))
        result[m] = {"states": int(len(y)), "target_share": float(y.mean())}
        result[m].update({k: roc_auc(np.concatenate(v), y) for k, v in cols.items()})
    channels = [f"landscape/{c}" for c in INTERACTIONS]
    print(f"ROC AUC of 'at a target place' on {args.split} (horizon-0 states)")
    print(
        "| manipulation | states | target share | classifier P_m | landscape put "
        "| best landscape channel |"
    )
    print("|:--|--:|--:|--:|--:|:--|")
    for m, r in result.items():
        best = max(channels, key=lambda c: r[c] if not np.isnan(r[c]) else -1)
        print(
            f"| {m} | {r['states']} | {100 * r['target_share']:.0f}% | {r['classifier']:.3f} "
            f"| {r['landscape/put']:.3f} | {best.split('/')[1]} {r[best]:.3f} |"
        )
    if args.out:
        args.out.write_text(json.dumps({"split": args.split, "auc": result}, indent=1) + "\n")


if __name__ == "__main__":
    main()

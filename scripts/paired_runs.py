"""Paired tests between any two models of an experiments folder, with the tables' statistics
(per-episode p, p clustered by scene and by floorplan, interval over seeds x scenes).

    python scripts/paired_runs.py --runs results/quick-bench \
        --pairs "Ours(ALL)-INTEXP" "Ours(ALL)-Ours(GRAPH)" "Ours(ALL)-Ours(AFFOR)"

The experiments' tables test every model against BASELINE; this asks the other questions, such
as whether Ours(ALL) is ahead of INTEXP. A pair is ``A-B``; a model's runs are those of
``runs/*.json`` whose ``model`` is its name, with ``--detector`` (``learned`` by default, the
tables' first) for the models that read detections. ``--manipulation Heat`` tests on that
manipulation's test episodes alone, clustered the same way; a test picked after seeing the
per-manipulation table is one of five, so read its p with that in mind.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from affnav_sb3.experiments import ALL_MODELS, DETECTION_READERS, DETECTORS, paired_lines
from affnav_sb3.planning.problem import MANIPULATIONS


def runs_of(folder: Path, model: str, detector: str, manipulation: str | None = None) -> list[dict]:
    """The run records of ``model`` in ``folder/runs``, seed order.

    :param folder: an experiments ``--out`` folder.
    :param model: a model name of the tables.
    :param detector: the detector of the models that read detections.
    :param manipulation: keep only this manipulation's test episodes; None keeps them all.
    """
    want = detector if model in DETECTION_READERS else "gt"
    runs = [json.loads(p.read_text()) for p in sorted((folder / "runs").glob("*.json"))]
    found = [r for r in runs if r.get("model") == model and r.get("detector", "gt") == want]
    if manipulation is not None:
        for r in found:
            r["test_sampled"] = [
                e for e in r["test_sampled"] if e["manipulation"].capitalize() == manipulation
            ]
    return sorted(found, key=lambda r: r["seed"])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True, help="an experiments --out folder")
    ap.add_argument("--pairs", nargs="+", required=True, help="A-B, e.g. Ours(ALL)-INTEXP")
    ap.add_argument(
        "--detector",
        "--detectors",  # its earlier name: one value all the same
        default="learned",
        help=f"of the models that read detections: one of {', '.join(DETECTORS)}",
    )
    ap.add_argument(
        "--manipulation",
        choices=MANIPULATIONS,
        help="test on this manipulation's episodes alone (default: all five)",
    )
    args = ap.parse_args(argv)
    if args.detector not in DETECTORS:
        sys.exit(f"error: unknown --detector {args.detector!r}; valid: {', '.join(DETECTORS)}")
    pairs = []
    for pair in args.pairs:
        a, sep, b = pair.partition("-")
        if not sep or a not in ALL_MODELS or b not in ALL_MODELS:
            sys.exit(f"error: pair {pair!r} is not A-B of {', '.join(ALL_MODELS)}")
        ra = runs_of(args.runs, a, args.detector, args.manipulation)
        rb = runs_of(args.runs, b, args.detector, args.manipulation)
        if not ra or not rb:
            sys.exit(f"error: no runs of {a if not ra else b} in {args.runs / 'runs'}")
        only = f", {args.manipulation} only" if args.manipulation else ""
        pairs.append((f"{a} − {b} ({len(ra)} × {len(rb)} seeds{only})", ra, rb))
    print("\n".join(paired_lines(pairs, "A − B")))


if __name__ == "__main__":
    main()

"""Where a model stops when it fails: at a target place of another manipulation, or of none.

    python scripts/stop_confusion.py --runs results/converged --dataset ~/.cache/affnav_sb3/bench \
        --models BASELINE "Ours(ALL)" --out results/converged/stop_confusion.json

For every failed test episode that ended with Done, the position where the agent stopped is
looked up among the target places of each manipulation in the same scene. Each row is an asked
manipulation; each cell is the share of those failures that stopped at a target place of the
column's manipulation (a stop can count under several columns: places overlap), pooled over
the seeds' run files. ``chance`` is the share of the scenes' positions that are a target place
of the column's manipulation, averaged over the same episodes: a model that stopped anywhere
would score it.

The question it answers: does a model that fails on Cool go to Heat places (so it cannot tell
the two instructions apart), or somewhere unrelated?
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.store import DatasetError
from affnav_sb3.experiments import ALL_MODELS, DETECTION_READERS, DETECTORS, run_name
from affnav_sb3.planning.problem import MANIPULATIONS

#: What :func:`confusion` reads of each test record: how and where the episode ended.
RECORD_KEYS = ("scene", "manipulation", "success", "stopped_by", "position")


def places_by_manipulation(scene: dict) -> dict[str, set[int]]:
    """The target places (position indices) of each manipulation that ``scene`` affords."""
    out: dict[str, set[int]] = {m: set() for m in MANIPULATIONS}
    for phrase, places in scene["targets"].items():
        out[scene["affordance_pairs"][phrase][0]].update(places)
    return out


def confusion(records: list[dict], data: Dataset) -> dict[str, dict]:
    """Per asked manipulation: failures that chose Done, the share at each manipulation's
    places, and the chance share.

    :param records: test episode records of run files (``test_sampled``).
    :param data: the dataset the runs were evaluated on.
    """
    places = {name: places_by_manipulation(s) for name, s in data.scenes.items()}
    table: dict[str, dict] = {}
    for asked in MANIPULATIONS:
        stops = [
            r
            for r in records
            if r["manipulation"] == asked and not r["success"] and r["stopped_by"] == "done"
        ]
        at = {m: [r["position"] in places[r["scene"]][m] for r in stops] for m in MANIPULATIONS}
        chance = {
            m: [
                len(places[r["scene"]][m]) / len(data.scenes[r["scene"]]["positions"])
                for r in stops
            ]
            for m in MANIPULATIONS
        }
        table[asked] = {
            "failed_with_done": len(stops),
            "failed": sum(r["manipulation"] == asked and not r["success"] for r in records),
            "at": {m: float(np.mean(v)) if v else None for m, v in at.items()},
            "chance": {m: float(np.mean(v)) if v else None for m, v in chance.items()},
        }
    return table


def markdown(model: str, table: dict[str, dict]) -> str:
    """One model's table: ``at (chance)`` in percent."""
    head = " | ".join(MANIPULATIONS)
    lines = [f"**{model}**", "", f"| asked | failed (with Done) | {head} |"]
    lines.append("|:--|--:|" + "--:|" * len(MANIPULATIONS))
    for asked, row in table.items():
        cells = [
            "–"
            if row["at"][m] is None
            else f"{100 * row['at'][m]:.0f} ({100 * row['chance'][m]:.0f})"
            for m in MANIPULATIONS
        ]
        lines.append(
            f"| {asked} | {row['failed']} ({row['failed_with_done']}) | {' | '.join(cells)} |"
        )
    return "\n".join(lines)


def _test_records(ap: argparse.ArgumentParser, path: Path, data: Dataset) -> list[dict]:
    """A run file's ``test_sampled`` records; a file without them, whose records lack a
    :data:`RECORD_KEYS` field, or of scenes not in ``data`` is an ``ap.error``."""
    records = json.loads(path.read_text()).get("test_sampled")
    if records is None:
        ap.error(f"{path} has no test_sampled records")
    lacking = [k for k in RECORD_KEYS if any(k not in r for r in records)]
    if lacking:
        ap.error(
            f"{path}: its test records lack {', '.join(lacking)} (a run evaluated before the "
            "env recorded how episodes end); evaluate it again"
        )
    unknown = sorted({r["scene"] for r in records} - set(data.scenes))
    if unknown:
        ap.error(f"{path}: scene {unknown[0]} is not in the --dataset; give the runs' dataset")
    return records


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True, help="an experiments --out folder")
    ap.add_argument("--dataset", type=Path, required=True, help="the runs' dataset")
    ap.add_argument(
        "--models",
        nargs="+",
        required=True,
        choices=ALL_MODELS,
        metavar="MODEL",
        help=f"model names of the run files: {', '.join(ALL_MODELS)}",
    )
    ap.add_argument(
        "--detector",
        default="learned",
        choices=DETECTORS,
        help="the runs' detections (as in --detectors)",
    )
    ap.add_argument("--out", type=Path, help="write every table as JSON here")
    args = ap.parse_args(argv)
    try:
        data = Dataset.load(args.dataset.expanduser())
    except DatasetError as e:
        ap.error(str(e).splitlines()[0])
    runs = {}  # every model's run files and their records, read before any table is printed
    for model in args.models:
        det = args.detector if model in DETECTION_READERS else "gt"  # the others run once, on gt
        names = [run_name(model, seed, det) for seed in range(100)]
        files = [f for f in (args.runs / "runs" / f"{n}.json" for n in names) if f.is_file()]
        if not files:
            ap.error(f"no run files of {model} in {args.runs / 'runs'}")
        runs[model] = files, [r for f in files for r in _test_records(ap, f, data)]
    result = {}
    for model, (files, records) in runs.items():
        result[model] = {"runs": [f.name for f in files], "table": confusion(records, data)}
        print(markdown(f"{model} ({len(files)} runs)", result[model]["table"]), end="\n\n")
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()

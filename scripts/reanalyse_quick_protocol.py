"""Re-test the committed quick-protocol runs against BASELINE, clustered by scene and floorplan.

    python scripts/reanalyse_quick_protocol.py [--runs results/experiments/runs]
        [--episodes results/experiments/test_episodes_v1.json] [--out FILE]

The runs in ``results/experiments/runs/`` were evaluated on ``small``'s version-1 test file,
whose records hold no scene. ``test_episodes_v1.json`` maps each episode id to its scene and
floorplan (see its ``_source``); this script adds them to the records, checks that every run
has all 1000 episodes, and prints, for each model against BASELINE (3 seeds each), the output of
:func:`affnav_sb3.metrics.compare` for SR and SPL, per episode and macro: the difference, the
per-episode p, the p clustered by scene and by floorplan, and the seeds x scenes interval.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

from affnav_sb3.metrics import compare


def load_runs(runs: Path, episodes: Path) -> dict[str, list[list[dict]]]:
    """Every run's sampled test records, with scene and floorplan added, by model name.

    :raises ValueError: for an episodes file without its ``episodes``, or a run that is not a
        version-1 run of all the file's episodes.
    """
    doc = json.loads(episodes.read_text())
    if not isinstance(doc, dict) or "episodes" not in doc:
        raise ValueError(f"{episodes} has no 'episodes' list of [episode id, scene, floorplan]")
    where = {i: (s, f) for i, s, f in doc["episodes"]}
    out: dict[str, list[list[dict]]] = collections.defaultdict(list)
    for path in sorted(runs.glob("*_s[0-9]*.json")):
        run = json.loads(path.read_text())
        if "test_sampled" not in run:
            raise ValueError(f"{path} has no test_sampled records")
        records = run["test_sampled"]
        if any("scene" in r for r in records):  # a newer test file's run: its ids are others
            raise ValueError(f"{path}: its records name their scenes; not a version-1 run")
        ids = sorted(r["episode_id"] for r in records)
        if ids != sorted(where):
            raise ValueError(
                f"{path} has {len(records)} test records, not the {len(where)} episodes of "
                f"{episodes}"
            )
        records = [
            {**r, "scene": where[r["episode_id"]][0], "floorplan": where[r["episode_id"]][1]}
            for r in records
        ]
        out[path.stem.rsplit("_s", 1)[0]].append(records)
    return out


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring).

    :param argv: arguments (default: ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("results/experiments/runs"))
    ap.add_argument(
        "--episodes", type=Path, default=Path("results/experiments/test_episodes_v1.json")
    )
    ap.add_argument("--out", type=Path, help="also write the lines to this file")
    args = ap.parse_args(argv)
    for flag, path in (("--runs", args.runs), ("--episodes", args.episodes)):
        if not path.exists():
            ap.error(f"{flag} {path} does not exist")
    if args.out and not args.out.parent.is_dir():
        ap.error(f"--out {args.out}: its folder {args.out.parent} does not exist")
    try:
        runs = load_runs(args.runs, args.episodes)
    except ValueError as e:
        ap.error(str(e))
    if "BASELINE" not in runs:
        ap.error(f"no BASELINE runs in {args.runs}: every model is tested against them")
    lines = []
    for name in sorted(runs):
        if name == "BASELINE":
            continue
        for key in ("success", "spl"):
            for average in ("episode", "macro"):
                c = compare(runs[name], runs["BASELINE"], key=key, average=average)
                lines.append(f"{name} − BASELINE, {c.line()}")
    print("\n".join(lines))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()

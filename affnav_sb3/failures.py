"""Where episodes end, per manipulation: ``python -m affnav_sb3.failures``.

    python -m affnav_sb3.failures results/quick-bench/runs/*.json --out stops.png \
        --map Cool --dataset ~/.cache/affnav_sb3/bench --map-out cool_stops.png

Every episode ends in one of three ways: Done on a target place (a success), Done elsewhere (the
agent stopped too early, or in the wrong place), or the step limit. The bar chart shows the
three shares per manipulation and model, with the median number of moves that a Done elsewhere
was short of the nearest target. ``--map M`` draws, for every test scene with episodes of
manipulation ``M``, the top-down grid with that manipulation's target places and where the
failed episodes stopped.

It reads the records of ``affnav_sb3.evaluate`` (``results.json``) or of the experiments' run
files (``runs/*.json``, pooled over seeds by model); only records made since the env reports how
an episode ended (``stopped_by``) count.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from affnav_sb3.atomic import save_figure
from affnav_sb3.metrics import END_FIELDS, MANIPULATIONS

OUTCOMES = ("success", "Done elsewhere", "step limit")
COLOURS = {"success": "#2e7d32", "Done elsewhere": "#f57c00", "step limit": "#9e9e9e"}


def outcome(record: dict) -> str:
    """One of :data:`OUTCOMES` for an episode record that has ``stopped_by``."""
    if record["success"]:
        return "success"
    return "Done elsewhere" if record["stopped_by"] == "done" else "step limit"


def manipulation_of(dataset: Path) -> dict[str, str]:
    """Affordance phrase -> its manipulation, from the dataset's ``affordances.json``."""
    table = json.loads((Path(dataset) / "affordances.json").read_text())["affordances"]
    return {a["phrase"]: a["manipulation"] for a in table}


def read_records(paths: list[Path]) -> dict[str, list[dict]]:
    """Records with end fields, by model (a run file's ``model``, else the file's folder name).

    :raises ValueError: naming a file that does not parse or holds no such records.
    """
    out: dict[str, list[dict]] = defaultdict(list)
    for path in paths:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not a results file ({str(e).splitlines()[0]})") from None
        records = data.get("test_sampled", data.get("records")) if isinstance(data, dict) else None
        if not isinstance(records, list):
            raise ValueError(f"{path}: no episode records (test_sampled or records)")
        name = data.get("model") or Path(path).parent.name
        out[name] += [r for r in records if all(k in r for k in END_FIELDS)]
    empty = [m for m, rs in out.items() if not rs]
    if empty:
        raise ValueError(
            f"no records of how episodes ended for {', '.join(empty)}; re-evaluate them "
            "(python -m affnav_sb3.evaluate, or the experiments rerun)"
        )
    return dict(out)


def shares(records: list[dict]) -> dict[str, dict]:
    """Per manipulation: ``n``, the share of each outcome, and the median distance left of the
    episodes that said Done elsewhere (None when there are none)."""
    out = {}
    for m in MANIPULATIONS:
        rs = [r for r in records if r["manipulation"] == m]
        kinds = [outcome(r) for r in rs]
        short = [r["distance_left"] for r, k in zip(rs, kinds) if k == "Done elsewhere"]
        out[m] = {
            "n": len(rs),
            **{k: (kinds.count(k) / len(rs) if rs else float("nan")) for k in OUTCOMES},
            "median_distance_left": float(np.median(short)) if short else None,
        }
    return out


def plot_outcomes(by_model: dict[str, list[dict]], out: Path) -> Path:
    """The stacked bars, one panel per manipulation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = list(by_model)
    fig, axes = plt.subplots(
        1,
        len(MANIPULATIONS),
        figsize=(3.2 * len(MANIPULATIONS), 0.5 * len(models) + 1.6),
        sharey=True,
    )
    for ax, m in zip(axes, MANIPULATIONS):
        for y, model in enumerate(models):
            s = shares(by_model[model])[m]
            left = 0.0
            for k in OUTCOMES:
                v = 0.0 if np.isnan(s[k]) else 100 * s[k]
                ax.barh(y, v, left=left, color=COLOURS[k], label=k if y == 0 else None)
                left += v
            if s["median_distance_left"] is not None:
                ax.text(101, y, f"{s['median_distance_left']:.0f}", va="center", fontsize=7)
        ax.set_title(f"{m}", fontsize=10)
        ax.set_xlim(0, 112)
        ax.set_xlabel("% of test episodes")
    axes[0].set_yticks(range(len(models)), models, fontsize=8)
    axes[0].invert_yaxis()
    axes[-1].legend(loc="lower right", fontsize=7, framealpha=0.9)
    fig.suptitle(
        "How test episodes end (number: median moves short of a target, when Done elsewhere)",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, out, dpi=120)
    plt.close(fig)
    return out


def plot_map(records: list[dict], manipulation: str, dataset: Path, out: Path) -> Path:
    """Top-down maps of the scenes with ``manipulation`` episodes: reachable positions, that
    manipulation's target places (any of its affordances), starts, and failed stops."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from affnav_sb3.dataset.episodes import grid_for
    from affnav_sb3.dataset.folder import Dataset

    data = Dataset.load(dataset)
    kinds = manipulation_of(dataset)
    rs = [r for r in records if r["manipulation"] == manipulation]
    scenes = sorted({r["scene"] for r in rs})
    if not scenes:
        raise ValueError(f"no {manipulation} episodes among the records")
    fig, axes = plt.subplots(1, len(scenes), figsize=(4 * len(scenes), 4.4), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        rec = data.scenes[scene]
        grid = grid_for(rec["floorplan"])
        pos = grid.positions
        targets = sorted(
            {p for a, ps in rec["targets"].items() if kinds[a] == manipulation for p in ps}
        )
        here = [r for r in rs if r["scene"] == scene]
        ax.scatter(pos[:, 0], pos[:, 1], s=6, c="#d0d7d0")
        for o in rec["objects"]:
            if o["fixed"]:
                (x0, z0, *_), (x1, z1, *_) = o["aabb"][0], o["aabb"][1]
                ax.add_patch(plt.Rectangle((x0, z0), x1 - x0, z1 - z0, color="#8d8478", alpha=0.5))
        ax.scatter(pos[targets, 0], pos[targets, 1], s=14, c="#f5b700", label="target place")
        for kind, marker, colour in (
            ("Done elsewhere", "x", "#d84315"),
            ("step limit", "o", "#424242"),
        ):
            p = [r["position"] for r in here if outcome(r) == kind]
            if p:
                jitter = np.random.default_rng(0).normal(0, 0.04, (len(p), 2))
                ax.scatter(
                    pos[p, 0] + jitter[:, 0],
                    pos[p, 1] + jitter[:, 1],
                    s=14,
                    marker=marker,
                    c=colour,
                    label=kind,
                )
        ok = sum(r["success"] for r in here)
        ax.set_title(f"{scene}: {ok}/{len(here)} solved", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Where failed {manipulation} test episodes stop", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out, dpi=120)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path, help="results.json or runs/*.json files")
    ap.add_argument("--out", type=Path, required=True, help="the bar chart (PNG)")
    ap.add_argument(
        "--map", metavar="MANIPULATION", help=f"also map one of {', '.join(MANIPULATIONS)}"
    )
    ap.add_argument(
        "--model", help="with --map: the model whose stops are drawn (default: the first)"
    )
    ap.add_argument("--dataset", type=Path, help="with --map: the dataset of the records")
    ap.add_argument("--map-out", type=Path, help="with --map: the map (PNG)")
    args = ap.parse_args(argv)
    try:
        if args.map is not None:
            if args.map not in MANIPULATIONS:
                raise ValueError(f"unknown --map {args.map!r}; valid: {', '.join(MANIPULATIONS)}")
            if args.dataset is None or args.map_out is None:
                raise ValueError("--map needs --dataset and --map-out")
        else:
            flags = {"--model": args.model, "--dataset": args.dataset, "--map-out": args.map_out}
            given = [f for f, v in flags.items() if v is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: only with --map MANIPULATION")
        by_model = read_records(args.results)
        if args.model is not None and args.model not in by_model:
            raise ValueError(f"unknown --model {args.model!r}; valid: {', '.join(by_model)}")
        plot_outcomes(by_model, args.out)
        print(json.dumps({m: shares(rs) for m, rs in by_model.items()}, indent=1))
        if args.map:
            model = args.model or next(iter(by_model))
            plot_map(by_model[model], args.map, args.dataset, args.map_out)
            print(f"wrote {args.out} and {args.map_out}")
    except ValueError as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")


if __name__ == "__main__":
    main()

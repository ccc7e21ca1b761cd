"""``python -m affnav_sb3.dataset.stats --dataset D``: what a dataset asks of an agent.

For each split, scene and manipulation it prints, as Markdown:

- the target share: the fraction of the scene's reachable positions that are target places of
  an affordance, as the mean (min–max) over the manipulation's affordances in that scene;
- the number of distinct target sets among those affordances (1: the target object does not
  change the places);
- the episode count and the mean L (``shortest_path_length``) of the fixed val/test episodes;
  train rows, which have no fixed episodes, give the mean L over every start that training
  draws (a non-target position, any rotation, horizon 0, each affordance alike);
- the SR of ``forward`` (MoveAhead until blocked, then Done): on the fixed episodes, and over
  every start.

``forward`` is walked on the navigation grid here rather than run in the env, because this
module is in the dataset layer, below the envs. It is the same walk as
:class:`affnav_sb3.agents.ForwardAgent` (a straight line, far shorter than the env's 100-step
limit, so the limit never binds), and a test checks it against ``evaluate --agent forward``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from affnav_sb3.dataset import store
from affnav_sb3.dataset.episodes import grid_for, has_start
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.planning.problem import MANIPULATIONS
from affnav_sb3.world.grid import NavGrid, level_states
from affnav_sb3.world.scene import HORIZONS, ROTATIONS

SPLITS = ("train", "val", "test")


def forward_walk(grid: NavGrid) -> tuple[np.ndarray, np.ndarray]:
    """Where ``forward`` says Done from every state, and its path length P there.

    :param grid: a navigation grid.
    :return: ``(position index, P)`` per state id; P counts the moves and the final Done.
    """
    cur = np.arange(grid.n_states)
    moves = np.zeros(grid.n_states, dtype=np.int64)
    for _ in range(grid.n_positions):  # a straight walk visits each position at most once
        nxt = grid.transitions[cur, 0]
        moving = nxt != cur
        if not moving.any():
            break
        cur = np.where(moving, nxt, cur)
        moves += moving
    return cur // (len(ROTATIONS) * len(HORIZONS)), moves + 1


@dataclass
class Row:
    """The statistics of one (split, scene, manipulation)."""

    split: str
    scene: str
    manipulation: str
    affordances: int
    shares: list[float]  # target share per affordance
    target_sets: int
    episodes: int
    mean_l: float | None
    forward_episodes: list[bool]  # forward's success per fixed episode
    forward_all: float | None  # forward's SR over every start, affordances alike


def _start_states(grid: NavGrid, targets: list[int]) -> np.ndarray:
    return level_states(np.setdiff1d(np.arange(grid.n_positions), targets))


def scene_rows(data: Dataset, name: str) -> list[Row]:
    """The rows of one scene: one per manipulation that it affords.

    :param data: a loaded dataset.
    :param name: a scene of ``data.manifest["scenes"]``.
    """
    scene = data.scenes[name]
    split = scene["split"]
    grid = grid_for(scene["floorplan"])
    end, _ = forward_walk(grid)
    n_pos = len(scene["positions"])
    episodes = data.episodes.get(split, []) if split in data.episodes else []
    rows = []
    distances: dict[frozenset, np.ndarray] = {}  # many affordances share one target set
    for m in MANIPULATIONS:
        affs = [
            a
            for a, (man, _) in sorted(scene["affordance_pairs"].items())
            if man == m and has_start(scene, a)
        ]
        if not affs:
            continue
        sets = [frozenset(scene["targets"][a]) for a in affs]
        fwd_all, lengths = [], []
        for targets in sets:
            starts = _start_states(grid, sorted(targets))
            fwd_all.append(float(np.isin(end[starts], list(targets)).mean()))
            if split == "train":
                if targets not in distances:
                    distances[targets] = grid.distances_to(sorted(targets))
                lengths.append(float((distances[targets][starts] + 1).mean()))
        eps = [e for e in episodes if e["scene"] == name and e["manipulation"] == m]
        fwd_eps = []
        for e in eps:
            x, z, rot, hor = e["start"]
            start = grid.state_id(grid.position_index(x, z), rot, hor)
            fwd_eps.append(int(end[start]) in set(e["target_places"]))
        if eps:
            mean_l = float(np.mean([e["shortest_path_length"] for e in eps]))
        else:
            mean_l = float(np.mean(lengths)) if lengths else None
        rows.append(
            Row(
                split,
                name,
                m,
                len(affs),
                [len(t) / n_pos for t in sets],
                len(set(sets)),
                len(eps),
                mean_l,
                fwd_eps,
                float(np.mean(fwd_all)),
            )
        )
    return rows


def dataset_rows(root: Path, splits: Iterable[str] = SPLITS) -> list[Row]:
    """Every row of a dataset, split by split, scenes in manifest order.

    :param root: a dataset folder written by ``affnav_sb3.collect``.
    :param splits: which splits to include.
    """
    data = Dataset.load(root)
    wanted = set(splits)
    return [
        row
        for split in SPLITS
        if split in wanted
        for name in data.manifest["scenes"]
        if data.scenes[name]["split"] == split
        for row in scene_rows(data, name)
    ]


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def _share(shares: list[float]) -> str:
    return f"{100 * np.mean(shares):.0f} ({100 * min(shares):.0f}–{100 * max(shares):.0f})"


def _forward_eps(outcomes: list[bool]) -> str:
    return _pct(float(np.mean(outcomes))) if outcomes else "–"


def format_stats(rows: list[Row], title: str) -> str:
    """Markdown: a summary per split and manipulation, then one row per scene.

    :param rows: from :func:`dataset_rows`.
    :param title: the heading's dataset name.
    """
    lines = [f"# Dataset statistics: {title}", ""]
    lines += [
        "Target share: % of the scene's reachable positions that are target places, mean "
        "(min–max) over the manipulation's affordances. Distinct target sets: among those "
        "affordances. Mean L counts the final Done; train rows (no fixed episodes) average it "
        "over every start training draws. forward: MoveAhead until blocked, then Done.",
        "",
        "## Per split and manipulation",
        "",
        "| split | manipulation | scenes | episodes | target share % | mean L | "
        "forward SR % (episodes) | forward SR % (all starts) |",
        "|:--|:--|--:|--:|--:|--:|--:|--:|",
    ]
    for split in SPLITS:
        mine = [r for r in rows if r.split == split]
        if not mine:
            continue
        per_manip = []
        for m in MANIPULATIONS:
            rs = [r for r in mine if r.manipulation == m]
            if not rs:
                continue
            eps = [o for r in rs for o in r.forward_episodes]
            n = sum(r.episodes for r in rs)
            if n:
                mean_l = sum(r.mean_l * r.episodes for r in rs if r.episodes) / n
            else:
                mean_l = float(np.mean([r.mean_l for r in rs if r.mean_l is not None]))
            fwd_all = float(np.mean([r.forward_all for r in rs]))
            per_manip.append((eps, fwd_all))
            lines.append(
                f"| {split} | {m} | {len(rs)} | {n or '–'} | "
                f"{_share([s for r in rs for s in r.shares])} | {mean_l:.1f} | "
                f"{_forward_eps(eps)} | {_pct(fwd_all)} |"
            )
        with_eps = [float(np.mean(e)) for e, _ in per_manip if e]
        macro = _pct(float(np.mean(with_eps))) if with_eps else "–"
        every = [o for e, _ in per_manip for o in e]
        all_starts = _pct(float(np.mean([f for _, f in per_manip])))
        lines.append(f"| {split} | ALL (macro) | | | | | {macro} | {all_starts} |")
        if every:
            fwd = _forward_eps(every)
            lines.append(f"| {split} | ALL (per episode) | | {len(every)} | | | {fwd} | |")
    lines += [
        "",
        "## Per split, scene and manipulation",
        "",
        "| split | scene | manipulation | affordances | target share % | distinct target sets | "
        "episodes | mean L | forward SR % (episodes) | forward SR % (all starts) |",
        "|:--|:--|:--|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        mean_l = "–" if r.mean_l is None else f"{r.mean_l:.1f}"
        lines.append(
            f"| {r.split} | {r.scene} | {r.manipulation} | {r.affordances} | {_share(r.shares)} "
            f"| {r.target_sets} | {r.episodes or '–'} | {mean_l} | "
            f"{_forward_eps(r.forward_episodes)} | {_pct(r.forward_all)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """The CLI: ``--dataset D [--split S ...] [--out FILE]``."""
    ap = argparse.ArgumentParser(description="Per split, scene and manipulation statistics.")
    ap.add_argument("--dataset", type=Path, required=True, help="a dataset folder")
    ap.add_argument("--split", nargs="+", default=list(SPLITS), help="of train, val, test")
    ap.add_argument("--out", type=Path, help="also write the Markdown to this file")
    args = ap.parse_args(argv)
    bad = [s for s in args.split if s not in SPLITS]
    if bad:
        sys.exit(f"error: unknown --split {bad}; valid: {', '.join(SPLITS)}")
    if args.out is not None and args.out.is_dir():
        sys.exit(f"error: --out {args.out} is a folder; give a file such as stats.md")
    try:
        text = format_stats(dataset_rows(args.dataset, args.split), args.dataset.name)
    except store.DatasetError as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")
    print(text, end="")
    if args.out is not None:
        try:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            store.write_atomic(args.out, text)
        except OSError as e:
            sys.exit(f"error: --out {args.out}: cannot write it ({e.strerror or e})")
        print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()

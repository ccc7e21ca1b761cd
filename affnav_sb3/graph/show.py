"""Draw an Object-to-Manipulation Graph as a PNG (the paper's Fig. 3, both relations at once).

    python -m affnav_sb3.graph.show --graph graph.json --out omg.png
    python -m affnav_sb3.graph.show --dataset data/affnav-small --out omg.png

Manipulations sit in the left column, tool types in the middle, target types on the right.
Manipulation--tool edges are drawn with a width and opacity proportional to their normalised
co-occurrence weight; target--tool edges (binary interaction) are thin and grey.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from affnav_sb3.graph.omg import OMGraph


def _column(n: int) -> np.ndarray:
    """Evenly spaced y positions from top (1) to bottom (0)."""
    return np.linspace(1.0, 0.0, n) if n > 1 else np.array([0.5])


def draw_graph(graph: OMGraph, out: str | Path, title: str | None = None, dpi: int = 150) -> Path:
    """Render ``graph`` to the image file ``out`` and return its path."""
    import matplotlib

    matplotlib.use("Agg")  # no display on the machines this runs on
    import matplotlib.pyplot as plt

    ym, yt, yg = _column(graph.n_manipulations), _column(graph.n_tools), _column(graph.n_targets)
    xm, xt, xg = 0.0, 1.0, 2.0
    height = max(4.0, 0.22 * max(graph.n_tools, graph.n_targets, graph.n_manipulations))
    fig, ax = plt.subplots(figsize=(10, height))

    wmax = float(graph.cooccurrence.max()) or 1.0
    colors = plt.get_cmap("tab10")
    for i, j in zip(*np.nonzero(graph.cooccurrence), strict=True):
        w = float(graph.cooccurrence[i, j]) / wmax
        ax.plot(
            [xm, xt],
            [ym[i], yt[j]],
            color=colors(i % 10),
            lw=0.4 + 3.0 * w,
            alpha=0.25 + 0.7 * w,
            zorder=1,
        )
    for g, j in zip(*np.nonzero(graph.interaction), strict=True):
        ax.plot([xt, xg], [yt[j], yg[g]], color="0.6", lw=0.5, alpha=0.6, zorder=1)

    def nodes(x: float, ys: np.ndarray, names: Sequence[str], color: str, ha: str) -> None:
        ax.scatter(np.full(len(ys), x), ys, s=40, color=color, zorder=2, edgecolors="k", lw=0.5)
        dx = {"right": -0.04, "left": 0.04, "center": 0.0}[ha]
        for y, name in zip(ys, names, strict=True):
            ax.text(x + dx, y, name, ha=ha, va="center", fontsize=7)

    nodes(xm, ym, graph.manipulations, "tab:red", "right")
    nodes(xt, yt, graph.tools, "tab:blue", "left")
    nodes(xg, yg, graph.targets, "tab:green", "left")
    for x, label in ((xm, "manipulation"), (xt, "tool object"), (xg, "target object")):
        ax.text(x, 1.04, label, ha="center", va="bottom", fontsize=9, weight="bold")
    n_edges = int(graph.binary_adjacency().sum() // 2)
    ax.set_title(title or f"Object-to-Manipulation Graph: {graph.n_nodes} nodes, {n_edges} edges")
    ax.set_xlim(-0.6, 2.6)
    ax.set_ylim(-0.05, 1.1)
    ax.axis("off")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m affnav_sb3.graph.show", description="Draw an OMG graph as a PNG."
    )
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--graph", type=Path, help="a graph JSON file (OMGraph.save)")
    src.add_argument("--dataset", type=Path, help="a dataset folder; reads DIR/graph.json")
    parser.add_argument("--out", type=Path, required=True, help="output image (.png)")
    parser.add_argument("--title", default=None)
    args = parser.parse_args(argv)

    path = args.graph if args.graph is not None else args.dataset / "graph.json"
    try:
        graph = _load(path)
        _check_out(args.out)
        try:
            out = draw_graph(graph, args.out, title=args.title)
        except OSError as e:
            raise UsageError(f"--out {args.out}: cannot write it ({e})") from None
    except UsageError as e:
        # A user error gets one line, not a traceback.
        print(f"error: {e}", file=sys.stderr)
        return 2
    n_edges = int(graph.binary_adjacency().sum() // 2)
    print(
        f"{path}: {graph.n_manipulations} manipulations, {graph.n_tools} tools, "
        f"{graph.n_targets} targets, {n_edges} edges -> {out}"
    )
    return 0


class UsageError(Exception):
    """A bad input file or output path; ``main`` prints it as one line."""


def _load(path: Path) -> OMGraph:
    if not path.is_file():
        raise UsageError(f"no graph file at {path}; give --graph FILE.json or --dataset DIR")
    try:
        return OMGraph.load(path)
    except json.JSONDecodeError as e:
        raise UsageError(
            f"{path} is not valid JSON ({e}); write graphs with OMGraph.save"
        ) from None
    except (OSError, ValueError, TypeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        what = first if first.startswith("not an OMG graph") else f"not a valid OMG graph ({first})"
        raise UsageError(f"{path}: {what}; write graphs with OMGraph.save") from None


def _check_out(out: Path) -> None:
    """Fail before drawing if ``out`` cannot be an image file."""
    from matplotlib.backend_bases import FigureCanvasBase

    if out.is_dir():
        raise UsageError(f"--out {out} is a folder; give an image file such as omg.png")
    kinds = FigureCanvasBase.get_supported_filetypes()
    if out.suffix and out.suffix[1:].lower() not in kinds:
        raise UsageError(f"--out {out}: unknown image type; valid: {', '.join(sorted(kinds))}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out}: cannot create its folder ({e})") from None
    if not os.access(out.parent, os.W_OK):
        raise UsageError(f"--out {out}: {out.parent} is not writable")


if __name__ == "__main__":
    sys.exit(main())

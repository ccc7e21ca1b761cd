"""``python -m affnav_sb3.world.show FloorPlan1 --variant 0 --out DIR``: look at a scene.

Writes ``map.png`` (a top-down map with reachable cells, furniture labelled by type, and the small
objects) and ``views.png`` (a sheet of egocentric RGB views from a few agent states).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from affnav_sb3.world.build import build_scene  # noqa: E402
from affnav_sb3.world.grid import NavGrid  # noqa: E402
from affnav_sb3.world.scene import AgentState, Scene  # noqa: E402

#: The largest view side: 8 views of 2048 px are about 100 MB of pixels.
MAX_RESOLUTION = 2048


def draw_map(scene: Scene, grid: NavGrid, ax, highlight=None) -> None:
    """Draw the top-down map on a matplotlib axis.

    :param highlight: optional position indices to mark (e.g. target places).
    """
    fp = scene.floorplan
    ax.add_patch(mpatches.Rectangle((0, 0), fp.width, fp.depth, color=fp.floor_color))
    ax.scatter(grid.positions[:, 0], grid.positions[:, 1], s=4, c="#3a7", label="reachable")
    if highlight is not None and len(highlight):
        pts = grid.positions[sorted(highlight)]
        ax.scatter(pts[:, 0], pts[:, 1], s=30, c="#f5b700", marker="s", label="target places")
    for obj in sorted(scene.objects, key=lambda o: o.position[2]):
        if obj.position[2] < -1:
            continue
        lo, hi = obj.aabb()
        color = obj.kind.color if obj.fixed else obj.kind.color
        ax.add_patch(
            mpatches.Rectangle(
                lo[:2], *(hi - lo)[:2], facecolor=color, edgecolor="k", lw=0.5 if obj.fixed else 0.3
            )
        )
        if obj.fixed:
            ax.text(
                obj.position[0],
                obj.position[1],
                obj.type,
                fontsize=5,
                ha="center",
                va="center",
                rotation=90 if obj.facing % 2 else 0,
                bbox=dict(fc="white", alpha=0.6, lw=0, pad=0.5),
            )
    ax.set_xlim(-0.1, fp.width + 0.1)
    ax.set_ylim(-0.1, fp.depth + 0.1)
    ax.set_aspect("equal")
    ax.set_title(f"{scene.name} ({fp.room_type}, {fp.split})")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("floorplan", help="e.g. FloorPlan1, FloorPlan201")
    ap.add_argument("--variant", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("scene_views"))
    ap.add_argument(
        "--resolution",
        type=int,
        default=128,
        help=f"side of the egocentric views in pixels, 1 to {MAX_RESOLUTION}",
    )
    args = ap.parse_args(argv)
    # pybullet aborts the whole process (std::bad_alloc) on a negative size: check it first.
    if not 1 <= args.resolution <= MAX_RESOLUTION:
        ap.exit(
            2,
            f"error: --resolution {args.resolution}: must be an integer from 1 to "
            f"{MAX_RESOLUTION} pixels (default 128)\n",
        )
    if args.variant < 0:
        ap.exit(2, f"error: --variant {args.variant}: must be an integer >= 0 (default 0)\n")
    if args.out.exists() and not args.out.is_dir():
        ap.exit(2, f"error: --out {args.out} is a file; give a folder for the PNGs\n")
    try:
        scene = build_scene(args.floorplan, args.variant)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    grid = NavGrid(scene.floorplan)
    args.out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_map(scene, grid, ax)
    fig.savefig(args.out / "map.png", dpi=150, bbox_inches="tight")
    plt.close(fig)
    rng = np.random.default_rng(0)
    picks = rng.choice(grid.n_positions, size=min(8, grid.n_positions), replace=False)
    fig, axes = plt.subplots(2, 4, figsize=(12, 6.4))
    for ax, k in zip(axes.ravel(), picks):
        x, z = grid.positions[k]
        state = AgentState(float(x), float(z), int(rng.choice([0, 90, 180, 270])), 30)
        ax.imshow(scene.render(state, args.resolution).rgb)
        ax.set_title(f"x={x:.2f} z={z:.2f} r={state.rotation}", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(args.out / "views.png", dpi=110)
    plt.close(fig)
    print(f"wrote {args.out / 'map.png'} and {args.out / 'views.png'}")


if __name__ == "__main__":
    main()

"""Speed of the simulator: rendering a frame, building a scene, and the navigation grid.

    python benchmarks/bench_world.py [--states 300] [--build-floorplans 20] [--grid-repeats 3]

It prints, each against its target with PASS/FAIL:

1. median and p90 ms of one ``Scene.render(AgentState, size)`` (RGB + instance segmentation,
   TinyRenderer) at 128x128 and at 64x64, over ``--states`` random reachable agent states (random
   position, rotation and horizon) spread over a kitchen, a living room, a bedroom and a bathroom
   (variant 0). Targets: 128 px <= 5 ms, 64 px <= 2 ms.
2. median s of ``build_scene(floorplan, 0)`` over ``--build-floorplans`` floorplans spread over
   the room types, floorplan generation included (its cache is cleared first). Target <= 1 s.
3. median s of ``NavGrid(make_floorplan(name))`` plus one ``distances_to`` of five random
   positions, for the floorplan with the largest width x depth among ``floorplan_names()``
   (generation included). Target <= 2 s.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import time

import numpy as np

from affnav_sb3.world.build import build_scene
from affnav_sb3.world.floorplans import floorplan_names, make_floorplan
from affnav_sb3.world.grid import NavGrid
from affnav_sb3.world.scene import HORIZONS, ROTATIONS, AgentState

RENDER_FLOORPLANS = ("FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401")
TARGETS = {"render128": 5.0, "render64": 2.0, "build": 1.0, "grid": 2.0}


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def verdict(value: float, target: float) -> str:
    return "PASS" if value <= target else "FAIL"


def bench_render(n_states: int, sizes: tuple[int, ...], rng: random.Random) -> dict[int, list]:
    """``(floorplan index, ms)`` per render, per size, over ``n_states`` states per size."""
    scenes = [build_scene(fp, 0) for fp in RENDER_FLOORPLANS]
    grids = [NavGrid(s.floorplan) for s in scenes]
    per_scene = [n_states // len(scenes) + (k < n_states % len(scenes)) for k in range(len(scenes))]
    states = []
    for k, n in enumerate(per_scene):
        pos = grids[k].positions
        for _ in range(n):
            x, z = pos[rng.randrange(len(pos))]
            states.append(
                (k, AgentState(float(x), float(z), rng.choice(ROTATIONS), rng.choice(HORIZONS)))
            )
    out: dict[int, list[tuple[int, float]]] = {}
    for size in sizes:
        for s in scenes:  # warm-up: first renders allocate buffers
            for _ in range(3):
                s.render(AgentState(1.0, 1.0, 0, 0), size)
        times = []
        for k, agent in states:
            t0 = time.perf_counter()
            scenes[k].render(agent, size)
            times.append((k, (time.perf_counter() - t0) * 1e3))
        out[size] = times
    for s in scenes:
        s.close()
    return out


def bench_build(n: int) -> list[float]:
    """Seconds per cold ``build_scene(floorplan, 0)`` over ``n`` floorplans, round-robin by room."""
    rooms = ("Kitchen", "LivingRoom", "Bedroom", "Bathroom")
    names_by_room = [floorplan_names(r) for r in rooms]
    names = [names_by_room[k % 4][k // 4] for k in range(n)]
    times = []
    for name in names:
        make_floorplan.cache_clear()
        t0 = time.perf_counter()
        scene = build_scene(name, 0)
        times.append(time.perf_counter() - t0)
        scene.close()
    return times


def bench_grid(repeats: int, rng: random.Random) -> tuple[str, float, float, int, list]:
    """``(total, grid, distances_to)`` seconds of floorplan + NavGrid + one distances_to on the
    largest floorplan, per repeat."""
    name = max(floorplan_names(), key=lambda n: make_floorplan(n).width * make_floorplan(n).depth)
    fp = make_floorplan(name)
    times: list[tuple[float, float, float]] = []
    n_states = 0
    for _ in range(repeats):
        make_floorplan.cache_clear()
        t0 = time.perf_counter()
        grid = NavGrid(make_floorplan(name))
        t1 = time.perf_counter()
        targets = rng.sample(range(grid.n_positions), min(5, grid.n_positions))
        grid.distances_to(targets)
        t2 = time.perf_counter()
        times.append((t2 - t0, t1 - t0, t2 - t1))
        n_states = grid.n_states
    return name, fp.width, fp.depth, n_states, times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=300, help="random agent states per size")
    ap.add_argument("--sizes", default="128,64", help="comma-separated render sizes")
    ap.add_argument("--build-floorplans", type=int, default=20, help="scenes to build")
    ap.add_argument("--grid-repeats", type=int, default=3, help="grid builds to time")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        sizes = tuple(int(s) for s in args.sizes.split(","))
        if min(sizes) < 1:
            raise ValueError
    except ValueError:
        sys.exit(
            f"error: --sizes {args.sizes}: not a list of pixel sizes; "
            "valid: comma-separated integers >= 1, e.g. 128,64"
        )
    n_fp, n_render = len(floorplan_names()), len(RENDER_FLOORPLANS)
    for flag, value, low, high in (
        ("--states", args.states, n_render, None),  # at least one per render floorplan
        ("--build-floorplans", args.build_floorplans, 1, n_fp),
        ("--grid-repeats", args.grid_repeats, 1, None),
    ):
        if value < low or (high is not None and value > high):
            valid = f"{low}-{high}" if high else f">= {low}"
            sys.exit(f"error: {flag} {value}: out of range; valid: an integer {valid}")
    rng = random.Random(args.seed)
    print(f"load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")

    print(f"render: {args.states} random states over {', '.join(RENDER_FLOORPLANS)} (variant 0)")
    for size, rows in bench_render(args.states, sizes, rng).items():
        times = [t for _, t in rows]
        med = statistics.median(times)
        target = TARGETS.get(f"render{size}")
        tail = f"target <= {target:g} ms  {verdict(med, target)}" if target else "(no target)"
        print(
            f"  {size}x{size}: median {med:.2f} ms, p90 {pct(times, 90):.2f} ms, "
            f"{1e3 / med:.0f} frames/s  {tail}"
        )
        per_fp = [
            f"{fp} {statistics.median([t for k, t in rows if k == i]):.2f}"
            for i, fp in enumerate(RENDER_FLOORPLANS)
        ]
        print(f"    median ms per floorplan: {', '.join(per_fp)}")

    times = bench_build(args.build_floorplans)
    med = statistics.median(times)
    print(
        f"build build_scene(fp, 0), {len(times)} floorplans: median {med:.3f} s, "
        f"p90 {pct(times, 90):.3f} s, max {max(times):.3f} s  "
        f"target <= {TARGETS['build']:g} s  {verdict(med, TARGETS['build'])}"
    )

    name, w, d, n_states, times = bench_grid(args.grid_repeats, rng)
    med, med_grid, med_dist = (statistics.median(col) for col in zip(*times))
    print(
        f"grid NavGrid + distances_to, largest floorplan {name} ({w:g} x {d:g} m, "
        f"{n_states} states): median {med:.3f} s over {len(times)} "
        f"(NavGrid incl. floorplan {med_grid:.3f} s, distances_to {med_dist * 1e3:.1f} ms)  "
        f"target <= {TARGETS['grid']:g} s  {verdict(med, TARGETS['grid'])}"
    )
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

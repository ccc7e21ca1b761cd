"""Dataset build time: ``affnav_sb3.collect.collect`` per preset, and the planner's cost per call.

    python benchmarks/bench_collect.py [--presets tiny small] [--workers 2] [--skip-planner]

1. For each of ``--presets`` (default ``tiny small``; ``full`` is accepted and takes ~20-30 min)
   it builds the dataset into a fresh temporary folder with ``collect(preset, tmp,
   workers=N, quiet=True)`` and prints wall time, scenes, scenes/s and, from the returned summary,
   plans executed in the simulator, execution-cache hits and the share of planner-accepted plans
   that the simulator rejected. Targets: tiny <= 60 s, small <= 5 min, full <= 30 min.
2. Mines one kitchen (``FloorPlan1``, variant 0) with a fresh ``Planner`` in this process and
   prints the planner's mean ms per uncached call and its cache hit rate (``planner.stats()``).

The temporary folders are deleted afterwards. Seeded: ``--seed`` is the dataset seed.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

from affnav_sb3.collect import PRESETS, collect, preset_scenes
from affnav_sb3.world.floorplans import parse_name

TARGETS_S = {"tiny": 60.0, "small": 300.0, "full": 1800.0}


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children (the pool)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def bench_preset(preset: str, workers: int, seed: int) -> None:
    n_scenes = len(preset_scenes(preset, seed))
    with tempfile.TemporaryDirectory(prefix=f"bench_collect_{preset}_") as tmp:
        t0, c0 = time.perf_counter(), cpu_seconds()
        summary = collect(preset, Path(tmp) / preset, workers=workers, seed=seed, quiet=True)
        wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    target = TARGETS_S[preset]
    accepted, rejected = summary["accepted_plans"], summary["rejected_plans"]
    print(
        f"  {preset}: {wall:.1f} s wall, {n_scenes} scenes, {n_scenes / wall:.3f} scenes/s "
        f"({wall / n_scenes:.1f} s/scene), {summary['affordances']} affordances  "
        f"target <= {target:g} s  {'PASS' if wall <= target else 'FAIL'}"
    )
    print(
        f"    CPU {cpu:.1f} s in all processes = {cpu / wall:.2f} of {workers} workers' cores "
        "busy on average (below the worker count: waiting on other load or on the slowest scene)"
    )
    print(
        f"    planner calls {summary['planner_calls']}, executions {summary['executions']}, "
        f"execution cache hits {summary['execution_cache_hits']}, rejected plans {rejected} of "
        f"{accepted} accepted ({rejected / max(accepted, 1):.1%})"
    )


def bench_planner(floorplan: str, variant: int) -> None:
    from affnav_sb3.dataset.mining import SceneMiner
    from affnav_sb3.planning import Planner
    from affnav_sb3.world.build import build_scene

    planner = Planner()
    t0 = time.perf_counter()
    scene = build_scene(floorplan, variant)
    miner = SceneMiner(scene, planner)
    targets = miner.mine()
    wall = time.perf_counter() - t0
    scene.close()
    st = planner.stats()
    n = st["uncached_calls"]
    mean_ms = st["uncached_seconds"] / max(n, 1) * 1e3
    print(
        f"  {floorplan} variant {variant}: mined in {wall:.1f} s, {miner.grid.n_positions} "
        f"positions, {sum(map(len, targets.values()))} target places"
    )
    print(
        f"    planner: {st['calls']} calls, {st['cache_hits']} cache hits "
        f"(hit rate {st['hit_rate']:.1%}), {n} uncached calls in {st['uncached_seconds']:.2f} s "
        f"= {mean_ms:.2f} ms per uncached call; {st['uncached_seconds'] / wall:.0%} of the "
        f"mining wall time; timeouts {st['timeouts']}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "small"], choices=list(PRESETS))
    ap.add_argument("--workers", type=int, default=2, help="collect's worker processes")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed")
    ap.add_argument("--floorplan", default="FloorPlan1", help="scene for the planner figure")
    ap.add_argument("--skip-planner", action="store_true")
    args = ap.parse_args()
    for flag, value, low in (("--workers", args.workers, 1), ("--seed", args.seed, 0)):
        if value < low:
            sys.exit(f"error: {flag} {value}: too small; valid: an integer >= {low}")
    if not args.skip_planner:
        try:
            parse_name(args.floorplan)
        except ValueError as e:
            sys.exit(f"error: --floorplan {args.floorplan}: {e}")
    print(f"load average at start {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")
    print(f"collect, workers={args.workers}, seed={args.seed}")
    for preset in args.presets:
        bench_preset(preset, args.workers, args.seed)
    if not args.skip_planner:
        print("planner, one scene mined in this process")
        bench_planner(args.floorplan, 0)
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

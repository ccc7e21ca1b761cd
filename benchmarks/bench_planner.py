"""Benchmark the planning layer: seconds per uncached plan and cache hit rates.

Run: ``python benchmarks/bench_planner.py [--problems 300] [--search astar --heuristic hadd]``

1. Plans ``--problems`` random *distinct* problems (random subsets of tool facts with
   random states) and reports seconds per uncached pyperplan call.
2. Replays them as different "scenes" (shuffled, with duplicated and irrelevant tools):
   every call should be a cache hit.
3. Simulates a mining sweep (many places that see random parts of one kitchen), the
   realistic hit rate.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time

from affnav_sb3.planning import MANIPULATIONS, Planner, TargetFacts, ToolFacts, build_problem
from affnav_sb3.planning.planner import HEURISTICS, SEARCHES, _domain

FOOD = frozenset({"Apple", "Bread", "BreadSliced", "Egg", "Potato", "Tomato", "Lettuce"})
DISHES = frozenset({"Mug", "Cup", "Plate", "Bowl"})
SMALL = frozenset({"CellPhone", "KeyChain", "Watch", "CreditCard"})
ON_TOP = FOOD | DISHES | SMALL
CLUTTER = ToolFacts("Painting", None, frozenset())

# (type, heatable, coolable, cleanable), after ALFRED's lists
TARGETS = [
    ("Apple", True, True, True),
    ("Bread", True, True, False),
    ("Egg", True, True, True),
    ("Potato", True, True, True),
    ("Tomato", True, True, True),
    ("Lettuce", False, True, True),
    ("Mug", True, True, True),
    ("Cup", True, True, True),
    ("Plate", True, True, True),
    ("Bowl", False, True, True),
    ("CellPhone", False, False, False),
]


def tool_pool(rng: random.Random) -> list[ToolFacts]:
    """One random instance of every tool kind, with random states."""
    b = rng.random() < 0.5
    pan = rng.random() < 0.5
    return [
        ToolFacts(
            "Microwave",
            "in",
            FOOD | DISHES,
            openable=True,
            is_open=b,
            toggleable=True,
            is_on=rng.random() < 0.2 and not b,
            heat_mode="inside_closed_on",
        ),
        ToolFacts(
            "Toaster",
            "in",
            frozenset({"Bread", "BreadSliced"}),
            toggleable=True,
            is_on=rng.random() < 0.3,
            heat_mode="inside_on",
        ),
        ToolFacts(
            "StoveBurner",
            "on",
            frozenset({"Pan", "Pot", "Kettle"}),
            toggleable=True,
            is_on=rng.random() < 0.3,
            heat_mode="vessel_on",
            has_vessel=pan,
        ),
        ToolFacts("Pan", "in", FOOD - {"Bread", "BreadSliced"}, is_vessel=True, on_stove=pan),
        ToolFacts(
            "Pot",
            "in",
            FOOD - {"Bread", "BreadSliced"},
            is_vessel=True,
            on_stove=rng.random() < 0.5,
        ),
        ToolFacts(
            "Fridge",
            "in",
            FOOD | DISHES,
            openable=True,
            is_open=rng.random() < 0.3,
            cools_inside_closed=True,
        ),
        ToolFacts("SinkBasin", "in", FOOD | DISHES, is_basin=True),
        ToolFacts("BathtubBasin", "in", frozenset({"Cloth", "SoapBar"}), is_basin=True),
        ToolFacts(
            "Faucet",
            None,
            frozenset(),
            toggleable=True,
            is_on=rng.random() < 0.3,
            water_source=True,
        ),
        ToolFacts("CounterTop", "on", ON_TOP),
        ToolFacts("DiningTable", "on", ON_TOP),
        ToolFacts("SideTable", "on", ON_TOP),
        ToolFacts("Shelf", "on", DISHES | SMALL),
        ToolFacts("Cabinet", "in", DISHES, openable=True, is_open=rng.random() < 0.3),
        ToolFacts("Drawer", "in", SMALL, openable=True, is_open=rng.random() < 0.3),
        ToolFacts("Safe", "in", SMALL, openable=True),
        ToolFacts("Box", "in", SMALL | {"Mug"}, openable=True, is_open=rng.random() < 0.5),
        ToolFacts("Sofa", "on", frozenset({"Pillow", "CellPhone"})),
    ]


def random_target(rng: random.Random, manipulation: str) -> TargetFacts:
    name, heatable, coolable, cleanable = rng.choice(TARGETS)
    temperature = rng.choice(
        {"Heat": ("Cold", "RoomTemp"), "Cool": ("RoomTemp", "Hot")}.get(
            manipulation, ("Cold", "RoomTemp", "Hot")
        )
    )
    dirty = True if manipulation == "Wash" else rng.random() < 0.3
    return TargetFacts(name, heatable, coolable, cleanable, dirty, temperature)


def random_case(rng: random.Random):
    manipulation = rng.choice(MANIPULATIONS)
    tools = rng.sample(tool_pool(rng), rng.randint(1, 8))
    return manipulation, random_target(rng, manipulation), tools


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=300)
    parser.add_argument("--places", type=int, default=3000)
    parser.add_argument("--search", default="astar", choices=list(SEARCHES))
    parser.add_argument("--heuristic", default="hadd", choices=list(HEURISTICS))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.problems < 1:
        sys.exit(f"error: --problems {args.problems}: too small; valid: an integer >= 1")
    rng = random.Random(args.seed)
    planner = Planner(search=args.search, heuristic=args.heuristic)
    _domain()  # parse the domain once up front, as a long-lived worker would

    # 1. distinct problems that reach pyperplan (at least one relevant tool)
    cases, keys = [], set()
    while len(cases) < args.problems:
        case = random_case(rng)
        problem = build_problem(*case)
        if problem.groups and problem.key not in keys:
            keys.add(problem.key)
            cases.append(case)
    times, solved = [], 0
    for case in cases:
        result = planner.plan(build_problem(*case))
        assert not result.cached
        times.append(result.seconds)
        solved += result.steps is not None
    times.sort()
    print(f"[{args.search}+{args.heuristic}] {len(cases)} distinct problems, {solved} solvable")
    print(
        f"  uncached s/call: mean {statistics.mean(times):.4f}  median "
        f"{statistics.median(times):.4f}  p95 {times[int(0.95 * len(times))]:.4f}  "
        f"max {times[-1]:.4f}"
    )

    # 2. the same problems seen from other scenes: shuffled, duplicated, extra clutter
    before = planner.stats()["cache_hits"]
    for manipulation, target, tools in cases:
        scene = tools + [rng.choice(tools), CLUTTER]
        rng.shuffle(scene)
        planner.plan(build_problem(manipulation, target, scene))
    hits = planner.stats()["cache_hits"] - before
    print(f"  repeated as other scenes: hit rate {hits / len(cases):.1%}")

    # 3. a mining sweep: every place sees 0-6 tools of one kitchen, for 10 affordances
    sweep = Planner(search=args.search, heuristic=args.heuristic)
    kitchen = tool_pool(rng)
    affordances = [(m, random_target(rng, m)) for m in rng.choices(MANIPULATIONS, k=10)]
    start = time.perf_counter()
    for _ in range(args.places):
        seen = rng.sample(kitchen, rng.randint(0, 6))
        for manipulation, target in affordances:
            sweep.plan(build_problem(manipulation, target, seen))
    stats = sweep.stats()
    print(
        f"  mining sweep: {stats['calls']} calls, hit rate {stats['hit_rate']:.1%}, "
        f"{stats['uncached_calls']} uncached ({stats['uncached_seconds']:.2f}s), "
        f"total {time.perf_counter() - start:.2f}s"
    )


if __name__ == "__main__":
    main()

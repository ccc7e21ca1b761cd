"""Episodes: a scene, an affordance and a start state, with every target place and L.

L counts the final Done, so an agent that walks a shortest path and stops has P = L.
"""

from __future__ import annotations

import numpy as np

from affnav_sb3.world.floorplans import make_floorplan
from affnav_sb3.world.grid import NavGrid
from affnav_sb3.world.scene import ROTATIONS

_GRIDS: dict[str, NavGrid] = {}


def grid_for(floorplan: str) -> NavGrid:
    """The (pure-Python) navigation grid of a floorplan, built once per process."""
    if floorplan not in _GRIDS:
        _GRIDS[floorplan] = NavGrid(make_floorplan(floorplan))
    return _GRIDS[floorplan]


def has_start(scene: dict, affordance: str) -> bool:
    """Whether some reachable position is not a target place (so an episode can start)."""
    ks = scene["targets"].get(affordance, [])
    return 0 < len(ks) < len(scene["positions"])


def sample_episode(
    scene: dict,
    affordance: str,
    rng: np.random.Generator,
    episode_id: int = -1,
    to_targets: np.ndarray | None = None,
    with_nearest: bool = True,
) -> dict:
    """Draw a start state: a reachable position that is not a target place, a random rotation,
    horizon 0.

    :param scene: a ``scene.json`` record.
    :param to_targets: ``grid.distances_to(targets)``, if the caller caches it.
    :param with_nearest: also list E*, the target places at the shortest distance (one more
        breadth-first search; the env does it lazily for train episodes).
    """
    grid = grid_for(scene["floorplan"])
    targets = sorted(scene["targets"][affordance])
    if to_targets is None:
        to_targets = grid.distances_to(targets)
    free = np.setdiff1d(np.arange(grid.n_positions), targets)
    pos = int(free[rng.integers(len(free))])
    rot = int(ROTATIONS[rng.integers(len(ROTATIONS))])
    start = grid.state_id(pos, rot, 0)
    x, z = grid.positions[pos]
    manipulation, target = scene["affordance_pairs"][affordance]
    episode = {
        "episode_id": episode_id,
        "scene": scene["scene"],
        "floorplan": scene["floorplan"],
        "affordance": affordance,
        "manipulation": manipulation,
        "target": target,
        "start": [float(x), float(z), rot, 0],
        "start_position": pos,
        "target_places": targets,
        "shortest_path_length": int(to_targets[start]) + 1,
    }
    if with_nearest:
        episode["nearest_targets"] = nearest_targets(grid, start, targets)
    return episode


def nearest_targets(grid: NavGrid, start: int, targets: list[int]) -> list[int]:
    """E*: the target places reached by some shortest path from ``start`` (ties all count)."""
    dist = grid.distances_from(start)
    per_target = [int(dist[grid.states_at([t])].min()) for t in targets]
    best = min(per_target)
    return [t for t, d in zip(targets, per_target) if d == best]


def fixed_episodes(scenes: list[dict], affordances: list[str], n: int, seed: int) -> list[dict]:
    """The fixed val or test set: ``n`` episodes spread evenly over the affordances that these
    scenes afford, object arrangements varied through the scenes' variants."""
    rng = np.random.default_rng(seed)
    offering = {a: [s for s in scenes if has_start(s, a)] for a in affordances}
    usable = [a for a in affordances if offering[a]]
    out: list[dict] = []
    if not usable:
        return out
    for k in range(n):
        aff = usable[k % len(usable)]
        scene = offering[aff][int(rng.integers(len(offering[aff])))]
        out.append(sample_episode(scene, aff, rng, episode_id=k))
    return out


def stratified_subset(episodes: list[dict], n: int) -> list[int]:
    """Indices of ``n`` fixed episodes with every manipulation in proportion and every scene
    present: for model selection during training, where the whole file costs too much time.

    Manipulations get largest-remainder shares of ``n``; within one, scenes take turns, each
    contributing its episodes in file order. Deterministic, with no randomness to seed.

    :param episodes: the episode records of one split, in file order.
    :param n: how many to pick; all of them when ``n >= len(episodes)``.
    """
    if n >= len(episodes):
        return list(range(len(episodes)))
    by_manip: dict[str, dict[str, list[int]]] = {}
    for k, ep in enumerate(episodes):
        by_manip.setdefault(ep["manipulation"], {}).setdefault(ep["scene"], []).append(k)
    total = len(episodes)
    sizes = {m: sum(map(len, s.values())) for m, s in by_manip.items()}
    quota = {m: n * c // total for m, c in sizes.items()}
    rest = sorted(sizes, key=lambda m: (-(n * sizes[m] % total), m))
    for m in rest[: n - sum(quota.values())]:
        quota[m] += 1
    picked: list[int] = []
    for m, scenes in by_manip.items():
        queues = [list(v) for _, v in sorted(scenes.items())]
        take: list[int] = []
        while len(take) < quota[m]:
            for q in queues:
                if q and len(take) < quota[m]:
                    take.append(q.pop(0))
        picked += take
    return sorted(picked)

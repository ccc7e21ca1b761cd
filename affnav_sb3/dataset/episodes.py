"""Episodes: a scene, an affordance and a start state, with every target place and L.

L counts the final Done, so an agent that walks a shortest path and stops has P = L.
"""

from __future__ import annotations

import numpy as np

from affnav_sb3.planning import MANIPULATIONS
from affnav_sb3.world.floorplans import make_floorplan
from affnav_sb3.world.grid import NavGrid
from affnav_sb3.world.scene import HORIZONS, ROTATIONS

#: The val/test episode files' version, recorded in the manifest: 2 balances them by
#: manipulation (1, unrecorded, split them over affordances). A dataset with another version is
#: refused with the ``collect --resume`` command, which keeps its scenes and rewrites them.
EPISODES_VERSION = 2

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
    free_mask = np.ones(grid.n_positions, dtype=bool)
    free_mask[targets] = False
    free = np.flatnonzero(free_mask)  # = np.setdiff1d(positions, targets), without a sort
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
    """E*: the target places reached by some shortest path from ``start`` (ties all count).

    A breadth-first search from ``start`` that stops at the first depth where it reaches a
    target place: the places reached there are the nearest ones (train episodes compute this at
    every successful Done, so the search never runs past the shortest distance)."""
    per = len(ROTATIONS) * len(HORIZONS)  # state id = position * per + ...
    is_target = np.zeros(grid.n_positions, dtype=bool)
    is_target[targets] = True
    seen = np.zeros(grid.n_states, dtype=bool)
    seen[start] = True
    frontier = np.array([start])
    while frontier.size:
        hit = frontier[is_target[frontier // per]]
        if hit.size:
            found = set((hit // per).tolist())
            return [t for t in targets if t in found]
        nxt = np.unique(grid.transitions[frontier].ravel())
        nxt = nxt[~seen[nxt]]
        seen[nxt] = True
        frontier = nxt
    return []


def _equal_shares(n: int, keys: list, sizes: dict | None = None) -> dict:
    """``n`` split over ``keys`` as equally as possible, the remainder to the first keys; with
    ``sizes``, no key gets more than its size and the rest goes to the others (water-filling)."""
    share = dict.fromkeys(keys, 0)
    left = n
    open_keys = [k for k in keys if sizes is None or sizes[k] > 0]
    while left > 0 and open_keys:
        each, extra = divmod(left, len(open_keys))
        for i, k in enumerate(open_keys):
            add = each + (i < extra)
            if sizes is not None:
                add = min(add, sizes[k] - share[k])
            share[k] += add
            left -= add
        open_keys = [k for k in open_keys if sizes is None or share[k] < sizes[k]]
    return share


def _interleave(queues: list[list]) -> list:
    """The queues' items taken in turns, one from each non-empty queue per round."""
    out: list = []
    queues = [list(q) for q in queues]
    while any(queues):
        for q in queues:
            if q:
                out.append(q.pop(0))
    return out


def _manipulation_plan(
    offering: dict[str, list[str]], order: list[str], n: int, rng: np.random.Generator
) -> list[tuple[str, str]]:
    """``n`` (scene, affordance) pairs of one manipulation: scenes take turns in ``order`` (so
    each scene gets ``n // len(order)`` or one more), and each turn picks the scene's affordance
    used least so far over all scenes (ties at random), so affordances spread evenly as well.

    :param offering: scene name -> its affordances of this manipulation that have a start.
    :param order: the scene names, in the order that takes the remainder.
    """
    counts = _equal_shares(n, order)
    used: dict[str, int] = {}
    queues = []
    for name in order:
        queues.append([name] * counts[name])
    plan = []
    for name in _interleave(queues):
        affs = offering[name]
        low = min(used.get(a, 0) for a in affs)
        ties = [a for a in affs if used.get(a, 0) == low]
        aff = ties[int(rng.integers(len(ties)))]
        used[aff] = low + 1
        plan.append((name, aff))
    return plan


def _scene_order(scenes: list[dict], fp_rank: dict[str, int]) -> list[str]:
    """Scene names with the floorplans in ``fp_rank`` order and the variants of a floorplan a
    round apart (FP_a v0, FP_b v0, ..., FP_a v1, ...): a remainder taken from the front spreads
    over floorplans before it doubles up on one.

    :param scenes: the records of the scenes that afford one manipulation.
    :param fp_rank: floorplan -> its place in a (seeded) shuffle of the split's floorplans.
    """
    by_fp: dict[str, list[dict]] = {}
    for s in scenes:
        by_fp.setdefault(s["floorplan"], []).append(s)
    rounds = [
        [s["scene"] for s in sorted(by_fp[fp], key=lambda s: s["variant"])]
        for fp in sorted(by_fp, key=fp_rank.__getitem__)
    ]
    return _interleave(rounds)


def fixed_episodes(scenes: list[dict], affordances: list[str], n: int, seed: int) -> list[dict]:
    """The fixed val or test set, balanced by manipulation: ``n`` episodes split equally over the
    manipulations that these scenes afford (so each manipulation's SR is measured with the same
    precision and the paper's ALL, the unweighted mean over manipulations, is well defined);
    within a manipulation, split equally over the scenes that afford it (floorplans first, then
    variants), and within those over its affordances, least used first.

    The file interleaves the manipulations and scenes, so any prefix of it (``evaluate
    --episodes N``) is balanced too.

    :param scenes: the split's ``scene.json`` records.
    :param affordances: the dataset's (training) affordance phrases.
    :param n: episodes in the file.
    :param seed: seeds the scene order, affordance ties and start states.
    """
    rng = np.random.default_rng(seed)
    rank = {a: k for k, a in enumerate(affordances)}
    fps = sorted({s["floorplan"] for s in scenes})
    fp_rank = {fps[i]: k for k, i in enumerate(rng.permutation(len(fps)))}
    by_name = {s["scene"]: s for s in scenes}
    offering: dict[str, dict[str, list[str]]] = {}  # manipulation -> scene -> affordances
    for name in sorted(by_name):
        rec = by_name[name]
        for aff in sorted((a for a in rec["targets"] if a in rank), key=rank.__getitem__):
            if has_start(rec, aff):
                m = rec["affordance_pairs"][aff][0]
                offering.setdefault(m, {}).setdefault(name, []).append(aff)
    manips = [m for m in MANIPULATIONS if m in offering]
    quota = _equal_shares(n, manips)
    plans = [
        _manipulation_plan(
            offering[m], _scene_order([by_name[n] for n in offering[m]], fp_rank), quota[m], rng
        )
        for m in manips
    ]
    out: list[dict] = []
    for name, aff in _interleave(plans):
        out.append(sample_episode(by_name[name], aff, rng, episode_id=len(out)))
    return out


def composition(episodes: list[dict]) -> dict:
    """What a fixed episode file holds, as the manifest records it: episodes per manipulation,
    per scene and per scene and manipulation, and distinct affordances per manipulation.

    :param episodes: the episode records of one split.
    """
    per_manip: dict[str, int] = {}
    per_scene: dict[str, int] = {}
    cells: dict[str, dict[str, int]] = {}
    affs: dict[str, set[str]] = {}
    for ep in episodes:
        m, s = ep["manipulation"], ep["scene"]
        per_manip[m] = per_manip.get(m, 0) + 1
        per_scene[s] = per_scene.get(s, 0) + 1
        cells.setdefault(s, {})[m] = cells.setdefault(s, {}).get(m, 0) + 1
        affs.setdefault(m, set()).add(ep["affordance"])
    return {
        "n": len(episodes),
        "per_manipulation": per_manip,
        "per_scene": per_scene,
        "per_scene_manipulation": cells,
        "affordances_per_manipulation": {m: len(a) for m, a in affs.items()},
    }


def stratified_subset(episodes: list[dict], n: int) -> list[int]:
    """Indices of ``n`` fixed episodes balanced by manipulation and spread over scenes: for
    model selection during training, where the whole file costs too much time.

    Manipulations get equal shares of ``n`` (a manipulation with fewer episodes gives its rest
    to the others); within one, scenes take turns, each contributing its episodes in file order.
    Deterministic, with no randomness to seed.

    :param episodes: the episode records of one split, in file order.
    :param n: how many to pick; all of them when ``n >= len(episodes)``.
    """
    if n >= len(episodes):
        return list(range(len(episodes)))
    by_manip: dict[str, dict[str, list[int]]] = {}
    for k, ep in enumerate(episodes):
        by_manip.setdefault(ep["manipulation"], {}).setdefault(ep["scene"], []).append(k)
    manips = [m for m in MANIPULATIONS if m in by_manip] + sorted(
        set(by_manip) - set(MANIPULATIONS)
    )
    sizes = {m: sum(map(len, by_manip[m].values())) for m in manips}
    quota = _equal_shares(n, manips, sizes)
    picked: list[int] = []
    for m in manips:
        picked += _interleave([v for _, v in sorted(by_manip[m].items())])[: quota[m]]
    return sorted(picked)

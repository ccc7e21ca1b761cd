"""The navigation grid: reachable positions, the state graph and breadth-first distances.

Positions lie on a 0.25 m grid. A position is reachable when an agent cylinder of radius
:data:`AGENT_RADIUS` overlaps no wall and no furniture footprint, and it belongs to the largest
4-connected component, so the reachable set is connected by construction.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from affnav_sb3.world.floorplans import Floorplan
from affnav_sb3.world.scene import CAMERA_HEIGHT, HORIZONS, ROTATIONS, AgentState

GRID_STEP = 0.25
AGENT_RADIUS = 0.2
MOVE_ACTIONS = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown")
ACTIONS = (*MOVE_ACTIONS, "Done")
_AHEAD = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}  # rotation -> grid step (i, j)


def _circle_hits_rect(x: float, y: float, r: float, rect) -> bool:
    dx = max(rect[0] - x, 0.0, x - rect[2])
    dy = max(rect[1] - y, 0.0, y - rect[3])
    return dx * dx + dy * dy < r * r


def level_states(positions: np.ndarray) -> np.ndarray:
    """The state ids of ``positions`` (indices) at every rotation with the camera level
    (horizon 0), position-major: the views that episodes start from and frames are cached for.

    :param positions: position indices of one grid.
    """
    pos = np.asarray(positions, dtype=np.int64)
    rotations = np.arange(len(ROTATIONS))
    return ((pos[:, None] * len(ROTATIONS) + rotations) * len(HORIZONS) + HORIZONS.index(0)).ravel()


class NavGrid:
    """Reachable positions and the deterministic state graph of one floorplan.

    A state is ``(position, rotation, horizon)``; its id is
    ``(position * 4 + rotation_index) * 3 + horizon_index``.
    """

    def __init__(self, floorplan: Floorplan):
        self.floorplan = floorplan
        obstacles = [p.rect for p in floorplan.placements if p.z < CAMERA_HEIGHT]
        ni, nj = round(floorplan.width / GRID_STEP), round(floorplan.depth / GRID_STEP)
        free = set()
        for i in range(1, ni):
            for j in range(1, nj):
                x, y = i * GRID_STEP, j * GRID_STEP
                if not any(_circle_hits_rect(x, y, AGENT_RADIUS, r) for r in obstacles):
                    free.add((i, j))
        cells = sorted(self._largest_component(free))
        self.cells = np.array(cells, dtype=np.int32).reshape(-1, 2)
        self.positions = self.cells.astype(np.float64) * GRID_STEP  # (N, 2) as (x, z)
        self._index = {c: k for k, c in enumerate(cells)}
        self.n_positions = len(cells)
        self.n_states = self.n_positions * len(ROTATIONS) * len(HORIZONS)
        self.transitions = self._build_transitions()
        order = np.argsort(self.transitions.ravel(), kind="stable")
        self._pred_src = (order // len(MOVE_ACTIONS)).astype(np.int64)
        self._pred_ptr = np.searchsorted(
            self.transitions.ravel()[order], np.arange(self.n_states + 1)
        )

    @staticmethod
    def _largest_component(free: set[tuple[int, int]]) -> set[tuple[int, int]]:
        best: set[tuple[int, int]] = set()
        seen: set[tuple[int, int]] = set()
        for start in sorted(free):
            if start in seen:
                continue
            comp, queue = {start}, deque([start])
            while queue:
                i, j = queue.popleft()
                for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                    n = (i + di, j + dj)
                    if n in free and n not in comp:
                        comp.add(n)
                        queue.append(n)
            seen |= comp
            if len(comp) > len(best):
                best = comp
        return best

    def state_id(self, position: int, rotation: int, horizon: int) -> int:
        return (position * len(ROTATIONS) + ROTATIONS.index(rotation)) * len(HORIZONS) + (
            HORIZONS.index(horizon)
        )

    def decode(self, state: int) -> tuple[int, int, int]:
        """State id -> ``(position index, rotation, horizon)``."""
        pos, rest = divmod(state, len(ROTATIONS) * len(HORIZONS))
        r, h = divmod(rest, len(HORIZONS))
        return pos, ROTATIONS[r], HORIZONS[h]

    def agent_state(self, state: int) -> AgentState:
        pos, rot, hor = self.decode(state)
        x, z = self.positions[pos]
        return AgentState(float(x), float(z), rot, hor)

    def position_index(self, x: float, z: float) -> int | None:
        return self._index.get((round(x / GRID_STEP), round(z / GRID_STEP)))

    def _build_transitions(self) -> np.ndarray:
        nr, nh = len(ROTATIONS), len(HORIZONS)
        t = np.zeros((self.n_states, len(MOVE_ACTIONS)), dtype=np.int32)
        for k, (i, j) in enumerate(self.cells):
            for ri, rot in enumerate(ROTATIONS):
                di, dj = _AHEAD[rot]
                ahead = self._index.get((int(i) + di, int(j) + dj), k)  # blocked: stay
                for hi in range(nh):
                    s = (k * nr + ri) * nh + hi
                    t[s, 0] = (ahead * nr + ri) * nh + hi
                    t[s, 1] = (k * nr + (ri - 1) % nr) * nh + hi
                    t[s, 2] = (k * nr + (ri + 1) % nr) * nh + hi
                    t[s, 3] = (k * nr + ri) * nh + max(hi - 1, 0)
                    t[s, 4] = (k * nr + ri) * nh + min(hi + 1, nh - 1)
        return t

    def states_at(self, positions) -> np.ndarray:
        """All state ids whose position is in ``positions``."""
        pos = np.asarray(sorted(positions), dtype=np.int64)
        per = len(ROTATIONS) * len(HORIZONS)
        return (pos[:, None] * per + np.arange(per)[None, :]).ravel()

    def distances_from(self, state: int) -> np.ndarray:
        """Fewest movement actions from ``state`` to every state (``-1`` where unreachable)."""
        dist = np.full(self.n_states, -1, dtype=np.int32)
        dist[state] = 0
        frontier, d = np.array([state]), 0
        while frontier.size:
            d += 1
            nxt = np.unique(self.transitions[frontier].ravel())
            nxt = nxt[dist[nxt] < 0]
            dist[nxt] = d
            frontier = nxt
        return dist

    def distances_to(self, positions) -> np.ndarray:
        """Fewest movement actions from every state to any state at ``positions``
        (``-1`` where unreachable). Add 1 for the final Done to get L."""
        dist = np.full(self.n_states, -1, dtype=np.int32)
        frontier = self.states_at(positions)
        if frontier.size == 0:
            return dist
        dist[frontier] = 0
        d = 0
        while frontier.size:
            d += 1
            starts, ends = self._pred_ptr[frontier], self._pred_ptr[frontier + 1]
            lens = ends - starts
            idx = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(lens.sum())
            preds = np.unique(self._pred_src[idx])
            preds = preds[dist[preds] < 0]
            dist[preds] = d
            frontier = preds
        return dist

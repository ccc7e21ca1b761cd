"""A fast raster top-down map for ``render()``: furniture, target places, the path, the agent."""

from __future__ import annotations

import numpy as np

_PX = 24  # pixels per metre


def _paint(img, lo, hi, color):
    x0, y0 = int(lo[0] * _PX), int(lo[1] * _PX)
    x1, y1 = max(int(hi[0] * _PX), x0 + 1), max(int(hi[1] * _PX), y0 + 1)
    img[max(y0, 0) : y1, max(x0, 0) : x1] = color


def topdown(env) -> np.ndarray:
    rec, grid = env.scene, env.grid
    w = int(max(o["aabb"][1][0] for o in rec["objects"]) * _PX) + 8
    h = int(max(o["aabb"][1][1] for o in rec["objects"]) * _PX) + 8
    w, h = (
        max(w, int(grid.positions[:, 0].max() * _PX) + 12),
        max(h, int(grid.positions[:, 1].max() * _PX) + 12),
    )
    img = np.full((h, w, 3), 235, np.uint8)
    for x, z in grid.positions:
        _paint(img, (x - 0.06, z - 0.06), (x + 0.06, z + 0.06), (200, 215, 200))
    for o in rec["objects"]:
        if o["fixed"]:
            _paint(img, o["aabb"][0], o["aabb"][1], (120, 110, 100))
    for k in env.targets:
        x, z = grid.positions[k]
        _paint(img, (x - 0.1, z - 0.1), (x + 0.1, z + 0.1), (245, 183, 0))
    for k in env.trajectory:
        x, z = grid.positions[k]
        _paint(img, (x - 0.05, z - 0.05), (x + 0.05, z + 0.05), (40, 90, 220))
    pos, rot, _ = grid.decode(env.state)
    x, z = grid.positions[pos]
    _paint(img, (x - 0.1, z - 0.1), (x + 0.1, z + 0.1), (220, 30, 30))
    dx, dz = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}[rot]
    _paint(
        img,
        (x + dx * 0.15 - 0.04, z + dz * 0.15 - 0.04),
        (x + dx * 0.15 + 0.04, z + dz * 0.15 + 0.04),
        (120, 0, 0),
    )
    return img[::-1]  # north up


def side_by_side(env) -> np.ndarray:
    """The egocentric view (upscaled) next to the top-down map, same height."""
    view = env.backend.view(env.scene, env.state).rgb.transpose(1, 2, 0)
    m = topdown(env)
    scale = max(1, m.shape[0] // view.shape[0])
    view = np.kron(view, np.ones((scale, scale, 1), np.uint8))
    hgt = max(view.shape[0], m.shape[0])
    pad = lambda a: np.pad(a, ((0, hgt - a.shape[0]), (0, 4), (0, 0)), constant_values=255)  # noqa: E731
    return np.concatenate([pad(view), pad(m)], axis=1)

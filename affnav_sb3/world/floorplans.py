"""Seeded procedural floorplans, named and split like AI2-THOR's 120 rooms.

A floorplan is the fixed part of a room: its size, walls, furniture, appliances and the tools that
stand on them (a Pan on a StoveBurner). The small objects come later, from a variant
(:mod:`affnav_sb3.world.variants`). Everything here is plain Python and numpy, so a floorplan is
identical in any process on any machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from affnav_sb3.hints import did_you_mean
from affnav_sb3.world.catalog import get_type

GENERATOR_VERSION = 2  # 2: no PaperTowelRoll in Cabinets (extra_accepts with sources)
_ROOM_OFFSETS = {"Kitchen": 0, "LivingRoom": 200, "Bedroom": 300, "Bathroom": 400}
SPLITS = ("train", "val", "test")
WALL_HEIGHT = 2.5
COUNTER_HEIGHT = 0.9
MODULE = 0.6  # width of one kitchen base cabinet
FRONT_CLEARANCE = 0.55  # free floor kept in front of furniture so that it can be reached


@dataclass(frozen=True)
class Placement:
    """One piece of furniture, appliance or fixed tool.

    ``x, y`` is the footprint centre and ``z`` the bottom; ``facing`` is the direction the front
    looks at, in quarter turns: 0 = +y, 1 = -x, 2 = -y, 3 = +x. ``size`` is in the type's own
    frame (width, depth, height); ``extent`` gives the world-axis footprint.
    """

    type: str
    x: float
    y: float
    z: float
    facing: int
    size: tuple[float, float, float]
    parent: int | None = None  # index of the placement it stands on

    @property
    def extent(self) -> tuple[float, float]:
        w, d, _ = self.size
        return (d, w) if self.facing % 2 else (w, d)

    @property
    def rect(self) -> tuple[float, float, float, float]:
        ex, ey = self.extent
        return (self.x - ex / 2, self.y - ey / 2, self.x + ex / 2, self.y + ey / 2)

    @property
    def top(self) -> float:
        return self.z + self.size[2]

    @property
    def on_floor(self) -> bool:
        return self.z < 0.05


@dataclass(frozen=True)
class Floorplan:
    name: str
    number: int
    room_type: str
    split: str
    width: float
    depth: float
    placements: tuple[Placement, ...]
    floor_color: tuple[float, float, float]
    wall_color: tuple[float, float, float]


def floorplan_names(room_type: str | None = None, split: str | None = None) -> list[str]:
    """The names of all floorplans, optionally of one room type and split."""
    out = []
    for rt, off in _ROOM_OFFSETS.items():
        if room_type is not None and rt != room_type:
            continue
        for i in range(1, 31):
            if split is None or _split_of(i) == split:
                out.append(f"FloorPlan{off + i}")
    return out


def _split_of(index: int) -> str:
    return "train" if index <= 20 else "val" if index <= 25 else "test"


def parse_name(name: str) -> tuple[int, str, str]:
    """``"FloorPlan203"`` -> ``(203, "LivingRoom", "train")``.

    :raises ValueError: naming the valid floorplans.
    """
    valid = floorplan_names()
    if name not in valid:
        raise ValueError(
            f"Unknown floorplan {name!r}.{did_you_mean(name, valid)} Valid: FloorPlan1-30 "
            "(Kitchen), 201-230 (LivingRoom), 301-330 (Bedroom), 401-430 (Bathroom)."
        )
    number = int(name[len("FloorPlan") :])
    room_type = {0: "Kitchen", 2: "LivingRoom", 3: "Bedroom", 4: "Bathroom"}[number // 100]
    return number, room_type, _split_of(number % 100)


_FLOORS = [(0.62, 0.50, 0.36), (0.72, 0.68, 0.62), (0.45, 0.40, 0.38), (0.80, 0.78, 0.70)]
_WALLS = [(0.93, 0.91, 0.86), (0.80, 0.86, 0.90), (0.90, 0.85, 0.78), (0.86, 0.90, 0.82)]


class _Layout:
    """Rejection-sampling packer for one rectangular room."""

    def __init__(self, width: float, depth: float, rng: np.random.Generator):
        self.w, self.d, self.rng = width, depth, rng
        self.items: list[Placement] = []
        self.blocked: list[tuple[float, float, float, float]] = []  # floor footprints
        self.clear: list[tuple[float, float, float, float]] = []  # keep-free fronts

    @staticmethod
    def _overlap(a, b, margin=0.0) -> bool:
        return (
            a[0] < b[2] + margin
            and b[0] < a[2] + margin
            and a[1] < b[3] + margin
            and (b[1] < a[3] + margin)
        )

    def _front_rect(self, p: Placement) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = p.rect
        c = FRONT_CLEARANCE
        return {
            0: (x0, y1, x1, y1 + c),
            1: (x0 - c, y0, x0, y1),
            2: (x0, y0 - c, x1, y0),
            3: (x1, y0, x1 + c, y1),
        }[p.facing]

    def fits(self, p: Placement, clearance: bool = True) -> bool:
        r = p.rect
        if r[0] < -1e-6 or r[1] < -1e-6 or r[2] > self.w + 1e-6 or r[3] > self.d + 1e-6:
            return False
        if any(self._overlap(r, b, -1e-6) for b in self.blocked + self.clear):
            return False
        if clearance:
            f = self._front_rect(p)
            if f[0] < 0 or f[1] < 0 or f[2] > self.w or f[3] > self.d:
                return False
            if any(self._overlap(f, b, -1e-6) for b in self.blocked):
                return False
        return True

    def add(self, p: Placement, clearance: bool = True) -> int:
        self.items.append(p)
        if p.on_floor:
            self.blocked.append(p.rect)
            if clearance:
                self.clear.append(self._front_rect(p))
        return len(self.items) - 1

    def wall_pose(self, facing: int, along: float, depth: float) -> tuple[float, float]:
        """Centre of a footprint of ``depth`` standing against the wall its back faces."""
        return {
            0: (along, depth / 2),
            1: (self.w - depth / 2, along),
            2: (along, self.d - depth / 2),
            3: (depth / 2, along),
        }[facing]

    def wall_length(self, facing: int) -> float:
        return self.w if facing % 2 == 0 else self.d

    def on_wall(
        self,
        type_name: str,
        facing: int | None = None,
        tries: int = 40,
        clearance: bool = True,
        z: float = 0.0,
    ) -> int | None:
        size = get_type(type_name).size
        for _ in range(tries):
            f = int(self.rng.integers(4)) if facing is None else facing
            half = size[0] / 2
            length = self.wall_length(f)
            if length < size[0] + 0.1:
                continue
            along = float(self.rng.uniform(half + 0.05, length - half - 0.05))
            x, y = self.wall_pose(f, along, size[1])
            p = Placement(type_name, x, y, z, f, size)
            if z > 0 or self.fits(p, clearance):
                return self.add(p, clearance)
        return None

    def free_standing(
        self,
        type_name: str,
        tries: int = 60,
        facing: int | None = None,
        near: tuple[float, float] | None = None,
    ) -> int | None:
        size = get_type(type_name).size
        for _ in range(tries):
            f = int(self.rng.integers(4)) if facing is None else facing
            if near is None:
                x = float(self.rng.uniform(0.6, self.w - 0.6))
                y = float(self.rng.uniform(0.6, self.d - 0.6))
            else:
                x, y = (float(v + self.rng.normal(0, 0.15)) for v in near)
            p = Placement(type_name, x, y, 0.0, f, size)
            grown = (p.rect[0] - 0.6, p.rect[1] - 0.6, p.rect[2] + 0.6, p.rect[3] + 0.6)
            if self.fits(p, clearance=False) and not any(
                self._overlap(grown, b) for b in self.blocked
            ):
                return self.add(p, clearance=False)
        return None

    def on_top(
        self,
        type_name: str,
        parent: int,
        offset: tuple[float, float] | None = None,
        facing: int | None = None,
    ) -> int | None:
        """Stand a type on the top of placement ``parent`` (appliance on a counter)."""
        base = self.items[parent]
        size = get_type(type_name).size
        f = base.facing if facing is None else facing
        ex, ey = (size[1], size[0]) if f % 2 else (size[0], size[1])
        x0, y0, x1, y1 = base.rect
        taken = [q.rect for q in self.items if q.parent == parent]
        for _ in range(30):
            if offset is not None:
                x, y = base.x + offset[0], base.y + offset[1]
            else:
                x = float(
                    self.rng.uniform(
                        x0 + ex / 2 + 0.02, max(x0 + ex / 2 + 0.02, x1 - ex / 2 - 0.02)
                    )
                )
                y = float(
                    self.rng.uniform(
                        y0 + ey / 2 + 0.02, max(y0 + ey / 2 + 0.02, y1 - ey / 2 - 0.02)
                    )
                )
            p = Placement(type_name, x, y, base.top, f, size, parent)
            r = p.rect
            inside = (
                r[0] >= x0 - 1e-6 and r[2] <= x1 + 1e-6 and r[1] >= y0 - 1e-6 and r[3] <= y1 + 1e-6
            )
            if inside and not any(self._overlap(r, t, 0.03) for t in taken):
                return self.add(p)
            if offset is not None:
                return None
        return None


def _counter_run(lay: _Layout, facing: int, n_modules: int, start: float) -> list[int]:
    """A kitchen counter run: base Cabinets and Drawers under CounterTop slabs."""
    rng = lay.rng
    bases = []
    for k in range(n_modules):
        kind = "Drawer" if rng.random() < 0.35 else "Cabinet"
        along = start + MODULE * (k + 0.5)
        x, y = lay.wall_pose(facing, along, 0.58)
        size = (MODULE, 0.58, COUNTER_HEIGHT - 0.05)
        p = Placement(kind, x, y, 0.0, facing, size)
        if not lay.fits(p):
            break
        bases.append(lay.add(p))
    # Slabs of one to three modules: each is one CounterTop receptacle.
    tops, k = [], 0
    while k < len(bases):
        n = min(int(rng.integers(1, 4)), len(bases) - k)
        along = start + MODULE * (k + n / 2)
        x, y = lay.wall_pose(facing, along, 0.62)
        size = (MODULE * n, 0.62, 0.05)
        tops.append(lay.add(Placement("CounterTop", x, y, COUNTER_HEIGHT - 0.05, facing, size)))
        k += n
    return tops


def _sink(lay: _Layout, counter: int) -> None:
    base = lay.items[counter]
    # The faucet stands behind the basin, between it and the wall.
    back = {0: (0, -0.23), 1: (0.23, 0), 2: (0, 0.23), 3: (-0.23, 0)}[base.facing]
    front = {0: (0, 0.08), 1: (-0.08, 0), 2: (0, -0.08), 3: (0.08, 0)}[base.facing]
    if lay.on_top("SinkBasin", counter, offset=front) is not None:
        lay.on_top("Faucet", counter, offset=back)


def _kitchen(lay: _Layout) -> None:
    rng = lay.rng
    facing = int(rng.integers(4))
    length = lay.wall_length(facing)
    n = int(min(8, (length - 0.2) // MODULE))
    tops = _counter_run(lay, facing, n, 0.1)
    if lay.wall_length((facing + 1) % 4) > 3.5 and rng.random() < 0.5:
        side = (facing + 1) % 4
        m = int(min(5, (lay.wall_length(side) - 1.6) // MODULE))
        if m >= 2:
            tops += _counter_run(lay, side, m, lay.wall_length(side) - 0.1 - m * MODULE)
    order = list(rng.permutation(len(tops)))
    _sink(lay, tops[order[0]])
    # Two burners per stove, front and back, on a counter of their own when there is one.
    stove = tops[order[1 % len(tops)]]
    burners = []
    for dx in (-0.15, 0.15):
        off = (dx, 0.0) if lay.items[stove].facing % 2 == 0 else (0.0, dx)
        b = lay.on_top("StoveBurner", stove, offset=off)
        if b is not None:
            burners.append(b)
    vessels = [v for v in ("Pan", "Pot") if rng.random() < 0.5]
    for b, v in zip(burners, vessels):
        lay.on_top(v, b, offset=(0.0, 0.0))
    for appliance, prob in (("Microwave", 0.8), ("Toaster", 0.6), ("CoffeeMachine", 0.5)):
        if rng.random() < prob:
            for t in rng.permutation(tops):
                if lay.on_top(appliance, int(t)) is not None:
                    break
    lay.on_wall("Fridge")
    lay.on_wall("GarbageCan")
    if rng.random() < 0.3:
        lay.on_wall("Shelf")
    if lay.w * lay.d > 14 and rng.random() < 0.6:
        lay.free_standing("DiningTable")


def _living_room(lay: _Layout) -> None:
    rng = lay.rng
    sofa = lay.on_wall("Sofa")
    if sofa is not None:
        s = lay.items[sofa]
        step = {0: (0, 1), 1: (-1, 0), 2: (0, -1), 3: (1, 0)}[s.facing]
        lay.free_standing(
            "CoffeeTable",
            facing=s.facing,
            near=(s.x + step[0] * 1.2, s.y + step[1] * 1.2),
            tries=30,
        )
        lay.on_wall("TVStand", facing=(s.facing + 2) % 4)
    for _ in range(int(rng.integers(1, 3))):
        lay.on_wall("ArmChair")
    for _ in range(int(rng.integers(1, 3))):
        lay.on_wall("SideTable")
    for t, prob in (
        ("Shelf", 0.7),
        ("Dresser", 0.3),
        ("Safe", 0.4),
        ("Box", 0.6),
        ("GarbageCan", 0.8),
        ("Ottoman", 0.3),
    ):
        if rng.random() < prob:
            lay.on_wall(t)
    if lay.w * lay.d > 30 and rng.random() < 0.3:
        lay.free_standing("DiningTable")


def _bedroom(lay: _Layout) -> None:
    rng = lay.rng
    bed = lay.on_wall("Bed")
    if bed is not None:
        b = lay.items[bed]
        along = {0: (1, 0), 1: (0, 1), 2: (1, 0), 3: (0, 1)}[b.facing]
        for side in (-1, 1):
            if rng.random() < 0.7:
                off = side * (b.size[0] / 2 + 0.3)
                facing = b.facing
                x, y = b.x + along[0] * off, b.y + along[1] * off
                back = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0)}[facing]
                depth_shift = (b.size[1] - 0.5) / 2
                p = Placement(
                    "SideTable",
                    x + back[0] * depth_shift,
                    y + back[1] * depth_shift,
                    0.0,
                    facing,
                    get_type("SideTable").size,
                )
                if lay.fits(p):
                    lay.add(p)
    for t, prob in (
        ("Dresser", 0.9),
        ("Desk", 0.7),
        ("Shelf", 0.5),
        ("Safe", 0.4),
        ("Box", 0.5),
        ("GarbageCan", 0.8),
        ("LaundryHamper", 0.5),
        ("ArmChair", 0.3),
    ):
        if rng.random() < prob:
            lay.on_wall(t)


def _bathroom(lay: _Layout) -> None:
    rng = lay.rng
    facing = int(rng.integers(4))
    n = int(rng.integers(1, 3))
    start = float(rng.uniform(0.1, max(0.1, lay.wall_length(facing) - n * MODULE - 0.1)))
    bases = []
    for k in range(n):
        x, y = lay.wall_pose(facing, start + MODULE * (k + 0.5), 0.58)
        p = Placement("Cabinet", x, y, 0.0, facing, (MODULE, 0.58, COUNTER_HEIGHT - 0.05))
        if lay.fits(p):
            bases.append(lay.add(p))
    if bases:
        x, y = lay.wall_pose(facing, start + MODULE * len(bases) / 2, 0.62)
        top = lay.add(
            Placement(
                "CounterTop", x, y, COUNTER_HEIGHT - 0.05, facing, (MODULE * len(bases), 0.62, 0.05)
            )
        )
        _sink(lay, top)
        if rng.random() < 0.7:
            lay.on_wall("HandTowelHolder", facing=facing, z=1.1)
    if rng.random() < 0.75:
        tub = lay.on_wall("BathtubBasin")
        if tub is not None:
            t = lay.items[tub]
            back = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0)}[t.facing]
            p = Placement(
                "Faucet",
                t.x + back[0] * 0.28,
                t.y + back[1] * 0.28,
                t.top,
                t.facing,
                get_type("Faucet").size,
                tub,
            )
            lay.add(p)
    toilet = lay.on_wall("Toilet")
    if toilet is not None and rng.random() < 0.8:
        lay.on_wall("ToiletPaperHanger", facing=lay.items[toilet].facing, z=0.7)
    lay.on_wall("TowelHolder", z=1.0)
    for t, prob in (("Shelf", 0.4), ("GarbageCan", 0.8)):
        if rng.random() < prob:
            lay.on_wall(t)


_BUILDERS = {
    "Kitchen": _kitchen,
    "LivingRoom": _living_room,
    "Bedroom": _bedroom,
    "Bathroom": _bathroom,
}
_SIZES = {
    "Kitchen": (3.5, 7.0),
    "LivingRoom": (4.0, 8.0),
    "Bedroom": (3.5, 6.5),
    "Bathroom": (3.0, 4.5),
}


@cache
def make_floorplan(name: str) -> Floorplan:
    """Generate a floorplan from its name; the name is the seed."""
    number, room_type, split = parse_name(name)
    rng = np.random.default_rng([GENERATOR_VERSION, number])
    lo, hi = _SIZES[room_type]
    width = float(np.round(rng.uniform(lo, hi) * 4) / 4)
    depth = float(np.round(rng.uniform(max(3.0, lo * 0.8), hi) * 4) / 4)
    lay = _Layout(width, depth, rng)
    _BUILDERS[room_type](lay)
    return Floorplan(
        name=name,
        number=number,
        room_type=room_type,
        split=split,
        width=width,
        depth=depth,
        placements=tuple(lay.items),
        floor_color=_FLOORS[int(rng.integers(len(_FLOORS)))],
        wall_color=_WALLS[int(rng.integers(len(_WALLS)))],
    )

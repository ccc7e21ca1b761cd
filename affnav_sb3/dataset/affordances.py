"""Affordances: ``(manipulation, target type)`` pairs, their goal states and where they apply.

The goal states and the room types of each manipulation are data tables; the simulator checks
them with :func:`goal_reached`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

from affnav_sb3.hints import did_you_mean
from affnav_sb3.planning import MANIPULATIONS, TargetFacts
from affnav_sb3.world.catalog import (
    get_type,
    pickupable_type_names,
    room_types,
    split_words,
    type_names,
)
from affnav_sb3.world.scene import Scene

# The target object must end up ... (checked on the simulator's object states).
GOAL_STATES = {
    "Heat": {"temperature": "Hot"},
    "Cool": {"temperature": "Cold"},
    "Wash": {"dirty": False},
    "Put": {"on": "on-receptacle that accepts it"},
    "Store": {"inside": "closed container that accepts it"},
}
# The target's state when the agent starts holding it, so that the goal is not already true.
START_STATES = {
    "Heat": {"temperature": "RoomTemp", "dirty": False},
    "Cool": {"temperature": "RoomTemp", "dirty": False},
    "Wash": {"temperature": "RoomTemp", "dirty": True},
    "Put": {"temperature": "RoomTemp", "dirty": False},
    "Store": {"temperature": "RoomTemp", "dirty": False},
}
# AI2-THOR/ALFRED: heat and cool in kitchens, clean in kitchens and bathrooms, put anywhere.
ROOMS = {
    "Heat": ("Kitchen",),
    "Cool": ("Kitchen",),
    "Wash": ("Kitchen", "Bathroom"),
    "Put": room_types(),
    "Store": room_types(),
}


@dataclass(frozen=True, order=True)
class Affordance:
    manipulation: str
    target: str

    @property
    def phrase(self) -> str:
        """``"heat bread"``, ``"put butter knife"``."""
        return " ".join([self.manipulation.lower(), *split_words(self.target)])

    def __str__(self) -> str:
        return self.phrase

    def start_facts(self) -> TargetFacts:
        kind = get_type(self.target)
        st = START_STATES[self.manipulation]
        return TargetFacts(
            self.target,
            kind.heatable,
            kind.coolable,
            kind.cleanable,
            st["dirty"],
            st["temperature"],
        )


def _target_rooms(type_name: str) -> set[str]:
    rooms = set(get_type(type_name).rooms)
    for t in type_names():  # a slice lives where its whole lives
        if get_type(t).slices_into == type_name:
            rooms |= set(get_type(t).rooms)
    return rooms


def _applies(manipulation: str, type_name: str) -> bool:
    kind = get_type(type_name)
    if manipulation == "Heat":
        return kind.heatable
    if manipulation == "Cool":
        return kind.coolable
    if manipulation == "Wash":
        return kind.cleanable
    receptacles = [get_type(t) for t in type_names()]
    if manipulation == "Put":
        return any(r.receptacle == "on" and r.can_contain(type_name) for r in receptacles)
    return any(
        r.openable and r.receptacle == "in" and r.can_contain(type_name) for r in receptacles
    )


@cache
def candidate_affordances(room_type: str | None = None) -> tuple[Affordance, ...]:
    """Every pair the rules could allow (in one room type); mining keeps the achievable ones."""
    out = []
    for m in MANIPULATIONS:
        if room_type is not None and room_type not in ROOMS[m]:
            continue
        for t in pickupable_type_names():
            rooms = _target_rooms(t)
            if room_type is not None and room_type not in rooms:
                continue
            if rooms & set(ROOMS[m]) and _applies(m, t):
                out.append(Affordance(m, t))
    return tuple(out)


def parse_affordance(text: str, valid: list[Affordance] | None = None) -> Affordance:
    """``"heat bread"`` -> ``Affordance("Heat", "Bread")``.

    :raises ValueError: naming the close matches among ``valid`` (default: all candidates).
    """
    pool = list(valid if valid is not None else candidate_affordances())
    by_phrase = {a.phrase: a for a in pool}
    key = " ".join(text.lower().split())
    if key in by_phrase:
        return by_phrase[key]
    hint = did_you_mean(key, by_phrase, n=5)
    raise ValueError(
        f"Unknown affordance {text!r}.{hint} There are {len(pool)} valid "
        f"affordances, e.g. {', '.join(sorted(by_phrase)[:5])}."
    )


def goal_reached(scene: Scene, obj_id: int, manipulation: str) -> bool:
    """Whether the simulator's state of ``obj_id`` meets the manipulation's goal state."""
    obj = scene.objects[obj_id]
    goal = GOAL_STATES[manipulation]
    if "temperature" in goal:
        return obj.state.temperature == goal["temperature"]
    if "dirty" in goal:
        return obj.state.dirty == goal["dirty"]
    if obj.parent is None or scene.held == obj_id:
        return False
    rec = scene.objects[obj.parent]
    if not rec.kind.can_contain(obj.type):
        return False
    if "on" in goal:
        return rec.kind.receptacle == "on"
    return rec.kind.receptacle == "in" and rec.kind.openable and not rec.state.is_open

"""The object catalogue: every object type of the household, loaded from package data.

The types, their looks and properties live in ``data/catalog.json``; what each receptacle accepts
and which types are heatable, coolable, cleanable and sliceable comes from AI2-THOR's rules as
ALFRED tabulated them (``data/ai2thor_rules.json``). This module only reads those tables.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

from affnav_sb3.hints import did_you_mean

TEMPERATURES = ("Cold", "RoomTemp", "Hot")


# An acronym run before a capitalised word ("TVStand" -> "TV"), a capitalised or lower-case word,
# a trailing acronym ("CD"), or digits.
_WORD_RE = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")


def split_words(name: str) -> list[str]:
    """Split a type name or phrase into lower-case words.

    CamelCase, spaces, underscores and hyphens all separate words:
    ``"StoveBurner"`` -> ``["stove", "burner"]``, ``"TVStand"`` -> ``["tv", "stand"]``,
    ``"CD"`` -> ``["cd"]``, ``"heat bread"`` -> ``["heat", "bread"]``.
    """
    return [w.lower() for w in _WORD_RE.findall(name)]


@dataclass(frozen=True)
class ObjectType:
    """One catalogue entry. Predicates follow Minigrid's style (``can_pickup``, ``can_contain``)."""

    name: str
    size: tuple[float, float, float]
    shape: str
    color: tuple[float, float, float]
    accent: tuple[float, float, float]
    rooms: tuple[str, ...]
    pickupable: bool = False
    receptacle: str | None = None  # "on" or "in"
    accepts: frozenset[str] = field(default_factory=frozenset)
    openable: bool = False
    toggleable: bool = False
    heat_mode: str | None = None  # "inside_closed_on", "inside_on" or "vessel_on"
    cold_source: bool = False
    water_source: bool = False
    basin: bool = False
    vessel: bool = False
    heatable: bool = False
    coolable: bool = False
    cleanable: bool = False
    slices_into: str | None = None

    def can_pickup(self) -> bool:
        return self.pickupable

    def can_contain(self, type_name: str) -> bool:
        """Whether an object of ``type_name`` may be put on or in this receptacle."""
        return self.receptacle is not None and type_name in self.accepts

    @property
    def is_tool(self) -> bool:
        """Tool objects are the OMG's V_F: furniture, appliances and pickupable receptacles."""
        return not self.pickupable or self.receptacle is not None


def _data(name: str) -> dict:
    return json.loads(resources.files("affnav_sb3.world").joinpath("data", name).read_text())


@cache
def _catalog() -> dict[str, ObjectType]:
    table = _data("catalog.json")
    rules = _data("ai2thor_rules.json")
    alias = table["rule_aliases"]

    def names(items: list[str]) -> set[str]:
        return {alias.get(n, n) for n in items}

    accepts = {k: names(v) for k, v in rules["receptacle_accepts"].items()}
    for k, extra in table["extra_accepts"].items():
        accepts.setdefault(k, set()).update(extra)
    actions = {k: names(v) for k, v in rules["action_objects"].items()}
    types: dict[str, ObjectType] = {}
    for row in table["types"]:
        name = row["name"]
        types[name] = ObjectType(
            name=name,
            size=tuple(row["size"]),
            shape=row["shape"],
            color=tuple(row["color"]),
            accent=tuple(row.get("accent", [c * 0.6 for c in row["color"]])),
            rooms=tuple(row["rooms"]),
            pickupable=row.get("pickupable", False),
            receptacle=row.get("receptacle"),
            accepts=frozenset(accepts.get(name, ())) if row.get("receptacle") else frozenset(),
            openable=row.get("openable", False),
            toggleable=row.get("toggleable", False),
            heat_mode=row.get("heat_mode"),
            cold_source=row.get("cold_source", False),
            water_source=row.get("water_source", False),
            basin=row.get("basin", False),
            vessel=row.get("vessel", False),
            heatable=name in actions["Heatable"],
            coolable=name in actions["Coolable"],
            cleanable=name in actions["Cleanable"],
            slices_into=row.get("slices_into"),
        )
    return types


def get_type(name: str) -> ObjectType:
    """Look a type up by name.

    :raises ValueError: for an unknown name, listing the close matches.
    """
    types = _catalog()
    if name not in types:
        hint = did_you_mean(name, types, n=5, cutoff=0.5)
        raise ValueError(f"Unknown object type {name!r}.{hint} Valid types: {', '.join(types)}")
    return types[name]


def type_names() -> list[str]:
    """All type names, in catalogue order."""
    return list(_catalog())


def tool_type_names() -> list[str]:
    """The tool types (the OMG's V_F and the detector's rows), in catalogue order."""
    return [t.name for t in _catalog().values() if t.is_tool]


def pickupable_type_names() -> list[str]:
    return [t.name for t in _catalog().values() if t.pickupable]


@cache
def spawn_settings() -> dict:
    """Probabilities of the small objects' randomised initial states."""
    return _data("catalog.json")["spawn"]


@cache
def room_types() -> tuple[str, ...]:
    return tuple(_data("catalog.json")["room_types"])

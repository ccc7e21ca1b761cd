"""Turn "what the agent sees at a place" into a canonical PDDL problem.

The problem is abstract on purpose: it knows catalogue types and object states, never
positions. Tools are first filtered to the ones that can matter for the manipulation,
then abstracted to the PDDL atoms they produce, and tools with identical atoms are
merged into one PDDL object. Two scenes that show the same relevant types and states
therefore give the same problem text and the same cache key.
"""

from __future__ import annotations

import json
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

from affnav_sb3.hints import did_you_mean

MANIPULATIONS = ("Heat", "Cool", "Wash", "Put", "Store")  # order matters: used as indices
TEMPERATURES = ("Cold", "RoomTemp", "Hot")
TARGET = "target"  # PDDL name of the held object; it is not one of the tools

# Goal of each manipulation, as PDDL atoms about the target (Algorithm 1, line 1).
GOALS: dict[str, tuple[str, ...]] = {
    "Heat": ("hot",),
    "Cool": ("cold",),
    "Wash": ("clean",),
    "Put": ("placed",),
    "Store": ("stored",),
}

# Roles a tool can play in a manipulation; a tool with none of them is dropped.
ROLES: dict[str, tuple[str, ...]] = {
    "Heat": ("microwave", "toaster", "stove", "vessel"),
    "Cool": ("fridge",),
    "Wash": ("basin", "faucet"),
    "Put": ("on-receptacle",),
    "Store": ("container",),
}

# A role is useless without its partner: a burner needs a Pan/Pot on it, a basin a faucet.
PARTNERS: dict[str, str] = {
    "stove": "vessel",
    "vessel": "stove",
    "basin": "faucet",
    "faucet": "basin",
}

# Which aspects of a tool each role needs, so that irrelevant state (a CounterTop's
# toggle, a Microwave's door when it is only a Put surface) does not split the cache.
# "in"/"on": receptacle kind + accepts; "door": open/closed; "switch": on/off.
ROLE_ASPECTS: dict[str, tuple[str, ...]] = {
    "microwave": ("in", "door", "switch"),
    "toaster": ("in", "door", "switch"),
    "stove": ("switch",),
    "vessel": ("in", "door"),
    "fridge": ("in", "door"),
    "basin": ("in", "door"),
    "faucet": ("switch",),
    "on-receptacle": ("on",),
    "container": ("in", "door"),
}


@dataclass(frozen=True)
class TargetFacts:
    """The object the agent holds at the start."""

    type: str  # catalogue type, e.g. "Bread"
    heatable: bool
    coolable: bool
    cleanable: bool
    dirty: bool
    temperature: str  # "Cold" | "RoomTemp" | "Hot"


@dataclass(frozen=True)
class ToolFacts:
    """One visible furniture/appliance/tool instance, abstracted to types and states."""

    type: str  # catalogue type, e.g. "Microwave", "CounterTop", "StoveBurner", "Pan"
    receptacle: str | None  # "on" | "in" | None
    accepts: frozenset[str]  # catalogue types it accepts (on top or inside)
    openable: bool = False
    is_open: bool = False
    toggleable: bool = False
    is_on: bool = False
    # None | "inside_closed_on" (Microwave) | "inside_on" (Toaster)
    # | "vessel_on" (StoveBurner: heats what is in a Pan/Pot standing on it)
    heat_mode: str | None = None
    cools_inside_closed: bool = False  # Fridge
    water_source: bool = False  # Faucet: when on, cleans dirty objects in a basin under it
    is_basin: bool = False  # SinkBasin, BathtubBasin
    is_vessel: bool = False  # Pan, Pot (can hold food and stand on a StoveBurner)
    has_vessel: bool = False  # StoveBurner with a Pan/Pot on it
    on_stove: bool = False  # Pan/Pot standing on a StoveBurner


@dataclass(frozen=True)
class PlanningProblem:
    """A canonical PDDL problem plus the map back to the scene's tools.

    :param key: canonical, hashable and JSON-serialisable cache key.
    :param groups: PDDL object name -> indices in the ``tools`` argument it stands for
        (identical tools are merged, so one name may stand for several instances).
    """

    manipulation: str
    pddl: str
    key: tuple
    groups: dict[str, tuple[int, ...]] = field(compare=False)

    @property
    def cache_id(self) -> str:
        """The key as a stable string (the same in every process, unlike ``hash``)."""
        return json.dumps(self.key, separators=(",", ":"))

    def tools_used(self, steps: Sequence) -> frozenset[int]:
        """Indices of the tools that a plan's steps mention (to exclude them on a re-plan).

        :param steps: ``PlanStep``-like objects with an ``args`` tuple.
        """
        return frozenset(i for s in steps for a in s.args for i in self.groups.get(a, ()))


@cache
def domain_text() -> str:
    """The shipped ``household.pddl`` (package data)."""
    return resources.files(__package__).joinpath("household.pddl").read_text(encoding="utf-8")


def check_manipulation(manipulation: str) -> None:
    """Raise ValueError naming the valid manipulations (and the closest one)."""
    if manipulation in MANIPULATIONS:
        return
    hint = did_you_mean(manipulation, MANIPULATIONS, n=1, cutoff=0.4)
    raise ValueError(
        f"unknown manipulation {manipulation!r}; valid: {', '.join(MANIPULATIONS)}.{hint}"
    )


def _accepts(tool: ToolFacts, target: TargetFacts) -> bool:
    return target.type in tool.accepts


# Role tests, as a table of predicates over (tool, target).
_ROLE_TESTS = {
    "microwave": lambda t, o: t.heat_mode == "inside_closed_on" and _accepts(t, o),
    "toaster": lambda t, o: t.heat_mode == "inside_on" and _accepts(t, o),
    "stove": lambda t, o: t.heat_mode == "vessel_on" and t.has_vessel,
    "vessel": lambda t, o: t.is_vessel and t.on_stove and _accepts(t, o),
    "fridge": lambda t, o: t.cools_inside_closed and _accepts(t, o),
    "basin": lambda t, o: t.is_basin and _accepts(t, o),
    "faucet": lambda t, o: t.water_source,
    "on-receptacle": lambda t, o: t.receptacle == "on" and _accepts(t, o),
    "container": lambda t, o: t.receptacle == "in" and t.openable and _accepts(t, o),
}


def _atoms(tool: ToolFacts, roles: Collection[str]) -> tuple[str, ...]:
    """Unary PDDL atoms (predicate names) that ``tool`` contributes in these roles."""
    aspects = {a for r in roles for a in ROLE_ASPECTS[r]}
    atoms = {r for r in roles if r != "container"}  # "container" is in-receptacle+openable
    if "in" in aspects:
        atoms |= {"in-receptacle", "accepts"}
        if not (tool.toggleable and tool.is_on):  # a running appliance is not loaded
            atoms.add("loadable")
    if "on" in aspects:
        atoms |= {"on-receptacle", "accepts"}
    if "door" in aspects:
        # A receptacle that cannot be opened is always open (see the domain's header).
        if tool.openable:
            atoms |= {"openable", "open" if tool.is_open else "closed"}
        else:
            atoms.add("open")
    if "switch" in aspects:
        if tool.toggleable:
            atoms |= {"toggleable", "on" if tool.is_on else "off"}
            if not tool.openable or not tool.is_open:  # a Microwave runs only when closed
                atoms.add("switchable")
        elif tool.is_on:
            atoms.add("on")
    return tuple(sorted(atoms))


def _pddl_type(tool_type: str) -> str:
    name = "".join(c if c.isalnum() else "-" for c in tool_type.lower())
    return name if name[:1].isalpha() else f"t-{name}"


def _target_atoms(target: TargetFacts) -> list[str]:
    atoms = [f"(holding {TARGET})"]  # the agent starts holding it, so no (handempty)
    atoms += [
        f"({p} {TARGET})" for p in ("heatable", "coolable", "cleanable") if getattr(target, p)
    ]
    atoms.append(f"({'dirty' if target.dirty else 'clean'} {TARGET})")
    temperature = {"Cold": "cold", "RoomTemp": "roomtemp", "Hot": "hot"}[target.temperature]
    atoms.append(f"({temperature} {TARGET})")
    return atoms


def _check_target(manipulation: str, target: TargetFacts) -> None:
    if target.temperature not in TEMPERATURES:
        raise ValueError(f"temperature must be one of {TEMPERATURES}, got {target.temperature!r}")
    # A goal that already holds would make every place a target place.
    done = {
        "Heat": target.temperature == "Hot",
        "Cool": target.temperature == "Cold",
        "Wash": not target.dirty,
    }.get(manipulation, False)
    if done:
        raise ValueError(
            f"{manipulation} {target.type}: the goal already holds in the initial state "
            f"(temperature={target.temperature}, dirty={target.dirty})"
        )


def build_problem(
    manipulation: str,
    target: TargetFacts,
    tools: Sequence[ToolFacts],
    exclude: Collection[int] = (),
    exclude_types: Collection[str] = (),
) -> PlanningProblem:
    """Build the canonical PDDL problem for ``manipulation`` of the held ``target``.

    :param tools: the tools visible at one place, in any order, duplicates allowed.
    :param exclude: indices into ``tools`` to leave out (re-plan after a rejected plan).
    :param exclude_types: catalogue types to leave out, e.g. ``{"Microwave"}``.
    :raises ValueError: unknown manipulation, bad temperature, or a goal that already holds.
    """
    check_manipulation(manipulation)
    _check_target(manipulation, target)
    excluded, excluded_types = set(exclude), set(exclude_types)

    # Roles of each remaining tool in this manipulation.
    roles: dict[int, tuple[str, ...]] = {}
    for i, tool in enumerate(tools):
        if i in excluded or tool.type in excluded_types:
            continue
        mine = tuple(r for r in ROLES[manipulation] if _ROLE_TESTS[r](tool, target))
        if mine:
            roles[i] = mine
    present = {r for rs in roles.values() for r in rs}
    for i, rs in list(roles.items()):
        rs = tuple(r for r in rs if PARTNERS.get(r, r) in present)
        if rs:
            roles[i] = rs
        else:
            del roles[i]

    # Merge tools with the same abstract signature, then name them in sorted order.
    members: dict[tuple, list[int]] = {}
    for i, rs in roles.items():
        sig = (_pddl_type(tools[i].type), rs, _atoms(tools[i], rs))
        members.setdefault(sig, []).append(i)
    signatures = sorted(members)
    names: dict[tuple, str] = {}
    for sig in signatures:
        n = sum(1 for s in names if s[0] == sig[0])
        names[sig] = f"{sig[0]}_{n}"

    init = _target_atoms(target)
    for sig in signatures:
        obj = names[sig]
        for atom in sig[2]:
            init.append(f"(accepts {obj} {TARGET})" if atom == "accepts" else f"({atom} {obj})")
    by_role = {r: [names[s] for s in signatures if r in s[1]] for r in present}
    # Geometry is unknown here: assert every visible pair, the simulator will check.
    init += [f"(over {f} {b})" for f in by_role.get("faucet", []) for b in by_role.get("basin", [])]
    init += [
        f"(vessel-on {v} {b})" for v in by_role.get("vessel", []) for b in by_role.get("stove", [])
    ]

    objects = " ".join(names[s] for s in signatures)
    goal = " ".join(f"({g} {TARGET})" for g in GOALS[manipulation])
    pddl = "\n".join(
        [
            "(define (problem affnav)",
            "  (:domain household)",
            f"  (:objects {TARGET} - item{' ' + objects + ' - tool' if objects else ''})",
            "  (:init",
            *(f"    {a}" for a in init),
            "  )",
            f"  (:goal (and {goal})))",
            "",
        ]
    )
    target_key = (
        target.type,
        target.heatable,
        target.coolable,
        target.cleanable,
        target.dirty,
        target.temperature,
    )
    key = (manipulation, target_key, tuple(signatures))
    groups = {names[s]: tuple(members[s]) for s in signatures}
    return PlanningProblem(manipulation, pddl, key, groups)

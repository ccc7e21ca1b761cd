"""Tests for the PDDL planning layer (problem building, pyperplan planning, cache, limits)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from affnav_sb3.planning import (
    MANIPULATIONS,
    Planner,
    PlanStep,
    TargetFacts,
    ToolFacts,
    build_problem,
    domain_text,
)
from affnav_sb3.planning import planner as planner_module

FOOD = frozenset({"Apple", "Bread", "BreadSliced", "Egg", "Mug", "Potato"})

BREAD = TargetFacts(
    "Bread", heatable=True, coolable=True, cleanable=False, dirty=False, temperature="RoomTemp"
)
APPLE = TargetFacts(
    "Apple", heatable=True, coolable=True, cleanable=True, dirty=False, temperature="RoomTemp"
)
EGG = TargetFacts(
    "Egg", heatable=True, coolable=True, cleanable=True, dirty=False, temperature="RoomTemp"
)
DIRTY_MUG = TargetFacts(
    "Mug", heatable=True, coolable=True, cleanable=True, dirty=True, temperature="RoomTemp"
)

TOASTER = ToolFacts(
    "Toaster", "in", frozenset({"Bread", "BreadSliced"}), toggleable=True, heat_mode="inside_on"
)
MICROWAVE = ToolFacts(
    "Microwave", "in", FOOD, openable=True, toggleable=True, heat_mode="inside_closed_on"
)
BURNER = ToolFacts(
    "StoveBurner", "on", frozenset({"Pan", "Pot", "Kettle"}), toggleable=True, heat_mode="vessel_on"
)
BURNER_WITH_PAN = ToolFacts(
    "StoveBurner",
    "on",
    frozenset({"Pan", "Pot", "Kettle"}),
    toggleable=True,
    heat_mode="vessel_on",
    has_vessel=True,
)
PAN = ToolFacts("Pan", "in", frozenset({"Apple", "Egg", "Potato"}), is_vessel=True, on_stove=True)
FRIDGE = ToolFacts("Fridge", "in", FOOD, openable=True, cools_inside_closed=True)
SINK = ToolFacts("SinkBasin", "in", frozenset({"Apple", "Mug", "Cup"}), is_basin=True)
FAUCET = ToolFacts("Faucet", None, frozenset(), toggleable=True, water_source=True)
COUNTER = ToolFacts("CounterTop", "on", FOOD)
CABINET = ToolFacts("Cabinet", "in", frozenset({"Mug", "Bowl", "Plate"}), openable=True)
SAFE = ToolFacts("Safe", "in", frozenset({"CD", "CellPhone", "Watch"}), openable=True)
SOFA = ToolFacts("Sofa", "on", frozenset({"Pillow", "Book"}))
TABLES = [COUNTER, ToolFacts("DiningTable", "on", FOOD), ToolFacts("SideTable", "on", FOOD)]


def actions(result) -> list[tuple[str, ...]]:
    assert result.steps is not None, result.reason
    return [(s.action, *s.args) for s in result.steps]


def plan(manipulation, target, tools, planner=None):
    problem = build_problem(manipulation, target, tools)
    return problem, (planner or Planner()).plan(problem)


def test_heat_bread_with_toaster():
    _, result = plan("Heat", BREAD, [TOASTER, COUNTER])
    steps = actions(result)
    assert ("put-in", "target", "toaster_0") in steps
    assert ("toggle-on", "toaster_0") in steps
    assert steps.index(("put-in", "target", "toaster_0")) < steps.index(("toggle-on", "toaster_0"))
    assert steps[-1] == ("heat-toaster", "target", "toaster_0")


def test_heat_bread_with_closed_microwave_only():
    problem, result = plan("Heat", BREAD, [MICROWAVE])
    assert actions(result) == [
        ("open", "microwave_0"),
        ("put-in", "target", "microwave_0"),
        ("close", "microwave_0"),
        ("toggle-on", "microwave_0"),
        ("heat-microwave", "target", "microwave_0"),
    ]
    assert problem.groups == {"microwave_0": (0,)}


def test_running_toaster_is_switched_off_before_loading():
    on = ToolFacts(
        "Toaster", "in", TOASTER.accepts, toggleable=True, is_on=True, heat_mode="inside_on"
    )
    steps = actions(plan("Heat", BREAD, [on])[1])
    assert steps[:3] == [
        ("toggle-off", "toaster_0"),
        ("put-in", "target", "toaster_0"),
        ("toggle-on", "toaster_0"),
    ]


def test_stove_without_vessel_gives_no_plan():
    # The paper's Fig. 6 failure: a stove alone does not afford "heat bread".
    _, result = plan("Heat", BREAD, [BURNER, COUNTER])
    assert result.steps is None and result.reason.startswith("no plan")


def test_stove_with_pan_heats_through_the_pan():
    problem, result = plan("Heat", EGG, [COUNTER, BURNER_WITH_PAN, PAN])
    steps = actions(result)
    assert ("put-in", "target", "pan_0") in steps
    assert ("toggle-on", "stoveburner_0") in steps
    assert steps[-1] == ("heat-stove", "target", "pan_0", "stoveburner_0")
    assert problem.groups == {"pan_0": (2,), "stoveburner_0": (1,)}
    assert "(vessel-on pan_0 stoveburner_0)" in problem.pddl


def test_unheatable_target_is_unreachable_for_pyperplan():
    cloth = TargetFacts("Cloth", False, False, True, False, "RoomTemp")
    microwave = ToolFacts(
        "Microwave",
        "in",
        frozenset({"Cloth"}),
        openable=True,
        toggleable=True,
        heat_mode="inside_closed_on",
    )
    _, result = plan("Heat", cloth, [microwave])
    assert result.steps is None and result.reason == "no plan: goal unreachable"


def test_cool_apple_in_closed_fridge():
    steps = actions(plan("Cool", APPLE, [FRIDGE, COUNTER])[1])
    assert steps == [
        ("open", "fridge_0"),
        ("put-in", "target", "fridge_0"),
        ("close", "fridge_0"),
        ("cool-fridge", "target", "fridge_0"),
    ]


def test_wash_mug_turns_the_faucet_on():
    problem, result = plan("Wash", DIRTY_MUG, [SINK, FAUCET, COUNTER])
    steps = actions(result)
    assert ("put-in", "target", "sinkbasin_0") in steps
    assert ("toggle-on", "faucet_0") in steps
    assert steps[-1] == ("clean-faucet", "target", "faucet_0", "sinkbasin_0")
    assert "(over faucet_0 sinkbasin_0)" in problem.pddl


def test_wash_needs_both_basin_and_faucet():
    assert plan("Wash", DIRTY_MUG, [SINK])[1].steps is None
    assert plan("Wash", DIRTY_MUG, [FAUCET])[1].steps is None


def test_put_apple_on_countertop():
    steps = actions(plan("Put", APPLE, [SOFA, COUNTER, FRIDGE])[1])
    assert steps == [
        ("put-on", "target", "countertop_0"),
        ("mark-placed", "target", "countertop_0"),
    ]


def test_store_mug_in_closed_cabinet():
    steps = actions(plan("Store", DIRTY_MUG, [COUNTER, CABINET])[1])
    assert steps == [
        ("open", "cabinet_0"),
        ("put-in", "target", "cabinet_0"),
        ("close", "cabinet_0"),
        ("mark-stored", "target", "cabinet_0"),
    ]


def test_store_prefers_the_open_cabinet():
    open_cabinet = ToolFacts("Cabinet", "in", CABINET.accepts, openable=True, is_open=True)
    problem, result = plan("Store", DIRTY_MUG, [CABINET, open_cabinet])
    steps = actions(result)
    used = next(a for _, *args in steps for a in args if a.startswith("cabinet"))
    assert problem.groups[used] == (1,)
    assert ("open", used) not in steps and steps[-2] == ("close", used)


def test_store_in_safe_that_does_not_accept_the_target():
    _, result = plan("Store", APPLE, [SAFE, COUNTER])
    assert result.steps is None


def test_canonical_key_ignores_order_duplicates_and_irrelevant_tools():
    a = build_problem("Heat", BREAD, [MICROWAVE, COUNTER, TOASTER])
    wider = ToolFacts(
        "Microwave",
        "in",
        FOOD | {"Plate", "Cup"},
        openable=True,
        toggleable=True,
        heat_mode="inside_closed_on",
    )
    b = build_problem("Heat", BREAD, [SOFA, TOASTER, wider, TOASTER, MICROWAVE])
    assert a.key == b.key and a.pddl == b.pddl and a.cache_id == b.cache_id
    assert b.groups == {"microwave_0": (2, 4), "toaster_0": (1, 3)}
    planner = Planner()
    first, second = planner.plan(a), planner.plan(b)
    assert not first.cached and second.cached and first.steps == second.steps
    stats = planner.stats()
    assert stats["calls"] == 2 and stats["cache_hits"] == 1 and stats["cache_size"] == 1


def test_distinct_states_are_distinct_objects_and_keys():
    open_mw = ToolFacts(
        "Microwave",
        "in",
        FOOD,
        openable=True,
        is_open=True,
        toggleable=True,
        heat_mode="inside_closed_on",
    )
    problem = build_problem("Heat", BREAD, [MICROWAVE, open_mw])
    assert set(problem.groups) == {"microwave_0", "microwave_1"}
    assert problem.key != build_problem("Heat", BREAD, [MICROWAVE]).key


def test_replan_with_exclusions():
    planner = Planner()
    tools = [MICROWAVE, TOASTER]
    first = build_problem("Heat", BREAD, tools)
    used = first.tools_used(planner.plan(first).steps)
    assert used == {1}  # the toaster: the shorter plan
    second = build_problem("Heat", BREAD, tools, exclude=used)
    assert "microwave_0" in {a for s in planner.plan(second).steps for a in s.args}
    by_type = build_problem("Heat", BREAD, tools, exclude_types={"Toaster", "Microwave"})
    assert planner.plan(by_type).steps is None


def test_failures_are_counted_by_reason():
    planner = Planner()
    for _ in range(2):
        plan("Store", APPLE, [SAFE], planner)
    assert planner.stats()["failures"] == {"no plan: no relevant tool visible": 2}


def test_timeout_is_reported_counted_and_not_cached(monkeypatch):
    class SlowHeuristic:
        def __init__(self, task):
            pass

        def __call__(self, node):
            time.sleep(0.02)
            return 1

    monkeypatch.setitem(planner_module.HEURISTICS, "slow", SlowHeuristic)
    planner = Planner(time_limit=0.05, heuristic="slow")
    problem = build_problem("Heat", BREAD, [MICROWAVE])
    for _ in range(2):
        result = planner.plan(problem)
        assert result.steps is None and result.reason == "timeout after 0.05s"
        assert not result.cached and result.seconds < 1.0
    stats = planner.stats()
    assert stats["timeouts"] == 2 and stats["cache_size"] == 0
    assert stats["failures"] == {"timeout after 0.05s": 2}


@pytest.mark.parametrize("search", sorted(planner_module.SEARCHES))
@pytest.mark.parametrize("heuristic", sorted(planner_module.HEURISTICS))
def test_each_search_and_heuristic_is_the_one_that_plans(monkeypatch, search, heuristic):
    # Spies on the named search and heuristic: the planner must call exactly those.
    called, real_search = [], planner_module.SEARCHES[search]

    def spy_search(task, h):
        called.append(search)
        return real_search(task, h)

    monkeypatch.setitem(planner_module.SEARCHES, search, spy_search)

    class SpyHeuristic(planner_module.HEURISTICS[heuristic]):
        def __call__(self, node):
            called.append(heuristic)
            return super().__call__(node)

    monkeypatch.setitem(planner_module.HEURISTICS, heuristic, SpyHeuristic)
    _, result = plan("Heat", BREAD, [MICROWAVE], Planner(search=search, heuristic=heuristic))
    assert called[0] == search and set(called[1:]) == {heuristic}
    # Every combination finds the microwave's five steps: the only plan of this problem.
    assert [s.action for s in result.steps] == [
        "open", "put-in", "close", "toggle-on", "heat-microwave"
    ]  # fmt: skip


def test_no_time_limit_lets_a_slow_search_finish(monkeypatch):
    class SlowHeuristic(planner_module.HEURISTICS["hadd"]):
        def __call__(self, node):
            time.sleep(0.01)
            return super().__call__(node)

    monkeypatch.setitem(planner_module.HEURISTICS, "slow", SlowHeuristic)
    problem = build_problem("Heat", BREAD, [MICROWAVE])
    assert Planner(time_limit=0.005, heuristic="slow").plan(problem).reason.startswith("timeout")
    assert Planner(time_limit=None, heuristic="slow").plan(problem).reason == "ok"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"search": "bfs"}, "unknown search 'bfs'; valid: astar, gbfs"),
        ({"heuristic": "lmcut"}, "unknown heuristic 'lmcut'; valid: blind, hadd, hff"),
    ],
)
def test_unknown_search_or_heuristic_names_the_valid_ones(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        Planner(**kwargs)


def test_unknown_manipulation_names_the_valid_ones():
    with pytest.raises(ValueError) as err:
        build_problem("Heta", BREAD, [MICROWAVE])
    message = str(err.value)
    assert all(m in message for m in MANIPULATIONS) and "'Heat'" in message


def test_goal_already_holding_is_an_error():
    hot = TargetFacts("Bread", True, True, False, False, "Hot")
    with pytest.raises(ValueError, match="already holds"):
        build_problem("Heat", hot, [MICROWAVE])
    with pytest.raises(ValueError, match="already holds"):
        build_problem("Wash", APPLE, [SINK, FAUCET])


def test_cache_save_load_round_trip(tmp_path: Path):
    planner = Planner()
    problem = build_problem("Cool", APPLE, [FRIDGE])
    steps = planner.plan(problem).steps
    plan("Store", APPLE, [SAFE], planner)
    path = tmp_path / "sub" / "plans.json"
    planner.save(path)
    assert json.loads(path.read_text())["version"] == 1
    assert not [p for p in path.parent.iterdir() if p.name != "plans.json"]  # no temp left

    fresh = Planner()
    assert fresh.load(path) == 2
    again = fresh.plan(problem)
    assert again.cached and again.steps == steps
    assert all(isinstance(s, PlanStep) for s in again.steps)

    other = Planner(search="gbfs")
    with pytest.warns(UserWarning, match="another domain"):
        assert other.load(path) == 0


def test_plan_is_the_same_in_every_process():
    # pyperplan grounds through sets, so without sorting, ties (three equivalent tables)
    # would be broken differently under each PYTHONHASHSEED.
    script = (
        "from tests.test_planning import *\n"
        "for p in (build_problem('Put', APPLE, TABLES),\n"
        "          build_problem('Heat', EGG, [MICROWAVE, BURNER_WITH_PAN, PAN, COUNTER])):\n"
        "    print([str(s) for s in Planner().plan(p).steps])\n"
    )
    root = Path(__file__).resolve().parents[1]
    outputs = set()
    for seed in ("1", "2", "3", "4"):
        env = {**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(root)}
        out = subprocess.run(
            [sys.executable, "-c", script],
            env=env,
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        )
        outputs.add(out.stdout)
    assert len(outputs) == 1, outputs


def test_domain_read_as_a_package_resource_defines_every_action():
    text = domain_text()
    for action in (
        "pickup",
        "put-in",
        "put-on",
        "open",
        "close",
        "toggle-on",
        "toggle-off",
        "heat-microwave",
        "heat-toaster",
        "heat-stove",
        "cool-fridge",
        "clean-faucet",
        "mark-placed",
        "mark-stored",
    ):
        assert f"(:action {action}\n" in text

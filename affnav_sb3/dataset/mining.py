"""Algorithm 1 of the paper, per scene: plan from what each place sees, execute, keep successes.

For every reachable position p: find O(p); for each affordance, build a PDDL problem from the
visible tools and the held target, plan with pyperplan, ground the plan on concrete instances and
execute it step by step in a fresh copy of the scene with the simulator's own interaction checks.
p is a target place when some plan reaches the goal state.

Two caches keep this affordable. Plans are cached by the planner on a canonical key (the
affordance plus the relevant visible types and states). Executions are cached on the grounded
plan (the instances it touches; their states are the scene's initial ones, since every execution
starts from the same snapshot). Reach is part of O(p), so a grounded plan succeeds or fails
alike from every place that sees its instances.
"""

from __future__ import annotations

import itertools
from collections import Counter, defaultdict
from dataclasses import dataclass, field

from affnav_sb3.dataset.affordances import Affordance, candidate_affordances, goal_reached
from affnav_sb3.planning import Planner, PlanStep, ToolFacts, build_problem
from affnav_sb3.world import interactions as act
from affnav_sb3.world.grid import NavGrid
from affnav_sb3.world.scene import Scene

MAX_GROUNDINGS = 3  # instance choices tried per plan, nearest first
MAX_REPLANS = 2  # alternative plans asked for after the simulator rejected one
_CHECK_STEP = {
    "heat-microwave": "Heat",
    "heat-toaster": "Heat",
    "heat-stove": "Heat",
    "cool-fridge": "Cool",
    "clean-faucet": "Wash",
    "mark-placed": "Put",
    "mark-stored": "Store",
}
_INTERACTION = {
    "pickup": "pickup",
    "pickup-from-top": "pickup",
    "put-in": "put",
    "put-on": "put",
    "open": "open",
    "close": "close",
    "toggle-on": "toggle_on",
    "toggle-off": "toggle_off",
}


@dataclass
class MiningStats:
    planner_calls: int = 0
    planner_failures: Counter = field(default_factory=Counter)
    executions: int = 0
    execution_cache_hits: int = 0
    rejected_plans: int = 0  # accepted by the planner, rejected by the simulator
    rejection_reasons: Counter = field(default_factory=Counter)
    accepted_plans: int = 0

    def to_json(self) -> dict:
        return {
            "planner_calls": self.planner_calls,
            "planner_failures": dict(sorted(self.planner_failures.items())),
            "executions": self.executions,
            "execution_cache_hits": self.execution_cache_hits,
            "accepted_plans": self.accepted_plans,
            "rejected_plans": self.rejected_plans,
            "rejection_reasons": dict(self.rejection_reasons.most_common()),
        }


def tool_facts(scene: Scene, obj_id: int) -> ToolFacts:
    """What the planner may know about one visible tool instance."""
    obj = scene.objects[obj_id]
    k = obj.kind
    kids = [scene.objects[c] for c in scene.children(obj_id)]
    parent = scene.objects[obj.parent] if obj.parent is not None else None
    return ToolFacts(
        type=obj.type,
        receptacle=k.receptacle,
        accepts=k.accepts,
        openable=k.openable,
        is_open=obj.state.is_open,
        toggleable=k.toggleable,
        is_on=obj.state.is_on,
        heat_mode=k.heat_mode,
        cools_inside_closed=k.cold_source,
        water_source=k.water_source,
        is_basin=k.basin,
        is_vessel=k.vessel,
        has_vessel=any(c.kind.vessel for c in kids),
        on_stove=k.vessel and parent is not None and parent.kind.heat_mode == "vessel_on",
    )


class SceneMiner:
    """Mines one scene. The planner (and its cache) may be shared across scenes.

    :param affordances: affordances to mine (default: every candidate for the room type).
    """

    def __init__(self, scene: Scene, planner: Planner, affordances=None):
        self.scene = scene
        self.grid = NavGrid(scene.floorplan)
        self.planner = planner
        self.affordances = list(affordances or candidate_affordances(scene.floorplan.room_type))
        self.stats = MiningStats()
        self._initial = scene.snapshot()
        self._exec_cache: dict[tuple, tuple[bool, str, tuple[str, ...]]] = {}
        self.visible: list[frozenset[int]] = []

    def mine(self) -> dict[Affordance, list[int]]:
        scene = self.scene
        self.visible = [
            scene.visible_objects(float(x), float(z), static=True) for x, z in self.grid.positions
        ]
        targets: dict[Affordance, list[int]] = defaultdict(list)
        self.successful_tools: dict[Affordance, set[str]] = defaultdict(set)
        for k, seen in enumerate(self.visible):
            tools = sorted(i for i in seen if scene.objects[i].kind.is_tool)
            facts = [tool_facts(scene, i) for i in tools]
            here = tuple(float(v) for v in self.grid.positions[k])
            for aff in self.affordances:
                ok, used = self._afford(aff, tools, facts, here)
                if ok:
                    targets[aff].append(k)
                    self.successful_tools[aff] |= used
        return dict(targets)

    def _afford(self, aff: Affordance, tools, facts, here) -> tuple[bool, set[str]]:
        exclude: set[int] = set()
        for _ in range(MAX_REPLANS + 1):
            problem = build_problem(aff.manipulation, aff.start_facts(), facts, exclude=exclude)
            self.stats.planner_calls += 1
            result = self.planner.plan(problem)
            if result.steps is None:
                self.stats.planner_failures[result.reason] += 1
                return False, set()
            self.stats.accepted_plans += 1
            names = sorted({a for s in result.steps for a in s.args if a in problem.groups})
            # Nearest instances first: the natural choice of an agent standing at ``here``.
            options = [
                sorted(
                    (tools[i] for i in problem.groups[n]),
                    key=lambda o: self.scene.distance_to(o, *here),
                )
                for n in names
            ]
            reason = ""
            for combo in itertools.islice(itertools.product(*options), MAX_GROUNDINGS):
                if len(set(combo)) < len(combo):
                    continue
                ok, reason, used = self.execute(aff, result.steps, dict(zip(names, combo)), here)
                if ok:
                    return True, set(used)
            self.stats.rejected_plans += 1
            self.stats.rejection_reasons[reason] += 1
            exclude |= problem.tools_used(result.steps)
        return False, set()

    def execute(
        self,
        aff: Affordance,
        steps: tuple[PlanStep, ...],
        grounding: dict[str, int],
        here: tuple[float, float],
    ) -> tuple[bool, str, tuple[str, ...]]:
        """Run a grounded plan from the initial snapshot; returns (success, reason, tool types)."""
        key = (aff, tuple(steps), tuple(sorted(grounding.items())))
        if key in self._exec_cache:
            self.stats.execution_cache_hits += 1
            return self._exec_cache[key]
        self.stats.executions += 1
        scene = self.scene
        scene.restore(self._initial)
        facts = aff.start_facts()
        target = act.give(scene, aff.target, temperature=facts.temperature, dirty=facts.dirty)
        outcome = (True, "", tuple(sorted({scene.objects[i].type for i in grounding.values()})))
        for step in steps:
            ids = [grounding.get(a) for a in step.args]
            if step.action in _CHECK_STEP:
                manip = _CHECK_STEP[step.action]
                if not goal_reached(scene, target, manip):
                    tool = scene.objects[ids[1]].type if len(ids) > 1 else "tool"
                    outcome = (
                        False,
                        f"{tool} did not make {aff.target} reach the {manip} goal",
                        (),
                    )
                    break
                continue
            obj = target if step.action.startswith("pickup") else ids[-1]
            res = act.ACTIONS[_INTERACTION[step.action]](scene, obj, here)
            if not res:
                outcome = (False, res.reason, ())
                break
        if outcome[0] and not goal_reached(scene, target, aff.manipulation):
            outcome = (False, "goal state not reached", ())
        scene.restore(self._initial)
        self._exec_cache[key] = outcome
        return outcome

    def probe_interactions(self, targets: list[str]) -> dict[str, list[str]]:
        """The OMG's target-tool relation: tool types that really accept each target type.

        Each tool type is probed once: the agent stands where it sees the instance best, opens
        it if needed, and puts the target on or in it.
        """
        scene = self.scene
        where: dict[str, tuple[int, tuple[float, float]]] = {}
        for k, seen in enumerate(self.visible):
            for i in sorted(seen):
                o = scene.objects[i]
                if o.kind.is_tool and o.kind.receptacle and o.type not in where:
                    where[o.type] = (i, tuple(float(v) for v in self.grid.positions[k]))
        relation: dict[str, list[str]] = {}
        for t in targets:
            ok = []
            for tool_type, (i, here) in sorted(where.items()):
                scene.restore(self._initial)
                act.give(scene, t)
                if scene.objects[i].kind.openable and not scene.objects[i].state.is_open:
                    act.open_object(scene, i, here)
                if act.put(scene, i, here):
                    ok.append(tool_type)
            relation[t] = ok
        scene.restore(self._initial)
        return relation

"""PDDL planning layer: visible tools -> canonical problem -> pyperplan plan.

Pure: no pybullet and no scenes. The simulator executes the plans and may reject them.
"""

from affnav_sb3.planning.planner import Planner, PlanResult, PlanStep
from affnav_sb3.planning.problem import (
    GOALS,
    MANIPULATIONS,
    TARGET,
    PlanningProblem,
    TargetFacts,
    ToolFacts,
    build_problem,
    domain_text,
)

__all__ = [
    "GOALS",
    "MANIPULATIONS",
    "TARGET",
    "PlanResult",
    "PlanStep",
    "Planner",
    "PlanningProblem",
    "TargetFacts",
    "ToolFacts",
    "build_problem",
    "domain_text",
]

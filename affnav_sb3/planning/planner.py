"""Plan with pyperplan (parse -> ground -> heuristic search) behind a cache and a time limit.

Determinism: pyperplan grounds through Python sets, so its operator order (and with it
the search's tie-breaking) changes with ``PYTHONHASHSEED``. We sort the grounded
operators by name and use hAdd, whose values do not depend on iteration order (hFF's
relaxed plan does), so the same problem gives the same plan in every process.

Time limit: pyperplan has no limit of its own. We wrap the heuristic, which the search
calls for every generated node, so that it raises once the deadline has passed. Unlike
``SIGALRM`` this works in any thread and in worker processes, on every OS, and leaves the
caller's signal handlers alone. Parsing and grounding are not interrupted (they are
polynomial and take milliseconds on these canonical problems); the deadline is checked
after each.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from collections import Counter
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from pyperplan.grounding import ground
from pyperplan.heuristics.blind import BlindHeuristic
from pyperplan.heuristics.relaxation import hAddHeuristic, hFFHeuristic
from pyperplan.pddl.parser import Parser
from pyperplan.search import astar_search, greedy_best_first_search

from affnav_sb3.atomic import write_atomic
from affnav_sb3.planning.problem import PlanningProblem, domain_text

CACHE_VERSION = 1
NO_TOOLS = "no plan: no relevant tool visible"
UNREACHABLE = "no plan: goal unreachable"

SEARCHES = {"astar": astar_search, "gbfs": greedy_best_first_search}
HEURISTICS = {"hadd": hAddHeuristic, "hff": hFFHeuristic, "blind": BlindHeuristic}


@dataclass(frozen=True)
class PlanStep:
    """One grounded action; ``action`` and the order of ``args`` are as in household.pddl."""

    action: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return f"({' '.join((self.action, *self.args))})"


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one ``Planner.plan`` call.

    :param steps: the plan, or None when there is none (see ``reason``).
    :param seconds: wall time of this call (a cache lookup when ``cached``).
    """

    steps: tuple[PlanStep, ...] | None
    reason: str
    seconds: float
    cached: bool

    @property
    def ok(self) -> bool:
        return self.steps is not None


class _Timeout(Exception):
    pass


class _Deadline:
    """Wraps a pyperplan heuristic and raises ``_Timeout`` once the deadline has passed."""

    def __init__(self, heuristic, deadline: float):
        self.heuristic, self.deadline = heuristic, deadline

    def __call__(self, node):
        if time.perf_counter() > self.deadline:
            raise _Timeout
        return self.heuristic(node)


@cache
def _domain():
    """The parsed domain, shared by every problem (grounding never mutates it)."""
    parser = Parser(None)
    parser.domInput = domain_text()
    return parser.parse_domain(read_from_file=False)


def _parse_problem(text: str):
    parser = Parser(None)
    parser.probInput = text
    return parser.parse_problem(_domain(), read_from_file=False)


def _step(op_name: str) -> PlanStep:
    # pyperplan names grounded operators "(action arg1 arg2)"
    action, *args = op_name.strip("()").split()
    return PlanStep(action, tuple(args))


class Planner:
    """Plans ``PlanningProblem``s with pyperplan, caching by ``problem.key``.

    :param time_limit: seconds per uncached plan; None for no limit.
    :param search: "astar" (default; short plans) or "gbfs".
    :param heuristic: "hadd" (default; deterministic), "hff" or "blind".
    """

    def __init__(
        self, time_limit: float | None = 2.0, search: str = "astar", heuristic: str = "hadd"
    ):
        for what, name, valid in (
            ("search", search, SEARCHES),
            ("heuristic", heuristic, HEURISTICS),
        ):
            if name not in valid:
                raise ValueError(f"unknown {what} {name!r}; valid: {', '.join(sorted(valid))}")
        self.time_limit, self.search, self.heuristic = time_limit, search, heuristic
        self._cache: dict[str, tuple[tuple[PlanStep, ...] | None, str]] = {}
        self._calls = self._hits = self._timeouts = 0
        self._uncached_seconds = 0.0
        self._failures: Counter[str] = Counter()

    def plan(self, problem: PlanningProblem) -> PlanResult:
        """Plan ``problem``, or return the cached outcome of an equal problem.

        Timeouts are not cached (a later call, or a larger limit, may succeed).
        """
        start = time.perf_counter()
        self._calls += 1
        hit = self._cache.get(problem.cache_id)
        if hit is not None:
            self._hits += 1
            steps, reason = hit
            cached = True
        else:
            steps, reason = self._solve(problem, start)
            if not reason.startswith("timeout"):
                self._cache[problem.cache_id] = (steps, reason)
            self._uncached_seconds += time.perf_counter() - start
            cached = False
        if steps is None:
            self._failures[reason] += 1
        return PlanResult(steps, reason, time.perf_counter() - start, cached)

    def _solve(self, problem: PlanningProblem, start: float):
        if not problem.groups:  # nothing to act on: skip pyperplan altogether
            return None, NO_TOOLS
        deadline = start + self.time_limit if self.time_limit is not None else float("inf")
        try:
            task = ground(_parse_problem(problem.pddl))
            # Sorted operators make the search's tie-breaking independent of PYTHONHASHSEED.
            task.operators = sorted(task.operators, key=lambda op: op.name)
            if time.perf_counter() > deadline:
                raise _Timeout
            heuristic = _Deadline(HEURISTICS[self.heuristic](task), deadline)
            solution = SEARCHES[self.search](task, heuristic)
        except _Timeout:
            self._timeouts += 1
            return None, f"timeout after {self.time_limit}s"
        if solution is None:
            return None, UNREACHABLE
        return tuple(_step(op.name) for op in solution), "ok"

    def stats(self) -> dict:
        """Counters since construction (``failures`` counts cached calls too)."""
        return {
            "calls": self._calls,
            "cache_hits": self._hits,
            "hit_rate": self._hits / self._calls if self._calls else 0.0,
            "uncached_calls": self._calls - self._hits,
            "uncached_seconds": self._uncached_seconds,
            "timeouts": self._timeouts,
            "failures": dict(self._failures),
            "cache_size": len(self._cache),
        }

    def clear_cache(self) -> None:
        self._cache.clear()

    def _fingerprint(self) -> str:
        # Plans depend on the domain and on the search setup; a cache from another is stale.
        text = f"{domain_text()}\n{self.search}\n{self.heuristic}"
        return hashlib.sha256(text.encode()).hexdigest()

    def save(self, path: str | os.PathLike) -> None:
        """Write the cache as JSON, atomically (:mod:`affnav_sb3.atomic`)."""
        entries = {
            k: {"steps": None if s is None else [[p.action, *p.args] for p in s], "reason": r}
            for k, (s, r) in sorted(self._cache.items())
        }
        doc = {"version": CACHE_VERSION, "fingerprint": self._fingerprint(), "entries": entries}
        write_atomic(path, json.dumps(doc, separators=(",", ":")))

    def load(self, path: str | os.PathLike) -> int:
        """Merge a cache saved by ``save``; return how many entries were loaded.

        A cache written for another domain or search setup is ignored with a warning.
        """
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        if doc.get("version") != CACHE_VERSION or doc.get("fingerprint") != self._fingerprint():
            warnings.warn(f"{path}: plan cache is for another domain/search; ignored", stacklevel=2)
            return 0
        for k, e in doc["entries"].items():
            steps = (
                None if e["steps"] is None else tuple(PlanStep(a, tuple(r)) for a, *r in e["steps"])
            )
            self._cache[k] = (steps, e["reason"])
        return len(doc["entries"])

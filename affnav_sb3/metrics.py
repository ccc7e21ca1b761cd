"""Success rate and SPL (paper §2.2) and the paper's result tables.

Everything here is a pure function over episode records, so evaluation, experiments and notebooks
share one definition. Path lengths count actions, and ``shortest_path_length`` (L_i) counts the
final ``Done`` exactly as ``path_length`` (P_i) does: an agent that starts at a target place and
calls ``Done`` at once has P_i = L_i = 1.

Summary layout (all rates are fractions in [0, 1]; tables print percentages)::

    {"all": G, "l_ge_5": G, "manipulations": {"Heat": G, ..., "Store": G}, "average": G}
    G = {"n": int, "sr": float | None, "sr_se": float | None, "spl": float | None,
         "spl_se": float | None}

An empty group has ``n == 0`` and ``None`` for every statistic (JSON-friendly, unlike NaN). The
standard error is the sample standard deviation (ddof=1) over sqrt(n), and 0 when n == 1.
``"average"`` is the unweighted mean of the non-empty manipulation groups, which is how the paper's
Table 2 "Average" column is computed (it equals Table 1 "ALL" there because its test set is
balanced across manipulations).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from affnav_sb3.planning.problem import MANIPULATIONS

__all__ = [
    "L_MIN",
    "MANIPULATIONS",
    "PAPER_TABLES",
    "EpisodeRecord",
    "format_tables",
    "paper_summary",
    "spl",
    "summarize",
]

L_MIN = 5  # the paper's "L >= 5" subset: episodes that need at least 5 actions


@dataclass(frozen=True)
class EpisodeRecord:
    """The outcome of one evaluation episode."""

    success: bool
    path_length: int  # P_i: actions taken, including the final Done
    shortest_path_length: int  # L_i: fewest actions to any target place, including Done
    manipulation: str
    affordance: str  # e.g. "heat bread"
    scene: str
    episode_id: int


Record = EpisodeRecord | Mapping[str, Any]
Group = dict[str, Any]  # {"n", "sr", "sr_se", "spl", "spl_se"}, see the module docstring

EMPTY_GROUP: Group = {"n": 0, "sr": None, "sr_se": None, "spl": None, "spl_se": None}


def spl(success: bool, path_length: int, shortest_path_length: int) -> float:
    """Success weighted by path length of one episode: S · L / max(P, L).

    :param success: whether the agent called Done at a target place.
    :param path_length: P, the actions the agent took.
    :param shortest_path_length: L, the fewest actions that reach a target place, counted the same
        way as P.
    :raises ValueError: on negative lengths, or a success shorter than the shortest path (P < L),
        which means that P and L were counted differently (usually the final Done).
    """
    if path_length < 0 or shortest_path_length < 0:
        raise ValueError(f"negative path length: P={path_length}, L={shortest_path_length}")
    if not success:
        return 0.0
    if path_length < shortest_path_length:
        raise ValueError(
            f"successful episode with P={path_length} < L={shortest_path_length}: P and L must "
            "count the final Done the same way"
        )
    if path_length == 0:
        return 1.0  # nothing was needed and nothing was taken
    return shortest_path_length / max(path_length, shortest_path_length)


@dataclass(frozen=True)
class _Row:
    manipulation: str
    success: float
    spl: float
    shortest_path_length: int


def summarize(records: Iterable[Record]) -> dict[str, Any]:
    """SR and SPL over all episodes, over L >= 5 and per manipulation (layout in the module doc).

    :param records: :class:`EpisodeRecord` objects or mappings with the same keys (extra keys are
        ignored; ``affordance``, ``scene`` and ``episode_id`` are not needed).
    :raises ValueError: if a record names a manipulation outside :data:`MANIPULATIONS`.
    """
    rows = [_row(r) for r in records]
    per = {m: _group([r for r in rows if r.manipulation == m]) for m in MANIPULATIONS}
    return {
        "all": _group(rows),
        "l_ge_5": _group([r for r in rows if r.shortest_path_length >= L_MIN]),
        "manipulations": per,
        "average": _macro([g for g in per.values() if g["n"]]),
    }


def _row(record: Record) -> _Row:
    d = asdict(record) if isinstance(record, EpisodeRecord) else record
    name = str(d["manipulation"]).capitalize()  # "heat" and "Heat" are the same manipulation
    if name not in MANIPULATIONS:
        raise ValueError(f"unknown manipulation {d['manipulation']!r}; expected {MANIPULATIONS}")
    s, p, length = bool(d["success"]), int(d["path_length"]), int(d["shortest_path_length"])
    return _Row(name, float(s), spl(s, p, length), length)


def _mean_se(xs: list[float]) -> tuple[float, float]:
    n = len(xs)
    mean = math.fsum(xs) / n
    if n <= 1:
        return mean, 0.0
    var = math.fsum((x - mean) ** 2 for x in xs) / (n - 1)
    return mean, math.sqrt(var / n)


def _group(rows: list[_Row]) -> Group:
    if not rows:
        return dict(EMPTY_GROUP)
    sr, sr_se = _mean_se([r.success for r in rows])
    mean_spl, spl_se = _mean_se([r.spl for r in rows])
    return {"n": len(rows), "sr": sr, "sr_se": sr_se, "spl": mean_spl, "spl_se": spl_se}


def _macro(groups: list[Group]) -> Group:
    """Unweighted mean of the groups' means; its s.e. treats the groups as independent."""
    if not groups:
        return dict(EMPTY_GROUP)
    k = len(groups)
    out: Group = {"n": sum(g["n"] for g in groups)}
    for key in ("sr", "spl"):
        out[key] = math.fsum(g[key] for g in groups) / k
        out[f"{key}_se"] = math.sqrt(math.fsum(g[f"{key}_se"] ** 2 for g in groups)) / k
    return out


# The paper's numbers in percent, transcribed as printed, as (SR, SPL) pairs. Citations in the
# paper: BASELINE [41], OBJNAVIGATION [32], INTEXP [29]. One printed inconsistency is kept as is:
# RANDOM's Table 2 SPLs average to 1.97, not the 1.9 shown under "Average" and in Table 1.
PAPER_TABLES: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "table1": {  # Performance comparisons; "l_ge_5" is the paper's L >= 5 column pair
        "RANDOM": {"all": (6.2, 1.9), "l_ge_5": (0.3, 0.1)},
        "BASELINE": {"all": (28.0, 16.1), "l_ge_5": (11.5, 7.9)},
        "OBJNAVIGATION": {"all": (28.8, 16.9), "l_ge_5": (13.7, 10.5)},
        "INTEXP": {"all": (29.8, 18.0), "l_ge_5": (12.6, 8.2)},
        "Ours": {"all": (42.0, 27.8), "l_ge_5": (28.6, 19.6)},
    },
    "table2": {  # Manipulation-wise results
        "RANDOM": {
            "Heat": (2.0, 0.83), "Cool": (4.0, 1.0), "Wash": (10.0, 3.2), "Put": (11.0, 3.6),
            "Store": (4.0, 1.2), "Average": (6.2, 1.9),
        },
        "BASELINE": {
            "Heat": (16.0, 9.2), "Cool": (18.0, 7.0), "Wash": (46.0, 25.0), "Put": (23.0, 12.8),
            "Store": (37.0, 26.5), "Average": (28.0, 16.1),
        },
        "OBJNAVIGATION": {
            "Heat": (17.0, 9.9), "Cool": (20.0, 10.0), "Wash": (43.0, 25.4), "Put": (28.0, 14.3),
            "Store": (36.0, 24.9), "Average": (28.8, 16.9),
        },
        "INTEXP": {
            "Heat": (22.0, 13.5), "Cool": (20.0, 9.0), "Wash": (41.0, 26.3), "Put": (36.0, 20.2),
            "Store": (30.0, 20.8), "Average": (29.8, 18.0),
        },
        "Ours": {
            "Heat": (35.0, 21.2), "Cool": (24.0, 15.2), "Wash": (53.0, 34.0), "Put": (44.0, 28.8),
            "Store": (54.0, 39.9), "Average": (42.0, 27.8),
        },
    },
    "table3": {  # Ablations; "Ours (RGB)" is BASELINE and "Ours (ALL)" is Ours
        "Ours (RGB)": {"all": (28.0, 16.1), "l_ge_5": (11.5, 7.9)},
        "Ours (GRAPH)": {"all": (37.0, 24.3), "l_ge_5": (22.3, 15.8)},
        "Ours (AFFOR)": {"all": (38.8, 26.7), "l_ge_5": (25.3, 18.3)},
        "Ours (ALL)": {"all": (42.0, 27.8), "l_ge_5": (28.6, 19.6)},
    },
}  # fmt: skip


def paper_summary(model: str) -> dict[str, Any]:
    """One of the paper's rows as a summary, so :func:`format_tables` can print it beside ours.

    :param model: a row name of :data:`PAPER_TABLES`, e.g. ``"RANDOM"`` or ``"Ours (GRAPH)"``.
        Cells the paper does not report (n, s.e., Table 2 for ablations) are ``None``.
    """
    t13 = PAPER_TABLES["table1"].get(model) or PAPER_TABLES["table3"].get(model)
    t2 = PAPER_TABLES["table2"].get(model, {})
    if t13 is None:
        known = [*PAPER_TABLES["table1"], *PAPER_TABLES["table3"]]
        raise KeyError(f"no paper row {model!r}; known rows: {known}")

    def group(pair: tuple[float, float] | None) -> Group:
        if pair is None:
            return dict(EMPTY_GROUP)
        return {"n": None, "sr": pair[0] / 100, "sr_se": None, "spl": pair[1] / 100, "spl_se": None}

    return {
        "all": group(t13["all"]),
        "l_ge_5": group(t13["l_ge_5"]),
        "manipulations": {m: group(t2.get(m)) for m in MANIPULATIONS},
        "average": group(t2.get("Average")),
    }


def format_tables(
    summaries: Mapping[str, Any],
    *,
    name: str = "ours",
    se: bool = True,
    show_n: bool = False,
    tables: Iterable[int] = (1, 2),
) -> str:
    """Markdown tables laid out like the paper's Table 1 (ALL, L≥5) and Table 2 (per manipulation).

    Rates print as percentages with one decimal; a cell with no data prints as ``–``.

    :param summaries: one :func:`summarize` result, or ``{row name: summary}`` for several rows,
        e.g. ``{"RANDOM (paper)": paper_summary("RANDOM"), "random": summarize(records)}``.
    :param name: the row name when ``summaries`` is a single summary.
    :param se: append ``± s.e.`` where the summary has one.
    :param show_n: add episode counts to Table 1.
    :param tables: which layouts to print: 1 (also the layout of Table 3) and/or 2.
    """
    single = "sr" in summaries.get("all", {})  # a summary, not a {row name: summary} mapping
    rows = {name: summaries} if single else dict(summaries)
    parts = []
    for t in tables:
        if t == 1:
            cols = ["ALL SR", "ALL SPL", "L≥5 SR", "L≥5 SPL"]
            cols += ["ALL n", "L≥5 n"] if show_n else []
            body = []
            for row, s in rows.items():
                cells = [*_cells(s["all"], se), *_cells(s["l_ge_5"], se)]
                if show_n:
                    cells += [_count(s["all"]["n"]), _count(s["l_ge_5"]["n"])]
                body.append([row, *cells])
            parts.append(("Table 1: SR and SPL (%)", cols, body))
        elif t == 2:
            cols = [f"{m} {k}" for m in (*MANIPULATIONS, "Average") for k in ("SR", "SPL")]
            body = [
                [row, *(c for m in MANIPULATIONS for c in _cells(s["manipulations"][m], se)),
                 *_cells(s["average"], se)]
                for row, s in rows.items()
            ]  # fmt: skip
            parts.append(("Table 2: SR and SPL per manipulation (%)", cols, body))
        else:
            raise ValueError(f"unknown table layout {t!r}; use 1 or 2")
    return "\n\n".join(_markdown(title, cols, body) for title, cols, body in parts) + "\n"


def _cells(group: Group, se: bool) -> list[str]:
    return [_pct(group[key], group[f"{key}_se"] if se else None) for key in ("sr", "spl")]


def _pct(mean: float | None, se: float | None) -> str:
    if mean is None:
        return "–"
    return f"{100 * mean:.1f}" if se is None else f"{100 * mean:.1f} ± {100 * se:.1f}"


def _count(n: int | None) -> str:
    return "–" if n is None else str(n)


def _markdown(title: str, cols: list[str], body: list[list[str]]) -> str:
    lines = [f"**{title}**", "", "| Model | " + " | ".join(cols) + " |"]
    lines.append("|:--|" + "--:|" * len(cols))
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines)


def record_from_info(info: Mapping) -> dict:
    """The episode record of an AffordanceNav episode, from the ``info`` of its last step."""
    return {
        "success": bool(info["is_success"]),
        "path_length": int(info["path_length"]),
        "shortest_path_length": int(info["shortest_path_length"]),
        "manipulation": info["manipulation"],
        "affordance": info["affordance"],
        "scene": info["scene"],
        "episode_id": int(info["episode_id"]),
        "spl": float(info["spl"]),
    }


def paired_test(a: list[list[dict]], b: list[list[dict]], key: str = "success", seed: int = 0):
    """Paired sign-flip permutation test of method A vs B on the same test episodes.

    Per episode, each method's outcome is averaged over its seeds; the statistic is the mean
    per-episode difference, and the p-value its two-sided permutation probability (10,000 sign
    flips, seeded), which assumes nothing about the outcome distribution.
    """

    def per_episode(runs):
        table: dict[int, list[float]] = {}
        for recs in runs:
            for r in recs:
                table.setdefault(r["episode_id"], []).append(float(r[key]))
        return {k: np.mean(v) for k, v in table.items()}

    pa, pb = per_episode(a), per_episode(b)
    ids = sorted(set(pa) & set(pb))
    d = np.array([pa[k] - pb[k] for k in ids])
    rng = np.random.default_rng(seed)
    flips = rng.choice([-1.0, 1.0], size=(10_000, len(d)))
    null = np.abs((flips * d).mean(axis=1))
    p = float((np.sum(null >= abs(d.mean()) - 1e-12) + 1) / (len(null) + 1))
    return float(d.mean()) * 100, p, len(ids)


def main(argv: list[str] | None = None) -> None:
    """``python -m affnav_sb3.metrics A.json B.json``: A − B, paired over shared episodes.

    Each file is an ``evaluate --out`` ``results.json`` (its ``episodes``) or an experiments
    run (``runs/<name>.json``, its sampled test records)."""
    import argparse
    import json
    import sys

    ap = argparse.ArgumentParser(description="Paired test of two evaluate results.json files.")
    ap.add_argument("a", help="method A: evaluate's results.json or an experiments run JSON")
    ap.add_argument("b", help="method B, on the same split")
    args = ap.parse_args(argv)
    runs = []
    for path in (args.a, args.b):
        try:
            data = json.loads(open(path).read())
        except (OSError, ValueError) as e:
            sys.exit(f"error: {path}: {e}")
        if "episodes" not in data and "test_sampled" not in data:
            sys.exit(f"error: {path} has no episode records (episodes or test_sampled)")
        runs.append(data.get("episodes", data.get("test_sampled")))
    for key in ("success", "spl"):
        diff, p, n = paired_test([runs[0]], [runs[1]], key)
        print(f"{key}: A − B = {diff:+.1f} points over {n} shared episodes, p = {p:.4f}")


if __name__ == "__main__":
    main()

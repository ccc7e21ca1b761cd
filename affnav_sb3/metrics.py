"""Success rate and SPL (paper §2.2), the paper's result tables, and paired tests.

Everything here is a pure function over episode records, so evaluation, experiments and notebooks
share one definition. Path lengths count actions, and ``shortest_path_length`` (L_i) counts the
final ``Done`` exactly as ``path_length`` (P_i) does: an agent that starts at a target place and
calls ``Done`` at once has P_i = L_i = 1.

Summary layout (all rates are fractions in [0, 1]; tables print percentages)::

    {"all": G, "l_ge_5": G, "average": M, "l_ge_5_macro": M,
     "manipulations": {"Heat": G, ..., "Store": G}, "l_ge_5_manipulations": {"Heat": G, ...}}
    G = {"n": int, "sr": float | None, "sr_se": float | None, "spl": float | None,
         "spl_se": float | None}
    M = G plus "k": the number of manipulations averaged

An empty group has ``n == 0`` and ``None`` for every statistic (JSON-friendly, unlike NaN). The
standard error is the sample standard deviation (ddof=1) over sqrt(n), and 0 when n == 1.

Two ALLs. ``"all"`` is the mean over episodes ("per episode"). ``"average"`` is the paper's ALL
("ALL (macro)"): the unweighted mean of the manipulations' SR and SPL (the non-empty ones; ``k``
says how many). In every row of the paper's Table 2, "Average" is that mean and equals Table 1's
ALL, e.g. BASELINE (16 + 18 + 46 + 23 + 37) / 5 = 28.0. ``"l_ge_5_macro"`` is the same mean over
the L >= 5 episodes of each manipulation. Comparisons with the paper's numbers use the macro ALL.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from affnav_sb3.planning.problem import MANIPULATIONS

__all__ = [
    "L_MIN",
    "MANIPULATIONS",
    "PAPER_TABLES",
    "EpisodeRecord",
    "FLAT_RULE",
    "format_tables",
    "is_flat",
    "Comparison",
    "compare",
    "paired_test",
    "paper_summary",
    "read_results",
    "spl",
    "summarize",
]


#: The flatness rule's minimum number of evaluations: a curve is never called flat before it.
#: At 20, each quarter that the rule compares holds 5 evaluations (1000 val episodes at 200).
FLAT_MIN_EVALS = 20
#: The rule's identity, part of a run's config hash: a run stopped by another rule is another
#: result, continued from its checkpoints (``experiments.training_hash``).
FLAT_RULE = f"mean of the last quarter vs the quarter before, >= {FLAT_MIN_EVALS} evaluations"


def is_flat(success_rates: Sequence[float], points: float, min_evals: int = FLAT_MIN_EVALS) -> bool:
    """Whether a val SR curve has flattened: it has at least ``min_evals`` evaluations, and the
    mean SR of its last quarter exceeds the mean of the quarter before it by less than
    ``points`` SR points.

    Means, not maxima: one val evaluation of 200 episodes has a standard error of about 3.4
    points, so the best of a noisy curve is biased upwards, and a rule on maxima stops a curve
    that still rises as soon as an early evaluation was lucky (a BASELINE run on ``bench`` rose
    from 11% to 41% in 1M steps and was stopped there, its last two evaluations 3.5 points
    under that one lucky 41%). A curve that peaked early and fell is flat.

    :param success_rates: the val SR (0-1) at each evaluation, in order.
    :param points: the tolerance, in SR points (1.0 = one point); 0: never flat.
    """
    sr = np.asarray(success_rates, dtype=float)
    if points <= 0 or len(sr) < max(min_evals, 2):
        return False
    q = max(len(sr) // 4, 1)
    return bool(100 * (sr[-q:].mean() - sr[-2 * q : -q].mean()) < points)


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
    long = [r for r in rows if r.shortest_path_length >= L_MIN]
    per = {m: _group([r for r in rows if r.manipulation == m]) for m in MANIPULATIONS}
    per_long = {m: _group([r for r in long if r.manipulation == m]) for m in MANIPULATIONS}
    return {
        "all": _group(rows),
        "l_ge_5": _group(long),
        "manipulations": per,
        "average": _macro([g for g in per.values() if g["n"]]),
        "l_ge_5_macro": _macro([g for g in per_long.values() if g["n"]]),
        "l_ge_5_manipulations": per_long,
    }


def _row(record: Record) -> _Row:
    d = asdict(record) if isinstance(record, EpisodeRecord) else record
    name = _row_manipulation(d)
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
        return {**EMPTY_GROUP, "k": 0}
    k = len(groups)
    out: Group = {"n": sum(g["n"] for g in groups), "k": k}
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

    The paper's ALL is the unweighted mean over the manipulations (its Table 2 "Average" equals
    its Table 1 ALL), so its numbers fill the macro groups (``"average"``, ``"l_ge_5_macro"``);
    the per-episode groups are empty. The paper does not print per-manipulation L >= 5, so its
    L >= 5 is taken to be averaged the way its ALL is.

    :param model: a row name of :data:`PAPER_TABLES`, e.g. ``"RANDOM"`` or ``"Ours (GRAPH)"``.
        Cells the paper does not report (n, s.e., Table 2 for ablations) are ``None``.
    """
    t13 = PAPER_TABLES["table1"].get(model) or PAPER_TABLES["table3"].get(model)
    t2 = PAPER_TABLES["table2"].get(model, {})
    if t13 is None:
        known = [*PAPER_TABLES["table1"], *PAPER_TABLES["table3"]]
        raise KeyError(f"no paper row {model!r}; known rows: {known}")

    def group(pair: tuple[float, float] | None, k: int | None = None) -> Group:
        if pair is None:
            return dict(EMPTY_GROUP)
        g = {"n": None, "sr": pair[0] / 100, "sr_se": None, "spl": pair[1] / 100, "spl_se": None}
        return g if k is None else {**g, "k": k}

    k = len(MANIPULATIONS)
    unknown = {**EMPTY_GROUP, "n": None}  # not reported, which is not "no episodes"
    return {
        "all": dict(unknown),
        "l_ge_5": dict(unknown),
        "manipulations": {m: group(t2.get(m)) for m in MANIPULATIONS},
        "average": group(t2.get("Average", t13["all"]), k),
        "l_ge_5_macro": group(t13["l_ge_5"], k),
        "l_ge_5_manipulations": {m: dict(EMPTY_GROUP) for m in MANIPULATIONS},
    }


#: Table 1's column pairs: (label, summary key); the paper's ALL is the macro one.
TABLE1_GROUPS = (
    ("ALL (macro)", "average"),
    ("ALL (per episode)", "all"),
    ("L≥5 (macro)", "l_ge_5_macro"),
    ("L≥5 (per episode)", "l_ge_5"),
)


def format_tables(
    summaries: Mapping[str, Any],
    *,
    name: str = "ours",
    se: bool = True,
    show_n: bool = False,
    tables: Iterable[int] = (1, 2),
) -> str:
    """Markdown tables laid out like the paper's Table 1 (ALL, L≥5) and Table 2 (per manipulation).

    ALL and L≥5 each print twice: "(macro)", the unweighted mean over the manipulations (the
    paper's definition), and "(per episode)". Rates print as percentages with one decimal; a cell
    with no data prints as ``–``.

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
            cols = [f"{label} {k}" for label, _ in TABLE1_GROUPS for k in ("SR", "SPL")]
            cols += ["ALL n", "L≥5 n"] if show_n else []
            body = []
            for row, s in rows.items():
                cells = [c for _, key in TABLE1_GROUPS for c in _cells(_get(s, key), se)]
                if show_n:
                    cells += [_count(s["all"]["n"]), _count(s["l_ge_5"]["n"])]
                body.append([row, *cells])
            parts.append(("Table 1: SR and SPL (%)", cols, body))
        elif t == 2:
            heads = (*MANIPULATIONS, "ALL (macro)", "ALL (per episode)")
            cols = [f"{m} {k}" for m in heads for k in ("SR", "SPL")]
            body = [
                [row, *(c for m in MANIPULATIONS for c in _cells(s["manipulations"][m], se)),
                 *_cells(s["average"], se), *_cells(s["all"], se)]
                for row, s in rows.items()
            ]  # fmt: skip
            parts.append(("Table 2: SR and SPL per manipulation (%)", cols, body))
        else:
            raise ValueError(f"unknown table layout {t!r}; use 1 or 2")
    text = "\n\n".join(_markdown(title, cols, body) for title, cols, body in parts)
    partial = sorted({s["average"].get("k") for s in rows.values()} - {None, len(MANIPULATIONS)})
    if partial:  # a small dataset may lack a manipulation: say what the macro mean is over
        text += (
            f"\n\nALL (macro) is over the manipulations present ({', '.join(map(str, partial))} "
            f"of {len(MANIPULATIONS)} in some rows)."
        )
    return text + "\n"


def _get(summary: Mapping[str, Any], key: str) -> Group:
    """A group of a summary; one written before the group existed reads as empty."""
    return summary.get(key) or dict(EMPTY_GROUP)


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


#: Optional fields of an episode record: how it ended (``done`` or ``timeout``), the final
#: position, and the movement actions from there to the nearest target place.
END_FIELDS = ("stopped_by", "position", "distance_left")


def record_from_info(info: Mapping) -> dict:
    """The episode record of an AffordanceNav episode, from the ``info`` of its last step."""
    return {
        **{k: info[k] for k in END_FIELDS if k in info},
        "success": bool(info["is_success"]),
        "path_length": int(info["path_length"]),
        "shortest_path_length": int(info["shortest_path_length"]),
        "manipulation": info["manipulation"],
        "affordance": info["affordance"],
        "scene": info["scene"],
        "episode_id": int(info["episode_id"]),
        "spl": float(info["spl"]),
    }


# ------------------------------------------------------------------------------- paired tests
#: Sign flips drawn for a Monte Carlo test; an exact test enumerates 2^n flips up to this n.
FLIPS = 10_000
EXACT_UP_TO = 16
#: Bootstrap replicates of the confidence interval over seeds x scenes.
BOOTSTRAP = 2_000
#: The clustering units of the paired test: a scene is a floorplan with one object arrangement
#: (``FloorPlan26_1``); its variants share the floorplan's rooms, so floorplans are the coarser,
#: more honest unit.
CLUSTER_UNITS = ("scenes", "floorplans")


def episode_key(record: Mapping[str, Any]) -> tuple:
    """What makes two records the same episode: its id and, where recorded, its scene,
    affordance and start state (a val and a test file, or two datasets, reuse ids)."""
    start = record.get("start")
    return (
        int(record["episode_id"]),
        record.get("scene"),
        record.get("affordance"),
        None if start is None else tuple(start),
    )


def _floorplan(record: Mapping[str, Any]) -> str | None:
    if record.get("floorplan"):
        return str(record["floorplan"])
    return None


@dataclass(frozen=True)
class Clustered:
    """A sign-flip test over clusters of episodes."""

    unit: str  # "scenes" or "floorplans"
    n: int  # clusters
    p: float
    p_min: float  # the smallest p this test can give with these clusters
    exact: bool  # all 2^n flips enumerated (else FLIPS drawn)


@dataclass(frozen=True)
class Comparison:
    """A − B on the same episodes: the difference, and its tests at each level."""

    key: str  # "success" or "spl"
    average: str  # "episode" (the mean over episodes) or "macro" (over manipulations)
    diff: float  # A − B in points
    n: int  # shared episodes
    p_episodes: float
    clustered: tuple[Clustered, ...]  # one per unit the records name
    ci: tuple[float, float] | None  # 95% bootstrap interval in points, over seeds x scenes
    seeds: tuple[int, int]  # runs of A and of B

    @property
    def label(self) -> str:
        return f"{self.key}, ALL ({'macro' if self.average == 'macro' else 'per episode'})"

    def p_text(self) -> str:
        """``p (episodes) = …, p (scenes, n=8) = … (smallest attainable …)``."""
        parts = [f"p (episodes) = {self.p_episodes:.4f}"]
        for c in self.clustered:
            parts.append(f"p ({c.unit}, n={c.n}) = {c.p:.4f} (smallest attainable {c.p_min:.4f})")
        if not self.clustered:
            parts.append("p (scenes) = n/a: the records name no scene")
        return ", ".join(parts)

    def ci_text(self) -> str:
        if self.ci is None:
            return "95% CI n/a: the records name no scene"
        over = "seeds × scenes" if max(self.seeds) > 1 else "scenes"
        return f"95% CI over {over} [{self.ci[0]:+.1f}, {self.ci[1]:+.1f}]"

    def line(self) -> str:
        """One line: the difference, each p naming its unit, and the interval."""
        return (
            f"{self.label}: A − B = {self.diff:+.1f} points over {self.n} shared episodes; "
            f"{self.p_text()}; {self.ci_text()}"
        )


def _by_episode(runs: list[list[Mapping]]) -> list[dict[tuple, Mapping]]:
    out = []
    for recs in runs:
        table: dict[tuple, Mapping] = {}
        for r in recs:
            table[episode_key(r)] = r
        out.append(table)
    return out


def _sign_flip(
    contributions: np.ndarray, rng: np.random.Generator, exact_up_to: int = EXACT_UP_TO
) -> tuple[float, float, bool]:
    """Two-sided sign-flip p of ``sum(contributions)``, its smallest attainable value with this
    many units (2 / 2^n: the identity and its mirror always count; units whose contribution is 0
    raise it further), and whether all flips were enumerated."""
    c = np.asarray(contributions, dtype=float)
    observed = abs(c.sum())
    tol = 1e-12 + 1e-9 * observed
    p_min = min(1.0, 2.0 ** (1 - len(c)))
    if len(c) <= exact_up_to:
        bits = (np.arange(2 ** len(c))[:, None] >> np.arange(len(c))) & 1
        null = np.abs((1 - 2 * bits) @ c)
        return float(np.mean(null >= observed - tol)), p_min, True
    hits = 0
    for _ in range(FLIPS // 1000):  # in chunks: 1000 x n at a time
        flips = rng.choice([-1.0, 1.0], size=(1000, len(c)))
        hits += int(np.sum(np.abs(flips @ c) >= observed - tol))
    p = (hits + 1) / (FLIPS + 1)
    return float(p), max(p_min, 1 / (FLIPS + 1)), False


def compare(
    a: list[list[Mapping]],
    b: list[list[Mapping]],
    key: str = "success",
    average: str = "episode",
    seed: int = 0,
) -> Comparison:
    """A − B on the episodes that every run of both shares, tested per episode and per cluster.

    Each method's outcome on an episode is the mean over its runs (seeds). The difference is
    ``sum_i w_i d_i``: ``w_i = 1/n`` for ``average="episode"``, or ``1 / (k n_m)`` for the
    macro mean over the ``k`` manipulations present (``n_m`` episodes of manipulation m).

    - per episode: each ``w_i d_i`` flips sign on its own (episodes taken as independent);
    - per scene and per floorplan: each cluster's ``sum w_i d_i`` flips as one, so the test
      assumes nothing about episodes of one scene being independent. With n clusters the
      smallest p is 2 / 2^n (0.125 with 4 floorplans), however large the difference;
    - the 95% interval is a percentile bootstrap that resamples scenes and, where there are
      several, each method's seeds (whole runs), recomputing the same weighted difference.

    :param a: runs of method A, each a list of episode records (``success``, ``spl``,
        ``episode_id``, ``manipulation``; ``scene``, ``floorplan``, ``affordance`` and ``start``
        where recorded).
    :param b: runs of method B on the same episodes.
    :param key: ``success`` or ``spl``.
    :param average: ``episode`` or ``macro``.
    :param seed: seeds the Monte Carlo flips and the bootstrap.
    :raises ValueError: when the runs share no episode, on an unknown ``average``, or on a
        record whose manipulation is not one of :data:`MANIPULATIONS` (or, for the macro mean,
        that has none).
    """
    if average not in ("episode", "macro"):
        raise ValueError(f"unknown average {average!r}; valid: episode, macro")
    tables = _by_episode([*a, *b])
    shared = set(tables[0])
    for t in tables[1:]:
        shared &= set(t)
    if not shared:
        raise ValueError(
            "the two methods share no episode (same episode id, scene, affordance and start)"
        )
    ids = sorted(shared, key=lambda k: tuple("" if v is None else str(v) for v in k))
    x = np.array([[float(t[k][key]) for k in ids] for t in tables])  # runs x episodes
    xa, xb = x[: len(a)], x[len(a) :]
    meta = tables[0]
    manip = [_row_manipulation(meta[k], required=average == "macro") for k in ids]
    names = sorted(set(manip))
    m_idx = np.array([names.index(m) for m in manip])
    counts = np.bincount(m_idx, minlength=len(names)).astype(float)
    if average == "episode":
        w = np.full(len(ids), 1 / len(ids))
    else:
        w = 1 / (len(names) * counts[m_idx])
    d = xa.mean(0) - xb.mean(0)
    rng = np.random.default_rng(seed)
    p_ep, _, _ = _sign_flip(w * d, rng, exact_up_to=0)
    clusters = {
        "scenes": [meta[k].get("scene") for k in ids],
        "floorplans": [_floorplan(meta[k]) for k in ids],
    }
    tests, scene_idx = [], None
    for unit in CLUSTER_UNITS:
        labels = clusters[unit]
        if any(v is None for v in labels):
            continue
        uniq = sorted(set(labels))
        idx = np.array([uniq.index(v) for v in labels])
        if unit == "scenes":
            scene_idx = idx
        p, p_min, exact = _sign_flip(np.bincount(idx, weights=w * d, minlength=len(uniq)), rng)
        tests.append(Clustered(unit, len(uniq), p, p_min, exact))
    ci = None
    if scene_idx is not None:
        ci = _bootstrap_ci(xa, xb, scene_idx, m_idx, average, rng)
    return Comparison(
        key, average, float(w @ d) * 100, len(ids), p_ep, tuple(tests), ci, (len(a), len(b))
    )


def _row_manipulation(record: Mapping, required: bool = True) -> str:
    """The record's manipulation, one of :data:`MANIPULATIONS` ("heat" and "Heat" are one).

    :param required: refuse a record without one; otherwise it is ``""`` (a per-episode mean
        needs no manipulation).
    """
    value = record.get("manipulation")
    if value is None and not required:
        return ""
    name = str(value).capitalize()
    if name not in MANIPULATIONS:
        raise ValueError(f"unknown manipulation {value!r}; expected {MANIPULATIONS}")
    return name


def _bootstrap_ci(
    xa: np.ndarray,
    xb: np.ndarray,
    scene: np.ndarray,
    manip: np.ndarray,
    average: str,
    rng: np.random.Generator,
) -> tuple[float, float]:
    """95% percentile interval of the weighted difference, resampling scenes and (globally, a
    seed being one whole training run) each method's runs."""
    n_s, n_m = scene.max() + 1, manip.max() + 1
    cell = scene * n_m + manip

    def sums(x: np.ndarray) -> np.ndarray:  # runs x scenes x manipulations
        return np.stack([np.bincount(cell, weights=r, minlength=n_s * n_m) for r in x]).reshape(
            len(x), n_s, n_m
        )

    sa, sb = sums(xa), sums(xb)
    count = np.bincount(cell, minlength=n_s * n_m).reshape(n_s, n_m).astype(float)
    scenes = rng.multinomial(n_s, np.full(n_s, 1 / n_s), size=BOOTSTRAP).astype(float)
    wa = rng.multinomial(len(xa), np.full(len(xa), 1 / len(xa)), size=BOOTSTRAP) / len(xa)
    wb = rng.multinomial(len(xb), np.full(len(xb), 1 / len(xb)), size=BOOTSTRAP) / len(xb)
    diff = np.einsum("bk,ksm->bsm", wa, sa) - np.einsum("bk,ksm->bsm", wb, sb)
    total = np.einsum("bs,bsm->bm", scenes, diff)
    n = scenes @ count  # replicates x manipulations
    if average == "episode":
        est = total.sum(1) / n.sum(1)
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            est = np.nanmean(np.where(n > 0, total / n, np.nan), axis=1)
    lo, hi = np.percentile(est * 100, [2.5, 97.5])
    return float(lo), float(hi)


def paired_test(a: list[list[dict]], b: list[list[dict]], key: str = "success", seed: int = 0):
    """Paired sign-flip permutation test of method A vs B on the same test episodes, per episode.

    Per episode, each method's outcome is averaged over its seeds; the statistic is the mean
    per-episode difference, and the p-value its two-sided permutation probability (10,000 sign
    flips, seeded), which treats episodes as independent: see :func:`compare` for the test
    that clusters them by scene.

    :return: ``(A − B in points, p, shared episodes)``.
    """
    c = compare(a, b, key, "episode", seed)
    return c.diff, c.p_episodes, c.n


# ------------------------------------------------------------------------------- the CLI
class ResultsError(ValueError):
    """A results file that cannot be paired; printed as one line naming it."""


REQUIRED_KEYS = ("episode_id", "success", "spl", "manipulation")


def read_results(path: str) -> dict[str, Any]:
    """A results file's episodes, dataset SHA-256 and split, checked.

    :param path: ``evaluate --out``'s ``results.json`` or an experiments run JSON.
    :raises ResultsError: naming the file and what to do.
    """
    import json

    fix = "give a results.json written by affnav_sb3.evaluate --out, or an experiments run JSON"
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as e:
        raise ResultsError(f"{path}: cannot read it ({e.strerror or e})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ResultsError(f"{path} is not valid JSON ({e}); {fix}") from None
    if not isinstance(data, dict) or not ("episodes" in data or "test_sampled" in data):
        raise ResultsError(f"{path} has no episode records (episodes or test_sampled); {fix}")
    records = data.get("episodes", data.get("test_sampled"))
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise ResultsError(
            f"{path}: its episode records are a {type(records).__name__}, expected a list of "
            f"objects; {fix}"
        )
    if not records:
        raise ResultsError(f"{path} holds no episodes; {fix}")
    for r in records:
        missing = [k for k in REQUIRED_KEYS if k not in r]
        if missing:
            raise ResultsError(
                f"{path}: episode {r.get('episode_id', '?')} has no {', '.join(missing)}; {fix}"
            )
    ident = data.get("dataset")
    split = data.get("split", "test" if "test_sampled" in data else None)
    if not isinstance(ident, dict) or "manifest_sha256" not in ident or split is None:
        # Without the dataset's hash two files cannot be shown to hold the same episodes (ids
        # repeat across splits and datasets): refuse rather than pair on trust.
        raise ResultsError(
            f"{path} records no dataset SHA-256 and split (written by an older affnav_sb3); "
            "re-run python -m affnav_sb3.evaluate --out (or the experiments) to pair it"
        )
    return {"episodes": records, "manifest": ident["manifest_sha256"], "split": split}


def check_pairable(a: dict, b: dict, names: tuple[str, str]) -> int:
    """:return: the number of shared episodes.

    :raises ResultsError: when the files differ in dataset or split, an episode id names other
        episodes in the two, or they share no episode.
    """
    if a["manifest"] != b["manifest"]:
        raise ResultsError(
            f"{names[0]} and {names[1]} come from different datasets (manifest SHA-256 "
            f"{a['manifest'][:12]}… vs {b['manifest'][:12]}…); pair results of one dataset"
        )
    if a["split"] != b["split"]:
        raise ResultsError(
            f"{names[0]} is on the {a['split']} split and {names[1]} on {b['split']}; pair "
            "results of one split"
        )
    ka = {int(r["episode_id"]): episode_key(r) for r in a["episodes"]}
    kb = {int(r["episode_id"]): episode_key(r) for r in b["episodes"]}
    for i in sorted(set(ka) & set(kb)):
        if ka[i] != kb[i]:
            raise ResultsError(
                f"episode {i} is {ka[i][1:]} in {names[0]} but {kb[i][1:]} in {names[1]}: not "
                "the same episodes; pair results of one episode file"
            )
    n = len(set(ka.values()) & set(kb.values()))
    if not n:
        raise ResultsError(
            f"{names[0]} and {names[1]} share no episodes; pair results of one episode file"
        )
    return n


def main(argv: list[str] | None = None) -> None:
    """``python -m affnav_sb3.metrics A.json B.json``: A − B, paired over shared episodes.

    Each file is an ``evaluate --out`` ``results.json`` (its ``episodes``) or an experiments
    run (``runs/<name>.json``, its sampled test records). Both must record the same dataset
    (manifest SHA-256) and split. Prints, for SR and SPL and for each ALL, the difference with
    its per-episode p and its p clustered by scene and by floorplan, side by side."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(description="Paired test of two evaluate results.json files.")
    ap.add_argument("a", help="method A: evaluate's results.json or an experiments run JSON")
    ap.add_argument("b", help="method B, on the same dataset and split")
    ap.add_argument("--seed", type=int, default=0, help="seeds the flips and the bootstrap")
    args = ap.parse_args(argv)
    try:
        ra, rb = read_results(args.a), read_results(args.b)
        check_pairable(ra, rb, (args.a, args.b))
        for average in ("macro", "episode"):
            for key in ("success", "spl"):
                c = compare([ra["episodes"]], [rb["episodes"]], key, average, args.seed)
                print(c.line())
    except ValueError as e:
        sys.exit(f"error: {e}")
    n_a, n_b = len(ra["episodes"]), len(rb["episodes"])
    if n_a != n_b:
        print(f"(A holds {n_a} episodes and B {n_b}; only the shared ones are compared)")


if __name__ == "__main__":
    main()

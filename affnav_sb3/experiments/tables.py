"""``tables.md`` from the run JSON files: Tables 1-3, the paired tests, Table F (fidelity),
Table D (the detector axis) and one row per run."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from affnav_sb3.dataset.store import write_atomic
from affnav_sb3.experiments.protocols import (
    ALL_MODELS,
    DETECTION_READERS,
    FIDELITY,
    FLOOR_AGENTS,
    FLOORS,
    TABLES,
    method_of,
)
from affnav_sb3.metrics import (
    FLAT_RULE,
    FLIPS,
    MANIPULATIONS,
    TABLE1_GROUPS,
    compare,
    is_flat,
    summarize,
)

#: The detector axis is ours; the paper's Table 4 is its real-world experiment.
DETECTOR_TABLE = "Table D"
#: The paper's numbers (AI2-THOR), labelled as such beside ours; data, with its source.
PAPER = json.loads(resources.files("affnav_sb3").joinpath("data", "paper_tables.json").read_text())


def _mean_sd_ci(values: list[float]) -> tuple[float, float, float]:
    from scipy import stats

    a = np.asarray(values, dtype=float) * 100
    if len(a) < 2:
        return float(a.mean()), float("nan"), float("nan")
    sd = float(a.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(a) - 1) * sd / np.sqrt(len(a)))
    return float(a.mean()), sd, half


def _cell(values: list[float | None]) -> str:
    """``mean ± sd [±CI]`` in percent over runs; ``–`` when a run has no such episodes."""
    if not values or any(v is None for v in values):
        return "–"
    m, sd, ci = _mean_sd_ci(values)
    return f"{m:.1f}" if np.isnan(sd) else f"{m:.1f} ± {sd:.1f} [±{ci:.1f}]"


def _summary(run: dict) -> dict:
    """The run's summary, recomputed from its records so that runs written before a group (the
    macro ALL of L≥5) existed still fill every column."""
    return summarize(run["test_sampled"])


def _stat_cells(rs: list[dict]) -> list[str]:
    """Table 1's cells of one model: ALL and L≥5, each macro and per episode, SR and SPL."""
    sums = [_summary(r) for r in rs]
    return [_cell([s[g][k] for s in sums]) for _, g in TABLE1_GROUPS for k in ("sr", "spl")]


def _table1_head(first: str = "model", extra: str = "") -> list[str]:
    cols = [f"{label} {k}" for label, _ in TABLE1_GROUPS for k in ("SR", "SPL")]
    head = f"| {first} | {extra}{' | '.join(cols)} | seeds |"
    return [head, "|:--|" + (":--|" if extra else "") + "--:|" * (len(cols) + 1)]


def _paper_row(name: str, row: list[float]) -> str:
    """A paper row in Table 1's layout: its ALL and L≥5 are macro means, so the per-episode
    columns are empty."""
    cells = [f"{row[0]:.1f}", f"{row[1]:.1f}", "–", "–", f"{row[2]:.1f}", f"{row[3]:.1f}", "–", "–"]
    return f"| paper: {name} | {' | '.join(cells)} | |"


def _floor_rows(results: dict[str, list[dict]]) -> list[tuple[str, list[dict]]]:
    return [(f"{m} (floor)", results[m]) for m in FLOORS if results.get(m)]


def _n_seeds(m: str, rs: list[dict]) -> str:
    return f"{len(rs)} (deterministic)" if m in FLOOR_AGENTS else str(len(rs))


def paired_lines(
    pairs: list[tuple[str, list[dict], list[dict]]], header: str = "model − BASELINE"
) -> list[str]:
    """A Markdown table of paired tests, one ``(name, runs A, runs B)`` per pair: for SR and
    SPL, both ALLs, A − B with the per-episode p and the p clustered by scene and by floorplan,
    side by side, and the interval over seeds × scenes.

    :param pairs: ``(row name, A's run records, B's run records)``, runs with ``test_sampled``.
    :param header: the first column's heading (what A − B is).
    """
    rows, units = [], {}
    for name, a, b in pairs:
        for average in ("macro", "episode"):
            for key, short in (("success", "SR"), ("spl", "SPL")):
                try:
                    c = compare(
                        [r["test_sampled"] for r in a], [r["test_sampled"] for r in b], key, average
                    )
                except ValueError as e:  # e.g. runs on different episode files
                    rows.append(f"| {name} | {short} | n/a: {e} | | | | |")
                    continue
                for t in c.clustered:
                    units[t.unit] = t
                ps = {t.unit: f"{t.p:.4f}" for t in c.clustered}
                ci = "n/a" if c.ci is None else f"[{c.ci[0]:+.1f}, {c.ci[1]:+.1f}]"
                what = f"{short}, ALL ({'macro' if average == 'macro' else 'per episode'})"
                cells = [name, what, f"{c.diff:+.1f}", f"{c.p_episodes:.4f}"]
                cells += [ps.get("scenes", "n/a"), ps.get("floorplans", "n/a"), ci]
                rows.append(f"| {' | '.join(cells)} |")
    if not rows:
        return []
    head = [
        f"p ({u}, n={units[u].n})" if u in units else f"p ({u})" for u in ("scenes", "floorplans")
    ]
    lines = [
        f"| {header} | measure | A − B (points) | p (episodes) | "
        f"{' | '.join(head)} | 95% CI, seeds × scenes |",
        "|:--|:--|--:|--:|--:|--:|--:|",
        *rows,
        "",
        "Sign-flip tests, two-sided. p (episodes) flips each episode's difference on its own "
        f"({FLIPS:,} flips), as if the episodes were independent; p (scenes) and p (floorplans) "
        "flip each cluster's summed difference as one (all 2^n flips up to 16 clusters), so they "
        "hold however alike the episodes of one scene are. The CI is a percentile bootstrap over "
        "scenes and each method's seeds (whole runs).",
    ]
    if units:
        lines.append(
            "Smallest attainable clustered p: "
            + ", ".join(f"{t.p_min:.4f} with {t.n} {u}" for u, t in units.items())
            + " (2 / 2^n): a clustered p at that value is as small as this test set allows."
        )
    return [*lines, ""]


def run_lines(results: dict[str, list[dict]]) -> list[str]:
    """A Markdown table with one row per trained run: how far it trained (env steps and
    training episodes), its best val SR and where, whether its val curve ends flat
    (:func:`~affnav_sb3.metrics.is_flat` at 1 point), and the best checkpoint's test results
    (macro ALL and L≥5, sampled, and greedy ALL, and SR per manipulation).

    :param results: method -> its run records (those without a val curve are left out).
    """
    rows = []
    for m, rs in results.items():
        for r in sorted(rs, key=lambda r: r["seed"]):
            curve = r.get("curve")
            if not curve or not curve.get("timesteps"):
                continue
            s, g = _summary(r), summarize(r["test_greedy"])
            episodes = curve.get("episodes")
            sr = curve["success_rate"]
            cells = [f"{m} s{r['seed']}", f"{curve['timesteps'][-1] / 1e6:.1f}M"]
            cells.append(f"{int(episodes[-1]):,}" if episodes else "–")
            cells.append(f"{100 * max(sr):.1f} ({r['best_step'] / 1e6:.1f}M)")
            cells.append("yes" if is_flat(sr, 1.0) else "no")
            cells += [f"{100 * s['average'][k]:.1f}" for k in ("sr", "spl")]
            cells += [f"{100 * s['l_ge_5_macro']['sr']:.1f}", f"{100 * g['average']['sr']:.1f}"]
            per = [s["manipulations"][man]["sr"] for man in MANIPULATIONS]
            cells += ["–" if v is None else f"{100 * v:.1f}" for v in per]
            rows.append(f"| {' | '.join(cells)} |")
    if not rows:
        return []
    head = "| run | env steps | training episodes | best val SR (at) | val flat at end |"
    head += " ALL SR | ALL SPL | L≥5 SR | greedy ALL SR | "
    head += " | ".join(f"{man} SR" for man in MANIPULATIONS) + " |"
    return [
        "## Runs",
        "",
        head,
        "|:--|--:|--:|--:|:-:|" + "--:|" * (4 + len(MANIPULATIONS)),
        *rows,
        "",
        "ALL and L≥5 are macro means, on the best val checkpoint. Flat at end: "
        f"`metrics.is_flat` within 1 SR point ({FLAT_RULE}).",
        "",
    ]


def write_tables(
    out: Path,
    tables: list[int],
    results: dict[str, list[dict]],
    cmd: str,
    by_detector: dict[tuple[str, str], list[dict]] | None = None,
) -> Path:
    """``tables.md`` from the run JSON files: mean ± sd [95% CI half-width] over seeds.

    ALL and L≥5 print twice: "(macro)", the unweighted mean over the five manipulations (the
    paper's definition, which its rows use), and "(per episode)". RANDOM and ``forward`` are
    floor rows in every table.

    :param results: method -> its runs (Tables 1-3); ``forward`` among them for its floor row.
    :param by_detector: (method, detector) -> runs, for Table D (the detector axis), when there
        is more than one detector.
    """
    lines = [f"# Tables (ours, {cmd})", "", "Cells: mean ± sd over seeds [± 95% CI half-width],"]
    lines += ["sampled actions on the whole test file; paper rows are AI2-THOR's, labelled."]
    lines += [
        "ALL (macro) is the unweighted mean of the five manipulations' SR and SPL, as the "
        "paper's ALL is (its Table 2 Average); ALL (per episode) is the mean over episodes. "
        "L≥5 likewise. RANDOM and forward (MoveAhead until blocked, then Done) are the floors "
        "a learned model must clear.",
        "",
    ]

    def runs(model):
        return results.get(model, [])

    def body(models: list[str]) -> list[str]:
        rows = [*_floor_rows(results), *((m, runs(m)) for m in models if m not in FLOORS)]
        return [
            f"| {name} | {' | '.join(_stat_cells(rs))} | {_n_seeds(name.split()[0], rs)} |"
            for name, rs in rows
            if rs
        ]

    paired = []
    for t in (1, 3):
        if t in tables:
            paired += [m for m in TABLES[t] if m not in (*FLOORS, "BASELINE", *paired)]
    if 1 in tables:
        lines += ["## Table 1", "", *_table1_head(), *body(TABLES[1])]
        lines += [_paper_row(m, PAPER["table1"][m]) for m in TABLES[1]]
        lines.append("")
    if 2 in tables:
        heads = (*MANIPULATIONS, "ALL (macro)", "ALL (per episode)")
        head = " | ".join(f"{m} SR | {m} SPL" for m in heads)
        lines += ["## Table 2 (per manipulation, mean over seeds)", "", f"| model | {head} |"]
        lines += ["|:--|" + "--:|" * (2 * len(heads))]
        rows = [*_floor_rows(results), *((m, runs(m)) for m in TABLES[2] if m not in FLOORS)]
        for name, rs in rows:
            if rs:
                per_run = [
                    [*(s["manipulations"][man] for man in MANIPULATIONS), s["average"], s["all"]]
                    for s in map(_summary, rs)
                ]
                cells = []
                for j in range(len(per_run[0])):
                    for k in ("sr", "spl"):
                        vals = [np.nan if g[j][k] is None else g[j][k] for g in per_run]
                        mean = 100 * np.mean(vals)
                        cells.append("–" if np.isnan(mean) else f"{mean:.1f}")
                lines.append(f"| {name} | {' | '.join(cells)} |")
        for m in TABLES[2]:
            row = [*PAPER["table2"][m], *PAPER["table1"][m][:2]]
            cells = [f"{v:.1f}" for v in row] + ["–", "–"]
            lines.append(f"| paper: {m} | {' | '.join(cells)} |")
        lines.append("")
    if 3 in tables:
        lines += ["## Table 3 (ablations)", "", *_table1_head(), *body(TABLES[3])]
        lines += [_paper_row(m, PAPER["table3"][m]) for m in TABLES[3] if m in PAPER["table3"]]
        lines.append("")
    pairs = [(m, runs(m), runs("BASELINE")) for m in paired if runs(m) and runs("BASELINE")]
    if pairs:
        lines += ["## Paired tests against BASELINE", "", *paired_lines(pairs)]
    variants = [v for v in FIDELITY if runs(v)]
    if variants:
        lines += ["## Table F (fidelity: the choices the paper leaves open)", ""]
        lines += [
            "Each variant changes one choice of its method; the method's row is the default "
            "(binary B, no branch norm, raw P, clipping at 100 as SAVN's A3C). Paired tests are "
            "against the method itself.",
            "",
            *_table1_head(),
        ]
        for m in dict.fromkeys([*(method_of(v) for v in variants), *variants]):
            if runs(m):
                lines.append(f"| {m} | {' | '.join(_stat_cells(runs(m)))} | {len(runs(m))} |")
        lines.append("")
        vs = [(f"{v} − {method_of(v)}", runs(v), runs(method_of(v))) for v in variants]
        lines += paired_lines([t for t in vs if t[2]], "variant − method")
    dets = sorted({d for (m, d) in by_detector or {} if m in DETECTION_READERS})
    if len(dets) > 1:
        lines += [f"## {DETECTOR_TABLE} (detections: how much of the gain is perception)", ""]
        lines += [
            "Not the paper's Table 4, which is its real-world two-phase experiment; this table is "
            "ours: the methods that read tool detections, once per detector.",
            "",
        ]
        lines += _table1_head(extra="detections | ")
        floor = {m: rs for m, rs in results.items() if m in FLOORS}
        for m, rs in floor.items():
            if rs:
                cells = " | ".join(_stat_cells(rs))
                lines.append(f"| {m} (floor) | (reads none) | {cells} | {_n_seeds(m, rs)} |")
        shown = [(m, d) for m, d in by_detector if m in DETECTION_READERS or m == "BASELINE"]
        for m, d in sorted(shown, key=lambda md: (ALL_MODELS.index(md[0]), md[1])):
            rs = by_detector[(m, d)]
            if rs:
                what = d if m in DETECTION_READERS else "(reads none)"
                lines.append(f"| {m} | {what} | {' | '.join(_stat_cells(rs))} | {len(rs)} |")
        lines.append("")
        base = by_detector.get(("BASELINE", "gt"))
        pairs = [
            (f"{m} with {d} detections", by_detector[(m, d)], base)
            for m in DETECTION_READERS
            for d in dets
            if base and by_detector.get((m, d))
        ]
        lines += paired_lines(pairs)
    lines += run_lines(results)
    path = out / "tables.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path

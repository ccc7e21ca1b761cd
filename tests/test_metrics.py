from __future__ import annotations

import json
import math
import random

import pytest

from affnav_sb3.metrics import (
    MANIPULATIONS,
    PAPER_TABLES,
    EpisodeRecord,
    format_tables,
    paper_summary,
    spl,
    summarize,
)


def rec(
    success: bool, p: int, length: int, manipulation: str = "Heat", i: int = 0
) -> EpisodeRecord:
    return EpisodeRecord(success, p, length, manipulation, f"{manipulation.lower()} bread", "s", i)


def test_spl_single_episode() -> None:
    assert spl(True, 10, 5) == 0.5
    assert spl(True, 5, 5) == 1.0
    assert spl(False, 5, 5) == 0.0
    assert spl(False, 2, 5) == 0.0  # an early Done fails; P < L is fine for a failure
    assert spl(True, 1, 1) == 1.0  # start at a target place, call Done at once
    assert spl(True, 0, 0) == 1.0


def test_spl_rejects_inconsistent_counting() -> None:
    with pytest.raises(ValueError, match="Done"):
        spl(True, 4, 5)  # a success cannot beat the shortest path
    with pytest.raises(ValueError, match="negative"):
        spl(False, -1, 3)


def test_spl_in_unit_interval() -> None:
    rng = random.Random(0)
    for _ in range(1000):
        length = rng.randint(1, 60)
        p = rng.randint(length, 200)
        assert 0.0 <= spl(rng.random() < 0.5, p, length) <= 1.0


def test_summarize_hand_computed() -> None:
    records = [rec(True, 10, 5), rec(False, 7, 3), rec(True, 4, 4), rec(False, 20, 8)]
    s = summarize(records)["all"]
    assert s["n"] == 4
    assert s["sr"] == pytest.approx(0.5)
    assert s["spl"] == pytest.approx((0.5 + 0 + 1 + 0) / 4)
    # sample std of [1, 0, 1, 0] is sqrt(1/3); s.e. = that / 2
    assert s["sr_se"] == pytest.approx(math.sqrt(1 / 3) / 2)
    # SPLs [0.5, 0, 1, 0]: mean 0.375, sample var = (0.015625+0.140625+0.390625+0.140625)/3
    assert s["spl_se"] == pytest.approx(math.sqrt(0.6875 / 3 / 4))


def test_oracle_scores_exactly_one() -> None:
    records = [
        rec(True, n, n, m, i) for i, (n, m) in enumerate(zip(range(1, 21), MANIPULATIONS * 4))
    ]
    s = summarize(records)
    for group in (s["all"], s["l_ge_5"], s["average"], *s["manipulations"].values()):
        assert group["sr"] == 1.0 and group["spl"] == 1.0
        assert group["sr_se"] == 0.0 and group["spl_se"] == 0.0


def test_l_ge_5_filter() -> None:
    records = [rec(True, 4, 4), rec(True, 5, 5), rec(False, 9, 6), rec(True, 12, 6)]
    s = summarize(records)["l_ge_5"]
    assert s["n"] == 3
    assert s["sr"] == pytest.approx(2 / 3)
    assert s["spl"] == pytest.approx((1 + 0 + 0.5) / 3)


def test_per_manipulation_grouping_and_average() -> None:
    records = [
        rec(True, 5, 5, "Heat"),
        rec(False, 5, 5, "Heat"),
        rec(True, 10, 5, "cool"),  # case-insensitive
        {"success": True, "path_length": 3, "shortest_path_length": 3, "manipulation": "Wash",
         "affordance": "wash mug", "scene": "FloorPlan1/0", "episode_id": 7},
    ]  # fmt: skip
    s = summarize(records)
    per = s["manipulations"]
    assert list(per) == list(MANIPULATIONS)
    assert per["Heat"]["n"] == 2 and per["Heat"]["sr"] == 0.5 and per["Heat"]["spl"] == 0.5
    assert per["Cool"]["n"] == 1 and per["Cool"]["spl"] == 0.5 and per["Cool"]["spl_se"] == 0.0
    assert per["Wash"]["sr"] == 1.0
    # Empty groups are explicit and JSON-safe.
    assert per["Put"] == {"n": 0, "sr": None, "sr_se": None, "spl": None, "spl_se": None}
    json.dumps(s, allow_nan=False)
    # Average: unweighted over the three non-empty manipulations, unlike "all" (weighted by n).
    assert s["average"]["sr"] == pytest.approx((0.5 + 1 + 1) / 3)
    assert s["all"]["sr"] == pytest.approx(3 / 4)
    assert s["average"]["n"] == 4


def test_unknown_manipulation_is_an_error() -> None:
    with pytest.raises(ValueError, match="Slice"):
        summarize([rec(True, 3, 3, "Slice")])


def test_empty_summary() -> None:
    s = summarize([])
    assert s["all"]["n"] == 0 and s["all"]["sr"] is None and s["average"]["spl"] is None
    assert "–" in format_tables(s)


def test_format_tables_layout() -> None:
    s = summarize([rec(True, 10, 5), rec(False, 7, 6, "Put")])
    out = format_tables({"RANDOM (paper)": paper_summary("RANDOM"), "ours": s}, show_n=True)
    assert "| Model | ALL SR | ALL SPL | L≥5 SR | L≥5 SPL | ALL n | L≥5 n |" in out
    heads = " | ".join(f"{m} SR | {m} SPL" for m in (*MANIPULATIONS, "Average"))
    assert f"| Model | {heads} |" in out
    assert "| RANDOM (paper) | 6.2 | 1.9 | 0.3 | 0.1 | – | – |" in out
    assert "| ours | 50.0 ± 50.0 | 25.0 ± 25.0 | 50.0 ± 50.0 | 25.0 ± 25.0 | 2 | 2 |" in out
    plain = format_tables(s, name="mine", se=False, tables=(1,))
    assert "| mine | 50.0 | 25.0 | 50.0 | 25.0 |" in plain and "Heat SR" not in plain
    with pytest.raises(ValueError):
        format_tables(s, tables=(4,))


def test_paper_tables_are_self_consistent() -> None:
    t1, t2, t3 = PAPER_TABLES["table1"], PAPER_TABLES["table2"], PAPER_TABLES["table3"]
    assert list(t1) == list(t2) == ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours"]
    for model, row in t2.items():
        assert row["Average"] == t1[model]["all"]  # Table 2 "Average" is Table 1 "ALL"
        for k, metric in enumerate(("SR", "SPL")):
            mean = sum(row[m][k] for m in MANIPULATIONS) / len(MANIPULATIONS)
            if (model, metric) == ("RANDOM", "SPL"):
                assert mean == pytest.approx(1.966)  # printed as 1.9 in the paper
            else:
                assert mean == pytest.approx(row["Average"][k], abs=0.05), (model, metric)
    assert t3["Ours (RGB)"] == t1["BASELINE"] and t3["Ours (ALL)"] == t1["Ours"]


def test_paper_summary() -> None:
    s = paper_summary("Ours")
    assert s["all"]["sr"] == pytest.approx(0.42) and s["manipulations"]["Store"][
        "spl"
    ] == pytest.approx(0.399)
    ablation = paper_summary("Ours (GRAPH)")
    assert ablation["l_ge_5"]["spl"] == pytest.approx(0.158)
    assert ablation["manipulations"]["Heat"]["sr"] is None
    with pytest.raises(KeyError):
        paper_summary("nope")


def test_paired_cli_compares_two_results_files(tmp_path, capsys):
    import json

    from affnav_sb3.metrics import main

    eps = [{"episode_id": k, "success": float(k % 2), "spl": 0.5 * (k % 2)} for k in range(40)]
    better = [{**e, "success": 1.0, "spl": 0.5} for e in eps]
    for name, records in (("a", better), ("b", eps)):
        (tmp_path / f"{name}.json").write_text(json.dumps({"episodes": records}))
    main([str(tmp_path / "a.json"), str(tmp_path / "b.json")])
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("success: A − B = +50.0 points over 40 shared episodes, p = 0.0")
    assert out[1].startswith("spl: A − B = +25.0 points over 40")

from __future__ import annotations

import json
import math
import random
import re

import numpy as np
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
    from affnav_sb3.metrics import compare

    with pytest.raises(ValueError, match="Slice"):
        summarize([rec(True, 3, 3, "Slice")])
    # compare refuses it too, naming the valid ones, where it once made "Slice" a sixth group.
    runs = [[{"episode_id": 0, "manipulation": "Slice", "success": 1.0, "spl": 1.0}]]
    with pytest.raises(ValueError, match=r"unknown manipulation 'Slice'; expected .*'Heat'"):
        compare(runs, runs, average="macro")
    heat = [[{**runs[0][0], "manipulation": "heat"}]]
    assert compare(heat, heat).diff == 0.0  # the lower-case name is the same manipulation
    # The macro mean needs each record's manipulation; the per-episode one does not.
    bare = [[{"episode_id": 0, "success": 1.0, "spl": 1.0}]]
    with pytest.raises(ValueError, match="unknown manipulation None"):
        compare(bare, bare, average="macro")
    assert compare(bare, bare, average="episode").diff == 0.0


def test_empty_summary() -> None:
    s = summarize([])
    assert s["all"]["n"] == 0 and s["all"]["sr"] is None and s["average"]["spl"] is None
    assert "–" in format_tables(s)


def test_format_tables_layout() -> None:
    s = summarize([rec(True, 10, 5), rec(False, 7, 6, "Put")])
    out = format_tables({"RANDOM (paper)": paper_summary("RANDOM"), "ours": s}, show_n=True)
    groups = ("ALL (macro)", "ALL (per episode)", "L≥5 (macro)", "L≥5 (per episode)")
    heads = " | ".join(f"{g} {k}" for g in groups for k in ("SR", "SPL"))
    assert f"| Model | {heads} | ALL n | L≥5 n |" in out
    heads = " | ".join(f"{m} SR | {m} SPL" for m in (*MANIPULATIONS, *groups[:2]))
    assert f"| Model | {heads} |" in out
    # The paper's ALL is its macro mean: its numbers fill the macro columns only.
    assert "| RANDOM (paper) | 6.2 | 1.9 | – | – | 0.3 | 0.1 | – | – | – | – |" in out
    # Heat 1/1 (SPL 0.5) and Put 0/1: the same means; the macro s.e. pools the manipulations'
    # (0 with one episode each), the per-episode one is over the two episodes.
    ours = "| ours | 50.0 ± 0.0 | 25.0 ± 0.0 | 50.0 ± 50.0 | 25.0 ± 25.0 | 50.0 ± 0.0 | 25.0 ± 0.0"
    assert ours + " | 50.0 ± 50.0 | 25.0 ± 25.0 | 2 | 2 |" in out
    assert "over the manipulations present (2 of 5 in some rows)" in out
    plain = format_tables(s, name="mine", se=False, tables=(1,))
    assert "| mine | 50.0 | 25.0 | 50.0 | 25.0 | 50.0 | 25.0 | 50.0 | 25.0 |" in plain
    assert "Heat SR" not in plain
    with pytest.raises(ValueError):
        format_tables(s, tables=(4,))


def _records(outcomes: dict[str, list[tuple[bool, int, int]]]) -> list[dict]:
    """Episode records of a results.json: manipulation -> [(success, P, L), ...]."""
    out = []
    for m, eps in outcomes.items():
        for success, p, length in eps:
            k = len(out)
            out.append(
                {"episode_id": k, "success": success, "path_length": p,
                 "shortest_path_length": length, "spl": spl(success, p, length),
                 "manipulation": m, "affordance": f"{m.lower()} apple", "scene": f"S{k % 3}_0",
                 "floorplan": f"S{k % 3}", "start": [k * 0.25, 0.0, 0, 0]}
            )  # fmt: skip
    return out


def test_macro_all_of_a_hand_made_result_file(tmp_path) -> None:
    # 15 episodes, unbalanced as our test files are: Put has 5 of them.
    outcomes = {
        "Heat": [(True, 6, 6), (False, 3, 6)],  # SR 1/2, SPL 1/2; both L >= 5
        "Cool": [(False, 9, 7)],  # SR 0
        "Wash": [(True, 2, 2), (True, 4, 2), (True, 5, 5)],  # SR 1, SPL (1 + .5 + 1) / 3
        "Put": [(True, 8, 4), (False, 1, 3), (False, 1, 3), (False, 1, 3), (False, 1, 6)],
        "Store": [(True, 10, 5), (False, 2, 5), (True, 5, 5), (False, 2, 2)],
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"episodes": _records(outcomes)}))
    s = summarize(json.loads(path.read_text())["episodes"])
    sr = {"Heat": 1 / 2, "Cool": 0, "Wash": 1, "Put": 1 / 5, "Store": 2 / 4}
    spls = {"Heat": 1 / 2, "Cool": 0, "Wash": 2.5 / 3, "Put": 0.5 / 5, "Store": 1.5 / 4}
    assert s["average"]["k"] == 5 and s["average"]["n"] == 15
    assert s["average"]["sr"] == pytest.approx(sum(sr.values()) / 5)  # 0.44
    assert s["average"]["spl"] == pytest.approx(sum(spls.values()) / 5)
    assert s["all"]["sr"] == pytest.approx(7 / 15)  # per episode: Put weighs 5 of 15
    # L >= 5, macro: Heat 1/2, Cool 0/1, Wash 1/1, Put 0/1, Store 2/3.
    assert s["l_ge_5_macro"]["sr"] == pytest.approx((1 / 2 + 0 + 1 + 0 + 2 / 3) / 5)
    assert s["l_ge_5"]["sr"] == pytest.approx(4 / 8)
    table = format_tables(s, name="hand", se=False, tables=(1, 2))
    assert "| hand | 44.0 | 36.2 | 46.7 | 36.7 | 43.3 | 40.0 | 50.0 | 43.8 |" in table
    assert table.rstrip().endswith("| 44.0 | 36.2 | 46.7 | 36.7 |")  # Table 2's two ALLs
    assert "manipulations present" not in table  # all five are


def test_paper_all_is_the_macro_mean() -> None:
    # The paper's BASELINE: (16 + 18 + 46 + 23 + 37) / 5 = 28.0 is its ALL SR.
    row = PAPER_TABLES["table2"]["BASELINE"]
    assert sum(row[m][0] for m in MANIPULATIONS) / 5 == pytest.approx(28.0)
    assert paper_summary("BASELINE")["average"]["sr"] == pytest.approx(0.28)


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
    assert s["average"]["sr"] == pytest.approx(0.42) and s["all"]["sr"] is None
    assert s["manipulations"]["Store"]["spl"] == pytest.approx(0.399)
    ablation = paper_summary("Ours (GRAPH)")
    assert ablation["l_ge_5_macro"]["spl"] == pytest.approx(0.158)
    assert ablation["average"]["sr"] == pytest.approx(0.37)  # its ALL: a macro mean too
    assert ablation["manipulations"]["Heat"]["sr"] is None
    with pytest.raises(KeyError):
        paper_summary("nope")


IDENTITY = {"dataset": {"manifest_sha256": "a" * 64}, "split": "test"}
P_LINE = re.compile(
    r"^(success|spl), ALL \((macro|per episode)\): A − B = ([+-][\d.]+) points over (\d+) "
    r"shared episodes; p \(episodes\) = ([\d.]+), p \(scenes, n=(\d+)\) = ([\d.]+) "
    r"\(smallest attainable ([\d.]+)\), p \(floorplans, n=(\d+)\) = ([\d.]+)"
)


def _write(path, records, **extra) -> str:
    path.write_text(json.dumps({**IDENTITY, **extra, "episodes": records}))
    return str(path)


def test_paired_cli_compares_two_results_files(tmp_path, capsys):
    from affnav_sb3.metrics import main

    # B succeeds on every other episode, and on 8 more Put episodes; A succeeds on all 48.
    base = _records(
        {m: [(k % 2 == 0, 5, 5) for k in range(8)] + ([(True, 5, 5)] * 8 if m == "Put" else [])
         for m in MANIPULATIONS}
    )  # fmt: skip
    better = [{**r, "success": True, "spl": 1.0} for r in base]
    main([_write(tmp_path / "a.json", better), _write(tmp_path / "b.json", base)])
    lines = [P_LINE.match(line) for line in capsys.readouterr().out.splitlines()]
    assert all(lines) and len(lines) == 4
    got = {(m[1], m[2]): m for m in lines}
    assert set(got) == {(k, a) for k in ("success", "spl") for a in ("macro", "per episode")}
    # Per episode: 20 of 48 better. Macro: Heat, Cool, Wash, Store 4/8 each, Put 4/16.
    expected = {"per episode": 100 * 20 / 48, "macro": 100 * (4 * 0.5 + 0.25) / 5}  # 41.7, 45
    for m in lines:
        diff, n, p_ep = float(m[3]), int(m[4]), float(m[5])
        assert diff == pytest.approx(expected[m[2]], abs=0.05) and n == 48
        assert p_ep < 1e-3  # 20 of 48 episodes better, none worse
        # 3 scenes and 3 floorplans, every one better: the clustered p is at its floor, 2/2^3.
        assert (int(m[6]), float(m[7]), float(m[8])) == (3, 0.25, 0.25)
        assert (int(m[9]), float(m[10])) == (3, 0.25)


def test_clustered_p_is_not_small_where_one_scene_carries_the_difference():
    from affnav_sb3.metrics import compare

    rng = np.random.default_rng(0)
    base, better = [], []
    for k in range(400):  # 8 scenes of 50 episodes; A is better in scene 0 alone
        scene = k // 50
        # Scene 0 holds the 50 Heat episodes, so the two averages weigh it differently.
        manipulation = "Heat" if scene == 0 else MANIPULATIONS[1 + k % 4]
        r = {"episode_id": k, "manipulation": manipulation,
             "scene": f"F{scene // 2}_{scene % 2}", "floorplan": f"F{scene // 2}",
             "success": float(rng.random() < 0.3)}  # fmt: skip
        r["spl"] = r["success"] / 2
        base.append(r)
        better.append({**r, "success": 1.0, "spl": 0.5} if scene == 0 else r)
    gain = sum(1 - r["success"] for r in base[:50])  # A's extra successes, all in scene 0
    # Per episode each counts 1/400; macro 1/(5 * 50), Heat being one of 5 with 50 episodes.
    for average, weight in (("episode", 1 / 400), ("macro", 1 / 250)):
        c = compare([better], [base], "success", average)
        assert c.diff == pytest.approx(100 * gain * weight)
        assert c.diff > 5 and c.p_episodes < 1e-3  # per episode: "significant"
        scenes, floorplans = c.clustered
        assert (scenes.unit, scenes.n, scenes.exact) == ("scenes", 8, True)
        assert scenes.p_min == pytest.approx(2 / 2**8) and floorplans.p_min == 0.125
        assert scenes.p > 0.1 and floorplans.p > 0.1  # by scene: one scene of 8 is no evidence
        assert c.ci is not None and c.ci[0] <= 0.0 < c.ci[1]
        assert "p (episodes) = 0.0001, p (scenes, n=8) = " in c.line()


def test_ci_over_seeds_and_scenes_widens_with_seed_spread():
    from affnav_sb3.metrics import compare

    eps = [{"episode_id": k, "manipulation": "Put", "scene": f"S{k % 6}", "success": 0.0,
            "spl": 0.0} for k in range(60)]  # fmt: skip
    same = [[{**e, "success": 1.0 if e["episode_id"] < 30 else 0.0} for e in eps]] * 3
    spread = [[{**e, "success": float(e["episode_id"] < n)} for e in eps] for n in (0, 30, 60)]
    c_same, c_spread = compare(same, [eps], "success"), compare(spread, [eps], "success")
    assert c_same.diff == pytest.approx(50.0) and c_spread.diff == pytest.approx(50.0)
    assert c_same.seeds == (3, 1) and "seeds × scenes" in c_same.ci_text()
    width = [c.ci[1] - c.ci[0] for c in (c_same, c_spread)]
    assert width[1] > width[0]  # seeds that disagree widen the interval


def _bad_cases(tmp_path):
    good = _records({"Heat": [(True, 5, 5), (False, 5, 5)]})
    other_start = [{**r, "start": [9.0, 9.0, 0, 0]} for r in good]
    cases = {
        "missing": (str(tmp_path / "nope.json"), "nope.json: cannot read it"),
        "not json": ("{oops", "is not valid JSON"),
        "episodes a string": ({"episodes": "x", **IDENTITY}, "records are a str, expected a list"),
        "no records": ({"agent": "random"}, "has no episode records"),
        "empty": ({"episodes": [], **IDENTITY}, "holds no episodes"),
        "record lacks keys": ({"episodes": [{"episode_id": 0}], **IDENTITY}, "has no success"),
        "older file": ({"episodes": good, "split": "test"}, "re-run python -m affnav_sb3.evaluate"),
        "other dataset": (
            {"episodes": good, "split": "test", "dataset": {"manifest_sha256": "b" * 64}},
            "come from different datasets",
        ),
        "other split": ({**IDENTITY, "split": "val", "episodes": good}, "b.json on val"),
        "other episodes": ({**IDENTITY, "episodes": other_start}, "not the same episodes"),
        "no shared": (
            {**IDENTITY, "episodes": [{**r, "episode_id": r["episode_id"] + 10} for r in good]},
            "share no episodes",
        ),
    }
    return good, cases


@pytest.mark.parametrize(
    "case",
    ["missing", "not json", "episodes a string", "no records", "empty", "record lacks keys",
     "older file", "other dataset", "other split", "other episodes", "no shared"],
)  # fmt: skip
def test_paired_cli_refuses_what_it_cannot_pair(case, tmp_path):
    from affnav_sb3.metrics import main

    good, cases = _bad_cases(tmp_path)
    content, message = cases[case]
    a = _write(tmp_path / "a.json", good)
    b = tmp_path / "b.json"
    if isinstance(content, dict):
        b.write_text(json.dumps(content))
    elif content.endswith(".json"):
        b = content
    else:
        b.write_text(content)
    with pytest.raises(SystemExit) as e:
        main([a, str(b)])
    text = str(e.value)
    assert text.startswith("error: ") and message in text and "\n" not in text
    if case not in ("other dataset", "other split", "other episodes", "no shared"):
        assert "b.json" in text or "nope.json" in text  # names the file


def test_paired_cli_seed_changes_the_monte_carlo_p_and_the_bootstrap(tmp_path, capsys):
    from affnav_sb3.metrics import main

    # 8 episodes per manipulation. B wins Heat's 8; A wins Cool's 8 and half of Wash: A − B =
    # (12 − 8) / 40 = +10 points, macro (−1 + 1 + 0.5) / 5 = +10 too.
    b = _records({m: [(m == "Heat", 5, 5)] * 8 for m in MANIPULATIONS})
    a = _records(
        {m: [(m == "Cool" or (m == "Wash" and k < 4), 5, 5) for k in range(8)]
         for m in MANIPULATIONS}
    )  # fmt: skip
    # Nine scenes of 4 or 5 episodes, not _records' three, whose few bootstrap values would
    # give one interval whatever the seed.
    a, b = ([{**r, "scene": f"S{r['episode_id'] % 9}_0"} for r in x] for x in (a, b))
    files = [_write(tmp_path / "a.json", a), _write(tmp_path / "b.json", b)]

    def run(*flags: str) -> str:
        main([*files, *flags])
        return capsys.readouterr().out

    default, one = run(), run("--seed", "1")
    assert run("--seed", "0") == default  # 0 is the default
    assert run("--seed", "1") == one  # a seed repeats itself
    # The per-episode p is drawn (10,000 flips) and the interval bootstrapped: the seed shows.
    lines = [line.split("; ") for line in (default + one).splitlines()]
    assert len(lines) == 8
    for m0, m1 in zip(lines[:4], lines[4:]):
        assert m0[0] == m1[0] and m0[0].endswith("A − B = +10.0 points over 40 shared episodes")
        assert m0[1] != m1[1]  # the p text
    assert any(m0[2] != m1[2] for m0, m1 in zip(lines[:4], lines[4:]))  # the CI text
    # Both estimate the exact p: 20 units of ±1 summing to 4 or more in size, 2 P(Bin(20,
    # 1/2) <= 8) = 0.5034; Monte Carlo s.e. 0.005.
    for m in (P_LINE.match(line) for line in (default + one).splitlines()):
        assert float(m[5]) == pytest.approx(0.5034, abs=0.02)

"""The benchmark preset and the balanced val/test episodes: what the files hold and the manifest."""

from __future__ import annotations

import json
import math
import shutil
from collections import Counter

import pytest

from affnav_sb3.collect import PRESETS, collect, preset_scenes
from affnav_sb3.dataset import store
from affnav_sb3.dataset.episodes import (
    EPISODES_VERSION,
    composition,
    fixed_episodes,
    grid_for,
    has_start,
    stratified_subset,
)
from affnav_sb3.planning import MANIPULATIONS


def _spread(counts) -> int:
    """max - min of some counts (0 for none)."""
    counts = list(counts)
    return max(counts) - min(counts) if counts else 0


def test_bench_is_the_floorplan_split_with_one_variant() -> None:
    bench, full = preset_scenes("bench"), preset_scenes("full")
    assert {fp for fp, _, _ in bench} == {fp for fp, _, _ in full}
    assert len(bench) == len({fp for fp, _, _ in bench}) == 4 * (20 + 5 + 5)
    per_split = Counter(split for _, _, split in bench)
    assert per_split == {"train": 80, "val": 20, "test": 20}


@pytest.mark.parametrize("preset", ["bench", "full"])
def test_benchmark_presets_budget_a_3_point_standard_error_per_manipulation(preset: str) -> None:
    per_manipulation = PRESETS[preset]["episodes"] // len(MANIPULATIONS)
    assert math.sqrt(0.25 / per_manipulation) <= 0.03  # the standard error of an SR of 50%


# ---------------------------------------------------------------- fixed_episodes, by hand
def _scene(name: str, floorplan: str, variant: int, affs: dict[str, str]) -> dict:
    """A scene record with ``affs`` (phrase -> manipulation) at a few target places each; the
    phrase "Cool all" covers every position, so it has no start."""
    n = grid_for(floorplan).n_positions
    targets = {a: list(range(n)) if a == "Cool all" else [k, k + 7] for k, a in enumerate(affs)}
    return {
        "scene": name,
        "floorplan": floorplan,
        "variant": variant,
        "positions": [[0.0, 0.0]] * n,
        "targets": targets,
        "affordance_pairs": {a: [m, a.split()[-1]] for a, m in affs.items()},
    }


# Heat in one scene (two affordances), Put in four scenes of two floorplans, Cool in two with one
# affordance each (and one without a start), Wash afforded nowhere.
SCENES = [
    _scene("FloorPlan1_0", "FloorPlan1", 0, {"Heat egg": "Heat", "Heat bread": "Heat"}),
    _scene("FloorPlan1_1", "FloorPlan1", 1, {"Put apple": "Put", "Cool all": "Cool"}),
    _scene("FloorPlan2_0", "FloorPlan2", 0, {"Put apple": "Put", "Put cup": "Put"}),
    _scene("FloorPlan2_1", "FloorPlan2", 1, {"Put cup": "Put", "Cool milk": "Cool"}),
    _scene("FloorPlan3_0", "FloorPlan3", 0, {"Put pan": "Put", "Cool milk": "Cool"}),
]
AFFORDANCES = ["Heat egg", "Heat bread", "Put apple", "Put cup", "Put pan", "Cool milk"]


@pytest.mark.parametrize("n", [3, 61, 300])
def test_fixed_episodes_balance_manipulations_scenes_and_affordances(n: int) -> None:
    eps = fixed_episodes(SCENES, AFFORDANCES + ["Cool all"], n, seed=5)
    assert [e["episode_id"] for e in eps] == list(range(n))
    per_manip = Counter(e["manipulation"] for e in eps)
    assert set(per_manip) <= {"Heat", "Put", "Cool"} and sum(per_manip.values()) == n
    assert _spread(per_manip[m] for m in ("Heat", "Put", "Cool")) <= 1
    # Every prefix of the file is balanced too (evaluate --episodes N reads a prefix).
    for k in range(1, n + 1):
        assert (
            _spread(Counter(e["manipulation"] for e in eps[:k]).get(m, 0) for m in per_manip) <= 1
        )
    for m in per_manip:
        offering = [
            s["scene"]
            for s in SCENES
            if any(p[0] == m and has_start(s, a) for a, p in s["affordance_pairs"].items())
        ]
        per_scene = Counter(e["scene"] for e in eps if e["manipulation"] == m)
        if per_manip[m] >= len(offering):
            assert set(per_scene) == set(offering), m
        assert _spread(per_scene.get(s, 0) for s in offering) <= 1, m
    for s in SCENES:  # within a scene, its affordances of a manipulation take turns
        for m in per_manip:
            here = Counter(
                e["affordance"] for e in eps if e["scene"] == s["scene"] and e["manipulation"] == m
            )
            assert _spread(here.values()) <= 1, (s["scene"], m)
    assert all(e["affordance"] != "Cool all" for e in eps)  # no start: never an episode


def test_fixed_episodes_are_seeded() -> None:
    a, b = (fixed_episodes(SCENES, AFFORDANCES, 40, seed=1) for _ in range(2))
    assert a == b
    assert a != fixed_episodes(SCENES, AFFORDANCES, 40, seed=2)


@pytest.mark.parametrize("seed", range(8))
def test_fixed_episodes_spread_over_floorplans_before_variants(seed: int) -> None:
    # Put: 4 scenes over 3 floorplans; with 3 episodes, each floorplan gets one. Several seeds:
    # the seeded floorplan order puts FloorPlan2 (two variants) last in some, where a scene
    # order that ignored floorplans or grouped a floorplan's variants could still pass.
    eps = fixed_episodes(SCENES, AFFORDANCES, 9, seed=seed)
    eps = [e for e in eps if e["manipulation"] == "Put"]
    assert len(eps) == 3
    assert sorted(e["floorplan"] for e in eps) == ["FloorPlan1", "FloorPlan2", "FloorPlan3"]


# ---------------------------------------------------------------- stratified_subset
def _file(per_manip: dict[str, int], scenes: int = 3) -> list[dict]:
    out = []
    for m, c in per_manip.items():
        out += [{"manipulation": m, "scene": f"S{k % scenes}"} for k in range(c)]
    return out


@pytest.mark.parametrize(
    "per_manip, n, expected",
    [
        ({m: 300 for m in MANIPULATIONS}, 200, {m: 40 for m in MANIPULATIONS}),
        # Put-heavy, as the old files: still equal shares.
        (
            {"Heat": 45, "Cool": 60, "Wash": 82, "Put": 497, "Store": 316},
            200,
            {m: 40 for m in MANIPULATIONS},
        ),
        (
            {"Heat": 25, "Cool": 37, "Wash": 82, "Put": 540, "Store": 316},
            200,
            {"Heat": 25, "Cool": 37, "Wash": 46, "Put": 46, "Store": 46},
        ),
        # Heat has only 3: the rest is shared by the others.
        (
            {"Heat": 3, "Cool": 50, "Wash": 50, "Put": 50, "Store": 50},
            20,
            {"Heat": 3, "Cool": 5, "Wash": 4, "Put": 4, "Store": 4},
        ),
    ],
)
def test_stratified_subset_takes_equal_shares(per_manip, n, expected) -> None:
    eps = _file(per_manip)
    picked = stratified_subset(eps, n)
    assert len(picked) == n and picked == sorted(set(picked))
    assert Counter(eps[k]["manipulation"] for k in picked) == expected
    for m in per_manip:  # scenes take turns within a manipulation
        assert (
            _spread(
                Counter(eps[k]["scene"] for k in picked if eps[k]["manipulation"] == m).values()
            )
            <= 1
        )


# ---------------------------------------------------------------- a built dataset
@pytest.mark.parametrize("split", ["val", "test"])
def test_built_episode_files_are_balanced_and_recorded(tiny_dataset, split: str) -> None:
    manifest = store.load_manifest(tiny_dataset)
    eps = store.read_jsonl(tiny_dataset, f"episodes/{split}.jsonl")
    assert len(eps) == PRESETS["tiny"]["episodes"]
    assert manifest["episodes_version"] == EPISODES_VERSION
    assert manifest["episodes"][split] == json.loads(json.dumps(composition(eps)))
    records = [store.read_json(tiny_dataset, f"scenes/{n}/scene.json") for n in manifest["scenes"]]
    records = [r for r in records if r["split"] == split]
    affs = {a["phrase"] for a in store.read_json(tiny_dataset, "affordances.json")["affordances"]}
    afforded = {
        m: {
            r["scene"]
            for r in records
            for a, p in r["affordance_pairs"].items()
            if p[0] == m and a in affs and has_start(r, a)
        }
        for m in MANIPULATIONS
    }
    available = [m for m in MANIPULATIONS if afforded[m]]
    per_manip = Counter(e["manipulation"] for e in eps)
    assert set(per_manip) == set(available) and len(available) >= 4
    assert _spread(per_manip.values()) <= 1
    for m in available:
        per_scene = Counter(e["scene"] for e in eps if e["manipulation"] == m)
        assert set(per_scene) == afforded[m], m  # every scene that affords it
        assert _spread(per_scene.values()) <= 1, m
    picked = [eps[k] for k in stratified_subset(eps, 20)]
    assert _spread(Counter(e["manipulation"] for e in picked).values()) <= 1
    assert {e["scene"] for e in picked} == {e["scene"] for e in eps}


def test_stale_episodes_are_refused_with_resume_and_resume_rewrites_them(
    tiny_dataset, tmp_path
) -> None:
    copy = tmp_path / "old"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("frames", "detections"))
    manifest = json.loads((copy / "manifest.json").read_text())
    for key in ("episodes_version", "episodes"):  # what a dataset of episodes version 1 lacks
        del manifest[key]
    (copy / "manifest.json").write_text(json.dumps(manifest))
    (copy / "episodes" / "val.jsonl").write_text("")
    with pytest.raises(store.DatasetError) as err:
        store.load_manifest(copy)
    text = str(err.value)
    assert "\n" not in text and "episodes of version 1" in text and "--resume" in text
    collect("tiny", copy, resume=True, quiet=True)  # every scene is kept: seconds
    assert (copy / "manifest.json").read_bytes() == (tiny_dataset / "manifest.json").read_bytes()

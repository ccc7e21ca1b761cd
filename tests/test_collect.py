"""Algorithm 1 and the dataset: determinism, resume, validity, negative and positive cases."""

from __future__ import annotations

import shutil

import pytest

from affnav_sb3.collect import UsageError, collect, preset_scenes
from affnav_sb3.dataset import store
from affnav_sb3.dataset.affordances import Affordance, candidate_affordances, parse_affordance
from affnav_sb3.dataset.mining import SceneMiner, tool_facts
from affnav_sb3.planning import Planner
from affnav_sb3.world.build import build_scene


def _records(root):
    m = store.load_manifest(root)
    return [store.read_json(root, f"scenes/{n}/scene.json") for n in m["scenes"]]


def test_affordance_list_counts(tiny_dataset):
    affs = store.read_json(tiny_dataset, "affordances.json")
    assert len(affs["affordances"]) >= 150
    assert all(n >= 12 for n in affs["per_manipulation"].values())
    assert set(affs["per_manipulation"]) == {"Heat", "Cool", "Wash", "Put", "Store"}


def test_unknown_affordance_names_close_matches():
    with pytest.raises(ValueError, match="heat bread"):
        parse_affordance("heat bred")
    assert parse_affordance("Heat  Bread") == Affordance("Heat", "Bread")
    assert len(candidate_affordances()) >= 150


def _dataset_copy(tiny_dataset, out):
    """The fixture's dataset files only: what collect writes (no frames, networks or rows)."""
    keep = ("scenes", "episodes", "manifest.json", "affordances.json", "graph.json")
    out.mkdir()
    for name in keep + (store.BUILD_SETTINGS,):
        src = tiny_dataset / name
        if src.is_dir():
            shutil.copytree(src, out / name)
        elif src.exists():
            shutil.copy2(src, out / name)
    return out


def _scene_stats(root):
    """Each finished scene's files: bytes, inode and mtime (a rewrite changes the last two)."""
    return {
        p.relative_to(root): (p.read_bytes(), p.stat().st_ino, p.stat().st_mtime_ns)
        for p in sorted((root / "scenes").glob("*/*"))
        if (p.parent / "DONE").is_file()
    }


@pytest.fixture
def mined(monkeypatch):
    """The scenes that collect mines (rather than keeps), in order."""
    import affnav_sb3.collect as collect_mod

    names, real = [], collect_mod.mine_scene

    def mine_scene(task):
        names.append(f"{task[0]}_{task[1]}")
        return real(task)

    monkeypatch.setattr(collect_mod, "mine_scene", mine_scene)
    return names


def test_interrupted_build_resumes_to_identical_dataset(tiny_dataset, tmp_path, mined):
    # What a build killed mid-way leaves: no manifest, finished scenes, one not started and one
    # half-written (its scene.json truncated, no DONE). The two smallest, to mine them quickly.
    out = _dataset_copy(tiny_dataset, tmp_path / "tiny")
    (out / "manifest.json").unlink()
    names = sorted(
        (p.name for p in (out / "scenes").iterdir()),
        key=lambda n: (out / "scenes" / n / "scene.json").stat().st_size,
    )
    gone, broken = names[:1], names[1]
    for n in gone:
        shutil.rmtree(out / "scenes" / n)
    (out / "scenes" / broken / "DONE").unlink()
    scene = out / "scenes" / broken / "scene.json"
    scene.write_bytes(scene.read_bytes()[: len(scene.read_bytes()) // 2])
    finished = _scene_stats(out)
    assert len({p.parts[1] for p in finished}) == len(names) - 2 >= 1
    collect("tiny", out, workers=1, resume=True, quiet=True)
    assert sorted(mined) == sorted([*gone, broken])  # only the incomplete scenes were rebuilt
    after = _scene_stats(out)
    assert {p: after[p] for p in finished} == finished  # finished scenes were not rewritten
    assert (out / "manifest.json").read_bytes() == (tiny_dataset / "manifest.json").read_bytes()
    for n in [*gone, broken]:
        src = tiny_dataset / "scenes" / n / "scene.json"
        assert (out / "scenes" / n / "scene.json").read_bytes() == src.read_bytes()


def test_not_empty_without_resume(tiny_dataset):
    with pytest.raises(UsageError, match="--resume"):
        collect("tiny", tiny_dataset, quiet=True)


def test_resume_of_a_complete_build_changes_nothing(tiny_dataset, tmp_path, mined):
    copy = _dataset_copy(tiny_dataset, tmp_path / "copy")
    before = {p.name: p.read_bytes() for p in copy.glob("*.json")}
    scenes = _scene_stats(copy)
    assert len(scenes) == 2 * len(store.load_manifest(copy)["scenes"])  # scene.json and DONE
    collect("tiny", copy, resume=True, quiet=True)
    assert mined == []  # every scene was complete: none is mined again
    assert _scene_stats(copy) == scenes  # nor rewritten
    assert {p.name: p.read_bytes() for p in copy.glob("*.json")} == before
    # A stray file, such as the classifier that training writes into the dataset, stays out of
    # the manifest: retraining it must not make the dataset count as corrupt.
    (copy / "manipulation_classifier.pt").write_bytes(b"weights")
    collect("tiny", copy, resume=True, quiet=True)
    assert (copy / "manifest.json").read_bytes() == before["manifest.json"]
    (copy / "manipulation_classifier.pt").write_bytes(b"retrained")
    store.load_manifest(copy)


def test_unknown_preset():
    from affnav_sb3.collect import PRESETS

    with pytest.raises(ValueError, match=f"valid presets: {', '.join(PRESETS)}$"):
        preset_scenes("huge")


def test_corrupt_scene_file_is_reported_by_name(tiny_dataset, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("frames"))
    scene = next((copy / "scenes").iterdir()) / "scene.json"
    scene.write_bytes(scene.read_bytes()[:-20])
    with pytest.raises(store.DatasetError, match=f"{scene.parent.name}.*affnav_sb3.collect"):
        store.load_manifest(copy)
    (copy / "manifest.json").write_text("{not json")
    with pytest.raises(store.DatasetError, match="corrupt"):
        store.load_manifest(copy)
    with pytest.raises(store.DatasetError, match="manifest.json missing"):
        store.load_manifest(tmp_path / "nowhere")


def test_mined_places_reexecute(tiny_dataset):
    import numpy as np

    rng = np.random.default_rng(0)
    planner = Planner()
    for rec in _records(tiny_dataset)[::3]:
        scene = build_scene(rec["floorplan"], rec["variant"])
        miner = SceneMiner(scene, planner)
        by_phrase = {a.phrase: a for a in miner.affordances}
        for phrase in rng.choice(sorted(rec["targets"]), size=4, replace=False):
            k = int(rng.choice(rec["targets"][phrase]))
            # Only the chosen place's view is rendered (the miner renders every place's), in the
            # scene as the miner saw it: before any plan moved an object.
            scene.restore(miner._initial)
            seen = scene.visible_objects(*rec["positions"][k])
            tools = sorted(i for i in seen if scene.objects[i].kind.is_tool)
            miner._exec_cache.clear()
            ok, _ = miner._afford(
                by_phrase[phrase],
                tools,
                [tool_facts(scene, i) for i in tools],
                tuple(rec["positions"][k]),
            )
            assert ok, (rec["scene"], phrase, k)
        scene.close()


def _types_at(rec, k):
    return {rec["objects_by_id"][i] for i in rec["visible"][k]}


def _index(rec):
    rec["objects_by_id"] = {o["id"]: o["type"] for o in rec["objects"]}
    return rec


def test_toaster_fridge_and_sink_places_afford(tiny_dataset):
    kitchens = [_index(r) for r in _records(tiny_dataset) if r["room_type"] == "Kitchen"]
    checked = {"heat bread": 0, "cool apple": 0, "wash mug": 0}
    for rec in kitchens:
        for k in range(len(rec["positions"])):
            seen = _types_at(rec, k)
            if "Toaster" in seen:
                checked["heat bread"] += 1
                assert k in rec["targets"]["heat bread"], (rec["scene"], k)
            if "Fridge" in seen:
                checked["cool apple"] += 1
                assert k in rec["targets"]["cool apple"], (rec["scene"], k)
            if {"SinkBasin", "Faucet"} <= seen:
                checked["wash mug"] += 1
                assert k in rec["targets"]["wash mug"], (rec["scene"], k)
    assert all(checked.values()), checked


def test_stove_without_pan_does_not_afford_heat_bread(tiny_dataset):
    """Places that see a StoveBurner but no Pan, Pot, Toaster or Microwave are never targets (in
    the mined kitchens, which have such places and targets of heat bread elsewhere)."""
    found = 0
    for rec in (_index(r) for r in _records(tiny_dataset) if r["room_type"] == "Kitchen"):
        targets = rec["targets"]["heat bread"]
        assert targets, rec["scene"]
        for k in range(len(rec["positions"])):
            types = _types_at(rec, k)
            if "StoveBurner" in types and not types & {"Pan", "Pot", "Toaster", "Microwave"}:
                found += 1
                assert k not in targets
    assert found > 0


def test_ray_runs_the_same_per_scene_task():
    pytest.importorskip("ray")
    import ray

    from affnav_sb3.collect import _run, mine_scene

    task = ("FloorPlan421", 0, "val")  # tiny's smallest scene
    try:
        (via_ray,) = list(_run([task], 1, "local"))
    finally:
        ray.shutdown()  # else its workers hold the cores for the rest of the session
    assert via_ray["record"] == mine_scene(task)["record"]


def test_seed_picks_other_variants_of_the_same_floorplans():
    # --seed reaches the build settings (tests/test_hardening.py refuses a resume under another
    # one); here, what it changes: the variants of every floorplan, none shared.
    first, other = preset_scenes("tiny", 0), preset_scenes("tiny", 3)
    assert [(fp, split) for fp, _, split in first] == [(fp, split) for fp, _, split in other]
    assert {v for _, v, _ in first}.isdisjoint({v for _, v, _ in other})


@pytest.mark.parametrize(
    "flags, rendered",
    [([], []), (["--frames"], [([64], 1)]), (["--frames", "64", "--workers", "2"], [([64], 2)])],
)
def test_frames_renders_the_sizes_asked_for(flags, rendered, tiny_dataset, tmp_path, monkeypatch):
    import affnav_sb3.collect as collect_mod

    copy = _dataset_copy(tiny_dataset, tmp_path / "copy")
    # The fixture's 64-px frames: verified, not rendered again (a render takes minutes).
    shutil.copytree(tiny_dataset / "frames", copy / "frames")
    before = sorted(p.name for p in (copy / "frames").iterdir())
    calls, real = [], collect_mod.render_frames
    monkeypatch.setattr(
        collect_mod,
        "render_frames",
        lambda root, sizes, workers=1: calls.append((sizes, workers)) or real(root, sizes, workers),
    )
    collect_mod.main(["--preset", "tiny", "--out", str(copy), "--resume", "--no-detector", *flags])
    assert calls == rendered
    assert sorted(p.name for p in (copy / "frames").iterdir()) == before


def test_frames_passes_every_size_on(tiny_dataset, tmp_path, monkeypatch):
    # Only what reaches render_frames is checked here: a new size takes minutes to render, and
    # render_frames itself is what the fixture's 64-px cache is built with.
    import affnav_sb3.collect as collect_mod

    copy = _dataset_copy(tiny_dataset, tmp_path / "copy")
    calls = []
    monkeypatch.setattr(collect_mod, "render_frames", lambda *a: calls.append(a[1:]))
    argv = ["--preset", "tiny", "--out", str(copy), "--resume", "--no-detector", "--workers", "2"]
    collect_mod.main([*argv, "--frames", "32", "64"])
    assert calls == [([32, 64], 2)]


class _Mined(Exception):
    """Raised by the stand-in for the scene runner: nothing is mined."""


@pytest.mark.parametrize(
    "flags, seed, ray",
    [([], 0, None), (["--seed", "3"], 3, None), (["--ray", "local"], 0, "local")],
)
def test_seed_and_ray_reach_the_scene_runner(flags, seed, ray, tmp_path, monkeypatch):
    # The scenes mined (--seed picks their variants) and where (--ray: a Ray cluster).
    import affnav_sb3.collect as collect_mod

    seen = {}

    def run(todo, workers, ray_address):
        seen.update(tasks=list(todo), ray=ray_address)
        raise _Mined
        yield  # a generator, as the real one

    monkeypatch.setattr(collect_mod, "_run", run)
    out = tmp_path / "data"
    with pytest.raises(_Mined):
        collect_mod.main(["--preset", "tiny", "--out", str(out), "--no-detector", *flags])
    # Seed 3's variants are not seed 0's (test_seed_picks_other_variants_of_the_same_floorplans).
    assert seen == {"tasks": preset_scenes("tiny", seed), "ray": ray}
    assert store.read_json(out, store.BUILD_SETTINGS)["seed"] == seed

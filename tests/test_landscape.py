"""The INTEXP interaction landscape: simulator-probed labels, the UNet, training and its CLI.

Only the scenes these tests use get a frame cache (a kitchen is labelled from live renders,
which equal the cache pixel for pixel, and that equality is checked on a small val scene), so
the module stays within about two minutes on the 2-core machine.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch as th

from affnav_sb3.dataset import landscape_labels as L
from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.dataset.store import frame_paths, sha256_file
from affnav_sb3.perception import landscape as LS
from affnav_sb3.world.build import build_scene


@pytest.fixture(scope="module")
def records(tiny_dataset):
    train = L.scene_records(tiny_dataset, "train")
    val = L.scene_records(tiny_dataset, "val")
    kitchen = next(r for r in train if r["room_type"] == "Kitchen")
    small_val = min(val, key=lambda r: len(r["positions"]))
    return kitchen, small_val


@pytest.fixture(scope="module")
def cached_val(tiny_dataset, records):
    """Render the frame cache of the smallest val scene (as the env's cache backend does)."""
    from affnav_sb3.dataset.detections import detector_for_scene
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.frames import CacheBackend

    rec = records[1]
    if not frame_paths(tiny_dataset, rec["scene"], L.FRAME_SIZE)[3].is_file():
        data = Dataset.load(tiny_dataset)
        CacheBackend(
            tiny_dataset, 64, lambda r: detector_for_scene(r, data.tools), show_progress=False
        ).build(rec)
    return rec


@pytest.fixture(scope="module")
def kitchen_set(tiny_dataset, records):
    return L.sample_landscape(
        tiny_dataset,
        "train",
        64,
        seed=3,
        scenes=[records[0]["scene"]],
        source="live",
        progress=False,
    )


def test_channel_names_agree() -> None:
    assert L.INTERACTIONS == LS.INTERACTIONS
    assert len(L.INTERACTIONS) == 7


def test_labels_deterministic_and_consistent(tiny_dataset, records, kitchen_set) -> None:
    again = L.sample_landscape(
        tiny_dataset,
        "train",
        64,
        seed=3,
        scenes=[records[0]["scene"]],
        source="live",
        progress=False,
    )
    assert np.array_equal(again.labels, kitchen_set.labels)
    assert np.array_equal(again.valid, kitchen_set.valid)
    assert np.array_equal(again.states, kitchen_set.states)

    rec = records[0]
    scene = build_scene(rec["floorplan"], rec["variant"])
    grid = grid_for(rec["floorplan"])
    ch = {n: k for k, n in enumerate(L.INTERACTIONS)}
    took = 0
    for k, s in enumerate(kitchen_set.states):
        inst = scene.render(grid.agent_state(int(s)), 64).instance
        lab = kitchen_set.labels[k]
        # background is never labelled, and only object pixels are valid
        assert not lab[:, inst < 0].any()
        assert np.array_equal(kitchen_set.valid[k], inst >= 0)
        for i in np.unique(inst[inst >= 0]):
            kind = scene.objects[i].kind
            on = lab[:, inst == i]
            assert (on == on[:, :1]).all(), "an object's pixels share one label"
            got = {n for n, c in ch.items() if on[c, 0]}
            if "take" in got:
                assert kind.pickupable
                took += 1
            if got & {"open", "close"}:
                assert kind.openable
            if got & {"toggle_on", "toggle_off"}:
                assert kind.toggleable
            if "put" in got:
                assert kind.receptacle is not None
            if "slice" in got:
                assert kind.slices_into is not None
    assert took > 0, "some pickupable object in reach is labelled take"
    share = kitchen_set.stats()["positive_share_of_object_pixels"]
    assert share["put"] > 0 and share["open"] + share["close"] > 0
    scene.close()


def test_fridge_in_reach_is_labelled_open_or_close(records) -> None:
    rec = records[0]
    scene = build_scene(rec["floorplan"], rec["variant"])
    grid = grid_for(rec["floorplan"])
    fridge = next(o.id for o in scene.objects if o.type == "Fridge")
    prober = L.InteractionProber(scene, rec["visible"], np.asarray(rec["positions"]))
    pos = min(
        (k for k, seen in enumerate(rec["visible"]) if fridge in seen),
        key=lambda k: scene.distance_to(fridge, *grid.positions[k]),
    )
    for s in grid.states_at([pos]):
        inst = scene.render(grid.agent_state(int(s)), 64).instance
        if (inst == fridge).any():
            break
    else:
        pytest.fail("the Fridge is in O(p) but in no frame at p")
    here = tuple(float(v) for v in grid.positions[pos])
    labels, valid = L.label_frame(inst, prober.outcomes(here, np.unique(inst[inst >= 0])))
    mask = inst == fridge
    oc = labels[[L.INTERACTIONS.index("open"), L.INTERACTIONS.index("close")]][:, mask]
    assert oc.any(axis=0).all()
    assert valid[mask].all() and not valid[inst < 0].any()
    scene.close()


def test_probing_leaves_world_unchanged_and_is_order_free(records) -> None:
    rec = records[0]
    grid = grid_for(rec["floorplan"])
    scene = build_scene(rec["floorplan"], rec["variant"])
    # The prober seeds O(p) from the record: it must be what the scene itself computes.
    for k in range(0, grid.n_positions, max(grid.n_positions // 5, 1)):
        x, z = grid.positions[k]
        assert scene.visible_objects(float(x), float(z), static=True) == frozenset(
            rec["visible"][k]
        )
    n = len(scene.objects)
    views = [grid.agent_state(int(s)) for s in range(0, grid.n_states, grid.n_states // 6)]
    before = L.world_digest(scene)
    renders = [scene.render(v, 64).rgb for v in views]
    prober = L.InteractionProber(scene, rec["visible"], np.asarray(rec["positions"]))
    positions = range(0, grid.n_positions, max(grid.n_positions // 25, 1))
    forward = {}
    for k in positions:
        here = tuple(float(v) for v in grid.positions[k])
        forward[k] = prober.outcomes(here, sorted(rec["visible"][k]))
    assert any(any(b for b in out.values()) for out in forward.values())
    assert prober.probes > 0
    assert L.world_digest(scene, n) == before
    assert all(o.position[2] < -1 and o.parent is None for o in scene.objects[n:])
    for v, rgb in zip(views, renders):
        assert np.array_equal(scene.render(v, 64).rgb, rgb)
    scene.close()

    fresh = build_scene(rec["floorplan"], rec["variant"])
    other = L.InteractionProber(fresh)  # no seeded O(p), reversed order
    for k in reversed(list(positions)):
        here = tuple(float(v) for v in grid.positions[k])
        assert other.outcomes(here, sorted(rec["visible"][k], reverse=True)) == forward[k]
    fresh.close()


def test_cache_labels_equal_live_labels(tiny_dataset, cached_val) -> None:
    a = L.label_scene(tiny_dataset, cached_val, 24, seed=1, source="cache")
    b = L.label_scene(tiny_dataset, cached_val, 24, seed=1, source="live")
    assert np.array_equal(a.frames, b.frames)
    assert np.array_equal(a.labels, b.labels)
    assert np.array_equal(a.valid, b.valid)


def test_model_shapes_and_input_types() -> None:
    th.manual_seed(0)
    model = LS.LandscapeUNet().eval()
    x = th.randint(0, 256, (2, 3, 64, 64), dtype=th.uint8)
    with th.no_grad():
        logits = model(x)
        maps, logits2 = model.forward_maps(x.float() / 255.0)
        probs = model.landscape(x)
    assert logits.shape == (2, 7, 64, 64)
    assert th.allclose(logits, logits2, atol=1e-5)
    assert [m.shape[-1] for m in maps] == [16, 8, 4, 2]
    assert probs.min() >= 0 and probs.max() <= 1


def test_training_and_checkpoint_roundtrip(tiny_dataset, cached_val, kitchen_set, tmp_path):
    val = L.sample_landscape(
        tiny_dataset, "val", 32, seed=4, scenes=[cached_val["scene"]], progress=False
    )
    model, metrics = LS.train_landscape(
        kitchen_set.frames,
        kitchen_set.labels,
        kitchen_set.valid,
        val.frames,
        val.labels,
        val.valid,
        epochs=1,
        batch_size=8,
        lr=5e-3,
        progress=False,
    )
    assert metrics["train_loss_after"] < metrics["train_loss_before"]
    assert set(metrics["val_ap"]) == set(L.INTERACTIONS)
    path = LS.save_landscape(model, tmp_path / "landscape.pt", metrics)
    again = LS.load_landscape(path)
    x = th.as_tensor(val.frames[:4])
    with th.no_grad():
        assert th.equal(model.landscape(x), again.landscape(x))
    payload = LS.load_landscape_checkpoint(path)
    assert payload["format"] == LS.CHECKPOINT_FORMAT
    assert payload["metrics"]["n_train"] == 64
    with pytest.raises(ValueError, match="not an interaction-landscape"):
        th.save({"format": "other"}, tmp_path / "x.pt")
        LS.load_landscape_checkpoint(tmp_path / "x.pt")


def test_frozen_encoder_from_classifier(kitchen_set, tmp_path) -> None:
    from affnav_sb3.perception.manipulation import random_classifier, save_classifier

    clf = random_classifier(5)
    path = save_classifier(clf, tmp_path / "clf.pt")
    model, metrics = LS.train_landscape(
        kitchen_set.frames[:16],
        kitchen_set.labels[:16],
        kitchen_set.valid[:16],
        kitchen_set.frames[16:24],
        kitchen_set.labels[16:24],
        kitchen_set.valid[16:24],
        epochs=1,
        batch_size=8,
        encoder=path,
        progress=False,
    )
    assert metrics["frozen_encoder"] and metrics["encoder"] == sha256_file(path)
    for k, v in clf.backbone.state_dict().items():
        assert th.equal(model.encoder.state_dict()[k], v), k
    assert not any(p.requires_grad for p in model.encoder.parameters())
    LS.save_landscape(model, tmp_path / "ls.pt")
    assert LS.load_landscape(tmp_path / "ls.pt").frozen_encoder


def test_cli_rejects_bad_input(tiny_dataset, tmp_path) -> None:
    from affnav_sb3.perception.train_landscape import main

    out = str(tmp_path / "x.pt")
    with pytest.raises(SystemExit) as e:
        main(["--dataset", str(tiny_dataset), "--out", out, "--epochs", "0"])
    msg = str(e.value.code)
    assert msg.startswith("error: --epochs must be >= 1") and "\n" not in msg
    with pytest.raises(SystemExit) as e:
        main(["--dataset", str(tiny_dataset), "--out", out, "--frames", "-3"])
    assert str(e.value.code).startswith("error: --frames must be >= 1")
    run = subprocess.run(
        [sys.executable, "-m", "affnav_sb3.perception.train_landscape"]
        + ["--dataset", str(tmp_path / "nope"), "--out", out],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: no dataset at")


def test_the_checkpoint_is_the_same_bytes_from_a_dataset_at_another_path(tiny_dataset, tmp_path):
    """Runs record a frozen network by SHA-256: trained from the same data at another path (a
    moved dataset, another machine), the landscape checkpoint must be the same file."""
    from affnav_sb3.perception.train_landscape import main

    # A real copy (hard links: no bytes copied), not a symlink, which resolves to one path.
    alias = tmp_path / "elsewhere"
    shutil.copytree(
        tiny_dataset, alias, copy_function=os.link, ignore=shutil.ignore_patterns("*.lock")
    )
    small = ["--frames", "8", "--val-frames", "4", "--epochs", "1", "--batch-size", "4", "--quiet"]
    for root, name in ((tiny_dataset, "a.pt"), (alias, "b.pt")):
        main(["--dataset", str(root), "--out", str(tmp_path / name), *small])
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    payload = th.load(tmp_path / "a.pt", weights_only=True)
    assert payload["metrics"]["dataset_manifest_sha256"] == sha256_file(
        tiny_dataset / "manifest.json"
    )
    # The sizes asked for (the defaults: 3000 / 600 frames, 5 epochs, 32 a batch): 8 and 4
    # frames, 2 each of the 4 train scenes and 1 of each val scene, and ceil(8 / 4) = 2 steps
    # in the one epoch (one step of 32).
    m = payload["metrics"]
    assert (m["n_train"], m["n_val"], m["epochs"], len(m["history"])) == (8, 4, 1, 1)
    assert len(m["step_losses"]) == 2


def test_cli_encoder_freezes_the_classifiers_backbone(tiny_dataset, tmp_path):
    from affnav_sb3.perception.manipulation import random_classifier, save_classifier
    from affnav_sb3.perception.train_landscape import main

    clf = random_classifier(5)
    path = save_classifier(clf, tmp_path / "clf.pt")
    small = ["--frames", "8", "--val-frames", "4", "--epochs", "1", "--batch-size", "4", "--quiet"]
    main(["--dataset", str(tiny_dataset), "--out", str(tmp_path / "ls.pt"), *small])
    main(
        ["--dataset", str(tiny_dataset), "--out", str(tmp_path / "frozen.pt"), *small]
        + ["--encoder", str(path)]
    )
    trained, frozen = (LS.load_landscape(tmp_path / n) for n in ("ls.pt", "frozen.pt"))
    assert frozen.frozen_encoder and not trained.frozen_encoder
    assert LS.load_landscape_checkpoint(tmp_path / "frozen.pt")["metrics"]["encoder"] == (
        sha256_file(path)
    )
    for k, v in clf.backbone.state_dict().items():
        assert th.equal(frozen.encoder.state_dict()[k], v), k
    assert not th.equal(trained.encoder.stem[0].weight, clf.backbone.stem[0].weight)


#: A tqdm bar's left part ("interaction landscape:  50%|"); the per-epoch log lines have none.
BAR = re.compile(r"\d+%\|")


def test_cli_lr_and_seed_change_the_weights_and_quiet_hides_the_bars(
    tiny_dataset, tmp_path, capsys
):
    from affnav_sb3.perception.train_landscape import main

    def trained(name: str, *extra: str) -> tuple[dict, dict, str]:
        # One train and one val frame, one step: well under a second a run.
        small = ["--frames", "1", "--val-frames", "1", "--epochs", "1", "--batch-size", "1"]
        main(["--dataset", str(tiny_dataset), "--out", str(tmp_path / name), *small, *extra])
        payload = LS.load_landscape_checkpoint(tmp_path / name)
        return payload["state_dict"], payload["metrics"], capsys.readouterr().err

    quiet, quiet_m, quiet_err = trained("quiet.pt", "--quiet")
    loud, _, loud_err = trained("loud.pt")
    fast, _, _ = trained("lr.pt", "--quiet", "--lr", "0.05")  # 25 times the default 2e-3
    other, other_m, _ = trained("seed.pt", "--quiet", "--seed", "1")
    assert BAR.search(loud_err) and not BAR.search(quiet_err)
    assert "landscape labels (train)" in loud_err  # the labelling bar too

    def same(a: dict, b: dict) -> bool:
        return all(th.equal(a[k], b[k]) for k in a)

    # --quiet changes nothing else; --lr the one step's size; --seed the frame drawn (its scene's
    # states are drawn by the seed) and the initialisation.
    assert same(quiet, loud) and not same(quiet, fast) and not same(quiet, other)
    assert (quiet_m["seed"], other_m["seed"]) == (0, 1)

"""scripts/frozen_signals.py: the ROC AUC, and the script end to end on the tiny dataset."""

from __future__ import annotations

import importlib.util
import json
from itertools import product
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch as th

spec = importlib.util.spec_from_file_location(
    "frozen_signals", Path(__file__).parents[1] / "scripts" / "frozen_signals.py"
)
frozen_signals = importlib.util.module_from_spec(spec)
spec.loader.exec_module(frozen_signals)


def _pairwise_auc(scores, labels):
    pos, neg = scores[labels], scores[~labels]
    return np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p, n in product(pos, neg)])


@pytest.mark.parametrize("seed", range(5))
def test_roc_auc_equals_the_pairwise_definition_with_ties(seed):
    rng = np.random.default_rng(seed)
    scores = rng.integers(0, 6, 40).astype(float)  # many ties
    labels = rng.random(40) < 0.3
    assert frozen_signals.roc_auc(scores, labels) == pytest.approx(_pairwise_auc(scores, labels))


def test_roc_auc_bounds_and_degenerate_labels():
    y = np.array([False, False, True, True])
    assert frozen_signals.roc_auc(np.array([0.1, 0.2, 0.8, 0.9]), y) == 1.0
    assert frozen_signals.roc_auc(np.array([0.9, 0.8, 0.2, 0.1]), y) == 0.0
    assert np.isnan(frozen_signals.roc_auc(np.arange(3.0), np.ones(3, bool)))


def test_script_scores_every_state_of_the_split_for_each_manipulation(
    tiny_dataset, frozen_nets, tmp_path, monkeypatch
):
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.landscape_labels import INTERACTIONS, load_scene_frames
    from affnav_sb3.perception.landscape import LandscapeUNet, save_landscape
    from affnav_sb3.perception.manipulation import load_classifier, predict_scores
    from affnav_sb3.planning.problem import MANIPULATIONS

    save_landscape(LandscapeUNet(), tmp_path / "landscape.pt")
    # The landscape's maps as the script computed them, with the frames it passed (one call per
    # scene, in manifest order): a second pass of the UNet would double the test's time.
    maps_seen = []
    real = frozen_signals.predict_landscape

    def recording(net, frames):
        maps = real(net, frames)
        maps_seen.append((np.array(frames), maps.numpy()))
        return maps

    monkeypatch.setattr(frozen_signals, "predict_landscape", recording)
    out = tmp_path / "auc.json"
    split = "test"  # the default
    frozen_signals.main(
        ["--dataset", str(tiny_dataset), "--landscape", str(tmp_path / "landscape.pt")]
        + ["--classifier", str(frozen_nets["classifier"]), "--out", str(out)]
    )
    assert json.loads(out.read_text())["split"] == split
    auc = json.loads(out.read_text())["auc"]
    data = Dataset.load(tiny_dataset)
    test = {n: data.scenes[n] for n in data.manifest["scenes"] if data.scenes[n]["split"] == split}
    assert test  # the tiny dataset has scenes of both splits
    assert set(auc) == {man for s in test.values() for man, _ in s["affordance_pairs"].values()}
    classifier = load_classifier(frozen_nets["classifier"])
    assert len(maps_seen) == len(test)
    p_of, peak_of = {}, {}  # each test scene's level states, position-major
    for (n, s), (frames, maps) in zip(test.items(), maps_seen, strict=True):
        rgb, _ = load_scene_frames(tiny_dataset, n)
        positions = np.arange(len(s["positions"]))
        level = (positions[:, None] * 4 + np.arange(4)) * 3 + 1  # horizon 0 of (-30, 0, 30)
        assert np.array_equal(frames, rgb[level.ravel()]), n
        p_of[n] = predict_scores(classifier, frames)
        # A channel's score is its highest mean over a 16 x 16 grid of blocks (torch's own pool:
        # the untrained UNet's near-ties would rank another float summation order differently).
        pooled = th.nn.functional.adaptive_avg_pool2d(th.from_numpy(maps), 16)
        peak_of[n] = pooled.amax(dim=(2, 3)).numpy()
    for m, row in auc.items():
        # By hand: a scene's positions are its targets of m's affordances; each position is 4
        # level states (one per rotation), position-major in the frame cache.
        places = {
            n: {
                t
                for a, (man, _) in s["affordance_pairs"].items()
                if man == m
                for t in s["targets"][a]
            }
            for n, s in test.items()
        }
        places = {n: p for n, p in places.items() if p}
        n_pos = sum(len(test[n]["positions"]) for n in places)
        assert row["states"] == 4 * n_pos
        assert row["target_share"] == pytest.approx(sum(map(len, places.values())) / n_pos)
        assert 0 < row["target_share"] < 1
        # The classifier's column is its P_m over exactly those states and labels.
        labels = np.concatenate(
            [
                np.repeat(np.isin(np.arange(len(test[n]["positions"])), sorted(p)), 4)
                for n, p in places.items()
            ]
        )
        # The classifier's column is its P_m over exactly those states and labels...
        scores = np.concatenate([p_of[n][:, MANIPULATIONS.index(m)] for n in places])
        want = frozen_signals.roc_auc(scores, labels)
        assert row["classifier"] == pytest.approx(want, abs=1e-9), m
        # ...and each landscape column is its own channel's peak over the same states.
        for i, channel in enumerate(INTERACTIONS):
            peaks = np.concatenate([peak_of[n][:, i] for n in places])
            want = frozen_signals.roc_auc(peaks, labels)
            assert row[f"landscape/{channel}"] == pytest.approx(want, abs=1e-9), (m, channel)


def test_split_flag_scores_that_splits_scenes_only(
    tiny_dataset, frozen_nets, tmp_path, monkeypatch
):
    """``--split val`` scores the val scenes, each once, and nothing else (the scores themselves
    are the test above's; here a spy stands in for the networks, which the flag does not touch)."""
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.perception.landscape import LandscapeUNet, save_landscape

    scored = []

    def spy(dataset, scene, name, landscape, classifier):
        scored.append(name)
        n = 4 * len(scene["positions"])
        labels = {m: np.arange(n) % 2 == 0 for m, _ in scene["affordance_pairs"].values()}
        scores = {f"landscape/{c}": np.zeros(n) for c in frozen_signals.INTERACTIONS}
        return scores | {f"classifier/{m}": np.zeros(n) for m in labels}, labels

    monkeypatch.setattr(frozen_signals, "scene_scores", spy)
    save_landscape(LandscapeUNet(), tmp_path / "landscape.pt")
    out = tmp_path / "auc.json"
    frozen_signals.main(
        ["--dataset", str(tiny_dataset), "--landscape", str(tmp_path / "landscape.pt")]
        + ["--classifier", str(frozen_nets["classifier"]), "--out", str(out), "--split", "val"]
    )
    data = Dataset.load(tiny_dataset)
    val = [n for n in data.manifest["scenes"] if data.scenes[n]["split"] == "val"]
    assert val and scored == val
    result = json.loads(out.read_text())
    assert result["split"] == "val"
    assert set(result["auc"]) == {
        m for n in val for m, _ in data.scenes[n]["affordance_pairs"].values()
    }


@pytest.mark.parametrize(
    "flags, message",
    [
        ([], "No dataset at {p}/nowhere (manifest.json missing)"),
        (
            ["--dataset", "{p}/data"],
            "--landscape {p}/data/landscape.pt: no such file; give a checkpoint of "
            "affnav_sb3.perception.train_landscape (default: DATASET/landscape.pt)",
        ),
        (
            ["--dataset", "{p}/data", "--landscape", "{p}/nets/other.pt"],
            "--classifier {p}/data/manipulation_classifier.pt: no such file; give a checkpoint "
            "of affnav_sb3.perception.train_manipulation",
        ),
        (
            ["--dataset", "{p}/data", "--landscape", "{p}/nets/other.pt"]
            + ["--classifier", "{p}/nets/other.pt", "--out", "{p}/missing/auc.json"],
            "--out {p}/missing/auc.json: its folder {p}/missing does not exist",
        ),
        (
            ["--dataset", "{p}/data", "--landscape", "{p}/nets/other.pt"]
            + ["--classifier", "{p}/nets/other.pt", "--out", "{p}/auc.json"],
            "{p}/nets/other.pt is not an interaction-landscape checkpoint",
        ),
    ],
    ids=["no dataset", "no landscape", "no classifier", "no out folder", "not a landscape"],
)
def test_bad_input_is_one_line_before_any_state_is_scored(flags, message, tmp_path, monkeypatch):
    # A stand-in dataset of one test scene (the real loader for any other folder), and a
    # checkpoint of no network of ours.
    data = SimpleNamespace(
        root=tmp_path / "data", manifest={"scenes": ["S"]}, scenes={"S": {"split": "test"}}
    )
    real = frozen_signals.Dataset.load

    def load(path):
        return data if Path(path) == data.root else real(path)

    monkeypatch.setattr(frozen_signals, "Dataset", SimpleNamespace(load=load))

    def scored(*args):
        raise AssertionError("a state was scored")

    monkeypatch.setattr(frozen_signals, "scene_scores", scored)
    (tmp_path / "nets").mkdir()
    th.save({"format": "other"}, tmp_path / "nets" / "other.pt")
    argv = ["--dataset", "{p}/nowhere", *flags]  # a later --dataset wins
    with pytest.raises(SystemExit) as e:
        frozen_signals.main([a.format(p=tmp_path) for a in argv])
    code = e.value.code  # the message (a missing dataset's goes on with how to build one)
    assert code.startswith(f"error: {message.format(p=tmp_path)}") and "\n" not in code, code
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["nets", "other.pt"]  # nothing written

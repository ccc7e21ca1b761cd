"""scripts/frozen_signals.py: the ROC AUC, and the script end to end on the tiny dataset."""

from __future__ import annotations

import importlib.util
import json
from itertools import product
from pathlib import Path

import numpy as np
import pytest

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
    tiny_dataset, frozen_nets, tmp_path
):
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.landscape_labels import load_scene_frames
    from affnav_sb3.perception.landscape import LandscapeUNet, save_landscape
    from affnav_sb3.perception.manipulation import load_classifier, predict_scores
    from affnav_sb3.planning.problem import MANIPULATIONS

    save_landscape(LandscapeUNet(), tmp_path / "landscape.pt")
    out = tmp_path / "auc.json"
    split = "test"  # the default
    frozen_signals.main(
        ["--dataset", str(tiny_dataset), "--landscape", str(tmp_path / "landscape.pt")]
        + ["--classifier", str(frozen_nets["classifier"]), "--out", str(out)]
    )
    assert json.loads(out.read_text())["split"] == split
    auc = json.loads(out.read_text())["auc"]
    data = Dataset.load(tiny_dataset)
    test = {n: s for n, s in data.scenes.items() if s["split"] == split}
    assert test  # the tiny dataset has scenes of both splits
    assert set(auc) == {man for s in test.values() for man, _ in s["affordance_pairs"].values()}
    classifier = load_classifier(frozen_nets["classifier"])
    p_of = {}  # the classifier's P of each test scene's level states, position-major
    for n, s in test.items():
        rgb, _ = load_scene_frames(tiny_dataset, n)
        positions = np.arange(len(s["positions"]))
        level = (positions[:, None] * 4 + np.arange(4)) * 3 + 1  # horizon 0 of (-30, 0, 30)
        p_of[n] = predict_scores(classifier, np.ascontiguousarray(rgb[level.ravel()]))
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
        scores, labels = [], []
        for n, p in places.items():
            scores.append(p_of[n][:, MANIPULATIONS.index(m)])
            labels.append(np.repeat(np.isin(np.arange(len(test[n]["positions"])), sorted(p)), 4))
        want = frozen_signals.roc_auc(np.concatenate(scores), np.concatenate(labels))
        assert row["classifier"] == pytest.approx(want, abs=1e-9), m
        assert 0 <= row["landscape/put"] <= 1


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

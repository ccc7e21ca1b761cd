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


def test_script_scores_every_test_state_of_each_manipulation(tiny_dataset, frozen_nets, tmp_path):
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.perception.landscape import LandscapeUNet, save_landscape

    save_landscape(LandscapeUNet(), tmp_path / "landscape.pt")
    out = tmp_path / "auc.json"
    frozen_signals.main(
        ["--dataset", str(tiny_dataset), "--landscape", str(tmp_path / "landscape.pt")]
        + ["--classifier", str(frozen_nets["classifier"]), "--out", str(out)]
    )
    auc = json.loads(out.read_text())["auc"]
    data = Dataset.load(tiny_dataset)
    test = [s for s in data.scenes.values() if s["split"] == "test"]
    assert set(auc) == {man for s in test for man, _ in s["affordance_pairs"].values()}
    for m, row in auc.items():
        scenes = [
            s
            for s in data.scenes.values()
            if s["split"] == "test" and any(man == m for man, _ in s["affordance_pairs"].values())
        ]
        assert row["states"] == sum(4 * len(s["positions"]) for s in scenes)
        assert 0 < row["target_share"] < 1
        assert 0 <= row["classifier"] <= 1 and 0 <= row["landscape/put"] <= 1

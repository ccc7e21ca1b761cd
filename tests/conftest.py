"""Shared fixtures: one tiny dataset per test session (built with the real collect command)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from affnav_sb3.collect import collect
    from affnav_sb3.perception import train_detector

    root = tmp_path_factory.mktemp("data") / "tiny"
    collect("tiny", root, workers=2, quiet=True)
    # The env's default detections are a learned detector's stored rows: a small one here (the
    # real command, a few seconds), so that every env test reads them as users' envs do.
    train_detector.main(
        ["--dataset", str(root), "--out", str(root / "detector.pt"), "--backbone", "none"]
        + ["--train-frames", "96", "--val-frames", "48", "--epochs", "1", "--no-progress"]
        + ["--num-threads", "1"]
    )
    return root


#: The smallest real training of a frozen network (seconds on tiny data).
TINY_TRAIN = ["--epochs", "1", "--train-frames", "96", "--val-frames", "48", "--no-progress"]


@pytest.fixture(scope="session")
def frozen_nets(tiny_dataset, tmp_path_factory) -> dict[str, Path]:
    """A trained manipulation classifier and generic encoder of the tiny dataset (tiny runs)."""
    from affnav_sb3.perception import train_encoder, train_manipulation

    out = tmp_path_factory.mktemp("frozen")
    paths = {"classifier": out / "clf.pt", "encoder": out / "enc.pt"}
    train_manipulation.main(
        ["--dataset", str(tiny_dataset), "--out", str(paths["classifier"])] + TINY_TRAIN
    )
    train_encoder.main(
        ["--dataset", str(tiny_dataset), "--out", str(paths["encoder"])] + TINY_TRAIN
    )
    return paths

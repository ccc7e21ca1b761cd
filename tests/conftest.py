"""Shared fixtures: one tiny dataset per test session (built with the real collect command)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from affnav_sb3.configs import preset_budget

os.environ.setdefault("OMP_NUM_THREADS", "1")
# Two xdist workers share two cores, and a test's train call runs torch on its --num-threads (2):
# spinning OpenMP threads then wait on each other for whole time slices (the suite took 967 s with
# them, 550 s without). Passive threads sleep instead. Subprocesses inherit both.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


#: The fixture's small learned detector (a test that retrains it with these gets its bytes).
TINY_DETECTOR = [*preset_budget("tiny", "detector"), "--no-progress", "--num-threads", "2"]


def build_tiny(root: Path) -> Path:
    """The tiny dataset with the real collect command, plus a small learned detector: the env's
    default detections are its stored rows (the real command, a few seconds), so that every env
    test reads them as users' envs do."""
    from affnav_sb3.collect import collect
    from affnav_sb3.dataset.frames import render_frames
    from affnav_sb3.perception import train_detector

    collect("tiny", root, workers=2, quiet=True)
    render_frames(root, [64], workers=2)  # what train_detector would render on one core
    train_detector.main(
        ["--dataset", str(root), "--out", str(root / "detector.pt"), *TINY_DETECTOR]
    )
    return root


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """One tiny dataset per test run. The suite runs in pytest-xdist workers (``-n 2``): the
    first worker to need it builds it once, beside the workers' temporary folders and under a
    lock, and each works on its own copy. With ``AFFNAV_TEST_TINY=PATH`` (local runs; CI leaves
    it unset) it is built once at PATH and kept."""
    import shutil

    from affnav_sb3.atomic import build_lock

    root = tmp_path_factory.mktemp("data") / "tiny"
    kept = os.environ.get("AFFNAV_TEST_TINY")
    if not kept and "PYTEST_XDIST_WORKER" not in os.environ:
        return build_tiny(root)
    shared = Path(kept) if kept else tmp_path_factory.getbasetemp().parent / "tiny"
    with build_lock(f"{shared}.lock"):
        if not (shared / "detector.pt").is_file():
            shutil.rmtree(shared, ignore_errors=True)
            build_tiny(shared)
    shutil.copytree(shared, root, ignore=shutil.ignore_patterns("features", "*.lock"))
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

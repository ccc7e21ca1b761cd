"""Shared fixtures: one tiny dataset per test session (built with the real collect command)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from affnav_sb3.collect import collect

    root = tmp_path_factory.mktemp("data") / "tiny"
    collect("tiny", root, workers=2, quiet=True)
    return root

"""The options of the frozen networks' trainers (train_manipulation and train_encoder, one CLI)
each change what they say."""

from __future__ import annotations

import re

import pytest
import torch as th

from affnav_sb3.perception import train_encoder, train_manipulation
from affnav_sb3.perception.manipulation import load_checkpoint, load_classifier

#: A tqdm bar's left part ("manipulation classifier:  50%|"); the per-epoch log lines have none.
BAR = re.compile(r"\d+%\|")

#: One frame of each of the tiny dataset's 4 train and 4 val scenes: about a second a run.
SMALLEST = ["--epochs", "1", "--train-frames", "4", "--val-frames", "4"]


@pytest.mark.parametrize("name", ["classifier", "encoder"])
def test_the_frame_counts_are_the_ones_asked_for(frozen_nets, name):
    # conftest's TINY_TRAIN: --train-frames 96 / --val-frames 48 over 4 train and 4 val scenes,
    # 24 and 12 frames each; the defaults (12000 / 3000) would take 750 per scene or all states.
    metrics = load_checkpoint(frozen_nets[name])["metrics"]
    assert (metrics["n_train"], metrics["n_val"], metrics["epochs"]) == (96, 48, 1)


@pytest.mark.parametrize(
    "cli", [train_manipulation, train_encoder], ids=["manipulation", "encoder"]
)
def test_seed_changes_the_weights_and_no_progress_hides_the_bar(
    cli, tiny_dataset, tmp_path, capsys
):
    def trained(name: str, *extra: str) -> tuple[dict, str]:
        out = tmp_path / name
        cli.main(["--dataset", str(tiny_dataset), "--out", str(out), *SMALLEST, *extra])
        return load_classifier(out).state_dict(), capsys.readouterr().err

    loud, loud_err = trained("loud.pt")
    quiet, quiet_err = trained("quiet.pt", "--no-progress")
    other, _ = trained("seed1.pt", "--no-progress", "--seed", "1")
    assert BAR.search(loud_err) and not BAR.search(quiet_err)
    name = "manipulation classifier" if cli is train_manipulation else "generic encoder"
    assert f"{name}: " in loud_err  # the bar names the network it trains
    # Seed 0 twice (the bar changes nothing else) gives the same weights; seed 1 other frames
    # and another initialisation.
    assert all(th.equal(loud[k], quiet[k]) for k in loud)
    assert not all(th.equal(loud[k], other[k]) for k in loud)

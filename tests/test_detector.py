"""The learned tool detector: decoding, metrics, training, its CLI and the env's option."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_DETECTOR

import affnav_sb3  # noqa: F401  (registers the envs)
from affnav_sb3.dataset.detections import instance_boxes
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.learned_detections import detections_dir
from affnav_sb3.perception import train_detector
from affnav_sb3.perception.detector import (
    ToolDetector,
    coco_metrics,
    detector_loss,
    load_detector,
    row_metrics,
    save_detector,
)

TOOLS = ["Microwave", "Toaster", "Pan"]


def _fixed_outputs(model: ToolDetector, heat: th.Tensor, box: th.Tensor) -> None:
    model.forward = lambda x: (heat, box)  # decoding only: the network is not under test here


def test_rows_keep_the_highest_confidence_box_per_type_and_drop_low_scores():
    model = ToolDetector(TOOLS).eval()
    heat = th.full((1, 3, 16, 16), -10.0)
    heat[0, 0, 2, 3] = 1.0  # two Microwave peaks: the stronger one at (row 8, col 10) wins
    heat[0, 0, 8, 10] = 3.0
    heat[0, 0, 8, 11] = 2.5  # the strong peak's neighbour: not a local maximum, never listed
    heat[0, 1, 5, 5] = -4.0  # Toaster below the 0.05 score threshold: absent
    box = th.zeros((1, 4, 16, 16))  # centre offset 0.5 (sigmoid 0), size e^0 = 1 cell
    _fixed_outputs(model, heat, box)
    rows = model.rows(th.zeros((1, 3, 64, 64), dtype=th.uint8))[0].numpy()
    assert rows[0, 0] == pytest.approx(1 / (1 + np.exp(-3.0)), rel=1e-5)
    np.testing.assert_allclose(rows[0, 1:], [10 / 16, 8 / 16, 11 / 16, 9 / 16], atol=1e-6)
    assert not rows[1].any() and not rows[2].any()
    dets = model.detections(th.zeros((1, 3, 64, 64), dtype=th.uint8), k=2)[0]
    assert list(dets[0]) == [0, 0]  # the two Microwave peaks, in order; not the neighbour
    np.testing.assert_allclose(dets[1], 1 / (1 + np.exp(-np.array([3.0, 1.0]))), rtol=1e-5)


def test_coco_metrics_perfect_shifted_and_missed():
    gts = [(np.array([0, 1]), np.array([[0.1, 0.1, 0.5, 0.5], [0.6, 0.6, 0.9, 0.9]]))]
    perfect = [(np.array([0, 1]), np.array([0.9, 0.8]), gts[0][1].copy())]
    m = coco_metrics(perfect, gts, 3)
    assert np.allclose(m["ap"][:2], 1.0) and np.isnan(m["ap"][2]).all()
    assert np.allclose(m["recall50"][:2], 1.0) and list(m["n_gt"]) == [1, 1, 0]
    shifted = [(np.array([0]), np.array([0.9]), np.array([[0.15, 0.1, 0.55, 0.5]]))]
    m = coco_metrics(shifted, gts, 3)  # IoU 0.78: a hit at 0.5-0.75, a miss above
    assert m["ap"][0, 0] == 1.0 and m["ap"][0, -1] == 0.0
    assert m["ap"][1, 0] == 0.0 and m["recall50"][1] == 0.0  # the Toaster was missed


def test_row_metrics_count_hits_misses_and_false_positives():
    truth = np.zeros((2, 3, 5), np.float32)
    truth[:, 0] = [1, 0.1, 0.1, 0.5, 0.5]
    pred = truth.copy()
    pred[1, 0] = 0  # missed in frame 1
    pred[0, 2] = [0.4, 0.7, 0.7, 0.9, 0.9]  # a Pan that is not there
    m = row_metrics(pred, truth)
    assert m["recall50"][0] == 0.5 and m["reported"][0] == 0.5
    assert m["false_positive"][2] == 0.5 and np.isnan(m["recall50"][2])


def test_instance_boxes_drop_slivers_and_non_tools():
    inst = np.full((8, 8), -1, np.int16)
    inst[1:4, 2:6] = 0  # a tool, 12 pixels
    inst[6, 6] = 1  # a tool, 1 pixel
    inst[5:7, 0:2] = 2  # not a tool
    rows, boxes = instance_boxes(inst, np.array([4, 7, -1]), min_pixels=4)
    assert list(rows) == [4] and boxes.tolist() == [[2, 1, 6, 4]]


def test_training_steps_lower_the_loss_on_fixed_frames(tiny_dataset):
    th.manual_seed(0)
    data = train_detector.DetectionSet(tiny_dataset, "train", 32, 0, 4)
    model = ToolDetector(data.tools)
    opt = th.optim.AdamW(model.parameters(), lr=3e-3)
    idx = np.arange(32)
    pos, kind, box = data.objects(idx, np.zeros(32, bool))
    losses = []
    for _ in range(25):
        heat, reg = model(data.frames[idx])
        loss = sum(detector_loss(heat, reg, pos, kind, box, 64))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses[::5]


def _cli(dataset: Path, out: Path, *extra: str) -> list[str]:
    return [
        "--dataset", str(dataset), "--out", str(out), "--backbone", "none", "--train-frames",
        "64", "--val-frames", "32", "--no-progress", "--num-threads", "1", *extra,
    ]  # fmt: skip


#: A tqdm bar's left part ("detector:  50%|"); the per-epoch log lines have no "%|".
BAR = re.compile(r"\d+%\|")


def test_a_killed_training_resumes_to_the_uninterrupted_weights(
    tiny_dataset, tmp_path, monkeypatch, capsys
):
    whole = tmp_path / "whole.pt"
    # This one run shows its bars (no --no-progress): the bar is there without the flag.
    loud = [a for a in _cli(tiny_dataset, whole, "--epochs", "2") if a != "--no-progress"]
    train_detector.main([*loud, "--no-precompute"])
    assert BAR.search(capsys.readouterr().err)
    calls = {"n": 0}
    real = train_detector.evaluate

    def dies_in_epoch_two(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    cut = tmp_path / "cut.pt"
    monkeypatch.setattr(train_detector, "evaluate", dies_in_epoch_two)
    with pytest.raises(KeyboardInterrupt):
        train_detector.main(_cli(tiny_dataset, cut, "--epochs", "2", "--no-precompute"))
    assert (tmp_path / "cut.pt.partial").is_file() and not cut.exists()
    resumed = {"n": 0}

    def counted(*a, **k):
        resumed["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(train_detector, "evaluate", counted)
    train_detector.main(_cli(tiny_dataset, cut, "--epochs", "2", "--no-precompute"))
    # Epoch 2 and the final report only: a restart from scratch would evaluate epoch 1 again
    # (and, seeded, reach the same bytes, so the bytes alone cannot tell a resume).
    assert resumed["n"] == calls["n"] == 2
    assert not (tmp_path / "cut.pt.partial").exists()
    assert not BAR.search(capsys.readouterr().err)  # the cut and resumed runs: --no-progress
    # --no-precompute: no stored rows of either (conftest's detector.pt, trained without the
    # flag, has its folder in the same dataset).
    assert detections_dir(tiny_dataset, tiny_dataset / "detector.pt").is_dir()
    assert not detections_dir(tiny_dataset, whole).exists()
    assert not detections_dir(tiny_dataset, cut).exists()
    a, b = load_detector(whole).state_dict(), load_detector(cut).state_dict()
    assert all(th.equal(a[k], b[k]) for k in a)
    assert cut.read_bytes() == whole.read_bytes()  # so the SHA-256 that rows are keyed by, too
    report = json.loads(cut.with_suffix(".json").read_text())
    assert {"map50", "map", "per_type", "key_tool_recall50", "rows"} <= set(report)
    assert [h["epoch"] for h in report["history"]] == [1, 2]
    # --train-frames 64 / --val-frames 32 over 4 train and 4 val scenes: 16 and 8 frames each
    # (the defaults, 30000 / 3000, would take every train state and 750 of each val scene).
    assert (report["train_frames"], report["val_frames"]) == (64, 32)
    assert cut.with_suffix(".png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def base_detector(tiny_dataset, tmp_path_factory) -> Path:
    """One detector of _cli's settings and the defaults (1 epoch) that the options change."""
    base = tmp_path_factory.mktemp("detector") / "base.pt"
    train_detector.main(_cli(tiny_dataset, base, "--epochs", "1", "--no-precompute"))
    return base


@pytest.mark.parametrize(
    "extra, same",
    [
        (["--seed", "0"], True),
        (["--seed", "1"], False),
        (["--backbone", "ENCODER"], False),
        (["--batch-size", "32"], False),  # two steps over the 64 frames, not one of 64
        (["--lr", "0.02"], False),  # ten times the default peak (0.002)
    ],
)
def test_seed_backbone_batch_size_and_lr_shape_the_training(
    tiny_dataset, frozen_nets, base_detector, tmp_path, extra, same
):
    from affnav_sb3.perception.detector import load_detector_checkpoint
    from affnav_sb3.perception.manipulation import checkpoint_sha256

    other = tmp_path / "other.pt"
    extra = [str(frozen_nets["encoder"]) if a == "ENCODER" else a for a in extra]
    # _cli's --backbone none comes first: a later --backbone replaces it.
    train_detector.main(_cli(tiny_dataset, other, "--epochs", "1", "--no-precompute", *extra))
    # The weights, not the files: a checkpoint records its config, so the bytes of two runs
    # differ whenever a flag's value does, whatever the training did with it.
    a, b = load_detector(base_detector).state_dict(), load_detector(other).state_dict()
    assert all(th.equal(a[k], b[k]) for k in a) is same
    config = load_detector_checkpoint(other)["metrics"]["config"]
    want = {"seed": 0, "batch_size": 64, "lr": 0.002, "backbone_sha256": None}  # the defaults
    if extra[0] == "--backbone":
        want["backbone_sha256"] = checkpoint_sha256(frozen_nets["encoder"])
    else:
        key = extra[0][2:].replace("-", "_")
        want[key] = type(want[key])(extra[1])
    assert {k: config[k] for k in want} == want


def test_no_precompute_skips_storing_the_detections(tiny_dataset, tmp_path, monkeypatch):
    """On a trained ``--out`` (no training), the command only stores its rows: the flag skips
    that."""
    import shutil

    for name in ("detector.pt", "detector.pt.sha256"):
        shutil.copy(tiny_dataset / name, tmp_path / name)
    stored = []
    # A spy: the real rows of this checkpoint are in the dataset already (conftest's).
    monkeypatch.setattr(
        train_detector, "write_detections", lambda d, ckpt, *a: stored.append(ckpt) or tmp_path
    )
    argv = ["--dataset", str(tiny_dataset), "--out", str(tmp_path / "detector.pt")]
    argv += ["--no-progress", "--num-threads", "1"]
    train_detector.main(argv)
    assert stored == [tmp_path / "detector.pt"]
    train_detector.main([*argv, "--no-precompute"])
    assert stored == [tmp_path / "detector.pt"]  # not called again


def _run_cli(args: list[str]) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "affnav_sb3.perception.train_detector", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


def _retagged(src: Path, dst: Path, **change) -> Path:
    payload = th.load(src, weights_only=True)
    th.save({**payload, **change}, dst)
    return dst


@pytest.mark.parametrize(
    "change, message",
    [
        (None, "no detector checkpoint"),
        ({"tools": ["Microwave"]}, "was trained for 1 tool types"),
        ({"manifest_sha256": "0" * 64}, "was trained on another version of"),
        ({"format": "something.else"}, "is not a tool-detector checkpoint"),
    ],
    ids=["missing", "other-tools", "other-dataset-version", "not-a-detector"],
)
def test_bad_checkpoints_get_one_line(change, message, tiny_dataset, tmp_path):
    from affnav_sb3.dataset.learned_detections import LearnedDetections

    path = tmp_path / "det.pt"
    if change is None:
        with pytest.raises(ValueError, match=message) as e:
            LearnedDetections(Dataset.load(tiny_dataset), path)
        assert "\n" not in str(e.value) and str(path) in str(e.value)
        return
    _retagged(tiny_dataset / "detector.pt", path, **change)
    if "tools" in change:  # one case as users meet it: a fresh interpreter, no traceback
        out = _run_cli(_cli(tiny_dataset, path))
        assert out.returncode != 0 and "Traceback" not in out.stderr
        line = out.stderr.strip().splitlines()[-1]
    else:  # the others in this process (any exception but the exit fails the test)
        with pytest.raises(SystemExit) as e:
            train_detector.main(_cli(tiny_dataset, path))
        line = str(e.value.code)
    assert line.startswith("error: ") and "\n" not in line
    assert message in line and str(path) in line


def test_stored_rows_are_the_detectors_output_on_each_frame(tiny_dataset):
    from affnav_sb3.dataset.learned_detections import BATCH

    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val").unwrapped
    model = load_detector(tiny_dataset / "detector.pt")
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        # Recomputed on the batch that stored it: another batch size can flip an arg-max between
        # two cells of near-equal heat in the last float bit.
        rgb = env.backend._load(env.scene)[0]
        start = env.state - env.state % BATCH
        rows = model.rows(th.from_numpy(np.array(rgb[start : start + BATCH])))
        assert np.array_equal(obs["rgb"], rgb[env.state])
        np.testing.assert_allclose(obs["detections"], rows[env.state - start].numpy(), atol=1e-6)
        # Real rows, not zeros that would match a recomputation that also gives zeros: some tool
        # type is reported, each reported row with a box of positive size.
        det = obs["detections"]
        seen = det[:, 0] > 0
        assert (
            seen.any()
            and (det[seen, 3] > det[seen, 1]).all()
            and (det[seen, 4] > det[seen, 2]).all()
        )
        obs, *_ = env.step(env.action_space.sample())


def test_each_detector_option_changes_the_detections(tiny_dataset):
    def first(**kw):
        env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", **kw)
        return env.reset(seed=0)[0]["detections"]

    gt, learned = first(detector="gt"), first()
    noisy = first(detector="noisy", detector_noise={"miss_rate": 1.0})
    assert set(np.unique(gt[:, 0])) <= {0.0, 1.0} and gt[:, 0].any()
    assert not np.array_equal(gt, learned)
    assert not noisy.any()
    assert np.array_equal(learned, first(detector="learned"))  # "learned" is the default


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(detector="yolo"), "Unknown detector 'yolo'; valid: learned, gt, noisy"),
        (dict(detector="gt", detector_noise={"miss_rate": 0.1}), "detector_noise needs"),
        (dict(detector="gt", detector_checkpoint="x.pt"), "detector_checkpoint needs"),
        (dict(detector_checkpoint="/nonexistent/det.pt"), "no detector checkpoint"),
    ],
)
def test_bad_detector_options(kwargs, message, tiny_dataset):
    with pytest.raises(ValueError, match=message):
        gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, **kwargs)


def test_a_retrained_checkpoint_without_rows_is_not_read(tiny_dataset, tmp_path):
    other = save_detector(ToolDetector(Dataset.load(tiny_dataset).tools), tmp_path / "new.pt")
    assert not detections_dir(tiny_dataset, other).exists()
    with pytest.raises(ValueError, match="no stored detections of .*new.pt"):
        gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, detector_checkpoint=other)


def test_train_records_its_detector_and_evaluate_and_resume_follow_it(
    tiny_dataset, tmp_path, monkeypatch
):
    import yaml

    from affnav_sb3.dataset.learned_detections import checkpoint_sha
    from affnav_sb3.evaluate import ModelAgent, evaluate
    from affnav_sb3.models import UsageError
    from affnav_sb3.train import build_parser, train

    def run(logs: Path, *extra: str) -> Path:
        argv = ["--algo", "a2c", "--extractor", "rgb", "--dataset", str(tiny_dataset)]
        argv += ["--classifier", "none", "--encoder", "none", "--features", "live"]
        argv += ["-n", "64", "--n-envs", "2", "--eval-freq", "-1", "--save-freq", "32"]
        argv += ["-params", "n_steps:16", "--no-progress", "-f", str(logs), *extra]
        return Path(train(build_parser().parse_args(argv))["run"])

    gt, learned = run(tmp_path / "gt", "--detector", "gt"), run(tmp_path / "learned")
    assert yaml.safe_load((gt / "config.yml").read_text())["detector"] == {"detector": "gt"}
    record = yaml.safe_load((learned / "config.yml").read_text())["detector"]
    assert record["detector"] == "learned"
    assert record["sha256"] == checkpoint_sha(tiny_dataset / "detector.pt")
    assert ModelAgent(gt / "final_model.zip").detector == {"detector": "gt"}
    assert ModelAgent(learned / "final_model.zip").detector["detector"] == "learned"
    # evaluate builds its envs with the detector each model was trained with.
    made, make = [], gym.make
    monkeypatch.setattr(gym, "make", lambda *a, **k: made.append(k) or make(*a, **k))
    res = evaluate(str(gt / "final_model.zip"), "val", tiny_dataset, episodes=2)
    assert len(res["records"]) == 2
    assert made and {k["detector"] for k in made} == {"gt"}
    made.clear()
    evaluate(str(learned / "final_model.zip"), "val", tiny_dataset, episodes=1)
    assert made and {k["detector"] for k in made} == {"learned"}
    want = (tiny_dataset / "detector.pt").resolve()
    assert {Path(k["detector_checkpoint"]).resolve() for k in made} == {want}
    with pytest.raises(UsageError, match="was started with --detector gt; pass that"):
        run(tmp_path / "gt", "--resume", "--detector", "noisy")  # another detector is refused
    # With no --detector, a resume continues with the one the run started with.
    resumed = run(tmp_path / "gt", "--resume", "-n", "96")
    assert resumed == gt
    assert ModelAgent(gt / "final_model.zip").detector == {"detector": "gt"}


@pytest.mark.parametrize(
    "extra, message",
    [
        (
            ["--epochs", "2"],
            "--epochs 2: .* is trained \\(its epochs is 1\\) and is never retrained",
        ),
        (["--lr", "0.5"], "--lr 0.5: .* is trained \\(its lr is"),
        (["--seed", "3"], "--seed 3: .* is trained \\(its seed is 0\\)"),
        (["--backbone", "DETECTOR"], "--backbone .*: .* is trained \\(its backbone_sha256 is None"),
        ([*TINY_DETECTOR], None),  # the options it was trained with: reused
        ([], None),  # no training option: reused, and no backbone needed
    ],
)
def test_a_trained_detector_refuses_other_training_options(tiny_dataset, tmp_path, extra, message):
    """A trained ``--out`` is reused, never retrained: options that it was not trained with would
    be ignored, so they are refused before anything runs."""
    import shutil

    for name in ("detector.pt", "detector.pt.sha256"):
        shutil.copy(tiny_dataset / name, tmp_path / name)
    before = (tmp_path / "detector.pt").read_bytes()
    argv = ["--dataset", str(tiny_dataset), "--out", str(tmp_path / "detector.pt")]
    argv += ["--no-precompute", "--no-progress", "--num-threads", "1"]
    argv += [str(tiny_dataset / "detector.pt") if a == "DETECTOR" else a for a in extra]
    if message is None:
        train_detector.main(argv)
    else:
        with pytest.raises(SystemExit, match=message) as err:
            train_detector.main(argv)
        assert "\n" not in str(err.value)
    assert (tmp_path / "detector.pt").read_bytes() == before


@pytest.mark.parametrize("trained", [True, False], ids=["already trained", "trains"])
def test_the_detector_cli_leaves_the_callers_thread_count(
    tiny_dataset, tmp_path, monkeypatch, trained
):
    """``train --detector auto`` runs the detector CLI in-process: its ``--num-threads`` must not
    become the run's (it once turned ``train --num-threads 1`` into 2 threads), whether it finds
    the detector trained or trains it. Its training does run on ``--num-threads``."""
    import shutil

    out = tmp_path / "detector.pt"
    if trained:
        for name in ("detector.pt", "detector.pt.sha256"):
            shutil.copy(tiny_dataset / name, tmp_path / name)
    threads, real = [], train_detector.train

    def counted(*a, **k):
        threads.append(th.get_num_threads())
        return real(*a, **k)

    monkeypatch.setattr(train_detector, "train", counted)
    before = th.get_num_threads()
    # Three counts told apart: training on 2 (the default) or 3 (the caller's) would be an
    # ignored --num-threads 1, and 1 after it the option's count kept. Nothing runs on the 3.
    th.set_num_threads(3)
    try:
        argv = ["--dataset", str(tiny_dataset), "--out", str(out), "--no-precompute"]
        train_detector.main([*argv, *TINY_DETECTOR, "--num-threads", "1"])
        assert th.get_num_threads() == 3
        assert threads == ([] if trained else [1])  # no training when trained
    finally:
        th.set_num_threads(before)
    report = json.loads((tmp_path / "detector.json").read_text())
    assert 0 <= report["map50"] <= 1 and report["val_frames"] > 0

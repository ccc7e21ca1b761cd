"""The README's smaller claims about the env and the command-line tools: the 200-step living-room
limit, ``noisy`` at the measured rates, and the success paths of ``features``, ``plots`` and
``world.show`` (one subprocess per command, as users run them)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import affnav_sb3  # noqa: F401  (registers the env ids)

REPO = Path(__file__).resolve().parent.parent


def _cli(module: str, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    return out


def _png(path: Path) -> np.ndarray:
    import matplotlib.image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= 100 and img.std() > 0.01  # not blank
    return img


def _scene_of(dataset: Path, room: str) -> str:
    from affnav_sb3.dataset.folder import Dataset

    data = Dataset.load(dataset)
    return next(
        n for n, r in data.scenes.items() if r["split"] == "train" and r["room_type"] == room
    )


@pytest.mark.parametrize("room, limit", [("LivingRoom", 200), ("Kitchen", 100), ("Bedroom", 100)])
def test_episodes_are_truncated_at_the_protocols_limit(room, limit, tiny_dataset) -> None:
    env = gym.make(
        "AffNav/AffordanceNav-v0", dataset=tiny_dataset, scenes=[_scene_of(tiny_dataset, room)]
    )
    base = env.unwrapped
    for seed in (0, 1):
        env.reset(seed=seed)
        assert base.scene["room_type"] == room
        steps, trunc = 0, False
        while not trunc:
            _, _, term, trunc, info = env.step(1)  # rotating never ends an episode by itself
            steps += 1
            assert not term
        assert steps == limit and info["path_length"] == limit and not info["is_success"]


def test_noisy_defaults_to_the_measured_rates(tiny_dataset) -> None:
    from affnav_sb3.dataset.detections import DetectorNoise

    measured = json.loads((REPO / "results" / "detector" / "detector.json").read_text())["rows"]
    shipped = json.loads(
        (REPO / "affnav_sb3" / "dataset" / "data" / "detector_noise.json").read_text()
    )
    # The shipped rates are the report's, rounded to three places.
    assert shipped["miss_rate"] == round(measured["miss_rate"], 3)
    assert shipped["false_positive_rate"] == round(measured["false_positive_rate"], 3)
    assert shipped["box_jitter"] == round(measured["corner_error_sd"], 3)
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", detector="noisy")
    rates = {k: v for k, v in shipped.items() if not k.startswith("_")}
    assert env.unwrapped.noise == DetectorNoise(**rates)
    # And the env draws at those rates: misses of present tools, reports of absent ones.
    gt = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", detector="gt")
    present = missed = absent = reported = 0
    for k in range(min(60, len(env.unwrapped.episodes))):
        env.reset(seed=k, options={"episode_id": k})
        gt.reset(seed=k, options={"episode_id": k})
        rng = np.random.default_rng(k)
        for _ in range(10):
            a = int(rng.integers(5))  # never Done: the two walk the same states
            noisy, truth = env.step(a)[0]["detections"], gt.step(a)[0]["detections"]
            here = truth[:, 0] > 0
            present += here.sum()
            missed += (noisy[here, 0] == 0).sum()
            absent += (~here).sum()
            reported += (noisy[~here, 0] > 0).sum()
    assert present > 500 and absent > 500
    assert abs(missed / present - rates["miss_rate"]) < 0.04
    assert abs(reported / absent - rates["false_positive_rate"]) < 0.04


def test_features_command_builds_the_models_tables(
    tiny_dataset, tmp_path, monkeypatch, capsys
) -> None:
    from affnav_sb3.train import main

    main(
        [
            *("--dataset", str(tiny_dataset), "-f", str(tmp_path), "-n", "32", "--n-envs", "2"),
            *("--eval-freq", "-1", "--save-freq", "-1", "--no-progress", "--features", "live"),
            *("--extractor", "rgb", "--encoder", "none", "-params", "n_steps:16"),
        ]
    )
    model = tmp_path / "a2c" / "AffNav-AffordanceNav-v0_1" / "final_model.zip"
    # The rgb ablation reads one frozen network, the untrained encoder (the cheapest table).
    out = _cli("affnav_sb3.features", "--model", str(model), timeout=900)
    lines = [line for line in out.stdout.splitlines() if " frames x " in line]
    assert [line.split(":")[0] for line in lines] == ["encoder"]
    for line in lines:
        folder = Path(line.rsplit(" in ", 1)[1])
        assert folder.is_dir() and list(folder.glob("*.npy")), line
        assert int(line.split(": ")[1].split(" frames")[0]) > 0, line
    # --dataset: another dataset's tables (a hard-linked copy), attached without computing them.
    from affnav_sb3 import features

    other = tmp_path / "other"
    shutil.copytree(
        tiny_dataset, other, copy_function=os.link, ignore=shutil.ignore_patterns("features")
    )
    built, attach = [], features.attach
    monkeypatch.setattr(
        features,
        "attach",
        lambda ext, dataset, size, progress, build, dtype: (
            built.append(Path(dataset)) or attach(ext, dataset, size, progress, (), dtype)
        ),
    )
    features.main(["--model", str(model), "--dataset", str(other)])
    (line,) = [line for line in capsys.readouterr().out.splitlines() if " frames x " in line]
    assert built == [other]
    assert Path(line.rsplit(" in ", 1)[1]).is_relative_to(other.resolve())


def test_plots_draws_a_learning_curve(tmp_path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    np.savez(
        run / "evaluations.npz",
        timesteps=np.array([100, 200, 300]),
        success_rate=np.array([0.1, 0.3, 0.4]),
        spl=np.array([0.05, 0.1, 0.2]),
    )
    ref = tmp_path / "random.json"
    ref.write_text(json.dumps({"agent": "random", "summary": {"all": {"sr": 0.05, "spl": 0.02}}}))
    out = _cli(
        "affnav_sb3.plots", str(run), "--reference", str(ref), "--out", str(tmp_path / "c.png")
    )
    assert f"wrote {tmp_path / 'c.png'}" in out.stdout
    _png(tmp_path / "c.png")


def test_plots_reference_lines_are_the_reference_agents_sr(tmp_path, monkeypatch, capsys) -> None:
    from affnav_sb3 import plots

    drawn = []
    monkeypatch.setattr(plots, "learning_curve", lambda run, out, refs: drawn.append(refs) or out)
    run = tmp_path / "run"
    run.mkdir()
    np.savez(run / "evaluations.npz", timesteps=[1], success_rate=[0.1], spl=[0.0])
    refs = []
    for agent, sr in (("random", 0.05), ("forward", 0.12), ("random", 0.07)):
        refs.append(tmp_path / f"{agent}{len(refs)}.json")
        refs[-1].write_text(json.dumps({"agent": agent, "summary": {"all": {"sr": sr}}}))
    plots.main([str(run), "--reference", *map(str, refs[:2]), "--out", str(tmp_path / "c.png")])
    assert drawn == [{"random": 0.05, "forward": 0.12}]
    with pytest.raises(SystemExit):
        plots.main([str(run), "--reference", *map(str, refs), "--out", str(tmp_path / "c.png")])
    assert "a second results.json of agent 'random'" in capsys.readouterr().err


def test_world_show_writes_the_map_and_views(tmp_path) -> None:
    out = _cli("affnav_sb3.world.show", "FloorPlan1", "--variant", "0", "--out", str(tmp_path))
    assert "wrote" in out.stdout
    _png(tmp_path / "map.png")
    views = _png(tmp_path / "views.png")
    assert views.shape[1] > views.shape[0]  # 2 rows of 4 views

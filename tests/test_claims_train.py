"""The README's claims about training, each run at a tiny budget through the CLI (``main``):
reproducibility across processes, ``--resume`` dropping the killed stretch's evaluations, model
selection on the stratified val subset, the OBJNAVIGATION and INTEXP extractors end to end,
``git_commit`` in ``config.yml``, ``time/env_steps_per_s`` and evaluation leaving the training
RNG alone."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml

RUN = "AffNav-AffordanceNav-v0_1"
UNTRAINED = ["--classifier", "none", "--encoder", "none"]


def _args(dataset: Path, logs: Path, n: int = 64, *extra: str) -> list[str]:
    return [
        *("--dataset", str(dataset), "-f", str(logs), "-n", str(n), "--n-envs", "2"),
        *("--eval-freq", "32", "--eval-episodes", "2", "--save-freq", "-1", "--no-progress"),
        *("--features", "live", "--num-threads", "1", "-params", "n_steps:16", *extra),
    ]


def _train(dataset: Path, logs: Path, n: int = 64, *extra: str) -> Path:
    from affnav_sb3.train import main

    main(_args(dataset, logs, n, *extra))
    return logs / "a2c" / RUN


def _params(path: Path) -> dict[str, th.Tensor]:
    from affnav_sb3.models import load_model

    return load_model(path).policy.state_dict()


def _assert_same_params(a: Path, b: Path) -> None:
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys()
    for k in pa:
        assert th.equal(pa[k], pb[k]), k


def _evaluations(run: Path) -> dict[str, np.ndarray]:
    with np.load(run / "evaluations.npz") as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def base_run(tiny_dataset, tmp_path_factory) -> Path:
    """One tiny run: 128 steps, evaluated every 32 (so past SB3's 50-call speed window)."""
    return _train(tiny_dataset, tmp_path_factory.mktemp("base"), 128, *UNTRAINED)


def test_training_reproduces_across_two_processes(tiny_dataset, tmp_path) -> None:
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "affnav_sb3.train", *_args(tiny_dataset, tmp_path / k)]
            + UNTRAINED,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        for k in ("a", "b")
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    a, b = (tmp_path / k / "a2c" / RUN for k in ("a", "b"))
    for name in ("final_model.zip", "best_model.zip"):
        _assert_same_params(a / name, b / name)
    ea, eb = _evaluations(a), _evaluations(b)
    assert ea.keys() == eb.keys() and len(ea["timesteps"]) == 2
    for k in ea:
        np.testing.assert_array_equal(ea[k], eb[k], err_msg=k)


def test_resume_drops_the_killed_stretchs_evaluations(tiny_dataset, tmp_path) -> None:
    from affnav_sb3.train import main

    args = _args(tiny_dataset, tmp_path, 128, *UNTRAINED, "--save-freq", "32")
    main(args)
    run = tmp_path / "a2c" / RUN
    first = _evaluations(run)
    assert first["timesteps"].tolist() == [32, 64, 96, 128]
    # As if killed just after the step-64 checkpoint: the evaluations at 96 and 128 were
    # written, their checkpoints and the final model were not.
    for p in [*run.glob("checkpoints/model_*_steps.zip"), run / "final_model.zip"]:
        if p.name.startswith("final") or int(p.stem.split("_")[1]) > 64:
            p.unlink()
    main([*args[: args.index("-n") + 1], "160", *args[args.index("-n") + 2 :], "--resume"])
    after = _evaluations(run)
    assert after["timesteps"].tolist() == [32, 64, 96, 128, 160]  # strictly increasing
    for k in first:  # the evaluations before the checkpoint are kept as they were
        np.testing.assert_array_equal(after[k][:2], first[k][:2], err_msg=k)


def test_eval_callback_uses_the_stratified_subset_and_picks_best_on_it(
    tiny_dataset, tmp_path, monkeypatch
) -> None:
    from affnav_sb3 import callbacks
    from affnav_sb3.dataset.episodes import stratified_subset
    from affnav_sb3.dataset.store import read_jsonl
    from affnav_sb3.models import load_model

    calls: list[list[int]] = []
    real = callbacks.run_fixed_episodes

    def run_fixed_episodes(predict, envs, ids, **kw):
        calls.append(list(ids))
        records = real(predict, envs, ids, **kw)
        best = len(calls) == 2  # the second evaluation is made the best one, all others fail
        for r in records:
            r["success"], r["spl"] = best, float(best)
            if best:
                r["path_length"] = r["shortest_path_length"]
        return records

    monkeypatch.setattr(callbacks, "run_fixed_episodes", run_fixed_episodes)
    run = _train(tiny_dataset, tmp_path, 128, *UNTRAINED, "--eval-episodes", "7")
    want = stratified_subset(read_jsonl(tiny_dataset, "episodes/val.jsonl"), 7)
    assert len(calls) == 4 and all(ids == want for ids in calls)
    evals = _evaluations(run)
    assert evals["success_rate"].tolist() == [0.0, 1.0, 0.0, 0.0]
    assert load_model(run / "best_model.zip").num_timesteps == evals["timesteps"][1] == 64
    assert load_model(run / "final_model.zip").num_timesteps == 128


@pytest.mark.parametrize("extractor", ["objnav", "intexp"])
def test_train_baseline_extractors_end_to_end(extractor, tiny_dataset, tmp_path) -> None:
    import gymnasium as gym

    from affnav_sb3.extractors import IntExpExtractor, ObjNavExtractor
    from affnav_sb3.models import check_dataset, load_model
    from affnav_sb3.rollout import model_predictor, run_fixed_episodes

    cls = {"objnav": ObjNavExtractor, "intexp": IntExpExtractor}[extractor]
    extra = ["--landscape", "none"] if extractor == "intexp" else []
    run = _train(tiny_dataset, tmp_path, 64, "--encoder", "none", "--extractor", extractor, *extra)
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["spec"]["extractor"] == extractor
    assert len(_evaluations(run)["timesteps"]) == 2  # val evaluations ran through it
    for name in ("best_model.zip", "final_model.zip"):
        model = load_model(run / name)
        assert type(model.policy.features_extractor) is cls
        assert model.affnav["extractor"] == extractor
    # The saved model plays val episodes on its dataset, in a fresh load.
    env = gym.make(
        "AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", **model.affnav["detector"]
    )
    check_dataset(model, tiny_dataset, env.observation_space)
    records = run_fixed_episodes(model_predictor(model, False), [env], [0, 1], seed=0)
    assert [r["episode_id"] for r in records] == [0, 1]


def test_config_records_the_git_commit(base_run) -> None:
    import affnav_sb3

    package = Path(affnav_sb3.__file__).resolve().parent
    git = subprocess.run(["git", "rev-parse", "HEAD"], cwd=package, capture_output=True, text=True)
    want = git.stdout.strip() if git.returncode == 0 else None
    cfg = yaml.safe_load((base_run / "config.yml").read_text())
    if want is None:  # not a git checkout (an installed wheel): recorded as unknown
        assert cfg["git_commit"] is None
    else:
        assert re.fullmatch(r"[0-9a-f]{40}", cfg["git_commit"]) and cfg["git_commit"] == want


def test_env_steps_per_second_is_logged(base_run) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = (base_run / "tb").rglob("events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    assert "time/env_steps_per_s" in acc.Tags()["scalars"]
    speeds = [e.value for e in acc.Scalars("time/env_steps_per_s")]
    assert speeds and all(0 < v < 1e6 for v in speeds)


def test_evaluation_does_not_shift_the_training_rng(base_run, tiny_dataset, tmp_path) -> None:
    # The same run without any evaluation trains the same weights: evaluating (sampled actions,
    # its own seed) leaves the training's random stream where it was.
    alone = _train(tiny_dataset, tmp_path, 128, *UNTRAINED, "--eval-freq", "-1")
    assert not (alone / "evaluations.npz").exists()
    assert len(_evaluations(base_run)["timesteps"]) == 4
    _assert_same_params(base_run / "final_model.zip", alone / "final_model.zip")


def test_training_episodes_are_counted_and_carried_by_checkpoints(tiny_dataset, tmp_path) -> None:
    # Fig. 5's x axis. SB3's own ep_info_buffer (Monitor's episode records, up to 100) is the
    # independent count: every ended episode, and only those.
    import gymnasium as gym
    from stable_baselines3 import A2C

    from affnav_sb3.callbacks import AffNavEvalCallback
    from affnav_sb3.envs.vector import make_train_env

    kwargs = {"dataset": str(tiny_dataset), "detector": "gt"}
    env = make_train_env("AffNav/AffordanceNav-v0", 2, 0, kwargs, "vector")
    val = [gym.make("AffNav/AffordanceNav-v0", split="val", **kwargs)]

    def callback(run_dir: Path, resume_step=None) -> AffNavEvalCallback:
        return AffNavEvalCallback(val, run_dir, 2, 40, resume_step=resume_step)

    model = A2C("MultiInputPolicy", env, n_steps=16, seed=0, device="cpu")
    model.learn(256, callback=callback(tmp_path))
    counted = model.affnav["train_episodes"]
    assert 0 < counted == len(model.ep_info_buffer) < 100
    curve = _evaluations(tmp_path)["episodes"]
    assert len(curve) == 3 and np.all(np.diff(curve) >= 0) and curve[-1] <= counted
    model.save(tmp_path / "ckpt.zip")
    resumed = A2C.load(tmp_path / "ckpt.zip", env=env, device="cpu")
    assert resumed.affnav["train_episodes"] == counted  # the checkpoint carries the count
    resumed.learn(128, callback=callback(tmp_path, resume_step=256), reset_num_timesteps=False)
    # SB3 saves ep_info_buffer with the model, so it too counts on across the resume.
    assert counted < resumed.affnav["train_episodes"] == len(resumed.ep_info_buffer) < 100
    after = _evaluations(tmp_path)["episodes"]
    assert after[:3].tolist() == curve.tolist() and after[-1] >= counted

"""``python -m affnav_sb3.evaluate``: bad input is one line, before any episode runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from affnav_sb3.evaluate import main


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--split", "train"], "unknown split 'train'; valid: val, test"),
        (["--video", "-1"], "--video must be >= 0 and --episodes >= 1"),
        (["--episodes", "0"], "--video must be >= 0 and --episodes >= 1"),
        (["--video", "2"], "--video needs --out"),
        (["--deterministic"], "--deterministic: only for a model (.zip); 'random' is a named"),
        (["--n-envs", "4"], "--n-envs: only for a model (.zip); 'random' is a named agent"),
        (["--n-envs", "4", "--deterministic"], "--deterministic, --n-envs: only for a model"),
    ],
)
def test_bad_input_is_one_line(flags, message, tmp_path) -> None:
    flags = [str(tmp_path / "out") if f == "OUT" else f for f in flags]
    if flags[:2] != ["--video", "2"]:  # every other case asks for an output folder too
        flags += ["--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as e:
        main(["--agent", "random", "--dataset", str(tmp_path / "none"), *flags])
    assert str(e.value).startswith(f"error: {message}") and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()  # refused before anything is written


# ------------------------------------------------------------------- each option's effect
def _tiny_model(dataset: Path, logs: Path, detector: str, steps: int) -> str:
    """A tiny BASELINE trained on ``detector``'s detections for ``steps`` env steps."""
    from affnav_sb3.train import build_parser, train

    argv = ["--extractor", "rgb", "--dataset", str(dataset), "--detector", detector]
    argv += ["--classifier", "none", "--encoder", "none", "-n", str(steps), "--n-envs", "2"]
    argv += ["-params", "n_steps:16", "--eval-freq", "-1", "--save-freq", "-1", "--no-progress"]
    argv += ["--num-threads", "1", "-f", str(logs)]
    return str(Path(train(build_parser().parse_args(argv))["run"]) / "final_model.zip")


@pytest.fixture(scope="module")
def model(tiny_dataset, tmp_path_factory) -> str:
    """A tiny trained model (a few updates: its sampled and greedy actions differ)."""
    return _tiny_model(tiny_dataset, tmp_path_factory.mktemp("logs"), "gt", 64)


@pytest.fixture
def made_envs(monkeypatch) -> list[dict]:
    """The kwargs of every env that ``gym.make`` builds during the test."""
    import gymnasium as gym

    kwargs, make = [], gym.make
    monkeypatch.setattr(gym, "make", lambda *a, **k: kwargs.append(k) or make(*a, **k))
    return kwargs


def _records(agent: str, dataset: Path, out: Path, *flags: str) -> list[dict]:
    """The records of 4 val episodes (``--split`` reaches the env: each is a val scene's)."""
    from affnav_sb3.dataset.folder import Dataset

    main(
        ["--agent", agent, "--split", "val", "--dataset", str(dataset), "--episodes", "4"]
        + ["--out", str(out), *flags]
    )
    result = json.loads((out / "results.json").read_text())
    scenes = Dataset.load(dataset).scenes
    assert result["split"] == "val"
    assert {scenes[r["scene"]]["split"] for r in result["episodes"]} == {"val"}
    return result["episodes"]


@pytest.mark.parametrize("agent", ["random", "MODEL"])
def test_seed_gives_the_same_episodes_and_another_seed_others(agent, model, tiny_dataset, tmp_path):
    agent = model if agent == "MODEL" else agent
    a = _records(agent, tiny_dataset, tmp_path / "a", "--seed", "0")
    assert a == _records(agent, tiny_dataset, tmp_path / "b", "--seed", "0")
    assert a != _records(agent, tiny_dataset, tmp_path / "c", "--seed", "1")


def test_a_model_is_evaluated_at_the_image_size_it_was_trained_on(
    model, tiny_dataset, monkeypatch
) -> None:
    import gymnasium as gym
    from gymnasium import spaces

    import affnav_sb3.evaluate as ev

    class Built(Exception):
        pass

    real_init, seen = ev.ModelAgent.__init__, []

    def as_if_128(self, *args, **kwargs):  # the loaded model, as if trained on 128 px frames
        real_init(self, *args, **kwargs)
        obs = self.model.observation_space
        self.model.observation_space = spaces.Dict(
            {**obs.spaces, "rgb": spaces.Box(0, 255, (3, 128, 128), np.uint8)}
        )

    def make(env_id, **kwargs):
        seen.append(kwargs.get("image_size"))
        raise Built

    monkeypatch.setattr(ev.ModelAgent, "__init__", as_if_128)
    monkeypatch.setattr(gym, "make", make)
    with pytest.raises(Built):
        ev.evaluate(model, "val", tiny_dataset, episodes=1)
    assert seen == [128]


def test_video_run_seeds_its_one_env(tiny_dataset, tmp_path, monkeypatch) -> None:
    # A named agent's --video run steps one env, not the batched envs that seed their first
    # resets: its seed must reach that env too (its noisy detections), or it is not repeatable.
    from affnav_sb3.envs.affordance_nav import AffordanceNavEnv

    seeds, real = [], AffordanceNavEnv.reset

    def reset(self, *, seed=None, options=None):
        seeds.append(seed)
        return real(self, seed=seed, options=options)

    monkeypatch.setattr(AffordanceNavEnv, "reset", reset)
    flags = ["--seed", "5", "--video", "1", "--detector", "noisy"]
    _records("random", tiny_dataset, tmp_path / "a", *flags)
    assert seeds == [5, None, None, None]  # the first of the 4 episodes' resets


@pytest.mark.parametrize("agent", ["random", "MODEL"])
def test_results_without_a_video_need_no_imageio(agent, model, tiny_dataset, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "imageio", None)  # the optional extra, not installed
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    assert len(_records(model if agent == "MODEL" else agent, tiny_dataset, tmp_path)) == 4


def test_a_models_video_leaves_its_sampled_results_as_they_are(model, tiny_dataset, tmp_path):
    from PIL import Image

    # The same batched run (3 envs, seeded alike), with two of its episodes rendered.
    plain = _records(model, tiny_dataset, tmp_path / "a", "--seed", "3", "--n-envs", "3")
    filmed = _records(
        model, tiny_dataset, tmp_path / "c", "--seed", "3", "--n-envs", "3", "--video", "2"
    )
    assert filmed == plain
    assert sorted(p.name for p in (tmp_path / "c").glob("*.gif")) == [
        "episode_000.gif",
        "episode_001.gif",
    ]
    for k in (0, 1):  # a frame per step and the last (Pillow merges identical ones)
        gif = Image.open(tmp_path / "c" / f"episode_{k:03d}.gif")
        assert 1 < gif.n_frames <= plain[k]["path_length"] + 1


def test_deterministic_actions_do_not_depend_on_the_seed_or_the_envs(
    model, tiny_dataset, tmp_path
) -> None:
    greedy = _records(model, tiny_dataset, tmp_path / "a", "--deterministic", "--seed", "0")
    again = _records(model, tiny_dataset, tmp_path / "b", "--deterministic", "--seed", "1")
    assert greedy == again
    spread = [
        _records(model, tiny_dataset, tmp_path / f"n{n}", "--deterministic", "--n-envs", str(n))
        for n in (1, 3)
    ]
    assert spread == [greedy, greedy]


@pytest.mark.parametrize("n_envs, stepped", [("1", 1), ("3", 3), ("9", 4), (None, 2)])
def test_n_envs_is_the_envs_stepped_together(
    n_envs, stepped, model, tiny_dataset, tmp_path, monkeypatch
):
    import affnav_sb3.evaluate as ev

    monkeypatch.setattr(ev, "EVAL_ENVS", 2)  # the default, set below the 4 episodes
    seen, real = [], ev.run_fixed_episodes

    def run_fixed_episodes(predict, envs, *a, **k):
        seen.append(len(envs))
        return real(predict, envs, *a, **k)

    monkeypatch.setattr(ev, "run_fixed_episodes", run_fixed_episodes)
    flags = [] if n_envs is None else ["--n-envs", n_envs]
    _records(model, tiny_dataset, tmp_path / "out", *flags)  # 4 episodes: at most 4 envs
    assert seen == [stepped]


@pytest.fixture(scope="module")
def noisy_model(tiny_dataset, tmp_path_factory) -> str:
    """A tiny model trained with noisy detections: its own detector is not the fallback (gt)."""
    return _tiny_model(tiny_dataset, tmp_path_factory.mktemp("logs"), "noisy", 32)


@pytest.mark.parametrize("detector, want", [(None, "noisy"), ("gt", "gt")])
def test_detector_overrides_the_models(
    detector, want, noisy_model, tiny_dataset, tmp_path, made_envs
):
    flags = [] if detector is None else ["--detector", detector]
    _records(noisy_model, tiny_dataset, tmp_path / "out", *flags)
    assert made_envs and {k["detector"] for k in made_envs} == {want}

"""The Gymnasium env: every registered id, determinism, backends, oracle invariant, fuzzing."""

from __future__ import annotations

import json
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import affnav_sb3
from affnav_sb3.agents import make_agent
from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.store import DatasetError
from affnav_sb3.evaluate import run_episodes
from affnav_sb3.metrics import summarize


@pytest.mark.parametrize("env_id", list(affnav_sb3.ENV_IDS))
def test_check_env_every_registered_id(env_id, tiny_dataset):
    # The smallest scene: the 128 px id renders the frame cache of each scene it visits.
    val = {n: r for n, r in Dataset.load(tiny_dataset).scenes.items() if r["split"] == "val"}
    scene = min(val, key=lambda n: grid_for(val[n]["floorplan"]).n_states)
    env = gym.make(env_id, dataset=tiny_dataset, split="val", scenes=[scene])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=True)
        # The one SB3 advice we decline on purpose: detections stay (n_tools, 5), one row per
        # tool type, as the issue and DESIGN.md define them; extractors read them row-wise.
        warnings.filterwarnings(
            "ignore", message="Your observation detections has an unconventional shape"
        )
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


def test_prefixed_id_and_spaces(tiny_dataset):
    env = gym.make("affnav_sb3:AffNav/AffordanceNav-v0", dataset=tiny_dataset)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (3, 64, 64) and obs["rgb"].dtype == np.uint8
    assert obs["detections"].shape == (len(env.unwrapped.data.tools), 5)
    assert env.action_space.n == 6
    assert {
        "spl",
        "path_length",
        "shortest_path_length",
        "affordance",
        "manipulation",
        "scene",
        "episode_id",
    } <= set(info)


def _rollout(env, seed, n=150):
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs["rgb"].sum()]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        out.append((int(obs["rgb"].sum()), r, term, trunc, info["scene"]))
        if term or trunc:
            obs, _ = env.reset()
    return out


def test_same_seed_same_rollout_and_pickle(tiny_dataset):
    a = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset)
    b = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset)
    assert _rollout(a, 3) == _rollout(b, 3)
    assert _rollout(a, 3) != _rollout(a, 4)
    # A round trip (as SubprocVecEnv does) gives an env that plays the same seeded rollout,
    # and a copy taken mid-episode continues exactly as the original does.
    c = pickle.loads(pickle.dumps(a.unwrapped))
    assert c.observation_space == a.observation_space
    assert _rollout(c, 3) == _rollout(b.unwrapped, 3)
    for _ in range(7):
        b.unwrapped.step(0)
    d = pickle.loads(pickle.dumps(b.unwrapped))

    def play(env):
        return [(int(o["rgb"].sum()), r, t) for o, r, t, *_ in map(env.step, (1, 0, 2, 0, 5))]

    assert play(d) == play(b.unwrapped)


_LIVE_IN_A_FRESH_PROCESS = """
import sys, numpy as np, gymnasium as gym, affnav_sb3
dataset, states, out = sys.argv[1], [int(s) for s in sys.argv[2].split(",")], sys.argv[3]
live = gym.make("AffNav/AffordanceNavLive-v0", dataset=dataset, split="test").unwrapped
live.reset(options={"episode_id": 0})
views = [live.backend.view(live.scene, s) for s in states]
np.savez(out, rgb=np.stack([v.rgb for v in views]), instance=np.stack([v.instance for v in views]))
"""


def test_cache_and_live_backends_are_pixel_identical(tiny_dataset, tmp_path):
    import subprocess
    import sys

    cache = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="test").unwrapped
    live = gym.make("AffNav/AffordanceNavLive-v0", dataset=tiny_dataset, split="test").unwrapped
    rng = np.random.default_rng(0)
    for k in range(4):
        cache.reset(options={"episode_id": k})
        live.reset(options={"episode_id": k})
        for s in rng.choice(cache.grid.n_states, 5, replace=False):
            v1, v2 = cache.backend.view(cache.scene, int(s)), live.backend.view(live.scene, int(s))
            assert np.array_equal(v1.rgb, v2.rgb) and np.array_equal(v1.instance, v2.instance)
            assert np.array_equal(v1.detections, cache._detector(cache.scene)(v2.instance))
    # Drift between processes: a fresh interpreter renders live frames that must equal the cached
    # ones (which this process read from the dataset's frame cache).
    cache.reset(options={"episode_id": 0})
    states = [int(s) for s in rng.choice(cache.grid.n_states, 6, replace=False)]
    out = tmp_path / "live.npz"
    proc = subprocess.run(
        [sys.executable, "-c", _LIVE_IN_A_FRESH_PROCESS, str(tiny_dataset)]
        + [",".join(map(str, states)), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    fresh = np.load(out)
    for j, s in enumerate(states):
        view = cache.backend.view(cache.scene, s)
        assert np.array_equal(fresh["rgb"][j], view.rgb), s
        assert np.array_equal(fresh["instance"][j], view.instance), s


@pytest.mark.parametrize("split", ["val", "test"])
def test_oracle_is_perfect(tiny_dataset, split):
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split=split)
    n = len(env.unwrapped.episodes)
    s = summarize(run_episodes(make_agent("oracle"), env, n, progress=False))
    assert n > 0 and s["all"]["sr"] == 1.0 and s["all"]["spl"] == 1.0


def test_reward_and_termination(tiny_dataset):
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val")
    env.reset(options={"episode_id": 0})
    oracle, total, done = make_agent("oracle"), 0.0, False
    while not done:
        _, r, term, trunc, info = env.step(oracle.act(None, env))
        total += r
        done = term or trunc
    assert info["is_success"] and r == 5.0
    assert total == pytest.approx(5.0 - 0.01 * (info["path_length"] - 1))
    env.reset(options={"episode_id": 0})  # Done at the start is never a target place
    _, r, term, _, info = env.step(5)
    assert term and not info["is_success"] and r == -0.01


def test_truncation_is_configurable(tiny_dataset):
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, max_steps=7)
    env.reset(seed=0)
    ends = []
    for _ in range(7):
        _, _, term, trunc, info = env.step(1)  # rotating never ends an episode
        ends.append((term, trunc))
    assert ends == [(False, False)] * 6 + [(False, True)]  # at the 7th step, not before
    assert info["is_success"] is False


def test_fuzz_random_actions_stay_reachable(tiny_dataset):
    """Random play never leaves the states a walk from the episode's start can reach: every state
    is at a finite grid distance from the start, and no farther than the moves made so far."""
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    from_start, moves, episodes = env.grid.distances_from(env.state), 0, 0
    for _ in range(5_000):
        a = int(rng.integers(6))
        _, _, term, trunc, info = env.step(a)
        moves += a != 5
        d = int(from_start[env.state])
        assert 0 <= d <= moves, (info["scene"], info["episode_id"], env.state, d, moves)
        if term or trunc:
            assert 0.0 <= info["spl"] <= 1.0
            env.reset()
            from_start, moves, episodes = env.grid.distances_from(env.state), 0, episodes + 1
    assert episodes >= 20  # many starts and scenes, not one long walk


def test_render_side_by_side(tiny_dataset):
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[1] > img.shape[0]
    # The left part is the agent's view, upscaled by a whole factor to the map's height.
    view = obs["rgb"].transpose(1, 2, 0)
    scale = img.shape[0] // view.shape[0]
    upscaled = np.kron(view, np.ones((scale, scale, 1), np.uint8))
    assert np.array_equal(img[: len(upscaled), : upscaled.shape[1]], upscaled)


def test_detector_noise_and_extra_keys(tiny_dataset):
    def make(**kwargs):
        return gym.make(
            "AffNav/AffordanceNavLive-v0",
            dataset=tiny_dataset,
            extra_keys=("depth", "segmentation"),
            **kwargs,
        )

    gt, dropped = make(detector="gt"), make(detector="noisy", detector_noise={"miss_rate": 1.0})
    # A start whose view shows a tool, so that dropping every detection is visible.
    seed = next(k for k in range(100) if gt.reset(seed=k)[0]["detections"][:, 0].any())
    truth, _ = gt.reset(seed=seed)
    noisy, _ = dropped.reset(seed=seed)
    gt.close()
    dropped.close()
    assert not noisy["detections"].any()
    assert np.array_equal(noisy["rgb"], truth["rgb"])  # the same view, its detections dropped
    assert truth["depth"].shape == (64, 64) and (truth["depth"] > 0).any()
    seg = truth["segmentation"]
    assert seg.shape == (64, 64) and seg.min() >= -1
    # The tool types the pixels show include every type the ground-truth detector reports.
    seen = set(np.unique(seg[seg >= 0]).astype(int).tolist())
    assert set(np.flatnonzero(truth["detections"][:, 0]).tolist()) <= seen


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"max_steps": 0}, "max_steps must be None or an integer >= 1, got 0"),
        ({"max_steps": -3}, "max_steps must be None or an integer >= 1"),
        ({"max_steps": 2.5}, "max_steps must be None or an integer >= 1"),
        ({"image_size": 0}, "image_size must be an integer >= 1, got 0"),
        ({"image_size": "64"}, "image_size must be an integer >= 1"),
    ],
)
def test_bad_sizes_are_refused(tiny_dataset, kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, **kwargs)


def test_bad_input_messages(tiny_dataset, tmp_path):
    with pytest.raises(ValueError, match="train, val, test"):
        gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="dev")
    with pytest.raises(ValueError, match="valid"):
        gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, scenes=["FloorPlan999_0"])
    with pytest.raises(DatasetError, match="affnav_sb3.collect"):
        gym.make("AffNav/AffordanceNav-v0", dataset=tmp_path / "missing")
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val")
    env.reset(seed=0)
    for action in (7, -1, 5.5, "1", True, np.array([1, 2])):
        with pytest.raises(ValueError, match="not an integer in 0-5"):
            env.unwrapped.step(action)
    env.unwrapped.step(np.array([0]))  # what a VecEnv passes
    env.unwrapped.step(np.int64(1))
    with pytest.raises(ValueError, match="episode_id"):
        env.reset(options={"episode_id": 10_000})
    train = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset)
    with pytest.raises(ValueError, match="heat bread"):
        train.reset(options={"affordance": "heat bred"})


def test_evaluate_command_writes_results_tables_and_video(tiny_dataset, tmp_path):
    from affnav_sb3.evaluate import main

    main(
        [
            "--agent",
            "oracle",
            "--split",
            "val",
            "--dataset",
            str(tiny_dataset),
            "--episodes",
            "3",
            "--out",
            str(tmp_path),
            "--video",
            "1",
        ]
    )
    assert (tmp_path / "results.json").is_file()
    # The GIF is the first episode walked: a frame per step (Pillow merges identical ones), each
    # the view beside the map.
    from PIL import Image

    first = json.loads((tmp_path / "results.json").read_text())["episodes"][0]
    gif = Image.open(tmp_path / "episode_000.gif")
    assert 1 < gif.n_frames <= first["path_length"] + 1 and gif.width > gif.height
    tables = (tmp_path / "tables.md").read_text()
    assert "L≥5" in tables and "Heat" in tables and "100.0" in tables
    with pytest.raises(SystemExit, match="valid agents: random, oracle, forward"):
        main(["--agent", "walker", "--dataset", str(tiny_dataset)])


def _open_room():
    from affnav_sb3.world.floorplans import Floorplan
    from affnav_sb3.world.grid import NavGrid

    room = Floorplan("Hand", 0, "Kitchen", "train", 1.25, 1.25, (), (1, 1, 1), (1, 1, 1))
    return NavGrid(room)  # an empty 4 x 4 grid of positions, every move free


def test_nearest_targets_counts_ties_and_only_ties():
    from affnav_sb3.dataset.episodes import nearest_targets

    grid = _open_room()
    start = grid.state_id(grid.position_index(0.5, 0.5), 0, 0)
    turned = {
        "ahead": start,
        "left": grid.transitions[start, 1],
        "right": grid.transitions[start, 2],
    }
    ahead, left, right = (grid.decode(int(grid.transitions[s, 0]))[0] for s in turned.values())
    assert len({ahead, left, right, grid.decode(start)[0]}) == 4
    # Left and right are both one turn and one move away: a tie, both count.
    assert sorted(nearest_targets(grid, start, [left, right])) == sorted([left, right])
    # Ahead is one move away, left two: only ahead is nearest.
    assert nearest_targets(grid, start, [left, ahead]) == [ahead]


def test_done_at_a_target_that_is_not_the_nearest_earns_4(tiny_dataset):
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val").unwrapped
    k, others = next(
        (k, sorted(set(e["target_places"]) - set(e["nearest_targets"])))
        for k, e in enumerate(env.episodes)
        if set(e["target_places"]) - set(e["nearest_targets"])
    )
    env.reset(options={"episode_id": k})
    to_goal = env.grid.distances_to([others[0]])
    while to_goal[env.state] > 0:  # walk a shortest path to that place
        env.step(min(range(5), key=lambda a: to_goal[env.grid.transitions[env.state, a]]))
    _, reward, terminated, _, info = env.step(5)
    assert terminated and info["is_success"] and reward == 4.0
    assert info["spl"] < 1.0


def test_affnav_cache_moves_the_frame_cache_out_of_the_dataset(tiny_dataset, tmp_path, monkeypatch):
    from affnav_sb3.dataset.store import cache_root

    plain = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val").unwrapped
    # The smallest val scene with episodes: the moved cache renders it again.
    positions = {n: len(s["positions"]) for n, s in Dataset.load(tiny_dataset).scenes.items()}
    scene = min({e["scene"] for e in plain.episodes}, key=positions.__getitem__)
    k = next(i for i, e in enumerate(plain.episodes) if e["scene"] == scene)
    a, _ = plain.reset(options={"episode_id": k})  # its frames go to the dataset folder
    before = sorted((tiny_dataset / "frames").glob("*"))
    monkeypatch.setenv("AFFNAV_CACHE", str(tmp_path / "cache"))
    moved = gym.make(
        "AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", scenes=[scene]
    ).unwrapped
    b, _ = moved.reset(options={"episode_id": moved.episodes.index(plain.episodes[k])})
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    root = cache_root(tiny_dataset)
    assert root.parent == tmp_path / "cache" and root.name.startswith(tiny_dataset.name + "-")
    assert len(list((root / "frames").glob(f"{scene}_64.*"))) == 4
    assert sorted((tiny_dataset / "frames").glob("*")) == before  # the dataset is untouched

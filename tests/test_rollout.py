"""The batched fixed-episode runner: same records as one env at a time, in episode order."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import affnav_sb3  # noqa: F401  (registers the envs)
from affnav_sb3.rollout import run_fixed_episodes


def frame_policy(obs: dict[str, np.ndarray], episode_start: np.ndarray) -> np.ndarray:
    """A deterministic policy of the observation alone: its actions depend on no batch-mate."""
    rgb = obs["rgb"].reshape(len(episode_start), -1).astype(np.int64)
    return (rgb.sum(1) + obs["frame_index"][:, 0].astype(np.int64)) % 6


@pytest.mark.parametrize("n_envs", [2, 5])
def test_batched_records_equal_one_env_at_a_time(tiny_dataset, n_envs: int) -> None:
    def make():
        return gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val")

    ids = [3, 0, 7, 1, 2, 9, 4]
    one = run_fixed_episodes(frame_policy, [make()], ids)
    many = run_fixed_episodes(frame_policy, [make() for _ in range(n_envs)], ids)
    assert [r["episode_id"] for r in one] == ids
    assert many == one


def test_episode_start_marks_new_episodes(tiny_dataset) -> None:
    starts: list[np.ndarray] = []

    def policy(obs, episode_start):
        starts.append(episode_start)
        return np.full(len(episode_start), 5)  # Done: every episode lasts one step

    envs = [gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val") for _ in "ab"]
    records = run_fixed_episodes(policy, envs, [0, 1, 2])
    assert len(records) == 3 and all(r["path_length"] == 1 for r in records)
    assert [s.tolist() for s in starts] == [[True, True], [True, False]]

"""Fixed episodes of a saved policy over several envs at once, one batched forward per step.

Evaluating the 1,000 test episodes one env at a time costs one policy forward of batch 1 per
step, and a greedy policy that loops runs every episode to its step limit: about 5 minutes per
model on a 2-core CPU. Here ``K`` envs step together, each taking the next episode of the fixed
list when its own ends, and the policy sees one batch of ``K`` observations per step.

The batch stays ``K`` wide until the last episode ends (a finished slot repeats its last
observation and its action is ignored), so a recurrent policy's state keeps one row per slot,
and ``episode_start`` marks the row whose episode just began. Records come back in the order of
the episode list. Greedy results do not depend on ``K``; sampled ones are reproducible for a
given seed and ``K`` (the actions of one step are drawn together). Rendering some episodes for a
video does not change them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from affnav_sb3.metrics import record_from_info

#: Envs stepped together by :func:`run_fixed_episodes` unless told otherwise: beyond this the
#: forward pass stops getting cheaper per observation on a 2-core CPU.
EVAL_ENVS = 16

Predict = Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]


def model_predictor(model: Any, deterministic: bool) -> Predict:
    """A :data:`Predict` from any SB3 model, recurrent ones included.

    :param model: a loaded SB3 algorithm.
    :param deterministic: greedy actions instead of sampled ones.
    """
    state = None

    def predict(obs: dict[str, np.ndarray], episode_start: np.ndarray) -> np.ndarray:
        nonlocal state
        actions, state = model.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )
        return np.asarray(actions).reshape(-1)

    return predict


def run_fixed_episodes(
    predict: Predict,
    envs: Sequence[gym.Env],
    episode_ids: Sequence[int],
    progress: bool = False,
    seed: int | None = None,
    frames: dict[int, list[np.ndarray]] | None = None,
) -> list[dict]:
    """Run the fixed episodes ``episode_ids`` on ``envs`` (all of one split) and return their
    records (:func:`~affnav_sb3.metrics.record_from_info`) in the same order.

    :param predict: actions for a batch of observations, given which rows start an episode.
    :param envs: the envs to step together; only the first ``len(episode_ids)`` are used.
    :param episode_ids: episode indices of the split's fixed episode file.
    :param progress: show a tqdm bar over episodes.
    :param seed: seeds each env's first reset (slot ``i`` gets ``seed + i``).
    :param frames: lists, by position in ``episode_ids``, that those episodes' rendered frames
        are appended to: one before each step and one where the episode ended (the envs must
        have ``render_mode="rgb_array"``).
    """
    frames = frames or {}
    envs = list(envs)[: len(episode_ids)]
    if not envs and len(episode_ids):
        raise ValueError("run_fixed_episodes needs at least one env")
    records: list[dict | None] = [None] * len(episode_ids)
    pending = iter(enumerate(episode_ids))
    slot_episode: list[int | None] = [None] * len(envs)
    obs: list[dict[str, np.ndarray]] = [{}] * len(envs)
    starts = np.ones(len(envs), dtype=bool)
    bar = tqdm(total=len(episode_ids), desc="episodes", disable=not progress)

    def begin(i: int, first: bool) -> None:
        nxt = next(pending, None)
        if nxt is None:
            slot_episode[i] = None  # idle: keeps its last observation, its actions are ignored
            return
        slot_episode[i], k = nxt
        options = {"episode_id": int(k)}
        reset_seed = None if seed is None or not first else seed + i
        obs[i], _ = envs[i].reset(seed=reset_seed, options=options)
        starts[i] = True

    for i in range(len(envs)):
        begin(i, first=True)
    while any(e is not None for e in slot_episode):
        batch = {key: np.stack([o[key] for o in obs]) for key in obs[0]}
        actions = predict(batch, starts.copy())
        starts[:] = False
        for i, env in enumerate(envs):
            if slot_episode[i] is None:
                continue
            shots = frames.get(slot_episode[i])
            if shots is not None:
                shots.append(env.render())
            obs[i], _, terminated, truncated, info = env.step(int(actions[i]))
            if terminated or truncated:
                if shots is not None:
                    shots.append(env.render())  # where the agent said Done (or ran out of steps)
                records[slot_episode[i]] = record_from_info(info)
                bar.update(1)
                begin(i, first=False)
    bar.close()
    return [r for r in records if r is not None]

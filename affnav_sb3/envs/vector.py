"""Many AffNav episodes stepped as one batch: an SB3 ``VecEnv`` over the cache backend.

:class:`AffordanceNavVecEnv` returns exactly what ``make_vec_env`` returns for N copies of
:class:`~affnav_sb3.envs.affordance_nav.AffordanceNavEnv` with the same seeds (observations,
rewards, dones and infos, auto-reset and ``terminal_observation`` included, and the ``episode``
entry that SB3's ``Monitor`` adds, computed the same way). The Gymnasium env stays the
reference: the vector env holds N of them, and every step that ends an episode (``Done``, or the
step limit) and every reset runs the env's own code. What it batches is the common step, a move:
one gather in a table of every state's successors over the split, then the frame, detection and
info rows, without the per-env ``step`` call, ``deepcopy`` of infos and buffer copies of
``DummyVecEnv``.

Only the cache backend with no extra keys is batched (the live backend renders each frame in
pybullet, where batching saves nothing); :func:`make_train_env` picks this class where it
applies and ``DummyVecEnv`` elsewhere.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.envs.affordance_nav import STEP_PENALTY, AffordanceNavEnv
from affnav_sb3.world.grid import ACTIONS, HORIZONS, ROTATIONS

DONE = ACTIONS.index("Done")
_STATES_PER_POSITION = len(ROTATIONS) * len(HORIZONS)  # state id = position * this + ...
#: ``vec_env=`` choices of :func:`make_train_env`: ``vector`` is this module's batched env
#: (cache backend only; ``auto`` picks it there and ``dummy`` elsewhere).
VEC_ENVS = ("auto", "vector", "dummy", "subproc")


class AffordanceNavVecEnv(DummyVecEnv):
    """N :class:`AffordanceNavEnv` episodes stepped together (see the module docstring).

    Up to ``max_gather_bytes``, the frames and detection rows of the split's scenes are gathered
    into one array each at construction, so that a batch of observations is one fancy index
    (about 12 kB of RAM per state at 64 px). Above it they are read per env from the per-scene
    caches, which are memory-mapped: no copy, and processes on one dataset share those pages.
    The default gathers splits of up to 1 GB (``small``'s): the per-scene route costs a few
    microseconds per env step and spares 3.1 GB a process on ``bench`` (measured in
    ``benchmarks/README.md``, "The vector env's frames in RAM or read from the caches").

    :param n_envs: number of episodes stepped together.
    :param env_kwargs: keyword arguments of every :class:`AffordanceNavEnv` (``backend`` must be
        ``"cache"`` and ``extra_keys`` empty).
    :param max_gather_bytes: the largest frame + row gather kept in RAM.
    """

    def __init__(
        self,
        n_envs: int,
        env_kwargs: dict[str, Any] | None = None,
        max_gather_bytes: int = 1 << 30,
    ):
        kwargs = dict(env_kwargs or {})
        if kwargs.get("backend", "cache") != "cache" or kwargs.get("extra_keys"):
            raise ValueError(
                "AffordanceNavVecEnv batches the cache backend with no extra keys; use "
                "vec_env='dummy' for backend='live' or extra_keys"
            )
        kwargs.setdefault("render_mode", "rgb_array")  # as make_vec_env
        super().__init__([lambda: AffordanceNavEnv(**kwargs)] * n_envs)
        first: AffordanceNavEnv = self.envs[0]  # type: ignore[assignment]
        data = first.data
        # Every state of the split's scenes gets one id, the dataset's frame index, so that a
        # batch of moves is one gather in a successor table, and a batch of observations one
        # gather in the frame and row tables (row = frame index + the scene's shift).
        n_moves = len(ACTIONS) - 1
        self._next = np.zeros((data.n_frames, n_moves), dtype=np.int64)
        self._shift: dict[str, int] = {}
        frames, rows, n = [], [], 0
        for name in first.scene_names:
            off, rec = data.frame_offsets[name], data.scenes[name]
            t = grid_for(rec["floorplan"]).transitions
            self._next[off : off + len(t)] = t + off
            rgb, _, gt_rows = first.backend._load(rec)
            learned = first._learned
            frames.append(rgb)
            rows.append(learned.scene_rows(name) if learned else gt_rows)
            self._shift[name] = n - off
            n += len(t)
        size = sum(f.nbytes for f in frames) + sum(r.nbytes for r in rows)
        self.gathered = size <= max_gather_bytes
        self._frames = np.concatenate(frames) if self.gathered else None
        self._rows = np.concatenate(rows) if self.gathered else None
        self._scene_frames = dict(zip(first.scene_names, frames, strict=True))
        self._scene_rows = dict(zip(first.scene_names, rows, strict=True))
        self._global = np.zeros(n_envs, dtype=np.int64)
        self._offset = np.zeros(n_envs, dtype=np.int64)
        self._row_shift = np.zeros(n_envs, dtype=np.int64)
        self._affordance = np.zeros((n_envs, 2), dtype=np.int64)
        self._base_info: list[dict] = [{} for _ in range(n_envs)]
        self._returns = [0.0] * n_envs
        self._noisy = first.noise is not None
        self._t_start = time.time()

    # ------------------------------------------------------------------ per-episode tables
    def _sync(self, i: int) -> None:
        """Read env ``i``'s new episode into the batch tables (after a reset)."""
        env: AffordanceNavEnv = self.envs[i]  # type: ignore[assignment]
        self._returns[i] = 0.0  # summed in Python floats in step order, as Monitor sums
        self._offset[i] = env._frame_offset
        self._global[i] = env._frame_offset + env.state
        self._row_shift[i] = self._shift[env.scene["scene"]]
        self._affordance[i] = env._affordance_obs
        self._base_info[i] = env._info()

    def reset(self):
        obs = super().reset()
        for i in range(self.num_envs):
            self._sync(i)
        return obs

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        out = super().env_method(method_name, *args, indices=indices, **kwargs)
        for i in self._get_indices(indices):  # the method may have reset or moved the env
            if self.envs[i].unwrapped.episode is not None:  # type: ignore[attr-defined]
                self._sync(i)
        return out

    # ------------------------------------------------------------------ the batched step
    def step_wait(self):
        actions = np.asarray(self.actions).reshape(-1).astype(np.int64)
        if actions.min() < 0 or actions.max() >= len(ACTIONS):
            bad = actions[(actions < 0) | (actions >= len(ACTIONS))][0]
            raise ValueError(
                f"action {bad!r} is not an integer in 0-{len(ACTIONS) - 1} ({', '.join(ACTIONS)})"
            )
        envs: list[AffordanceNavEnv] = self.envs  # type: ignore[assignment]
        lengths = np.fromiter((e.path_length for e in envs), np.int64, self.num_envs) + 1
        limits = np.fromiter((e._limit for e in envs), np.int64, self.num_envs)
        # The env's own step for every step that ends an episode; a batched move for the rest.
        own = (actions == DONE) | (lengths >= limits)
        move = ~own
        nxt = self._global.copy()
        nxt[move] = self._next[self._global[move], actions[move]]
        self._global = nxt
        obs = self._gather(nxt)
        rewards = np.full(self.num_envs, STEP_PENALTY, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict] = [{}] * self.num_envs
        local = (nxt - self._offset).tolist()
        for i in np.flatnonzero(move).tolist():
            env, state = envs[i], local[i]
            env.state = state
            env.path_length = int(lengths[i])
            env.trajectory.append(state // _STATES_PER_POSITION)
            info = self._base_info[i].copy()
            info["path_length"] = env.path_length
            info["TimeLimit.truncated"] = False
            infos[i] = info
            self._returns[i] += STEP_PENALTY
            if self._noisy:  # the env's own draw from its own generator, as its step does
                obs["detections"][i] = env.noise.apply(obs["detections"][i], env.np_random)
        for i in np.flatnonzero(own).tolist():
            infos[i], rewards[i], dones[i] = self._own_step(obs, i, int(actions[i]))
        return obs, rewards, dones, infos

    def _gather(self, ids: np.ndarray) -> dict[str, np.ndarray]:
        """The observations at global state ``ids`` (rows of ended episodes are overwritten)."""
        if self.gathered:
            rows = ids + self._row_shift
            rgb, det = self._frames[rows], self._rows[rows]
        else:
            names = [e.scene["scene"] for e in self.envs]  # type: ignore[attr-defined]
            local = (ids - self._offset).tolist()
            rgb = np.stack([self._scene_frames[n][s] for n, s in zip(names, local, strict=True)])
            det = np.stack([self._scene_rows[n][s] for n, s in zip(names, local, strict=True)])
        return {
            "rgb": rgb,
            "affordance": self._affordance.copy(),
            "detections": det,
            "frame_index": ids.astype(np.float32)[:, None],
        }

    def _own_step(self, obs: dict[str, np.ndarray], i: int, action: int):
        """Env ``i``'s own ``step`` (and reset when the episode ends), as ``DummyVecEnv``."""
        env = self.envs[i]
        o, reward, terminated, truncated, info = env.step(action)
        self._returns[i] += float(reward)
        info["TimeLimit.truncated"] = truncated and not terminated
        done = terminated or truncated
        if done:
            # What SB3's Monitor adds: the return rounded, the length, the time.
            info["episode"] = {
                "r": round(self._returns[i], 6),
                "l": env.path_length,
                "t": round(time.time() - self._t_start, 6),
            }
            info["terminal_observation"] = o
            o, self.reset_infos[i] = env.reset()
            self._sync(i)
        else:
            self._global[i] = self._offset[i] + env.unwrapped.state  # type: ignore[attr-defined]
        for key, value in o.items():
            obs[key][i] = value
        return info, reward, done


def make_train_env(
    env_id: str,
    n_envs: int,
    seed: int,
    env_kwargs: dict[str, Any],
    vec_env: str = "auto",
) -> VecEnv:
    """The training ``VecEnv``: :class:`AffordanceNavVecEnv` where it applies
    (``vec_env`` ``auto`` or ``vector`` on the cache backend), else ``make_vec_env`` with
    ``DummyVecEnv`` or ``SubprocVecEnv``. Seeds and episodes are the same either way.

    :param env_id: registered env id (the vector env is used for AffNav ids only).
    :param n_envs: parallel episodes.
    :param seed: env ``i`` is seeded ``seed + i``, as ``make_vec_env`` does.
    :param env_kwargs: the env's keyword arguments.
    :param vec_env: one of :data:`VEC_ENVS`.
    """
    if vec_env not in VEC_ENVS:
        raise ValueError(f"unknown vec_env {vec_env!r}; valid: {', '.join(VEC_ENVS)}")
    spec = gym.spec(env_id)
    creator = spec.entry_point
    if isinstance(creator, str):
        creator = load_env_creator(creator)
    merged = {**spec.kwargs, **env_kwargs}  # a registered id may fix some (the live backend)
    batchable = (
        creator is AffordanceNavEnv
        and merged.get("backend", "cache") == "cache"
        and not merged.get("extra_keys")
    )
    if vec_env == "vector" and not batchable:
        raise ValueError(
            "vec_env='vector' needs the AffNav env on the cache backend with no extra keys; "
            "use vec_env='dummy'"
        )
    if vec_env in ("vector", "auto") and batchable:
        env = AffordanceNavVecEnv(n_envs, merged)
        for rank, e in enumerate(env.envs):  # as make_vec_env: action spaces now, envs at reset
            e.action_space.seed(seed + rank)
        env.seed(seed)
        return env
    cls = SubprocVecEnv if vec_env == "subproc" else DummyVecEnv
    return make_vec_env(
        env_id,
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=cls,
        env_kwargs=env_kwargs,
    )


__all__: Sequence[str] = ("AffordanceNavVecEnv", "VEC_ENVS", "make_train_env")

"""The affordance navigation environment.

## Description
The agent is given an affordance such as "heat bread" and must walk, from egocentric RGB, to any
place where it can be done, then issue ``Done``. Target places were mined by Algorithm 1
(:mod:`affnav_sb3.dataset.mining`).

## Action Space
``Discrete(6)``: MoveAhead, RotateLeft, RotateRight, LookUp, LookDown, Done.

## Observation
A ``Dict``: ``rgb`` (uint8, 3×H×W), ``affordance`` (``MultiDiscrete([5, n_targets])``: the
manipulation and target indices), ``detections`` (float32, n_tool_types×5: confidence and a
normalised box per tool type, from the detector that ``detector`` names: by default a learned
one's stored rows), ``frame_index`` (float32 (1,): the frame's row in the dataset's frame order,
so that a model can read offline frozen features instead of recomputing them; the env knows
nothing of models). ``extra_keys`` may add ``depth`` and ``segmentation``.

## Rewards (the paper's Eq. 3)
+5 for Done at the target place nearest the start, +4 for Done at another target place, −0.01
for every other step (including a Done elsewhere, which ends the episode as a failure).

## Termination
Done ends the episode. It is truncated after ``max_steps`` (100; 200 in living rooms, as SAVN).
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from affnav_sb3.dataset import store
from affnav_sb3.dataset.detections import DetectorNoise, GroundTruthDetector, detector_for_scene
from affnav_sb3.dataset.episodes import grid_for, has_start, nearest_targets, sample_episode
from affnav_sb3.dataset.folder import Dataset
from affnav_sb3.dataset.frames import CacheBackend, LiveBackend, View
from affnav_sb3.dataset.learned_detections import CHECKPOINT, LearnedDetections, default_noise
from affnav_sb3.hints import did_you_mean
from affnav_sb3.metrics import spl
from affnav_sb3.planning import MANIPULATIONS
from affnav_sb3.world.grid import ACTIONS

SPLITS = ("train", "val", "test")
BACKENDS = ("cache", "live")
EXTRA_KEYS = ("depth", "segmentation")
#: ``detector=``: a trained detector's stored rows, the instance segmentation's, or those with
#: random misses, jitter and false positives.
DETECTORS = ("learned", "gt", "noisy")
REWARD_NEAREST, REWARD_OTHER, STEP_PENALTY = 5.0, 4.0, -0.01
MAX_STEPS = {"default": 100, "LivingRoom": 200}
#: ``sampling=``: how train episodes are drawn (the paper does not say).
SAMPLINGS = ("manipulation", "scene")


def detector_kwargs(choice: str, dataset: str | Path) -> dict:
    """The env kwargs of a ``--detector`` choice of the CLIs.

    :param choice: ``auto`` (the dataset's ``detector.pt``), ``gt``, ``noisy`` or a checkpoint.
    :param dataset: the dataset folder.
    """
    if choice in ("gt", "noisy"):
        return {"detector": choice}
    path = Path(dataset) / CHECKPOINT if choice == "auto" else Path(choice)
    if not path.is_file() and choice != "auto":
        raise ValueError(f"--detector {choice}: no such file (or use auto, gt, noisy)")
    return {"detector": "learned", "detector_checkpoint": str(path.resolve())}


_DISTANCES: dict[tuple, np.ndarray] = {}
_DISTANCES_MAX = 4096  # int16 arrays of a few thousand states: ~25 MB when full


def _distances_to_targets(data: Dataset, scene: str, affordance: str) -> np.ndarray:
    """BFS distances to an affordance's target places, LRU-cached per process (envs of a
    DummyVecEnv share it), because train resets draw them constantly."""
    key = (data.root, scene, affordance)
    if key in _DISTANCES:
        _DISTANCES[key] = _DISTANCES.pop(key)  # most recently used last
    else:
        if len(_DISTANCES) >= _DISTANCES_MAX:
            _DISTANCES.pop(next(iter(_DISTANCES)))
        rec = data.scenes[scene]
        dist = grid_for(rec["floorplan"]).distances_to(rec["targets"][affordance])
        _DISTANCES[key] = dist.astype(np.int16)
    return _DISTANCES[key]


def _as_int(value: object) -> int | None:
    """``value`` as an int when it is one integer (a Python or NumPy integer, or a one-element
    integer array as a VecEnv passes), else None: ``5.5``, ``"1"`` and ``True`` are not."""
    a = np.asarray(value)
    if a.size != 1 or a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
        return None
    return int(a.reshape(()))


class AffordanceNavEnv(gym.Env):
    """Affordance navigation on a mined dataset (see the module docstring).

    :param dataset: dataset folder; ``None`` reads the default one (``$AFFNAV_HOME/small``),
        which ``python -m affnav_sb3.collect`` or the first ``python -m affnav_sb3.train``
        builds; the env never builds a dataset itself.
    :param split: ``"train"`` samples episodes on the fly; ``"val"``, ``"test"`` walk fixed files.
    :param image_size: side of the square RGB observation.
    :param backend: ``"cache"`` (pre-rendered, memory-mapped) or ``"live"`` (pybullet per step).
    :param max_steps: truncation; ``None`` follows the protocol (100, or 200 in living rooms).
    :param extra_keys: any of ``"depth"`` (live backend) and ``"segmentation"``.
    :param detector: ``"learned"`` reads the rows that
        ``python -m affnav_sb3.perception.train_detector`` stored for ``detector_checkpoint``
        (the env runs no network); ``"gt"`` the instance segmentation's (confidence 1, the
        largest instance per type); ``"noisy"`` those through ``detector_noise``.
    :param detector_checkpoint: the learned detector (default ``DATASET/detector.pt``); only its
        bytes are hashed, to find its rows.
    :param detector_noise: with ``detector="noisy"``, a :class:`DetectorNoise` or its kwargs
        (default: the learned detector's measured rates, ``dataset/data/detector_noise.json``).
    :param scenes: restrict to these scene names (e.g. for a per-room study).
    :param sampling: how ``split="train"`` draws an episode. ``"manipulation"`` (default): a
        manipulation uniformly, then one of its affordances uniformly, then a scene that affords
        it (with a start), so that Heat and Cool, which few scenes afford, are trained as often as
        Put; ``"scene"``: a scene uniformly, then one of its affordances (the earlier default,
        about Put 54%, Store 32%, Wash 8%, Cool 4%, Heat 3% of episodes on ``small``). The paper
        does not say how it samples training episodes; it weights the manipulations equally in
        its evaluation (ALL is their unweighted mean), which the default follows. Either way the
        start state is uniform over the reachable positions that are not target places.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        dataset: str | Path | None = None,
        split: str = "train",
        image_size: int = 64,
        backend: str = "cache",
        max_steps: int | None = None,
        extra_keys: tuple[str, ...] = (),
        detector: str = "learned",
        detector_checkpoint: str | Path | None = None,
        detector_noise=None,
        scenes: list[str] | None = None,
        render_mode: str | None = None,
        sampling: str = "manipulation",
    ):
        if sampling not in SAMPLINGS:
            raise ValueError(f"Unknown sampling {sampling!r}; valid: {', '.join(SAMPLINGS)}")
        if split not in SPLITS:
            raise ValueError(f"Unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
        if backend not in BACKENDS:
            raise ValueError(f"Unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
        bad = [k for k in extra_keys if k not in EXTRA_KEYS]
        if bad:
            raise ValueError(f"Unknown extra keys {bad}; valid: {', '.join(EXTRA_KEYS)}")
        if "depth" in extra_keys and backend != "live":
            raise ValueError(
                "the depth key needs backend='live' (the cache stores RGB and segmentation only)"
            )
        if detector not in DETECTORS:
            raise ValueError(f"Unknown detector {detector!r}; valid: {', '.join(DETECTORS)}")
        if detector_noise is not None and detector != "noisy":
            raise ValueError(f"detector_noise needs detector='noisy' (got detector={detector!r})")
        if detector_checkpoint is not None and detector != "learned":
            raise ValueError(
                f"detector_checkpoint needs detector='learned' (got detector={detector!r})"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"Unknown render_mode {render_mode!r}; valid: rgb_array")
        if _as_int(image_size) is None or image_size < 1:
            raise ValueError(f"image_size must be an integer >= 1, got {image_size!r}")
        if max_steps is not None and (_as_int(max_steps) is None or max_steps < 1):
            raise ValueError(f"max_steps must be None or an integer >= 1, got {max_steps!r}")
        # No dataset: the main job's default, which python -m affnav_sb3.collect (or the first
        # python -m affnav_sb3.train) builds; the env reads datasets and never builds one.
        root = Path(dataset or store.DEFAULT_ROOT / store.DEFAULT_PRESET).expanduser()
        self.data = Dataset.load(root)
        self.split, self.size, self.render_mode = split, image_size, render_mode
        self.max_steps = max_steps
        self.extra_keys = tuple(extra_keys)
        names = [n for n, r in self.data.scenes.items() if r["split"] == split]
        if scenes is not None:
            unknown = sorted(set(scenes) - set(names))
            if unknown:
                raise ValueError(f"Unknown {split} scenes {unknown}; valid: {', '.join(names)}")
            names = list(scenes)
        self.scene_names = names
        if not names:
            raise ValueError(f"dataset {root} has no {split} scenes; {store.rebuild_hint(root)}")
        aff_set = set(self.data.affordances)
        self._train_choices = {
            n: [
                a
                for a in self.data.scenes[n]["targets"]
                if a in aff_set and has_start(self.data.scenes[n], a)
            ]
            for n in names
        }
        self.sampling = sampling
        # sampling="manipulation": manipulation -> its affordances -> the scenes that afford each
        # (with a start), in dataset order so that a seed gives the same draws on every machine.
        self._aff_scenes: dict[str, list[str]] = {}
        for n in names:
            for a in self._train_choices[n]:
                self._aff_scenes.setdefault(a, []).append(n)
        self._manip_affs: dict[str, list[str]] = {}
        for a in self.data.affordances:
            if a in self._aff_scenes:
                m = self.data.scenes[self._aff_scenes[a][0]]["affordance_pairs"][a][0]
                self._manip_affs.setdefault(m, []).append(a)
        self._manips = [m for m in MANIPULATIONS if m in self._manip_affs]
        if split == "train" and not self._manips:
            raise ValueError(
                f"no train scene of {root} ({', '.join(names)}) affords an episode with a start"
            )
        self.episodes = [e for e in self.data.episodes.get(split, []) if e["scene"] in names]
        self._cursor = 0
        self.backend = (
            CacheBackend(root, image_size, self._detector)
            if backend == "cache"
            else LiveBackend(image_size, depth="depth" in extra_keys)
        )
        self.detector = detector
        if detector == "noisy" and detector_noise is None:
            detector_noise = default_noise()
        self.noise = (
            DetectorNoise(**detector_noise) if isinstance(detector_noise, dict) else detector_noise
        )
        self._learned = (
            LearnedDetections(self.data, detector_checkpoint) if detector == "learned" else None
        )
        self._detectors: dict[str, GroundTruthDetector] = {}
        n_tools = len(self.data.tools)
        obs = {
            "rgb": spaces.Box(0, 255, (3, image_size, image_size), np.uint8),
            "affordance": spaces.MultiDiscrete([len(MANIPULATIONS), len(self.data.targets)]),
            "detections": spaces.Box(0.0, 1.0, (n_tools, 5), np.float32),
            # float32 holds every integer below 2**24 exactly: 16.7 M frames.
            "frame_index": spaces.Box(0.0, float(self.data.n_frames - 1), (1,), np.float32),
        }
        if "depth" in extra_keys:
            obs["depth"] = spaces.Box(0.0, 20.0, (image_size, image_size), np.float32)
        if "segmentation" in extra_keys:
            obs["segmentation"] = spaces.Box(
                -1.0, float(n_tools - 1), (image_size, image_size), np.float32
            )
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.episode: dict | None = None

    # ------------------------------------------------------------------ helpers
    def _detector(self, record: dict) -> GroundTruthDetector:
        name = record["scene"]
        if name not in self._detectors:
            self._detectors[name] = detector_for_scene(record, self.data.tools)
        return self._detectors[name]

    def _observe(self) -> dict:
        rec = self.scene
        view: View = self.backend.view(rec, self.state)
        if self._learned is not None:
            det = self._learned.rows(rec["scene"], self.state)
        elif view.detections is not None:
            det = view.detections
        else:
            det = self._detector(rec)(view.instance)
        if self.noise is not None:
            det = self.noise.apply(det, self.np_random)
        obs = {
            "rgb": view.rgb,
            "affordance": self._affordance_obs.copy(),
            "detections": det,
            "frame_index": np.array([self._frame_offset + self.state], dtype=np.float32),
        }
        if "depth" in self.extra_keys:
            obs["depth"] = np.clip(view.depth, 0, 20).astype(np.float32)
        if "segmentation" in self.extra_keys:
            rows = self._detector(rec).rows
            inst = view.instance.astype(np.int64)
            obs["segmentation"] = np.where(
                inst >= 0, rows[np.clip(inst, 0, len(rows) - 1)], -1
            ).astype(np.float32)
        return obs

    def _info(self) -> dict:
        ep = self.episode
        return {
            "spl": self._spl,
            "path_length": self.path_length,
            "shortest_path_length": ep["shortest_path_length"],
            "affordance": ep["affordance"],
            "manipulation": ep["manipulation"],
            "scene": ep["scene"],
            "episode_id": ep["episode_id"],
        }

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        if seed is not None:  # a seeded reset restarts the walk through the fixed episodes
            self._cursor = 0
        if self.split == "train":
            rng = self.np_random
            aff = options.get("affordance")
            if aff is None and self.sampling == "manipulation":
                affs = self._manip_affs[self._manips[int(rng.integers(len(self._manips)))]]
                aff = affs[int(rng.integers(len(affs)))]
            if aff is not None:
                names = self._aff_scenes.get(aff)
                if not names:
                    self._unknown_affordance(aff)
                name = names[int(rng.integers(len(names)))]
            else:  # sampling="scene"
                name = self.scene_names[int(rng.integers(len(self.scene_names)))]
                choices = self._train_choices[name]
                aff = choices[int(rng.integers(len(choices)))]
            self.episode = sample_episode(
                self.data.scenes[name],
                aff,
                self.np_random,
                to_targets=self._distances(name, aff),
                with_nearest=False,
            )
        else:
            if not self.episodes:
                raise ValueError(
                    f"no {self.split} episodes in {self.data.root}; "
                    f"{store.rebuild_hint(self.data.root)}"
                )
            if "episode_id" in options:
                k = int(options["episode_id"])
                if not 0 <= k < len(self.episodes):
                    raise ValueError(
                        f"episode_id {k} out of range; valid: 0-{len(self.episodes) - 1}"
                    )
                self._cursor = k
            self.episode = self.episodes[self._cursor % len(self.episodes)]
            self._cursor = (self._cursor + 1) % len(self.episodes)
        ep = self.episode
        self.scene = self.data.scenes[ep["scene"]]
        self._frame_offset = self.data.frame_offsets[ep["scene"]]
        self.grid = grid_for(ep["floorplan"])
        x, z, rot, hor = ep["start"]
        self.state = self.grid.state_id(self.grid.position_index(x, z), rot, hor)
        self._start = self.state
        self.targets = set(ep["target_places"])
        man = MANIPULATIONS.index(ep["manipulation"])
        self._affordance_obs = np.array(
            [man, self.data.targets.index(ep["target"])], dtype=np.int64
        )
        self.path_length = 0
        self._spl = 0.0
        self.trajectory = [self.grid.decode(self.state)[0]]
        room = self.scene["room_type"]
        self._limit = self.max_steps or MAX_STEPS.get(room, MAX_STEPS["default"])
        return self._observe(), self._info()

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        a = _as_int(action)
        if a is None or a not in range(len(ACTIONS)):
            raise ValueError(
                f"action {action!r} is not an integer in 0-{len(ACTIONS) - 1} "
                f"({', '.join(ACTIONS)})"
            )
        self.path_length += 1
        terminated, reward, success = False, STEP_PENALTY, False
        if ACTIONS[a] == "Done":
            terminated = True
            pos = self.grid.decode(self.state)[0]
            if pos in self.targets:
                success = True
                if "nearest_targets" not in self.episode:  # train episodes: E* on demand
                    self.episode["nearest_targets"] = nearest_targets(
                        self.grid, self._start, self.episode["target_places"]
                    )
                nearest = pos in self.episode["nearest_targets"]
                reward = REWARD_NEAREST if nearest else REWARD_OTHER
        else:
            self.state = int(self.grid.transitions[self.state, a])
            self.trajectory.append(self.grid.decode(self.state)[0])
        truncated = not terminated and self.path_length >= self._limit
        if terminated or truncated:
            self._spl = spl(success, self.path_length, self.episode["shortest_path_length"])
        info = self._info()
        if terminated or truncated:
            info["is_success"] = success
            # Where and how the episode ended, for the analysis of failures: Done or the step
            # limit, the final position, and the movement actions left to the nearest target.
            info["stopped_by"] = "done" if terminated else "timeout"
            info["position"] = int(self.grid.decode(self.state)[0])
            info["distance_left"] = int(self._oracle_dist()[self.state])
        return self._observe(), reward, terminated, truncated, info

    def _unknown_affordance(self, text: str):
        hint = did_you_mean(text, self.data.affordances, n=5)
        raise ValueError(
            f"No {self.split} scene affords {text!r}.{hint} Valid affordances: "
            f"{', '.join(self.data.affordances[:8])}, ... "
            f"({len(self.data.affordances)} in all)"
        )

    def oracle_action(self) -> int:
        """The next action of a shortest path to the nearest target place (then Done)."""
        if self.grid.decode(self.state)[0] in self.targets:
            return ACTIONS.index("Done")
        dist = self._oracle_dist()
        nxt = self.grid.transitions[self.state]
        return int(np.argmin(np.where(dist[nxt] >= 0, dist[nxt], 1 << 30)))

    def _oracle_dist(self) -> np.ndarray:
        return self._distances(self.episode["scene"], self.episode["affordance"])

    def _distances(self, scene: str, affordance: str) -> np.ndarray:
        """Movement actions to the nearest target place from every state."""
        return _distances_to_targets(self.data, scene, affordance)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from affnav_sb3.envs.topdown import side_by_side

        return side_by_side(self)

    def close(self):
        self.backend.close()

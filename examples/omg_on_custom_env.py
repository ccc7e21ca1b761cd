"""OMGExtractor on your own environment, with your own small graph (no AffNav dataset needed).

    python examples/omg_on_custom_env.py [--steps 1000]

The toy world is a corridor of stations. Each station holds one appliance; the agent is asked
for an affordance such as ("Heat", "Bread") and must say Done at a station whose appliance
affords it. Any environment works with OMGExtractor if its observation is a Dict with

- ``rgb``: Box uint8 (3, H, W);
- ``affordance``: MultiDiscrete([n_manipulations, n_targets]);
- ``detections``: Box float32 (n_tools, 5), one row per tool type: confidence, x1, y1, x2, y2
  in [0, 1], all zeros when the tool is not in view;

and the graph lists the same manipulations, tools (in detection-row order) and targets. The
core usage is the five lines in ``main``.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C
from stable_baselines3.common.env_util import make_vec_env

from affnav_sb3.extractors import omg_policy_kwargs
from affnav_sb3.graph import OMGraph, hashed_word_vectors

MANIPULATIONS = ["Heat", "Cool", "Wash"]
TOOLS = ["Microwave", "Fridge", "Sink", "Toaster"]
TARGETS = ["Bread", "Apple", "Mug"]
# Which (manipulation, target) each tool affords: the toy world's physics.
AFFORDS = {
    "Microwave": {("Heat", "Bread"), ("Heat", "Apple"), ("Heat", "Mug")},
    "Fridge": {("Cool", "Bread"), ("Cool", "Apple"), ("Cool", "Mug")},
    "Sink": {("Wash", "Apple"), ("Wash", "Mug")},
    "Toaster": {("Heat", "Bread")},
}
COLOURS = np.array([[200, 40, 40], [40, 40, 220], [40, 200, 200], [220, 160, 30]], np.uint8)


def toy_graph() -> OMGraph:
    """The graph a user would mine or write down for this world."""
    # How often each tool was at a place affording each manipulation, and how many such places.
    counts = [[3, 0, 0, 1], [0, 3, 0, 0], [0, 0, 2, 0]]
    interaction = [
        [int(any((m, g) in AFFORDS[t] for m in MANIPULATIONS)) for t in TOOLS] for g in TARGETS
    ]
    names = MANIPULATIONS + TOOLS + TARGETS
    return OMGraph.from_counts(
        MANIPULATIONS,
        TOOLS,
        TARGETS,
        counts,
        [3, 3, 2],
        interaction,
        node_vectors=hashed_word_vectors(names),
    )


class StationCorridorEnv(gym.Env):
    """Move Left/Right along 5 stations; Done at a station that affords the asked affordance.

    Reward: +5 for Done at a right station, -1 for Done elsewhere (ends the episode), -0.01 per
    move. Episodes last at most 30 steps.
    """

    metadata = {"render_modes": []}
    N_STATIONS, SIZE = 5, 64

    def __init__(self) -> None:
        self.observation_space = spaces.Dict(
            rgb=spaces.Box(0, 255, (3, self.SIZE, self.SIZE), np.uint8),
            affordance=spaces.MultiDiscrete([len(MANIPULATIONS), len(TARGETS)]),
            detections=spaces.Box(0.0, 1.0, (len(TOOLS), 5), np.float32),
        )
        self.action_space = spaces.Discrete(3)  # Left, Right, Done

    def _obs(self) -> dict[str, np.ndarray]:
        tool = self._stations[self._pos]
        x1, y1 = 0.2 + 0.1 * self._jitter[self._pos]
        box = np.array([x1, y1, x1 + 0.5, y1 + 0.5], np.float32)
        rgb = np.full((3, self.SIZE, self.SIZE), 90, np.uint8)
        c0, r0, c1, r1 = (box * self.SIZE).astype(int)
        rgb[:, r0:r1, c0:c1] = COLOURS[tool][:, None, None]
        det = np.zeros((len(TOOLS), 5), np.float32)
        det[tool] = (0.9, *box)
        return {"rgb": rgb, "affordance": self._goal.copy(), "detections": det}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._stations = self.np_random.integers(len(TOOLS), size=self.N_STATIONS)
        # Boxes sit on a 3 x 3 grid of offsets, so the world has 4 x 9 distinct frames. The
        # frozen ResNets run once per distinct frame (the extractor memoises their outputs by
        # the frame's bytes), which keeps this example under a minute on 2 CPU cores; a
        # real-valued jitter would run both ResNets on every step.
        self._jitter = self.np_random.integers(3, size=(self.N_STATIONS, 2)) / 2
        affordable = sorted({a for t in self._stations for a in AFFORDS[TOOLS[t]]})
        m, g = affordable[self.np_random.integers(len(affordable))]
        self._goal = np.array([MANIPULATIONS.index(m), TARGETS.index(g)])
        self._pos, self._t = int(self.np_random.integers(self.N_STATIONS)), 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        self._t += 1
        if action == 2:
            goal = (MANIPULATIONS[self._goal[0]], TARGETS[self._goal[1]])
            ok = goal in AFFORDS[TOOLS[self._stations[self._pos]]]
            return self._obs(), (5.0 if ok else -1.0), True, False, {"is_success": ok}
        self._pos = int(np.clip(self._pos + (1 if action == 1 else -1), 0, self.N_STATIONS - 1))
        return self._obs(), -0.01, False, self._t >= 30, {}


def success_rate(model: A2C, episodes: int = 50, seed: int = 100) -> float:
    """Greedy success rate over ``episodes`` seeded episodes, all stepped together: one batched
    ``predict`` per step instead of one per episode and step (50x fewer network calls)."""
    env = make_vec_env(StationCorridorEnv, n_envs=episodes, seed=seed)  # episode i: seed + i
    obs = env.reset()
    finished = np.zeros(episodes, bool)
    wins = np.zeros(episodes, bool)
    while not finished.all():
        actions, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = env.step(actions)
        for i in np.flatnonzero(dones & ~finished):  # only each env's first episode counts
            finished[i], wins[i] = True, bool(infos[i].get("is_success", False))
    env.close()
    return float(wins.mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    th.set_num_threads(2)

    # --- the core usage ---------------------------------------------------------------------
    graph = toy_graph()  # or OMGraph.load("graph.json")
    env = make_vec_env(StationCorridorEnv, n_envs=8, seed=0)
    policy_kwargs = omg_policy_kwargs(graph, gcn_preset="cpu")  # + classifier_path="clf.pt"
    model = A2C("MultiInputPolicy", env, policy_kwargs=policy_kwargs, seed=0)
    untrained = success_rate(model)  # the same network before learning
    model.learn(args.steps)
    # -----------------------------------------------------------------------------------------

    print(f"graph |V|={graph.n_nodes}, features_dim={model.policy.features_extractor.features_dim}")
    print(
        f"greedy success rate, 50 episodes: untrained {untrained:.2f}, "
        f"after {model.num_timesteps} steps {success_rate(model):.2f}"
    )


if __name__ == "__main__":
    main()

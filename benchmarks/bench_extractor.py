"""Speed of OMGExtractor on CPU: forward+backward per batch, and A2C env steps per second.

    python benchmarks/bench_extractor.py [--threads 2] [--steps 6000] [--widths 64,128,256]

It prints

1. the forward+backward time of a batch of 60 observations (A2C's 12 envs x n_steps 5) for
   the ``cpu`` and ``paper`` GCN presets (plus any ``--widths`` tried as 3-layer GCNs);
2. A2C training throughput (env steps/s, whole ``learn`` loop) with 12 ``DummyVecEnv`` copies of
   a cheap fake env that emits the AffNav observation contract (with ``frame_index``), in the
   same process and interleaved rounds: OMGExtractor(cpu) and (paper) reading their frozen
   outputs from offline feature tables (as ``affnav_sb3.train`` does), OMGExtractor(cpu)
   computing them live (the route before tables), SB3's default ``CombinedExtractor``, and
   SB3's floor: an extractor that computes nothing (:class:`FloorExtractor`).
   The last line is the ratio OMG(cpu, table) / CombinedExtractor (target >= 1.0).

The graph has the size expected of the AffNav dataset (5 manipulations, 32 tool types, 60
target types, 384-d word vectors) so the numbers transfer. The target that the ``cpu`` preset
was chosen for: >= 1,000 env steps/s with 2 torch threads. On the 2-core development machine
(``--widths 96,128``, quiet, medians of 4 rounds): OMG cpu (64, 64, 32) 1106 env steps/s,
(96, 96, 48) 1050, (128, 128, 64) 953, SB3 CombinedExtractor 1813; forward+backward of 60
observations 23 ms (cpu preset), 310 ms (paper GCN), 428 ms (paper GCN + ResNet-18 x1.0).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv

from affnav_sb3.extractors.omg import OMGExtractor, omg_policy_kwargs
from affnav_sb3.graph.gcn import GCN_PRESETS
from affnav_sb3.graph.omg import OMGraph, hashed_word_vectors
from affnav_sb3.planning.problem import MANIPULATIONS

N_TOOLS, N_TARGETS, IMAGE = 32, 60, 64


def make_graph(n_tools: int = N_TOOLS, n_targets: int = N_TARGETS, seed: int = 0) -> OMGraph:
    rng = np.random.default_rng(seed)
    manip = list(MANIPULATIONS)
    tools = [f"Tool{i}" for i in range(n_tools)]
    targets = [f"Target{i}" for i in range(n_targets)]
    counts = rng.integers(1, 20, (len(manip), n_tools)) * (rng.random((len(manip), n_tools)) < 0.3)
    return OMGraph.from_counts(
        manip,
        tools,
        targets,
        cooccurrence_counts=counts,
        manipulation_totals=[20] * len(manip),
        interaction=rng.random((n_targets, n_tools)) < 0.15,
        node_vectors=hashed_word_vectors(manip + tools + targets),
    )


POOL = 64


def contract_space(n_tools: int = N_TOOLS, n_targets: int = N_TARGETS) -> spaces.Dict:
    return spaces.Dict(
        rgb=spaces.Box(0, 255, (3, IMAGE, IMAGE), np.uint8),
        affordance=spaces.MultiDiscrete([len(MANIPULATIONS), n_targets]),
        detections=spaces.Box(0.0, 1.0, (n_tools, 5), np.float32),
        frame_index=spaces.Box(0.0, float(POOL - 1), (1,), np.float32),
    )


class FakeContractEnv(gym.Env):
    """Emits contract observations from a pre-made pool, so the env costs ~nothing."""

    metadata = {"render_modes": []}

    def __init__(self, seed: int = 0, pool: int = POOL, horizon: int = 50) -> None:
        self.observation_space = contract_space()
        self.action_space = spaces.Discrete(6)
        rng = np.random.default_rng(0)  # one frame pool for every env: the table's frames
        self._rgb = rng.integers(0, 256, (pool, 3, IMAGE, IMAGE), dtype=np.uint8)
        det = np.zeros((pool, N_TOOLS, 5), np.float32)
        seen = rng.random((pool, N_TOOLS)) < 0.15
        xy = np.sort(rng.random((pool, N_TOOLS, 2, 2)), axis=2)  # x1<x2, y1<y2
        det[..., 0] = rng.random((pool, N_TOOLS))
        det[..., 1], det[..., 3] = xy[..., 0, 0], xy[..., 1, 0]
        det[..., 2], det[..., 4] = xy[..., 0, 1], xy[..., 1, 1]
        self._det = det * seen[..., None]
        self._rng, self._horizon, self._t = np.random.default_rng(seed), horizon, 0
        self._aff = np.zeros(2, np.int64)

    def _obs(self) -> dict[str, np.ndarray]:
        i = int(self._rng.integers(len(self._rgb)))
        return {
            "rgb": self._rgb[i],
            "affordance": self._aff.copy(),
            "detections": self._det[i],
            "frame_index": np.array([i], np.float32),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._t = 0
        self._aff = np.array(
            [self._rng.integers(len(MANIPULATIONS)), self._rng.integers(N_TARGETS)], np.int64
        )
        return self._obs(), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        self._t += 1
        done = int(action) == 5
        return self._obs(), (1.0 if done else -0.01), done, self._t >= self._horizon, {}


def time_forward_backward(
    space: spaces.Dict, graph: OMGraph, batch: int = 60, reps: int = 10, **kwargs: Any
) -> float:
    """Median seconds of one forward+backward pass over a batch of fresh observations (the
    frozen-classifier cache is off, so every pass pays for the classifier)."""
    ext = OMGExtractor(space, graph, classifier_cache_size=0, **kwargs)
    raw = [space.sample() for _ in range(batch)]
    obs = {k: th.as_tensor(np.stack([o[k] for o in raw])) for k in space.spaces}
    pre = preprocess_obs(obs, space)
    times = []
    for _ in range(reps + 2):
        t0 = time.perf_counter()
        ext(pre).square().mean().backward()
        times.append(time.perf_counter() - t0)
    return float(np.median(times[2:]))


class FloorExtractor(BaseFeaturesExtractor):
    """Reads one number of the observation and computes nothing: A2C with it measures SB3's
    own per-step cost (rollout buffer, ``DummyVecEnv`` with Dict observations, the update) on
    the fake env, the ceiling of any extractor's env-steps/s in this loop."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        super().__init__(observation_space, features_dim=1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return observations["frame_index"]


def make_a2c(policy_kwargs: dict[str, Any] | None, seed: int = 0, table: bool = False) -> A2C:
    """A2C on 12 fake envs; ``table``: attach in-memory feature tables of the frame pool, as
    ``affnav_sb3.features.attach`` attaches the dataset's."""
    env = DummyVecEnv([lambda i=i: FakeContractEnv(seed=i) for i in range(12)])
    model = A2C("MultiInputPolicy", env, policy_kwargs=policy_kwargs, seed=seed, device="cpu")
    if table:
        ext = model.policy.features_extractor
        frames = th.as_tensor(env.envs[0]._rgb).float() / 255.0
        for name in ext.frozen_networks:
            rows = ext.network_rows(name, frames).numpy()
            ext.attach_feature_table(name, rows, ext.network_key(name))
    model.learn(600)  # warm-up: allocator, first-call overheads
    return model


def steps_per_second(model: A2C, steps: int) -> float:
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=2400, help="timed A2C env steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument(
        "--widths", default="", help="extra GCN widths w to time as (w, w, w/2), e.g. 64,256"
    )
    args = parser.parse_args()
    try:
        given = [int(w) for w in filter(None, args.widths.split(","))]
        if any(w < 2 for w in given):  # the third layer is w // 2 wide
            raise ValueError
    except ValueError:
        sys.exit(
            f"error: --widths {args.widths}: not a list of GCN widths; "
            "valid: comma-separated integers >= 2, e.g. 64,256"
        )
    th.set_num_threads(args.threads)
    th.manual_seed(0)

    widths = [(w, w, w // 2) for w in given]
    graph, space = make_graph(), contract_space()
    print(f"load average before: {os.getloadavg()[0]:.2f} (other processes skew the timings)")
    print(
        f"graph: {graph.n_manipulations} manipulations, {graph.n_tools} tools, "
        f"{graph.n_targets} targets, |V|={graph.n_nodes}; rgb {IMAGE}x{IMAGE}; "
        f"torch threads={th.get_num_threads()}"
    )
    print("\nforward+backward, batch of 60 observations (median of 10, classifier cache off)")
    configs: dict[str, dict[str, Any]] = {f"preset {k}": dict(gcn_preset=k) for k in GCN_PRESETS}
    configs["preset paper + ResNet-18 x1.0"] = dict(gcn_preset="paper", classifier_width=1.0)
    for w in widths:
        configs[f"GCN {w}"] = dict(gcn_widths=w)
    for name, kw in configs.items():
        shown = kw.get("gcn_widths") or GCN_PRESETS[kw["gcn_preset"]]
        ms = 1000 * time_forward_backward(space, graph, **kw)
        print(f"  {name:30s} GCN {str(tuple(shown)):18s}: {ms:7.1f} ms")

    print(
        f"\nA2C, 12 DummyVecEnv fake envs: {args.rounds} interleaved rounds of {args.steps} env "
        "steps per model (the best round is the least disturbed by other processes)"
    )
    models = {
        "OMG(cpu, table)": make_a2c(omg_policy_kwargs(graph, gcn_preset="cpu"), table=True),
        "OMG(paper, table)": make_a2c(omg_policy_kwargs(graph, gcn_preset="paper"), table=True),
        "OMG(cpu, live)": make_a2c(omg_policy_kwargs(graph, gcn_preset="cpu")),
    }
    for w in widths:
        kw = omg_policy_kwargs(graph, gcn_widths=w)
        models[f"OMG(GCN {w}, table)"] = make_a2c(kw, table=True)
    models["CombinedExtractor (SB3)"] = make_a2c(None)
    models["SB3 floor (no extractor)"] = make_a2c(
        dict(features_extractor_class=FloorExtractor, net_arch=[64])
    )
    rates: dict[str, list[float]] = {k: [] for k in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            rates[name].append(steps_per_second(model, args.steps))
    med = {k: float(np.median(v)) for k, v in rates.items()}
    best = {k: float(np.max(v)) for k, v in rates.items()}
    print(f"  {'':30s}  {'median':>7s} {'best':>7s}  env steps/s")
    for name in rates:
        runs = ", ".join(f"{r:.0f}" for r in rates[name])
        print(f"  {name:30s}: {med[name]:7.0f} {best[name]:7.0f}   (runs: {runs})")
    combined = med["CombinedExtractor (SB3)"]
    for name in ("OMG(paper, table)", "OMG(cpu, live)", "SB3 floor (no extractor)"):
        print(f"  ratio {name} / Combined (median): {med[name] / combined:.2f}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    ratio = med["OMG(cpu, table)"] / combined
    print(f"ratio OMG(cpu, table) / CombinedExtractor (median): {ratio:.2f}")


if __name__ == "__main__":
    main()

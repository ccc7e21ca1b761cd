"""Env-only throughput: steps/s of AffordanceNav with a random policy and no learning.

    python benchmarks/bench_env.py [--dataset ~/.cache/affnav_sb3/small] [--steps 50000]
        [--live-steps 3000] [--vec-steps 30000] [--n-envs 12] [--start-method forkserver]

It prints, each against its target with PASS/FAIL where there is one:

(a) the cache backend, ``gymnasium.make("AffNav/AffordanceNav-v0", dataset=..., split="train")``
    in this process, warm (every train scene's frame cache built and opened, and a warm-up
    loop run first). Target >= 20,000 steps/s. Its detections are the learned detector's stored
    rows (the default). The same loop with ``detector="gt"`` (the cached ground-truth rows) is
    timed in 3 rounds interleaved with it, and the learned / gt ratio of the medians says
    whether the learned detector costs speed.
(b) the live backend, ``"AffNav/AffordanceNavLive-v0"`` at 64x64, as registered (every train
    scene; the backend keeps up to 32 scenes open), and, to separate
    render cost from scene building, restricted to 4 train scenes that stay open. Target
    >= 1,000 steps/s. Then the cache / live ratio of this run.
(c) SB3 ``make_vec_env`` with ``--n-envs`` cache-backend envs, ``DummyVecEnv`` vs
    ``SubprocVecEnv`` (``--start-method``), stepping a batch of random actions per
    ``vec_env.step``; steps/s counts single-env steps, and which one is faster. ``--skip-vec``
    skips (c) alone.
(d) the batched :class:`~affnav_sb3.envs.vector.AffordanceNavVecEnv` against ``DummyVecEnv``
    at each of ``--vector-envs`` (12 32 64), in interleaved rounds: microseconds per env step.
    Target <= 5 us per env step at 64 envs. ``--only-vector`` runs (d) alone. Also the vector
    env's two observation routes, every frame gathered into one RAM array or read per env from
    the memory-mapped scene caches (``max_gather_bytes``), with the anonymous RAM each one's
    construction took.

Actions are uniform over the 6 actions (Done included, so episodes last ~6 steps and resets
are frequent); the time spent in ``reset`` is printed separately for (a) and (b). Seeded by
``--seed``. Workers get ``OMP_NUM_THREADS=1`` and one torch thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy/torch; inherited by workers

import argparse  # noqa: E402
import multiprocessing  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv  # noqa: E402

import affnav_sb3  # noqa: E402, F401  (registers the env ids)
from affnav_sb3.dataset.folder import Dataset  # noqa: E402
from affnav_sb3.dataset.store import DatasetError  # noqa: E402
from affnav_sb3.envs.affordance_nav import DETECTORS  # noqa: E402

CACHE_ID, LIVE_ID = "AffNav/AffordanceNav-v0", "AffNav/AffordanceNavLive-v0"
TARGET_CACHE, TARGET_LIVE = 20_000, 1_000
TARGET_VECTOR_US = 5.0  # per env step, at 64 envs


def verdict(value: float, target: float) -> str:
    return "PASS" if value >= target else "FAIL"


def warm_cache(env: gym.Env) -> gym.Env:
    """Build (if missing) and open every scene's frame cache, so timing never renders."""
    base = env.unwrapped
    for name in base.scene_names:
        base.backend._load(base.data.scenes[name])  # builds lazily, then memory-maps
    return env


def make_cache_env(dataset: str, detector: str = "learned") -> gym.Env:
    """A warm cache-backend env (module level, so SubprocVecEnv workers can build it)."""
    torch.set_num_threads(1)
    return warm_cache(gym.make(CACHE_ID, dataset=dataset, split="train", detector=detector))


def run_single(env: gym.Env, steps: int, seed: int) -> tuple[float, float, int]:
    """Step ``env`` with random actions; returns (total s, s in reset, episodes)."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(env.action_space.n, size=steps)
    t_reset, episodes = 0.0, 0
    t0 = time.perf_counter()
    env.reset(seed=seed)
    t_reset += time.perf_counter() - t0
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            t1 = time.perf_counter()
            env.reset()
            t_reset += time.perf_counter() - t1
            episodes += 1
    return time.perf_counter() - t0, t_reset, episodes


def report_single(label: str, steps: int, timing, target: float | None) -> float:
    total, t_reset, episodes = timing
    rate = steps / total
    tail = f"  target >= {target:,} steps/s  {verdict(rate, target)}" if target else ""
    print(
        f"  {label}: {rate:,.0f} steps/s ({steps} steps in {total:.2f} s; {episodes} episodes, "
        f"{t_reset / total:.0%} of the time in reset, {t_reset / max(episodes, 1) * 1e3:.2f} ms "
        f"per reset; {(total - t_reset) / steps * 1e6:.0f} us per step){tail}"
    )
    return rate


def run_vec(vec_env, steps: int, seed: int) -> float:
    """Single-env steps/s of ``vec_env`` stepping batches of random actions."""
    n = vec_env.num_envs
    rng = np.random.default_rng(seed)
    vec_env.seed(seed)
    vec_env.reset()
    for _ in range(50):  # warm-up: page in frames, settle the workers
        vec_env.step(rng.integers(6, size=n))
    batches = max(steps // n, 1)
    actions = rng.integers(6, size=(batches, n))
    t0 = time.perf_counter()
    for a in actions:
        vec_env.step(a)
    return batches * n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="~/.cache/affnav_sb3/small")
    ap.add_argument("--steps", type=int, default=50_000, help="cache-backend steps, (a)")
    ap.add_argument("--warmup", type=int, default=5_000, help="untimed cache-backend steps")
    ap.add_argument("--live-steps", type=int, default=3_000, help="live-backend steps, (b)")
    ap.add_argument("--vec-steps", type=int, default=30_000, help="single-env steps per VecEnv")
    ap.add_argument("--n-envs", type=int, default=12)
    ap.add_argument(
        "--start-method",
        default="forkserver",
        choices=multiprocessing.get_all_start_methods(),
        help="SubprocVecEnv start method",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-vec", action="store_true", help="skip (c); (d) still runs")
    ap.add_argument("--vector-envs", type=int, nargs="+", default=[12, 32, 64], help="(d)")
    ap.add_argument("--only-vector", action="store_true", help="run (d) alone")
    ap.add_argument("--vector-detector", default="learned", choices=DETECTORS, help="(d)")
    args = ap.parse_args()
    counts = [("--steps", args.steps, 1), ("--live-steps", args.live_steps, 1)]
    counts += [("--warmup", args.warmup, 0), ("--n-envs", args.n_envs, 1)]
    for flag, value, low in counts + [("--vector-envs", n, 1) for n in args.vector_envs]:
        if value < low:
            sys.exit(f"error: {flag} {value}: too small; valid: an integer >= {low}")
    dataset = str(Path(args.dataset).expanduser())
    try:  # what the envs load first (once per process), so a bad folder fails before (a)
        Dataset.load(dataset)
    except DatasetError as e:
        sys.exit(f"error: --dataset {args.dataset}: {str(e).splitlines()[0]}")
    torch.set_num_threads(1)
    print(
        f"dataset {dataset}; load average at start {os.getloadavg()[0]:.2f} "
        f"({os.cpu_count()} CPUs); OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}"
    )

    if args.only_vector:
        bench_vector(dataset, args.vector_envs, args.vec_steps, args.seed, args.vector_detector)
        print(f"load average at end {os.getloadavg()[0]:.2f}")
        return
    print("(a) cache backend, one process, warm")
    t0 = time.perf_counter()
    env = make_cache_env(dataset)
    print(
        f"  make + open {len(env.unwrapped.scene_names)} scene caches: "
        f"{time.perf_counter() - t0:.1f} s"
    )
    gt_env = make_cache_env(dataset, detector="gt")
    # Both warm before either is timed: the BFS distances to targets are cached per process,
    # so whichever ran first would pay for both.
    for e in (env, gt_env):
        run_single(e, args.warmup, args.seed + 1)
    timings = {"learned": [], "gt": []}
    for _ in range(3):  # interleaved rounds, medians reported
        for name, e in (("learned", env), ("gt", gt_env)):
            timings[name].append(run_single(e, args.steps, args.seed))
    med = {k: sorted(v, key=lambda t: t[0])[1] for k, v in timings.items()}
    cache_rate = report_single(CACHE_ID, args.steps, med["learned"], TARGET_CACHE)
    gt_rate = report_single(f"{CACHE_ID}, detector='gt'", args.steps, med["gt"], None)
    print(
        f"  ratio learned / gt detections (medians of 3 interleaved rounds): "
        f"{cache_rate / gt_rate:.2f}"
    )
    env.close()
    gt_env.close()

    print("(b) live backend, 64x64")

    def live(label: str, scenes: list[str] | None) -> float:
        env = gym.make(LIVE_ID, dataset=dataset, split="train", scenes=scenes)
        run_single(env, 200, args.seed + 1)  # opens the scenes
        rate = report_single(
            label, args.live_steps, run_single(env, args.live_steps, args.seed), TARGET_LIVE
        )
        env.close()
        return rate

    names = gym.make(LIVE_ID, dataset=dataset, split="train").unwrapped.scene_names
    live_rate = live(f"{LIVE_ID} ({len(names)} train scenes, up to 32 kept open)", None)
    four = names[:: max(len(names) // 4, 1)][:4]
    live4_rate = live(f"{LIVE_ID} (scenes={four}, all open)", four)
    print(
        f"  ratio cache / live: {cache_rate / live_rate:.1f}x "
        f"(cache / live with 4 open scenes: {cache_rate / live4_rate:.1f}x)"
    )

    if not args.skip_vec:
        bench_make_vec_env(dataset, args.n_envs, args.vec_steps, args.seed, args.start_method)
    bench_vector(dataset, args.vector_envs, args.vec_steps, args.seed, args.vector_detector)
    print(f"load average at end {os.getloadavg()[0]:.2f}")


def bench_make_vec_env(dataset: str, n_envs: int, steps: int, seed: int, method: str) -> None:
    """(c): SB3 ``make_vec_env`` as ``DummyVecEnv`` against ``SubprocVecEnv``."""
    print(f"(c) make_vec_env, {n_envs} cache-backend envs, batched random actions")
    rates = {}
    for cls, kwargs in ((DummyVecEnv, None), (SubprocVecEnv, {"start_method": method})):
        t0 = time.perf_counter()
        vec_env = make_vec_env(
            make_cache_env,
            n_envs=n_envs,
            seed=seed,
            env_kwargs={"dataset": dataset},
            vec_env_cls=cls,
            vec_env_kwargs=kwargs,
        )
        made = time.perf_counter() - t0
        rates[cls.__name__] = rate = run_vec(vec_env, steps, seed)
        vec_env.close()
        extra = f", start_method={method}" if kwargs else ""
        print(f"  {cls.__name__}{extra}: {rate:,.0f} steps/s (made and warmed in {made:.1f} s)")
    best = max(rates, key=rates.__getitem__)
    other = min(rates, key=rates.__getitem__)
    print(f"  faster: {best} ({rates[best] / rates[other]:.2f}x {other})")


def rss_anon_gb() -> float | None:
    """This process's anonymous resident memory (Linux ``/proc``; None elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) / 1e6
    except OSError:
        pass
    return None


def bench_vector(dataset: str, sizes: list[int], steps: int, seed: int, detector: str) -> None:
    """(d): the batched vector env against DummyVecEnv, 3 interleaved rounds per size; and the
    vector env's two observation routes (every frame gathered into one RAM array, or read per
    env from the memory-mapped scene caches), with the RAM each route's construction took."""
    from affnav_sb3.envs.vector import AffordanceNavVecEnv, make_train_env

    print(f"(d) AffordanceNavVecEnv against DummyVecEnv, {detector} detections, random actions")
    kwargs = {"dataset": dataset, "split": "train", "detector": detector}
    for n in sizes:
        envs = {
            "DummyVecEnv": make_vec_env(
                make_cache_env,
                n_envs=n,
                seed=seed,
                env_kwargs={"dataset": dataset, "detector": detector},
                vec_env_cls=DummyVecEnv,
            ),
        }
        envs["AffordanceNavVecEnv"] = make_train_env(CACHE_ID, n, seed, kwargs, vec_env="vector")
        ram = {}
        for name, limit in (("gathered", 1 << 40), ("per-scene", 0)):
            before = rss_anon_gb()
            envs[name] = AffordanceNavVecEnv(n, kwargs, max_gather_bytes=limit)
            after = rss_anon_gb()
            ram[name] = None if before is None else after - before
        warm_cache(envs["AffordanceNavVecEnv"].envs[0])
        rates: dict[str, list[float]] = {k: [] for k in envs}
        for _ in range(3):
            for name, e in envs.items():
                rates[name].append(run_vec(e, steps, seed))
        med = {k: sorted(v)[1] for k, v in rates.items()}
        us = 1e6 / med["AffordanceNavVecEnv"]
        target = (
            f"  target <= {TARGET_VECTOR_US} us  {'PASS' if us <= TARGET_VECTOR_US else 'FAIL'}"
        )
        print(
            f"  {n} envs: DummyVecEnv {med['DummyVecEnv']:,.0f} steps/s "
            f"({1e6 / med['DummyVecEnv']:.1f} us/step); AffordanceNavVecEnv "
            f"{med['AffordanceNavVecEnv']:,.0f} steps/s ({us:.1f} us/step; "
            f"{med['AffordanceNavVecEnv'] / med['DummyVecEnv']:.2f}x)" + (target if n == 64 else "")
        )
        gb = {k: "?" if v is None else f"{v:.2f} GB" for k, v in ram.items()}
        default = "gathered" if envs["AffordanceNavVecEnv"].gathered else "per-scene"
        print(
            f"  {n} envs, observation routes (the default is {default} here): "
            f"gathered {med['gathered']:,.0f} steps/s (+{gb['gathered']} anonymous RAM), "
            f"per-scene {med['per-scene']:,.0f} steps/s (+{gb['per-scene']}; "
            f"{med['per-scene'] / med['gathered']:.2f}x)"
        )
        for e in envs.values():
            e.close()


if __name__ == "__main__":
    main()

"""The physical limit: FLOPs per env step of OMG and BASELINE, and this CPU's matmul peak.

    python benchmarks/bench_flops.py [--dataset D] [--threads 2] [--size 2048] [--rate 8000]

- **FLOPs per env step**, counted by ``torch.utils.flop_counter.FlopCounterMode`` on the real
  extractors and heads (the frozen networks read from tables, as in training, so they cost
  nothing per step): the rollout forward of one observation, plus the update's forward and
  backward of one sample (A2C uses every sample once per update).
- **Peak**: GFLOP/s of a square ``--size`` matmul in fp32 and in bf16 (oneDNN; AMX tiles where
  the CPU has them) with ``--threads`` threads, best of 5.
- **Fraction of peak** that a run at ``--rate`` env-steps/s reaches: rate x FLOPs / peak.

The untrained frozen networks of ``--dataset`` are used: the FLOPs do not depend on weights.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "2")  # before numpy/torch

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch as th  # noqa: E402
from stable_baselines3 import A2C  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from affnav_sb3.dataset.folder import Dataset  # noqa: E402
from affnav_sb3.dataset.store import DatasetError  # noqa: E402
from affnav_sb3.envs.vector import make_train_env  # noqa: E402
from affnav_sb3.extractors.omg import omg_policy_kwargs  # noqa: E402
from affnav_sb3.features import attach  # noqa: E402
from affnav_sb3.policies import AffNavPolicy  # noqa: E402


def flops_per_step(dataset: Path, ablation: str, batch: int = 64) -> tuple[float, float]:
    """(rollout forward, update forward + backward) FLOPs per sample of one model."""
    # Ground-truth detections: the FLOPs do not depend on them, and a fresh dataset has no
    # stored learned ones until the first learned-detector run writes them.
    env_kwargs = {"dataset": str(dataset), "detector": "gt"}
    env = make_train_env("AffNav/AffordanceNav-v0", batch, 0, env_kwargs, "vector")
    kwargs = omg_policy_kwargs(dataset / "graph.json", ablation=ablation)
    model = A2C(AffNavPolicy, env, n_steps=1, policy_kwargs=kwargs, device="cpu")
    attach(model.policy.features_extractor, dataset, 64, progress=False)
    obs, _ = model.policy.obs_to_tensor(env.reset())
    with th.no_grad():  # builds the scenes' lazy tables, which a run pays once, not per step
        model.policy(obs)
    with th.no_grad(), FlopCounterMode(display=False) as fwd:
        model.policy(obs)
    actions = th.zeros(batch, dtype=th.int64)
    with FlopCounterMode(display=False) as upd:
        values, log_prob, entropy = model.policy.evaluate_actions(obs, actions)
        (values.sum() + log_prob.sum() + entropy.sum()).backward()
    env.close()
    return fwd.get_total_flops() / batch, upd.get_total_flops() / batch


def peak_gflops(size: int, dtype: th.dtype) -> float:
    a, b = th.randn(size, size, dtype=dtype), th.randn(size, size, dtype=dtype)
    a @ b
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * size**3 / best / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="~/.cache/affnav_sb3/small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--rate", type=float, default=8000.0, help="env-steps/s of a run")
    args = ap.parse_args()
    th.set_num_threads(args.threads)
    dataset = Path(args.dataset).expanduser()
    try:  # what the envs load first (once per process), so a bad folder fails before the peaks
        Dataset.load(dataset)
    except DatasetError as e:
        sys.exit(f"error: --dataset {args.dataset}: {str(e).splitlines()[0]}")
    print(f"dataset {dataset}; load average at start {os.getloadavg()[0]:.2f}")
    peaks = {
        name: peak_gflops(args.size, dt)
        for name, dt in (("fp32", th.float32), ("bf16", th.bfloat16))
    }
    for name, g in peaks.items():
        print(f"peak {name} matmul {args.size}^3, {args.threads} threads: {g:,.1f} GFLOP/s")
    for label, ablation in (("OMG (Ours(ALL))", "all"), ("BASELINE", "rgb")):
        fwd, upd = flops_per_step(dataset, ablation)
        total = fwd + upd
        print(
            f"{label}: {fwd / 1e6:.2f} MFLOP rollout forward + {upd / 1e6:.2f} MFLOP update "
            f"(forward + backward) = {total / 1e6:.2f} MFLOP per env step; at "
            f"{args.rate:,.0f} env-steps/s that is {args.rate * total / 1e9:.1f} GFLOP/s, "
            f"{args.rate * total / 1e9 / peaks['fp32']:.1%} of the fp32 peak, "
            f"{args.rate * total / 1e9 / peaks['bf16']:.1%} of the bf16 peak"
        )
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

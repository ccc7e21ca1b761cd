"""Training throughput: the default OMG run's env-steps/s, today's route against the old one.

    python benchmarks/bench_train.py [--dataset ~/.cache/affnav_sb3/small] [--steps 48000]
        [--old-steps 12000] [--rounds 3] [--threads 2] [--new "--n-envs 64"]
        [--common "--classifier none --encoder none --detector gt"]

Both configurations are the real ``python -m affnav_sb3.train --algo a2c`` (OMG, the ``cpu``
preset, the trained frozen networks read from offline tables, learned detections), run
in-process, in interleaved rounds, with no evaluation or checkpoints:

- **old**: ``--vec-env dummy --n-envs 12 --dtype fp32``, the route of every run before the
  vectorised env: 12 ``DummyVecEnv`` copies, float32. It keeps one of the new changes, the
  policy that leaves the unread frame out (before it, SB3 converted every frame to float), so
  the ratio understates the gain over the old code;
- **new**: the defaults (``--vec-env auto``: the batched ``AffordanceNavVecEnv``; ``--dtype
  auto``, which is fp32: ``policies.resolve_dtype``), plus ``--new`` flags (``--dtype bf16``
  opts in to bf16 autocast).

Each rate is env steps over the wall time of ``model.learn`` (the run's ``result.json``
``wall_s``). The medians over rounds are printed with the load average before and after; the
last line is ``speedup X.XX`` (new / old). The target is 4.0. Nothing else should run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "2")  # before numpy/torch

import argparse  # noqa: E402
import json  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

from affnav_sb3 import train  # noqa: E402

OLD = ["--vec-env", "dummy", "--n-envs", "12", "--dtype", "fp32"]
TARGET = 4.0


def train_argv(dataset: str, steps: int, threads: int, flags: list[str], out: Path) -> list[str]:
    """The command line of one training run."""
    argv = ["--algo", "a2c", "--dataset", dataset, "-n", str(steps), "-f", str(out)]
    argv += ["--eval-freq", "-1", "--save-freq", "-1", "--num-threads", str(threads)]
    return argv + ["--no-progress", *flags]


def split_flags(flag: str, text: str) -> list[str]:
    """``text`` split as a shell would, or one ``error:`` line naming ``flag``."""
    try:
        return shlex.split(text)
    except ValueError as e:
        sys.exit(f"error: {flag} {text!r}: {e}; valid: train flags, quoted as in a shell")


def check_flags(flag: str, text: str, argv: list[str]) -> None:
    """Parse ``argv`` with train's own parser and build its run spec (no training), so a bad
    flag in ``--new`` or ``--common`` is one ``error:`` line before the first run."""
    parser = train.build_parser()
    parser.error = lambda message: sys.exit(
        f"error: {flag} {text!r}: {message}; valid: the flags of python -m affnav_sb3.train -h"
    )
    try:
        train.spec_from_args(parser.parse_args(argv))
    except (train.UsageError, ValueError) as e:  # their messages name the valid values
        sys.exit(f"error: {flag} {text!r}: {'; '.join(str(e).splitlines())}")


def run(dataset: str, steps: int, threads: int, flags: list[str], out: Path) -> dict:
    """One training run; returns its ``result.json``."""
    before = set(out.glob("*/*/result.json"))
    train.main(train_argv(dataset, steps, threads, flags, out))
    (new,) = set(out.glob("*/*/result.json")) - before
    return json.loads(new.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="~/.cache/affnav_sb3/small")
    ap.add_argument("--steps", type=int, default=48_000, help="env steps per new-route round")
    ap.add_argument("--old-steps", type=int, default=12_000, help="env steps per old-route round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--new", default="", help="extra train flags of the new route")
    ap.add_argument(
        "--common",
        default="",
        help="train flags of both routes, e.g. '--classifier none --encoder none --detector gt' "
        "(untrained frozen networks cost the same per step as trained ones)",
    )
    args = ap.parse_args()
    counts = [("--steps", args.steps), ("--old-steps", args.old_steps)]
    for flag, value in counts + [("--rounds", args.rounds), ("--threads", args.threads)]:
        if value < 1:
            sys.exit(f"error: {flag} {value}: too small; valid: an integer >= 1")
    dataset = str(Path(args.dataset).expanduser())
    common = split_flags("--common", args.common)
    old_flags, new_flags = OLD + common, split_flags("--new", args.new) + common
    for flag, text, flags in (("--common", args.common, old_flags), ("--new", args.new, new_flags)):
        check_flags(flag, text, train_argv(dataset, 2_400, args.threads, flags, Path("runs")))
    print(
        f"dataset {dataset}; load average at start {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)"
    )
    print(f"old route: {' '.join(old_flags)}; new route: defaults {' '.join(new_flags)}")
    rates: dict[str, list[float]] = {"old": [], "new": []}
    with tempfile.TemporaryDirectory() as tmp:
        # A short run of each first: builds tables and frames, fills the page cache.
        for flags in (old_flags, new_flags):
            run(dataset, 2_400, args.threads, flags, Path(tmp))
        for k in range(args.rounds):
            for name, flags, steps in (
                ("old", old_flags, args.old_steps),
                ("new", new_flags, args.steps),
            ):
                r = run(dataset, steps, args.threads, flags, Path(tmp))
                rates[name].append(r["timesteps"] / r["wall_s"])
                print(
                    f"  round {k}: {name} {rates[name][-1]:,.0f} env-steps/s "
                    f"({r['timesteps']} steps in {r['wall_s']:.1f} s; load "
                    f"{os.getloadavg()[0]:.2f})"
                )
    med = {k: sorted(v)[len(v) // 2] for k, v in rates.items()}
    print(f"old route median {med['old']:,.0f} env-steps/s; new route median {med['new']:,.0f}")
    speedup = med["new"] / med["old"]
    print(
        f"load average at end {os.getloadavg()[0]:.2f}; target speedup >= {TARGET}: "
        f"{'PASS' if speedup >= TARGET else 'FAIL'}"
    )
    print(f"speedup {speedup:.2f}")


if __name__ == "__main__":
    main()

"""How fast each run's val curve rises: the numbers the README's converged section quotes.

    python scripts/val_curves.py results/converged/runs/Ours_ALL+branchnorm_learned_s0.json \
        results/converged/logs/Ours_ALL+branchnorm_learned_s1/a2c/AffNav-AffordanceNav-v0_1

Each argument is a run record (``runs/*.json``, its ``curve``) or a training folder (its
``evaluations.npz``, also while the run still trains). Per run it prints the last evaluated
step, the best val SR and its step, the first step whose val Cool SR is 50% or more, and the
mean val SR over each million steps, (lo, lo + 1M] for lo = 1M to 4M. The windows end at the
converged protocol's budget: its final evaluation, just past it (5,000,172 for 12 envs), is an
extra one after the last regular evaluation, and is left out.

With ``--mean`` it also prints, under ``"mean"``, each window's mean over the runs given (the
seeds of one model, say), taken before rounding: the README's "mean of 3 seeds" figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from affnav_sb3.experiments import PROTOCOLS

#: Each window's lower end, and its width, in env steps.
WINDOWS, WIDTH = (1_000_000, 2_000_000, 3_000_000, 4_000_000), 1_000_000


def load_curve(path: Path) -> dict[str, np.ndarray]:
    """The val curve of a run record or a training folder.

    :param path: a ``runs/*.json`` file, an ``evaluations.npz`` or the folder holding one.
    :raises SystemExit: one line, when ``path`` holds no val curve.
    """
    if path.is_dir():
        path = path / "evaluations.npz"
    try:
        if path.suffix == ".json":
            curve = json.loads(path.read_text())["curve"]
        else:
            with np.load(path) as npz:
                curve = {k: npz[k] for k in npz.files}
        return {k: np.asarray(curve[k], float) for k in ("timesteps", "success_rate", "sr_cool")}
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(
            f"error: {path}: no val curve ({type(e).__name__}: {e}); give a runs/*.json "
            "record or a training folder with evaluations.npz"
        )


def windows(curve: dict[str, np.ndarray]) -> dict[str, float | None]:
    """The mean val SR, in percent and unrounded, of each window; None where it has no evaluation.

    :param curve: ``timesteps`` and ``success_rate``, as fractions.
    """
    t, sr = curve["timesteps"], curve["success_rate"]
    means = {}
    for lo in WINDOWS:
        inside = (t > lo) & (t <= min(lo + WIDTH, PROTOCOLS["converged"].steps))
        means[f"{lo / 1e6:g}-{(lo + WIDTH) / 1e6:g}M"] = (
            100 * float(sr[inside].mean()) if inside.any() else None
        )
    return means


def _rounded(means: dict[str, float | None]) -> dict[str, float | None]:
    return {k: None if v is None else round(v, 1) for k, v in means.items()}


def summary(curve: dict[str, np.ndarray]) -> dict:
    """What :func:`main` prints of one curve (SR in percent).

    :param curve: ``timesteps``, ``success_rate`` and ``sr_cool``, as fractions.
    """
    t, sr, cool = curve["timesteps"], curve["success_rate"], curve["sr_cool"]
    best = int(np.argmax(sr))
    return {
        "last_step": int(t[-1]),
        "best_sr": round(100 * float(sr[best]), 1),
        "best_step": int(t[best]),
        "first_cool_50": int(t[np.argmax(cool >= 0.5)]) if (cool >= 0.5).any() else None,
        "mean_sr": _rounded(windows(curve)),
    }


def mean_over_runs(curves: list[dict[str, np.ndarray]]) -> dict:
    """Each window's mean over ``curves``, rounded once at the end; None unless every run has it.

    :param curves: the val curves of the runs to average, e.g. one model's seeds.
    """
    per_run = [windows(c) for c in curves]
    means = {
        k: None if any(w[k] is None for w in per_run) else float(np.mean([w[k] for w in per_run]))
        for k in per_run[0]
    }
    return {"runs": len(curves), "mean_sr": _rounded(means)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="runs/*.json records or training folders")
    ap.add_argument(
        "--mean", action="store_true", help="also print each window's mean over the runs given"
    )
    args = ap.parse_args(argv)
    curves = {str(p): load_curve(p) for p in args.runs}  # every input read before any output
    out = {name: summary(c) for name, c in curves.items()}
    if args.mean:
        out["mean"] = mean_over_runs(list(curves.values()))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

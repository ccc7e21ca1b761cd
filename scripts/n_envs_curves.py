"""Val SR against env steps for several ``n_envs`` and learners (issue 20: is a wider batch as
sample efficient as the 12 envs of the shipped config?).

    python scripts/n_envs_curves.py --model "Ours(ALL)" --steps 1000000 --out results/n_envs \
        --series 12=results/converged 32=results/n_envs/32 64=results/n_envs/64 \
        ppo:64=results/ppo/64

Each series, ``[ALGO:]N_ENVS=FOLDER`` (ALGO: ``experiments --algo``, default a2c), is an
``experiments --out`` folder whose runs trained with that learner and that many envs (checked
against the run's JSON, or its ``config.yml``; a run that records neither is taken to have
trained with N_ENVS, with a warning); the curves are cut at ``--steps``, so
a converged 5M-step run serves as the first 1M steps of the same training. For every series:
the val SR (the 200-episode stratified subset, so per-episode SR is the macro SR) at each
evaluation, mean ± sd over seeds, and the median ``time/env_steps_per_s`` of its runs (up to
``--steps``, from their TensorBoard files where kept, else the run's own). A series is
*within the reference's spread* at an evaluation when its seed mean lies between the
reference's lowest and highest seed at the same step; the first series is the reference. Writes
``n_envs_curves.png`` and ``n_envs_curves.json``, and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from affnav_sb3.atomic import save_figure, write_atomic
from affnav_sb3.experiments import (
    ALL_MODELS,
    DETECTION_READERS,
    median_speed,
    run_folder_of,
    run_name,
)
from affnav_sb3.models import ALGOS


def load_series(folder: Path, model: str, n_envs: int, steps: int, algo: str = "a2c") -> list[dict]:
    """The runs of ``model`` in ``folder`` (one per seed), cut at ``steps``.

    :param n_envs: the envs the runs must have trained with (the run's JSON, or its
        ``config.yml`` for runs written before the JSON recorded it; a run with neither is
        taken to have trained with ``n_envs``, with a warning).
    :param algo: the learner they must have trained with (runs made before the JSON recorded
        it were A2C runs).
    """
    detector = "learned" if model in DETECTION_READERS else "gt"
    runs = []
    for seed in range(100):
        path = folder / "runs" / f"{run_name(model, seed, detector)}.json"
        if not path.is_file():
            continue
        run = json.loads(path.read_text())
        learner = run.get("algo", "a2c")
        if learner != algo:
            sys.exit(f"error: {path} trained with {learner}, not {algo}")
        run_dir = run_folder_of(folder, model, seed, detector, algo)
        trained = run.get("n_envs")
        if trained is None and (run_dir / "config.yml").is_file():
            trained = yaml.safe_load((run_dir / "config.yml").read_text())["spec"]["n_envs"]
        if trained is None:
            print(
                f"warning: {path}: its n_envs is not recorded; taken as {n_envs}", file=sys.stderr
            )
        elif trained != n_envs:
            sys.exit(f"error: {path} trained with {trained} envs, not {n_envs}")
        curve = run.get("curve") or {}
        if not {"timesteps", "success_rate"} <= curve.keys():
            sys.exit(f"error: {path} has no curve (its val SR at each evaluation)")
        t = np.asarray(curve["timesteps"])
        keep = t <= steps
        if not keep.any():
            first = f"its first is at {t[0]} steps" if len(t) else "it has none"
            sys.exit(f"error: --steps {steps}: {path} has no evaluation by then ({first})")
        # The speed over the same stretch as the curve: a longer run's TensorBoard files up to
        # --steps, else the run's own median.
        speed = median_speed(run_dir / "tb", until=steps) if (run_dir / "tb").is_dir() else None
        runs.append(
            {
                "seed": seed,
                "timesteps": t[keep].tolist(),
                "val_sr": np.asarray(curve["success_rate"])[keep].tolist(),
                "env_steps_per_s": speed if speed is not None else run.get("env_steps_per_s"),
            }
        )
    return runs


def on_grid(runs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Evaluation steps every run reached, and the val SR of each run there (runs × steps).
    Runs of one series evaluate at the same steps (every ``eval_freq`` rounded to n_envs)."""
    n = min(len(r["timesteps"]) for r in runs)
    return np.asarray(runs[0]["timesteps"][:n]), np.asarray([r["val_sr"][:n] for r in runs])


#: Evaluations of two series count as the same one when their steps differ by at most this
#: share: 100,000 steps rounded down to whole vec steps drift apart by n_envs per evaluation.
SAME_STEP = 0.01


def label(key: str) -> str:
    """A series' name in the figure and the table: ``64`` (A2C) or ``64, PPO``."""
    algo, _, n = key.rpartition(":")
    return f"{n}, {algo.upper()}" if algo else n


def summarise(series: dict[str, list[dict]]) -> dict:
    """Per series: mean and sd of val SR at each evaluation, its last and best values, the
    median speed, and, against the first series, whether its mean lies within the reference's
    seed spread at each evaluation (None where the reference has no evaluation at that step,
    or fewer than 2 seeds)."""
    ref_t, ref_sr = on_grid(next(iter(series.values())))
    out = {}
    for n, runs in series.items():
        t, sr = on_grid(runs)
        mean = sr.mean(axis=0)
        near = np.abs(ref_t[None, :] - t[:, None]).argmin(axis=1)
        lo, hi = ref_sr[:, near].min(axis=0), ref_sr[:, near].max(axis=0)
        same = np.abs(ref_t[near] - t) <= SAME_STEP * t
        within = [
            bool(lo[i] <= mean[i] <= hi[i]) if same[i] and len(ref_sr) > 1 else None
            for i in range(len(t))
        ]
        speeds = [r["env_steps_per_s"] for r in runs if r["env_steps_per_s"]]
        out[n] = {
            "seeds": [r["seed"] for r in runs],
            "timesteps": t.tolist(),
            "mean": mean.tolist(),
            "sd": sr.std(axis=0, ddof=1).tolist() if len(runs) > 1 else None,
            "last": [float(v) for v in sr[:, -1]],
            "best": [float(v) for v in sr.max(axis=1)],
            "within_reference_spread": within,
            "median_env_steps_per_s": float(np.median(speeds)) if speeds else None,
        }
    return out


def plot(summary: dict, model: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for n, s in summary.items():
        t, m = np.asarray(s["timesteps"]) / 1e6, np.asarray(s["mean"]) * 100
        ax.plot(t, m, label=f"{label(n)} envs ({len(s['seeds'])} seeds)")
        if s["sd"] is not None:
            sd = np.asarray(s["sd"]) * 100
            ax.fill_between(t, m - sd, m + sd, alpha=0.2)
    ax.set(xlabel="env steps (M)", ylabel="val SR (%)", title=f"{model}: val SR, mean ± sd")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def table(summary: dict) -> list[str]:
    lines = [
        "| n_envs | seeds | val SR at the last evaluation | best val SR | evaluations within "
        "the first series' spread | median env-steps/s |",
        "|--:|--:|--:|--:|--:|--:|",
    ]
    for i, (n, s) in enumerate(summary.items()):
        last, best = np.asarray(s["last"]) * 100, np.asarray(s["best"]) * 100
        sd = f" ± {last.std(ddof=1):.1f}" if len(last) > 1 else ""
        bsd = f" ± {best.std(ddof=1):.1f}" if len(best) > 1 else ""
        speed = s["median_env_steps_per_s"]
        lines.append(
            f"| {label(n)} | {len(s['seeds'])} | {last.mean():.1f}{sd} | {best.mean():.1f}{bsd} | "
            f"{_within(s['within_reference_spread']) if i else 'the reference'} | "
            f"{'–' if speed is None else f'{speed:,.0f}'} |"
        )
    return lines


def _within(flags: list[bool | None]) -> str:
    compared = [f for f in flags if f is not None]
    return f"{sum(compared)} of {len(compared)}" if compared else "–"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--series", nargs="+", required=True, help="[ALGO:]N_ENVS=FOLDER; the first: reference"
    )
    ap.add_argument("--model", default="Ours(ALL)", choices=ALL_MODELS, help="whose runs")
    ap.add_argument("--steps", type=int, default=1_000_000, help="cut every curve here")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.steps < 1:
        sys.exit(f"error: --steps {args.steps}: must be >= 1 (env steps to cut every curve at)")
    series = {}
    for item in args.series:
        key, sep, folder = item.partition("=")
        algo, _, n = key.rpartition(":")
        algo = algo or "a2c"
        if not sep or not n.isdigit() or not Path(folder, "runs").is_dir():
            sys.exit(f"error: --series {item!r}: give [ALGO:]N_ENVS=FOLDER, a folder with runs/")
        if algo not in ALGOS:
            sys.exit(f"error: --series {item!r}: unknown algo {algo!r}; valid: {', '.join(ALGOS)}")
        key = n if algo == "a2c" else f"{algo}:{n}"
        if key in series:
            sys.exit(f"error: --series {item!r}: {label(key)} envs given twice")
        runs = load_series(Path(folder), args.model, int(n), args.steps, algo)
        if not runs:
            sys.exit(f"error: no {args.model} run in {folder}/runs")
        series[key] = runs
    summary = summarise(series)
    args.out.mkdir(parents=True, exist_ok=True)
    plot(summary, args.model, args.out / "n_envs_curves.png")
    record = {"model": args.model, "steps": args.steps, "series": args.series, "summary": summary}
    write_atomic(args.out / "n_envs_curves.json", json.dumps(record, indent=1) + "\n")
    print("\n".join(table(summary)))


if __name__ == "__main__":
    main()

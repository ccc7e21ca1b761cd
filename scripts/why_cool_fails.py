"""Why Cool fails (issue 19, item 7): where the quick protocol's models stop, per manipulation,
and whether they solve Cool in the kitchens they were trained in.

    python scripts/why_cool_fails.py --runs results/quick-bench \
        --dataset ~/.cache/affnav_sb3/bench --out results/quick-bench/why_cool

For each model (seed 0 by default) it

1. reads its test records from the run file, or, for a run made before the env recorded how
   each episode ended (Done or the step limit, where, how many moves short of a target),
   evaluates its best checkpoint on the whole test file again, and
2. runs ``--train-episodes`` sampled episodes per manipulation in the training scenes (the env's
   train split, seeded), with the same sampled actions.

It writes ``outcomes.png`` (how episodes end, per manipulation and model), ``cool_map.png`` (where
the failed Cool test episodes of the first model stop, on each test kitchen), the test records
(``<run>_test.json``) and ``summary.json`` (SR per manipulation on train and test scenes).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

from affnav_sb3.evaluate import ModelAgent, evaluate
from affnav_sb3.experiments import (
    ALL_MODELS,
    DETECTION_READERS,
    extractor_of,
    run_folder_of,
    run_name,
)
from affnav_sb3.failures import manipulation_of, plot_map, plot_outcomes, shares
from affnav_sb3.metrics import record_from_info
from affnav_sb3.planning.problem import MANIPULATIONS


def train_scene_records(
    zip_path: Path, dataset: Path, n: int, seed: int, manipulations: list[str]
) -> list[dict]:
    """``n`` sampled episodes per manipulation in the training scenes (seeded resets)."""
    agent = ModelAgent(zip_path, seed=seed)
    env = gym.make("AffNav/AffordanceNav-v0", dataset=dataset, split="train", **agent.detector)
    agent.bind(env)
    base = env.unwrapped
    kinds = manipulation_of(dataset)
    offered = sorted(
        {a for rec in base.data.scenes.values() if rec["split"] == "train" for a in rec["targets"]}
    )
    rng = np.random.default_rng(seed)
    records = []
    for m in manipulations:
        affs = [a for a in offered if kinds.get(a) == m]
        if not affs:  # a manipulation the training scenes do not offer
            continue
        for _ in range(n):
            obs, _ = env.reset(
                seed=seed * 100_000 + len(records),
                options={"affordance": affs[int(rng.integers(len(affs)))]},
            )
            agent.reset()
            while True:
                obs, _, term, trunc, info = env.step(agent.act(obs, env))
                if term or trunc:
                    records.append(record_from_info(info))
                    break
    env.close()
    return records


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring).

    :param argv: arguments (default: ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True, help="the experiments' --out folder")
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    trained = [m for m in ALL_MODELS if extractor_of(m)]
    ap.add_argument("--models", nargs="+", default=["Ours(ALL)", "BASELINE"], choices=trained)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-episodes", type=int, default=60, help="per manipulation (>= 1)")
    ap.add_argument(
        "--manipulations", nargs="+", default=["Cool", "Heat", "Put"], choices=MANIPULATIONS
    )
    args = ap.parse_args(argv)
    # Everything is checked before the first evaluation, which takes minutes.
    if args.train_episodes < 1:
        ap.error(f"--train-episodes must be >= 1, got {args.train_episodes}")
    args.dataset = args.dataset.expanduser()
    if not (args.dataset / "manifest.json").is_file():
        ap.error(f"no dataset at {args.dataset} (manifest.json missing)")
    runs = {}
    for model in args.models:
        name = run_name(model, args.seed, "learned" if model in DETECTION_READERS else "gt")
        path = args.runs / "runs" / f"{name}.json"
        zip_path = run_folder_of(args.runs, model, args.seed) / "best_model.zip"
        if not (path.is_file() and zip_path.is_file()):
            ap.error(f"no finished run of {model} seed {args.seed} in {args.runs} ({path.name})")
        runs[model] = (name, json.loads(path.read_text()), zip_path)
    args.out.mkdir(parents=True, exist_ok=True)
    tests, summary = {}, {}
    for model, (name, run, zip_path) in runs.items():
        records = run["test_sampled"]
        if not all("stopped_by" in r for r in records):  # a run from before the end fields
            res = evaluate(str(zip_path), "test", args.dataset, None, None, 0, args.seed, False, 16)
            records = res["records"]
            (args.out / f"{name}_test.json").write_text(
                json.dumps({"model": model, "seed": args.seed, "test_sampled": records}) + "\n"
            )
        tests[model] = records
        train = train_scene_records(
            zip_path, args.dataset, args.train_episodes, args.seed, args.manipulations
        )
        summary[model] = {"test": shares(records), "train scenes": shares(train)}
        for m in args.manipulations:
            sr = "  ".join(f"{k} {_pct(summary[model][k][m]['success'])}" for k in summary[model])
            print(f"{model:10s} {m:5s} SR {sr}")
    plot_outcomes(tests, args.out / "outcomes.png")
    first = tests[args.models[0]]
    if any(r["manipulation"] == "Cool" for r in first):
        plot_map(first, "Cool", args.dataset, args.out / "cool_map.png")
    else:  # a test file without Cool episodes (a small preset)
        print(f"no Cool test episodes of {args.models[0]}: no cool_map.png")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"wrote {args.out}")


def _pct(share: float) -> str:
    return "    –" if np.isnan(share) else f"{100 * share:5.1f}"  # nan: no such episodes


if __name__ == "__main__":
    main()

"""``python -m affnav_sb3.experiments``: the paper's comparison (Tables 1-3, Figs. 5-6)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from dataclasses import replace
from pathlib import Path

from affnav_sb3.experiments.figures import write_fig5, write_fig6, write_outcomes
from affnav_sb3.experiments.protocols import (
    ALL_MODELS,
    DETECTION_READERS,
    DETECTORS,
    FIDELITY,
    FLOOR_AGENTS,
    MODELS,
    PROTOCOLS,
    TABLES,
    Protocol,
    config_hash,
    extractor_of,
    run_folder_of,
    run_name,
)
from affnav_sb3.experiments.runs import complete_run, floor_run, run_one, set_aside
from affnav_sb3.experiments.tables import write_tables
from affnav_sb3.models import ALGOS, UsageError

log = logging.getLogger(__name__)


def _unique(flag: str, values: list[str]) -> list[str]:
    """``values`` without repeats (a repeat would count one run file twice, as two seeds)."""
    out = list(dict.fromkeys(values))
    if len(out) < len(values):
        twice = sorted({v for v in values if values.count(v) > 1})
        log.warning("%s lists %s more than once; each runs once", flag, ", ".join(twice))
    return out


# ------------------------------------------------------------------------------------ CLI
def _dataset_for(proto: Protocol, given: Path | None) -> Path:
    if given is not None:
        if not (given / "manifest.json").is_file():
            raise UsageError(f"no dataset at {given}; build one with python -m affnav_sb3.collect")
        return given
    from affnav_sb3.collect import DEFAULT_ROOT, collect

    root = DEFAULT_ROOT / proto.preset
    if not (root / "manifest.json").is_file():
        collect(proto.preset, root, workers=2, resume=True)
    return root


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m affnav_sb3.experiments", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--tables", type=int, nargs="+", default=[1, 2, 3], help="of 1, 2, 3")
    ap.add_argument("--seeds", type=int, help="seeds per model (default: the protocol's)")
    ap.add_argument("--protocol", default="quick", help=f"one of {', '.join(PROTOCOLS)}")
    ap.add_argument(
        "--models",
        nargs="+",
        help=f"a subset of {', '.join(MODELS)}, or fidelity variants: {', '.join(FIDELITY)}",
    )
    ap.add_argument(
        "--detectors",
        nargs="+",
        default=["learned"],
        help=f"detections of {', '.join(DETECTION_READERS)}, of {', '.join(DETECTORS)}; the "
        "first fills Tables 1-3, all of them Table D, the detector axis (the other methods "
        "read none)",
    )
    ap.add_argument("--dataset", type=Path, help="dataset folder (default: the protocol's preset)")
    ap.add_argument("--ray", metavar="ADDRESS", help="run each (model, seed) as a Ray task")
    ap.add_argument("--workers", type=int, default=1, help="local Ray workers (with --ray local)")
    ap.add_argument("--out", type=Path, default=Path("results/experiments"))
    ap.add_argument("--no-figures", action="store_true", help="tables only")
    ap.add_argument(
        "--report",
        action="store_true",
        help="train nothing: write tables and figures from the finished runs in --out",
    )
    ap.add_argument("--progress", action="store_true", help="progress bars of each run")
    ap.add_argument("--num-threads", type=int, default=2, help="torch threads of each run")
    ap.add_argument(
        "--n-envs",
        type=int,
        help="training envs of every run (default: the protocol's; give --report the same)",
    )
    ap.add_argument(
        "--algo",
        default="a2c",
        help=f"the learner of every run, one of {', '.join(ALGOS)}, with its shipped settings "
        "(default: a2c, the paper's A3C; give --report the same)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if args.protocol not in PROTOCOLS:
            raise UsageError(f"unknown --protocol {args.protocol!r}; valid: {', '.join(PROTOCOLS)}")
        bad = [t for t in args.tables if t not in TABLES]
        if bad:
            raise UsageError(f"unknown --tables {bad}; valid: 1, 2, 3")
        # RANDOM is a floor row of every table, so it runs whichever tables are asked for.
        models = (
            _unique("--models", args.models)
            if args.models
            else sorted(
                {"RANDOM", *(m for t in args.tables for m in TABLES[t])}, key=ALL_MODELS.index
            )
        )
        args.detectors = _unique("--detectors", args.detectors)
        unknown = [m for m in models if m not in ALL_MODELS]
        if unknown:
            raise UsageError(f"unknown --models {unknown}; valid: {', '.join(ALL_MODELS)}")
        bad = [d for d in args.detectors if d not in DETECTORS]
        if bad:
            raise UsageError(f"unknown --detectors {bad}; valid: {', '.join(DETECTORS)}")
        if args.algo not in ALGOS:
            raise UsageError(f"unknown --algo {args.algo!r}; valid: {', '.join(ALGOS)}")
        primary = args.detectors[0]
        proto = replace(PROTOCOLS[args.protocol], algo=args.algo)
        if args.n_envs is not None:
            proto = replace(proto, n_envs=args.n_envs)
        seeds = proto.seeds if args.seeds is None else args.seeds
        if min(seeds, args.workers, args.num_threads, proto.n_envs) < 1:
            raise UsageError("--seeds, --workers, --num-threads and --n-envs must be >= 1")
        if args.workers != 1 and args.ray != "local":
            raise UsageError(
                f"--workers {args.workers}: counts only with --ray local (a cluster's are its "
                "own, and without --ray the runs go one at a time)"
            )
        if args.progress and args.ray:
            raise UsageError("--progress: not with --ray (the Ray workers' output is not shown)")
        if args.out.exists() and not args.out.is_dir():
            raise UsageError(f"--out {args.out} is a file; give a folder for runs/ and tables.md")
        args.out.mkdir(parents=True, exist_ok=True)
        if not os.access(args.out, os.W_OK):
            raise UsageError(f"--out {args.out}: not writable")
        dataset = _dataset_for(proto, args.dataset)
        jobs = [
            (m, s, d)
            for s in range(seeds)
            for m in models
            for d in (args.detectors if m in DETECTION_READERS else ["gt"])
        ]
        done = {j: args.out / "runs" / f"{run_name(*j)}.json" for j in jobs}
        floor_paths = {f: args.out / "runs" / f"{f}.json" for f in FLOOR_AGENTS}
        for path in [*done.values(), *floor_paths.values()]:
            set_aside(path, args.report)  # a damaged run is set aside and re-run, not trusted
        # --report shows the floors that exist; a run evaluates them (no training: seconds).
        floors = [f for f, path in floor_paths.items() if not args.report or path.is_file()]
        if args.report:
            jobs = [j for j in jobs if done[j].is_file()]
            paths = [done[j] for j in jobs]
            if not jobs:
                raise UsageError(f"--report: no finished run in {args.out / 'runs'}")
        elif args.ray:
            import ray

            ray.init(
                address=None if args.ray == "local" else args.ray,
                num_cpus=args.workers if args.ray == "local" else None,
                include_dashboard=False,
                log_to_driver=False,
            )
            task = ray.remote(num_cpus=1)(run_one)
            paths = ray.get(
                [
                    task.remote(m, s, proto, dataset, args.out, False, args.num_threads, d)
                    for m, s, d in jobs
                ]
            )
        else:
            paths = []
            for m, s, d in jobs:
                log.info("run %s %s seed %d (%d of %d)", m, d, s, len(paths) + 1, len(jobs))
                paths.append(
                    run_one(m, s, proto, dataset, args.out, args.progress, args.num_threads, d)
                )
        held = [j for j, p in zip(jobs, paths, strict=True) if p is None]
        if held:
            log.warning("%d runs left to the processes that hold them", len(held))
        jobs, paths = [j for j in jobs if j not in held], [p for p in paths if p is not None]
        by_detector: dict[tuple[str, str], list[dict]] = {}
        other = []  # (--report) runs made under other flags than these, named in the header
        for (m, s, d), p in zip(jobs, paths, strict=True):
            run = json.loads(Path(p).read_text())
            # A run that run_one returned, or (--report) one with this dataset's config hash,
            # was made on this dataset: record it, and its episodes' identity, where missing.
            if not args.report or run.get("config_hash") == config_hash(m, s, proto, dataset, d):
                run = complete_run(Path(p), dataset)
            else:
                other.append(run_name(m, s, d))
            by_detector.setdefault((m, d), []).append(run)
        for f in floors:
            path = args.out / "runs" / f"{f}.json"
            if not args.report:
                path = floor_run(f, proto, dataset, args.out)
            by_detector[(f, "gt")] = [json.loads(path.read_text())]
        # Tables 1-3 and the figures: each method with the first detector (or none it reads).
        results = {
            m: rs
            for (m, d), rs in by_detector.items()
            if d == primary or m not in DETECTION_READERS
        }
        cmd = (
            f"--protocol {args.protocol}, {proto.algo.upper()}, {proto.steps} steps and "
            f"{proto.n_envs} envs per run, "
            f"dataset {dataset.name}, "
            f"detections of {' and '.join(m for m in DETECTION_READERS if m not in FIDELITY)}: "
            f"{primary}"
        )
        nets = {
            (k, v)
            for rs in results.values()
            for r in rs
            for k, v in r.get("frozen_sha256", {}).items()
        }
        mixed = sorted({k for k, _ in nets if sum(n == k for n, _ in nets) > 1})
        if mixed:  # e.g. a later session retrained the frozen networks on another machine
            cmd += f"; WARNING: runs used different {', '.join(mixed)} checkpoints"
            log.warning("runs used different %s checkpoints", ", ".join(mixed))
        if other:  # the header would mislabel them: e.g. --report without the runs' --n-envs
            warning = (
                f"{len(other)} runs were made under other flags than these (--protocol, "
                f"--n-envs, --algo, dataset or version): {', '.join(other)}"
            )
            cmd += f"; WARNING: {warning}"
            log.warning(warning)
        table = write_tables(args.out, args.tables, results, cmd, by_detector)
        print(table.read_text())
        if not args.no_figures:
            zips = {
                m: None
                if extractor_of(m) is None
                else run_folder_of(
                    args.out, m, 0, primary if m in DETECTION_READERS else "gt", proto.algo
                )
                / "best_model.zip"
                for m in models
            }
            figures = [p.name for p in write_fig5(args.out, results)]
            missing = [m for m, z in zips.items() if z is not None and not z.is_file()]
            if missing:  # e.g. --report on a fresh clone: the runs' checkpoints are not committed
                log.warning(
                    "fig6 replays each model's seed-0 best_model.zip, and %s has none under %s: "
                    "kept fig6.png as it was",
                    ", ".join(missing),
                    args.out / "logs",
                )
            else:
                figures.append(write_fig6(args.out, dataset, zips).name)
            outcomes = write_outcomes(args.out, results)
            figures += [outcomes.name] if outcomes else []
            print(f"wrote {table}, {', '.join(figures)} in {args.out}")
    except (UsageError, ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")

"""``python -m affnav_sb3.experiments``: the paper's comparison (Tables 1-3, Figs. 5-6).

    python -m affnav_sb3.experiments --tables 1 2 3 --seeds 3 --protocol paper \
        --out results/experiments

Every needed (model, seed) is one *run*: train (``affnav_sb3.train``, same env, reward and A2C
settings for every method), pick the best checkpoint on the stratified val subset, evaluate it on
the whole test file with sampled and with greedy actions, and write one compact JSON
(``runs/<model>_s<seed>.json``: config hash, val curve overall and per manipulation, test
records). A finished run (same config hash) is skipped; a killed one resumes from its last
checkpoint. Runs go one after another in this process, or as Ray tasks (``--ray local`` or an
address; ``--workers N`` starts a local Ray with N CPUs). Then ``tables.md``, ``fig5a.png``,
``fig5b.png`` and ``fig6.png`` are written from the JSON files alone, so a later session can
continue from what is committed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from affnav_sb3.dataset.store import write_atomic
from affnav_sb3.metrics import MANIPULATIONS, paired_test, summarize
from affnav_sb3.models import UsageError
from affnav_sb3.rollout import EVAL_ENVS

log = logging.getLogger(__name__)

#: Method -> ``--extractor`` of the training command (None: not trained).
MODELS = {
    "RANDOM": None,
    "BASELINE": "rgb",
    "OBJNAVIGATION": "objnav",
    "INTEXP": "intexp",
    "Ours(GRAPH)": "graph",
    "Ours(AFFOR)": "affor",
    "Ours(ALL)": "omg",
}
#: The methods whose policy reads the tool detections (the OMG's tool nodes); the others get
#: the same results with any detector, so they run once, with the ground truth.
DETECTION_READERS = ("Ours(GRAPH)", "Ours(ALL)")
#: ``--detectors``: the env's detections (``affnav_sb3.train --detector``; learned = ``auto``).
DETECTORS = {"learned": "auto", "gt": "gt", "noisy": "noisy"}
TABLES = {
    1: ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours(ALL)"],
    2: ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours(ALL)"],
    3: ["BASELINE", "Ours(GRAPH)", "Ours(AFFOR)", "Ours(ALL)"],
}
#: The paper's numbers (AI2-THOR), labelled as such beside ours; data, with its source.
PAPER = json.loads(resources.files("affnav_sb3").joinpath("data", "paper_tables.json").read_text())


@dataclass(frozen=True)
class Protocol:
    """One experimental protocol: dataset preset, budget and evaluation sizes."""

    preset: str
    seeds: int
    steps: int
    eval_freq: int
    eval_episodes: int
    test_episodes: int | None  # None: the whole test file
    n_envs: int = 12
    n_steps: int | None = None  # None: the shipped config's
    frozen: str = "auto"  # --classifier/--encoder/--landscape: trained once per dataset
    features: str = "table"  # --features: offline tables (the speed) or live
    eval_envs: int = EVAL_ENVS  # test envs stepped together (sampled results depend on it)


PROTOCOLS = {
    # End to end in minutes on tiny data, for the test suite.
    "smoke": Protocol(
        "tiny", 1, 128, 64, 4, 6, n_envs=2, n_steps=16, frozen="none", features="live"
    ),
    # About an hour on a 2-core machine: the pipeline, not the result.
    "quick": Protocol("small", 2, 300_000, 50_000, 200, None),
    # 3 seeds on the full dataset (40 test scenes).
    "paper": Protocol("full", 3, 1_000_000, 100_000, 200, None),
}


def run_name(model: str, seed: int, detector: str = "gt") -> str:
    det = "" if detector == "gt" else f"_{detector}"
    return f"{model.replace('(', '_').replace(')', '')}{det}_s{seed}"


def config_hash(model: str, seed: int, proto: Protocol, dataset: Path, detector: str = "gt") -> str:
    """What a finished run must match to be skipped."""
    from affnav_sb3.models import dataset_identity

    ident = dataset_identity(dataset)
    key = {
        "model": model,
        "seed": seed,
        "protocol": proto.__dict__,
        "manifest": ident["manifest_sha256"],
        "version": __import__("affnav_sb3").__version__,
    }
    if detector != "gt":  # runs made before the detector axis read the ground truth
        key["detector"] = detector
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def frozen_checkpoints(run_dir: Path) -> dict[str, str]:
    """The SHA-256 of each frozen network a run used (from its ``config.yml``), so that runs
    whose networks were retrained differently (e.g. on another machine) can be told apart."""
    import yaml

    config = yaml.safe_load((run_dir / "config.yml").read_text())
    record = config["extractor_config"]["kwargs"]
    out = {k: v["sha256"] for k, v in record.items() if isinstance(v, dict) and "sha256" in v}
    if "sha256" in config.get("detector", {}):
        out["detector"] = config["detector"]["sha256"]
    return out


def _test_records(
    agent: str | Path, dataset: Path, n: int | None, greedy: bool, seed: int, n_envs: int
):
    from affnav_sb3.evaluate import evaluate

    res = evaluate(str(agent), "test", dataset, n, None, 0, seed, greedy, n_envs)
    keep = ("episode_id", "manipulation", "success", "spl", "path_length", "shortest_path_length")
    return [{k: r[k] for k in keep} for r in res["records"]]


def run_one(
    model: str,
    seed: int,
    proto: Protocol,
    dataset: Path,
    out: Path,
    progress: bool = False,
    threads: int = 2,
    detector: str = "gt",
) -> Path:
    """Train (or resume), select on val, evaluate on test; write ``runs/<name>.json``.

    :param detector: a key of :data:`DETECTORS`, the env's detections.
    :return: the JSON file (existing and skipped when its config hash matches).
    """
    name = run_name(model, seed, detector)
    path = out / "runs" / f"{name}.json"
    chash = config_hash(model, seed, proto, dataset, detector)
    if path.is_file() and json.loads(path.read_text()).get("config_hash") == chash:
        return path
    result: dict[str, Any] = {"model": model, "seed": seed, "config_hash": chash}
    result["detector"] = detector
    extractor = MODELS[model]
    if extractor is None:
        result["test_sampled"] = _test_records(
            "random", dataset, proto.test_episodes, False, seed, proto.eval_envs
        )
    else:
        from affnav_sb3.train import build_parser, latest_checkpoint, train

        logs = out / "logs" / name
        run_dir = logs / "a2c" / "AffNav-AffordanceNav-v0_1"
        argv = ["--algo", "a2c", "--extractor", extractor, "--dataset", str(dataset)]
        argv += ["-f", str(logs), "-n", str(proto.steps), "--seed", str(seed)]
        argv += ["--eval-freq", str(proto.eval_freq), "--eval-episodes", str(proto.eval_episodes)]
        argv += ["--n-envs", str(proto.n_envs), "--save-freq", str(proto.eval_freq)]
        argv += [] if progress else ["--no-progress"]
        argv += ["--features", proto.features, "--num-threads", str(threads)]
        argv += ["--detector", DETECTORS[detector]]
        for net in ("classifier", "encoder", "landscape"):
            argv += [f"--{net}", proto.frozen]
        if proto.n_steps:
            argv += ["-params", f"n_steps:{proto.n_steps}"]
        stamp = logs / "config_hash"
        stale = stamp.is_file() and stamp.read_text().strip() != chash
        if run_dir.is_dir() and (stale or not stamp.is_file() or not latest_checkpoint(run_dir)):
            # Another protocol, dataset or version, or killed before its first checkpoint:
            # start again rather than resume someone else's training.
            import shutil

            shutil.rmtree(run_dir)
        if run_dir.is_dir():
            argv.append("--resume")
        logs.mkdir(parents=True, exist_ok=True)
        write_atomic(stamp, chash + "\n")
        train(build_parser().parse_args(argv))
        result["frozen_sha256"] = frozen_checkpoints(run_dir)
        evals = np.load(run_dir / "evaluations.npz")
        result["curve"] = {k: evals[k].tolist() for k in evals.files}
        best = run_dir / "best_model.zip"
        result["best_step"] = int(evals["timesteps"][int(np.argmax(evals["success_rate"]))])
        for mode, greedy in (("sampled", False), ("greedy", True)):
            recs = _test_records(best, dataset, proto.test_episodes, greedy, seed, proto.eval_envs)
            result[f"test_{mode}"] = recs
    result["summary"] = summarize(result["test_sampled"])
    write_atomic(path, json.dumps(result) + "\n")
    return path


# --------------------------------------------------------------------------------- tables
def _mean_sd_ci(values: list[float]) -> tuple[float, float, float]:
    from scipy import stats

    a = np.asarray(values, dtype=float) * 100
    if len(a) < 2:
        return float(a.mean()), float("nan"), float("nan")
    sd = float(a.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(a) - 1) * sd / np.sqrt(len(a)))
    return float(a.mean()), sd, half


def _cell(values: list[float]) -> str:
    m, sd, ci = _mean_sd_ci(values)
    return f"{m:.1f}" if np.isnan(sd) else f"{m:.1f} ± {sd:.1f} [±{ci:.1f}]"


def write_tables(
    out: Path,
    tables: list[int],
    results: dict[str, list[dict]],
    cmd: str,
    by_detector: dict[tuple[str, str], list[dict]] | None = None,
) -> Path:
    """``tables.md`` from the run JSON files: mean ± sd [95% CI half-width] over seeds.

    :param results: method -> its runs (Tables 1-3).
    :param by_detector: (method, detector) -> runs, for Table 4 (detections), when there is
        more than one detector.
    """
    lines = [f"# Tables (ours, {cmd})", "", "Cells: mean ± sd over seeds [± 95% CI half-width],"]
    lines += ["sampled actions on the whole test file; paper rows are AI2-THOR's, labelled.", ""]

    def runs(model):
        return results.get(model, [])

    if 1 in tables:
        lines += ["## Table 1", "", "| model | ALL SR | ALL SPL | L≥5 SR | L≥5 SPL | seeds |"]
        lines += ["|:--|--:|--:|--:|--:|--:|"]
        for m in TABLES[1]:
            rs = runs(m)
            if rs:
                cells = [
                    _cell([r["summary"][g][k] for r in rs])
                    for g in ("all", "l_ge_5")
                    for k in ("sr", "spl")
                ]
                lines.append(f"| {m} | {' | '.join(cells)} | {len(rs)} |")
        for m in TABLES[1]:
            row = PAPER["table1"][m]
            lines.append(f"| paper: {m} | {' | '.join(f'{v:.1f}' for v in row)} | |")
        lines.append("")
        if runs("Ours(ALL)") and runs("BASELINE"):
            for key in ("success", "spl"):
                diff, p, n = paired_test(
                    [r["test_sampled"] for r in runs("Ours(ALL)")],
                    [r["test_sampled"] for r in runs("BASELINE")],
                    key,
                )
                lines.append(
                    f"Paired test, Ours(ALL) − BASELINE, {key}: {diff:+.1f} points over {n} "
                    f"test episodes, p = {p:.4f} (sign-flip permutation, 10,000 flips)."
                )
            lines.append("")
    if 2 in tables:
        head = " | ".join(f"{m} SR | {m} SPL" for m in MANIPULATIONS)
        lines += ["## Table 2 (per manipulation, mean over seeds)", "", f"| model | {head} |"]
        lines += ["|:--|" + "--:|" * (2 * len(MANIPULATIONS))]
        for m in TABLES[2]:
            rs = runs(m)
            if rs:
                cells = []
                for man in MANIPULATIONS:
                    for k in ("sr", "spl"):
                        vals = [r["summary"]["manipulations"][man][k] for r in rs]
                        vals = [np.nan if v is None else v for v in vals]
                        cells.append(f"{100 * np.mean(vals):.1f}")
                lines.append(f"| {m} | {' | '.join(cells)} |")
        for m in TABLES[2]:
            row = PAPER["table2"][m]
            lines.append(f"| paper: {m} | {' | '.join(f'{v:.1f}' for v in row)} |")
        lines.append("")
    if 3 in tables:
        lines += ["## Table 3 (ablations)", "", "| model | SR | SPL | paper SR | paper SPL |"]
        lines += ["|:--|--:|--:|--:|--:|"]
        for m in TABLES[3]:
            rs = runs(m)
            if rs:
                sr = _cell([r["summary"]["all"]["sr"] for r in rs])
                spl = _cell([r["summary"]["all"]["spl"] for r in rs])
                p = PAPER["table3"][m]
                lines.append(f"| {m} | {sr} | {spl} | {p[0]:.1f} | {p[1]:.1f} |")
        lines.append("")
    dets = sorted({d for (m, d) in by_detector or {} if m in DETECTION_READERS})
    if len(dets) > 1:
        lines += ["## Table 4 (detections: how much of the gain is perception)", ""]
        lines += ["| model | detections | ALL SR | ALL SPL | L≥5 SR | L≥5 SPL | seeds |"]
        lines += ["|:--|:--|--:|--:|--:|--:|--:|"]
        for (m, d), rs in sorted(
            by_detector.items(), key=lambda kv: (list(MODELS).index(kv[0][0]), kv[0][1])
        ):
            if m in DETECTION_READERS or m == "BASELINE":
                cells = [
                    _cell([r["summary"][g][k] for r in rs])
                    for g in ("all", "l_ge_5")
                    for k in ("sr", "spl")
                ]
                what = d if m in DETECTION_READERS else "(reads none)"
                lines.append(f"| {m} | {what} | {' | '.join(cells)} | {len(rs)} |")
        lines.append("")
        base = by_detector.get(("BASELINE", "gt"))
        for d in dets:
            ours = by_detector.get(("Ours(ALL)", d))
            if ours and base:
                diff, p, n = paired_test(
                    [r["test_sampled"] for r in ours], [r["test_sampled"] for r in base]
                )
                lines.append(
                    f"Paired test, Ours(ALL) with {d} detections − BASELINE, success: "
                    f"{diff:+.1f} points over {n} test episodes, p = {p:.4f}."
                )
        lines.append("")
    path = out / "tables.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path


# -------------------------------------------------------------------------------- figures
def write_fig5(out: Path, results: dict[str, list[dict]]) -> list[Path]:
    """Fig. 5a (val SR vs env steps, mean ± sd per method) and 5b (Ours per manipulation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def band(ax, rs, key, label):
        curves = [r["curve"] for r in rs if key in r.get("curve", {})]
        if not curves:
            return
        n = min(len(c["timesteps"]) for c in curves)
        x = np.asarray(curves[0]["timesteps"][:n])
        y = np.array([c[key][:n] for c in curves]) * 100
        ax.plot(x, y.mean(0), label=label)
        if len(y) > 1:
            ax.fill_between(
                x, y.mean(0) - y.std(0, ddof=1), y.mean(0) + y.std(0, ddof=1), alpha=0.2
            )

    paths = []
    fig, ax = plt.subplots(figsize=(6, 4))
    for m, rs in results.items():
        band(ax, rs, "success_rate", m)
    ax.set(xlabel="env steps", ylabel="val SR (%)", title="Fig. 5a: val success rate")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "fig5a.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for man in MANIPULATIONS:
        band(ax, results.get("Ours(ALL)", []), f"sr_{man.lower()}", man)
    ax.set(xlabel="env steps", ylabel="val SR (%)", title="Fig. 5b: Ours(ALL) per manipulation")
    if ax.lines:  # no Ours(ALL) run among the results: an empty figure, no legend
        ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "fig5b.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def fig6_episode(dataset: Path) -> int | None:
    """The first 'heat bread' test episode in a kitchen whose stove has no pan or pot (the
    paper's Fig. 6); else the first 'heat bread' test episode; None if there is none."""
    import gymnasium as gym

    env = gym.make("AffNav/AffordanceNav-v0", dataset=dataset, split="test", detector="gt")
    env = env.unwrapped
    first = None
    for k, ep in enumerate(env.episodes):
        if ep["affordance"] != "heat bread":
            continue
        first = k if first is None else first
        types = {o["type"] for o in env.data.scenes[ep["scene"]]["objects"]}
        if "StoveBurner" in types and not types & {"Pan", "Pot"}:
            return k
    return first


def write_fig6(out: Path, dataset: Path, models: dict[str, Path | None], seed: int = 0) -> Path:
    """One top-down map per method of the same test episode: trajectory, start, target
    places, the heat tools and where the agent said Done."""
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from affnav_sb3.agents import make_agent
    from affnav_sb3.envs.topdown import topdown
    from affnav_sb3.evaluate import ModelAgent

    k = fig6_episode(dataset)
    path = out / "fig6.png"
    if k is None:
        return path
    fig, axes = plt.subplots(1, len(models), figsize=(3.2 * len(models), 3.6), squeeze=False)
    for ax, (name, zip_path) in zip(axes[0], models.items(), strict=True):
        agent = make_agent("random", seed) if zip_path is None else ModelAgent(zip_path, seed=seed)
        det = {"detector": "gt"} if zip_path is None else agent.detector
        env = gym.make("AffNav/AffordanceNav-v0", dataset=dataset, split="test", **det)
        if zip_path is not None:
            agent.bind(env)
        obs, info = env.reset(options={"episode_id": k})
        base = env.unwrapped
        start = base.grid.decode(base.state)[0]
        done, reward = False, 0.0
        while not done:
            obs, reward, term, trunc, info = env.step(agent.act(obs, env))
            done = term or trunc
        img = topdown(base)
        ax.imshow(img)
        h = img.shape[0]

        def px(pos, base=base, h=h):
            x, z = base.grid.positions[pos]
            return x * 24, h - z * 24

        sx, sy = px(start)
        ax.plot(sx, sy, "g^", ms=8, label="start")
        for o in base.scene["objects"]:
            if o["type"] in ("Microwave", "Toaster", "StoveBurner"):
                (x0, z0), (x1, z1) = o["aabb"][0][:2], o["aabb"][1][:2]
                ax.text((x0 + x1) * 12, h - (z0 + z1) * 12, o["type"][:5], fontsize=6, color="k")
        ex, ey = px(base.grid.decode(base.state)[0])
        said_done = info.get("path_length", 0) and base.path_length < base._limit
        ax.plot(ex, ey, "rx" if not info.get("is_success") else "r*", ms=9)
        ax.set_title(
            f"{name}\n{'success' if info.get('is_success') else 'failure'}"
            f"{'' if said_done else ' (out of steps)'}",
            fontsize=8,
        )
        ax.axis("off")
        env.close()
    fig.suptitle(f"Fig. 6: 'heat bread', test episode {k} (yellow: target places)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tables", type=int, nargs="+", default=[1, 2, 3], help="of 1, 2, 3")
    ap.add_argument("--seeds", type=int, help="seeds per model (default: the protocol's)")
    ap.add_argument("--protocol", default="quick", help=f"one of {', '.join(PROTOCOLS)}")
    ap.add_argument("--models", nargs="+", help=f"a subset of {', '.join(MODELS)}")
    ap.add_argument(
        "--detectors",
        nargs="+",
        default=["learned"],
        help=f"detections of {', '.join(DETECTION_READERS)}, of {', '.join(DETECTORS)}; the "
        "first fills Tables 1-3, all of them Table 4 (the other methods read none)",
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
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        if args.protocol not in PROTOCOLS:
            raise UsageError(f"unknown --protocol {args.protocol!r}; valid: {', '.join(PROTOCOLS)}")
        bad = [t for t in args.tables if t not in TABLES]
        if bad:
            raise UsageError(f"unknown --tables {bad}; valid: 1, 2, 3")
        models = args.models or sorted(
            {m for t in args.tables for m in TABLES[t]}, key=list(MODELS).index
        )
        unknown = [m for m in models if m not in MODELS]
        if unknown:
            raise UsageError(f"unknown --models {unknown}; valid: {', '.join(MODELS)}")
        bad = [d for d in args.detectors if d not in DETECTORS]
        if bad:
            raise UsageError(f"unknown --detectors {bad}; valid: {', '.join(DETECTORS)}")
        primary = args.detectors[0]
        proto = PROTOCOLS[args.protocol]
        seeds = proto.seeds if args.seeds is None else args.seeds
        if seeds < 1 or args.workers < 1 or args.num_threads < 1:
            raise UsageError("--seeds, --workers and --num-threads must be >= 1")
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
        if args.report:
            done = {j: args.out / "runs" / f"{run_name(*j)}.json" for j in jobs}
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
        by_detector: dict[tuple[str, str], list[dict]] = {}
        for (m, _, d), p in zip(jobs, paths, strict=True):
            by_detector.setdefault((m, d), []).append(json.loads(Path(p).read_text()))
        # Tables 1-3 and the figures: each method with the first detector (or none it reads).
        results = {
            m: rs
            for (m, d), rs in by_detector.items()
            if d == primary or m not in DETECTION_READERS
        }
        cmd = (
            f"--protocol {args.protocol}, {proto.steps} steps per run, dataset {dataset.name}, "
            f"detections of {' and '.join(DETECTION_READERS)}: {primary}"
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
        table = write_tables(args.out, args.tables, results, cmd, by_detector)
        print(table.read_text())
        if not args.no_figures:
            write_fig5(args.out, results)
            zips = {
                m: None
                if MODELS[m] is None
                else args.out
                / "logs"
                / run_name(m, 0, primary if m in DETECTION_READERS else "gt")
                / "a2c/AffNav-AffordanceNav-v0_1/best_model.zip"
                for m in models
            }
            write_fig6(args.out, dataset, zips)
            print(f"wrote {table}, fig5a.png, fig5b.png and fig6.png in {args.out}")
    except (UsageError, ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {str(e).splitlines()[0]}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()

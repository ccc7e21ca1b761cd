"""``python -m affnav_sb3.collect``: mine target places (Algorithm 1) and write the dataset.

    python -m affnav_sb3.collect --preset small --out ~/.cache/affnav_sb3/small --workers 2

Its last stage trains the learned tool detector that the env reads by default (``detector.pt``,
on the generic encoder ``visual_encoder.pt``), so that ``gym.make("AffNav/AffordanceNav-v0",
dataset=DIR)`` works on the finished folder; ``--no-detector`` skips it.

An interrupted build continues with ``--resume``: complete scenes (their hash checks) are kept,
and the result equals an uninterrupted build byte for byte. A folder built with another preset,
seed or generator version is refused, never mixed in.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from affnav_sb3.configs import frozen_budget
from affnav_sb3.dataset import store
from affnav_sb3.dataset.affordances import candidate_affordances
from affnav_sb3.dataset.episodes import EPISODES_VERSION, composition, fixed_episodes
from affnav_sb3.dataset.frames import render_frames
from affnav_sb3.planning import MANIPULATIONS
from affnav_sb3.world.catalog import tool_type_names
from affnav_sb3.world.floorplans import GENERATOR_VERSION, floorplan_names

# Floorplans per room type and split, variants per floorplan, episodes per fixed split (split
# equally over the manipulations: 1500 gives 300 each, a standard error of at most 2.9 SR points
# per manipulation). `bench` is AI2-THOR's floorplan split with one variant per floorplan: the
# paper's scenes at a fifth of `full`'s cost.
PRESETS = {
    "tiny": {"floorplans": {"train": 1, "val": 1, "test": 1}, "variants": 1, "episodes": 60},
    "small": {"floorplans": {"train": 3, "val": 1, "test": 1}, "variants": 2, "episodes": 1000},
    "bench": {"floorplans": {"train": 20, "val": 5, "test": 5}, "variants": 1, "episodes": 1500},
    "full": {"floorplans": {"train": 20, "val": 5, "test": 5}, "variants": 5, "episodes": 1500},
}
log = logging.getLogger(__name__)
DEFAULT_ROOT = store.DEFAULT_ROOT


def default_dataset() -> Path:
    """The default ``small`` dataset in the user's cache, built with a progress bar if absent
    (the main job's first run builds it; the env itself only reads datasets)."""
    root = DEFAULT_ROOT / store.DEFAULT_PRESET
    if not (root / "manifest.json").is_file():
        log.info(
            "affnav_sb3: building the default 'small' dataset in %s (a few minutes, once)", root
        )
        collect(store.DEFAULT_PRESET, root, workers=2, resume=True)
    return root


_PLANNER = None


class UsageError(ValueError):
    """A bad argument or output folder; ``main`` prints it as one ``error:`` line (exit 2)."""


def check_args(
    preset: str, out: Path, workers: int, seed: int, frames: list[int] | None = None
) -> None:
    """Validate collect's inputs before any scene is mined.

    :raises UsageError: naming the input and its valid values.
    """
    if preset not in PRESETS:
        raise UsageError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    # Variants and episode seeds are derived from the seed; numpy refuses negative ones.
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UsageError(f"--seed {seed!r}: must be an integer >= 0")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise UsageError(f"--workers {workers!r}: must be an integer >= 1")
    for size in frames or ():
        if size < 1:
            raise UsageError(f"--frames {size}: image sizes must be >= 1 pixel (default 64)")
    out = Path(out).expanduser()
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; give a dataset folder")
    parent = out
    while not parent.exists():  # the folder that mkdir will create the dataset in
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"--out {out}: {parent} is a file, not a folder; choose another --out")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: {parent} is not writable; choose another --out")


def build_settings(preset: str, seed: int) -> dict:
    """What a dataset folder must have been built with for ``--resume`` to continue it."""
    return {
        "preset": preset,
        "seed": seed,
        "generator_version": GENERATOR_VERSION,
        "format_version": store.FORMAT_VERSION,
    }


def check_resumable(out: Path, settings: dict, names: list[str]) -> None:
    """Refuse to resume into a folder built with other settings: its manifest, graph and
    episodes would be overwritten, and its scenes hashed into the new manifest.

    :param names: the scenes this build makes.
    :raises UsageError: naming the folder's settings and the flags given.
    """

    def flags(s: dict) -> str:
        return (
            f"--preset {s.get('preset')} --seed {s.get('seed')} (generator version "
            f"{s.get('generator_version')}, format {s.get('format_version')})"
        )

    sources = [_read_settings(out / f) for f in ("manifest.json", store.BUILD_SETTINGS)]
    for found in filter(None, sources):
        differ = [k for k, v in settings.items() if k in found and found[k] != v]
        if not differ:
            continue
        if {"generator_version", "format_version"} & set(differ):
            fix = f"another version's build cannot be resumed; choose another --out or delete {out}"
        else:
            fix = "resume it with the folder's flags, or choose another --out"
        raise UsageError(
            f"{out} was built with {flags(found)}, this run has {flags(settings)}; {fix}"
        )
    on_disk = sorted(
        p.parent.name for p in (out / "scenes").glob("*/scene.json") if p.parent.name[0] != "."
    )
    wanted = set(names)
    foreign = [n for n in on_disk if n not in wanted]
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise UsageError(
            f"{out} holds scene {foreign[0]}{more}, which {flags(settings)} does not build; "
            "resume it with the flags it was built with, or choose another --out"
        )
    if not on_disk and not any((out / f).exists() for f in ("manifest.json", store.BUILD_SETTINGS)):
        raise UsageError(
            f"--resume: {out} is not empty but holds no dataset build (no manifest.json, "
            f"{store.BUILD_SETTINGS} or scenes); choose an empty or new --out"
        )


def _read_settings(path: Path) -> dict | None:
    """The settings keys of a manifest or build file; None when it is absent or unreadable (a
    corrupt manifest is what ``--resume`` rewrites)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict):
        return None
    return {
        k: data[k] for k in ("preset", "seed", "generator_version", "format_version") if k in data
    }


def preset_scenes(preset: str, seed: int = 0) -> list[tuple[str, int, str]]:
    """``(floorplan, variant, split)`` of every scene in a preset."""
    if preset not in PRESETS:
        raise ValueError(f"Unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    cfg = PRESETS[preset]
    out = []
    for room in ("Kitchen", "LivingRoom", "Bedroom", "Bathroom"):
        for split, n in cfg["floorplans"].items():
            for fp in floorplan_names(room, split)[:n]:
                out += [(fp, seed * 10_000 + v, split) for v in range(cfg["variants"])]
    return out


def mine_scene(task: tuple[str, int, str]) -> dict:
    """Mine one scene into its ``scene.json`` record (runs in a worker)."""
    global _PLANNER
    from affnav_sb3.dataset.mining import SceneMiner
    from affnav_sb3.planning import Planner
    from affnav_sb3.world.build import build_scene

    floorplan, variant, split = task
    if _PLANNER is None:
        _PLANNER = Planner()
    scene = build_scene(floorplan, variant)
    miner = SceneMiner(scene, _PLANNER)
    targets = miner.mine()
    relation = miner.probe_interactions(sorted({a.target for a in miner.affordances}))
    for aff, used in miner.successful_tools.items():  # tools of plans that really worked
        relation[aff.target] = sorted(set(relation.get(aff.target, [])) | used)
    cooc: dict[str, Counter] = defaultdict(Counter)
    places: Counter = Counter()
    for aff, ks in targets.items():
        for k in ks:
            places[aff.manipulation] += 1
            cooc[aff.manipulation].update(
                {scene.objects[i].type for i in miner.visible[k] if scene.objects[i].kind.is_tool}
            )
    record = {
        "scene": scene.name,
        "floorplan": floorplan,
        "variant": variant,
        "split": split,
        "room_type": scene.floorplan.room_type,
        "positions": miner.grid.positions.round(3).tolist(),
        "objects": [
            {
                "id": o.id,
                "type": o.type,
                "fixed": o.fixed,
                "aabb": [list(map(lambda v: round(float(v), 4), b)) for b in o.aabb()],
            }
            for o in scene.objects
            if o.position[2] > -1
        ],
        "visible": [sorted(v) for v in miner.visible],
        "targets": {a.phrase: ks for a, ks in sorted(targets.items())},
        "affordance_pairs": {a.phrase: [a.manipulation, a.target] for a in sorted(targets)},
        "cooccurrence": {m: dict(sorted(c.items())) for m, c in sorted(cooc.items())},
        "place_counts": dict(sorted(places.items())),
        "interaction": relation,
        "stats": miner.stats.to_json(),
    }
    planner_stats = _PLANNER.stats()
    scene.close()
    return {"record": record, "planner": planner_stats}


def build_graph(train: list[dict], affordances: list[str], pairs: dict[str, list[str]]):
    """Aggregate the OMG relations over the training scenes."""
    from affnav_sb3.graph.omg import OMGraph
    from affnav_sb3.perception.embeddings import load_word_vectors

    tools = tool_type_names()
    targets = sorted({pairs[a][1] for a in affordances})
    counts = np.zeros((len(MANIPULATIONS), len(tools)))
    totals = np.zeros(len(MANIPULATIONS))
    inter = np.zeros((len(targets), len(tools)))
    for rec in train:
        for m, c in rec["cooccurrence"].items():
            for tool, n in c.items():
                counts[MANIPULATIONS.index(m), tools.index(tool)] += n
        for m, n in rec["place_counts"].items():
            totals[MANIPULATIONS.index(m)] += n
        for t, ok in rec["interaction"].items():
            if t in targets:
                for tool in ok:
                    inter[targets.index(t), tools.index(tool)] = 1
    return OMGraph.from_counts(
        MANIPULATIONS, tools, targets, counts, totals, inter, word_vectors=load_word_vectors()
    )


def collect(
    preset: str,
    out: Path,
    workers: int = 1,
    resume: bool = False,
    seed: int = 0,
    ray_address: str | None = None,
    quiet: bool = False,
) -> dict:
    """Build (or resume) a dataset and return its summary.

    :raises UsageError: for a bad argument, or an ``out`` that is not empty (without ``resume``)
        or was built with other settings.
    """
    t0 = time.time()
    out = Path(out).expanduser()
    check_args(preset, out, workers, seed)
    tasks = preset_scenes(preset, seed)
    names = [f"{fp}_{v}" for fp, v, _ in tasks]
    settings = build_settings(preset, seed)
    if out.exists() and any(out.iterdir()):
        if not resume:
            raise UsageError(
                f"{out} is not empty; pass --resume to continue a build there, "
                "or choose another --out"
            )
        check_resumable(out, settings, names)
    out.mkdir(parents=True, exist_ok=True)
    store.write_atomic(out / store.BUILD_SETTINGS, store.dumps(settings) + "\n")
    todo = [t for t, n in zip(tasks, names) if not store.scene_complete(out, n)]
    planner_calls = planner_hits = 0
    bar = tqdm(
        total=len(tasks),
        initial=len(tasks) - len(todo),
        desc="mining scenes",
        unit="scene",
        disable=quiet,
    )
    for result in _run(todo, workers, ray_address):
        rec = result["record"]
        store.write_scene(out, rec["scene"], rec)
        planner_calls, planner_hits = result["planner"]["calls"], result["planner"]["cache_hits"]
        bar.update()
    bar.close()
    records = [store.read_json(out, f"scenes/{n}/scene.json") for n in names]
    train = [r for r in records if r["split"] == "train"]
    pairs = {a: p for r in records for a, p in r["affordance_pairs"].items()}
    order = {a.phrase: k for k, a in enumerate(candidate_affordances())}
    affordances = sorted(
        {a for r in train for a, ks in r["targets"].items() if ks}, key=order.__getitem__
    )
    per_manip = Counter(pairs[a][0] for a in affordances)
    store.write_atomic(
        out / "affordances.json",
        store.dumps(
            {
                "affordances": [
                    {"phrase": a, "manipulation": pairs[a][0], "target": pairs[a][1]}
                    for a in affordances
                ],
                "per_manipulation": dict(per_manip),
            }
        ),
    )
    build_graph(train, affordances, pairs).save(out / "graph.json")
    n_eps = PRESETS[preset]["episodes"]
    episodes = {}
    for k, split in enumerate(("val", "test")):
        scenes = [r for r in records if r["split"] == split]
        eps = fixed_episodes(scenes, affordances, n_eps, seed=seed * 100 + k + 1)
        store.write_atomic(
            out / "episodes" / f"{split}.jsonl", "".join(store.dumps(e) + "\n" for e in eps)
        )
        episodes[split] = composition(eps)
    manifest = store.write_manifest(
        out,
        {
            "preset": preset,
            "seed": seed,
            "generator_version": GENERATOR_VERSION,
            "scenes": names,
            "n_affordances": len(affordances),
            "episodes_version": EPISODES_VERSION,
            "episodes": episodes,
        },
    )
    summary = _summary(
        records, affordances, per_manip, planner_calls, planner_hits, time.time() - t0
    )
    if not quiet:
        print(summary["table"])
    summary["manifest"] = manifest
    return summary


#: Extra ``train_detector`` flags of the detector stage, after the preset's budget
#: (``configs/frozen_budgets.yml``); ``--backbone`` among either skips the encoder.
DETECTOR_FLAGS: list[str] = []
#: The generic encoder's checkpoint in a dataset: the detector's backbone, as ``train`` names it.
ENCODER_CHECKPOINT = "visual_encoder.pt"


def train_dataset_detector(out: Path, progress: bool = True) -> Path:
    """The dataset's last stage: the learned tool detector that the env reads by default
    (``detector="learned"``), and its rows for every frame.

    It runs what ``python -m affnav_sb3.train`` would run on first use, under the same locks:
    the generic encoder (the detector's backbone), then the detector, each only if its
    checkpoint is missing. So ``train`` finds both trained, and a rerun only stores missing rows.

    :param out: the dataset folder.
    :param progress: show the trainers' progress bars.
    :return: the detector checkpoint.
    """
    import fcntl

    from affnav_sb3.dataset.learned_detections import CHECKPOINT
    from affnav_sb3.perception import train_detector, train_encoder

    out = Path(out).expanduser()
    flags = [] if progress else ["--no-progress"]
    ckpt = out / CHECKPOINT
    budget = [*frozen_budget("detector", out), *DETECTOR_FLAGS]
    argv = ["--dataset", str(out), "--out", str(ckpt), *budget]
    if "--backbone" not in budget:
        enc = out / ENCODER_CHECKPOINT
        with open(enc.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # the lock train takes: each network trains once
            if not enc.is_file():
                log.info("collect: training the generic encoder (the detector's backbone)")
                enc_budget = frozen_budget("encoder", out)  # what train's auto would give
                train_encoder.main(["--dataset", str(out), "--out", str(enc), *enc_budget, *flags])
        argv += ["--backbone", str(enc.resolve())]
    with open(ckpt.with_name(ckpt.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not ckpt.is_file():
            log.info("collect: training the tool detector that the env reads by default")
        train_detector.main(argv + flags)
    return ckpt


def _run(todo, workers: int, ray_address: str | None):
    if ray_address:
        import ray

        ray.init(
            address=None if ray_address == "local" else ray_address,
            ignore_reinit_error=True,
            log_to_driver=False,
        )
        remote = ray.remote(mine_scene)
        pending = [remote.remote(t) for t in todo]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
        return
    if workers <= 1:
        yield from map(mine_scene, todo)
        return
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap_unordered(mine_scene, todo)


def _summary(records, affordances, per_manip, planner_calls, planner_hits, wall) -> dict:
    per_aff = defaultdict(list)
    share = []
    stats = Counter()
    for r in records:
        for a in affordances:
            if a in r["targets"]:
                per_aff[a].append(len(r["targets"][a]))
        n = len(r["positions"])
        union = {k for ks in r["targets"].values() for k in ks}
        share.append(len(union) / max(n, 1))
        for key in (
            "executions",
            "execution_cache_hits",
            "accepted_plans",
            "rejected_plans",
            "planner_calls",
        ):
            stats[key] += r["stats"][key]
    counts = [np.mean(v) for v in per_aff.values()] or [0]
    rejected_share = stats["rejected_plans"] / max(stats["accepted_plans"], 1)
    mins = [min(v) for v in per_aff.values()] or [0]
    lines = [
        "| quantity | value |",
        "|---|---|",
        f"| scenes | {len(records)} |",
        f"| affordances | {len(affordances)} ("
        + ", ".join(f"{m} {per_manip.get(m, 0)}" for m in MANIPULATIONS)
        + ") |",
        f"| target places per affordance and scene, mean / min | {np.mean(counts):.1f} / "
        f"{min(mins)} |",
        f"| share of reachable positions that are a target place of some affordance | "
        f"{np.mean(share):.1%} |",
        f"| planner calls (place x affordance) | {stats['planner_calls']} |",
        f"| planner cache hit rate (this process, last worker) | "
        f"{planner_hits / max(planner_calls, 1):.1%} |",
        f"| plans executed in the simulator / execution-cache hits | {stats['executions']} / "
        f"{stats['execution_cache_hits']} |",
        f"| planner-accepted but simulator-rejected plans | {stats['rejected_plans']} of "
        f"{stats['accepted_plans']} ({rejected_share:.1%}) |",
        f"| wall time | {wall:.1f} s |",
    ]
    return {
        "table": "\n".join(lines),
        "affordances": len(affordances),
        "per_manipulation": dict(per_manip),
        "wall_s": wall,
        **stats,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Mine affordance target places and build a dataset.")
    ap.add_argument("--preset", default="small", help=f"one of {', '.join(PRESETS)}")
    ap.add_argument("--out", type=Path, help="dataset folder (default: the user cache)")
    ap.add_argument("--workers", type=int, default=1, help="parallel processes over scenes")
    ap.add_argument("--resume", action="store_true", help="continue an interrupted build")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (variants, episodes)")
    ap.add_argument("--ray", metavar="ADDRESS", help="run scenes on a Ray cluster ('local')")
    ap.add_argument(
        "--frames",
        type=int,
        nargs="*",
        metavar="SIZE",
        help="also pre-render the frame cache of every scene at these image sizes "
        "(default 64), in --workers processes; otherwise the env renders it lazily",
    )
    ap.add_argument(
        "--no-detector",
        action="store_true",
        help="skip the last stage, which trains the learned tool detector that the env reads "
        "by default (DIR/detector.pt, with the generic encoder as its backbone: most of the "
        "build time); the env then needs detector='gt' or 'noisy' until it is trained",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    out = args.out or DEFAULT_ROOT / args.preset
    try:
        # Everything is checked before the build, which takes minutes to hours.
        check_args(args.preset, out, args.workers, args.seed, args.frames)
        collect(args.preset, out, args.workers, args.resume, args.seed, args.ray)
        if args.frames is not None:
            render_frames(out, args.frames or [64], args.workers)
        if not args.no_detector:
            train_dataset_detector(out)
    except (UsageError, store.DatasetError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    with_detector = "" if args.no_detector else f", with its tool detector {out / 'detector.pt'}"
    print(f"dataset written to {out}{with_detector}")


if __name__ == "__main__":
    main()

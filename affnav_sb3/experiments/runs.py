"""One run of the comparison: train or resume it, select on val, evaluate on test, and write its
JSON (``runs/<name>.json``); the floor agents' runs; and the checks that a run JSON can be
trusted."""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from affnav_sb3.atomic import build_lock
from affnav_sb3.dataset.store import write_atomic
from affnav_sb3.experiments.protocols import (
    DETECTORS,
    FIDELITY,
    FLOOR_AGENTS,
    Protocol,
    config_hash,
    extractor_of,
    run_folder_of,
    run_name,
    training_hash,
)
from affnav_sb3.metrics import END_FIELDS, summarize
from affnav_sb3.models import UsageError

log = logging.getLogger(__name__)


def median_speed(tb: Path, until: int | None = None) -> float | None:
    """The median of a run's ``time/env_steps_per_s`` scalars over all its TensorBoard files
    (a resumed run writes one per stretch); None when it logged none.

    :param until: only the scalars logged up to this env step (None: all)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    values = []
    for events in sorted(tb.rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        if "time/env_steps_per_s" in acc.Tags()["scalars"]:
            scalars = acc.Scalars("time/env_steps_per_s")
            values += [e.value for e in scalars if until is None or e.step <= until]
    return float(np.median(values)) if values else None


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
    # What the episode is (for pairing) and where (for the tests clustered by scene).
    keep += ("scene", "floorplan", "affordance", "start")
    # How each episode ended (where a failure stops), for the figure of stops (fig7.png).
    return [
        {**{k: r[k] for k in keep}, **{k: r[k] for k in END_FIELDS if k in r}}
        for r in res["records"]
    ]


def run_one(
    model: str,
    seed: int,
    proto: Protocol,
    dataset: Path,
    out: Path,
    progress: bool = False,
    threads: int = 2,
    detector: str = "gt",
) -> Path | None:
    """Train (or resume), select on val, evaluate on test; write ``runs/<name>.json``.

    A run is locked while it trains, so that processes started on the same ``out`` share the
    jobs instead of training one twice.

    :param detector: a key of :data:`DETECTORS`, the env's detections.
    :return: the JSON file (existing and skipped when its config hash matches), or None while
        another process holds the run.
    """
    name = run_name(model, seed, detector)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    with build_lock(out / "runs" / f".{name}.lock", wait=False) as held:
        if not held:
            log.warning("%s: another process is running it; left to that one", name)
            return None
        return _run_locked(name, model, seed, proto, dataset, out, progress, threads, detector)


def _run_locked(
    name: str,
    model: str,
    seed: int,
    proto: Protocol,
    dataset: Path,
    out: Path,
    progress: bool,
    threads: int,
    detector: str,
) -> Path:
    path = out / "runs" / f"{name}.json"
    chash = config_hash(model, seed, proto, dataset, detector)
    if path.is_file() and json.loads(path.read_text()).get("config_hash") == chash:
        return path
    result: dict[str, Any] = {"model": model, "seed": seed, "config_hash": chash}
    result["detector"] = detector
    extractor = extractor_of(model)
    if extractor is None:
        result["test_sampled"] = _test_records(
            "random", dataset, proto.test_episodes, False, seed, proto.eval_envs
        )
    else:
        from affnav_sb3.spec import spec_differences, stored_spec  # torch: see run_spec
        from affnav_sb3.train import latest_checkpoint, run

        run_dir = run_folder_of(out, model, seed, detector, proto.algo)
        logs = run_dir.parents[1]
        changes = FIDELITY[model][1] if model in FIDELITY else None
        spec = proto.run_spec(extractor, seed, dataset, DETECTORS[detector], threads, changes)
        stamp = logs / "config_hash"
        thash = training_hash(model, seed, proto, dataset, detector)
        stale = stamp.is_file() and stamp.read_text().strip() != thash

        def resumable() -> bool:  # a spec that --resume accepts (none: an older version's)
            try:
                return not spec_differences(stored_spec(run_dir / "config.yml"), spec)
            except UsageError:
                return False

        if run_dir.is_dir() and (
            stale or not stamp.is_file() or not latest_checkpoint(run_dir) or not resumable()
        ):
            # Another protocol, dataset or version, or killed before its first checkpoint:
            # start again rather than resume someone else's training.
            import shutil

            shutil.rmtree(run_dir)
        logs.mkdir(parents=True, exist_ok=True)
        write_atomic(stamp, thash + "\n")
        run(spec, logs, progress=progress, resume=run_dir.is_dir())
        result["frozen_sha256"] = frozen_checkpoints(run_dir)
        evals = np.load(run_dir / "evaluations.npz")
        result["curve"] = {k: evals[k].tolist() for k in evals.files}
        result["n_envs"] = spec.n_envs
        result["algo"] = spec.algo
        result["env_steps_per_s"] = median_speed(run_dir / "tb")
        best = run_dir / "best_model.zip"
        result["best_step"] = int(evals["timesteps"][int(np.argmax(evals["success_rate"]))])
        for mode, greedy in (("sampled", False), ("greedy", True)):
            recs = _test_records(best, dataset, proto.test_episodes, greedy, seed, proto.eval_envs)
            result[f"test_{mode}"] = recs
    result["summary"] = summarize(result["test_sampled"])
    write_atomic(path, json.dumps(result) + "\n")
    return path


#: What each test record of a run JSON must hold for the run to be trusted.
RUN_RECORD_KEYS = (
    "episode_id",
    "manipulation",
    "success",
    "spl",
    "path_length",
    "shortest_path_length",
)


def run_problem(path: Path) -> str | None:
    """Why the run JSON at ``path`` cannot be trusted (truncated, corrupt, no ``summary`` or
    no complete test records), or None when it can."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return f"does not parse ({str(e).splitlines()[0]})"
    if not isinstance(data, dict):
        return f"is a JSON {type(data).__name__}, not a run"
    missing = [k for k in ("config_hash", "summary", "test_sampled") if k not in data]
    if missing:
        return f"has no {', '.join(missing)}"
    recs = data["test_sampled"]
    if not isinstance(recs, list) or not recs:
        return "has no test records (test_sampled)"
    if not all(isinstance(r, dict) and all(k in r for k in RUN_RECORD_KEYS) for r in recs):
        return f"has test records without {', '.join(RUN_RECORD_KEYS)}"
    return None


def set_aside(path: Path, report: bool = False) -> bool:
    """Move an untrusted run JSON to ``<name>.json.corrupt``, with one log line that names it.

    :param report: whether this is ``--report``, which re-runs nothing (the line says so).
    :return: whether the file was set aside.
    """
    if not path.is_file():
        return False
    why = run_problem(path)
    if why is None:
        return False
    dest = path.with_name(path.name + ".corrupt")
    os.replace(path, dest)
    fix = "run again without --report to re-run it" if report else "re-running it"
    log.warning("%s %s; set aside as %s, %s", path, why, dest.name, fix)
    return True


def complete_run(path: Path, dataset: Path) -> dict:
    """A run JSON made on ``dataset``, with what older runs lack added (and written back): the
    dataset's SHA-256 and the split, which ``metrics`` pairs on, and each record's scene,
    floorplan, affordance and start, for pairing and the tests clustered by scene. These are
    read from the dataset's test file by episode id, only where every record's manipulation
    and L agree with that episode.

    :param path: a run JSON that :func:`run_one` (or :func:`floor_run`) returned for
        ``dataset``: its config hash holds the dataset's manifest SHA-256.
    """
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.models import dataset_identity

    run = json.loads(path.read_text(encoding="utf-8"))
    changed = "dataset" not in run
    run.setdefault("dataset", dataset_identity(dataset))
    run.setdefault("split", "test")
    sets = [run[k] for k in ("test_sampled", "test_greedy") if isinstance(run.get(k), list)]
    if any("scene" not in r for recs in sets for r in recs):
        eps = {ep["episode_id"]: ep for ep in Dataset.load(dataset).episodes["test"]}

        def agrees(r: dict) -> bool:
            ep = eps.get(r["episode_id"])
            return ep is not None and (ep["manipulation"], ep["shortest_path_length"]) == (
                r["manipulation"],
                r["shortest_path_length"],
            )

        if all(agrees(r) for recs in sets for r in recs):
            for recs in sets:
                for r in recs:
                    ep = eps[r["episode_id"]]
                    r.update({k: ep[k] for k in ("scene", "floorplan", "affordance", "start")})
            changed = True
        else:
            log.warning(
                "%s: its records do not match the test episodes of %s; the tests clustered by "
                "scene skip it (re-run it)",
                path,
                dataset,
            )
    if changed:
        write_atomic(path, json.dumps(run) + "\n")
    return run


def floor_run(agent: str, proto: Protocol, dataset: Path, out: Path) -> Path:
    """Evaluate a floor agent of :data:`FLOOR_AGENTS` on the test file, once: it has no
    training and no randomness. Writes ``runs/<agent>.json`` (skipped when its hash matches).

    :return: the run JSON.
    """
    from affnav_sb3.models import dataset_identity

    path = out / "runs" / f"{agent}.json"
    key = {
        "agent": agent,
        "test_episodes": proto.test_episodes,
        "manifest": dataset_identity(dataset)["manifest_sha256"],
        "version": __import__("affnav_sb3").__version__,
    }
    chash = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    if path.is_file() and run_problem(path) is None:
        if json.loads(path.read_text()).get("config_hash") == chash:
            return path
    recs = _test_records(FLOOR_AGENTS[agent], dataset, proto.test_episodes, False, 0, 1)
    result = {"model": agent, "seed": 0, "config_hash": chash, "detector": "gt"}
    result |= {"dataset": dataset_identity(dataset), "split": "test"}
    result |= {"test_sampled": recs, "summary": summarize(recs)}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, json.dumps(result) + "\n")
    return path

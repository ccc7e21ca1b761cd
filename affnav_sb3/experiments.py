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

Every table reports ALL (macro), the paper's unweighted mean over the five manipulations, beside
ALL (per episode), and likewise L≥5; RANDOM and ``forward`` are floor rows of every table
(``forward`` runs once, ``runs/forward.json``: it has no training and no randomness). Paired tests
against BASELINE give the per-episode p and the p clustered by scene and by floorplan side by
side. With several ``--detectors``, Table D is our detector axis (not the paper's Table 4, which
is its real-world experiment). A run JSON that does not parse, or lacks its summary or records,
is set aside as ``<name>.json.corrupt`` and re-run.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import sys
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from affnav_sb3.atomic import build_lock, save_figure
from affnav_sb3.dataset.store import write_atomic
from affnav_sb3.metrics import (
    END_FIELDS,
    FLAT_RULE,
    FLIPS,
    MANIPULATIONS,
    TABLE1_GROUPS,
    compare,
    is_flat,
    summarize,
)
from affnav_sb3.models import ALGOS, UsageError
from affnav_sb3.rollout import EVAL_ENVS

if TYPE_CHECKING:
    from affnav_sb3.spec import RunSpec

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
#: The fidelity axis: the choices the paper leaves open, each a run of a method with one
#: :class:`~affnav_sb3.spec.RunSpec` change (a field, or ``-params`` hyperparameters), set
#: against the method itself (issue 21). The defaults are the paper's, or SAVN's where it is
#: silent: binary B (Eq. 1), no branch norm, raw P, gradient clipping at 100 (SAVN's A3C).
FIDELITY: dict[str, tuple[str, dict[str, Any]]] = {
    "Ours(ALL)+clip0.5": ("Ours(ALL)", {"hyperparams": {"max_grad_norm": 0.5}}),
    "BASELINE+clip0.5": ("BASELINE", {"hyperparams": {"max_grad_norm": 0.5}}),
    "Ours(ALL)+cooccurrence": ("Ours(ALL)", {"adjacency": "cooccurrence"}),
    "Ours(ALL)+branchnorm": ("Ours(ALL)", {"branch_norm": True}),
    "Ours(ALL)+calibrated": ("Ours(ALL)", {"probabilities": "calibrated"}),
}
#: The methods whose policy reads the tool detections (the OMG's tool nodes); the others get
#: the same results with any detector, so they run once, with the ground truth.
DETECTION_READERS = (
    "Ours(GRAPH)",
    "Ours(ALL)",
    *(f for f, (b, _) in FIDELITY.items() if b == "Ours(ALL)"),
)
#: ``--detectors``: the env's detections (``affnav_sb3.train --detector``; learned = ``auto``).
DETECTORS = {"learned": "auto", "gt": "gt", "noisy": "noisy"}
TABLES = {
    1: ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours(ALL)"],
    2: ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours(ALL)"],
    3: ["BASELINE", "Ours(GRAPH)", "Ours(AFFOR)", "Ours(ALL)"],
}
#: The floors a learned model must clear, a row of every table: RANDOM, and ``forward``
#: (MoveAhead until blocked, then Done), which dense targets make a strong one.
FLOORS = ("RANDOM", "forward")
#: Floors that are reference agents of ``affnav_sb3.agents``: no training, deterministic, so one
#: run (``runs/<name>.json``) serves every seed.
FLOOR_AGENTS = {"forward": "forward"}
#: The detector axis is ours; the paper's Table 4 is its real-world experiment.
DETECTOR_TABLE = "Table D"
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
    stop_when_flat: float = 0.0  # SR points (affnav_sb3.metrics.is_flat); 0: all the steps
    algo: str = "a2c"  # the learner (A2C stands in for the paper's A3C; PPO: --algo ppo)

    def run_spec(
        self,
        extractor: str,
        seed: int,
        dataset: Path,
        detector: str,
        threads: int = 2,
        changes: dict[str, Any] | None = None,
    ) -> RunSpec:
        """The training spec of one run: the learner's shipped settings and this budget.

        :param extractor: ``--extractor`` (a value of :data:`MODELS`).
        :param detector: ``--detector`` (a value of :data:`DETECTORS`).
        :param changes: a :data:`FIDELITY` variant's spec changes (``hyperparams``: -params).
        """
        changes = dict(changes or {})
        params = {"n_steps": self.n_steps} if self.n_steps else {}
        params.update(changes.pop("hyperparams", {}))
        # The run layer imports torch (about 2 s): loaded when a run is trained, so that
        # --report and --help start without it.
        from affnav_sb3.spec import make_spec

        return make_spec(
            algo=self.algo,
            params=params,
            n_envs=self.n_envs,
            n_timesteps=self.steps,
            extractor=extractor,
            dataset=str(dataset),
            seed=seed,
            eval_freq=self.eval_freq,
            eval_episodes=self.eval_episodes,
            save_freq=self.eval_freq,
            keep_checkpoints=1,  # enough to resume; the best model is saved on its own
            features=self.features,
            num_threads=threads,
            detector=detector,
            classifier=self.frozen,
            encoder=self.frozen,
            landscape=self.frozen,
            # fp32 whatever the CPU: the committed results (and their config hash, which this
            # class's fields make) were trained in fp32.
            dtype="fp32",
            stop_when_flat=self.stop_when_flat,
            **changes,
        )


PROTOCOLS = {
    # End to end in minutes on tiny data, for the test suite.
    "smoke": Protocol(
        "tiny", 1, 128, 64, 4, 6, n_envs=2, n_steps=16, frozen="none", features="live"
    ),
    # The benchmark preset (the paper's floorplan split, balanced episodes) at 300k steps per run:
    # about 4 minutes per run on a 2-core machine, so the pipeline and a first answer, not the
    # converged one.
    "quick": Protocol("bench", 3, 300_000, 50_000, 200, None),
    # 3 seeds on the full dataset (40 test scenes).
    "paper": Protocol("full", 3, 1_000_000, 100_000, 200, None),
    # Issue 21: every run for 5M env steps. A stop rule (metrics.is_flat, 1 point) stopped two
    # of three Ours(ALL) seeds on a plateau at 2.0M and 2.3M, before the jump in Cool SR that the
    # other runs made between 1.6M and 2.8M; an equal budget compares the models, a rule their
    # plateaus. Whether each curve ends flat is reported, not used to stop.
    "converged": Protocol("bench", 3, 5_000_000, 100_000, 200, None),
    # Issue 20: the sample efficiency of wider batches (--n-envs) over the first 1M env steps.
    # Its runs at 12 envs are the converged runs' first 1M steps: the same training (the
    # training hash leaves the budget out, and the learning rate is constant).
    "1m": Protocol("bench", 3, 1_000_000, 100_000, 200, None),
}


#: Every ``--models`` value, in table order.
ALL_MODELS = [*MODELS, *FIDELITY]


def method_of(model: str) -> str:
    """The method a :data:`FIDELITY` variant changes (a method is its own)."""
    return FIDELITY[model][0] if model in FIDELITY else model


def extractor_of(model: str) -> str | None:
    """``--extractor`` of a method or variant (None: not trained)."""
    return MODELS[method_of(model)]


def run_name(model: str, seed: int, detector: str = "gt") -> str:
    det = "" if detector == "gt" else f"_{detector}"
    return f"{model.replace('(', '_').replace(')', '')}{det}_s{seed}"


def run_folder_of(
    out: Path, model: str, seed: int, detector: str | None = None, algo: str = "a2c"
) -> Path:
    """The training folder of a run in an experiments ``--out`` (``train -f``'s first run).

    :param detector: a key of :data:`DETECTORS`; None: the learned detections for the methods
        that read them (:data:`DETECTION_READERS`), the ground truth for the others.
    :param algo: the protocol's learner (``--algo``)."""
    if detector is None:
        detector = "learned" if model in DETECTION_READERS else "gt"
    return out / "logs" / run_name(model, seed, detector) / algo / "AffNav-AffordanceNav-v0_1"


def config_hash(model: str, seed: int, proto: Protocol, dataset: Path, detector: str = "gt") -> str:
    """What a finished run must match to be skipped."""
    from affnav_sb3.models import dataset_identity

    ident = dataset_identity(dataset)
    # Runs made before --algo were A2C runs: their hashes leave the learner out.
    protocol = {k: v for k, v in proto.__dict__.items() if (k, v) != ("algo", "a2c")}
    key = {
        "model": model,
        "seed": seed,
        "protocol": protocol,
        "manifest": ident["manifest_sha256"],
        "version": __import__("affnav_sb3").__version__,
    }
    if detector != "gt":  # runs made before the detector axis read the ground truth
        key["detector"] = detector
    if proto.stop_when_flat:
        key["flat_rule"] = FLAT_RULE
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def training_hash(
    model: str, seed: int, proto: Protocol, dataset: Path, detector: str = "gt"
) -> str:
    """What a run's training folder must match to be resumed: :func:`config_hash` without the
    budget and the stop rule, which decide only how far a run trains (the learning rate is
    constant). A run stopped under one budget or rule is continued under another, not trained
    again."""
    plain = replace(proto, steps=0, stop_when_flat=0.0)
    return config_hash(model, seed, plain, dataset, detector)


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


# --------------------------------------------------------------------------------- tables
def _mean_sd_ci(values: list[float]) -> tuple[float, float, float]:
    from scipy import stats

    a = np.asarray(values, dtype=float) * 100
    if len(a) < 2:
        return float(a.mean()), float("nan"), float("nan")
    sd = float(a.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(a) - 1) * sd / np.sqrt(len(a)))
    return float(a.mean()), sd, half


def _cell(values: list[float | None]) -> str:
    """``mean ± sd [±CI]`` in percent over runs; ``–`` when a run has no such episodes."""
    if not values or any(v is None for v in values):
        return "–"
    m, sd, ci = _mean_sd_ci(values)
    return f"{m:.1f}" if np.isnan(sd) else f"{m:.1f} ± {sd:.1f} [±{ci:.1f}]"


def _summary(run: dict) -> dict:
    """The run's summary, recomputed from its records so that runs written before a group (the
    macro ALL of L≥5) existed still fill every column."""
    return summarize(run["test_sampled"])


def _stat_cells(rs: list[dict]) -> list[str]:
    """Table 1's cells of one model: ALL and L≥5, each macro and per episode, SR and SPL."""
    sums = [_summary(r) for r in rs]
    return [_cell([s[g][k] for s in sums]) for _, g in TABLE1_GROUPS for k in ("sr", "spl")]


def _table1_head(first: str = "model", extra: str = "") -> list[str]:
    cols = [f"{label} {k}" for label, _ in TABLE1_GROUPS for k in ("SR", "SPL")]
    head = f"| {first} | {extra}{' | '.join(cols)} | seeds |"
    return [head, "|:--|" + (":--|" if extra else "") + "--:|" * (len(cols) + 1)]


def _paper_row(name: str, row: list[float]) -> str:
    """A paper row in Table 1's layout: its ALL and L≥5 are macro means, so the per-episode
    columns are empty."""
    cells = [f"{row[0]:.1f}", f"{row[1]:.1f}", "–", "–", f"{row[2]:.1f}", f"{row[3]:.1f}", "–", "–"]
    return f"| paper: {name} | {' | '.join(cells)} | |"


def _floor_rows(results: dict[str, list[dict]]) -> list[tuple[str, list[dict]]]:
    return [(f"{m} (floor)", results[m]) for m in FLOORS if results.get(m)]


def _n_seeds(m: str, rs: list[dict]) -> str:
    return f"{len(rs)} (deterministic)" if m in FLOOR_AGENTS else str(len(rs))


def paired_lines(
    pairs: list[tuple[str, list[dict], list[dict]]], header: str = "model − BASELINE"
) -> list[str]:
    """A Markdown table of paired tests, one ``(name, runs A, runs B)`` per pair: for SR and
    SPL, both ALLs, A − B with the per-episode p and the p clustered by scene and by floorplan,
    side by side, and the interval over seeds × scenes.

    :param pairs: ``(row name, A's run records, B's run records)``, runs with ``test_sampled``.
    :param header: the first column's heading (what A − B is).
    """
    rows, units = [], {}
    for name, a, b in pairs:
        for average in ("macro", "episode"):
            for key, short in (("success", "SR"), ("spl", "SPL")):
                try:
                    c = compare(
                        [r["test_sampled"] for r in a], [r["test_sampled"] for r in b], key, average
                    )
                except ValueError as e:  # e.g. runs on different episode files
                    rows.append(f"| {name} | {short} | n/a: {e} | | | | |")
                    continue
                for t in c.clustered:
                    units[t.unit] = t
                ps = {t.unit: f"{t.p:.4f}" for t in c.clustered}
                ci = "n/a" if c.ci is None else f"[{c.ci[0]:+.1f}, {c.ci[1]:+.1f}]"
                what = f"{short}, ALL ({'macro' if average == 'macro' else 'per episode'})"
                cells = [name, what, f"{c.diff:+.1f}", f"{c.p_episodes:.4f}"]
                cells += [ps.get("scenes", "n/a"), ps.get("floorplans", "n/a"), ci]
                rows.append(f"| {' | '.join(cells)} |")
    if not rows:
        return []
    head = [
        f"p ({u}, n={units[u].n})" if u in units else f"p ({u})" for u in ("scenes", "floorplans")
    ]
    lines = [
        f"| {header} | measure | A − B (points) | p (episodes) | "
        f"{' | '.join(head)} | 95% CI, seeds × scenes |",
        "|:--|:--|--:|--:|--:|--:|--:|",
        *rows,
        "",
        "Sign-flip tests, two-sided. p (episodes) flips each episode's difference on its own "
        f"({FLIPS:,} flips), as if the episodes were independent; p (scenes) and p (floorplans) "
        "flip each cluster's summed difference as one (all 2^n flips up to 16 clusters), so they "
        "hold however alike the episodes of one scene are. The CI is a percentile bootstrap over "
        "scenes and each method's seeds (whole runs).",
    ]
    if units:
        lines.append(
            "Smallest attainable clustered p: "
            + ", ".join(f"{t.p_min:.4f} with {t.n} {u}" for u, t in units.items())
            + " (2 / 2^n): a clustered p at that value is as small as this test set allows."
        )
    return [*lines, ""]


def run_lines(results: dict[str, list[dict]]) -> list[str]:
    """A Markdown table with one row per trained run: how far it trained (env steps and
    training episodes), its best val SR and where, whether its val curve ends flat
    (:func:`~affnav_sb3.metrics.is_flat` at 1 point), and the best checkpoint's test results
    (macro ALL and L≥5, sampled, and greedy ALL, and SR per manipulation).

    :param results: method -> its run records (those without a val curve are left out).
    """
    rows = []
    for m, rs in results.items():
        for r in sorted(rs, key=lambda r: r["seed"]):
            curve = r.get("curve")
            if not curve or not curve.get("timesteps"):
                continue
            s, g = _summary(r), summarize(r["test_greedy"])
            episodes = curve.get("episodes")
            sr = curve["success_rate"]
            cells = [f"{m} s{r['seed']}", f"{curve['timesteps'][-1] / 1e6:.1f}M"]
            cells.append(f"{int(episodes[-1]):,}" if episodes else "–")
            cells.append(f"{100 * max(sr):.1f} ({r['best_step'] / 1e6:.1f}M)")
            cells.append("yes" if is_flat(sr, 1.0) else "no")
            cells += [f"{100 * s['average'][k]:.1f}" for k in ("sr", "spl")]
            cells += [f"{100 * s['l_ge_5_macro']['sr']:.1f}", f"{100 * g['average']['sr']:.1f}"]
            per = [s["manipulations"][man]["sr"] for man in MANIPULATIONS]
            cells += ["–" if v is None else f"{100 * v:.1f}" for v in per]
            rows.append(f"| {' | '.join(cells)} |")
    if not rows:
        return []
    head = "| run | env steps | training episodes | best val SR (at) | val flat at end |"
    head += " ALL SR | ALL SPL | L≥5 SR | greedy ALL SR | "
    head += " | ".join(f"{man} SR" for man in MANIPULATIONS) + " |"
    return [
        "## Runs",
        "",
        head,
        "|:--|--:|--:|--:|:-:|" + "--:|" * (4 + len(MANIPULATIONS)),
        *rows,
        "",
        "ALL and L≥5 are macro means, on the best val checkpoint. Flat at end: "
        f"`metrics.is_flat` within 1 SR point ({FLAT_RULE}).",
        "",
    ]


def write_tables(
    out: Path,
    tables: list[int],
    results: dict[str, list[dict]],
    cmd: str,
    by_detector: dict[tuple[str, str], list[dict]] | None = None,
) -> Path:
    """``tables.md`` from the run JSON files: mean ± sd [95% CI half-width] over seeds.

    ALL and L≥5 print twice: "(macro)", the unweighted mean over the five manipulations (the
    paper's definition, which its rows use), and "(per episode)". RANDOM and ``forward`` are
    floor rows in every table.

    :param results: method -> its runs (Tables 1-3); ``forward`` among them for its floor row.
    :param by_detector: (method, detector) -> runs, for Table D (the detector axis), when there
        is more than one detector.
    """
    lines = [f"# Tables (ours, {cmd})", "", "Cells: mean ± sd over seeds [± 95% CI half-width],"]
    lines += ["sampled actions on the whole test file; paper rows are AI2-THOR's, labelled."]
    lines += [
        "ALL (macro) is the unweighted mean of the five manipulations' SR and SPL, as the "
        "paper's ALL is (its Table 2 Average); ALL (per episode) is the mean over episodes. "
        "L≥5 likewise. RANDOM and forward (MoveAhead until blocked, then Done) are the floors "
        "a learned model must clear.",
        "",
    ]

    def runs(model):
        return results.get(model, [])

    def body(models: list[str]) -> list[str]:
        rows = [*_floor_rows(results), *((m, runs(m)) for m in models if m not in FLOORS)]
        return [
            f"| {name} | {' | '.join(_stat_cells(rs))} | {_n_seeds(name.split()[0], rs)} |"
            for name, rs in rows
            if rs
        ]

    paired = []
    for t in (1, 3):
        if t in tables:
            paired += [m for m in TABLES[t] if m not in (*FLOORS, "BASELINE", *paired)]
    if 1 in tables:
        lines += ["## Table 1", "", *_table1_head(), *body(TABLES[1])]
        lines += [_paper_row(m, PAPER["table1"][m]) for m in TABLES[1]]
        lines.append("")
    if 2 in tables:
        heads = (*MANIPULATIONS, "ALL (macro)", "ALL (per episode)")
        head = " | ".join(f"{m} SR | {m} SPL" for m in heads)
        lines += ["## Table 2 (per manipulation, mean over seeds)", "", f"| model | {head} |"]
        lines += ["|:--|" + "--:|" * (2 * len(heads))]
        rows = [*_floor_rows(results), *((m, runs(m)) for m in TABLES[2] if m not in FLOORS)]
        for name, rs in rows:
            if rs:
                per_run = [
                    [*(s["manipulations"][man] for man in MANIPULATIONS), s["average"], s["all"]]
                    for s in map(_summary, rs)
                ]
                cells = []
                for j in range(len(per_run[0])):
                    for k in ("sr", "spl"):
                        vals = [np.nan if g[j][k] is None else g[j][k] for g in per_run]
                        mean = 100 * np.mean(vals)
                        cells.append("–" if np.isnan(mean) else f"{mean:.1f}")
                lines.append(f"| {name} | {' | '.join(cells)} |")
        for m in TABLES[2]:
            row = [*PAPER["table2"][m], *PAPER["table1"][m][:2]]
            cells = [f"{v:.1f}" for v in row] + ["–", "–"]
            lines.append(f"| paper: {m} | {' | '.join(cells)} |")
        lines.append("")
    if 3 in tables:
        lines += ["## Table 3 (ablations)", "", *_table1_head(), *body(TABLES[3])]
        lines += [_paper_row(m, PAPER["table3"][m]) for m in TABLES[3] if m in PAPER["table3"]]
        lines.append("")
    pairs = [(m, runs(m), runs("BASELINE")) for m in paired if runs(m) and runs("BASELINE")]
    if pairs:
        lines += ["## Paired tests against BASELINE", "", *paired_lines(pairs)]
    variants = [v for v in FIDELITY if runs(v)]
    if variants:
        lines += ["## Table F (fidelity: the choices the paper leaves open)", ""]
        lines += [
            "Each variant changes one choice of its method; the method's row is the default "
            "(binary B, no branch norm, raw P, clipping at 100 as SAVN's A3C). Paired tests are "
            "against the method itself.",
            "",
            *_table1_head(),
        ]
        for m in dict.fromkeys([*(method_of(v) for v in variants), *variants]):
            if runs(m):
                lines.append(f"| {m} | {' | '.join(_stat_cells(runs(m)))} | {len(runs(m))} |")
        lines.append("")
        vs = [(f"{v} − {method_of(v)}", runs(v), runs(method_of(v))) for v in variants]
        lines += paired_lines([t for t in vs if t[2]], "variant − method")
    dets = sorted({d for (m, d) in by_detector or {} if m in DETECTION_READERS})
    if len(dets) > 1:
        lines += [f"## {DETECTOR_TABLE} (detections: how much of the gain is perception)", ""]
        lines += [
            "Not the paper's Table 4, which is its real-world two-phase experiment; this table is "
            "ours: the methods that read tool detections, once per detector.",
            "",
        ]
        lines += _table1_head(extra="detections | ")
        floor = {m: rs for m, rs in results.items() if m in FLOORS}
        for m, rs in floor.items():
            if rs:
                cells = " | ".join(_stat_cells(rs))
                lines.append(f"| {m} (floor) | (reads none) | {cells} | {_n_seeds(m, rs)} |")
        shown = [(m, d) for m, d in by_detector if m in DETECTION_READERS or m == "BASELINE"]
        for m, d in sorted(shown, key=lambda md: (ALL_MODELS.index(md[0]), md[1])):
            rs = by_detector[(m, d)]
            if rs:
                what = d if m in DETECTION_READERS else "(reads none)"
                lines.append(f"| {m} | {what} | {' | '.join(_stat_cells(rs))} | {len(rs)} |")
        lines.append("")
        base = by_detector.get(("BASELINE", "gt"))
        pairs = [
            (f"{m} with {d} detections", by_detector[(m, d)], base)
            for m in DETECTION_READERS
            for d in dets
            if base and by_detector.get((m, d))
        ]
        lines += paired_lines(pairs)
    lines += run_lines(results)
    path = out / "tables.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path


# -------------------------------------------------------------------------------- figures
def fig5_axis(results: dict[str, list[dict]]) -> tuple[str, str]:
    """Fig. 5's x axis: training episodes, as the paper's, when every run's curve counts them
    (runs made before the count have env steps only), else env steps."""
    curves = [r["curve"] for rs in results.values() for r in rs if "curve" in r]
    counted = curves and all(
        "episodes" in c and np.isfinite(np.asarray(c["episodes"], dtype=float)).all()
        for c in curves
    )
    return ("episodes", "training episodes") if counted else ("timesteps", "env steps")


def write_fig5(out: Path, results: dict[str, list[dict]]) -> list[Path]:
    """Fig. 5a (val SR, mean ± sd per method) and 5b (Ours per manipulation) against training
    episodes, the paper's axis (``fig5a.png``, ``fig5b.png``), and against env steps
    (``fig5a_steps.png``, ``fig5b_steps.png``); env steps only where a run does not count
    episodes (:func:`fig5_axis`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first, _ = fig5_axis(results)
    axes = [(first, "")] + ([("timesteps", "_steps")] if first == "episodes" else [])

    def band(ax, rs, key, label, axis):
        curves = [r["curve"] for r in rs if key in r.get("curve", {})]
        if not curves:
            return
        n = min(len(c["timesteps"]) for c in curves)
        # Seeds end their evaluations at the same steps, not after the same episodes: the
        # band is drawn at the seeds' mean episode count.
        x = np.mean([np.asarray(c[axis][:n], dtype=float) for c in curves], axis=0)
        y = np.array([c[key][:n] for c in curves]) * 100
        ax.plot(x, y.mean(0), label=label)
        if len(y) > 1:
            ax.fill_between(
                x, y.mean(0) - y.std(0, ddof=1), y.mean(0) + y.std(0, ddof=1), alpha=0.2
            )

    paths = []
    for axis, suffix in axes:
        xlabel = "training episodes" if axis == "episodes" else "env steps"
        fig, ax = plt.subplots(figsize=(6, 4))
        for m, rs in results.items():
            band(ax, rs, "success_rate", m, axis)
        ax.set(xlabel=xlabel, ylabel="val SR (%)", title="Fig. 5a: val success rate")
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"fig5a{suffix}.png")
        save_figure(fig, paths[-1], dpi=120)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6, 4))
        for man in MANIPULATIONS:
            band(ax, results.get("Ours(ALL)", []), f"sr_{man.lower()}", man, axis)
        ax.set(xlabel=xlabel, ylabel="val SR (%)", title="Fig. 5b: Ours(ALL) per manipulation")
        if ax.lines:  # no Ours(ALL) run among the results: an empty figure, no legend
            ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"fig5b{suffix}.png")
        save_figure(fig, paths[-1], dpi=120)
        plt.close(fig)
    return paths


def write_outcomes(out: Path, results: dict[str, list[dict]]) -> Path | None:
    """``outcomes.png``: how each model's test episodes end, per manipulation (success, Done
    elsewhere, the step limit; :func:`affnav_sb3.failures.plot_outcomes`), pooled over seeds.

    :return: the figure, or None when no run recorded how its episodes ended (runs made before
        the env reported it).
    """
    from affnav_sb3.failures import plot_outcomes

    by_model = {
        m: [
            rec
            for r in rs
            for rec in r.get("test_sampled", [])
            if all(k in rec for k in END_FIELDS)
        ]
        for m, rs in results.items()
    }
    by_model = {m: recs for m, recs in by_model.items() if recs}
    return plot_outcomes(by_model, out / "outcomes.png") if by_model else None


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
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- run files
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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()

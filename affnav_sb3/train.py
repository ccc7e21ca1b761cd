"""``python -m affnav_sb3.train --algo a2c``: train an affordance-navigation agent with SB3.

Flags follow rl_zoo3's names. The run folder follows its layout
(``logs/<algo>/<env>_<n>/``) and holds the merged config, TensorBoard events, checkpoints,
``best_model.zip`` (best val success, paper §4.1) and ``evaluations.npz``.
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
import os
import re
import sys
import time
from pathlib import Path

import yaml

from affnav_sb3.callbacks import save_atomic as _save_atomic
from affnav_sb3.dataset.store import DatasetError, write_atomic
from affnav_sb3.models import ALGOS, UsageError, algo_class, load_model

log = logging.getLogger(__name__)

__all__ = ["ALGOS", "UsageError", "build_parser", "load_model", "main", "train"]

POLICIES = {
    "a2c": "MultiInputPolicy",
    "ppo": "MultiInputPolicy",
    "recurrent_ppo": "MultiInputLstmPolicy",
}
#: ``--extractor`` -> the paper's ablation (Table 3) of the OMG extractor, or a baseline of
#: Table 1 (OBJNAVIGATION, INTEXP) with its own extractor class.
EXTRACTORS = {
    "omg": "all",
    "rgb": "rgb",
    "graph": "graph",
    "affor": "affor",
    "objnav": "objnav",
    "intexp": "intexp",
}
ENV_ID = "AffNav/AffordanceNav-v0"
#: The shipped default hyperparameters (package data, so that a wheel install has them).
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
#: Checkpoints of the two frozen networks that ``auto`` trains once per dataset.
FROZEN_FILES = {
    "classifier": "manipulation_classifier.pt",
    "encoder": "visual_encoder.pt",
    "landscape": "landscape.pt",
    "detector": "detector.pt",
}
#: Extractor kwargs that are recorded in config.yml by hash or spec, not inlined.
BULKY_KWARGS = (
    "graph",
    "classifier_path",
    "encoder_path",
    "landscape_path",
    "prior",
    "word_vectors",
)


def parse_params(items: list[str]) -> dict:
    out = {}
    for item in items:
        if ":" not in item:
            raise UsageError(
                f"malformed -params entry {item!r}; use key:value, e.g. learning_rate:3e-4"
            )
        key, value = item.split(":", 1)
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def load_hyperparams(algo: str, env_id: str, conf: Path | None) -> dict:
    path = conf or CONFIG_DIR / f"{'ppo' if algo == 'recurrent_ppo' else algo}.yml"
    try:
        table = (
            yaml.safe_load(Path(path).read_text())
            if str(path).endswith((".yml", ".yaml"))
            else None
        )
    except (OSError, yaml.YAMLError) as e:
        raise UsageError(f"cannot read hyperparameters from {path}: {e}".splitlines()[0]) from None
    if table is None:
        raise UsageError(f"{path}: expected a YAML file keyed by env id")
    if not isinstance(table, dict):
        raise UsageError(
            f"{path}: expected a YAML mapping keyed by env id, got {type(table).__name__}"
        )
    if env_id not in table:
        raise UsageError(f"{path} has no entry for {env_id}; it has {', '.join(map(str, table))}")
    if not isinstance(table[env_id], dict):
        raise UsageError(f"{path}: the entry of {env_id} must be a mapping of hyperparameters")
    return dict(table[env_id])


def check_hyperparams(algo: str, hp: dict) -> None:
    """Refuse unknown keys and non-numbers where the algorithm takes a number, in one line,
    before any env or model is built (SB3 would fail deep inside, or silently)."""
    import inspect

    params = inspect.signature(algo_class(algo).__init__).parameters
    valid = sorted(set(params) - {"self", "policy", "env", "_init_setup_model"})
    bad = sorted(set(hp) - set(valid) - {"policy_kwargs"})
    if bad:
        raise UsageError(f"unknown hyperparameters {bad} for {algo}; valid: {', '.join(valid)}")
    for key, value in hp.items():
        default = params[key].default if key in params else None
        number = isinstance(default, (int, float)) and not isinstance(default, bool)
        if number and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise UsageError(f"hyperparameter {key}: {value!r} is not a number")


def next_run_dir(log_folder: Path, algo: str, env_id: str, resume: bool) -> Path:
    base = log_folder / algo
    stem = env_id.replace("/", "-")
    runs = sorted(
        (int(m.group(1)), p)
        for p in base.glob(f"{stem}_*")
        if (m := re.fullmatch(rf"{re.escape(stem)}_(\d+)", p.name))
    )
    if resume:
        if not runs:
            raise UsageError(f"--resume: no run of {algo} on {env_id} under {base}")
        return runs[-1][1]
    return base / f"{stem}_{(runs[-1][0] if runs else 0) + 1}"


def latest_checkpoint(run: Path) -> Path | None:
    ckpts = sorted(
        run.glob("checkpoints/model_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1])
    )
    return ckpts[-1] if ckpts else None


def resolve_frozen(which: str, choice: str, dataset: Path, progress: bool = True) -> str | None:
    """A frozen network's checkpoint for ``--classifier`` / ``--encoder``.

    ``auto`` -> the dataset's checkpoint, trained once (under a lock, so that parallel runs
    train it once); ``none`` -> None (an untrained network, the explicit ablation); else a path.

    :param which: ``"classifier"`` (the manipulation classifier), ``"encoder"`` (the generic
        visual encoder) or ``"landscape"`` (INTEXP's interaction landscape).
    """
    if choice == "none":
        return None
    if choice != "auto":
        if not Path(choice).is_file():
            raise UsageError(f"--{which} {choice}: no such file (or use auto, none)")
        return str(Path(choice).resolve())
    path = Path(dataset) / FROZEN_FILES[which]
    if not path.is_file():
        import fcntl

        from affnav_sb3.perception import train_encoder, train_manipulation

        with open(path.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not path.is_file():
                log.info("training the %s once for %s -> %s", which, dataset, path)
                if which == "landscape":
                    from affnav_sb3.perception import train_landscape

                    flags = [] if progress else ["--quiet"]
                    train_landscape.main(["--dataset", str(dataset), "--out", str(path), *flags])
                else:
                    cli = train_manipulation if which == "classifier" else train_encoder
                    flags = [] if progress else ["--no-progress"]
                    cli.main(["--dataset", str(dataset), "--out", str(path), *flags])
    return str(path.resolve())


def detector_setup(choice: str, dataset: Path, progress: bool = True) -> dict:
    """The env kwargs of ``--detector``, with a learned detector's rows stored first.

    ``auto`` trains ``DATASET/detector.pt`` once (from the generic encoder's backbone, which is
    trained first if needed) and stores its rows; a checkpoint path only gets its rows stored.
    """
    from affnav_sb3.dataset.learned_detections import detections_dir
    from affnav_sb3.envs.affordance_nav import detector_kwargs

    kwargs = detector_kwargs(choice, dataset)
    if kwargs["detector"] != "learned":
        return kwargs
    path = Path(kwargs["detector_checkpoint"])
    if path.is_file() and (detections_dir(dataset, path) / "meta.json").is_file():
        return kwargs
    import fcntl

    from affnav_sb3.perception import train_detector

    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # parallel runs train and store it once
        if not path.is_file() or not (detections_dir(dataset, path) / "meta.json").is_file():
            argv = ["--dataset", str(dataset), "--out", str(path)]
            if not path.is_file():
                log.info("training the tool detector once for %s -> %s", dataset, path)
                argv += ["--backbone", resolve_frozen("encoder", "auto", dataset, progress)]
            train_detector.main(argv + ([] if progress else ["--no-progress"]))
    return kwargs


def with_word_vectors(graph, path: Path):
    """The graph with its node word vectors recomputed from a GloVe text file."""
    from affnav_sb3.perception.embeddings import load_word_vectors

    if not Path(path).is_file():
        raise UsageError(f"--word-vectors {path}: no such file")
    wv = load_word_vectors(path)
    data = graph.to_dict()
    data["node_vectors"] = [wv.phrase(n).tolist() for n in graph.node_names]
    return type(graph).from_dict(data)


def extractor_setup(
    dataset: Path,
    extractor: str = "omg",
    classifier: str = "auto",
    encoder: str = "auto",
    rgb_branch: str = "encoder",
    word_vectors: Path | None = None,
    progress: bool = True,
    landscape: str = "auto",
) -> tuple[dict, dict]:
    """The policy kwargs of ``--extractor`` on a dataset, and their record for ``config.yml``.

    Both entry points (this command and rl_zoo3 through :mod:`affnav_sb3.zoo`) build their
    model here, so they train the same thing.
    """
    from affnav_sb3.extractors.omg import RGB_BRANCHES, omg_policy_kwargs
    from affnav_sb3.graph import OMGraph

    if extractor not in EXTRACTORS:
        raise UsageError(f"unknown --extractor {extractor!r}; valid: {', '.join(EXTRACTORS)}")
    if rgb_branch not in RGB_BRANCHES:
        raise UsageError(f"unknown --rgb-branch {rgb_branch!r}; valid: {', '.join(RGB_BRANCHES)}")
    graph = OMGraph.load(Path(dataset) / "graph.json")
    if word_vectors is not None:
        graph = with_word_vectors(graph, word_vectors)
    ablation = EXTRACTORS[extractor]
    if ablation in ("objnav", "intexp") and rgb_branch != "encoder":
        raise UsageError(f"--extractor {extractor} reads the generic encoder; drop --rgb-branch")
    # Only the networks that a branch reads are trained and recorded.
    needs_classifier = ablation not in ("rgb", "objnav", "intexp") or rgb_branch == "classifier"
    clf = resolve_frozen("classifier", classifier, dataset, progress) if needs_classifier else None
    enc = resolve_frozen("encoder", encoder, dataset, progress) if rgb_branch == "encoder" else None
    extra: dict = {}
    if ablation == "objnav":
        kwargs, extra = _objnav_kwargs(dataset, graph, enc, word_vectors)
    elif ablation == "intexp":
        from affnav_sb3.extractors.intexp import intexp_policy_kwargs

        land = resolve_frozen("landscape", landscape, dataset, progress)
        kwargs = intexp_policy_kwargs(graph, encoder_path=enc, landscape_path=land)
    else:
        kwargs = omg_policy_kwargs(
            graph, classifier_path=clf, ablation=ablation, encoder_path=enc, rgb_branch=rgb_branch
        )
    ek = kwargs["features_extractor_kwargs"]
    record = {
        "class": kwargs["features_extractor_class"].__name__,
        "kwargs": {
            **{k: v for k, v in ek.items() if k not in BULKY_KWARGS},
            **extra,
            "graph_sha256": graph.sha256,
            "word_vectors": str(word_vectors) if word_vectors else "shipped MiniLM table",
            "classifier": _frozen_record(classifier, ek.get("classifier_path"), needs_classifier),
            "encoder": _frozen_record(encoder, ek.get("encoder_path"), rgb_branch == "encoder"),
        },
    }
    if ablation == "intexp":
        record["kwargs"]["landscape"] = _frozen_record(landscape, ek["landscape_path"], True)
    return kwargs, record


def _objnav_kwargs(dataset: Path, graph, encoder: str | None, word_vectors: Path | None):
    """OBJNAVIGATION's kwargs: its nodes are the encoder's object types, its adjacency the
    co-visibility prior of the training scenes (the frame caches are rendered first)."""
    import hashlib

    from affnav_sb3.dataset.object_prior import MIN_SHARE, MIN_VIEWS, object_prior
    from affnav_sb3.extractors.objnav import objnav_policy_kwargs
    from affnav_sb3.perception.embeddings import load_word_vectors
    from affnav_sb3.perception.train_manipulation import object_type_names

    _render_train_frames(dataset)
    if encoder is None:
        types = object_type_names(dataset)
    else:
        from affnav_sb3.perception.manipulation import load_checkpoint

        types = list(load_checkpoint(encoder)["manipulations"])
    prior = object_prior(dataset, types)
    vectors = None if word_vectors is None else load_word_vectors(word_vectors).phrases(types)
    kwargs = objnav_policy_kwargs(graph, encoder, prior, object_types=types, word_vectors=vectors)
    record = {
        "prior_sha256": hashlib.sha256(prior.tobytes()).hexdigest(),
        "prior_rule": f"co-visible in >= {MIN_VIEWS} views and >= {MIN_SHARE:.0%} of the views "
        "of the rarer type, over the training scenes",
        "object_types": len(types),
    }
    return kwargs, record


def _render_train_frames(dataset: Path) -> None:
    from affnav_sb3.dataset.detections import detector_for_scene
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.frames import CacheBackend

    data = Dataset.load(dataset)
    cache = CacheBackend(Path(dataset), 64, lambda rec: detector_for_scene(rec, data.tools))
    for rec in data.scenes.values():
        if rec["split"] == "train":
            cache._load(rec)


def _frozen_record(choice: str, spec: dict | None, used: bool) -> dict | str:
    if not used:
        return "not used"
    if spec is None:
        return {"choice": "none (untrained, seeded)"}
    return {"choice": choice, "path": spec["path"], "sha256": spec["sha256"]}


def _detector_record(kwargs: dict) -> dict:
    """What config.yml records of the detector: its kind and a learned one's SHA-256."""
    if kwargs["detector"] != "learned":
        return dict(kwargs)
    from affnav_sb3.dataset.learned_detections import checkpoint_sha

    return {**kwargs, "sha256": checkpoint_sha(kwargs["detector_checkpoint"])}


def _check_resumed_detector(run: Path, choice: str, dataset: Path) -> None:
    """Refuse to resume a run with other detections than it was started with (runs from
    before the option read the ground truth)."""
    from affnav_sb3.envs.affordance_nav import detector_kwargs

    started = yaml.safe_load((run / "config.yml").read_text()).get("detector", {"detector": "gt"})
    started = {k: v for k, v in started.items() if k != "sha256"}
    if detector_kwargs(choice, dataset) != started:
        was = started.get("detector_checkpoint", started["detector"])
        raise UsageError(f"--resume: {run} was started with --detector {was}; pass that")


def _git_commit() -> str | None:
    import subprocess

    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _positive(flag: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise UsageError(f"{flag} {value}: must be >= 1")


def _calls(freq: int, n_envs: int) -> int:
    """Env steps between events -> callback calls; rl_zoo3's convention: a frequency of -1 (or
    any value <= 0) disables the event (0 calls)."""
    return max(freq // n_envs, 1) if freq > 0 else 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument("--algo", default="a2c", help=f"one of {', '.join(ALGOS)}")
    ap.add_argument("--env", default=ENV_ID, help="registered env id")
    ap.add_argument("--env-kwargs", nargs="*", default=[], help="key:value env arguments")
    ap.add_argument(
        "--eval-env-kwargs",
        nargs="*",
        help="key:value arguments of the val env (default: those of --env-kwargs)",
    )
    ap.add_argument("--extractor", default="omg", help=f"one of {', '.join(EXTRACTORS)}")
    ap.add_argument(
        "--rgb-branch",
        default="encoder",
        help="the RGB branch's input: encoder (the generic frozen encoder, the paper's "
        "BASELINE), classifier (the manipulation classifier's map) or cnn (trainable)",
    )
    ap.add_argument("-n", "--n-timesteps", type=int, help="env steps (default: the config's)")
    ap.add_argument(
        "--seed", type=int, default=0, help="rl_zoo3 draws a random seed; we default to 0"
    )
    ap.add_argument("-f", "--log-folder", type=Path, default=Path("logs"))
    ap.add_argument(
        "-tb", "--tensorboard-log", type=Path, help="TensorBoard folder (default: the run folder)"
    )
    ap.add_argument(
        "--eval-freq", type=int, default=100_000, help="env steps between val evals; -1: none"
    )
    ap.add_argument(
        "--eval-episodes",
        type=int,
        default=200,
        help="val episodes per eval: a fixed subset stratified by manipulation and scene",
    )
    ap.add_argument(
        "--deterministic-eval",
        action="store_true",
        help="greedy actions in evaluation (default: sampled, as SAVN's A3C)",
    )
    ap.add_argument(
        "--save-freq", type=int, default=50_000, help="env steps between checkpoints; -1: none"
    )
    ap.add_argument(
        "--log-interval", type=int, default=-1, help="updates between logs (-1: the algorithm's)"
    )
    ap.add_argument("--n-envs", type=int, help="parallel envs (default: the config's)")
    ap.add_argument(
        "--vec-env",
        default="dummy",
        choices=("dummy", "subproc"),
        help="dummy measured faster on 2 cores",
    )
    ap.add_argument("--num-threads", type=int, default=2, help="torch threads")
    ap.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N, mps or auto")
    ap.add_argument("-params", "--hyperparams", nargs="*", default=[], help="key:value overrides")
    ap.add_argument("-conf", "--conf-file", type=Path, help="YAML hyperparameter file")
    ap.add_argument("--dataset", type=Path, help="dataset folder (default: the small one)")
    ap.add_argument("--resume", action="store_true", help="continue the latest run")
    ap.add_argument(
        "--classifier",
        default="auto",
        help="manipulation classifier checkpoint; 'auto' uses (and on first use trains) "
        "DATASET/manipulation_classifier.pt; 'none' an untrained one (an ablation)",
    )
    ap.add_argument(
        "--encoder",
        default="auto",
        help="generic visual encoder checkpoint; 'auto' uses (and on first use trains) "
        "DATASET/visual_encoder.pt; 'none' an untrained one (an ablation)",
    )
    ap.add_argument(
        "--landscape",
        default="auto",
        help="INTEXP's interaction-landscape checkpoint (--extractor intexp); 'auto' uses (and "
        "on first use trains) DATASET/landscape.pt; 'none' an untrained one",
    )
    ap.add_argument(
        "--detector",
        default="auto",
        help="the env's tool detections: 'auto' the learned detector DATASET/detector.pt "
        "(trained once, on first use), 'gt' the instance segmentation's, 'noisy' those with "
        "the measured error rates, or a detector checkpoint",
    )
    ap.add_argument(
        "--features",
        default="table",
        choices=("table", "live"),
        help="frozen outputs from the offline feature table (built once) or computed live",
    )
    ap.add_argument(
        "--word-vectors",
        type=Path,
        help="a GloVe text file to use instead of the shipped MiniLM word vectors",
    )
    ap.add_argument(
        "-P", "--progress", action="store_true", help="show the progress bar (default: on a tty)"
    )
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return ap


def _check_device(device: str) -> None:
    import torch as th

    try:
        dev = th.device("cpu" if device == "auto" else device)
    except RuntimeError:
        raise UsageError(
            f"unknown --device {device!r}; valid: cpu, cuda, cuda:N, mps, auto"
        ) from None
    if dev.type == "cuda" and not th.cuda.is_available():
        raise UsageError(f"--device {device}: CUDA is not available here; use cpu")


def validate(args: argparse.Namespace) -> None:
    """Every check that needs no dataset, before any expensive work."""
    if args.algo not in ALGOS:
        raise UsageError(f"unknown --algo {args.algo!r}; valid: {', '.join(ALGOS)}")
    if args.extractor not in EXTRACTORS:
        raise UsageError(f"unknown --extractor {args.extractor!r}; valid: {', '.join(EXTRACTORS)}")
    if args.env != ENV_ID and not args.env.startswith("AffNav/"):
        raise UsageError(
            f"unknown --env {args.env!r}; affnav_sb3 registers "
            f"{', '.join(__import__('affnav_sb3').ENV_IDS)}"
        )
    for flag, value in (
        ("-n", args.n_timesteps),
        ("--n-envs", args.n_envs),
        ("--num-threads", args.num_threads),
        ("--eval-episodes", args.eval_episodes),
    ):
        _positive(flag, value)
    _check_device(args.device)
    for flag in ("classifier", "encoder", "landscape"):  # before any network is trained
        choice = getattr(args, flag)
        if choice not in ("auto", "none") and not Path(choice).is_file():
            raise UsageError(f"--{flag} {choice}: no such file (or use auto, none)")
    if args.detector not in ("auto", "gt", "noisy") and not Path(args.detector).is_file():
        raise UsageError(f"--detector {args.detector}: no such file (or use auto, gt, noisy)")
    for kind, items in (
        ("--env-kwargs", args.env_kwargs),
        ("--eval-env-kwargs", args.eval_env_kwargs),
    ):
        if any(i.split(":")[0] in ("detector", "detector_checkpoint") for i in items or []):
            raise UsageError(f"{kind}: set the detector with --detector")
    from affnav_sb3.extractors.omg import RGB_BRANCHES

    if args.rgb_branch not in RGB_BRANCHES:
        valid = ", ".join(RGB_BRANCHES)
        raise UsageError(f"unknown --rgb-branch {args.rgb_branch!r}; valid: {valid}")
    if args.dataset is not None and not (args.dataset / "manifest.json").is_file():
        raise UsageError(
            f"no dataset at {args.dataset}; build one with: python -m "
            f"affnav_sb3.collect --preset small --out {args.dataset}"
        )
    try:
        args.log_folder.mkdir(parents=True, exist_ok=True)
        probe = args.log_folder / f".write_test_{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"-f {args.log_folder}: not a writable folder ({e.strerror})") from None


def _show_progress(args: argparse.Namespace) -> bool:
    if args.no_progress:
        return False
    return args.progress or sys.stderr.isatty()


def train(args: argparse.Namespace) -> dict:
    validate(args)
    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import affnav_sb3
    from affnav_sb3.callbacks import AffNavEvalCallback, AtomicCheckpointCallback, ProgressBar
    from affnav_sb3.collect import default_dataset
    from affnav_sb3.models import check_dataset, dataset_identity, stamp
    from affnav_sb3.policy_kwargs import parse_policy_kwargs
    from affnav_sb3.rollout import EVAL_ENVS

    th.set_num_threads(args.num_threads)
    hp = load_hyperparams(args.algo, args.env, args.conf_file)
    hp.update(parse_params(args.hyperparams))
    n_envs = args.n_envs or int(hp.pop("n_envs", 12))
    hp.pop("n_envs", None)
    n_timesteps = args.n_timesteps or int(float(hp.pop("n_timesteps", 2e5)))
    hp.pop("n_timesteps", None)
    policy = hp.pop("policy", POLICIES[args.algo])
    if args.algo == "recurrent_ppo":
        policy = POLICIES["recurrent_ppo"]
    extra = hp.pop("policy_kwargs", "{}")
    # rl_zoo3 eval()s this string; parsed instead, so that a shared YAML file is not code.
    extra = parse_policy_kwargs(extra) if isinstance(extra, str) else dict(extra)
    check_hyperparams(args.algo, hp)
    env_kwargs = parse_params(args.env_kwargs)
    eval_kwargs = env_kwargs if args.eval_env_kwargs is None else parse_params(args.eval_env_kwargs)
    progress = _show_progress(args)
    dataset = Path(args.dataset or default_dataset())
    run = next_run_dir(args.log_folder, args.algo, args.env, args.resume)
    ckpt = latest_checkpoint(run) if args.resume else None
    if args.resume and ckpt is None:
        raise UsageError(f"--resume: {run} has no checkpoint to continue from")
    if ckpt is not None:
        _check_resumed_detector(run, args.detector, dataset)
    detector = detector_setup(args.detector, dataset, progress)
    env_kwargs = {"dataset": str(dataset), **env_kwargs, **detector}
    eval_kwargs = {"dataset": str(dataset), **eval_kwargs, **detector}
    kwargs, extractor_record = extractor_setup(
        dataset,
        args.extractor,
        args.classifier,
        args.encoder,
        args.rgb_branch,
        args.word_vectors,
        progress,
        args.landscape,
    )
    policy_kwargs = {**kwargs, **extra}
    run.mkdir(parents=True, exist_ok=True)
    config = {
        "algo": args.algo,
        "env": args.env,
        "extractor": args.extractor,
        "extractor_config": extractor_record,
        "features": args.features,
        "detector": _detector_record(detector),
        "n_envs": n_envs,
        "n_timesteps": n_timesteps,
        "seed": args.seed,
        "env_kwargs": env_kwargs,
        "eval_env_kwargs": eval_kwargs,
        "eval_episodes": args.eval_episodes,
        "deterministic_eval": args.deterministic_eval,
        "hyperparams": hp,
        **dataset_identity(dataset),
        "package_version": affnav_sb3.__version__,
        "git_commit": _git_commit(),
    }
    if ckpt is None:  # a resumed run keeps the config it was started with
        write_atomic(run / "config.yml", yaml.safe_dump(config, sort_keys=True))
    vec_cls = SubprocVecEnv if args.vec_env == "subproc" else DummyVecEnv
    env = make_vec_env(
        args.env,
        n_envs=n_envs,
        seed=args.seed,
        vec_env_cls=vec_cls,
        env_kwargs={**env_kwargs, "split": "train"},
    )
    tb = str(args.tensorboard_log or run / "tb")
    algo_cls = algo_class(args.algo)
    if ckpt is not None:
        model = algo_cls.load(ckpt, env=env, device=args.device, tensorboard_log=tb)
        check_dataset(model, dataset, env.observation_space)
        log.info("resuming %s from %s at step %d", run, ckpt.name, model.num_timesteps)
    else:
        model = algo_cls(
            policy,
            env,
            seed=args.seed,
            device=args.device,
            tensorboard_log=tb,
            policy_kwargs=policy_kwargs,
            verbose=0,
            **hp,
        )
        stamp(model, dataset, algo=args.algo, extractor=args.extractor, detector=detector)
    if args.features == "table":
        from affnav_sb3.features import attach

        size = env.observation_space["rgb"].shape[-1]
        attach(model.policy.features_extractor, dataset, size, progress, build=("train", "val"))
    eval_envs = [
        gym.make(args.env, **{**eval_kwargs, "split": "val"})
        for _ in range(min(EVAL_ENVS, max(args.eval_episodes, 1)))
    ]
    callbacks = []
    evaluator = AffNavEvalCallback(
        eval_envs,
        run,
        n_episodes=args.eval_episodes,
        eval_freq=_calls(args.eval_freq, n_envs),
        deterministic=args.deterministic_eval,
        seed=args.seed,
        resume_step=model.num_timesteps if ckpt is not None else None,
    )
    callbacks.append(evaluator)
    saver = AtomicCheckpointCallback(
        run / "checkpoints",
        _calls(args.save_freq, n_envs),
    )
    callbacks.append(saver)
    if progress:
        callbacks.append(ProgressBar(n_timesteps))
    t0 = time.time()
    remaining = max(n_timesteps - model.num_timesteps, 0)
    learn_kwargs = {} if args.log_interval <= 0 else {"log_interval": args.log_interval}
    model.learn(
        remaining,
        callback=callbacks,
        reset_num_timesteps=ckpt is None,
        tb_log_name="run",
        **learn_kwargs,
    )
    if saver.save_freq:
        saver.save(model)
    last_eval = evaluator.history[-1][0] if evaluator.history else None
    if evaluator.eval_freq and last_eval != model.num_timesteps:
        evaluator.evaluate(model)  # the final model is a candidate too
    _save_atomic(model, run / "final_model.zip")
    result = {
        "run": str(run),
        "best_step": evaluator.best_step,
        "best_val_sr": evaluator.best_sr,
        "best_val_spl": evaluator.best_spl,
        "wall_s": time.time() - t0,
        "timesteps": model.num_timesteps,
    }
    write_atomic(run / "result.json", json.dumps(result, indent=1))
    print(
        f"best val SR {evaluator.best_sr:.3f}, SPL {evaluator.best_spl:.3f} at step "
        f"{evaluator.best_step}"
    )
    print(f"best model: {run / 'best_model.zip'}")
    print(
        f"evaluate on test: python -m affnav_sb3.evaluate --agent {run / 'best_model.zip'} "
        f"--split test --dataset {dataset} --out {run / 'test'}"
    )
    env.close()
    for e in eval_envs:
        e.close()
    return result


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = build_parser().parse_args(argv)
    try:
        train(args)
    except (UsageError, ValueError, FileNotFoundError, DatasetError) as e:
        sys.exit(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()

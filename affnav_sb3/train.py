"""``python -m affnav_sb3.train --algo a2c``: train an affordance-navigation agent with SB3.

Flags follow rl_zoo3's names. The run folder follows its layout
(``logs/<algo>/<env>_<n>/``) and holds the merged config, TensorBoard events, checkpoints,
``best_model.zip`` (best val success, paper §4.1) and ``evaluations.npz``.

This module is the command line and the SB3 loop (envs, model, callbacks, learn). The flags and
the YAML file become one :class:`~affnav_sb3.spec.RunSpec`; :func:`affnav_sb3.resolve.resolve`
trains and hashes what it names; :mod:`affnav_sb3.run_folder` claims the folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from stable_baselines3.common.vec_env import VecEnv

from affnav_sb3 import run_folder
from affnav_sb3.callbacks import AffNavEvalCallback, AtomicCheckpointCallback, ProgressBar
from affnav_sb3.callbacks import save_atomic as _save_atomic
from affnav_sb3.dataset.learned_detections import checkpoint_sha
from affnav_sb3.dataset.store import DatasetError, write_atomic
from affnav_sb3.envs import vector
from affnav_sb3.features import TABLE_DTYPES, attach
from affnav_sb3.models import (
    ALGOS,
    UsageError,
    algo_class,
    check_dataset,
    dataset_identity,
    load_model,
    stamp,
)
from affnav_sb3.policies import AffNavPolicy, resolve_dtype
from affnav_sb3.policy_kwargs import parse_policy_kwargs
from affnav_sb3.resolve import Resolved, dataset_of, git_commit, preflight, resolve
from affnav_sb3.rollout import EVAL_ENVS
from affnav_sb3.run_folder import latest_checkpoint
from affnav_sb3.spec import (
    CONFIG_DIR,
    DTYPES,
    ENV_ID,
    EXTRACTORS,
    FEATURES,
    RESUMABLE,
    VEC_ENVS,
    RunSpec,
    load_hyperparams,
    make_spec,
    parse_params,
    spec_differences,
    stored_spec,
)

log = logging.getLogger(__name__)


__all__ = [
    "ALGOS",
    "CONFIG_DIR",
    "ENV_ID",
    "EXTRACTORS",
    "UsageError",
    "build_parser",
    "latest_checkpoint",
    "load_hyperparams",
    "load_model",
    "main",
    "run",
    "spec_from_args",
    "train",
]


# ---------------------------------------------------------------------------- command line
def _add_run_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--algo", default="a2c", help=f"one of {', '.join(ALGOS)}")
    ap.add_argument("--env", default=ENV_ID, help="registered env id")
    ap.add_argument("--env-kwargs", nargs="*", default=[], help="key:value env arguments")
    ap.add_argument(
        "--eval-env-kwargs",
        nargs="*",
        help="key:value arguments of the val env (default: those of --env-kwargs)",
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
        "--save-freq", type=int, default=50_000, help="env steps between checkpoints; -1: none"
    )
    ap.add_argument(
        "--keep-checkpoints",
        type=int,
        default=0,
        help="keep the newest N checkpoints, deleting older ones (0: all); --resume needs one",
    )
    ap.add_argument(
        "--log-interval", type=int, default=-1, help="updates between logs (-1: the algorithm's)"
    )
    ap.add_argument("--n-envs", type=int, help="parallel envs (default: the config's)")
    ap.add_argument(
        "--vec-env",
        default="auto",
        help=f"one of {', '.join(VEC_ENVS)}; auto: the batched vector env on the cache backend "
        "(the same episodes as dummy, faster), else dummy (faster than subproc on 2 cores)",
    )
    ap.add_argument(
        "--backend", help="cache (the dataset's frames) or live (rendered); default: the env id's"
    )
    ap.add_argument("--num-threads", type=int, default=2, help="torch threads")
    ap.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N, mps or auto")
    ap.add_argument(
        "--dtype",
        default="auto",
        help=f"one of {', '.join(DTYPES)}: the features extractor's precision in the update "
        "(auto: fp32; bf16 measured no faster on this model, benchmarks/README.md)",
    )
    ap.add_argument("-params", "--hyperparams", nargs="*", default=[], help="key:value overrides")
    ap.add_argument("-conf", "--conf-file", type=Path, help="YAML hyperparameter file")
    ap.add_argument("--dataset", type=Path, help="dataset folder (default: the small one)")
    ap.add_argument("--resume", action="store_true", help="continue the latest run")
    ap.add_argument(
        "-P", "--progress", action="store_true", help="show the progress bar (default: on a tty)"
    )
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _add_network_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--extractor", default="omg", help=f"one of {', '.join(EXTRACTORS)}")
    ap.add_argument(
        "--rgb-branch",
        default="encoder",
        help="the RGB branch's input: encoder (the generic frozen encoder, the paper's "
        "BASELINE), classifier (the manipulation classifier's map) or cnn (trainable)",
    )
    for name, file, what in (
        ("classifier", "manipulation_classifier.pt", "manipulation classifier checkpoint"),
        ("encoder", "visual_encoder.pt", "generic visual encoder checkpoint"),
        ("landscape", "landscape.pt", "INTEXP's interaction-landscape checkpoint"),
    ):
        ap.add_argument(
            f"--{name}",
            default="auto",
            help=f"{what}; 'auto' uses (and on first use trains) DATASET/{file}; 'none' an "
            "untrained one (an ablation)",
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
        help=f"one of {', '.join(FEATURES)}: frozen outputs from the offline feature table "
        "(built once; table-fp16: float16 rows, half the disk) or computed live",
    )
    ap.add_argument(
        "--word-vectors",
        type=Path,
        help="a GloVe text file to use instead of the shipped MiniLM word vectors",
    )
    # The fidelity options: choices the paper leaves open, each defaulting to the paper's.
    ap.add_argument(
        "--adjacency",
        default="binary",
        help="the GCN's B: binary (the paper's Eq. 1) or cooccurrence (§3.1's normalised "
        "co-occurrence weights on the manipulation--tool edges)",
    )
    ap.add_argument(
        "--branch-norm",
        action="store_true",
        help="LayerNorm each branch before the fusion (an ablation; the paper has none)",
    )
    ap.add_argument(
        "--probabilities",
        default="raw",
        help="the manipulation nodes' P: raw (the paper's) or calibrated (Platt scaling of the "
        "classifier on val frames)",
    )


def _add_eval_flags(ap: argparse.ArgumentParser) -> None:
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
        "--stop-when-flat",
        type=float,
        default=0.0,
        metavar="POINTS",
        help="stop once the val SR curve is flat: over at least 20 evaluations, the mean of "
        "the last quarter is less than POINTS above the quarter's before; 0: train all -n steps",
    )


def build_parser() -> argparse.ArgumentParser:
    """The command line (rl_zoo3's flag names)."""
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    _add_run_flags(ap)
    _add_network_flags(ap)
    _add_eval_flags(ap)
    return ap


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The run spec of parsed flags: the YAML file, then ``-params``, then the flags."""
    optional = {"backend": args.backend} if args.backend is not None else {}
    return make_spec(
        algo=args.algo,
        env=args.env,
        conf_file=args.conf_file,
        params=parse_params(args.hyperparams),
        n_envs=args.n_envs,
        n_timesteps=args.n_timesteps,
        extractor=args.extractor,
        rgb_branch=args.rgb_branch,
        classifier=args.classifier,
        encoder=args.encoder,
        landscape=args.landscape,
        detector=args.detector,
        word_vectors=None if args.word_vectors is None else str(args.word_vectors),
        features=args.features,
        dataset=None if args.dataset is None else str(args.dataset),
        seed=args.seed,
        env_kwargs=parse_params(args.env_kwargs),
        eval_env_kwargs=None
        if args.eval_env_kwargs is None
        else parse_params(args.eval_env_kwargs),
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        deterministic_eval=args.deterministic_eval,
        save_freq=args.save_freq,
        keep_checkpoints=args.keep_checkpoints,
        log_interval=args.log_interval,
        vec_env=args.vec_env,
        num_threads=args.num_threads,
        device=args.device,
        dtype=args.dtype,
        adjacency=args.adjacency,
        branch_norm=args.branch_norm,
        probabilities=args.probabilities,
        stop_when_flat=args.stop_when_flat,
        **optional,
    )


def _show_progress(args: argparse.Namespace) -> bool:
    if args.no_progress:
        return False
    return args.progress or sys.stderr.isatty()


def _check_folders(log_folder: Path, tensorboard_log: Path | None) -> None:
    if tensorboard_log is not None and Path(tensorboard_log).exists():
        if not Path(tensorboard_log).is_dir():
            raise UsageError(f"-tb {tensorboard_log}: is a file; give a folder")
    try:
        log_folder.mkdir(parents=True, exist_ok=True)
        probe = log_folder / f".write_test_{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"-f {log_folder}: not a writable folder ({e.strerror})") from None


# ------------------------------------------------------------------------- the run's parts
def _calls(freq: int, n_envs: int) -> int:
    """Env steps between events -> callback calls; rl_zoo3's convention: a frequency of -1 (or
    any value <= 0) disables the event (0 calls)."""
    return max(freq // n_envs, 1) if freq > 0 else 0


def env_kwargs_of(spec: RunSpec, resolved: Resolved) -> tuple[dict, dict]:
    """The train and val envs' kwargs (without the split)."""
    run_set = {"backend": spec.backend, **resolved.detector}
    train_kwargs = {"dataset": str(resolved.dataset), **spec.env_kwargs, **run_set}
    val = spec.env_kwargs if spec.eval_env_kwargs is None else spec.eval_env_kwargs
    return train_kwargs, {"dataset": str(resolved.dataset), **val, **run_set}


def make_train_env(spec: RunSpec, env_kwargs: dict) -> VecEnv:
    """The training VecEnv of a spec (``env_kwargs`` without the split)."""
    kwargs = {**env_kwargs, "split": "train"}
    try:
        return vector.make_train_env(spec.env, spec.n_envs, spec.seed, kwargs, spec.vec_env)
    except ValueError as e:
        raise UsageError(f"--vec-env {spec.vec_env}: {str(e).splitlines()[0]}") from None


def policy_of(spec: RunSpec, extractor_kwargs: dict) -> tuple[Any, dict]:
    """The policy (class or SB3 name) and its kwargs: the extractor's plus the spec's."""
    extra = spec.policy_kwargs
    # rl_zoo3 eval()s this string; parsed instead, so that a shared YAML file is not code.
    extra = parse_policy_kwargs(extra) if isinstance(extra, str) else dict(extra)
    kwargs = {**extractor_kwargs, **extra}
    if spec.policy == "MultiInputPolicy":  # ours: bf16 features, unread frames left out
        kwargs["bf16"] = resolve_dtype(spec.dtype) == "bf16"
        return AffNavPolicy, kwargs
    return spec.policy, kwargs


def write_config(run: Path, spec: RunSpec, resolved: Resolved, envs: tuple[dict, dict]) -> None:
    """``config.yml``: the spec (``spec``), and what it resolved to."""
    config = {
        "spec": spec.to_dict(),
        **resolved.identities(),
        "env_kwargs": envs[0],
        "eval_env_kwargs": envs[1],
        "hyperparams": spec.hyperparams,
    }
    write_atomic(run / "config.yml", yaml.safe_dump(config, sort_keys=True))


def record_resume(run: Path, spec: RunSpec, step: int) -> None:
    """Bring ``config.yml`` up to a resumed stretch that trains: the fields that ``--resume`` may
    change (:data:`RESUMABLE`: the budget, the stop rule, threads) take the stretch's values, so
    the file says how the run was trained, and the stretch is listed under ``resumed`` with
    the fields it changed (from, to) and its commit. A resume with a budget already reached
    (one that only evaluates) trains nothing and changes nothing.

    :param run: the run folder.
    :param spec: the resumed stretch's spec (already checked by :func:`check_resume`).
    :param step: the env step it resumes from.
    """
    if spec.n_timesteps <= step:
        return
    config = yaml.safe_load((run / "config.yml").read_text())
    old, new = stored_spec(run / "config.yml").to_dict(), spec.to_dict()
    changed = {f: [old[f], new[f]] for f in RESUMABLE if old[f] != new[f]}
    config["spec"].update({f: to for f, (_, to) in changed.items()})
    stretch = {"at_step": step, "changed": changed, "git_commit": git_commit()}
    config["resumed"] = [*config.get("resumed", []), stretch]
    write_atomic(run / "config.yml", yaml.safe_dump(config, sort_keys=True))


def check_resume(run: Path, spec: RunSpec) -> Path:
    """The checkpoint to resume from, after refusing every field of ``spec`` that differs from
    the stored spec (and another dataset), in one line."""
    ckpt = latest_checkpoint(run)
    if ckpt is None:
        raise UsageError(f"--resume: {run} has no checkpoint to continue from")
    stored = _moved_detector(run, stored_spec(run / "config.yml"), spec)
    diffs = spec_differences(stored, spec)
    if diffs:
        was = ", ".join(f"{f} {_shown(a)}" for f, a, _ in diffs)
        given = ", ".join(f"{f} {_shown(b)}" for f, _, b in diffs)
        raise UsageError(f"--resume: {run} was started with {was}; pass that, not {given}")
    recorded = yaml.safe_load((run / "config.yml").read_text()).get("manifest_sha256")
    here = run_folder_identity(spec)
    if recorded != here:
        raise UsageError(
            f"--resume: {run} was trained on another dataset (manifest {str(recorded)[:12]}, "
            f"not {here[:12]}); pass its --dataset"
        )
    return ckpt


def _moved_detector(run: Path, stored: RunSpec, given: RunSpec) -> RunSpec:
    """``stored`` with the given detector checkpoint in place of the recorded one where the two
    are the same file at another path (same SHA-256 as the run recorded): the dataset moved."""
    words = ("auto", "gt", "noisy")
    if stored.detector == given.detector or {stored.detector, given.detector} & set(words):
        return stored
    if not Path(given.detector).is_file():
        return stored
    recorded = yaml.safe_load((run / "config.yml").read_text()).get("detector", {})
    if recorded.get("sha256") == checkpoint_sha(given.detector):
        return stored.replace(detector=given.detector)
    return stored


def resume_spec(run: Path, given: RunSpec, defaults: RunSpec | None = None) -> RunSpec:
    """The spec that ``--resume`` compares and continues with: ``given``, where every field
    equal to its value in ``defaults`` (the spec that no flag gives) is taken from the run's
    stored spec instead, so that ``train --resume`` needs no flag repeated; the fields that were
    passed are then compared by :func:`check_resume` (a flag passed with its default value
    counts as not passed). The resumable fields fall back too: a 5M-step run resumed without
    ``-n`` keeps its budget, not the YAML's 1M, and its stop rule.
    With ``defaults`` None, ``given`` as is.

    :param run: the run folder.
    :param given: the spec of the command line.
    :param defaults: the spec of the same command line with no optional flag.
    """
    if defaults is None:
        return given
    stored = stored_spec(run / "config.yml")
    unset = {
        f.name: getattr(stored, f.name)
        for f in dataclasses.fields(RunSpec)
        if f.name != "dataset" and getattr(given, f.name) == getattr(defaults, f.name)
    }
    return dataclasses.replace(given, **unset)


def _shown(value: Any) -> str:
    return "(unset)" if value is None else str(value)


def run_folder_identity(spec: RunSpec) -> str:
    """The manifest SHA-256 of the spec's dataset (what a resumed run must agree with)."""
    return dataset_identity(dataset_of(spec))["manifest_sha256"]


def build_model(spec: RunSpec, env: VecEnv, resolved: Resolved, tb: str, ckpt: Path | None):
    """A new model of the spec, or the resumed one from ``ckpt``."""
    algo_cls = algo_class(spec.algo)
    if ckpt is not None:
        try:
            model = algo_cls.load(ckpt, env=env, device=spec.device, tensorboard_log=tb)
        except Exception as e:  # noqa: BLE001 - a damaged zip fails anywhere in SB3's loader
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise UsageError(
                f"{ckpt} does not load ({why}); delete it to resume from the checkpoint before it"
            ) from None
        check_dataset(model, resolved.dataset, env.observation_space)
        log.info(
            "resuming %s from %s at step %d", ckpt.parent.parent, ckpt.name, model.num_timesteps
        )
        return model
    policy, policy_kwargs = policy_of(spec, resolved.extractor_kwargs)
    model = algo_cls(
        policy,
        env,
        seed=spec.seed,
        device=spec.device,
        tensorboard_log=tb,
        policy_kwargs=policy_kwargs,
        verbose=0,
        **spec.hyperparams,
    )
    stamp(
        model,
        resolved.dataset,
        algo=spec.algo,
        extractor=spec.extractor,
        features=spec.features,  # the dtype of the tables that evaluate attaches
        detector=resolved.detector,
        # evaluate finds the detector by this in a dataset that moved (resolve.relocate_detector)
        detector_sha256=resolved.detector_record().get("sha256"),
    )
    return model


def make_callbacks(spec: RunSpec, run: Path, model, eval_kwargs: dict, resumed: bool):
    """The val evaluator (with its envs) and the checkpoint saver."""
    eval_envs = [
        gym.make(spec.env, **{**eval_kwargs, "split": "val"})
        for _ in range(min(EVAL_ENVS, max(spec.eval_episodes, 1)))
    ]
    evaluator = AffNavEvalCallback(
        eval_envs,
        run,
        n_episodes=spec.eval_episodes,
        eval_freq=_calls(spec.eval_freq, spec.n_envs),
        deterministic=spec.deterministic_eval,
        seed=spec.seed,
        resume_step=model.num_timesteps if resumed else None,
        stop_when_flat=spec.stop_when_flat,
    )
    saver = AtomicCheckpointCallback(
        run / "checkpoints", _calls(spec.save_freq, spec.n_envs), spec.keep_checkpoints
    )
    return evaluator, saver


def _report(run: Path, evaluator: AffNavEvalCallback, dataset: Path) -> None:
    """What the run wrote, naming only files that exist."""
    best = run / "best_model.zip"
    if evaluator.history and best.is_file():
        print(
            f"best val SR {evaluator.best_sr:.3f}, SPL {evaluator.best_spl:.3f} at step "
            f"{evaluator.best_step}"
        )
        print(f"best model: {best}")
    else:
        print("no val evaluation ran (--eval-freq <= 0): no best model")
        best = run / "final_model.zip"
    print(f"final model: {run / 'final_model.zip'}")
    print(
        f"evaluate on test: python -m affnav_sb3.evaluate --agent {best} "
        f"--split test --dataset {dataset} --out {run / 'test'}"
    )


def learn(spec: RunSpec, run: Path, resolved: Resolved, ckpt: Path | None, tb: str, progress: bool):
    """The SB3 loop: envs, model, callbacks, learn, final evaluation and saves."""
    train_kwargs, eval_kwargs = env_kwargs_of(spec, resolved)
    if ckpt is None:
        write_config(run, spec, resolved, (train_kwargs, eval_kwargs))
    env = make_train_env(spec, train_kwargs)
    model = build_model(spec, env, resolved, tb, ckpt)
    if ckpt is not None:  # what it was started with, and each stretch's budget and rule
        record_resume(run, spec, model.num_timesteps)
    if spec.features in TABLE_DTYPES:
        size = env.observation_space["rgb"].shape[-1]
        ext = model.policy.features_extractor
        dtype = TABLE_DTYPES[spec.features]
        attach(ext, resolved.dataset, size, progress, ("train", "val"), dtype)
    evaluator, saver = make_callbacks(spec, run, model, eval_kwargs, ckpt is not None)
    callbacks = [evaluator, saver] + ([ProgressBar(spec.n_timesteps)] if progress else [])
    t0, start = time.time(), model.num_timesteps
    learn_kwargs = {} if spec.log_interval <= 0 else {"log_interval": spec.log_interval}
    model.learn(
        max(spec.n_timesteps - model.num_timesteps, 0),
        callback=callbacks,
        reset_num_timesteps=ckpt is None,
        tb_log_name="run",
        **learn_kwargs,
    )
    if saver.save_freq and model.num_timesteps > start:  # else the checkpoint it resumed from
        saver.save(model)
    last_eval = evaluator.history[-1][0] if evaluator.history else None
    if evaluator.eval_freq and last_eval != model.num_timesteps:
        evaluator.evaluate(model)  # the final model is a candidate too
    _save_atomic(model, run / "final_model.zip")
    env.close()
    for e in evaluator.eval_envs:
        e.close()
    return model, evaluator, time.time() - t0


def run(
    spec: RunSpec,
    log_folder: Path = Path("logs"),
    tensorboard_log: Path | None = None,
    progress: bool = False,
    resume: bool = False,
    resume_defaults: RunSpec | None = None,
) -> dict:
    """Train (or resume) one run of ``spec``; return its ``result.json`` content.

    :param log_folder: ``-f``: runs go to ``log_folder/<algo>/<env>_<n>``.
    :param tensorboard_log: ``-tb``; None: the run folder's ``tb``.
    :param resume: continue the latest run, which must have been started with the same spec.
    :param resume_defaults: with ``resume``, the spec that no flag gives: fields of ``spec``
        equal to it are read from the stored spec (see :func:`resume_spec`).
    """
    preflight(spec)
    _check_folders(Path(log_folder), tensorboard_log)
    claimed = (run_folder.latest if resume else run_folder.claim)(log_folder, spec.algo, spec.env)
    previous = th.get_num_threads()  # a caller in the same process keeps its own count after
    th.set_num_threads(spec.num_threads)
    try:
        path = claimed.path
        ckpt = None
        if resume:
            spec = resume_spec(path, spec, resume_defaults)
            ckpt = check_resume(path, spec)
        resolved = resolve(spec, progress)
        tb = str(tensorboard_log or path / "tb")
        model, evaluator, wall = learn(spec, path, resolved, ckpt, tb, progress)
        result = {
            "run": str(path),
            "best_step": evaluator.best_step if evaluator.history else None,
            "best_val_sr": evaluator.best_sr if evaluator.history else None,
            "best_val_spl": evaluator.best_spl if evaluator.history else None,
            "wall_s": wall,
            "timesteps": model.num_timesteps,
            "stopped_flat": evaluator.flat,
        }
        write_atomic(path / "result.json", json.dumps(result, indent=1))
        _report(path, evaluator, resolved.dataset)
    finally:
        claimed.release()
        th.set_num_threads(previous)
    return result


def train(args: argparse.Namespace) -> dict:
    """Run the parsed command line (see :func:`run`)."""
    spec = spec_from_args(args)
    defaults = None
    if args.resume:  # what the command line gives when no optional flag is passed
        bare = ["--algo", args.algo, "--env", args.env]
        bare += ["-conf", str(args.conf_file)] if args.conf_file else []
        defaults = spec_from_args(build_parser().parse_args(bare))
    progress = _show_progress(args)
    return run(spec, args.log_folder, args.tensorboard_log, progress, args.resume, defaults)


def main(argv: list[str] | None = None) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = build_parser().parse_args(argv)
    try:
        train(args)
    except UsageError as e:  # a spec's lines: one per bad field
        sys.exit("\n".join(f"error: {line}" for line in str(e).splitlines()) or "error: usage")
    except (ValueError, FileNotFoundError, DatasetError) as e:
        sys.exit(f"error: {str(e).splitlines()[0] if str(e) else type(e).__name__}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()

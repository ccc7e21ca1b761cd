"""``python -m affnav_sb3.train --algo a2c``: train an affordance-navigation agent with SB3.

Flags follow rl_zoo3's names. The run folder follows its layout
(``logs/<algo>/<env>_<n>/``) and holds the merged config, TensorBoard events, checkpoints,
``best_model.zip`` (best val success, paper §4.1) and ``evaluations.npz``.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import sys
import time
from pathlib import Path

import yaml

ALGOS = ("a2c", "ppo", "recurrent_ppo")  # recurrent_ppo needs sb3-contrib (the zoo extra)
POLICIES = {
    "a2c": "MultiInputPolicy",
    "ppo": "MultiInputPolicy",
    "recurrent_ppo": "MultiInputLstmPolicy",
}
EXTRACTORS = {"omg": "all", "rgb": "rgb", "graph": "graph", "affor": "affor"}
ENV_ID = "AffNav/AffordanceNav-v0"
CONFIG_DIR = Path(__file__).resolve().parent.parent / "zoo_configs"


class UsageError(Exception):
    """A bad flag or file; printed as one line, without a traceback."""


def _algo_class(name: str):
    from stable_baselines3 import A2C, PPO

    if name == "recurrent_ppo":
        try:
            from sb3_contrib import RecurrentPPO
        except ImportError:
            raise UsageError(
                "--algo recurrent_ppo needs sb3-contrib: pip install 'affnav-sb3[zoo]'"
            ) from None
        return RecurrentPPO
    return {"a2c": A2C, "ppo": PPO}[name]


def load_model(path: Path, device: str = "cpu"):
    """Load a saved model whatever its algorithm (read from the zip's data)."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no model at {path}")
    with zipfile.ZipFile(path) as z:
        data = json.loads(z.read("data"))
    cls_name = data.get("policy_class", {}).get(":serialized:", "")
    for algo in ALGOS:
        try:
            return _algo_class(algo).load(path, device=device)
        except UsageError:
            continue
        except Exception:  # noqa: BLE001 - a model of another algorithm; try the next one
            continue
    raise ValueError(f"{path} is not an A2C or PPO model ({cls_name[:40]})")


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
    if env_id not in table:
        raise UsageError(f"{path} has no entry for {env_id}; it has {', '.join(table)}")
    return dict(table[env_id])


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


def resolve_classifier(choice: str, dataset: Path) -> str | None:
    """``auto`` -> the dataset's checkpoint, trained first if missing; ``none`` -> None."""
    if choice == "none":
        return None
    if choice != "auto":
        if not Path(choice).is_file():
            raise UsageError(f"--classifier {choice}: no such file (or use auto, none)")
        return str(Path(choice).resolve())
    path = Path(dataset) / "manipulation_classifier.pt"
    if not path.is_file():
        from affnav_sb3.perception import train_manipulation

        print(f"training the manipulation classifier once for {dataset} -> {path}")
        train_manipulation.main(["--dataset", str(dataset), "--out", str(path)])
    return str(path.resolve())


def with_word_vectors(graph, path: Path):
    """The graph with its node word vectors recomputed from a GloVe text file."""
    from affnav_sb3.perception.embeddings import load_word_vectors

    if not Path(path).is_file():
        raise UsageError(f"--word-vectors {path}: no such file")
    wv = load_word_vectors(path)
    data = graph.to_dict()
    data["node_vectors"] = [wv.phrase(n).tolist() for n in graph.node_names]
    return type(graph).from_dict(data)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument("--algo", default="a2c", help=f"one of {', '.join(ALGOS)}")
    ap.add_argument("--env", default=ENV_ID, help="registered env id")
    ap.add_argument("--env-kwargs", nargs="*", default=[], help="key:value env arguments")
    ap.add_argument("--extractor", default="omg", help=f"one of {', '.join(EXTRACTORS)}")
    ap.add_argument("-n", "--n-timesteps", type=int, help="env steps (default: the config's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-f", "--log-folder", type=Path, default=Path("logs"))
    ap.add_argument(
        "-tb", "--tensorboard-log", type=Path, help="TensorBoard folder (default: the run folder)"
    )
    ap.add_argument("--eval-freq", type=int, default=100_000, help="env steps between val evals")
    ap.add_argument("--eval-episodes", type=int, default=100, help="val episodes per eval")
    ap.add_argument(
        "--deterministic-eval",
        action="store_true",
        help="greedy actions in evaluation (default: sampled, as SAVN's A3C)",
    )
    ap.add_argument("--save-freq", type=int, default=50_000, help="env steps between checkpoints")
    ap.add_argument("--n-envs", type=int, help="parallel envs (default: the config's)")
    ap.add_argument(
        "--vec-env",
        default="dummy",
        choices=("dummy", "subproc"),
        help="dummy measured faster on 2 cores",
    )
    ap.add_argument("--num-threads", type=int, default=2, help="torch threads")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("-params", "--hyperparams", nargs="*", default=[], help="key:value overrides")
    ap.add_argument("-conf", "--conf-file", type=Path, help="YAML hyperparameter file")
    ap.add_argument("--dataset", type=Path, help="dataset folder (default: the small one)")
    ap.add_argument("--resume", action="store_true", help="continue the latest run")
    ap.add_argument(
        "--classifier",
        default="auto",
        help="manipulation classifier checkpoint; 'auto' uses (and on first use "
        "trains) DATASET/manipulation_classifier.pt; 'none' a frozen untrained one",
    )
    ap.add_argument(
        "--word-vectors",
        type=Path,
        help="a GloVe text file to use instead of the shipped MiniLM word vectors",
    )
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return ap


def train(args: argparse.Namespace) -> dict:
    if args.algo not in ALGOS:
        raise UsageError(f"unknown --algo {args.algo!r}; valid: {', '.join(ALGOS)}")
    if args.extractor not in EXTRACTORS:
        raise UsageError(f"unknown --extractor {args.extractor!r}; valid: {', '.join(EXTRACTORS)}")
    if args.env != ENV_ID and not args.env.startswith("AffNav/"):
        raise UsageError(
            f"unknown --env {args.env!r}; affnav_sb3 registers "
            f"{', '.join(__import__('affnav_sb3').ENV_IDS)}"
        )
    if args.dataset is not None and not (args.dataset / "manifest.json").is_file():
        raise UsageError(
            f"no dataset at {args.dataset}; build one with: python -m "
            f"affnav_sb3.collect --preset small --out {args.dataset}"
        )
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    import affnav_sb3  # noqa: F401
    from affnav_sb3.callbacks import AffNavEvalCallback, AtomicCheckpointCallback, ProgressBar
    from affnav_sb3.envs.affordance_nav import default_dataset
    from affnav_sb3.extractors.omg import omg_policy_kwargs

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
    extra = eval(extra, {"th": th, "nn": th.nn}) if isinstance(extra, str) else dict(extra)  # noqa: S307 - rl-zoo semantics
    dataset = args.dataset or default_dataset()
    env_kwargs = {"dataset": str(dataset), **parse_params(args.env_kwargs)}
    run = next_run_dir(args.log_folder, args.algo, args.env, args.resume)
    run.mkdir(parents=True, exist_ok=True)
    policy_kwargs = {
        **omg_policy_kwargs(dataset / "graph.json", ablation=EXTRACTORS[args.extractor]),
        **extra,
    }
    config = {
        "algo": args.algo,
        "env": args.env,
        "extractor": args.extractor,
        "n_envs": n_envs,
        "n_timesteps": n_timesteps,
        "seed": args.seed,
        "env_kwargs": env_kwargs,
        "hyperparams": hp,
        "dataset": str(dataset),
    }
    (run / "config.yml").write_text(yaml.safe_dump(config, sort_keys=True))
    vec_cls = SubprocVecEnv if args.vec_env == "subproc" else DummyVecEnv
    env = make_vec_env(
        args.env,
        n_envs=n_envs,
        seed=args.seed,
        vec_env_cls=vec_cls,
        env_kwargs={**env_kwargs, "split": "train"},
    )
    tb = str(args.tensorboard_log or run / "tb")
    algo_cls = _algo_class(args.algo)
    ckpt = latest_checkpoint(run) if args.resume else None
    if args.resume and ckpt is None:
        raise UsageError(f"--resume: {run} has no checkpoint to continue from")
    if ckpt is not None:
        model = algo_cls.load(ckpt, env=env, device=args.device, tensorboard_log=tb)
        print(f"resuming {run} from {ckpt.name} at step {model.num_timesteps}")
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
    eval_env = make_vec_env(
        args.env, n_envs=1, seed=args.seed + 1000, env_kwargs={**env_kwargs, "split": "val"}
    )
    evaluator = AffNavEvalCallback(
        eval_env,
        run,
        n_episodes=args.eval_episodes,
        eval_freq=max(args.eval_freq // n_envs, 1),
        deterministic=args.deterministic_eval,
        seed=args.seed,
    )
    saver = AtomicCheckpointCallback(run / "checkpoints", max(args.save_freq // n_envs, 1))
    t0 = time.time()
    remaining = max(n_timesteps - model.num_timesteps, 0)
    callbacks = [evaluator, saver]
    if not args.no_progress:
        callbacks.append(ProgressBar(n_timesteps))
    model.learn(
        remaining,
        callback=callbacks,
        reset_num_timesteps=ckpt is None,
        tb_log_name="run",
    )
    saver.save(model)
    evaluator.evaluate(model)  # the final model is a candidate too
    model.save(run / "final_model.zip")
    result = {
        "run": str(run),
        "best_step": evaluator.best_step,
        "best_val_sr": evaluator.best_sr,
        "best_val_spl": evaluator.best_spl,
        "wall_s": time.time() - t0,
        "timesteps": model.num_timesteps,
    }
    (run / "result.json").write_text(json.dumps(result, indent=1))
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
    eval_env.close()
    return result


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    try:
        train(args)
    except (UsageError, ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()

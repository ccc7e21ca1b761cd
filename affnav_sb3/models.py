"""Saved models: loading whatever the algorithm, what a model records of its dataset, and the
check that refuses a dataset it was not trained for (shared by train, evaluate, experiments).

A model's zip holds everything needed to rebuild it: SB3 pickles the extractor's kwargs (the
graph, the frozen networks' specs) and stores every weight, frozen ones included. Beside them,
:func:`stamp` records the dataset's identity in the model's ``affnav`` attribute, which SB3 saves
with the other attributes. :func:`check_dataset` compares it with a dataset before a model runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

from gymnasium import spaces

ALGOS = ("a2c", "ppo", "recurrent_ppo")  # recurrent_ppo needs sb3-contrib (the zoo extra)


class UsageError(Exception):
    """A bad flag or file; printed as one line, without a traceback."""


def algo_class(name: str):
    """The SB3 class of an algorithm name.

    :param name: one of :data:`ALGOS`.
    """
    from stable_baselines3 import A2C, PPO

    if name == "recurrent_ppo":
        try:
            from sb3_contrib import RecurrentPPO
        except ImportError:
            raise UsageError(
                "--algo recurrent_ppo needs sb3-contrib: pip install 'affnav-sb3[zoo]'"
            ) from None
        return RecurrentPPO
    if name not in ("a2c", "ppo"):
        raise UsageError(f"unknown algorithm {name!r}; valid: {', '.join(ALGOS)}")
    return {"a2c": A2C, "ppo": PPO}[name]


def _file_sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def dataset_identity(dataset: str | os.PathLike[str]) -> dict[str, str]:
    """What a model must agree with: the graph and the affordance list (by SHA-256), plus the
    manifest's SHA-256 and the folder, for the record.

    :param dataset: dataset folder.
    """
    root = Path(dataset).expanduser().resolve()
    return {
        "dataset": str(root),
        "manifest_sha256": _file_sha(root / "manifest.json"),
        "graph_sha256": _file_sha(root / "graph.json"),
        "affordances_sha256": _file_sha(root / "affordances.json"),
    }


def stamp(model, dataset: str | os.PathLike[str], **extra: Any) -> None:
    """Record the dataset's identity (and ``extra`` facts) in the model, saved with it."""
    model.affnav = {**dataset_identity(dataset), **extra}


def model_dataset(model) -> Path:
    """The dataset folder a model was trained on (it may have moved since)."""
    meta = getattr(model, "affnav", None) or {}
    if "dataset" not in meta:
        raise UsageError("this model records no dataset; pass --dataset")
    return Path(meta["dataset"])


def _comparable(space: spaces.Space) -> spaces.Space:
    """The observation space without ``frame_index``'s bound, which only counts a dataset's
    frames: the same model may run on another dataset with the same graph."""
    if isinstance(space, spaces.Dict) and "frame_index" in space.spaces:
        rest = {k: v for k, v in space.spaces.items() if k != "frame_index"}
        return spaces.Dict(rest)
    return space


def check_dataset(model, dataset: str | os.PathLike[str], observation_space=None) -> None:
    """Refuse, in one line naming both, a dataset whose graph, affordance list or observation
    space differs from the model's.

    :param model: a loaded SB3 model.
    :param dataset: dataset folder.
    :param observation_space: the env's observation space, when an env exists.
    """
    meta = getattr(model, "affnav", None) or {}
    here = dataset_identity(dataset)
    for key, what in (("graph_sha256", "graph"), ("affordances_sha256", "affordance list")):
        if key in meta and meta[key] != here[key]:
            raise UsageError(
                f"the model was trained on a dataset with another {what} "
                f"({meta.get('dataset')}, {key[:-7]} {meta[key][:12]}) than {here['dataset']} "
                f"({here[key][:12]}); evaluate it on its own dataset or retrain"
            )
    if observation_space is not None and _comparable(model.observation_space) != _comparable(
        observation_space
    ):
        raise UsageError(
            f"the model's observation space {model.observation_space} differs from the env's "
            f"{observation_space} on {here['dataset']}"
        )


def load_model(path: str | os.PathLike[str], device: str = "cpu", env=None):
    """Load a saved model whatever its algorithm (read from the zip's policy class).

    :param path: a ``model.zip``.
    :param env: optional env to attach (SB3 checks its spaces).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no model at {path}")
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError):
        raise UsageError(f"{path} is not a saved SB3 model (a zip with a 'data' entry)") from None
    policy = data.get("policy_class", {}).get(":serialized:", "")
    recorded = (data.get("affnav") if isinstance(data.get("affnav"), dict) else {}).get("algo")
    names = [recorded] if recorded in ALGOS else list(ALGOS)
    errors = []
    for algo in names:
        try:
            return algo_class(algo).load(path, env=env, device=device)
        except UsageError:
            continue
        except Exception as e:  # noqa: BLE001 - a model of another algorithm; try the next one
            errors.append(f"{algo}: {str(e).splitlines()[0] if str(e) else type(e).__name__}")
    raise UsageError(f"cannot load {path} ({policy[:20]}...): {'; '.join(errors)[:300]}")

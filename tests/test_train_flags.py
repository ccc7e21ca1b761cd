"""Each of ``train``'s run options changes what it says, and nothing else: one tiny run per
flag, probed for its train env, its evaluation's actions, its TensorBoard folder and its
logged updates, against the same run without the flag."""

from __future__ import annotations

from pathlib import Path

import pytest

from affnav_sb3 import callbacks
from affnav_sb3 import train as train_module

ARGS = ["--extractor", "rgb", "--classifier", "none", "--encoder", "none", "--detector", "gt"]
ARGS += ["-n", "64", "--n-envs", "2", "-params", "n_steps:16", "--eval-freq", "32"]
ARGS += ["--eval-episodes", "2", "--save-freq", "-1", "--num-threads", "1", "--no-progress"]
UPDATES = 2  # 64 steps over 2 envs x 16 steps

#: What the run without any of the flags does.
DEFAULT = {
    "vec_env": "AffordanceNavVecEnv",  # auto: the batched env on the cache backend
    "backend": "CacheBackend",
    "deterministic_eval": {False},  # sampled actions, as SAVN's A3C
    "tb": "run folder",
    "update_logs": 0,  # A2C logs every 100 updates
}


def _probe(tiny_dataset: Path, extra: list[str], tmp_path: Path, monkeypatch) -> dict:
    """What one tiny run did; ``TB`` in ``extra`` stands for a folder outside the run."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    envs, deterministic = [], []
    make_env, predictor = train_module.make_train_env, callbacks.model_predictor
    monkeypatch.setattr(
        train_module, "make_train_env", lambda *a: envs.append(make_env(*a)) or envs[-1]
    )
    monkeypatch.setattr(
        callbacks, "model_predictor", lambda m, d: deterministic.append(d) or predictor(m, d)
    )
    outside = tmp_path / "tb"
    argv = ["--dataset", str(tiny_dataset), "-f", str(tmp_path / "logs"), *ARGS]
    argv += [str(outside) if a == "TB" else a for a in extra]
    run = Path(train_module.train(train_module.build_parser().parse_args(argv))["run"])
    found = {
        where: list(folder.rglob("events.out.tfevents.*"))
        for where, folder in (("run folder", run), ("-tb", outside))
    }
    ((where, (events,)),) = [(w, e) for w, e in found.items() if e]
    acc = EventAccumulator(str(events))
    acc.Reload()
    # SB3 records time/fps only in its own log dumps (the evaluations dump the rest).
    logged = "time/fps" in acc.Tags()["scalars"]
    return {
        "vec_env": type(envs[0]).__name__,
        "backend": type(envs[0].envs[0].unwrapped.backend).__name__,
        "deterministic_eval": set(deterministic),
        "tb": where,
        "update_logs": len(acc.Scalars("time/fps")) if logged else 0,
    }


@pytest.mark.parametrize(
    "extra, changes",
    [
        ([], {}),
        (["--vec-env", "dummy"], {"vec_env": "DummyVecEnv"}),
        (["--backend", "live"], {"vec_env": "DummyVecEnv", "backend": "LiveBackend"}),
        (["--deterministic-eval"], {"deterministic_eval": {True}}),
        (["-tb", "TB"], {"tb": "-tb"}),
        (["--log-interval", "1"], {"update_logs": UPDATES}),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_each_run_flag_changes_what_it_says(tiny_dataset, tmp_path, monkeypatch, extra, changes):
    assert _probe(tiny_dataset, extra, tmp_path, monkeypatch) == {**DEFAULT, **changes}

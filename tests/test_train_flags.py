"""Each of ``train``'s run options changes what it says, and nothing else: one tiny run per
flag, probed for its train env, whether its evaluation acts greedily, its TensorBoard folder and
its logged updates, against the same run without the flag. The options that act before training
(the env, its kwargs, the YAML file, threads, device, the landscape) are probed on the built
model, and the run stops there."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch as th
import yaml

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


LIVE = "AffNav/AffordanceNavLive-v0"  # the env id registered with the live backend

#: What the run without any of the flags builds before it trains.
BUILT = {
    "vec_env": "AffordanceNavVecEnv",
    "backend": "CacheBackend",
    "max_steps": {None},  # the protocol's limit (100, or 200 in living rooms)
    "learning_rate": 1e-4,  # the shipped a2c.yml
    "threads": 1,  # ARGS's --num-threads
    "device": "cpu",  # --device's default, as given to the algorithm
    "model_device": "cpu",  # where the built model's weights are
    "seed": 0,  # --seed's default, as given to the algorithm (SB3 seeds the envs with it)
}


class _Built(Exception):
    """Raised where the probed run has built its model: nothing below trains."""


def _built(
    tiny_dataset: Path, extra: list[str], tmp_path: Path, monkeypatch
) -> tuple[dict, object]:
    """What one run built before training, and its model; ``CONF`` in ``extra`` stands for the
    shipped a2c.yml with learning_rate 0.005."""
    seen: dict = {}
    real_algo, real_build = train_module.algo_class, train_module.build_model

    def algo_class(name):
        cls = real_algo(name)
        return lambda *a, **kw: seen.update(device=kw["device"], seed=kw["seed"]) or cls(*a, **kw)

    def build_model(spec, env, *a):
        # Inside train.run, which sets the run's torch threads and restores them after.
        seen.update(env=env, model=real_build(spec, env, *a), threads=th.get_num_threads())
        raise _Built

    monkeypatch.setattr(train_module, "algo_class", algo_class)
    monkeypatch.setattr(train_module, "build_model", build_model)
    conf = tmp_path / "a2c.yml"
    table = yaml.safe_load((train_module.CONFIG_DIR / "a2c.yml").read_text())
    table[train_module.ENV_ID] = {**table[train_module.ENV_ID], "learning_rate": 0.005}
    conf.write_text(yaml.safe_dump(table))
    argv = ["--dataset", str(tiny_dataset), "-f", str(tmp_path / "logs"), *ARGS]
    argv += [str(conf) if a == "CONF" else a for a in extra]
    with pytest.raises(_Built):
        train_module.train(train_module.build_parser().parse_args(argv))
    model, env = seen.pop("model"), seen.pop("env")
    built = {
        **seen,
        "vec_env": type(env).__name__,
        "backend": type(env.envs[0].unwrapped.backend).__name__,
        "max_steps": {e.unwrapped.max_steps for e in env.envs},
        "learning_rate": model.policy.optimizer.param_groups[0]["lr"],
        "model_device": model.device.type,
    }
    env.close()
    return built, model


@pytest.mark.parametrize(
    "extra, changes",
    [
        ([], {}),
        (["--env", LIVE], {"vec_env": "DummyVecEnv", "backend": "LiveBackend"}),  # shipped entry
        (["--env-kwargs", "max_steps:2"], {"max_steps": {2}}),
        (["-conf", "CONF"], {"learning_rate": 0.005}),
        (["--num-threads", "2"], {"threads": 2}),
        (["--seed", "1"], {"seed": 1}),
        # A CPU machine: "auto" picks the CPU too, so what the flag changes is what SB3 is given.
        (["--device", "auto"], {"device": "auto"}),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_each_build_flag_changes_what_it_says(tiny_dataset, tmp_path, monkeypatch, extra, changes):
    assert _built(tiny_dataset, extra, tmp_path, monkeypatch)[0] == {**BUILT, **changes}


def test_landscape_flag_loads_that_checkpoint_into_intexp(tiny_dataset, tmp_path, monkeypatch):
    from affnav_sb3.extractors.intexp import landscape_for_inference
    from affnav_sb3.perception.landscape import LandscapeUNet, load_landscape, save_landscape

    with th.random.fork_rng(devices=[]):
        th.manual_seed(1)  # not the untrained default's seed 2: "none" gives other weights
        save_landscape(LandscapeUNet(), tmp_path / "landscape.pt")
    extra = ["--extractor", "intexp", "--landscape", str(tmp_path / "landscape.pt")]
    model = _built(tiny_dataset, extra, tmp_path, monkeypatch)[1]
    # The extractor holds the file's UNet with its BatchNorms folded, as every frozen landscape.
    want = landscape_for_inference(load_landscape(tmp_path / "landscape.pt")).state_dict()
    got = model.policy.features_extractor.landscape.module.state_dict()
    assert list(got) == list(want)
    assert all(th.equal(got[k], want[k]) for k in want)

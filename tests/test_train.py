"""The training command: smoke runs, save/load/evaluate, resume after a kill, rl_zoo3, errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th

REPO = Path(__file__).resolve().parent.parent


def _train(args, env=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "affnav_sb3.train", *args],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        **kw,
    )


def _assert_one_line_exit(args: list[str], message: str) -> str:
    """``train.main(args)`` (in this process) exits with one line starting ``error: message``;
    any other exception, a traceback for a user, fails the test."""
    from affnav_sb3.train import main

    with pytest.raises(SystemExit) as e:
        main(args)
    line = str(e.value.code)
    assert line.startswith("error: " + message) and "\n" not in line, line
    return line


def _common(tiny, logs, n=256):
    return [
        "--dataset",
        str(tiny),
        "-f",
        str(logs),
        "-n",
        str(n),
        "--n-envs",
        "2",
        "--eval-freq",
        "128",
        "--eval-episodes",
        "2",
        "--no-progress",
    ]


#: What each --extractor must build: the OMG extractor's two switches (graph readout, affordance
#: branch), as in the paper's Table 3.
SWITCHES = {
    "omg": (True, True),
    "rgb": (False, False),
    "graph": (True, False),
    "affor": (False, True),
}
ALGO_CLASSES = {"a2c": "A2C", "ppo": "PPO", "recurrent_ppo": "RecurrentPPO"}


@pytest.mark.parametrize(
    "extractor, algo",
    [
        # The one case that trains the default frozen networks: minutes, more on a busy machine
        # (it passed the 600 s default quiet and exceeded it at load 4.5).
        pytest.param(e, a, marks=pytest.mark.timeout(1800)) if (a, e) == ("a2c", "omg") else (e, a)
        for e in SWITCHES
        for a in ALGO_CLASSES
    ],
)
def test_smoke_train_save_load_evaluate(algo, extractor, tiny_dataset, tmp_path):
    from affnav_sb3.evaluate import evaluate
    from affnav_sb3.extractors import OMGExtractor
    from affnav_sb3.models import load_model
    from affnav_sb3.train import main

    # One case trains the default frozen networks (auto); the rest use untrained ones.
    auto = (algo, extractor) == ("a2c", "omg")
    frozen = [] if auto else ["--classifier", "none", "--encoder", "none"]
    th.set_num_threads(1)  # train sets its --num-threads (2), then gives the caller's count back
    main(
        [
            "--algo",
            algo,
            "--extractor",
            extractor,
            *_common(tiny_dataset, tmp_path),
            *frozen,
            "-params",
            "n_steps:16",
            *(["batch_size:32"] if algo != "a2c" else []),
        ]
    )
    assert th.get_num_threads() == 1
    run = tmp_path / algo / "AffNav-AffordanceNav-v0_1"
    for name in ("config.yml", "best_model.zip", "evaluations.npz", "final_model.zip"):
        assert (run / name).is_file(), name
    assert list((run / "tb").rglob("events.out.tfevents.*"))
    # The saved model is what was asked for: its algorithm, its extractor and the switches.
    for name in ("best_model.zip", "final_model.zip"):
        model = load_model(run / name)
        assert type(model).__name__ == ALGO_CLASSES[algo], name
        ext = model.policy.features_extractor
        assert type(ext) is OMGExtractor
        assert (ext.use_graph, ext.use_affordance) == SWITCHES[extractor]
        assert model.affnav["algo"] == algo and model.affnav["extractor"] == extractor
    assert model.num_timesteps >= 256
    if auto:  # trained on tiny's budget (configs/frozen_budgets.yml), not the defaults
        from affnav_sb3.perception.manipulation import load_checkpoint

        for name in ("manipulation_classifier.pt", "visual_encoder.pt"):
            metrics = load_checkpoint(tiny_dataset / name)["metrics"]
            assert (metrics["epochs"], metrics["n_train"]) == (1, 960), name
    res = evaluate(str(run / "best_model.zip"), "val", tiny_dataset, episodes=2)
    assert len(res["records"]) == 2


def test_resume_after_kill(tiny_dataset, tmp_path):
    # Untrained frozen networks: the kill must land in the agent's training, not in a network
    # trainer that another test may not have run yet (test_smoke's auto case trains those).
    args = _common(tiny_dataset, tmp_path, n=1200) + ["--save-freq", "100"]
    args += ["--classifier", "none", "--encoder", "none"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "affnav_sb3.train", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    run = tmp_path / "a2c" / "AffNav-AffordanceNav-v0_1"
    deadline = time.time() + 300
    while time.time() < deadline and len(list(run.glob("checkpoints/model_*_steps.zip"))) < 2:
        time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    steps = sorted(int(p.stem.split("_")[1]) for p in run.glob("checkpoints/model_*.zip"))
    assert steps and steps[-1] < 1200
    out = _train(args + ["--resume"], timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"from model_{steps[-1]}_steps.zip" in out.stderr  # logged, not printed
    assert not list(tmp_path.glob("a2c/AffNav-AffordanceNav-v0_2"))  # same run continued
    from stable_baselines3 import A2C

    assert A2C.load(run / "final_model.zip").num_timesteps >= 1200
    evals = np.load(run / "evaluations.npz")
    assert evals["timesteps"][-1] >= 1200 and len(evals["timesteps"]) >= 2
    # In order (test_claims_train checks that the killed stretch's later evaluations are dropped).
    assert (np.diff(evals["timesteps"]) > 0).all()
    assert len(list((run / "tb").rglob("events.out.tfevents.*"))) >= 2
    assert len(list((run / "tb").iterdir())) == 1  # one TensorBoard curve


def test_real_rl_zoo3_runs_on_our_env(tiny_dataset, tmp_path):
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "small").symlink_to(tiny_dataset)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "rl_zoo3.train",
            "--algo",
            "a2c",
            "--env",
            "AffNav/AffordanceNav-v0",
            "--gym-packages",
            "affnav_sb3",
            "-conf",
            str(REPO / "zoo_configs" / "a2c_omg.py"),
            "-n",
            "256",
            "-f",
            str(tmp_path / "logs"),
            "--eval-freq",
            "-1",
            "--n-eval-envs",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env={
            **os.environ,
            "AFFNAV_HOME": str(tmp_path / "home"),
            "AFFNAV_CLASSIFIER": "none",
            "AFFNAV_ENCODER": "none",
        },
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert (
        tmp_path / "logs" / "a2c" / "AffNav-AffordanceNav-v0_1" / "AffNav-AffordanceNav-v0.zip"
    ).is_file()


def test_the_zoo_config_has_an_entry_per_env_id_with_its_own_env(
    tiny_dataset, tmp_path, monkeypatch
) -> None:
    import gymnasium as gym

    import affnav_sb3
    from affnav_sb3.zoo import zoo_hyperparams

    (tmp_path / "small").symlink_to(tiny_dataset)
    monkeypatch.setenv("AFFNAV_HOME", str(tmp_path))
    for var, value in {"CLASSIFIER": "none", "ENCODER": "none", "DETECTOR": "gt"}.items():
        monkeypatch.setenv(f"AFFNAV_{var}", value)
    hyperparams = zoo_hyperparams("a2c")
    assert list(hyperparams) == list(affnav_sb3.ENV_IDS)
    for env_id, registered in affnav_sb3.ENV_IDS.items():
        env = gym.make(env_id, split="val", **hyperparams[env_id]["env_kwargs"]).unwrapped
        backend = "LiveBackend" if registered.get("backend") == "live" else "CacheBackend"
        assert (env.size, type(env.backend).__name__) == (
            registered.get("image_size", 64),
            backend,
        ), env_id
        env.close()
    with pytest.raises(KeyError):
        hyperparams["CartPole-v1"]


def test_the_zoo_callback_attaches_the_table_at_the_models_frame_size(monkeypatch) -> None:
    from types import SimpleNamespace

    from gymnasium import spaces

    import affnav_sb3.features as features

    sizes = []
    monkeypatch.setattr(features, "attach", lambda ext, root, size, dtype: sizes.append(size))
    callback = features.FeatureTableCallback("DATASET")
    rgb = spaces.Box(0, 255, (3, 128, 128), np.uint8)
    extractor = SimpleNamespace(frozen_networks=None)
    callback.model = SimpleNamespace(
        observation_space=spaces.Dict({"rgb": rgb}),
        policy=SimpleNamespace(features_extractor=extractor),
    )
    callback._on_training_start()
    assert sizes == [128]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--algo", "dqn"], "unknown --algo 'dqn'; valid: a2c, ppo, recurrent_ppo"),
        (["--extractor", "cnn"], "unknown --extractor 'cnn'; valid: omg, rgb, graph, affor"),
        (["-params", "learning_rate"], "malformed -params entry 'learning_rate'"),
        (["--resume"], "--resume: no run of a2c"),
        (["-params", "n_stepz:5"], "unknown hyperparameters ['n_stepz'] for a2c"),
        (["-params", "n_steps:five"], "hyperparameter n_steps: 'five' is not a number"),
        (["--eval-episodes", "0"], "--eval-episodes 0: must be >= 1"),
        (["--detector", "yolo"], "--detector yolo: no such file (or use auto, gt, noisy)"),
        (["--env-kwargs", "detector:'gt'"], "--env-kwargs: set the detector with --detector"),
        (
            ["-params", "policy_kwargs:__import__('pathlib').Path('pwned').touch()"],
            "policy_kwargs: \"__import__('pathlib').Path('pwned').touch()\" is not allowed",
        ),
    ],
)
def test_bad_input_is_one_line(extra, message, tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _assert_one_line_exit(_common(tiny_dataset, tmp_path) + extra, message)
    assert not (tmp_path / "pwned").exists()


def test_bad_input_in_a_fresh_process(tiny_dataset, tmp_path):
    # One case as users meet it: the interpreter's exit status and stderr, no traceback.
    extra = ["-params", "policy_kwargs:__import__('pathlib').Path('pwned').touch()"]
    out = _train(_common(tiny_dataset, tmp_path) + extra, timeout=120, cwd=tmp_path)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("error: policy_kwargs: ")
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize(
    "text",
    [
        "dict(optimizer_class=th.optim.Adam, optimizer_kwargs=dict(eps=1e-5))",
        "{'net_arch': [64, 64], 'activation_fn': nn.Tanh, 'log_std_init': -2}",
        "dict(net_arch=dict(pi=[32], vf=[32]), ortho_init=False)",
    ],
)
def test_policy_kwargs_strings_parse_to_what_eval_gives(text):
    import torch as th

    from affnav_sb3.policy_kwargs import parse_policy_kwargs

    assert parse_policy_kwargs(text) == eval(text, {"th": th, "nn": th.nn})  # noqa: S307


@pytest.mark.parametrize(
    "text, message",
    [
        ("__import__('os').system('true')", "is not allowed"),
        ("dict(a=open('x'))", "\"open('x')\" is not allowed"),
        ("th.load('model.pt')", "is not allowed"),
        ("nn.Module", "'nn.Module' is not allowed"),
        ("[1, 2]", "must be a dict, got list"),
        ("dict(**{'a': 1})", "is not allowed"),
        ("dict(a=", "is not valid Python syntax"),
    ],
)
def test_policy_kwargs_refuses_code(text, message):
    from affnav_sb3.models import UsageError
    from affnav_sb3.policy_kwargs import parse_policy_kwargs

    with pytest.raises(UsageError) as e:
        parse_policy_kwargs(text)
    assert str(e.value).startswith("policy_kwargs") and message in str(e.value), str(e.value)


def test_bad_yaml_and_missing_dataset(tiny_dataset, tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("AffNav/AffordanceNav-v0: [unclosed\n")
    _assert_one_line_exit(
        _common(tiny_dataset, tmp_path) + ["-conf", str(bad)], "cannot read hyperparameters"
    )
    listed = tmp_path / "list.yml"
    listed.write_text("AffNav/AffordanceNav-v0: [1, 2]\n")
    line = _assert_one_line_exit(_common(tiny_dataset, tmp_path) + ["-conf", str(listed)], "")
    assert line.endswith("must be a mapping of hyperparameters")
    line = _assert_one_line_exit(["--dataset", str(tmp_path / "none"), "--no-progress"], "")
    assert line.startswith("error: no dataset at") and "affnav_sb3.collect" in line


@pytest.mark.parametrize("algo", ["a2c", "ppo"])
def test_editable_zoo_configs_equal_the_shipped_defaults(algo):
    import yaml

    shipped = yaml.safe_load((REPO / "affnav_sb3" / "configs" / f"{algo}.yml").read_text())
    editable = yaml.safe_load((REPO / "zoo_configs" / f"{algo}.yml").read_text())
    assert editable == shipped

"""The run spec: YAML round trip, one line per bad field, resume refusing each differing field,
the same spec from the CLI, the experiments and rl_zoo3, and training unchanged by the refactor
that introduced it."""

from __future__ import annotations

import dataclasses
import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml

from affnav_sb3 import ENV_IDS
from affnav_sb3.models import UsageError, dataset_identity
from affnav_sb3.spec import RunSpec, make_spec, spec_differences, stored_spec
from affnav_sb3.train import build_parser, check_resume, resume_spec, spec_from_args, train


def _cli(*argv: str) -> RunSpec:
    return spec_from_args(build_parser().parse_args(list(argv)))


# ---------------------------------------------------------------------------- round trip
@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["--algo", "ppo", "--extractor", "rgb", "-params", "batch_size:32", "n_steps:16"],
        ["--algo", "recurrent_ppo", "--seed", "7", "--env-kwargs", "max_steps:5"],
        ["--eval-env-kwargs", "max_steps:2", "--detector", "gt", "--dtype", "bf16"],
        ["-params", "policy_kwargs:dict(net_arch=[64, 64])", "--vec-env", "vector"],
    ],
)
def test_a_spec_round_trips_through_yaml(argv: list[str]) -> None:
    spec = _cli(*argv)
    text = yaml.safe_dump({"spec": spec.to_dict()})
    assert RunSpec.from_dict(yaml.safe_load(text)["spec"]) == spec


# ------------------------------------------------------------------------ bad fields
@pytest.mark.parametrize(
    "field, value, line",
    [
        ("algo", "dqn", "unknown --algo 'dqn'; valid: a2c, ppo, recurrent_ppo"),
        ("extractor", "cnn", "unknown --extractor 'cnn'; valid: omg, rgb"),
        ("rgb_branch", "vit", "unknown --rgb-branch 'vit'; valid: encoder, classifier, cnn"),
        ("features", "disk", "unknown --features 'disk'; valid: table, table-fp16, live"),
        ("vec_env", "ray", "unknown --vec-env 'ray'; valid: dummy, subproc, vector, auto"),
        ("backend", "gpu", "unknown --backend 'gpu'; valid: cache, live"),
        ("dtype", "fp16", "unknown --dtype 'fp16'; valid: auto, bf16, fp32"),
        ("env", "CartPole-v1", "unknown --env 'CartPole-v1'"),
        ("n_timesteps", 0, "-n 0: must be >= 1"),
        ("n_timesteps", 2.5, "-n 2.5: must be an integer >= 1"),
        ("n_envs", -3, "--n-envs -3: must be >= 1"),
        ("num_threads", 0, "--num-threads 0: must be >= 1"),
        ("eval_episodes", 0, "--eval-episodes 0: must be >= 1"),
        ("eval_freq", "often", "--eval-freq 'often': must be an integer"),
        ("keep_checkpoints", -1, "--keep-checkpoints -1: must be an integer >= 0 (0: all)"),
        ("seed", -1, "--seed -1: must be an integer in [0, 2**32)"),
        ("seed", True, "--seed True: must be an integer"),
        ("device", "bogus", "unknown --device 'bogus'"),
        ("classifier", "", "--classifier '': give a path or one of auto, none"),
        ("env_kwargs", {"bogus": 1}, "unknown --env-kwargs key 'bogus'; valid:"),
        ("env_kwargs", {"detector": "gt"}, "--env-kwargs: set the detector with --detector"),
        ("env_kwargs", {"dataset": "x"}, "--env-kwargs: set the dataset with --dataset"),
        (
            "eval_env_kwargs",
            {"backend": "live"},
            "--eval-env-kwargs: set the backend with --backend",
        ),
        ("policy_kwargs", 5, "policy_kwargs 5: must be a mapping or a string"),
        ("policy_kwargs", "dict(net_arch='bogus')", "policy_kwargs net_arch 'bogus': must be"),
        ("policy_kwargs", "open('x')", "policy_kwargs: \"open('x')\" is not allowed"),
        ("hyperparams", {"n_steps": 2.5}, "hyperparameter n_steps: 2.5 is not an integer"),
        ("hyperparams", {"n_steps": "five"}, "hyperparameter n_steps: 'five' is not a number"),
        ("hyperparams", {"gamma": 1.5}, "hyperparameter gamma: 1.5 must be in [0, 1]"),
        ("hyperparams", {"learning_rate": 0}, "hyperparameter learning_rate: 0 must be > 0"),
        ("hyperparams", {"ent_coef": -1.0}, "hyperparameter ent_coef: -1.0 must be >= 0"),
        ("hyperparams", {"n_stepz": 5}, "unknown hyperparameters ['n_stepz'] for a2c"),
    ],
)
def test_each_bad_field_gives_its_line(field: str, value, line: str) -> None:
    with pytest.raises(UsageError) as e:
        RunSpec(**{field: value})
    (got,) = str(e.value).splitlines()
    assert got.startswith(line), got


@pytest.mark.parametrize(
    "fields, line",
    [
        (
            {"extractor": "rgb", "classifier": "clf.pt"},
            "--classifier clf.pt: --extractor rgb reads no classifier with --rgb-branch "
            "encoder; it applies to omg, graph, affor",
        ),
        (
            {"extractor": "omg", "landscape": "land.pt"},
            "--landscape land.pt: --extractor omg reads no landscape with --rgb-branch encoder; "
            "it applies to intexp",
        ),
        (
            {"extractor": "rgb", "rgb_branch": "cnn", "encoder": "enc.pt"},
            "--encoder enc.pt: --extractor rgb reads no encoder with --rgb-branch cnn; no "
            "extractor does",
        ),
        (
            {"algo": "recurrent_ppo", "policy": "MultiInputLstmPolicy", "dtype": "bf16"},
            "--dtype bf16: MultiInputLstmPolicy has no bf16 features; it applies to "
            "MultiInputPolicy (--algo a2c or ppo)",
        ),
    ],
)
def test_a_choice_that_nothing_reads_is_refused(fields: dict, line: str) -> None:
    with pytest.raises(UsageError) as e:
        RunSpec(**fields)
    assert str(e.value) == line


def test_the_same_choices_pass_where_they_are_read() -> None:
    RunSpec(extractor="intexp", landscape="land.pt")
    RunSpec(extractor="rgb", rgb_branch="classifier", classifier="clf.pt")
    RunSpec(algo="ppo", dtype="bf16")
    # "auto" and "none" ask for no checkpoint: one set of flags serves every extractor.
    RunSpec(extractor="rgb", rgb_branch="cnn", classifier="none", encoder="none", landscape="none")


def test_several_bad_fields_give_one_line_each() -> None:
    with pytest.raises(UsageError) as e:
        RunSpec(algo="dqn", n_envs=0, seed=-1)
    assert len(str(e.value).splitlines()) == 3


@pytest.mark.parametrize(
    "yaml_entry, line",
    [
        ("n_envs: twelve", "hyperparameter n_envs: 'twelve' must be an integer >= 1 (in "),
        ("n_envs: 0", "hyperparameter n_envs: 0 must be an integer >= 1 (in "),
        ("n_timesteps: -5", "hyperparameter n_timesteps: -5 must be an integer >= 1 (in "),
        ("n_steps: 2.5", "hyperparameter n_steps: 2.5 is not an integer (in "),
        ("policy_kwargs: 5", "policy_kwargs 5: must be a mapping or a string"),
        ('policy_kwargs: "dict(net_arch=\\"bogus\\")"', "policy_kwargs net_arch 'bogus'"),
    ],
)
def test_bad_yaml_values_name_the_file(yaml_entry: str, line: str, tmp_path: Path) -> None:
    conf = tmp_path / "hp.yml"
    conf.write_text(f"AffNav/AffordanceNav-v0:\n  learning_rate: 0.001\n  {yaml_entry}\n")
    with pytest.raises(UsageError) as e:
        _cli("-conf", str(conf))
    assert str(e.value).startswith(line), str(e.value)
    assert str(e.value).endswith(f"(in {conf}; fix that value)"), str(e.value)


@pytest.mark.parametrize(
    "params, line",
    [
        (["n_timesteps:-5"], "hyperparameter n_timesteps: -5 must be an integer >= 1 (in -params)"),
        (["n_envs:0"], "hyperparameter n_envs: 0 must be an integer >= 1 (in -params)"),
        (["n_envs:-3"], "hyperparameter n_envs: -3 must be an integer >= 1 (in -params)"),
        (["n_steps:2.5"], "hyperparameter n_steps: 2.5 is not an integer (in -params)"),
    ],
)
def test_bad_params_values_are_refused(params: list[str], line: str) -> None:
    with pytest.raises(UsageError, match=line.replace("(", r"\(").replace(")", r"\)")):
        _cli("-params", *params)


def test_bad_policy_kwargs_in_params_name_the_flag() -> None:
    with pytest.raises(UsageError) as e:
        _cli("-params", "policy_kwargs:5")
    (line,) = str(e.value).splitlines()
    assert line.startswith("policy_kwargs 5: must be a mapping") and line.endswith("(in -params)")


# ----------------------------------------------------------------------------- resume
def _stored_run(tmp_path: Path, spec: RunSpec, dataset: Path | None = None) -> Path:
    run = tmp_path / "a2c" / "AffNav-AffordanceNav-v0_1"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "model_64_steps.zip").write_bytes(b"")
    ident = dataset_identity(dataset) if dataset else {}
    (run / "config.yml").write_text(yaml.safe_dump({"spec": spec.to_dict(), **ident}))
    return run


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--extractor", "rgb"], "--extractor omg; pass that, not --extractor rgb"),
        (["--detector", "auto"], "--detector gt; pass that, not --detector auto"),
        (["--seed", "3"], "--seed 0; pass that, not --seed 3"),
        (["--features", "table"], "--features live; pass that, not --features table"),
        (["-params", "n_steps:20"], "-params n_steps 16; pass that, not -params n_steps 20"),
        (["--n-envs", "4"], "--n-envs 2; pass that, not --n-envs 4"),
        (["--eval-env-kwargs", "max_steps:3"], "--eval-env-kwargs (unset); pass that, not"),
        (["--classifier", "auto"], "--classifier none; pass that, not --classifier auto"),
        (["--dtype", "bf16"], "--dtype fp32; pass that, not --dtype bf16"),
    ],
)
def test_resume_refuses_each_differing_field(flags: list[str], named: str, tmp_path: Path) -> None:
    base = ["--extractor", "omg", "--detector", "gt", "--features", "live", "--n-envs", "2"]
    base += ["--classifier", "none", "--dtype", "fp32"]
    run = _stored_run(tmp_path, _cli(*base, "-params", "n_steps:16"))
    params = [] if "-params" in flags else ["-params", "n_steps:16"]
    with pytest.raises(UsageError) as e:
        check_resume(run, _cli(*base, *params, *flags))
    assert str(e.value).startswith(f"--resume: {run} was started with "), str(e.value)
    assert named in str(e.value)


def test_resume_needs_no_flag_repeated(tiny_dataset, tmp_path: Path) -> None:
    """``train --resume`` alone continues with the stored spec; a flag passed is compared."""
    started = ["--extractor", "rgb", "--features", "live", "--n-envs", "2", "--seed", "3"]
    stored = _cli(*started, "-params", "n_steps:16", "--dataset", str(tiny_dataset))
    run = _stored_run(tmp_path, stored, tiny_dataset)
    spec = resume_spec(run, _cli("-n", "999", "--dataset", str(tiny_dataset)), _cli())
    assert spec == dataclasses.replace(stored, n_timesteps=999)
    assert check_resume(run, spec).name == "model_64_steps.zip"
    given = resume_spec(run, _cli("--extractor", "graph", "--dataset", str(tiny_dataset)), _cli())
    with pytest.raises(UsageError, match="--extractor rgb; pass that, not --extractor graph"):
        check_resume(run, given)


def test_resume_without_flags_keeps_the_runs_budget_and_stop_rule(tiny_dataset, tmp_path) -> None:
    # Not the defaults (1M steps from a2c.yml, no stop rule): a long run resumed with a bare
    # command would otherwise stop at once as finished, or train past its flat curve.
    started = ["-n", "5000000", "--stop-when-flat", "1", "--keep-checkpoints", "3"]
    stored = _cli(*started, "--num-threads", "2", "--dataset", str(tiny_dataset))
    run = _stored_run(tmp_path, stored, tiny_dataset)
    assert resume_spec(run, _cli("--dataset", str(tiny_dataset)), _cli()) == stored
    # A flag passed is what the resumed stretch uses.
    given = _cli("-n", "6000000", "--stop-when-flat", "0.5", "--dataset", str(tiny_dataset))
    spec = resume_spec(run, given, _cli())
    assert (spec.n_timesteps, spec.stop_when_flat, spec.keep_checkpoints) == (6_000_000, 0.5, 3)


def test_resume_accepts_a_longer_budget_another_stop_rule_and_a_moved_dataset(
    tiny_dataset, tmp_path
) -> None:
    import shutil

    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("manifest.json", "graph.json", "affordances.json"):  # what the identity reads
        shutil.copy(tiny_dataset / name, moved / name)
    run = _stored_run(tmp_path, _cli("--dataset", str(tiny_dataset), "-n", "64"), tiny_dataset)
    longer = _cli("--dataset", str(moved), "-n", "999", "--stop-when-flat", "2")
    assert check_resume(run, longer).name.startswith("model_")
    other = tmp_path / "other"
    shutil.copytree(moved, other)
    (other / "manifest.json").write_text((moved / "manifest.json").read_text() + " ")
    with pytest.raises(UsageError, match="was trained on another dataset"):
        check_resume(run, _cli("--dataset", str(other)))


@pytest.mark.parametrize(
    "text, message",
    [
        ("spec: {algo: a2c, env: [", "does not parse"),
        ("seed: 0\n", "holds no run spec"),
        ("", "holds no run spec"),
        ("spec: {algo: a2c}\n", "missing fields"),
        ("spec: [1, 2]\n", "expected a mapping"),
    ],
)
def test_a_stored_spec_that_does_not_parse_is_refused(text: str, message: str, tmp_path) -> None:
    config = tmp_path / "config.yml"
    config.write_text(text)
    with pytest.raises(UsageError) as e:
        stored_spec(config)
    assert str(config) in str(e.value) and message in str(e.value), str(e.value)


def test_a_truncated_config_is_refused(tmp_path: Path) -> None:
    full = yaml.safe_dump({"spec": _cli().to_dict()})
    config = tmp_path / "config.yml"
    config.write_text(full[: len(full) // 2])
    with pytest.raises(UsageError, match="config.yml"):
        stored_spec(config)


def test_differences_ignore_the_budget_and_speed() -> None:
    a = _cli("-n", "64", "--num-threads", "1", "--log-interval", "5")
    b = _cli("-n", "128", "--num-threads", "2", "--device", "auto")
    assert spec_differences(a, b) == []


# ----------------------------------------------------------- one spec, three entry points
def test_experiments_build_the_spec_the_cli_builds(tmp_path: Path) -> None:
    from affnav_sb3.experiments import PROTOCOLS

    proto = PROTOCOLS["smoke"]
    got = proto.run_spec("objnav", 2, tmp_path, "gt", threads=1)
    argv = ["--algo", "a2c", "--extractor", "objnav", "--dataset", str(tmp_path), "--seed", "2"]
    argv += ["-n", str(proto.steps), "--n-envs", str(proto.n_envs), "--num-threads", "1"]
    argv += ["--eval-freq", str(proto.eval_freq), "--eval-episodes", str(proto.eval_episodes)]
    argv += ["--save-freq", str(proto.eval_freq), "--keep-checkpoints", "1"]
    argv += ["--features", proto.features]
    argv += ["--detector", "gt", "--dtype", "fp32", "-params", f"n_steps:{proto.n_steps}"]
    for net in ("classifier", "encoder", "landscape"):
        argv += [f"--{net}", proto.frozen]
    assert got == _cli(*argv)


@pytest.mark.parametrize("env_id", list(ENV_IDS))
@pytest.mark.parametrize("algo", ["a2c", "ppo"])
def test_rl_zoo3_builds_the_spec_the_cli_builds(algo: str, env_id: str) -> None:
    from affnav_sb3.zoo import zoo_spec

    env = {"AFFNAV_CLASSIFIER": "none", "AFFNAV_ENCODER": "none", "AFFNAV_DETECTOR": "gt"}
    got = zoo_spec(algo, env, env_id)
    cli = _cli(
        *("--algo", algo, "--env", env_id, "--classifier", "none", "--encoder", "none"),
        *("--detector", "gt"),
    )
    assert got == cli
    assert zoo_spec(algo, {}, env_id) == _cli("--algo", algo, "--env", env_id)


def test_make_spec_takes_the_config_then_params_then_flags() -> None:
    spec = make_spec(params={"n_steps": 7, "n_envs": 3}, n_envs=5)
    assert spec.hyperparams["n_steps"] == 7 and spec.n_envs == 5
    assert spec.n_timesteps == 1_000_000  # the shipped a2c.yml's
    assert spec.policy_kwargs.startswith("dict(optimizer_class=th.optim.Adam")


# ---------------------------------------------------- training unchanged by the refactor
#: train/* values (every TensorBoard point) and fingerprints of the saved final policy, made by
#: the code BEFORE the run spec existed (commit 02ba87f's train.py), on a tiny dataset built with
#: ``python -m affnav_sb3.collect --preset tiny --workers 2`` with the graph and affordance list
#: below, by reading the run's TensorBoard events and ``final_model.zip``'s ``policy.pth``
#: exactly as :func:`_measure` does. Two runs gave identical numbers. Only a change meant to
#: alter training (the env, the extractor, SB3) may change them, and must say so.
EXPECTED = {
    "a2c_omg": {
        # max_grad_norm:0.5: the a2c.yml default before it became SAVN's 100 (issue 21), which
        # is meant to alter training; the numbers pin everything else.
        "argv": [
            "--algo",
            "a2c",
            "--extractor",
            "omg",
            "--log-interval",
            "1",
            "--seed",
            "3",
            "max_grad_norm:0.5",
        ],
        "losses": {
            "train/entropy_loss": [-1.7911735, -1.7912235, -1.791291],
            "train/explained_variance": [-0.0002455, 0.0727105, 0.0016234],
            "train/learning_rate": [0.0001, 0.0001, 0.0001],
            "train/policy_loss": [1.2848477, -0.0607971, 1.7050997],
            "train/value_loss": [2.8424625, 0.0016093, 3.9786398],
        },
        "n_params": 7786284,
        "sum": 681.0047305231992,
        "sum_sq": 26870.20353093139,
        "weighted": 75.17922261763698,
    },
    "ppo_rgb": {
        "argv": ["--algo", "ppo", "--extractor", "rgb", "--seed", "5", "batch_size:32"],
        "losses": {
            "train/approx_kl": [0.0027053, 0.0026632, 0.0079899],
            "train/clip_fraction": [0.0, 0.0, 0.0390625],
            "train/clip_range": [0.2, 0.2, 0.2],
            "train/entropy_loss": [-1.7905931, -1.7859578, -1.7693967],
            "train/explained_variance": [0.093796, -0.0446936, -0.0244482],
            "train/learning_rate": [0.00025, 0.00025, 0.00025],
            "train/loss": [-0.0771865, -0.066719, -0.0965257],
            "train/policy_gradient_loss": [-0.030166, -0.0233511, -0.0384145],
            "train/value_loss": [0.0003758, 0.0006802, 0.0008287],
        },
        "n_params": 5167452,
        "sum": 568.8206546993207,
        "sum_sq": 13870.566779781118,
        "weighted": 16.563205469115317,
    },
}
EXPECTED_DATASET = {
    "graph_sha256": "fe270880a7266f199a2b71957494d364a4b399f817b350b28154e24c229ee80f",
    "affordances_sha256": "f5121b289e09d795e9e0fc55d206d69c3c976d96bd9a2f22bda5c87bd15e2620",
}
COMMON = ["--classifier", "none", "--encoder", "none", "--features", "live", "--detector", "gt"]
COMMON += ["-n", "128", "--n-envs", "2", "--eval-freq", "32", "--eval-episodes", "2"]
COMMON += ["--save-freq", "-1", "--num-threads", "1", "--no-progress", "--dtype", "fp32"]


def _measure(run: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(next((run / "tb").iterdir())))
    acc.Reload()
    losses = {
        t: [round(float(s.value), 7) for s in acc.Scalars(t)]
        for t in acc.Tags()["scalars"]
        if t.startswith("train/")
    }
    with zipfile.ZipFile(run / "final_model.zip") as z:
        sd = th.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    vec = th.cat([v.double().reshape(-1) for _, v in sorted(sd.items())]).numpy()
    weights = np.sin(np.arange(len(vec)))
    return {
        "losses": losses,
        "n_params": len(vec),
        "sum": float(vec.sum()),
        "sum_sq": float((vec**2).sum()),
        "weighted": float((vec * weights).sum()),
    }


@pytest.mark.parametrize("case", list(EXPECTED))
def test_training_is_unchanged_by_the_spec(case: str, tiny_dataset, tmp_path) -> None:
    ident = dataset_identity(tiny_dataset)
    for key, value in EXPECTED_DATASET.items():
        assert ident[key] == value, f"the tiny dataset changed ({key}); the numbers are for another"
    argv = [a for a in EXPECTED[case]["argv"] if ":" not in a]
    params = ["n_steps:16"] + [a for a in EXPECTED[case]["argv"] if ":" in a]
    args = ["--dataset", str(tiny_dataset), "-f", str(tmp_path), *COMMON, *argv, "-params"]
    run = Path(train(build_parser().parse_args(args + params))["run"])
    got, want = _measure(run), EXPECTED[case]
    assert got["losses"].keys() == want["losses"].keys()
    for tag, values in want["losses"].items():
        # Another CPU (AMD EPYC here; the numbers were made on an Intel Xeon) sums in another
        # SIMD order: explained variance moved by 8e-7. A change to training moves it by 1e-3.
        assert got["losses"][tag] == pytest.approx(values, rel=1e-4, abs=1e-6), tag
    assert got["n_params"] == want["n_params"]
    for key in ("sum", "sum_sq", "weighted"):
        assert got[key] == pytest.approx(want[key], rel=1e-4), key  # (the other CPU: 2e-5)


@pytest.mark.parametrize(
    "argv, policy, bf16, adam",
    [
        ([], "AffNavPolicy", False, True),  # auto keeps the default run in fp32 (AUTO_PICKS_BF16)
        (["--dtype", "fp32"], "AffNavPolicy", False, True),
        (["--dtype", "bf16"], "AffNavPolicy", True, True),
        (["--algo", "ppo"], "AffNavPolicy", False, False),  # ppo.yml keeps SB3's optimiser
        (["--algo", "recurrent_ppo"], "MultiInputLstmPolicy", None, False),
    ],
)
def test_the_policy_follows_the_spec(argv: list[str], policy: str, bf16, adam: bool) -> None:
    from affnav_sb3.train import policy_of

    cls, kwargs = policy_of(_cli(*argv), {"features_extractor_kwargs": {}})
    assert getattr(cls, "__name__", cls) == policy
    assert kwargs.get("bf16") is bf16
    # a2c.yml's Adam (SAVN's optimiser) reaches the policy; the PPO configs set none.
    assert kwargs.get("optimizer_class") is (th.optim.Adam if adam else None)

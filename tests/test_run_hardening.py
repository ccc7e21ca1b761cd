"""The run layer under a hostile but fair user: run folders that cannot collide, frozen
checkpoints checked against their SHA-256 records, strict values, and files that do not parse
on ``--resume``, each refused in one line that names the file or the flag."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from affnav_sb3 import run_folder
from affnav_sb3.callbacks import checkpoints
from affnav_sb3.models import UsageError
from affnav_sb3.perception.manipulation import ManipulationClassifier, save_atomic, save_classifier
from affnav_sb3.resolve import FROZEN_FILES, detector_setup, preflight, record_path, resolve_frozen
from affnav_sb3.train import build_parser, main, spec_from_args

ENV = "AffNav/AffordanceNav-v0"
RUN = "AffNav-AffordanceNav-v0"
TINY_RUN = ["--classifier", "none", "--encoder", "none", "--features", "live", "--detector", "gt"]
TINY_RUN += ["--n-envs", "2", "--eval-episodes", "2", "--no-progress", "--num-threads", "1"]
TINY_RUN += ["--dtype", "fp32", "-params", "n_steps:16"]


def _error(argv: list[str], capsys) -> str:
    """The CLI's exit message (``error: ...`` lines), run in this process."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert isinstance(e.value.code, str), e.value.code
    return e.value.code


# ------------------------------------------------------------------------- run folders
CLAIM = """
import sys
from affnav_sb3.run_folder import claim
folder = claim(sys.argv[1], "a2c", "AffNav/AffordanceNav-v0")
print(folder.path.name, flush=True)
sys.stdin.readline()
"""


def test_runs_started_together_claim_distinct_folders(tmp_path: Path) -> None:
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CLAIM, str(tmp_path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for _ in range(6)
    ]
    names = [p.stdout.readline().strip() for p in procs]
    for p in procs:
        p.communicate("\n", timeout=60)
    assert sorted(names) == [f"{RUN}_{n}" for n in range(1, 7)]


def test_a_leftover_folder_is_reused_and_a_live_or_full_one_is_not(tmp_path: Path) -> None:
    base = tmp_path / "a2c"
    left, live, full = (base / f"{RUN}_{n}" for n in (1, 2, 3))
    for folder in (left, live, full):
        folder.mkdir(parents=True)
    (left / "config.yml").write_text("killed before its first step\n")
    holder = run_folder._try_lock(live)  # a run that is still resolving its networks
    (full / "checkpoints").mkdir()
    first = run_folder.claim(tmp_path, "a2c", ENV)
    assert first.path == left and not (left / "config.yml").exists()
    second = run_folder.claim(tmp_path, "a2c", ENV)
    assert second.path == base / f"{RUN}_4"
    with pytest.raises(UsageError, match="is in use by another run"):
        run_folder.latest(tmp_path, "a2c", ENV)
    first.release()
    second.release()
    holder.close()
    assert run_folder.latest(tmp_path, "a2c", ENV).path == base / f"{RUN}_4"


def test_two_train_processes_with_one_log_folder_keep_their_runs_apart(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    argv = [sys.executable, "-m", "affnav_sb3.train", "--dataset", str(tiny_dataset)]
    argv += ["-f", str(tmp_path), "-n", "32", "--eval-freq", "-1", "--save-freq", "16", *TINY_RUN]
    procs = [
        subprocess.Popen(argv + ["--seed", seed], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        for seed in ("0", "7")
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err.decode()[-2000:]
    runs = sorted((tmp_path / "a2c").glob(f"{RUN}_*"))
    assert len(runs) == 2
    seeds = {yaml.safe_load((r / "config.yml").read_text())["spec"]["seed"]: r for r in runs}
    assert set(seeds) == {0, 7}
    for seed, r in seeds.items():
        assert yaml.safe_load((r / "result.json").read_text())["run"] == str(r)
        assert len(list((r / "checkpoints").glob("*.zip"))) == 2, seed  # steps 16 and 32


# --------------------------------------------------------------------- checksum records
def _network(path: Path, which: str) -> Path:
    if which in ("classifier", "encoder"):
        task = "manipulation" if which == "classifier" else "object_types"
        save_classifier(ManipulationClassifier(3, width=0.125, task=task), path)
    else:  # the record is the same for every network's file
        import torch as th

        save_atomic({"format": which, "state_dict": {"w": th.arange(4096.0)}}, path)
    return path


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 4] = bytes(b ^ 0xFF for b in data[mid : mid + 4])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("which", ["classifier", "encoder", "landscape", "detector"])
def test_a_corrupt_frozen_checkpoint_is_refused(which: str, tmp_path: Path) -> None:
    path = _network(tmp_path / FROZEN_FILES[which], which)
    assert record_path(path).read_text().split()[1] == path.name  # written with it

    def reuse():
        if which == "detector":
            return detector_setup("auto", tmp_path, progress=False)
        return resolve_frozen(which, "auto", tmp_path, progress=False)

    if which != "detector":  # (the detector's rows would be stored next)
        assert reuse() == str(path.resolve())
    _flip(path)
    with pytest.raises(UsageError) as e:
        reuse()
    message = str(e.value)
    assert f"{path} does not match its SHA-256 record" in message
    assert "retrain it with: python -m affnav_sb3.perception.train_" in message


def test_a_checkpoint_without_a_record_is_accepted(tmp_path: Path) -> None:
    path = _network(tmp_path / FROZEN_FILES["classifier"], "classifier")
    record_path(path).unlink()
    assert resolve_frozen("classifier", "auto", tmp_path) == str(path.resolve())


@pytest.mark.parametrize(
    "flag, given, message",
    [
        ("--encoder", "classifier", "holds the classifier (task 'manipulation'), not the encoder"),
        ("--classifier", "encoder", "holds the encoder (task 'object_types'), not the classifier"),
    ],
)
def test_a_checkpoint_of_the_wrong_kind_is_refused(flag, given, message, tmp_path) -> None:
    path = _network(tmp_path / f"{given}.pt", given)
    spec = spec_from_args(build_parser().parse_args([flag, str(path)]))
    with pytest.raises(UsageError, match=message.replace("(", r"\(").replace(")", r"\)")):
        preflight(spec)


# ---------------------------------------------------------------- values and folders
def _bad_conf(tmp_path: Path, entry: str) -> list[str]:
    conf = tmp_path / "hp.yml"
    conf.write_text(f"AffNav/AffordanceNav-v0:\n  learning_rate: 0.001\n  {entry}\n")
    return ["-conf", str(conf)]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["-params", "n_timesteps:-5"], "hyperparameter n_timesteps: -5 must be an integer"),
        (["-params", "n_envs:0"], "hyperparameter n_envs: 0 must be an integer >= 1"),
        (["-params", "n_envs:-3"], "hyperparameter n_envs: -3 must be an integer >= 1"),
        (["--env-kwargs", "bogus:1"], "unknown --env-kwargs key 'bogus'; valid: "),
        (["--seed", "-1"], "--seed -1: must be an integer in [0, 2**32)"),
        (["-tb", "FILE"], "-tb FILE: is a file; give a folder"),
        ("policy_kwargs: 5", "policy_kwargs 5: must be a mapping or a string"),
        ("n_steps: 2.5", "hyperparameter n_steps: 2.5 is not an integer (in "),
        ('policy_kwargs: "dict(net_arch=\\"bogus\\")"', "policy_kwargs net_arch 'bogus'"),
        ("n_envs: twelve", "hyperparameter n_envs: 'twelve' must be an integer >= 1 (in "),
    ],
)
def test_bad_values_are_one_line(extra, message, tiny_dataset, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("")
    extra = _bad_conf(tmp_path, extra) if isinstance(extra, str) else extra
    out = _error(["--dataset", str(tiny_dataset), "-f", str(tmp_path), *extra], capsys)
    (line,) = out.splitlines()
    assert line.startswith("error: " + message), line
    assert not list(tmp_path.glob("a2c/*")), "a run folder was claimed for a refused command"


def test_no_eval_prints_only_paths_that_exist(tiny_dataset, tmp_path, capsys) -> None:
    main(
        ["--dataset", str(tiny_dataset), "-f", str(tmp_path), "-n", "32", "--eval-freq", "-1"]
        + TINY_RUN
    )
    out = capsys.readouterr().out
    assert "best val SR -1" not in out and "no val evaluation ran" in out
    paths = [w for w in out.split() if w.endswith(".zip")]
    assert paths and all(Path(p).is_file() for p in paths), out


# --------------------------------------------------------------------------- resume
@pytest.fixture(scope="module")
def stopped_run(tiny_dataset: Path, tmp_path_factory) -> tuple[Path, list[str]]:
    """A finished 64-step OMG run with checkpoints (a resume continues it to more steps)."""
    logs = tmp_path_factory.mktemp("stopped")
    argv = ["--dataset", str(tiny_dataset), "-n", "64", "--eval-freq", "32", "--save-freq", "32"]
    main([*argv, "-f", str(logs), *TINY_RUN])
    return logs, argv + TINY_RUN


def _copy(stopped_run, tmp_path: Path) -> tuple[Path, Path, list[str]]:
    logs, argv = stopped_run
    shutil.copytree(logs, tmp_path / "logs")
    return tmp_path / "logs", tmp_path / "logs" / "a2c" / f"{RUN}_1", argv


def test_resume_with_a_conflicting_flag_is_refused(stopped_run, tmp_path, capsys) -> None:
    logs, run, argv = _copy(stopped_run, tmp_path)
    out = _error([*argv, "-f", str(logs), "--resume", "--extractor", "rgb"], capsys)
    assert out == (
        f"error: --resume: {run} was started with --extractor omg; pass that, not --extractor rgb"
    )


def _truncate(run: Path) -> Path:
    config = run / "config.yml"
    config.write_text(config.read_text()[:200])
    return config


def _corrupt_evaluations(run: Path) -> Path:
    path = run / "evaluations.npz"
    path.write_bytes(path.read_bytes()[:100])
    return path


def _damage_checkpoint(run: Path) -> Path:
    path = max(run.glob("checkpoints/*.zip"), key=lambda p: int(p.stem.split("_")[1]))
    data = bytearray(path.read_bytes())
    data[-60:] = b"\0" * 60  # the zip's central directory
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize(
    "damage, message",
    [
        (_truncate, "holds no run spec|does not parse|missing fields"),
        (_corrupt_evaluations, "does not parse .*; delete it to resume without the val curve"),
        (_damage_checkpoint, "does not load .*; delete it to resume from the checkpoint before"),
    ],
)
def test_resume_names_the_file_that_does_not_parse(damage, message, stopped_run, tmp_path, capsys):
    import re

    logs, run, argv = _copy(stopped_run, tmp_path)
    path = damage(run)
    out = _error([*argv, "-n", "96", "-f", str(logs), "--resume"], capsys)
    (line,) = out.splitlines()
    assert str(path) in line and re.search(message, line), line


def test_resume_continues_with_a_longer_budget(stopped_run, tmp_path, capsys) -> None:
    logs, run, argv = _copy(stopped_run, tmp_path)
    assert [p.name for p in checkpoints(run)] == [
        "model_32_steps.zip",
        "model_64_steps.zip",
    ]
    resume = ["-n", "96", "-f", str(logs), "--resume", "--stop-when-flat", "2"]
    main([*argv, *resume, "--keep-checkpoints", "1"])
    evals = np.load(run / "evaluations.npz")
    assert evals["timesteps"][-1] == 96 and len(list((logs / "a2c").iterdir())) == 1
    assert [p.name for p in checkpoints(run)] == ["model_96_steps.zip"]  # the newest one
    # config.yml says how the run was trained: the new budget and rule, and the stretch.
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["spec"]["n_timesteps"] == 96 and config["spec"]["stop_when_flat"] == 2.0
    (stretch,) = config["resumed"]
    assert stretch["at_step"] == 64
    assert stretch["changed"] == {
        "n_timesteps": [64, 96],
        "stop_when_flat": [0.0, 2.0],
        "keep_checkpoints": [0, 1],
    }
    before = (run / "config.yml").read_bytes()
    main([*argv, "-f", str(logs), "--resume"])  # -n 64, already reached: trains nothing
    assert (run / "config.yml").read_bytes() == before


def test_resume_finds_its_detector_at_a_new_path_by_sha256(tiny_dataset, tmp_path, capsys):
    """Issue 22 case 8: a run started with --detector PATH resumes with the same checkpoint at
    another path (the dataset moved); another checkpoint there is still refused."""
    old, new = tmp_path / "old", tmp_path / "new"
    for folder in (old, new):
        folder.mkdir()
        for name in ("detector.pt", "detector.pt.sha256"):
            shutil.copy(tiny_dataset / name, folder / name)
    logs = tmp_path / "logs"
    untrained = TINY_RUN[: TINY_RUN.index("--detector")] + TINY_RUN[TINY_RUN.index("gt") + 1 :]
    argv = ["--dataset", str(tiny_dataset), "--eval-freq", "32", "--save-freq", "32"]
    argv += ["-f", str(logs), *untrained[:-2]]  # -params n_steps:16 goes last

    def train_with(detector: Path, steps: int, *extra: str) -> list[str]:
        return [*argv, "--detector", str(detector), "-n", str(steps), *extra, *untrained[-2:]]

    main(train_with(old / "detector.pt", 64))
    shutil.rmtree(old)  # moved
    main(train_with(new / "detector.pt", 96, "--resume"))
    run = logs / "a2c" / f"{RUN}_1"
    assert np.load(run / "evaluations.npz")["timesteps"][-1] == 96
    other = tmp_path / "other.pt"
    other.write_bytes((new / "detector.pt").read_bytes() + b"x")
    out = _error(train_with(other, 128, "--resume"), capsys)
    assert "was started with --detector" in out and str(other) in out


# --------------------------------------------------------------------------- rl_zoo3
@pytest.mark.parametrize(
    "env, message",
    [
        ({"AFFNAV_DETECTOR": "bogus"}, "$AFFNAV_DETECTOR=bogus: no such file"),
        ({"AFFNAV_CLASSIFIER": "/nope.pt"}, "$AFFNAV_CLASSIFIER=/nope.pt: no such file"),
        ({"AFFNAV_ENCODER": ""}, "$AFFNAV_ENCODER=''"),
    ],
)
def test_zoo_refuses_bad_environment_variables_before_building(env, message, monkeypatch):
    import affnav_sb3.zoo as zoo

    def built(*_a, **_k):
        raise AssertionError("something was resolved before the variables were checked")

    monkeypatch.setattr(zoo, "resolve", built)
    for var in zoo.ENV_VARS:
        monkeypatch.delenv(var, raising=False)
    for var, value in env.items():
        monkeypatch.setenv(var, value)
    with pytest.raises(SystemExit) as e:
        zoo.zoo_hyperparams("a2c")
    assert str(e.value.code).startswith("error: " + message), e.value.code
    with pytest.raises(SystemExit) as e:  # an entry, read by rl_zoo3, checks them again first
        zoo.ZooHyperparams("a2c")["AffNav/AffordanceNav-128-v0"]
    assert str(e.value.code).startswith("error: " + message), e.value.code


# ---------------------------------------------------------------------- moved dataset
def test_a_models_detector_is_found_by_its_sha256_in_a_moved_dataset(tmp_path: Path) -> None:
    from affnav_sb3.dataset.learned_detections import checkpoint_sha
    from affnav_sb3.resolve import relocate_detector

    old = _network(tmp_path / "old" / "detector.pt", "detector")
    sha = checkpoint_sha(old)
    recorded = {"detector": "learned", "detector_checkpoint": str(old)}
    new = tmp_path / "new"
    shutil.copytree(old.parent, new)
    shutil.rmtree(old.parent)
    got = relocate_detector(recorded, new, sha)
    assert got == {"detector": "learned", "detector_checkpoint": str(new / "detector.pt")}
    assert relocate_detector({"detector": "gt"}, new, None) == {"detector": "gt"}
    (new / "detector.pt").unlink()
    with pytest.raises(UsageError, match=f"the model's detector \\(SHA-256 {sha[:12]}.* is not in"):
        relocate_detector(recorded, new, sha)


@pytest.mark.parametrize(
    "preset, which, flags",
    [
        ("tiny", "classifier", ["--epochs", "1", "--train-frames", "960", "--val-frames", "240"]),
        ("tiny", "encoder", ["--epochs", "1", "--train-frames", "960", "--val-frames", "240"]),
        ("tiny", "landscape", ["--epochs", "1", "--frames", "480", "--val-frames", "120"]),
        (
            "tiny",
            "detector",
            ["--backbone", "none", "--train-frames", "96", "--val-frames", "48"]
            + ["--epochs", "1"],
        ),
        # Every other preset trains on the trainers' defaults, as its committed networks were.
        *((p, w, []) for p in ("small", "bench", "full") for w in ("classifier", "encoder")),
        ("bench", "landscape", []),
        ("bench", "detector", []),
    ],
)
def test_auto_budget_is_the_presets_entry(preset, which, flags, tmp_path: Path) -> None:
    from affnav_sb3.configs import frozen_budget

    (tmp_path / "manifest.json").write_text(json.dumps({"preset": preset}))
    assert frozen_budget(which, tmp_path) == flags

"""The wheel (issue 9): build it, install it into a temporary venv, and from a folder outside the
checkout run a tiny train with the shipped default hyperparameters, an rl_zoo3 train through the
config that ships in the package, and an evaluate of the trained models.

Installing every dependency into a fresh venv would need the network, so the temporary venv gets
only the wheel (``pip install --no-deps``) and sees the running interpreter's site-packages through
a plain path line in a ``.pth`` file, after its own. A plain path line does not run the ``.pth``
files of that folder, so an editable install of this checkout (its ``__editable__*.pth`` finder)
stays inert; each subprocess asserts that ``affnav_sb3`` is the wheel's copy.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
ENV_ID = "AffNav/AffordanceNav-v0"
RUN = "AffNav-AffordanceNav-v0_1"
TIMEOUT = 300


def _run(cmd, cwd, env, timeout=TIMEOUT):
    out = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, (
        f"{' '.join(map(str, cmd))} exited {out.returncode}\n"
        f"--- stdout (tail)\n{out.stdout[-4000:]}\n--- stderr (tail)\n{out.stderr[-8000:]}"
    )
    return out


def _outside(path: Path) -> Path:
    path = path.resolve()
    assert not path.is_relative_to(REPO.resolve()), f"{path} is inside the checkout {REPO}"
    return path


def _base_site_dirs() -> list[str]:
    """The running interpreter's site-packages (where the dependencies are installed)."""
    dirs = [*site.getsitepackages(), sysconfig.get_path("purelib"), sysconfig.get_path("platlib")]
    return list(dict.fromkeys(d for d in dirs if Path(d).is_dir()))


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory):
    """``(python, site_packages, wheel)`` of a temporary venv holding only the built wheel."""
    work = _outside(tmp_path_factory.mktemp("wheel"))
    # Build from a copy of the sources: an in-tree build would leave build/ in the checkout, and
    # a stale build/lib could put files that no longer exist into the wheel.
    src = work / "src"
    src.mkdir()
    for p in REPO.iterdir():
        if p.is_file():
            shutil.copy2(p, src / p.name)
    shutil.copytree(
        REPO / "affnav_sb3",
        src / "affnav_sb3",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"),
    )
    dist = work / "dist"
    _run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation"]
        + ["-w", dist, src],
        cwd=work,
        env=os.environ.copy(),
    )
    (wheel,) = dist.glob("affnav_sb3-*.whl")

    venv = work / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=work, env=os.environ.copy())
    python = venv / "bin" / "python"
    _run(
        [sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps"]
        + ["--no-index", wheel],
        cwd=work,
        env=os.environ.copy(),
    )
    out = _run(
        [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        cwd=work,
        env=os.environ.copy(),
    )
    site_packages = Path(out.stdout.strip())
    assert (site_packages / "affnav_sb3" / "__init__.py").is_file()
    # Written after the install, so that pip did not see this checkout's installed copy.
    base = [d for d in _base_site_dirs() if Path(d).resolve() != site_packages.resolve()]
    (site_packages / "zz_affnav_test_base_site.pth").write_text("\n".join(base) + "\n")
    return python, site_packages, wheel


@pytest.fixture
def outside_env(tmp_path, tiny_dataset):
    """A cwd outside the checkout and an environment whose default ``small`` dataset is tiny."""
    cwd = _outside(tmp_path / "cwd")
    cwd.mkdir()
    home = tmp_path / "affnav_home"
    home.mkdir()
    (home / "small").symlink_to(Path(tiny_dataset).resolve(), target_is_directory=True)
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV")
    }
    env.update(
        OMP_NUM_THREADS="1",
        PYTHONNOUSERSITE="1",
        MPLBACKEND="Agg",
        AFFNAV_HOME=str(home),
        AFFNAV_CLASSIFIER="none",
        AFFNAV_ENCODER="none",
    )
    return cwd, env


def _package_files() -> set[str]:
    """The package's files that must ship: those git tracks, or, where git cannot say (not a
    checkout, or a repository git refuses to read), every file of the source tree but bytecode."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "affnav_sb3"], cwd=REPO, capture_output=True, text=True, timeout=60
        )
        if out.returncode == 0 and out.stdout.strip():
            return {f for f in out.stdout.split() if (REPO / f).is_file()}
    except (OSError, subprocess.TimeoutExpired):
        pass
    return {
        str(f.relative_to(REPO))
        for f in (REPO / "affnav_sb3").rglob("*")
        if f.is_file() and "__pycache__" not in f.parts and f.suffix != ".pyc"
    }


def test_wheel_train_zoo_evaluate_outside_checkout(wheel_venv, outside_env, tiny_dataset):
    python, site_packages, wheel = wheel_venv
    cwd, env = outside_env
    pkg = site_packages / "affnav_sb3"

    # Every file the repository tracks in the package ships in the wheel (package-data).
    missing = sorted(f for f in _package_files() if not (site_packages / f).is_file())
    assert not missing, f"{wheel.name} lacks {missing}; add them to package-data"

    # The subprocesses import the wheel's copy, not this checkout's (editable or on sys.path).
    probe = (
        "import json, affnav_sb3, affnav_sb3.train as t, affnav_sb3.configs.a2c_omg as c, "
        "rl_zoo3, stable_baselines3, torch\n"
        "print(json.dumps({'pkg': affnav_sb3.__file__, 'config_dir': str(t.CONFIG_DIR), "
        "'conf': c.__file__}))"
    )
    where = json.loads(_run([python, "-c", probe], cwd, env).stdout.strip().splitlines()[-1])
    for key, path in where.items():
        assert Path(path).resolve().is_relative_to(pkg.resolve()), (key, path, pkg)

    # (1) The package's own trainer with the hyperparameters shipped in affnav_sb3/configs/a2c.yml.
    train_logs = cwd / "logs_train"
    _run(
        [python, "-m", "affnav_sb3.train", "--algo", "a2c", "--dataset", tiny_dataset]
        + ["--classifier", "none", "--encoder", "none", "--features", "live"]
        + ["-n", "64", "--n-envs", "2", "--eval-freq", "-1", "--save-freq", "-1"]
        + ["--num-threads", "1"]
        + ["-params", "n_steps:16", "--no-progress", "-f", train_logs],
        cwd,
        env,
    )
    run = train_logs / "a2c" / RUN
    model = run / "final_model.zip"
    assert model.is_file(), sorted(p.name for p in run.iterdir())
    config_text = (run / "config.yml").read_text()
    assert str(REPO.resolve()) not in config_text, "the run's config points into the checkout"
    shipped = yaml.safe_load((pkg / "configs" / "a2c.yml").read_text())[ENV_ID]
    used = yaml.safe_load(config_text).get("hyperparams", {})
    assert "learning_rate" in used, used
    for key in set(used) & set(shipped) - {"n_steps", "n_envs", "n_timesteps"}:
        assert used[key] == shipped[key], (key, used[key], shipped[key])
    assert used["n_steps"] == 16

    # (2) rl_zoo3 through the config module that ships in the package (default dataset: small).
    zoo_logs = cwd / "logs_zoo"
    _run(
        [python, "-m", "rl_zoo3.train", "--algo", "a2c", "--env", ENV_ID]
        + ["--gym-packages", "affnav_sb3", "-conf", "affnav_sb3.configs.a2c_omg"]
        + ["-n", "64", "--eval-freq", "-1", "--save-freq", "-1", "--seed", "0"]
        + ["--num-threads", "1"]
        + ["-params", "n_envs:2", "n_steps:16", "-f", zoo_logs],
        cwd,
        env,
    )
    zoo_model = zoo_logs / "a2c" / RUN / "AffNav-AffordanceNav-v0.zip"
    assert zoo_model.is_file(), sorted(str(p) for p in zoo_logs.rglob("*"))

    # (3) evaluate the trained models on val.
    for name, agent in [("train", model), ("zoo", zoo_model)]:
        out = cwd / f"eval_{name}"
        _run(
            [python, "-m", "affnav_sb3.evaluate", "--agent", agent, "--split", "val"]
            + ["--episodes", "2", "--dataset", tiny_dataset, "--out", out],
            cwd,
            env,
        )
        results = json.loads((out / "results.json").read_text())
        assert results["split"] == "val"
        assert len(results["episodes"]) == 2, results["episodes"]

    # (4) the comparison's command starts from the wheel's package (``__main__``).
    usage = _run([python, "-m", "affnav_sb3.experiments", "--help"], cwd, env).stdout
    assert "--protocol" in usage and "python -m affnav_sb3.experiments" in usage, usage

"""scripts/n_envs_curves.py on hand-made runs: curves cut at --steps, the reference's spread,
and a series whose runs trained with other envs refused."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from affnav_sb3.spec import make_spec

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("n_envs_curves", REPO / "scripts/n_envs_curves.py")
n_envs_curves = importlib.util.module_from_spec(spec)
spec.loader.exec_module(n_envs_curves)


def _runs(
    folder: Path,
    n_envs: int,
    curves: list[list[float]],
    every: int = 100_000,
    record: bool = True,
    algo: str | None = None,
    name: str = "Ours_ALL_learned",
) -> Path:
    """Run JSONs evaluated every ``every`` steps rounded down to whole vec steps, as train
    does; ``record``: the JSON holds its n_envs (else only config.yml says it); ``algo``: its
    learner (None: not recorded, as before ``experiments --algo``); ``name``: the runs' file
    name before ``_s{seed}``."""
    for seed, sr in enumerate(curves):
        steps = [(i + 1) * (every // n_envs) * n_envs for i in range(len(sr))]
        run = {"curve": {"timesteps": steps, "success_rate": sr}, "env_steps_per_s": 1500.0}
        run |= {"n_envs": n_envs} if record else {}
        run |= {"algo": algo} if algo else {}
        (folder / "runs").mkdir(parents=True, exist_ok=True)
        (folder / "runs" / f"{name}_s{seed}.json").write_text(json.dumps(run))
    return folder


def test_curves_are_cut_and_set_against_the_reference_spread(tmp_path: Path) -> None:
    # The reference: 3 seeds, 3 evaluations, the last beyond --steps (a longer run).
    ref = _runs(tmp_path / "12", 12, [[0.1, 0.3, 0.9], [0.2, 0.4, 0.9], [0.3, 0.5, 0.9]])
    # Mean 0.25 (within 0.1-0.3), then 0.7 (above 0.3-0.5); its steps drift from the
    # reference's (99,968 against 99,996) and still count as the same evaluations.
    wide = _runs(tmp_path / "64", 64, [[0.2, 0.6], [0.3, 0.8]])
    # Every 50k steps: only its 100k and 200k evaluations have a reference to compare with.
    often = _runs(tmp_path / "32", 32, [[0.9, 0.2, 0.9, 0.4], [0.9, 0.2, 0.9, 0.4]], 50_000)
    ppo = _runs(tmp_path / "ppo", 64, [[0.4, 0.4], [0.4, 0.6]], algo="ppo")
    out = tmp_path / "out"
    series = [f"12={ref}", f"64={wide}", f"32={often}", f"ppo:64={ppo}"]
    n_envs_curves.main(["--series", *series, "--steps", "200000", "--out", str(out)])
    summary = json.loads((out / "n_envs_curves.json").read_text())["summary"]
    assert summary["12"]["timesteps"] == [99_996, 199_992]  # cut at 200k
    assert summary["64"]["timesteps"] == [99_968, 199_936]
    assert summary["64"]["within_reference_spread"] == [True, False]
    assert summary["32"]["within_reference_spread"] == [None, True, None, True]
    assert summary["64"]["mean"] == pytest.approx([0.25, 0.7])
    assert summary["64"]["best"] == pytest.approx([0.6, 0.8])
    assert summary["64"]["median_env_steps_per_s"] == 1500.0
    assert summary["ppo:64"]["within_reference_spread"] == [False, True]
    assert (out / "n_envs_curves.png").stat().st_size > 0
    # One reference seed has no spread: nothing is compared.
    one = _runs(tmp_path / "one", 12, [[0.2, 0.4]])
    n_envs_curves.main(["--series", f"12={one}", f"64={wide}", "--out", str(out)])
    summary = json.loads((out / "n_envs_curves.json").read_text())["summary"]
    assert summary["64"]["within_reference_spread"] == [None, None]


def _error(argv: list[str]) -> str:
    cmd = [sys.executable, str(REPO / "scripts/n_envs_curves.py"), *argv]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 1 and p.stderr.count("\n") == 1, p.stderr
    return p.stderr.strip()


def test_bad_series_are_one_line(tmp_path: Path) -> None:
    out = ["--out", str(tmp_path / "o")]
    wrong = _runs(tmp_path / "32", 12, [[0.1]])
    assert _error(["--series", f"32={wrong}", *out]).endswith("trained with 12 envs, not 32")
    # A run JSON without its n_envs is checked against its config.yml.
    old = _runs(tmp_path / "old", 12, [[0.1]], record=False)
    config = old / "logs/Ours_ALL_learned_s0/a2c/AffNav-AffordanceNav-v0_1/config.yml"
    config.parent.mkdir(parents=True)
    spec = make_spec(algo="a2c", n_envs=12, dataset=str(tmp_path))
    config.write_text(yaml.safe_dump({"spec": spec.to_dict()}))
    assert _error(["--series", f"64={old}", *out]).endswith("trained with 12 envs, not 64")
    message = _error(["--series", f"12={old}", f"12={wrong}", *out])
    assert message.endswith("12 envs given twice")
    assert "a folder with runs/" in _error(["--series", str(old), *out])
    # The learner is checked too: runs of PPO are not an A2C series, nor an unknown one's.
    ppo = _runs(tmp_path / "ppo", 64, [[0.1]], algo="ppo")
    assert _error(["--series", f"64={ppo}", *out]).endswith("trained with ppo, not a2c")
    assert _error(["--series", f"ppo:12={wrong}", *out]).endswith("trained with a2c, not ppo")
    assert "unknown algo 'dqn'; valid: a2c" in _error(["--series", f"dqn:64={ppo}", *out])


def _no_curve(folder: Path) -> Path:
    """A run JSON without its val curve (the script's reason to be), beside a good run."""
    _runs(folder, 12, [[0.1]])
    (folder / "runs" / "Ours_ALL_learned_s1.json").write_text(json.dumps({"n_envs": 12}))
    return folder


@pytest.mark.parametrize(
    "steps, make, message",
    [
        ("0", lambda p: _runs(p, 12, [[0.1]]), "--steps 0: must be >= 1"),
        ("-100000", lambda p: _runs(p, 12, [[0.1]]), "--steps -100000: must be >= 1"),
        # Below every run's first evaluation (at 99,996 steps): no curve is left to compare.
        (
            "50000",
            lambda p: _runs(p, 12, [[0.1, 0.2]]),
            "--steps 50000: {p}/runs/Ours_ALL_learned_s0.json has no evaluation by then (its "
            "first is at 99996 steps)",
        ),
        ("200000", _no_curve, "{p}/runs/Ours_ALL_learned_s1.json has no curve"),
    ],
    ids=["zero steps", "negative steps", "before the first evaluation", "no curve"],
)
def test_bad_steps_and_runs_are_one_line(steps, make, message, tmp_path: Path) -> None:
    folder = make(tmp_path / "12")
    out = tmp_path / "out"
    error = _error(["--series", f"12={folder}", "--steps", steps, "--out", str(out)])
    assert error.startswith("error: ") and message.format(p=folder) in error, error
    assert not out.exists()  # nothing written


def test_model_picks_whose_runs_are_read(tmp_path: Path) -> None:
    # One folder holds both models' runs; --model BASELINE reads BASELINE_s*.json only.
    both = _runs(tmp_path / "12", 12, [[0.1, 0.3], [0.3, 0.5]])
    _runs(both, 12, [[0.6, 0.8], [0.8, 1.0]], name="BASELINE")
    out = tmp_path / "out"
    for model, mean in (("Ours(ALL)", [0.2, 0.4]), ("BASELINE", [0.7, 0.9])):
        n_envs_curves.main(["--series", f"12={both}", "--model", model, "--out", str(out)])
        record = json.loads((out / "n_envs_curves.json").read_text())
        assert record["model"] == model
        assert record["summary"]["12"]["mean"] == pytest.approx(mean)
    cmd = [sys.executable, str(REPO / "scripts/n_envs_curves.py"), "--series", f"12={both}"]
    p = subprocess.run([*cmd, "--model", "OMG", "--out", str(out)], capture_output=True, text=True)
    assert p.returncode == 2 and "invalid choice: 'OMG'" in p.stderr

"""scripts/n_envs_curves.py on hand-made runs: curves cut at --steps, the reference's spread,
and a series whose runs trained with other envs refused."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("n_envs_curves", REPO / "scripts/n_envs_curves.py")
n_envs_curves = importlib.util.module_from_spec(spec)
spec.loader.exec_module(n_envs_curves)


def _runs(folder: Path, n_envs: int, curves: list[list[float]], speed: float | None) -> Path:
    for seed, sr in enumerate(curves):
        name = f"Ours_ALL_learned_s{seed}"
        steps = [(i + 1) * (100_000 // n_envs) * n_envs for i in range(len(sr))]
        run = {"curve": {"timesteps": steps, "success_rate": sr}, "env_steps_per_s": speed}
        (folder / "runs").mkdir(parents=True, exist_ok=True)
        (folder / "runs" / f"{name}.json").write_text(json.dumps(run))
        config = folder / "logs" / name / "a2c" / "AffNav-AffordanceNav-v0_1" / "config.yml"
        config.parent.mkdir(parents=True, exist_ok=True)
        config.write_text(f"spec:\n  algo: a2c\n  n_envs: {n_envs}\n  seed: {seed}\n")
    return folder


def test_curves_are_cut_and_set_against_the_reference_spread(tmp_path: Path) -> None:
    # The reference: 3 seeds, 3 evaluations, the last beyond --steps (a longer run).
    ref = _runs(tmp_path / "12", 12, [[0.1, 0.3, 0.9], [0.2, 0.4, 0.9], [0.3, 0.5, 0.9]], None)
    # Mean 0.25 (within 0.1-0.3), then 0.7 (above 0.3-0.5).
    wide = _runs(tmp_path / "64", 64, [[0.2, 0.6], [0.3, 0.8]], 1500.0)
    out = tmp_path / "out"
    argv = ["--series", f"12={ref}", f"64={wide}", "--steps", "200000", "--out", str(out)]
    n_envs_curves.main(argv)
    summary = json.loads((out / "n_envs_curves.json").read_text())["summary"]
    assert summary["12"]["timesteps"] == [99_996, 199_992]  # cut at 200k
    assert summary["12"]["within_reference_spread"] == [True, True]
    assert summary["64"]["within_reference_spread"] == [True, False]
    assert summary["64"]["mean"] == pytest.approx([0.25, 0.7])
    assert summary["64"]["best"] == pytest.approx([0.6, 0.8])
    assert summary["64"]["median_env_steps_per_s"] == 1500.0
    assert summary["12"]["median_env_steps_per_s"] is None  # no speed, no TensorBoard files
    assert (out / "n_envs_curves.png").stat().st_size > 0


def test_a_series_of_other_envs_is_one_line(tmp_path: Path) -> None:
    folder = _runs(tmp_path / "32", 12, [[0.1]], None)
    cmd = [sys.executable, str(REPO / "scripts/n_envs_curves.py"), "--series", f"32={folder}"]
    p = subprocess.run([*cmd, "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert p.returncode == 1 and p.stderr.strip().endswith("did not train with 32 envs")
    assert p.stderr.count("\n") == 1

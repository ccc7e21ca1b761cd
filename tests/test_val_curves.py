"""scripts/val_curves.py on hand-made curves: the windows, the first Cool at 50%, bad input."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

spec = importlib.util.spec_from_file_location(
    "val_curves", Path(__file__).parents[1] / "scripts" / "val_curves.py"
)
val_curves = importlib.util.module_from_spec(spec)
spec.loader.exec_module(val_curves)

#: Evaluations every 100k steps to 5M, then the final one just past it (the converged protocol's).
STEPS = [*range(100_000, 5_000_001, 100_000), 5_000_172]


def _curve() -> dict[str, list[float]]:
    t = np.array(STEPS)
    sr = np.where(t <= 1_000_000, 0.2, np.where(t <= 2_000_000, 0.4, 0.6))
    sr[-1] = 0.99  # the final evaluation: in no window, but the best
    cool = np.where(t >= 700_000, 0.5, 0.1)
    return {"timesteps": STEPS, "success_rate": sr.tolist(), "sr_cool": cool.tolist()}


def test_a_run_record_and_its_training_folder_give_the_same_summary(tmp_path, capsys) -> None:
    (tmp_path / "run.json").write_text(json.dumps({"curve": _curve()}))
    (tmp_path / "train").mkdir()
    np.savez(
        tmp_path / "train" / "evaluations.npz", **{k: np.array(v) for k, v in _curve().items()}
    )
    val_curves.main([str(tmp_path / "run.json"), str(tmp_path / "train")])
    out = json.loads(capsys.readouterr().out)
    record, folder = out[str(tmp_path / "run.json")], out[str(tmp_path / "train")]
    assert record == folder
    assert record["mean_sr"] == {"1-2M": 40.0, "2-3M": 60.0, "3-4M": 60.0, "4-5M": 60.0}
    assert record["first_cool_50"] == 700_000
    assert (record["best_sr"], record["best_step"], record["last_step"]) == (
        99.0,
        5_000_172,
        5_000_172,
    )


def test_a_run_still_training_has_only_its_windows_so_far() -> None:
    curve = {k: np.array(v[:25]) for k, v in _curve().items()}  # to 2.5M
    got = val_curves.summary(curve)
    assert got["mean_sr"] == {"1-2M": 40.0, "2-3M": 60.0, "3-4M": None, "4-5M": None}
    curve["sr_cool"][:] = 0.2
    assert val_curves.summary(curve)["first_cool_50"] is None


@pytest.mark.parametrize(
    "content, message",
    [("{not json", "JSONDecodeError"), ('{"model": "x"}', "KeyError"), (None, "FileNotFoundError")],
)
def test_a_file_without_a_val_curve_is_one_line(content, message, tmp_path) -> None:
    path = tmp_path / "r.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(SystemExit) as e:
        val_curves.main([str(path)])
    assert str(e.value).startswith(f"error: {path}: no val curve ({message}")
    assert "\n" not in str(e.value)


def test_the_mean_over_runs_is_taken_before_rounding(tmp_path, capsys) -> None:
    """Windows of 40.06, 40.06 and 40.0 round to a mean of 40.07 (40.1), but their mean is 40.04."""
    runs = []
    for i, sr_mid in enumerate((0.4006, 0.4006, 0.4)):
        curve = _curve()
        curve["success_rate"] = [
            sr_mid if 1e6 < t <= 2e6 else s for t, s in zip(STEPS, curve["success_rate"])
        ]
        (tmp_path / f"s{i}.json").write_text(json.dumps({"curve": curve}))
        runs.append(str(tmp_path / f"s{i}.json"))
    val_curves.main([*runs, "--mean"])
    out = json.loads(capsys.readouterr().out)
    assert out["mean"] == {
        "runs": 3,
        "mean_sr": {"1-2M": 40.0, "2-3M": 60.0, "3-4M": 60.0, "4-5M": 60.0},
    }
    assert out[runs[0]]["mean_sr"]["1-2M"] == 40.1
    early = {k: np.array(v[:25]) for k, v in _curve().items()}  # one run still training
    assert (
        val_curves.mean_over_runs([early, val_curves.load_curve(Path(runs[1]))])["mean_sr"]["3-4M"]
        is None
    )

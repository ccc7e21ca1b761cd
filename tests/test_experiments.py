"""The experiments command end to end at smoke size: two models, one seed, tables and figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affnav_sb3.experiments import main
from affnav_sb3.metrics import paired_test


def test_smoke_protocol_end_to_end_and_skips_finished_runs(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "exp"
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)]
    argv += ["--detectors", "gt", "learned"]
    argv += ["--tables", "1", "3", "--models", "RANDOM", "BASELINE", "Ours(ALL)"]
    main(argv)
    for name in ("tables.md", "fig5a.png", "fig5b.png", "fig6.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    tables = (out / "tables.md").read_text()
    assert "## Table 1" in tables and "## Table 3" in tables and "paper: Ours(ALL)" in tables
    assert "Paired test, Ours(ALL) − BASELINE" in tables
    # The detector axis: Ours(ALL) once per detector, BASELINE (which reads none) once.
    assert "## Table 4" in tables and "Ours(ALL) with learned detections − BASELINE" in tables
    learned = json.loads((out / "runs" / "Ours_ALL_learned_s0.json").read_text())
    assert learned["detector"] == "learned" and "detector" in learned["frozen_sha256"]
    assert not (out / "runs" / "BASELINE_learned_s0.json").exists()
    run = json.loads((out / "runs" / "Ours_ALL_s0.json").read_text())
    assert len(run["test_sampled"]) == 6 and len(run["test_greedy"]) == 6
    assert run["curve"]["timesteps"] and "sr_heat" in run["curve"]
    before = (out / "runs" / "Ours_ALL_s0.json").stat().st_mtime_ns
    main(argv)  # a finished run (same config hash) is skipped
    assert (out / "runs" / "Ours_ALL_s0.json").stat().st_mtime_ns == before
    # A training folder left by another protocol or version is not resumed: it is trained again.
    logs = out / "logs" / "BASELINE_s0"
    (logs / "config_hash").write_text("another\n")
    (out / "runs" / "BASELINE_s0.json").unlink()
    first = (logs / "a2c/AffNav-AffordanceNav-v0_1/config.yml").stat().st_mtime_ns
    main([*argv[:-3], "BASELINE"])
    assert (logs / "a2c/AffNav-AffordanceNav-v0_1/config.yml").stat().st_mtime_ns != first
    rerun = json.loads((out / "runs" / "BASELINE_s0.json").read_text())
    assert (logs / "config_hash").read_text().strip() == rerun["config_hash"]


def test_paired_test_finds_a_real_difference_and_not_a_null_one():
    rng = np.random.default_rng(0)
    base = [[{"episode_id": k, "success": float(rng.random() < 0.3)} for k in range(300)]]
    better = [
        [{**r, "success": 1.0 if r["episode_id"] % 3 == 0 else r["success"]} for r in base[0]]
    ]
    diff, p, n = paired_test(better, base)
    assert n == 300 and diff > 0 and p < 0.001
    _, p_same, _ = paired_test(base, base)
    assert p_same == pytest.approx(1.0)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--protocol", "huge"], "unknown --protocol 'huge'"),
        (["--tables", "4"], "unknown --tables [4]"),
        (["--models", "DQN"], "unknown --models ['DQN']"),
        (["--seeds", "0"], "--seeds, --workers and --num-threads must be >= 1"),
        (["--detectors", "yolo"], "unknown --detectors ['yolo']; valid: learned, gt, noisy"),
    ],
)
def test_bad_input_is_one_line(flags, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main([*flags, "--out", str(tmp_path)])
    assert str(e.value).startswith("error: " + message)

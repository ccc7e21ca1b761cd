"""scripts/reanalyse_quick_protocol.py: it reproduces the committed clustered tests, and refuses
bad input with one line."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
spec = importlib.util.spec_from_file_location(
    "reanalyse_quick_protocol", ROOT / "scripts" / "reanalyse_quick_protocol.py"
)
reanalyse = importlib.util.module_from_spec(spec)
spec.loader.exec_module(reanalyse)
EPISODES = ROOT / "results" / "experiments" / "test_episodes_v1.json"


def test_it_reproduces_the_committed_clustered_tests(tmp_path):
    # results/experiments/clustered_tests.txt is what the README's quick-protocol p-values cite.
    out = tmp_path / "clustered_tests.txt"
    reanalyse.main(
        ["--runs", str(ROOT / "results/experiments/runs"), "--episodes", str(EPISODES)]
        + ["--out", str(out)]
    )
    assert out.read_text() == (ROOT / "results/experiments/clustered_tests.txt").read_text()


def _runs(folder: Path, names: dict[str, int], **extra) -> Path:
    """Run files with the first ``n`` test records of the committed BASELINE_s0 (with
    ``extra`` fields on each)."""
    records = json.loads((ROOT / "results/experiments/runs/BASELINE_s0.json").read_text())
    folder.mkdir()
    for name, n in names.items():
        recs = [{**r, **extra} for r in records["test_sampled"][:n]]
        (folder / f"{name}.json").write_text(json.dumps({"test_sampled": recs}))
    return folder


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: p / "nowhere", "--runs {p}/nowhere does not exist"),
        (lambda p: _runs(p / "r", {"INTEXP_s0": 1000}), "no BASELINE runs in {p}/r"),
        (lambda p: _runs(p / "r", {"BASELINE_s0": 10}), "has 10 test records, not the 1000"),
        (lambda p: _runs(p / "r", {"BASELINE_s0": 1000}, scene="X"), "not a version-1 run"),
    ],
)
def test_bad_input_is_one_line(make, message, tmp_path, capsys):
    runs = make(tmp_path)
    with pytest.raises(SystemExit):
        reanalyse.main(["--runs", str(runs), "--episodes", str(EPISODES)])
    last = capsys.readouterr().err.strip().splitlines()[-1]  # argparse prints usage first
    assert "error: " in last and message.format(p=tmp_path) in last

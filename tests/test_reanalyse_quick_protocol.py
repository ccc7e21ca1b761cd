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


def _not_a_run(folder: Path) -> Path:
    """A folder whose one run file holds no test records (beside its summary)."""
    folder.mkdir()
    (folder / "BASELINE_s0.json").write_text(json.dumps({"summary": {}}))
    return folder


@pytest.mark.parametrize(
    "make, flags, message",
    [
        (lambda p: p / "nowhere", [], "--runs {p}/nowhere does not exist"),
        (lambda p: _runs(p / "r", {"INTEXP_s0": 1000}), [], "no BASELINE runs in {p}/r"),
        (lambda p: _runs(p / "r", {"BASELINE_s0": 10}), [], "has 10 test records, not the 1000"),
        (lambda p: _runs(p / "r", {"BASELINE_s0": 1000}, scene="X"), [], "not a version-1 run"),
        (lambda p: _not_a_run(p / "r"), [], "{p}/r/BASELINE_s0.json has no test_sampled records"),
        # A run file given as the episodes file.
        (
            lambda p: _runs(p / "r", {"BASELINE_s0": 1000}),
            ["--episodes", "{p}/r/BASELINE_s0.json"],
            "{p}/r/BASELINE_s0.json has no 'episodes' list of [episode id, scene, floorplan]",
        ),
        (
            lambda p: _runs(p / "r", {"BASELINE_s0": 1000, "INTEXP_s0": 1000}),
            ["--out", "{p}/missing/lines.txt"],
            "--out {p}/missing/lines.txt: its folder {p}/missing does not exist",
        ),
    ],
)
def test_bad_input_is_one_line(make, flags, message, tmp_path, capsys):
    runs = make(tmp_path)
    argv = ["--runs", str(runs), "--episodes", str(EPISODES), "--out", str(tmp_path / "lines.txt")]
    with pytest.raises(SystemExit):
        reanalyse.main(argv + [f.format(p=tmp_path) for f in flags])  # a later flag wins
    captured = capsys.readouterr()
    last = captured.err.strip().splitlines()[-1]  # argparse prints usage first
    assert "error: " in last and message.format(p=tmp_path) in last
    assert captured.out == "" and not (tmp_path / "lines.txt").exists()  # no comparison ran

"""scripts/why_cool_fails.py on a smoke-size run of the tiny data: its files, the re-evaluation
of a run from before the end fields, and its bad input."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

from affnav_sb3.experiments import main as experiments

spec = importlib.util.spec_from_file_location(
    "why_cool_fails", Path(__file__).parents[1] / "scripts" / "why_cool_fails.py"
)
why_cool_fails = importlib.util.module_from_spec(spec)
spec.loader.exec_module(why_cool_fails)


@pytest.fixture(scope="module")
def runs(tiny_dataset, tmp_path_factory) -> Path:
    """An experiments ``--out`` with one finished smoke-size BASELINE run (seed 0)."""
    out = tmp_path_factory.mktemp("why_cool") / "exp"
    experiments(
        ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)]
        + ["--models", "BASELINE", "--seeds", "1", "--tables", "1", "--no-figures"]
    )
    return out


def _main(runs: Path, dataset: Path, out: Path, *flags: str) -> dict:
    why_cool_fails.main(
        ["--runs", str(runs), "--dataset", str(dataset), "--out", str(out)]
        + ["--models", "BASELINE", "--train-episodes", "2", *flags]
    )
    return json.loads((out / "summary.json").read_text())


def test_it_counts_the_test_records_and_the_train_episodes_asked_for(runs, tiny_dataset, tmp_path):
    summary = _main(runs, tiny_dataset, tmp_path / "out", "--manipulations", "Cool", "Put")
    test = json.loads((runs / "runs" / "BASELINE_s0.json").read_text())["test_sampled"]
    for m, row in summary["BASELINE"]["test"].items():
        assert row["n"] == sum(r["manipulation"] == m for r in test), m
    train = {m: row["n"] for m, row in summary["BASELINE"]["train scenes"].items()}
    assert train == {"Heat": 0, "Cool": 2, "Wash": 0, "Put": 2, "Store": 0}
    for name in ("outcomes.png", "cool_map.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert not list((tmp_path / "out").glob("*_test.json"))  # the run's records were read


def test_a_run_from_before_the_end_fields_is_evaluated_again(runs, tiny_dataset, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(runs, old)
    path = old / "runs" / "BASELINE_s0.json"
    run = json.loads(path.read_text())
    run["test_sampled"] = [
        {k: v for k, v in r.items() if k != "stopped_by"} for r in run["test_sampled"]
    ]
    path.write_text(json.dumps(run))
    summary = _main(old, tiny_dataset, tmp_path / "out", "--manipulations", "Put")
    again = json.loads((tmp_path / "out" / "BASELINE_s0_test.json").read_text())["test_sampled"]
    n_test = len((tiny_dataset / "episodes" / "test.jsonl").read_text().splitlines())
    assert len(again) == n_test and all("stopped_by" in r for r in again)  # the whole test file
    assert sum(row["n"] for row in summary["BASELINE"]["test"].values()) == n_test


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--models", "Ours(ALL)"], "no finished run of Ours(ALL) seed 0"),
        (["--models", "RANDOM"], "argument --models: invalid choice: 'RANDOM'"),
        (["--seed", "1"], "no finished run of BASELINE seed 1"),
        (["--manipulations", "Boil"], "argument --manipulations: invalid choice: 'Boil'"),
        (["--train-episodes", "0"], "--train-episodes must be >= 1, got 0"),
        (["--dataset", "nowhere"], "no dataset at nowhere"),
    ],
)
def test_bad_input_is_one_line_before_any_work(
    flags, message, runs, tiny_dataset, tmp_path, capsys
):
    out = tmp_path / "out"
    argv = ["--runs", str(runs), "--dataset", str(tiny_dataset), "--out", str(out)]
    with pytest.raises(SystemExit):
        why_cool_fails.main([*argv, "--models", "BASELINE", *flags])
    assert f"error: {message}" in capsys.readouterr().err
    assert not out.exists()


def test_seed_picks_the_run_read_and_seeds_the_train_episodes(tmp_path, monkeypatch):
    # Hand-made runs of BASELINE, seeds 0 and 1, and spies for the work: no training here.
    runs = tmp_path / "exp"
    (runs / "runs").mkdir(parents=True)
    ends = {0: {"manipulation": "Put", "success": True, "stopped_by": "done"},
            1: {"manipulation": "Cool", "success": False, "stopped_by": "max_steps"}}  # fmt: skip
    for seed, record in ends.items():
        (runs / "runs" / f"BASELINE_s{seed}.json").write_text(
            json.dumps({"test_sampled": [record | {"distance_left": 3}]})
        )
        folder = runs / "logs" / f"BASELINE_s{seed}" / "a2c" / "AffNav-AffordanceNav-v0_1"
        folder.mkdir(parents=True)
        (folder / "best_model.zip").write_bytes(b"")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "manifest.json").write_text("{}")
    trained, mapped = [], []

    def train_spy(zip_path, dataset, n, seed, manipulations):
        trained.append((zip_path.parts[-4], seed))
        return []

    def never(*args, **kwargs):
        raise AssertionError("the run files have the end fields: nothing to evaluate")

    monkeypatch.setattr(why_cool_fails, "train_scene_records", train_spy)
    monkeypatch.setattr(why_cool_fails, "evaluate", never)
    monkeypatch.setattr(why_cool_fails, "plot_outcomes", lambda tests, out: None)
    monkeypatch.setattr(why_cool_fails, "plot_map", lambda *args: mapped.append(args[1]))

    def counts(*flags: str) -> dict[str, int]:
        out = tmp_path / "out"
        summary = _main(runs, tmp_path / "data", out, *flags)
        return {m: row["n"] for m, row in summary["BASELINE"]["test"].items() if row["n"]}

    assert counts() == {"Put": 1}  # seed 0 by default
    assert trained == [("BASELINE_s0", 0)] and mapped == []
    assert counts("--seed", "1") == {"Cool": 1}  # seed 1's run file...
    assert trained[1:] == [("BASELINE_s1", 1)]  # ... its checkpoint, and seeded with 1
    assert mapped == ["Cool"]  # its Cool failure is mapped

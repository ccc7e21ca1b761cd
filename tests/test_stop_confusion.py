"""scripts/stop_confusion.py: exact cells on a hand-made scene, and the script on tiny."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

spec = importlib.util.spec_from_file_location(
    "stop_confusion", Path(__file__).parents[1] / "scripts" / "stop_confusion.py"
)
stop_confusion = importlib.util.module_from_spec(spec)
spec.loader.exec_module(stop_confusion)

#: Ten positions; Heat places 0-1 (two phrases), Cool place 2, Put places 2-5.
SCENE = {
    "positions": [[float(k), 0.0] for k in range(10)],
    "targets": {
        "heat bread": [0],
        "heat potato": [1],
        "cool apple": [2],
        "put apple": [2, 3, 4, 5],
    },
    "affordance_pairs": {
        "heat bread": ["Heat", "Bread"],
        "heat potato": ["Heat", "Potato"],
        "cool apple": ["Cool", "Apple"],
        "put apple": ["Put", "Apple"],
    },
}


def _rec(manipulation: str, position: int, success: bool = False, by: str = "done") -> dict:
    return {
        "scene": "S",
        "manipulation": manipulation,
        "position": position,
        "success": success,
        "stopped_by": by,
    }


def test_cells_count_failed_stops_at_each_manipulations_places():
    data = SimpleNamespace(scenes={"S": SCENE})
    records = [
        _rec("Cool", 0),  # at a Heat place
        _rec("Cool", 1),  # at a Heat place
        _rec("Cool", 3),  # at a Put place
        _rec("Cool", 9),  # nowhere
        _rec("Cool", 7, by="max_steps"),  # failed, but not by Done: not a stop
        _rec("Cool", 2, success=True),  # a success: not a failure
    ]
    row = stop_confusion.confusion(records, data)["Cool"]
    assert (row["failed"], row["failed_with_done"]) == (5, 4)
    assert row["at"] == {"Heat": 0.5, "Cool": 0.0, "Wash": 0.0, "Put": 0.25, "Store": 0.0}
    assert row["chance"] == {"Heat": 0.2, "Cool": 0.1, "Wash": 0.0, "Put": 0.4, "Store": 0.0}
    assert stop_confusion.confusion(records, data)["Heat"]["at"]["Heat"] is None  # no episodes
    # One stop where places overlap counts under every manipulation whose place it is.
    heat = stop_confusion.confusion([_rec("Heat", 2)], data)["Heat"]["at"]
    assert heat == {"Heat": 0.0, "Cool": 1.0, "Wash": 0.0, "Put": 1.0, "Store": 0.0}


def test_the_script_reads_every_seed_of_a_model(tiny_dataset, tmp_path, capsys):
    from affnav_sb3.dataset.folder import Dataset

    scene, rec = next(iter(Dataset.load(tiny_dataset).scenes.items()))
    runs = tmp_path / "exp" / "runs"
    runs.mkdir(parents=True)
    for seed in (0, 1):
        records = [_rec("Put", seed) | {"scene": scene}]
        (runs / f"BASELINE_s{seed}.json").write_text(json.dumps({"test_sampled": records}))
    out = tmp_path / "confusion.json"
    argv = ["--runs", str(tmp_path / "exp"), "--dataset", str(tiny_dataset), "--out", str(out)]
    stop_confusion.main([*argv, "--models", "BASELINE"])
    result = json.loads(out.read_text())["BASELINE"]
    assert result["runs"] == ["BASELINE_s0.json", "BASELINE_s1.json"]
    assert result["table"]["Put"]["failed_with_done"] == 2
    assert "**BASELINE (2 runs)**" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        stop_confusion.main([*argv, "--models", "Ours(GRAPH)"])  # no run files
    assert "no run files of Ours(GRAPH)" in capsys.readouterr().err


def test_detector_picks_which_run_files_are_read(tmp_path, monkeypatch, capsys):
    # A hand-made dataset of the one scene above, and one run file per detector of Ours(ALL).
    data = SimpleNamespace(scenes={"S": SCENE})
    monkeypatch.setattr(stop_confusion, "Dataset", SimpleNamespace(load=lambda path: data))
    runs = tmp_path / "runs"
    runs.mkdir()
    made = {
        "Ours_ALL_learned_s0": [_rec("Cool", 0)],  # stops at a Heat place
        "Ours_ALL_s0": [_rec("Cool", 9), _rec("Cool", 9)],  # the gt run: twice, nowhere
    }
    for name, records in made.items():
        (runs / f"{name}.json").write_text(json.dumps({"test_sampled": records}))
    out = tmp_path / "confusion.json"
    argv = ["--runs", str(tmp_path), "--dataset", "unused", "--models", "Ours(ALL)", "--out"]

    def cool(*flags: str) -> tuple[list[str], dict]:
        stop_confusion.main([*argv, str(out), *flags])
        result = json.loads(out.read_text())["Ours(ALL)"]
        return result["runs"], result["table"]["Cool"]

    files, row = cool()  # learned by default
    assert files == ["Ours_ALL_learned_s0.json"]
    assert row["failed_with_done"] == 1 and row["at"]["Heat"] == 1.0
    files, row = cool("--detector", "gt")
    assert files == ["Ours_ALL_s0.json"]
    assert row["failed_with_done"] == 2 and row["at"]["Heat"] == 0.0
    with pytest.raises(SystemExit):
        cool("--detector", "noisy")  # no Ours_ALL_noisy_s*.json
    assert "no run files of Ours(ALL)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cool("--detector", "yolo")  # not a detector of the tables
    assert "invalid choice: 'yolo'" in capsys.readouterr().err


OLD = {k: v for k, v in _rec("Cool", 0).items() if k in ("manipulation", "success")}


@pytest.mark.parametrize(
    "models, files, message",
    [
        (["BASELINE"], {}, "No dataset at {p}/nowhere (manifest.json missing)"),
        # Every model is checked before a table is printed: BASELINE's is not.
        (["BASELINE", "Ours(AL)"], {}, "argument --models: invalid choice: 'Ours(AL)' (choose"),
        (["BASELINE", "Ours(GRAPH)"], {}, "no run files of Ours(GRAPH) in {p}/runs"),
        (["BASELINE"], {"BASELINE_s1": {}}, "{p}/runs/BASELINE_s1.json has no test_sampled"),
        (
            ["BASELINE"],
            {"BASELINE_s1": {"test_sampled": [OLD]}},
            "{p}/runs/BASELINE_s1.json: its test records lack scene, stopped_by, position (a run "
            "evaluated before the env recorded how episodes end)",
        ),
        (
            ["BASELINE"],
            {"BASELINE_s1": {"test_sampled": [_rec("Cool", 0) | {"scene": "T"}]}},
            "{p}/runs/BASELINE_s1.json: scene T is not in the --dataset",
        ),
    ],
    ids=["no dataset", "unknown model", "no run files", "no records", "old records", "scene"],
)
def test_bad_input_is_one_line_before_any_table(
    models, files, message, tmp_path, monkeypatch, capsys
):
    # The hand-made dataset at {p}/data (the real loader elsewhere), and a good BASELINE run.
    real = stop_confusion.Dataset.load
    data = SimpleNamespace(scenes={"S": SCENE})

    def load(path):
        return data if path == tmp_path / "data" else real(path)

    monkeypatch.setattr(stop_confusion, "Dataset", SimpleNamespace(load=load))
    files = {"BASELINE_s0": {"test_sampled": [_rec("Cool", 0)]}, **files}
    (tmp_path / "runs").mkdir()
    for name, run in files.items():
        (tmp_path / "runs" / f"{name}.json").write_text(json.dumps(run))
    dataset = tmp_path / ("nowhere" if "No dataset" in message else "data")
    out = tmp_path / "confusion.json"
    argv = ["--runs", str(tmp_path), "--dataset", str(dataset), "--out", str(out)]
    with pytest.raises(SystemExit) as e:
        stop_confusion.main([*argv, "--models", *models])
    assert e.value.code == 2
    captured = capsys.readouterr()
    last = captured.err.strip().splitlines()[-1]  # argparse prints usage first
    assert "error: " in last and message.format(p=tmp_path) in last, last
    if "invalid choice" in message:
        assert "'BASELINE', " in last  # the valid models
    assert captured.out == "" and not out.exists()

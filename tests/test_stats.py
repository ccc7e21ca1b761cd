"""``python -m affnav_sb3.dataset.stats``: a dataset's own statistics, on the tiny dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.dataset.stats import dataset_rows, forward_walk, main


def test_forward_walk_ends_where_moving_ahead_is_blocked():
    grid = grid_for("FloorPlan1")
    end, length = forward_walk(grid)
    per = grid.n_states // grid.n_positions
    for state in range(0, grid.n_states, 7):
        s, moves = state, 0
        while grid.transitions[s, 0] != s:  # the walk of agents.ForwardAgent, one step at a time
            s, moves = int(grid.transitions[s, 0]), moves + 1
        assert (end[state], length[state]) == (s // per, moves + 1)


def test_stats_match_the_episode_files_and_the_forward_agent(tiny_dataset):
    from affnav_sb3.evaluate import evaluate

    rows = dataset_rows(tiny_dataset)
    assert {r.split for r in rows} == {"train", "val", "test"}
    for split in ("val", "test"):
        eps = [json.loads(line) for line in (tiny_dataset / f"episodes/{split}.jsonl").open()]
        mine = [r for r in rows if r.split == split]
        assert sum(r.episodes for r in mine) == len(eps)
        # forward walked on the grid scores what the forward agent scores in the env, episode
        # by episode (a row's outcomes follow its episodes' file order).
        res = evaluate("forward", split, tiny_dataset)
        by_id = {r["episode_id"]: r["success"] for r in res["records"]}
        for r in mine:
            own = [e for e in eps if (e["scene"], e["manipulation"]) == (r.scene, r.manipulation)]
            ls = [e["shortest_path_length"] for e in own]
            assert r.episodes == len(ls) and (not ls or r.mean_l == pytest.approx(np.mean(ls)))
            assert r.forward_episodes == [by_id[e["episode_id"]] for e in own]
        ours = [o for r in mine for o in r.forward_episodes]
        assert np.mean(ours) == pytest.approx(res["summary"]["all"]["sr"])
    for r in rows:
        assert 1 <= r.target_sets <= r.affordances == len(r.shares)
        assert all(0 < s < 1 for s in r.shares) and 0 <= r.forward_all <= 1
        assert r.mean_l is not None and r.mean_l >= 1
    # One scene by hand: the target share of its first Put affordance.
    scene = json.loads((tiny_dataset / "scenes/FloorPlan1_0/scene.json").read_text())
    puts = sorted(a for a, (m, _) in scene["affordance_pairs"].items() if m == "Put")
    puts = [a for a in puts if 0 < len(scene["targets"][a]) < len(scene["positions"])]
    row = next(r for r in rows if (r.scene, r.manipulation) == ("FloorPlan1_0", "Put"))
    assert row.shares[0] == len(scene["targets"][puts[0]]) / len(scene["positions"])
    assert row.target_sets == len({frozenset(scene["targets"][a]) for a in puts})


def test_cli_prints_markdown_and_writes_out(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "stats.md"
    main(["--dataset", str(tiny_dataset), "--split", "test", "--out", str(out)])
    text = capsys.readouterr().out
    assert out.read_text() == text
    assert "| split | scene | manipulation | affordances | target share % |" in text
    assert "| test | ALL (macro) |" in text and "| train |" not in text


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--split", "dev"], "unknown --split ['dev']; valid: train, val, test"),
        (["--out", "{tmp}"], "is a folder; give a file"),
        (["--dataset", "{tmp}/none"], "No dataset at"),
    ],
)
def test_bad_input_is_one_line(flags, message, tiny_dataset, tmp_path):
    flags = [f.format(tmp=tmp_path) for f in flags]
    argv = ["--dataset", str(tiny_dataset), *flags] if "--dataset" not in flags else flags
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert str(e.value).startswith("error: ") and message in str(e.value)
    assert "\n" not in str(e.value)

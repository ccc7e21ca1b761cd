"""How episodes end: the env's end fields, and ``python -m affnav_sb3.failures``."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

from affnav_sb3.envs.affordance_nav import ACTIONS
from affnav_sb3.failures import main, read_records, shares
from affnav_sb3.metrics import MANIPULATIONS


@pytest.fixture(scope="module")
def env(tiny_dataset):
    e = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="test", detector="gt")
    yield e.unwrapped
    e.close()


def test_a_done_on_a_target_ends_with_no_distance_left(env) -> None:
    env.reset(seed=0, options={"episode_id": 0})
    while True:
        *_, terminated, truncated, info = env.step(env.oracle_action())
        if terminated or truncated:
            break
    assert info["is_success"] and info["stopped_by"] == "done" and info["distance_left"] == 0
    assert info["position"] == env.grid.decode(env.state)[0] and info["position"] in env.targets


def test_a_done_elsewhere_records_the_moves_left(env) -> None:
    for k in range(len(env.episodes)):
        env.reset(seed=0, options={"episode_id": k})
        if env.grid.decode(env.state)[0] not in env.targets:
            break
    # From the dataset's episode, not the env's distance table: L counts the final Done.
    want = env.episode["shortest_path_length"] - 1
    *_, terminated, _, info = env.step(ACTIONS.index("Done"))
    assert terminated and not info["is_success"] and info["stopped_by"] == "done"
    assert info["distance_left"] == want > 0


def test_the_step_limit_is_recorded_as_such(tiny_dataset) -> None:
    e = gym.make(
        "AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="test", detector="gt", max_steps=3
    )
    e.reset(seed=0)
    ends = []
    for _ in range(3):
        *_, terminated, truncated, info = e.step(ACTIONS.index("RotateLeft"))  # never ends
        ends.append((terminated, truncated))
    assert ends == [(False, False), (False, False), (False, True)]  # at the limit, not before
    assert info["stopped_by"] == "timeout"
    e.close()


def _records() -> list[dict]:
    base = {"manipulation": "Cool", "scene": "S", "position": 0, "spl": 0.0}
    return [
        {**base, "success": True, "stopped_by": "done", "distance_left": 0},
        {**base, "success": False, "stopped_by": "done", "distance_left": 4},
        {**base, "success": False, "stopped_by": "done", "distance_left": 2},
        {**base, "success": False, "stopped_by": "timeout", "distance_left": 1},
    ]


def test_shares_count_each_outcome() -> None:
    s = shares(_records())["Cool"]
    assert s["n"] == 4 and s["success"] == 0.25 and s["Done elsewhere"] == 0.5
    assert s["step limit"] == 0.25 and s["median_distance_left"] == 3.0
    assert shares(_records())["Heat"]["n"] == 0


def test_cli_writes_the_chart_and_the_map(tiny_dataset, tmp_path, capsys, monkeypatch) -> None:
    from affnav_sb3 import failures
    from affnav_sb3.evaluate import evaluate

    titles, real = {}, failures.save_figure

    def recording(fig, out, **kwargs):  # each figure's panel titles, then the real save
        titles[Path(out).name] = [ax.get_title() for ax in fig.axes if ax.get_title()]
        real(fig, out, **kwargs)

    monkeypatch.setattr(failures, "save_figure", recording)
    res = evaluate("random", "test", tiny_dataset, None, None, 0, 0, False, 4)
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"records": res["records"]}))
    manip = next(m for m in MANIPULATIONS if any(r["manipulation"] == m for r in res["records"]))
    assert {r["manipulation"] for r in res["records"]} != {manip}  # the map must choose
    out, map_out = tmp_path / "stops.png", tmp_path / "map.png"
    argv = [str(path), "--out", str(out), "--map", manip, "--dataset", str(tiny_dataset)]
    main([*argv, "--map-out", str(map_out)])
    assert out.stat().st_size > 0 and map_out.stat().st_size > 0
    # The map has a panel per scene of --map's episodes, and counts only those episodes.
    mine = [r for r in res["records"] if r["manipulation"] == manip]
    assert titles["map.png"] == [
        f"{s}: {sum(r['success'] for r in mine if r['scene'] == s)}/"
        f"{sum(r['scene'] == s for r in mine)} solved"
        for s in sorted({r["scene"] for r in mine})
    ]
    printed = json.loads(capsys.readouterr().out.rsplit("wrote", 1)[0])
    n = sum(r["manipulation"] == manip for r in res["records"])
    assert printed[tmp_path.name][manip]["n"] == n


@pytest.mark.parametrize(
    "content, extra, message",
    [
        ("{not json", [], "not a results file"),
        ('{"records": 5}', [], "no episode records"),
        ('{"records": [{"success": true, "manipulation": "Cool"}]}', [], "re-evaluate them"),
        (None, ["--map", "Boil"], "unknown --map 'Boil'; valid: Heat, Cool"),
        (None, ["--map", "Cool"], "--map needs --dataset and --map-out"),
        (
            None,
            ["--map", "Cool", "--dataset", "d", "--map-out", "m.png", "--model", "nobody"],
            "unknown --model 'nobody'",
        ),
        (None, ["--model", "nobody", "--map-out", "m.png"], "--model, --map-out: only with --map"),
    ],
)
def test_bad_input_is_one_line(content, extra, message, tmp_path, capsys) -> None:
    path = tmp_path / "r.json"
    path.write_text(content if content is not None else json.dumps({"records": _records()}))
    with pytest.raises(SystemExit) as e:
        main([str(path), "--out", str(tmp_path / "o.png"), *extra])
    assert str(e.value).startswith("error: ") and message in str(e.value)
    assert "\n" not in str(e.value)


def test_records_are_pooled_by_model(tmp_path: Path) -> None:
    for seed in (0, 1):
        (tmp_path / f"m{seed}.json").write_text(
            json.dumps({"model": "Ours(ALL)", "test_sampled": _records()})
        )
    pooled = read_records(sorted(tmp_path.glob("m*.json")))
    assert list(pooled) == ["Ours(ALL)"] and len(pooled["Ours(ALL)"]) == 8


@pytest.mark.parametrize("model, want", [(None, "first"), ("second", "second")])
def test_map_draws_the_stops_of_model(model, want, tmp_path, monkeypatch) -> None:
    from affnav_sb3 import failures

    drawn = []
    monkeypatch.setattr(failures, "plot_map", lambda records, *a: drawn.append(records))
    paths = []
    for name, stop in (("first", "done"), ("second", "timeout")):
        paths.append(tmp_path / f"{name}.json")
        records = [{**r, "stopped_by": stop} for r in _records()]
        paths[-1].write_text(json.dumps({"model": name, "test_sampled": records}))
    argv = [*map(str, paths), "--out", str(tmp_path / "o.png"), "--map", "Cool"]
    argv += ["--dataset", str(tmp_path), "--map-out", str(tmp_path / "m.png")]
    main([*argv, *([] if model is None else ["--model", model])])
    stop = {"first": "done", "second": "timeout"}[want]
    assert len(drawn) == 1 and {r["stopped_by"] for r in drawn[0]} == {stop}

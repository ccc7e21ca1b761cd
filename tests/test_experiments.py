"""The experiments command end to end at smoke size, its tables on hand-made runs, and its bad
inputs."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from affnav_sb3.experiments import (
    PROTOCOLS,
    config_hash,
    main,
    median_speed,
    run_folder_of,
    run_one,
    training_hash,
    write_tables,
)
from affnav_sb3.metrics import paired_test


def test_smoke_protocol_end_to_end_and_skips_finished_runs(tiny_dataset, tmp_path, capsys, caplog):
    out = tmp_path / "exp"
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)]
    argv += ["--detectors", "gt", "learned"]
    argv += ["--tables", "1", "2", "3", "--models", "RANDOM", "BASELINE", "Ours(ALL)"]
    main(argv)
    figures = ("fig5a.png", "fig5b.png", "fig5a_steps.png", "fig5b_steps.png", "fig6.png")
    for name in ("tables.md", *figures, "outcomes.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    tables = (out / "tables.md").read_text()
    for head in ("## Table 1", "## Table 2", "## Table 3", "## Paired tests against BASELINE"):
        assert head in tables
    assert "paper: Ours(ALL)" in tables and "| forward (floor) |" in tables
    assert "| Ours(ALL) | SR, ALL (macro) |" in tables and "p (scenes, n=" in tables
    # The detector axis: Ours(ALL) once per detector, BASELINE (which reads none) once.
    assert "## Table D" in tables and "## Table 4" not in tables
    assert "| Ours(ALL) with learned detections | SR, ALL (macro) |" in tables
    forward = json.loads((out / "runs" / "forward.json").read_text())
    assert forward["dataset"]["manifest_sha256"] and len(forward["test_sampled"]) == 6
    learned = json.loads((out / "runs" / "Ours_ALL_learned_s0.json").read_text())
    assert learned["detector"] == "learned" and "detector" in learned["frozen_sha256"]
    assert not (out / "runs" / "BASELINE_learned_s0.json").exists()
    run = json.loads((out / "runs" / "Ours_ALL_s0.json").read_text())
    assert len(run["test_sampled"]) == 6 and len(run["test_greedy"]) == 6
    assert run["split"] == "test" and len(run["dataset"]["manifest_sha256"]) == 64
    assert {"scene", "floorplan", "affordance", "start"} <= set(run["test_sampled"][0])
    assert run["curve"]["timesteps"] and "sr_heat" in run["curve"]
    before = (out / "runs" / "Ours_ALL_s0.json").stat().st_mtime_ns
    main(argv)  # a finished run (same config hash) is skipped
    assert (out / "runs" / "Ours_ALL_s0.json").stat().st_mtime_ns == before
    # Under another stop rule the run is a new result, but the same training: it is continued
    # from its checkpoints (the first one is kept as it was), not trained again.
    ckpts = out / "logs" / "Ours_ALL_s0" / "a2c/AffNav-AffordanceNav-v0_1" / "checkpoints"
    first_ckpt = min(ckpts.iterdir(), key=lambda p: int(p.name.split("_")[1]))
    kept = first_ckpt.stat().st_mtime_ns
    ruled = replace(PROTOCOLS["smoke"], stop_when_flat=1.0)
    run_one("Ours(ALL)", 0, ruled, tiny_dataset, out)
    assert first_ckpt.stat().st_mtime_ns == kept
    ruled_run = json.loads((out / "runs" / "Ours_ALL_s0.json").read_text())
    assert ruled_run["config_hash"] != run["config_hash"]
    stamp = (out / "logs" / "Ours_ALL_s0" / "config_hash").read_text().strip()
    assert stamp == training_hash("Ours(ALL)", 0, PROTOCOLS["smoke"], tiny_dataset)
    assert stamp == training_hash("Ours(ALL)", 0, replace(ruled, steps=256), tiny_dataset)
    # A training folder left by another protocol or version is not resumed: it is trained again.
    logs = out / "logs" / "BASELINE_s0"
    (logs / "config_hash").write_text("another\n")
    (out / "runs" / "BASELINE_s0.json").unlink()
    config = logs / "a2c/AffNav-AffordanceNav-v0_1/config.yml"
    first = config.stat().st_mtime_ns
    main([*argv[:-3], "BASELINE"])  # the same flags: only the stamp says it is another's
    assert config.stat().st_mtime_ns != first
    assert (logs / "config_hash").read_text().strip() == training_hash(
        "BASELINE", 0, PROTOCOLS["smoke"], tiny_dataset
    )
    (out / "runs" / "BASELINE_s0.json").unlink()
    first = config.stat().st_mtime_ns
    main([*argv[:-3], "BASELINE", "--n-envs", "3"])  # --n-envs: every run's training envs
    assert config.stat().st_mtime_ns != first and "  n_envs: 3\n" in config.read_text()
    assert (logs / "config_hash").read_text().strip() == training_hash(
        "BASELINE", 0, replace(PROTOCOLS["smoke"], n_envs=3), tiny_dataset
    )
    # Too short to log a speed (every 50 vec steps): recorded as unknown, not as a number.
    assert json.loads((out / "runs" / "BASELINE_s0.json").read_text())["env_steps_per_s"] is None
    # On a fresh clone the checkpoints are gone (they are not committed): --report still writes
    # the tables and the figures made from the run JSONs, and keeps the maps it cannot replay.
    shutil.rmtree(out / "logs")
    fig6 = (out / "fig6.png").read_bytes()
    for name in ("tables.md", "outcomes.png", "fig5a.png"):
        (out / name).unlink()
    main([*argv, "--report"])
    assert all((out / n).is_file() for n in ("tables.md", "outcomes.png", "fig5a.png"))
    assert (out / "fig6.png").read_bytes() == fig6
    assert "BASELINE, Ours(ALL) has none under" in caplog.text


def test_algo_trains_every_run_with_that_learner(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "exp"
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)]
    main([*argv, "--tables", "3", "--models", "BASELINE", "--algo", "ppo", "--no-figures"])
    run_dir = run_folder_of(out, "BASELINE", 0, algo="ppo")
    assert (run_dir / "best_model.zip").is_file()
    assert "  algo: ppo\n" in (run_dir / "config.yml").read_text()
    run = json.loads((out / "runs" / "BASELINE_s0.json").read_text())
    assert run["algo"] == "ppo" and len(run["test_sampled"]) == 6
    ppo = replace(PROTOCOLS["smoke"], algo="ppo")
    assert run["config_hash"] == config_hash("BASELINE", 0, ppo, tiny_dataset)
    assert run["config_hash"] != config_hash("BASELINE", 0, PROTOCOLS["smoke"], tiny_dataset)
    assert "--protocol smoke, PPO, 128 steps" in (out / "tables.md").read_text()


def test_median_speed_reads_every_stretch_of_a_resumed_run(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    for stretch, values in (("A2C_1", [100.0, 300.0]), ("A2C_2", [200.0, 900.0, 50.0])):
        with SummaryWriter(tmp_path / "tb" / stretch) as w:
            for step, v in enumerate(values):
                w.add_scalar("time/env_steps_per_s", v, step)
                w.add_scalar("rollout/spl", 7.0, step)
    assert median_speed(tmp_path / "tb") == 200.0
    assert median_speed(tmp_path / "tb", until=0) == 150.0
    assert median_speed(tmp_path / "none") is None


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


def _run(model: str, seed: int, wins: set[int], detector: str = "gt") -> dict:
    """A hand-made run JSON on 12 test episodes: Heat, Cool, Wash and Store 2 each, Put 4
    (ids 6-9); even ids need L = 5, odd ones L = 2; the agent wins ``wins`` on a shortest path
    (SPL = SR), in two scenes of two floorplans."""
    manip = ["Heat"] * 2 + ["Cool"] * 2 + ["Wash"] * 2 + ["Put"] * 4 + ["Store"] * 2
    recs = []
    for k, m in enumerate(manip):
        length = 5 if k % 2 == 0 else 2
        recs.append(
            {"episode_id": k, "manipulation": m, "success": k in wins, "spl": float(k in wins),
             "path_length": length, "shortest_path_length": length,
             "scene": f"FloorPlan{k % 2 + 1}_0", "floorplan": f"FloorPlan{k % 2 + 1}",
             "affordance": f"{m.lower()} apple",
             "start": [k * 0.25, 0.0, 0, 0]}
        )  # fmt: skip
    return {"model": model, "seed": seed, "config_hash": "x", "detector": detector,
            "test_sampled": recs, "summary": {}}  # fmt: skip


def test_write_tables_on_three_hand_made_runs_gives_exact_cells(tmp_path):
    results = {
        "RANDOM": [_run("RANDOM", s, set()) for s in range(3)],
        "forward": [_run("forward", 0, {6})],
        # Per episode 2, 3, 4 of 12 wins; all of them Put (4 episodes): macro 10, 15, 20.
        "BASELINE": [_run("BASELINE", s, set(range(6, 8 + s))) for s in range(3)],
        # Per episode 4, 6, 8 of 12; macro (100 + 50) / 5, (100 + 50 + 75) / 5, (300) / 5.
        "Ours(ALL)": [
            _run("Ours(ALL)", 0, {0, 1, 6, 7}),
            _run("Ours(ALL)", 1, {0, 1, 2, 6, 7, 8}),
            _run("Ours(ALL)", 2, {0, 1, 2, 3, 6, 7, 8, 9}),
        ],
    }
    # Two runs with val curves, one flat at 50% and one rising, for the table of runs.
    steps = [100_000 * (i + 1) for i in range(20)]
    for seed, sr in ((2, [0.5] * 20), (1, [0.02 * i for i in range(20)])):
        run = results["Ours(ALL)"][seed]
        run["curve"] = {
            "timesteps": steps,
            "success_rate": sr,
            "episodes": [200 * (i + 1) for i in range(20)],
        }
        run["best_step"], run["test_greedy"] = (
            1_000_000,
            _run("Ours(ALL)", seed, {6})["test_sampled"],
        )
    write_tables(tmp_path, [1, 2, 3], results, "hand-made")
    text = (tmp_path / "tables.md").read_text()
    # The runs: macro ALL 60 (Heat, Cool, Put 100; Wash, Store 0), L≥5 60, greedy 1 of 4 Put.
    runs = text[text.index("## Runs") :]
    row = "| Ours(ALL) s2 | 2.0M | 4,000 | 50.0 (1.0M) | yes | 60.0 | 60.0 | 60.0 | 5.0 "
    assert row + "| 100.0 | 100.0 | 0.0 | 100.0 | 0.0 |" in runs
    assert "| Ours(ALL) s1 | 2.0M | 4,000 | 38.0 (1.0M) | no | " in runs
    assert "| Ours(ALL) s0 " not in runs and "| BASELINE s0 " not in runs  # no val curve
    # mean ± sd [± t(0.975, 2) sd / sqrt(3)], t = 4.3027: ALL (macro), then ALL (per episode).
    assert "| BASELINE | 15.0 ± 5.0 [±12.4] | 15.0 ± 5.0 [±12.4] | 25.0 ± 8.3 [±20.7] |" in text
    assert "| Ours(ALL) | 45.0 ± 15.0 [±37.3] | 45.0 ± 15.0 [±37.3] | 50.0 ± 16.7 [±41.4] |" in text
    # L≥5 (even ids: one per manipulation, two of Put): BASELINE wins 6 | 6, 8 | 6, 8.
    assert "| 16.7 ± 5.8 [±14.3] | 16.7 ± 5.8 [±14.3] | 27.8 ± 9.6 [±23.9] |" in text
    assert "| RANDOM (floor) | 0.0 ± 0.0 [±0.0] |" in text
    forward = "| forward (floor) | 5.0 | 5.0 | 8.3 | 8.3 | 10.0 | 10.0 | 16.7 | 16.7 |"
    assert forward + " 1 (deterministic) |" in text
    assert "| paper: BASELINE | 28.0 | 16.1 | – | – | 11.5 | 7.9 | – | – | |" in text
    # Table 2: means over seeds per manipulation, then ALL (macro) and ALL (per episode).
    row = "| Ours(ALL) | 100.0 | 100.0 | 50.0 | 50.0 | 0.0 | 0.0 | 75.0 | 75.0 | 0.0 | 0.0 "
    assert row + "| 45.0 | 45.0 | 50.0 | 50.0 |" in text
    paper = "| paper: Ours(ALL) | 35.0 | 21.2 | 24.0 | 15.2 | 53.0 | 34.0 | 44.0 | 28.8 | 54.0 "
    assert paper + "| 39.9 | 42.0 | 27.8 | – | – |" in text
    # Table 3 has the floors too, and both ALLs.
    table3 = text[text.index("## Table 3") :]
    assert "| forward (floor) |" in table3 and "| paper: Ours(GRAPH) | 37.0 | 24.3 | – |" in table3
    # Paired tests: 50 − 25 per episode, 45 − 15 macro; 2 scenes, so p (scenes) >= 0.5.
    assert "| Ours(ALL) | SR, ALL (macro) | +30.0 |" in text
    assert "| Ours(ALL) | SR, ALL (per episode) | +25.0 |" in text
    assert "p (scenes, n=2) | p (floorplans, n=2) |" in text
    assert "0.5000 with 2 scenes" in text


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--protocol", "huge"], "unknown --protocol 'huge'"),
        (["--tables", "4"], "unknown --tables [4]"),
        (["--models", "DQN"], "unknown --models ['DQN']"),
        (["--seeds", "0"], "--seeds, --workers, --num-threads and --n-envs must be >= 1"),
        (["--n-envs", "0"], "--seeds, --workers, --num-threads and --n-envs must be >= 1"),
        (["--detectors", "yolo"], "unknown --detectors ['yolo']; valid: learned, gt, noisy"),
        (["--algo", "dqn"], "unknown --algo 'dqn'; valid: a2c, ppo, recurrent_ppo"),
        (["--out", "FILE"], "--out FILE is a file; give a folder"),
        (["--workers", "4"], "--workers 4: counts only with --ray local"),
        (["--ray", "auto", "--workers", "4"], "--workers 4: counts only with --ray local"),
        (["--ray", "local", "--progress"], "--progress: not with --ray"),
    ],
)
def test_bad_input_is_one_line(flags, message, tmp_path, capsys):
    (tmp_path / "FILE").write_text("")
    flags = [str(tmp_path / f) if f == "FILE" else f for f in flags]
    with pytest.raises(SystemExit) as e:
        main([*flags, "--out", str(tmp_path)] if "--out" not in flags else flags)
    assert str(e.value).startswith("error: " + message.replace("FILE", str(tmp_path / "FILE")))
    assert "\n" not in str(e.value)


def test_evaluate_out_file_is_one_line(tmp_path):
    from affnav_sb3.evaluate import main as evaluate_main

    (tmp_path / "FILE").write_text("")
    with pytest.raises(SystemExit) as e:
        evaluate_main(["--agent", "random", "--out", str(tmp_path / "FILE")])
    assert str(e.value) == (
        f"error: --out {tmp_path / 'FILE'} is a file; give a folder for results.json, tables.md "
        "and the GIFs"
    )


DAMAGE = {
    "truncated": lambda text: text[: len(text) // 2],
    "no summary": lambda text: json.dumps(
        {k: v for k, v in json.loads(text).items() if k != "summary"}
    ),  # fmt: skip
    "records not a list": lambda text: json.dumps({**json.loads(text), "test_sampled": "x"}),
    "a list": lambda text: "[]",
}


def test_a_damaged_run_is_set_aside_and_rerun_and_never_blocks_report(
    tiny_dataset, tmp_path, caplog
):
    out = tmp_path / "exp"
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)]
    argv += ["--tables", "1", "--no-figures", "--seeds", "2"]
    # A repeated model runs once: two seeds, not four (nor one file counted twice).
    main([*argv, "--models", "RANDOM", "RANDOM", "--detectors", "gt", "gt"])
    assert "--models lists RANDOM more than once; each runs once" in caplog.text
    assert "--detectors lists gt more than once; each runs once" in caplog.text
    assert "| RANDOM (floor) |" in (out / "tables.md").read_text()
    assert (out / "tables.md").read_text().count("| 2 |") == 1
    # --tables 1 writes Table 1 alone, and --no-figures no figure.
    assert "## Table 1" in (out / "tables.md").read_text()
    assert "## Table 2" not in (out / "tables.md").read_text()
    assert "## Table 3" not in (out / "tables.md").read_text()
    assert not list(out.rglob("*.png"))
    run = out / "runs" / "RANDOM_s0.json"
    good = run.read_text()
    for kind, damage in DAMAGE.items():
        run.write_text(damage(good))
        caplog.clear()
        main([*argv, "--models", "RANDOM", "--report"])  # not blocked: seed 1 is reported
        lines = [r.getMessage() for r in caplog.records if "set aside" in r.getMessage()]
        assert len(lines) == 1 and str(run) in lines[0], kind
        assert "run again without --report to re-run it" in lines[0]
        assert (out / "runs" / "RANDOM_s0.json.corrupt").read_text() == damage(good)
        assert "| RANDOM (floor) |" in (out / "tables.md").read_text()
        assert not run.exists()
        run.write_text(damage(good))
        main([*argv, "--models", "RANDOM"])  # re-run, not trusted
        assert json.loads(run.read_text())["test_sampled"] == json.loads(good)["test_sampled"]
    # --report under other flags than the runs': reported, with a warning that names them.
    assert "WARNING" not in (out / "tables.md").read_text()
    main([*argv, "--models", "RANDOM", "--report", "--n-envs", "3"])
    header = (out / "tables.md").read_text()
    assert "WARNING: 2 runs were made under other flags than these" in header
    assert "RANDOM_s0, RANDOM_s1" in header and "2 runs were made under other" in caplog.text


HOLDER = """
import sys, time
from affnav_sb3.atomic import build_lock
with build_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(120)
"""


def test_a_run_held_by_another_process_is_left_to_it(tiny_dataset, tmp_path, caplog):
    import subprocess
    import sys

    out = tmp_path / "exp"
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(out)]
    argv += ["--tables", "1", "--no-figures", "--seeds", "2", "--models", "RANDOM"]
    (out / "runs").mkdir(parents=True)
    lock = out / "runs" / ".RANDOM_s1.lock"
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(lock)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        main(argv)
        assert (out / "runs" / "RANDOM_s0.json").is_file()
        assert not (out / "runs" / "RANDOM_s1.json").exists()
        assert "RANDOM_s1: another process is running it; left to that one" in caplog.text
    finally:
        holder.kill()
        holder.wait()
    main(argv)  # the holder died: its lock is free, and the run is made
    assert (out / "runs" / "RANDOM_s1.json").is_file()
    assert not lock.exists()


def test_ray_local_runs_each_job_as_a_task(tiny_dataset, tmp_path, monkeypatch):
    """The ``--ray local`` path with a stand-in for Ray (not installed here): each (model, seed)
    goes to ``task.remote`` with the arguments of a serial run, on a local Ray of ``--workers``
    CPUs, and gives the same run files."""
    import sys
    import types

    calls: dict[str, list] = {"init": [], "remote": []}
    fake = types.ModuleType("ray")

    def remote(num_cpus):
        def wrap(fn):
            def call(*args):
                calls["remote"].append(args)
                return fn(*args)

            return types.SimpleNamespace(remote=call)

        return wrap

    fake.init = lambda **kw: calls["init"].append(kw)
    fake.remote = remote
    fake.get = list
    monkeypatch.setitem(sys.modules, "ray", fake)
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--tables", "1"]
    argv += ["--no-figures", "--seeds", "2", "--models", "RANDOM"]
    main([*argv, "--out", str(tmp_path / "ray"), "--ray", "local", "--workers", "2"])
    assert calls["init"] == [
        {"address": None, "num_cpus": 2, "include_dashboard": False, "log_to_driver": False}
    ]
    assert len(calls["remote"]) == 2  # one task per (model, seed)
    main([*argv, "--out", str(tmp_path / "serial")])
    for seed in (0, 1):
        name = f"runs/RANDOM_s{seed}.json"
        ray_run, serial = (json.loads((tmp_path / d / name).read_text()) for d in ("ray", "serial"))
        assert ray_run["test_sampled"] == serial["test_sampled"]


def test_fig5_is_drawn_against_training_episodes_when_every_run_counts_them():
    from affnav_sb3.experiments import fig5_axis

    counted = {"curve": {"timesteps": [10, 20], "episodes": [3.0, 7.0], "success_rate": [0, 1]}}
    older = {"curve": {"timesteps": [10, 20], "success_rate": [0, 1]}}
    resumed_old = {"curve": {**counted["curve"], "episodes": [float("nan"), 7.0]}}
    assert fig5_axis({"A": [counted], "B": [counted]}) == ("episodes", "training episodes")
    assert fig5_axis({"A": [counted], "B": [older]}) == ("timesteps", "env steps")
    assert fig5_axis({"A": [counted, resumed_old]}) == ("timesteps", "env steps")
    assert fig5_axis({"RANDOM": [{"summary": {}}]}) == ("timesteps", "env steps")


def test_fig5_on_both_axes_and_the_outcomes_figure_from_hand_made_runs(tmp_path):
    from affnav_sb3.experiments import write_fig5, write_outcomes

    curve = {"timesteps": [100, 200], "episodes": [7, 15], "success_rate": [0.1, 0.3]}
    ended = {"manipulation": "Heat", "success": False, "stopped_by": "done"}
    ended |= {"position": 3, "distance_left": 2}
    runs = {"A": [{"curve": curve, "test_sampled": [ended]}], "RANDOM": [{"summary": {}}]}
    paths = write_fig5(tmp_path, runs)
    assert [p.name for p in paths] == [
        "fig5a.png",
        "fig5b.png",
        "fig5a_steps.png",
        "fig5b_steps.png",
    ]
    assert all(p.stat().st_size > 0 for p in paths)  # drawn, not only named
    older = {"A": [{"curve": {k: v for k, v in curve.items() if k != "episodes"}}]}
    assert [p.name for p in write_fig5(tmp_path, older)] == ["fig5a.png", "fig5b.png"]
    assert write_outcomes(tmp_path, runs) == tmp_path / "outcomes.png"
    assert (tmp_path / "outcomes.png").stat().st_size > 0
    unended = {"A": [{"test_sampled": [{"manipulation": "Heat", "success": True}]}]}
    assert write_outcomes(tmp_path / "y", unended) is None


def test_paired_runs_script_tests_any_two_models(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "paired_runs", Path(__file__).parents[1] / "scripts" / "paired_runs.py"
    )
    paired_runs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(paired_runs)
    (tmp_path / "runs").mkdir()
    made = {
        "INTEXP_s0": _run("INTEXP", 0, {0, 1, 6, 7}),
        # Macro (100 + 100 + 100) / 5 − (100 + 50) / 5 = +30: the learned run is the one read;
        # the gt run of the same model, a detector the tables do not use here, is left out.
        "Ours_ALL_learned_s0": _run("Ours(ALL)", 0, {0, 1, 2, 3, 6, 7, 8, 9}, "learned"),
        "Ours_ALL_s0": _run("Ours(ALL)", 0, set(), "gt"),
    }
    for name, run in made.items():
        (tmp_path / "runs" / f"{name}.json").write_text(json.dumps(run))
    paired_runs.main(["--runs", str(tmp_path), "--pairs", "Ours(ALL)-INTEXP"])
    out = capsys.readouterr().out
    assert "| Ours(ALL) − INTEXP (1 × 1 seeds) | SR, ALL (macro) | +30.0 |" in out
    # --detector gt reads the gt run instead: macro 0 − 30 = −30.
    paired_runs.main(["--runs", str(tmp_path), "--pairs", "Ours(ALL)-INTEXP", "--detector", "gt"])
    assert (
        "| Ours(ALL) − INTEXP (1 × 1 seeds) | SR, ALL (macro) | -30.0 |" in capsys.readouterr().out
    )
    for bad, message in (
        (["--pairs", "Ours(ALL)"], "is not A-B"),
        (["--pairs", "BASELINE-INTEXP"], "no runs of BASELINE"),
        (["--pairs", "Ours(ALL)-INTEXP", "--detector", "yolo"], "unknown --detector 'yolo'"),
    ):
        with pytest.raises(SystemExit, match=message):
            paired_runs.main(["--runs", str(tmp_path), *bad])
    # --manipulation Put keeps Put's four episodes (ids 6-9): 4/4 − 2/4 = +50; Heat's two are
    # won by both, so +0.
    for manipulation, cell in (("Put", "+50.0"), ("Heat", "+0.0")):
        paired_runs.main(
            ["--runs", str(tmp_path), "--pairs", "Ours(ALL)-INTEXP", "--manipulation", manipulation]
        )
        row = (
            f"| Ours(ALL) − INTEXP (1 × 1 seeds, {manipulation} only) | SR, ALL (macro) | {cell} |"
        )
        assert row in capsys.readouterr().out
    with pytest.raises(SystemExit):
        paired_runs.main(
            ["--runs", str(tmp_path), "--pairs", "Ours(ALL)-INTEXP", "--manipulation", "Slice"]
        )
    assert "invalid choice: 'Slice'" in capsys.readouterr().err


class _Trained(Exception):
    """Raised by the stand-in for ``train.run``: the flags below act before any training."""


@pytest.mark.parametrize(
    "flags, passed",
    [
        ([], {"threads": 2, "progress": False}),
        (["--num-threads", "3"], {"threads": 3, "progress": False}),
        (["--progress"], {"threads": 2, "progress": True}),
    ],
)
def test_run_flags_reach_the_training_run(flags, passed, tiny_dataset, tmp_path, monkeypatch):
    # What each run is trained with: its spec's torch threads and the progress bars.
    from affnav_sb3 import train

    seen = {}

    def run(spec, logs, progress=False, resume=False):
        seen.update(threads=spec.num_threads, progress=progress)
        raise _Trained

    monkeypatch.setattr(train, "run", run)
    argv = ["--protocol", "smoke", "--dataset", str(tiny_dataset), "--out", str(tmp_path)]
    with pytest.raises(_Trained):
        main([*argv, "--tables", "3", "--models", "BASELINE", "--no-figures", *flags])
    assert seen == passed

"""``benchmarks/*.py``: bad input is one ``error:`` line, before any timed or expensive work.

Each case runs a benchmark script as ``__main__`` (in this process: importing torch once, not
34 times) with one bad flag and checks that it exits with no other exception, printing nothing,
with the expected message: argparse's own error (after its usage lines) for ``choices=`` flags,
else the script's one-line ``sys.exit("error: ...")``.
Every case must be refused within seconds: none gets as far as a benchmark.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NONE = "NO_DATASET"  # replaced by a folder that does not exist

CASES = [
    # bench_env.py
    ("env", ["--start-method", "nope"], "bench_env.py: error: argument --start-method: invalid"),
    ("env", ["--vector-detector", "nope"], "bench_env.py: error: argument --vector-detector:"),
    ("env", ["--steps", "0"], "error: --steps 0: too small; valid: an integer >= 1"),
    ("env", ["--live-steps", "0"], "error: --live-steps 0: too small; valid: an integer >= 1"),
    ("env", ["--n-envs", "0"], "error: --n-envs 0: too small; valid: an integer >= 1"),
    ("env", ["--vector-envs", "12", "0"], "error: --vector-envs 0: too small; valid: an int"),
    ("env", ["--warmup", "-1"], "error: --warmup -1: too small; valid: an integer >= 0"),
    ("env", [], f"error: --dataset {NONE}: No dataset at"),
    ("env", ["--only-vector"], f"error: --dataset {NONE}: No dataset at"),
    # bench_collect.py
    ("collect", ["--floorplan", "Kitchen1"], "error: --floorplan Kitchen1: Unknown floorplan"),
    ("collect", ["--workers", "0"], "error: --workers 0: too small; valid: an integer >= 1"),
    ("collect", ["--seed", "-1"], "error: --seed -1: too small; valid: an integer >= 0"),
    # bench_train.py
    ("train", ["--rounds", "0"], "error: --rounds 0: too small; valid: an integer >= 1"),
    ("train", ["--steps", "0"], "error: --steps 0: too small; valid: an integer >= 1"),
    ("train", ["--new=--bogus"], "error: --new '--bogus': unrecognized arguments: --bogus"),
    ("train", ["--new=--dtype=xx"], "error: --new '--dtype=xx': unknown --dtype 'xx'; valid:"),
    ("train", ["--common", "--n-envs 0"], "error: --common '--n-envs 0': --n-envs 0: must be"),
    ("train", ["--new", "'--n-envs"], 'error: --new "\'--n-envs": No closing quotation'),
    ("train", ["--common", '"x'], "error: --common '\"x': No closing quotation"),
    # bench_flops.py
    ("flops", [], f"error: --dataset {NONE}: No dataset at"),
    # bench_planner.py
    ("planner", ["--search", "dfs"], "bench_planner.py: error: argument --search: invalid"),
    ("planner", ["--heuristic", "hmax"], "bench_planner.py: error: argument --heuristic: inv"),
    ("planner", ["--problems", "0"], "error: --problems 0: too small; valid: an integer >= 1"),
    # bench_world.py
    ("world", ["--sizes", "128,x"], "error: --sizes 128,x: not a list of pixel sizes; valid:"),
    ("world", ["--sizes", "0"], "error: --sizes 0: not a list of pixel sizes; valid:"),
    ("world", ["--states", "3"], "error: --states 3: out of range; valid: an integer >= 4"),
    ("world", ["--build-floorplans", "0"], "error: --build-floorplans 0: out of range; valid:"),
    ("world", ["--build-floorplans", "121"], "error: --build-floorplans 121: out of range"),
    ("world", ["--grid-repeats", "0"], "error: --grid-repeats 0: out of range; valid: an int"),
    # bench_extractor.py
    ("extractor", ["--widths", "64,x"], "error: --widths 64,x: not a list of GCN widths"),
    ("extractor", ["--widths", "1"], "error: --widths 1: not a list of GCN widths; valid:"),
    # bench_digests.py
    ("digests", ["--gb", "0"], "error: --gb 0: not a positive size; valid: a number of GB > 0"),
    ("digests", ["--gb", "-1"], "error: --gb -1: not a positive size; valid: a number of GB"),
    ("digests", [], f"error: no frames or feature tables under {NONE}"),
]

#: The scripts that read ``--dataset``: every case gets one that does not exist.
DATASET_FLAG = {"env", "train", "flops", "digests"}


@pytest.mark.parametrize(
    "script, argv, message", CASES, ids=[f"{s}:{' '.join(a) or 'dataset'}" for s, a, _ in CASES]
)
def test_bad_input_is_one_line(script, argv, message, tmp_path, monkeypatch, capsys) -> None:
    # Run as ``python benchmarks/bench_X.py`` would, in this process: any exception other than
    # the refusal's SystemExit (a traceback for a user) fails the test.
    missing = str(tmp_path / "none")
    argv = [*argv, "--dataset", missing] if script in DATASET_FLAG else argv
    monkeypatch.setenv("AFFNAV_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # the scripts set it: restored after the test
    monkeypatch.setattr(sys, "argv", [f"bench_{script}.py", *argv])
    with pytest.raises(SystemExit) as e:
        runpy.run_path(str(ROOT / "benchmarks" / f"bench_{script}.py"), run_name="__main__")
    out, err = capsys.readouterr()
    assert out == "", out  # refused before the first figure or heading
    message = message.replace(NONE, missing)
    if message.startswith(f"bench_{script}.py: error:"):  # argparse's: usage lines, then it
        assert e.value.code == 2 and err.splitlines()[-1].startswith(message), err
    else:  # the script's own sys.exit("error: ..."): one line
        assert isinstance(e.value.code, str) and e.value.code.startswith(message), e.value.code
        assert "\n" not in e.value.code and err == "", (e.value.code, err)

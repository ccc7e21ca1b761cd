"""``python -m affnav_sb3.evaluate``: bad input is one line, before any episode runs."""

from __future__ import annotations

import pytest

from affnav_sb3.evaluate import main


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--split", "train"], "unknown split 'train'; valid: val, test"),
        (["--video", "-1"], "--video must be >= 0 and --episodes >= 1"),
        (["--episodes", "0"], "--video must be >= 0 and --episodes >= 1"),
        (["--video", "2"], "--video needs --out"),
        (["--video", "2", "--out", "OUT", "--n-envs", "4"], "--n-envs: not with --video"),
        (["--deterministic"], "--deterministic: only for a model (.zip); 'random' is a named"),
        (["--n-envs", "4"], "--n-envs: only for a model (.zip); 'random' is a named agent"),
        (["--n-envs", "4", "--deterministic"], "--deterministic, --n-envs: only for a model"),
    ],
)
def test_bad_input_is_one_line(flags, message, tmp_path) -> None:
    flags = [str(tmp_path / "out") if f == "OUT" else f for f in flags]
    with pytest.raises(SystemExit) as e:
        main(["--agent", "random", "--dataset", str(tmp_path / "none"), *flags])
    assert str(e.value).startswith(f"error: {message}") and "\n" not in str(e.value)
    assert not (tmp_path / "out").exists()  # refused before anything is written

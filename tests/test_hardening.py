"""Hostile but fair inputs: each gets one line naming the problem and the fix, never a traceback,
and nothing is written, mixed or lost (issue 14)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from affnav_sb3.dataset import store
from affnav_sb3.dataset.detections import DetectorNoise

REPO = Path(__file__).resolve().parents[1]


def _copy(dataset: Path, to: Path) -> Path:
    # The derived caches (frames, feature tables) are large and rebuilt on demand: not copied.
    shutil.copytree(dataset, to, ignore=shutil.ignore_patterns("frames", "features"))
    return to


def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every file's bytes and every folder (``None``) under ``root``: an empty folder that a
    refused command created is a change too."""
    return {
        str(p.relative_to(root)): p.read_bytes() if p.is_file() else None for p in root.rglob("*")
    }


def _run(module: str, args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "AFFNAV_HOME": str(tmp_path / "home"), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def _in_process(module: str, args: list[str], capsys) -> subprocess.CompletedProcess:
    """``python -m module args`` as :func:`_run` sees it, but called in this process (no 3-6 s
    of imports per case): the exit status, and stderr with a ``sys.exit("...")`` message."""
    import importlib

    try:
        code = importlib.import_module(module).main(args)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    if isinstance(code, str):  # the interpreter prints it and exits with 1
        err, code = err + code + "\n", 1
    return subprocess.CompletedProcess([module, *args], code or 0, "", err)


def _assert_one_line_error(proc: subprocess.CompletedProcess, expected: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [
        line
        for line in proc.stderr.splitlines()
        if line.strip() and not line.startswith("pybullet build time")  # pybullet's import banner
    ]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert expected in lines[0], lines[0]
    return lines[0]


# ----------------------------------------------------------------- CLIs over bad inputs
def _bad_inputs(tmp: Path) -> dict[str, str]:
    """Files the table below refers to as {name}."""
    (tmp / "a_file").write_text("not a folder")
    (tmp / "full").mkdir()
    (tmp / "full" / "notes.txt").write_text("someone's folder")
    (tmp / "bad.json").write_text("{not json")
    (tmp / "list.json").write_text("[1, 2]")
    (tmp / "run").mkdir()
    np.savez(
        tmp / "run" / "evaluations.npz",
        timesteps=np.array([10, 20]),
        success_rate=np.array([0.1, 0.2]),
        spl=np.array([0.05, 0.1]),
    )
    names = ("a_file", "full", "bad.json", "list.json", "run", "new", "missing")
    return {k.replace(".", "_"): str(tmp / k) for k in names}


COLLECT = "affnav_sb3.collect"
SHOW = "affnav_sb3.graph.show"
PLOTS = "affnav_sb3.plots"
BAD_INPUTS = [
    # (module, arguments, a part of the one error line)
    (COLLECT, ["--preset", "tiny", "--out", "{new}", "--seed", "-1"], "--seed -1: must be"),
    (COLLECT, ["--preset", "tiny", "--out", "{new}", "--workers", "0"], "--workers 0: must be"),
    (COLLECT, ["--preset", "tiny", "--out", "{new}", "--frames", "-5"], "--frames -5"),
    (COLLECT, ["--preset", "tiny", "--out", "{new}", "--frames", "0"], "--frames 0"),
    (COLLECT, ["--preset", "huge", "--out", "{new}"], "valid presets: tiny, small, bench, full"),
    (COLLECT, ["--preset", "tiny", "--out", "{a_file}"], "is a file"),
    (COLLECT, ["--preset", "tiny", "--out", "{a_file}/sub"], "is a file, not a folder"),
    (COLLECT, ["--preset", "tiny", "--out", "{full}"], "pass --resume"),
    (COLLECT, ["--preset", "tiny", "--out", "{full}", "--resume"], "holds no dataset build"),
    (SHOW, ["--graph", "{missing}.json", "--out", "{new}/g.png"], "no graph file at"),
    (SHOW, ["--dataset", "{missing}", "--out", "{new}/g.png"], "no graph file at"),
    (SHOW, ["--graph", "{bad_json}", "--out", "{new}/g.png"], "is not valid JSON"),
    (SHOW, ["--graph", "{list_json}", "--out", "{new}/g.png"], "not an OMG graph"),
    (PLOTS, ["{missing}", "--out", "{new}/c.png"], "no run folder at"),
    (PLOTS, ["{full}", "--out", "{new}/c.png"], "has no evaluations.npz"),
    (PLOTS, ["{run}", "--out", "{a_file}/c.png"], "cannot create its folder"),
    (PLOTS, ["{run}", "--out", "{full}"], "is a folder"),
    (PLOTS, ["{run}", "--out", "{new}/c.png", "--reference", "{list_json}"], "not a results.json"),
]


@pytest.mark.parametrize(
    "module, args, expected",
    BAD_INPUTS,
    ids=[f"{m.split('.')[-1]} {' '.join(a)}" for m, a, _ in BAD_INPUTS],
)
def test_bad_input_gets_one_line_and_writes_nothing(
    module: str, args: list[str], expected: str, tmp_path: Path, capsys
) -> None:
    paths = _bad_inputs(tmp_path)
    before = _snapshot(tmp_path)
    proc = _in_process(module, [a.format(**paths) for a in args], capsys)
    _assert_one_line_error(proc, expected)
    assert _snapshot(tmp_path) == before  # nothing written or changed, no folder created
    assert not (tmp_path / "new").exists()


#: One case per command, run as users run it: a fresh interpreter, its exit status and stderr.
ONE_PER_CLI = [next(case for case in BAD_INPUTS if case[0] == m) for m in (COLLECT, SHOW, PLOTS)]


@pytest.mark.parametrize("module, args, expected", ONE_PER_CLI, ids=[c[0] for c in ONE_PER_CLI])
def test_bad_input_in_a_fresh_process(
    module: str, args: list[str], expected: str, tmp_path: Path
) -> None:
    paths = _bad_inputs(tmp_path)
    before = _snapshot(tmp_path)
    proc = _run(module, [a.format(**paths) for a in args], tmp_path)
    _assert_one_line_error(proc, expected)
    assert _snapshot(tmp_path) == before
    assert not (tmp_path / "new").exists() and not (tmp_path / "home").exists()


def _read_only_mount(folder: Path, command: list[str]) -> list[str]:
    """``command`` run where ``folder`` is a read-only bind mount (a private mount namespace):
    read-only even for root, for whom ``chmod 555`` is no barrier."""
    script = 'mount --bind "$0" "$0" && mount -o remount,ro,bind "$0" && exec "$@"'
    return ["unshare", "-rm", "sh", "-c", script, str(folder), *command]


def test_collect_refuses_a_read_only_out(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if not os.access(ro, os.W_OK):
            proc = _run(COLLECT, ["--preset", "tiny", "--out", str(ro / "tiny")], tmp_path)
        else:  # root: make the folder read-only with a mount instead of its mode
            probe = _read_only_mount(ro, ["test", "!", "-w", str(ro)])
            if shutil.which("unshare") is None or subprocess.run(probe).returncode != 0:
                pytest.skip("root, and no private read-only mount (unshare -rm) here")
            env = {**os.environ, "AFFNAV_HOME": str(tmp_path / "home"), "OMP_NUM_THREADS": "1"}
            command = [sys.executable, "-m", COLLECT, "--preset", "tiny", "--out", str(ro / "tiny")]
            proc = subprocess.run(
                _read_only_mount(ro, command),
                cwd=REPO,
                capture_output=True,
                text=True,
                env=env,
                timeout=120,
            )
        _assert_one_line_error(proc, "is not writable")
        assert not list(ro.iterdir())
    finally:
        ro.chmod(0o755)


def test_collect_checks_out_with_os_access(tmp_path: Path, monkeypatch) -> None:
    # The read-only case where the test runs as root: what collect asks os.access decides.
    from affnav_sb3 import collect as collect_mod

    monkeypatch.setattr(collect_mod.os, "access", lambda path, mode: False)
    with pytest.raises(collect_mod.UsageError, match="is not writable; choose another --out"):
        collect_mod.check_args("tiny", tmp_path / "tiny", workers=1, seed=0)


# ------------------------------------------------------------- collect --resume elsewhere
@pytest.mark.parametrize(
    "flags, folder_says",
    [
        (["--preset", "tiny", "--seed", "1"], "--preset tiny --seed 0"),
        (["--preset", "small"], "--preset tiny --seed 0"),
    ],
)
def test_resume_with_other_settings_is_refused(
    tiny_dataset: Path, tmp_path: Path, flags: list[str], folder_says: str, capsys
) -> None:
    copy = _copy(tiny_dataset, tmp_path / "data")
    before = _snapshot(copy)
    proc = _in_process(COLLECT, [*flags, "--out", str(copy), "--resume"], capsys)
    line = _assert_one_line_error(proc, f"was built with {folder_says}")
    assert f"this run has {' '.join(flags)}" in line
    assert _snapshot(copy) == before


def test_interrupted_build_with_other_settings_is_refused(tiny_dataset: Path, tmp_path: Path):
    from affnav_sb3.collect import UsageError, collect

    # Before the manifest exists, build.json tells the folder's settings...
    copy = _copy(tiny_dataset, tmp_path / "interrupted")
    (copy / "manifest.json").unlink()
    with pytest.raises(UsageError, match="was built with --preset tiny --seed 0"):
        collect("tiny", copy, resume=True, seed=3, quiet=True)
    # ... a build of another generator version cannot be resumed at all ...
    settings = json.loads((copy / store.BUILD_SETTINGS).read_text())
    (copy / store.BUILD_SETTINGS).write_text(json.dumps({**settings, "generator_version": 1}))
    with pytest.raises(UsageError, match="another version's build cannot be resumed"):
        collect("tiny", copy, resume=True, quiet=True)
    # ... and without either (a build by an older collect), the scene names do.
    (copy / store.BUILD_SETTINGS).unlink()
    before = _snapshot(copy)
    with pytest.raises(UsageError, match=r"holds scene FloorPlan\d+_0 and 11 more.*--seed 3"):
        collect("tiny", copy, resume=True, seed=3, quiet=True)
    assert _snapshot(copy) == before


# ------------------------------------------------------------------- manifest tampering
def _scene(m: dict) -> str:
    return m["scenes"][3]


TAMPERINGS = {
    "files emptied": (lambda m: m.update(files={}), "no SHA-256 for affordances.json and 15"),
    "files removed": (lambda m: m.pop("files"), "no 'files' key"),
    "a JSON list": (lambda m: [m], "a JSON list, expected an object"),
    "scene dropped": (lambda m: m["scenes"].remove(_scene(m)), "but not in 'scenes'"),
    "scene and hash dropped": (
        lambda m: (
            m["files"].pop(f"scenes/{_scene(m)}/scene.json"),
            m["scenes"].remove(_scene(m)),
        ),
        "but not in 'scenes'",
    ),
    "scene hash dropped": (
        lambda m: m["files"].pop(f"scenes/{_scene(m)}/scene.json"),
        "no SHA-256 for scenes/",
    ),
    "graph hash dropped": (lambda m: m["files"].pop("graph.json"), "no SHA-256 for graph.json"),
    "affordances hash dropped": (
        lambda m: m["files"].pop("affordances.json"),
        "no SHA-256 for affordances.json",
    ),
    "episodes hash dropped": (
        lambda m: m["files"].pop("episodes/test.jsonl"),
        "no SHA-256 for episodes/test.jsonl",
    ),
    "scenes a string": (lambda m: m.update(scenes="FloorPlan1_0"), "'scenes' is a str"),
    "scenes empty": (lambda m: m.update(scenes=[]), "'scenes' is empty"),
    "scene twice": (lambda m: m["scenes"].append(m["scenes"][0]), "lists a scene twice"),
    "scene a path": (lambda m: m["scenes"].append("../../etc"), "not a scene name"),
    "seed a string": (lambda m: m.update(seed="0"), "'seed' is a str"),
    "seed a bool": (lambda m: m.update(seed=False), "'seed' is a bool"),
    "hash not hex": (lambda m: m["files"].update({"graph.json": "abc"}), "not 64 hex digits"),
    "file outside": (lambda m: m["files"].update({"../x": "0" * 64}), "not a path inside"),
}


@pytest.mark.parametrize("change, message", TAMPERINGS.values(), ids=TAMPERINGS)
def test_tampered_manifest_is_one_line_dataset_error(
    tiny_dataset: Path, tmp_path: Path, change, message: str
) -> None:
    copy = _copy(tiny_dataset, tmp_path / "tampered")
    manifest = json.loads((copy / "manifest.json").read_text())
    result = change(manifest)
    (copy / "manifest.json").write_text(
        json.dumps(result if isinstance(result, list) else manifest)
    )
    with pytest.raises(store.DatasetError) as err:
        store.load_manifest(copy)
    text = str(err.value)
    assert message in text
    assert "\n" not in text and "manifest.json" in text and "python -m affnav_sb3.collect" in text


def test_other_version_points_at_a_fresh_build(tiny_dataset: Path, tmp_path: Path) -> None:
    copy = _copy(tiny_dataset, tmp_path / "old")
    manifest = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps({**manifest, "generator_version": 1}))
    # --resume refuses another version's scenes, so the fix is a new folder.
    with pytest.raises(store.DatasetError, match="--out NEW_DIR"):
        store.load_manifest(copy)


def test_manifest_hashes_every_file_the_loader_reads(tiny_dataset: Path, monkeypatch) -> None:
    from affnav_sb3.dataset.folder import Dataset

    manifest = store.load_manifest(tiny_dataset)
    read: list[str] = []
    for name in ("read_json", "read_jsonl"):
        original = getattr(store, name)

        def spy(root, rel, _original=original):
            read.append(rel)
            return _original(root, rel)

        monkeypatch.setattr(store, name, spy)
    Dataset(tiny_dataset)
    assert read and set(read) <= set(manifest["files"]), set(read) - set(manifest["files"])
    assert set(store.dataset_files(manifest["scenes"])) == set(manifest["files"])


def test_legacy_manifest_under_a_hidden_folder_still_loads(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    # The collect before this check hashed nothing under a hidden folder such as ~/.cache.
    copy = _copy(tiny_dataset, tmp_path / ".cache" / "tiny")
    manifest = json.loads((copy / "manifest.json").read_text())
    (copy / "manifest.json").write_text(json.dumps({**manifest, "files": {}}))
    with pytest.warns(UserWarning, match="hashes no files.*--resume"):
        assert store.load_manifest(copy)["scenes"] == manifest["scenes"]
    scene = copy / "scenes" / manifest["scenes"][0] / "scene.json"
    scene.write_bytes(scene.read_bytes()[:-10])  # its DONE hash still catches this
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(store.DatasetError, match=manifest["scenes"][0]):
            store.load_manifest(copy)


# -------------------------------------------------------------------------- the detector
@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(miss_rate=1.5), r"miss_rate must be a probability in \[0, 1\], got 1.5"),
        (dict(miss_rate=-0.1), r"miss_rate .*\[0, 1\]"),
        (dict(false_positive_rate=2), r"false_positive_rate .*\[0, 1\]"),
        (dict(false_positive_rate=float("nan")), r"false_positive_rate .*\[0, 1\]"),
        (dict(miss_rate="0.2"), r"miss_rate .*\[0, 1\]"),
        (dict(box_jitter=-0.01), "box_jitter must be a finite number >= 0"),
        (dict(box_jitter=float("inf")), "box_jitter must be a finite number >= 0"),
    ],
)
def test_detector_noise_out_of_range_is_rejected(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        DetectorNoise(**kwargs)


def test_detector_noise_edges_are_valid() -> None:
    det = np.zeros((3, 5), np.float32)
    det[0] = (1, 0.1, 0.1, 0.5, 0.5)
    rng = np.random.default_rng(0)
    assert not DetectorNoise(miss_rate=1.0).apply(det, rng).any()  # every present tool missed
    assert DetectorNoise(false_positive_rate=1.0).apply(det, rng)[1:, 0].all()
    DetectorNoise(miss_rate=0, box_jitter=0, false_positive_rate=0)

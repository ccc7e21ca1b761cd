"""The data side of issue 22: read-only datasets, killed builds, file modes, parallel scene
writers, weights-only checkpoints, a dataset that works as soon as ``collect`` finishes, and
progress lines without a terminal. Collisions use real processes, corruptions use copies."""

from __future__ import annotations

import ast
import json
import logging
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import TINY_DETECTOR

from affnav_sb3.atomic import atomic_path, write_atomic
from affnav_sb3.dataset import store

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable

#: A frozen "network" whose row is a frame's mean colour: enough to build a feature table
#: without training anything. Exec'd here and in the subprocesses below.
STUB = """
class MeanColour:
    frozen_networks = ("mean",)

    def network_key(self, name):
        return "ab" * 32

    def network_dim(self, name):
        return 3

    def network_rows(self, name, x):
        return x.mean(dim=(2, 3))
"""
exec(STUB)  # noqa: S102 (the test's own constant)


def _linked_copy(src: Path, dst: Path, frames: bool = True) -> Path:
    """A copy of a dataset whose frame arrays are hard links (fast, no disk), without its
    trained networks and their stored rows. Every other file is a real copy, so editing it
    cannot touch the session's dataset."""

    def copy(a: str, b: str) -> None:
        if a.endswith(".npy"):
            os.link(a, b)
        else:
            shutil.copy2(a, b)

    # detector.json and detector.png are the detector's report and sheet, not dataset files.
    skip = ["detections", "features", "*.pt", "*.lock", "*.partial", "detector.*"]
    if not frames:
        skip.append("frames")
    shutil.copytree(src, dst, copy_function=copy, ignore=shutil.ignore_patterns(*skip))
    return dst


def _one_line_error(proc: subprocess.CompletedProcess, *expected: str) -> str:
    assert proc.returncode not in (0, -6, 134), (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [
        line
        for line in proc.stderr.splitlines()
        if line.strip() and not line.startswith("pybullet build time")
    ]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


def _run(args: list[str], env: dict | None = None, timeout: float = 180, **kw):
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run(
        [PYTHON, *args], cwd=REPO, capture_output=True, text=True, env=env, timeout=timeout, **kw
    )


# ------------------------------------------------------------------ 13: file modes and umask
@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_atomic_writes_respect_the_umask(tmp_path: Path, mask: int) -> None:
    old = os.umask(mask)
    try:
        write_atomic(tmp_path / "a.json", "{}")
        with atomic_path(tmp_path / "b.npy", ".npy") as tmp:
            np.save(tmp, np.zeros(3))
        store.write_scene(tmp_path, "FloorPlan1_0", {"scene": "FloorPlan1_0"})
    finally:
        os.umask(old)
    files = [tmp_path / "a.json", tmp_path / "b.npy", tmp_path / "scenes/FloorPlan1_0/scene.json"]
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == 0o666 & ~mask, f
    folder = tmp_path / "scenes" / "FloorPlan1_0"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o777 & ~mask
    assert store.scene_complete(tmp_path, "FloorPlan1_0")


def test_a_figure_that_fails_to_save_keeps_the_last_good_one(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from affnav_sb3.atomic import save_figure, temporaries

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    path = tmp_path / "figs" / "curve.png"
    save_figure(fig, path)
    plt.close(fig)
    good = path.read_bytes()
    assert good.startswith(b"\x89PNG")

    class KilledMidWrite:  # a report killed after writing part of its image
        def savefig(self, target, dpi):
            Path(target).write_bytes(good[:100])
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        save_figure(KilledMidWrite(), path)
    assert path.read_bytes() == good and not temporaries(path)


# --------------------------------------------------------- 14: parallel writers of one scene
WRITER = """
import sys
from pathlib import Path
from affnav_sb3.dataset import store
root, tag, n = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
errors = 0
for i in range(n):
    try:
        store.write_scene(root, "FloorPlan1_0", {"scene": "FloorPlan1_0", "by": tag})
    except OSError as e:
        errors += 1
        print(repr(e), file=sys.stderr)
sys.exit(1 if errors else 0)
"""


@pytest.mark.parametrize("same", [True, False], ids=["identical", "different"])
def test_two_processes_write_one_scene(tmp_path: Path, same: bool) -> None:
    procs = [
        subprocess.Popen(
            [PYTHON, "-c", WRITER, str(tmp_path), "a" if same else tag, "150"],
            stderr=subprocess.PIPE,
            text=True,
        )
        for tag in ("a", "b")
    ]
    results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    assert all(rc == 0 for rc, _ in results), results
    assert store.scene_complete(tmp_path, "FloorPlan1_0")
    record = json.loads((tmp_path / "scenes/FloorPlan1_0/scene.json").read_text())
    assert record["by"] in ({"a"} if same else {"a", "b"})
    assert sorted(p.name for p in (tmp_path / "scenes").iterdir()) == ["FloorPlan1_0"]


def test_a_different_or_broken_scene_is_replaced(tmp_path: Path) -> None:
    final = tmp_path / "scenes" / "FloorPlan1_0"
    final.mkdir(parents=True)
    (final / "scene.json").write_text("{trunc")  # a killed old writer's, without DONE
    store.write_scene(tmp_path, "FloorPlan1_0", {"scene": "FloorPlan1_0"})
    assert store.scene_complete(tmp_path, "FloorPlan1_0")
    assert json.loads((final / "scene.json").read_text()) == {"scene": "FloorPlan1_0"}
    assert [p.name for p in (tmp_path / "scenes").iterdir()] == ["FloorPlan1_0"]
    # A complete scene of other content (another build's) is replaced too, not kept.
    store.write_scene(tmp_path, "FloorPlan1_0", {"scene": "FloorPlan1_0", "v": 2})
    assert store.scene_complete(tmp_path, "FloorPlan1_0")
    assert json.loads((final / "scene.json").read_text())["v"] == 2
    assert [p.name for p in (tmp_path / "scenes").iterdir()] == ["FloorPlan1_0"]


# ------------------------------------------------- 12: temporaries of killed builds, lock files
HOLDER = """
import sys, time
from pathlib import Path
from affnav_sb3.atomic import atomic_path, build_lock
target = Path(sys.argv[1])
with build_lock(target.with_suffix(".lock")):
    with atomic_path(target, ".npy") as tmp:
        tmp.write_bytes(b"x" * 4096)
        print("ready", flush=True)
        time.sleep(120)
"""


def _start_holder(target: Path) -> subprocess.Popen:
    target.parent.mkdir(parents=True, exist_ok=True)
    p = subprocess.Popen([PYTHON, "-c", HOLDER, str(target)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_a_killed_feature_build_is_cleaned_by_the_next(tiny_dataset: Path, tmp_path: Path):
    from affnav_sb3.atomic import temporaries
    from affnav_sb3.features import FeatureTable

    root = _linked_copy(tiny_dataset, tmp_path / "d")
    table = FeatureTable(root, MeanColour(), "mean", progress=False)  # noqa: F821
    name = table.names[0]
    target = table.folder / f"{name}.npy"
    holder = _start_holder(target)  # a live build: holds the lock, has a temporary
    try:
        left = temporaries(target)
        assert len(left) == 1
        builder = threading.Thread(target=table.scene, args=(0,))
        builder.start()
        time.sleep(1.5)
        assert builder.is_alive(), "built while another process held the lock"
        assert temporaries(target) == left, "a live writer's temporary was removed"
    finally:
        holder.send_signal(signal.SIGKILL)  # as kill -9 leaves it: the temporary stays
        holder.wait()
    builder.join(timeout=120)
    assert not builder.is_alive()
    assert temporaries(target) == []
    assert table.scene(0).shape[1] == 3 and (table.folder / f"{name}.sha256").is_file()
    assert list(table.folder.glob("*.lock")) == [], "a finished build leaves its lock file"


def test_build_all_builds_the_other_scenes_while_another_process_builds_one(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    from affnav_sb3.features import FeatureTable

    root = _linked_copy(tiny_dataset, tmp_path / "d")
    table = FeatureTable(root, MeanColour(), "mean", progress=False)  # noqa: F821
    sidecars = [table.folder / f"{n}.sha256" for n in table.names]
    holder = _start_holder(table.folder / f"{table.names[0]}.npy")  # building the first scene
    try:
        builder = threading.Thread(target=table.build_all)
        builder.start()
        deadline = time.time() + 60
        while not all(p.is_file() for p in sidecars[1:]) and time.time() < deadline:
            time.sleep(0.2)
        assert all(p.is_file() for p in sidecars[1:]), "waited on the held scene, not the rest"
        assert builder.is_alive() and not sidecars[0].exists()  # it waits for the held one last
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    builder.join(timeout=120)
    assert not builder.is_alive() and sidecars[0].is_file()
    assert table.scene(0).shape[1] == 3


def test_a_killed_frame_render_is_cleaned_by_the_next(
    tiny_dataset: Path, tmp_path: Path, monkeypatch
):
    from affnav_sb3.atomic import temporaries
    from affnav_sb3.dataset import frames
    from affnav_sb3.dataset.folder import Dataset

    root = _linked_copy(tiny_dataset, tmp_path / "d")
    data = Dataset.load(root)
    rec = next(iter(data.scenes.values()))
    *arrays, sidecar = store.frame_paths(root, rec["scene"], 64)
    sidecar.unlink()  # this scene's render was killed before its sidecar
    for p in arrays:
        (p.parent / f".{p.name}.k1ll3d.tmp.npy").write_bytes(b"half")
    (sidecar.with_suffix(".lock")).write_text("")
    original = {p: np.load(p) for p in arrays}

    def render(self, record):  # the real writer, without pybullet's 30 s per scene
        for p, arr in original.items():
            p.unlink()
            with atomic_path(p, ".npy") as tmp:
                np.save(tmp, arr)
        write_atomic(sidecar, " ".join(store.sha256_file(p) for p in arrays) + "\n")

    monkeypatch.setattr(frames.CacheBackend, "build", render)
    cache = frames.CacheBackend(root, 64, lambda r: None)
    assert cache._load(rec)[0].shape == original[arrays[0]].shape
    assert [temporaries(p) for p in arrays] == [[], [], []]
    assert not sidecar.with_suffix(".lock").exists()


def test_killed_detections_are_cleaned_by_the_next(tiny_dataset: Path, tmp_path: Path) -> None:
    from affnav_sb3.atomic import temporaries
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.learned_detections import detections_dir, write_detections

    root = _linked_copy(tiny_dataset, tmp_path / "d")
    data = Dataset.load(root)
    ckpt = tmp_path / "det.pt"
    ckpt.write_bytes(b"only its hash names the folder")
    folder = detections_dir(root, ckpt)
    folder.mkdir(parents=True)
    name = data.manifest["scenes"][0]
    (folder / f".{name}.npy.k1ll3d.tmp.npy").write_bytes(b"half")
    (folder / "write.lock").write_text("")
    n = len(data.tools)
    write_detections(
        root, ckpt, data.tools, lambda x: np.zeros((len(x), n, 5), np.float32), 64, False
    )
    assert temporaries(folder / f"{name}.npy") == []
    assert not (folder / "write.lock").exists()
    assert (folder / "meta.json").is_file()


def test_a_waiter_on_a_removed_lock_file_takes_the_new_one(tmp_path: Path) -> None:
    from affnav_sb3.atomic import build_lock

    lock = tmp_path / "x.lock"
    order = []

    def second() -> None:
        with build_lock(lock):
            order.append("second")
            # Without the re-check, this waiter would hold the removed file's inode, and a
            # newcomer would create a new file and take it at once: two holders.
            with build_lock(lock, wait=False) as newcomer:
                order.append(newcomer)

    with build_lock(lock):
        t = threading.Thread(target=second)
        t.start()
        time.sleep(0.5)
        order.append("first")
    t.join(timeout=10)
    assert order == ["first", "second", False]
    assert not lock.exists()


# --------------------------------------------------------------- 7: a read-only dataset
READER = (
    STUB
    + """
import sys
from pathlib import Path
from affnav_sb3.features import FeatureTable
table = FeatureTable(Path(sys.argv[1]), MeanColour(), "mean", progress=False)
print(table.scene(0).shape[0], table.scene(1).shape[0])
print(table.folder)
"""
)


def _as_other_user() -> list[str]:
    """A prefix that runs a command without root's right to write anywhere (a read-only
    dataset is only read-only to other users)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: cannot drop the right to write")
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


def test_a_read_only_dataset_keeps_its_derived_files_elsewhere(tiny_dataset: Path) -> None:
    from affnav_sb3.features import FeatureTable

    prefix = _as_other_user()
    # Not under pytest's tmp_path: the other user must reach it.
    top = Path(tempfile.mkdtemp(prefix="affnav-ro-"))
    try:
        os.chmod(top, 0o755)
        root = _linked_copy(tiny_dataset, top / "tiny")
        FeatureTable(root, MeanColour(), "mean", progress=False).scene(0)  # noqa: F821
        home = top / "home"
        home.mkdir()
        os.chmod(home, 0o777)
        subprocess.run(["chmod", "-R", "a-w", str(root)], check=True)
        before = sorted(str(p) for p in root.rglob("*"))
        env = {k: v for k, v in os.environ.items() if k not in ("AFFNAV_CACHE", "AFFNAV_HOME")}
        env |= {"HOME": str(home), "AFFNAV_HOME": str(home / "affnav"), "OMP_NUM_THREADS": "1"}
        proc = subprocess.run(
            [*prefix, PYTHON, "-c", READER, str(root)],
            cwd=top,
            env=env,
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert proc.returncode == 0, proc.stderr
        counts, folder = proc.stdout.splitlines()
        assert all(int(n) > 0 for n in counts.split())
        assert Path(folder).is_relative_to(home / "affnav" / "derived")
        assert list(Path(folder).glob("*.sha256")), "scene 1 was not built in the cache"
        assert sorted(str(p) for p in root.rglob("*")) == before, "wrote into the dataset"
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(top)], check=False)
        shutil.rmtree(top, ignore_errors=True)


# -------------------------------------------------- 11: trainers on a truncated manifest
TRAINERS = [
    ("affnav_sb3.perception.train_encoder", []),
    ("affnav_sb3.perception.train_manipulation", []),
    ("affnav_sb3.perception.train_detector", ["--backbone", "none"]),
    ("affnav_sb3.perception.train_landscape", []),
]


@pytest.fixture(scope="module")
def truncated(tiny_dataset: Path, tmp_path_factory) -> Path:
    root = _linked_copy(tiny_dataset, tmp_path_factory.mktemp("trunc") / "d", frames=False)
    text = (root / "manifest.json").read_text()
    (root / "manifest.json").write_text(text[: len(text) // 2])
    return root


@pytest.mark.parametrize("module,extra", TRAINERS, ids=[m.rsplit(".", 1)[1] for m, _ in TRAINERS])
def test_trainers_on_a_truncated_manifest_say_so(truncated: Path, module: str, extra: list[str]):
    out = truncated / "net.pt"
    proc = _run(["-m", module, "--dataset", str(truncated), "--out", str(out), *extra])
    _one_line_error(proc, "manifest.json", "affnav_sb3.collect")
    assert not out.exists()


# -------------------------------------------------------------- world.show's bad flags
SHOW_BAD = [
    (["--resolution", "-5"], "--resolution -5"),
    (["--resolution", "0"], "--resolution 0"),
    (["--resolution", "100000"], "--resolution 100000"),
    (["--variant", "-1"], "--variant -1"),
]


@pytest.mark.parametrize("args,expected", SHOW_BAD, ids=[" ".join(a) for a, _ in SHOW_BAD])
def test_show_validates_its_flags(tmp_path: Path, args: list[str], expected: str) -> None:
    proc = _run(["-m", "affnav_sb3.world.show", "FloorPlan1", "--out", str(tmp_path), *args])
    _one_line_error(proc, expected)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------- 15: nothing loaded runs code
class _Boom:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


MARKER = Path(tempfile.gettempdir()) / f"affnav-pwned-{os.getpid()}"


def _loaders():
    from affnav_sb3.perception.detector import load_detector_checkpoint
    from affnav_sb3.perception.landscape import load_landscape_checkpoint
    from affnav_sb3.perception.manipulation import load_checkpoint

    return [load_checkpoint, load_detector_checkpoint, load_landscape_checkpoint]


@pytest.mark.parametrize("which", range(3), ids=["classifier", "detector", "landscape"])
def test_a_crafted_checkpoint_cannot_run_code(tmp_path: Path, which: int) -> None:
    import torch as th

    path = tmp_path / "evil.pt"
    th.save({"format": "x", "model": _Boom()}, path)
    MARKER.unlink(missing_ok=True)
    with pytest.raises(Exception, match="(?i)weights.only|unpickl|global"):
        _loaders()[which](path)
    assert not MARKER.exists(), "loading a .pt ran code"


def _calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            base = node.func.value
            yield (base.id if isinstance(base, ast.Name) else ""), node.func.attr, node


def test_every_torch_load_is_weights_only_and_every_yaml_load_safe() -> None:
    torch_loads = 0
    for path in sorted((REPO / "affnav_sb3").rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for base, attr, node in _calls(tree):
            where = f"{path.relative_to(REPO)}:{node.lineno}"
            if base in ("th", "torch") and attr == "load":
                torch_loads += 1
                kw = {k.arg: k.value for k in node.keywords}
                assert isinstance(kw.get("weights_only"), ast.Constant), where
                assert kw["weights_only"].value is True, where
            if base == "yaml":
                assert attr not in ("load", "unsafe_load", "full_load", "load_all"), where
            if base == "pickle" or attr == "loads" and base in ("pickle", "dill", "cloudpickle"):
                raise AssertionError(f"{where}: unpickles")
    assert torch_loads >= 2  # the scan sees the loaders (manipulation.py, train_detector.py)


def test_a_yaml_config_cannot_run_code(tmp_path: Path) -> None:
    from affnav_sb3.train import UsageError, load_hyperparams

    conf = tmp_path / "evil.yml"
    conf.write_text(
        f"AffNav/AffordanceNav-v0:\n  n_envs: !!python/object/apply:os.system ['touch {MARKER}']\n"
    )
    MARKER.unlink(missing_ok=True)
    with pytest.raises(UsageError, match="evil.yml"):
        load_hyperparams("a2c", "AffNav/AffordanceNav-v0", conf)
    assert not MARKER.exists(), "a YAML config ran code"


# ------------------------------------------- 16: a freshly collected dataset works in gym.make


def _scenes_only(tiny_dataset: Path, to: Path) -> Path:
    """A folder as an interrupted collect leaves it: mined scenes (and rendered frames), no
    manifest, no detector; ``--resume`` finishes it in seconds."""
    to.mkdir()
    shutil.copytree(tiny_dataset / "scenes", to / "scenes")
    shutil.copytree(tiny_dataset / "frames", to / "frames", copy_function=os.link)
    # The fixture's stored detector rows: a detector trained with its flags has its bytes, so
    # write_detections finds every scene stored (minutes of forwards saved), and any other
    # checkpoint names another folder.
    shutil.copytree(tiny_dataset / "detections", to / "detections", copy_function=os.link)
    for lock in [*(to / "frames").glob("*.lock"), *(to / "detections").rglob("*.lock")]:
        lock.unlink()
    return to


def test_collect_finishes_a_dataset_that_gym_make_reads(tiny_dataset: Path, tmp_path, monkeypatch):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import affnav_sb3  # noqa: F401 (registers the env)
    from affnav_sb3 import collect

    root = _scenes_only(tiny_dataset, tmp_path / "d")
    # The preset's budget (frozen_budgets.yml) is the fixture's; the fixture's threads too.
    monkeypatch.setattr(collect, "DETECTOR_FLAGS", TINY_DETECTOR[-2:])
    assert TINY_DETECTOR[-2:] == ["--num-threads", "2"]
    collect.main(["--preset", "tiny", "--out", str(root), "--resume", "--workers", "1"])
    # Trained again with the fixture's seed and flags, the detector is the fixture's, bit for bit.
    assert (root / "detector.pt").read_bytes() == (tiny_dataset / "detector.pt").read_bytes()
    env = gym.make("AffNav/AffordanceNav-v0", dataset=str(root))
    check_env(env.unwrapped)
    env.close()


def test_collect_no_detector_skips_the_stage(tiny_dataset: Path, tmp_path, monkeypatch) -> None:
    import gymnasium as gym

    import affnav_sb3  # noqa: F401
    from affnav_sb3 import collect

    root = _scenes_only(tiny_dataset, tmp_path / "d")
    monkeypatch.setattr(collect, "DETECTOR_FLAGS", ["--epochs", "0"])  # would fail if it ran
    collect.main(["--preset", "tiny", "--out", str(root), "--resume", "--no-detector"])
    assert not (root / "detector.pt").exists()
    with pytest.raises(store.DatasetError, match="train_detector"):
        gym.make("AffNav/AffordanceNav-v0", dataset=str(root))
    gym.make("AffNav/AffordanceNav-v0", dataset=str(root), detector="gt").close()


# ------------------------------------------------- 17: progress lines without a terminal
def test_progress_log_lines_have_the_time_left(caplog, monkeypatch) -> None:
    from affnav_sb3 import progress_log

    monkeypatch.setattr(progress_log, "stderr_is_terminal", lambda: False)
    log = logging.getLogger("affnav_sb3.test")
    stages = progress_log.ProgressLog("thing", 4, log, unit="epoch")
    with caplog.at_level(logging.INFO, logger="affnav_sb3.test"):
        for k in range(4):
            stages.step(f"loss {k}")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 4
    assert lines[0].startswith("thing: epoch 1/4 done in ") and "left; loss 0" in lines[0]
    monkeypatch.setattr(progress_log, "stderr_is_terminal", lambda: True)
    caplog.clear()
    progress_log.ProgressLog("thing", 2, log).step()
    assert caplog.records == []  # a terminal has the bar


@pytest.mark.parametrize("terminal", [True, False])
def test_the_frame_caches_per_frame_bar_defaults_to_whether_stderr_is_a_terminal(
    terminal, monkeypatch, tmp_path
):
    from affnav_sb3.dataset import frames

    monkeypatch.setattr(frames, "stderr_is_terminal", lambda: terminal)
    assert frames.CacheBackend(tmp_path, 64, None).show_progress is terminal
    assert frames.CacheBackend(tmp_path, 64, None, show_progress=True).show_progress is True


def _scene_lines(root: Path, what: str) -> list[str]:
    """The expected ProgressLog lines (up to " done") of one pass over the train, then the val
    scenes; ``what`` holds ``{split}``."""
    from affnav_sb3.dataset.folder import Dataset

    splits = [r["split"] for r in Dataset.load(root).scenes.values()]
    return [
        f"{what.format(split=split)}: scene {k}/{splits.count(split)}"
        for split in ("train", "val")
        for k in range(1, splits.count(split) + 1)
    ]


def test_a_trainer_without_a_terminal_logs_each_epoch(tiny_dataset: Path, tmp_path: Path) -> None:
    root = _linked_copy(tiny_dataset, tmp_path / "d")
    out = tmp_path / "clf.pt"
    args = ["--epochs", "2", "--train-frames", "16", "--val-frames", "16", "--no-progress"]
    proc = _run(
        [
            "-m",
            "affnav_sb3.perception.train_manipulation",
            "--dataset",
            str(root),
            "--out",
            str(out),
        ]
        + args
    )
    assert proc.returncode == 0, proc.stderr
    lines = [line.split(" done")[0] for line in proc.stderr.splitlines() if "left" in line]
    # One line per scene whose frames it reads (the first trainer renders them), then epochs.
    frames = _scene_lines(root, "{split} frames (rendered on first use)")
    epochs = ["manipulation classifier: epoch 1/2", "manipulation classifier: epoch 2/2"]
    assert lines == frames + epochs, proc.stderr
    assert out.is_file()


def test_the_detector_trainer_without_a_terminal_logs_each_scene_and_epoch(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    root = _linked_copy(tiny_dataset, tmp_path / "d")
    out = tmp_path / "det.pt"
    args = ["--train-frames", "16", "--val-frames", "16", "--epochs", "1", "--backbone", "none"]
    args += ["--no-precompute", "--no-progress", "--num-threads", "1"]
    proc = _run(
        ["-m", "affnav_sb3.perception.train_detector", "--dataset", str(root), "--out", str(out)]
        + args
    )
    assert proc.returncode == 0, proc.stderr
    lines = [line.split(" done")[0] for line in proc.stderr.splitlines() if "left" in line]
    scenes = _scene_lines(root, "detector {split} frames and boxes")
    assert lines == [*scenes, "detector: epoch 1/1"], proc.stderr


# ---------------------------------------------------------------- 18: the reuse example
@pytest.fixture(scope="module")
def example():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "omg_example", REPO / "examples" / "omg_on_custom_env.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_example_world_has_few_distinct_frames(example) -> None:
    """The frozen ResNets dominate the example's time; they run once per distinct frame."""
    env, frames = example.StationCorridorEnv(), set()
    rng = np.random.default_rng(0)
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        frames.add(obs["rgb"].tobytes())
        for _ in range(5):
            obs, *_ = env.step(int(rng.integers(2)))
            frames.add(obs["rgb"].tobytes())
    assert len(frames) <= len(example.TOOLS) * 9


def test_the_example_evaluates_in_batches(example, monkeypatch) -> None:
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(example.StationCorridorEnv, n_envs=2, seed=0)
    model = A2C(
        "MultiInputPolicy",
        env,
        policy_kwargs=example.omg_policy_kwargs(example.toy_graph()),
        seed=0,
    )
    calls = []
    predict = model.predict

    def counted(obs, **kw):
        calls.append(len(obs["rgb"]))
        return predict(obs, **kw)

    monkeypatch.setattr(model, "predict", counted)
    rate = example.success_rate(model, episodes=50)
    assert 0.0 <= rate <= 1.0
    # One batched call per step of the longest episode (30 steps), not one per episode step.
    assert len(calls) <= 30 and set(calls) == {50}
    import inspect

    default = inspect.getsource(example.main).split('"--steps", type=int, default=')[1]
    assert int(default.split(")")[0]) <= 1000  # measured: 49 CPU-s at load 15 for 1000 steps

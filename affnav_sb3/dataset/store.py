"""The dataset on disk: one folder, a manifest with SHA-256 hashes, scenes written atomically.

```
DIR/manifest.json            format and generator versions, seed, preset, file hashes
DIR/build.json               the settings of the build in progress (what --resume checks)
DIR/affordances.json         the affordance list and its counts per manipulation
DIR/graph.json               the OMG relations (loadable without the dataset)
DIR/scenes/<scene>/scene.json
DIR/episodes/{val,test}.jsonl
```
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import re
import shutil
import sqlite3
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from affnav_sb3.atomic import atomic_path, build_lock, remove_temporaries, umask, write_atomic

FORMAT_VERSION = 2  # 2: O(p) from 32x32 segmentation, E* with ties

#: Written before the first scene, so that ``collect --resume`` can refuse other settings even
#: before a manifest exists. Not hashed: it says how the folder is built, not what it holds.
BUILD_SETTINGS = "build.json"

#: The files that ``dataset.folder.Dataset`` reads besides ``scenes/<name>/scene.json``;
#: the manifest must hash every one of them (and every listed scene).
DATASET_FILES = ("affordances.json", "graph.json", "episodes/val.jsonl", "episodes/test.jsonl")

#: The manifest's keys and types, as ``collect`` writes them. Checked by hand: a tampered or
#: truncated manifest must give one line, and jsonschema is no dependency.
MANIFEST_SCHEMA: dict[str, type] = {
    "preset": str,
    "seed": int,
    "generator_version": int,
    "format_version": int,
    "n_affordances": int,
    "episodes_version": int,
    "episodes": dict,  # per split: the fixed file's composition (dataset.episodes.composition)
    "scenes": list,
    "files": dict,
}
_SCENE_NAME = re.compile(r"[A-Za-z0-9_]+")  # FloorPlan1_0: never a path
_SHA256 = re.compile(r"[0-9a-f]{64}")


#: Where datasets are built by default: ``$AFFNAV_HOME``, else the user's cache.
DEFAULT_ROOT = Path(os.environ.get("AFFNAV_HOME", Path.home() / ".cache" / "affnav_sb3"))
#: The preset that the env and the main job use when no dataset is given.
DEFAULT_PRESET = "small"
#: The derived caches of datasets that this user cannot write (see :func:`cache_root`).
DERIVED_ROOT = DEFAULT_ROOT / "derived"
_FALLBACK_NOTED: set[str] = set()
log = logging.getLogger(__name__)


class DatasetError(ValueError):
    """A dataset is missing, corrupt or from another version; the message says how to fix it."""


def build_lock_path(sidecar: Path) -> Path:
    """The lock file that :func:`build_once` holds while it builds what ``sidecar`` completes."""
    return sidecar.with_suffix(".lock")


def build_once(
    sidecar: Path, outputs: Sequence[Path], build: Callable[[], None], what: str
) -> None:
    """Run ``build`` (which writes ``outputs``, then ``sidecar`` last) unless ``sidecar`` exists,
    under the sidecar's lock: a parallel builder waits, then finds it done. Holding the lock,
    no live writer exists, so temporaries left beside the files are a killed build's and are
    removed first.

    :param what: the thing built, for the log and the error, e.g. ``"the frame cache X"``.
    :raises DatasetError: when the folder is not writable (one line: set ``AFFNAV_CACHE``).
    """
    try:
        sidecar.parent.mkdir(parents=True, exist_ok=True)
        with build_lock(build_lock_path(sidecar)):
            if not sidecar.is_file():
                n = remove_temporaries(*outputs, sidecar)
                if n:
                    log.info("removed %d temporaries of an interrupted build of %s", n, what)
                build()
    except OSError as e:
        if e.errno not in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise
        raise DatasetError(
            f"cannot write {what} ({e.strerror}); set AFFNAV_CACHE to a writable folder"
        ) from None


def rebuild_hint(root: Path, preset: str | None = None, fresh: bool = False) -> str:
    """The command that fixes a dataset.

    :param fresh: the folder holds another version's data, which ``--resume`` refuses to mix in:
        point at a new folder instead.
    """
    if fresh:
        return (
            f"build it again with: python -m affnav_sb3.collect --preset {preset or 'small'} "
            f"--out NEW_DIR (or delete {root} first)"
        )
    return (
        f"rebuild it with: python -m affnav_sb3.collect --preset {preset or 'small'} "
        f"--out {root} --resume"
    )


def cache_root(root: str | os.PathLike[str]) -> Path:
    """Where a dataset's derived caches (``frames/``, ``features/``) and their build locks live:
    the dataset folder itself, or ``$AFFNAV_CACHE/<name>-<manifest SHA-256>`` when
    ``AFFNAV_CACHE`` is set (a bigger or faster disk). A dataset folder that this user cannot
    write (a shared or read-only copy) gets :data:`DERIVED_ROOT` ``/<name>-<manifest SHA-256>``
    instead: derived files can always be rebuilt, so they need not sit beside the data. Keyed by
    the manifest, so two versions of a dataset never share a cache.

    :param root: the dataset folder.
    """
    root = Path(root).expanduser()
    base = os.environ.get("AFFNAV_CACHE")
    if not base and _writable(root):
        return root
    manifest = hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest()
    name = f"{root.resolve().name}-{manifest[:16]}"
    if base:
        return Path(base).expanduser() / name
    out = DERIVED_ROOT / name
    if str(root) not in _FALLBACK_NOTED:
        _FALLBACK_NOTED.add(str(root))
        log.info(
            "%s is read-only: its derived caches go to %s (set AFFNAV_CACHE to move)", root, out
        )
    return out


def derived_roots(root: str | os.PathLike[str]) -> tuple[Path, ...]:
    """Where to look for a dataset's complete derived files, first to last: :func:`cache_root`,
    then the dataset folder itself when the cache is elsewhere because the folder is read-only
    (a dataset copied with its ``frames/`` and ``features/``, which are read as they are).

    :param root: the dataset folder.
    """
    root = Path(root).expanduser()
    first = cache_root(root)
    return (first,) if first == root or _writable(root) else (first, root)


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def frame_paths(
    root: str | os.PathLike[str], scene: str, size: int, frames: Path | None = None
) -> tuple[Path, ...]:
    """``(rgb, instance, detections, SHA-256 sidecar)`` files of one scene's frame cache.

    :param root: the dataset folder.
    :param scene: a scene name such as ``"FloorPlan1_0"``.
    :param size: the frames' side in pixels.
    :param frames: the frames folder, when the caller fixed it already (default:
        ``cache_root(root) / "frames"``).
    """
    base = (frames or cache_root(root) / "frames") / f"{scene}_{size}"
    return tuple(base.with_suffix(s) for s in (".rgb.npy", ".inst.npy", ".det.npy", ".sha256"))


#: Digests already computed, by what ``stat`` says of each file. Like git's index and DVC's
#: state database, a file whose device, inode, size, mtime and ctime are unchanged is not read
#: again: every run start checks every table and frame file of a dataset (17 GB for ``bench``),
#: which costs minutes when read, milliseconds when looked up. ctime cannot be set back by a
#: user, so a file edited in place and re-dated is read again.
DIGESTS = DEFAULT_ROOT / "digests.sqlite"
#: Smaller files are read again: that costs less than the lookup.
DIGEST_MIN_BYTES = 1 << 20
#: A digest is recorded only for a file unchanged this long (nanoseconds), as git refuses
#: "racy" index entries: file times are coarser than a write, so a file hashed just after a
#: write could change again with the same times.
_SETTLED_NS = 2_000_000_000
_DIGEST_DB: dict[int, sqlite3.Connection | None] = {}


def _digest_db() -> sqlite3.Connection | None:
    """This process's connection to :data:`DIGESTS` (None where it cannot be opened: then
    every file is read). One per process: a sqlite connection must not cross a fork."""
    pid = os.getpid()
    if pid not in _DIGEST_DB:
        try:
            DIGESTS.parent.mkdir(parents=True, exist_ok=True)
            db = sqlite3.connect(DIGESTS, timeout=30)
            with db:
                db.execute(
                    "CREATE TABLE IF NOT EXISTS digest (dev INTEGER, ino INTEGER, stamp TEXT, "
                    "sha256 TEXT, PRIMARY KEY (dev, ino))"
                )
            _DIGEST_DB[pid] = db
        except (OSError, sqlite3.Error) as e:
            log.debug("no digest cache at %s (%s): every file is read", DIGESTS, e)
            _DIGEST_DB[pid] = None
    return _DIGEST_DB[pid]


def _read_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_file(path: Path) -> str:
    """The SHA-256 of ``path``'s bytes, read once per file version (see :data:`DIGESTS`).

    :param path: a file.
    """
    st = os.stat(path)
    db = _digest_db() if st.st_size >= DIGEST_MIN_BYTES else None
    if db is None:
        return _read_sha256(path)
    key, stamp = (st.st_dev, st.st_ino), f"{st.st_size} {st.st_mtime_ns} {st.st_ctime_ns}"
    try:
        row = db.execute("SELECT stamp, sha256 FROM digest WHERE dev=? AND ino=?", key).fetchone()
    except sqlite3.Error:
        row = None
    if row is not None and row[0] == stamp:
        return row[1]
    sha = _read_sha256(path)
    if time.time_ns() - max(st.st_mtime_ns, st.st_ctime_ns) > _SETTLED_NS:
        try:
            with db:
                db.execute("INSERT OR REPLACE INTO digest VALUES (?, ?, ?, ?)", (*key, stamp, sha))
        except sqlite3.Error as e:  # a read-only or locked cache: the next run reads it again
            log.debug("digest of %s not recorded: %s", path, e)
    return sha


def dumps(obj) -> str:
    """Canonical JSON, so that the same content gives the same bytes and hash."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def write_scene(root: Path, name: str, record: dict) -> None:
    """Write ``scenes/<name>/scene.json`` (and its ``DONE`` hash) into a temporary folder of this
    writer's own, then rename it into place, so that parallel writers of one scene never share
    a temporary. A writer that finds the scene already written, identical, by another process
    keeps that one; a different or incomplete one is moved aside and replaced.

    :param root: the dataset folder.
    :param name: the scene name.
    :param record: its ``scene.json`` content.
    """
    scenes = root / "scenes"
    scenes.mkdir(parents=True, exist_ok=True)
    final = scenes / name
    tmp = Path(tempfile.mkdtemp(dir=scenes, prefix=f".{name}.", suffix=".tmp"))
    try:
        os.chmod(tmp, 0o777 & ~umask())  # mkdtemp's 0700 would hide the scene from other users
        for f, text in (("scene.json", dumps(record)), ("DONE", None)):
            with atomic_path(tmp / f) as t:
                t.write_text(text if text is not None else sha256_file(tmp / "scene.json"))
        for _ in range(100):  # each turn, another writer renamed a folder in between
            try:
                os.rename(tmp, final)  # fails when final exists (a non-empty folder)
                return
            except OSError:
                if not final.exists():
                    continue
            if scene_complete(root, name) and _same_scene(final, tmp):
                return  # the other writer wrote the same scene: keep it
            old = Path(tempfile.mkdtemp(dir=scenes, prefix=f".{name}.", suffix=".old"))
            try:
                os.rename(final, old / name)  # aside, atomically; then ours goes in
            except FileNotFoundError:
                pass
            finally:
                shutil.rmtree(old, ignore_errors=True)
        raise OSError(f"cannot write {final}: other writers keep replacing it")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _same_scene(a: Path, b: Path) -> bool:
    try:
        return all((a / f).read_bytes() == (b / f).read_bytes() for f in ("scene.json", "DONE"))
    except OSError:  # moved aside by a third writer meanwhile
        return False


def scene_complete(root: Path, name: str) -> bool:
    """Whether a scene folder was fully written and its file still matches its hash."""
    folder = root / "scenes" / name
    try:
        return (folder / "DONE").read_text() == sha256_file(folder / "scene.json")
    except OSError:
        return False


def dataset_files(scenes: list[str]) -> list[str]:
    """Every file that the loader reads, relative to the dataset folder: what the manifest
    hashes."""
    return [*DATASET_FILES, *(f"scenes/{n}/scene.json" for n in scenes)]


def write_manifest(root: Path, meta: dict) -> dict:
    """Write ``manifest.json`` with the SHA-256 of every file the loader reads, and of nothing
    else: a stray file, or a derived one with its own hash record (classifier, features, frame
    cache), must not make the dataset count as corrupt when it is rebuilt.

    :param meta: preset, seed, generator version, ``scenes`` and counts.
    """
    files = dataset_files(meta["scenes"])
    manifest = {
        **meta,
        "format_version": FORMAT_VERSION,
        "files": {rel: sha256_file(root / rel) for rel in files},
    }
    write_atomic(root / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


def _in_hidden_folder(root: Path) -> bool:
    paths = (Path(os.path.abspath(root.expanduser())), root.expanduser().resolve())
    return any(part.startswith(".") and part != ".." for p in paths for part in p.parts)


def load_manifest(root: Path, verify: bool = True) -> dict:
    """Read and check a dataset's manifest: its schema, that it hashes every file the loader
    reads and lists every scene on disk, and (``verify``) every file's SHA-256.

    :raises DatasetError: naming the missing or mismatching file and the command that fixes it.
    """
    from affnav_sb3.dataset.episodes import EPISODES_VERSION
    from affnav_sb3.world.floorplans import GENERATOR_VERSION

    root = Path(root)
    path = root / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"No dataset at {root} (manifest.json missing); {rebuild_hint(root)}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path} is corrupt ({e}); {rebuild_hint(root)}") from None
    if not isinstance(manifest, dict):
        raise DatasetError(
            f"{path} is corrupt (a JSON {type(manifest).__name__}, expected an object); "
            f"{rebuild_hint(root)}"
        )
    preset = manifest.get("preset") if isinstance(manifest.get("preset"), str) else None
    if manifest.get("format_version") != FORMAT_VERSION or (
        manifest.get("generator_version") != GENERATOR_VERSION
    ):
        raise DatasetError(
            f"{root} has format/generator version {manifest.get('format_version')}/"
            f"{manifest.get('generator_version')}, this affnav_sb3 needs {FORMAT_VERSION}/"
            f"{GENERATOR_VERSION}; {rebuild_hint(root, preset, fresh=True)}"
        )
    if manifest.get("episodes_version", 1) != EPISODES_VERSION:
        # Only the episode files differ: --resume keeps the scenes and rewrites them.
        raise DatasetError(
            f"{root} has val/test episodes of version {manifest.get('episodes_version', 1)} "
            f"(not balanced by manipulation), this affnav_sb3 needs {EPISODES_VERSION}; "
            f"{rebuild_hint(root, preset)} (keeps its scenes, rewrites the episodes in seconds)"
        )
    # An earlier collect skipped files by their absolute path, so under a hidden folder (~/.cache,
    # the default) it hashed none. Only there is an empty "files" accepted, with the scenes
    # checked against their DONE hashes; anywhere else it is tampering.
    legacy = manifest.get("files") == {} and _in_hidden_folder(root)
    _check_schema(manifest, path, rebuild_hint(root, preset), legacy)
    hashes = manifest["files"]
    if legacy:
        warnings.warn(
            f"{path} hashes no files (an older collect under a hidden folder); only its scenes "
            f"are checked. To hash every file, {rebuild_hint(root, preset)}",
            stacklevel=2,
        )
        hashes = {}
        for n in manifest["scenes"]:
            done = root / "scenes" / n / "DONE"
            hashes[f"scenes/{n}/scene.json"] = done.read_text() if done.is_file() else None
    if verify:
        for rel, digest in hashes.items():
            f = root / rel
            if not f.is_file() or digest is None:
                missing = f if digest is not None else f.parent / "DONE"
                raise DatasetError(f"{missing} is missing; {rebuild_hint(root, preset)}")
            if sha256_file(f) != digest:
                raise DatasetError(
                    f"{f} does not match its SHA-256 in manifest.json (corrupt or "
                    f"edited); {rebuild_hint(root, preset)}"
                )
    return manifest


def _check_schema(manifest: dict, path: Path, hint: str, legacy: bool = False) -> None:
    """Raise a one-line :class:`DatasetError` unless ``manifest`` has :data:`MANIFEST_SCHEMA`,
    hashes every file the loader reads and lists exactly the scenes on disk.

    :param legacy: an empty ``files`` from an older collect (see :func:`load_manifest`).
    """

    def bad(what: str) -> DatasetError:
        return DatasetError(f"{path} is corrupt or was edited ({what}); {hint}")

    for key, kind in MANIFEST_SCHEMA.items():
        if key not in manifest:
            raise bad(f"no {key!r} key")
        value = manifest[key]
        # bool is an int to isinstance, but never a valid seed or version.
        if not isinstance(value, kind) or isinstance(value, bool):
            raise bad(f"{key!r} is a {type(value).__name__}, expected a {kind.__name__}")
    scenes, files = manifest["scenes"], manifest["files"]
    if not scenes:
        raise bad("'scenes' is empty")
    for name in scenes:
        if not isinstance(name, str) or not _SCENE_NAME.fullmatch(name):
            raise bad(f"'scenes' holds {name!r}, not a scene name such as FloorPlan1_0")
    if len(set(scenes)) != len(scenes):
        raise bad("'scenes' lists a scene twice")
    for rel, digest in files.items():
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise bad(f"'files' holds {rel!r}, not a path inside the dataset")
        if not isinstance(digest, str) or not _SHA256.fullmatch(digest):
            raise bad(f"the SHA-256 of {rel} is {digest!r}, not 64 hex digits")
    unhashed = [] if legacy else [rel for rel in dataset_files(scenes) if rel not in files]
    if unhashed:
        more = f" and {len(unhashed) - 1} more" if len(unhashed) > 1 else ""
        raise bad(f"'files' has no SHA-256 for {unhashed[0]}{more}")
    # A scene dropped from "scenes" would silently shrink the dataset: its hash, or its folder
    # on disk, still gives it away.
    listed = set(scenes)
    hashed = {rel.split("/")[1] for rel in files if re.fullmatch(r"scenes/[^/]+/scene\.json", rel)}
    folder = path.parent / "scenes"
    on_disk = {p.parent.name for p in folder.glob("*/scene.json") if p.parent.name[0] != "."}
    unlisted = sorted((hashed | on_disk) - listed)
    if unlisted:
        raise bad(f"scene {unlisted[0]} is in the dataset but not in 'scenes'")


def read_json(root: Path, rel: str):
    path = Path(root) / rel
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"cannot read {path} ({e}); {rebuild_hint(Path(root))}") from None


def read_jsonl(root: Path, rel: str) -> list[dict]:
    path = Path(root) / rel
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"cannot read {path} ({e}); {rebuild_hint(Path(root))}") from None

"""The dataset on disk: one folder, a manifest with SHA-256 hashes, scenes written atomically.

```
DIR/manifest.json            format and generator versions, seed, preset, file hashes
DIR/affordances.json         the affordance list and its counts per manipulation
DIR/graph.json               the OMG relations (loadable without the dataset)
DIR/scenes/<scene>/scene.json
DIR/episodes/{val,test}.jsonl
```
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

FORMAT_VERSION = 2  # 2: O(p) from 32x32 segmentation, E* with ties


class DatasetError(ValueError):
    """A dataset is missing, corrupt or from another version; the message says how to fix it."""


def rebuild_hint(root: Path, preset: str | None = None) -> str:
    return (
        f"rebuild it with: python -m affnav_sb3.collect --preset {preset or 'small'} "
        f"--out {root} --resume"
    )


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def dumps(obj) -> str:
    """Canonical JSON, so that the same content gives the same bytes and hash."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_scene(root: Path, name: str, record: dict) -> None:
    """Write ``scenes/<name>/scene.json`` via a temporary folder and a rename."""
    final = root / "scenes" / name
    tmp = root / "scenes" / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "scene.json").write_text(dumps(record))
    (tmp / "DONE").write_text(sha256_file(tmp / "scene.json"))
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)


def scene_complete(root: Path, name: str) -> bool:
    """Whether a scene folder was fully written and its file still matches its hash."""
    folder = root / "scenes" / name
    try:
        return (folder / "DONE").read_text() == sha256_file(folder / "scene.json")
    except OSError:
        return False


def write_manifest(root: Path, meta: dict) -> dict:
    files = sorted(
        p
        for p in root.rglob("*")
        if p.is_file()
        and p.name != "manifest.json"
        and p.name != "DONE"
        and not any(part.startswith(".") for part in p.parts)
        and "frames" not in p.parts
        and p.name != "planner_cache.json"
    )
    manifest = {
        **meta,
        "format_version": FORMAT_VERSION,
        "files": {str(p.relative_to(root)): sha256_file(p) for p in files},
    }
    write_atomic(root / "manifest.json", json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


def load_manifest(root: Path, verify: bool = True) -> dict:
    """Read and check a dataset's manifest.

    :raises DatasetError: naming the missing or mismatching file and the command that fixes it.
    """
    from affnav_sb3.world.floorplans import GENERATOR_VERSION

    root = Path(root)
    path = root / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"No dataset at {root} (manifest.json missing); {rebuild_hint(root)}")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path} is corrupt ({e}); {rebuild_hint(root)}") from None
    preset = manifest.get("preset")
    if manifest.get("format_version") != FORMAT_VERSION or (
        manifest.get("generator_version") != GENERATOR_VERSION
    ):
        raise DatasetError(
            f"{root} has format/generator version {manifest.get('format_version')}/"
            f"{manifest.get('generator_version')}, this affnav_sb3 needs {FORMAT_VERSION}/"
            f"{GENERATOR_VERSION}; {rebuild_hint(root, preset)}"
        )
    if verify:
        for rel, digest in manifest["files"].items():
            f = root / rel
            if not f.is_file():
                raise DatasetError(f"{f} is missing; {rebuild_hint(root, preset)}")
            if sha256_file(f) != digest:
                raise DatasetError(
                    f"{f} does not match its SHA-256 in manifest.json (corrupt or "
                    f"edited); {rebuild_hint(root, preset)}"
                )
    return manifest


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

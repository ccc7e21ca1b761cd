"""What the env, the trainers and the feature tables read from a dataset folder, verified once
per process: the manifest, the affordances, the graph's tool and target lists, every scene
record and the fixed val/test episodes, plus the dataset's frame order."""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

from affnav_sb3.dataset import store
from affnav_sb3.dataset.episodes import grid_for


class Dataset:
    """What the env reads from a dataset folder (verified once per process)."""

    _loaded: dict[Path, Dataset] = {}

    def __init__(self, root: Path):
        self.root = root
        self.manifest = store.load_manifest(root)
        self.affordances = [
            a["phrase"] for a in store.read_json(root, "affordances.json")["affordances"]
        ]
        graph = store.read_json(root, "graph.json")
        self.tools: list[str] = graph["tools"]
        self.targets: list[str] = graph["targets"]
        self.scenes = {
            n: store.read_json(root, f"scenes/{n}/scene.json") for n in self.manifest["scenes"]
        }
        self.episodes = {s: store.read_jsonl(root, f"episodes/{s}.jsonl") for s in ("val", "test")}

    @cached_property
    def frame_offsets(self) -> dict[str, int]:
        """Each scene's first row in the dataset's frame order: scenes in manifest order, the
        states of each in grid order. Offline feature tables use this order."""
        out, n = {}, 0
        for name in self.manifest["scenes"]:
            out[name] = n
            n += grid_for(self.scenes[name]["floorplan"]).n_states
        out[""] = n  # the end, so that n_frames is one lookup
        return out

    @property
    def n_frames(self) -> int:
        """Agent states over all scenes: the rows of a feature table."""
        return self.frame_offsets[""]

    @classmethod
    def load(cls, root) -> Dataset:
        root = Path(root).expanduser().resolve()
        if root not in cls._loaded:
            cls._loaded[root] = cls(root)
        return cls._loaded[root]

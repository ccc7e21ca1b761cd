"""Per-pixel interaction labels for the INTEXP interaction landscape, probed in the simulator.

The interaction landscape of Nagarajan & Grauman (2020, "Learning Affordance Landscapes for
Interaction Exploration in 3D Environments") predicts, for every pixel, which interactions would
succeed on the object there. Here every label is an outcome of the simulator's own interaction
functions (:mod:`affnav_sb3.world.interactions`), so reach, visibility, open state, accepted
types, free spots and the hand are all checked exactly as the agent would meet them.

For one frame ``(scene, agent state)``:

- the instance map (from the dataset's frame cache, pixel-identical to a live render) names the
  objects in view;
- each of them is probed with the 7 :data:`INTERACTIONS` from the agent's floor position
  ``(x, z)``. Outcomes do not depend on rotation or horizon: ``_reach`` asks for the object (or
  an ancestor) in O(p), which is visibility from the position at *every* rotation and horizon.
  So outcomes are cached per ``(position, object)`` and every frame taken at a position reuses
  them;
- the object's mask pixels get the channels whose interaction succeeded; pixels of floor and
  walls (instance ``-1``) are not labelled (``valid`` is False there) and are ignored by the
  loss. A visible object out of reach is a valid all-negative object.

Probing must not change the world. Every probe starts from the scene's initial
:meth:`~affnav_sb3.world.scene.Scene.snapshot` and is undone with
:meth:`~affnav_sb3.world.scene.Scene.restore` whenever it changed something (a success, or a
``give``): restoring a snapshot is a loop over Python-side poses and states, orders of magnitude
cheaper than rebuilding the scene. The snapshot does not hold objects' ``facing``, which
``find_spot`` may turn by a quarter on success, so facings are saved and restored too.

Hand conventions:

- **take** (``pickup``): the hand is empty.
- **put**: the hand holds (via :func:`~affnav_sb3.world.interactions.give`) one object of the
  smallest pickupable type the receptacle accepts (:func:`put_probe_type`), so the label means
  "this receptacle is reachable, open and has room for something it accepts". A closed Fridge is
  therefore not ``put``-able, as in AI2-THOR, until it is opened.
- **slice**: the hand holds a Knife, because :func:`~affnav_sb3.world.interactions.slice_object`
  (as AI2-THOR) needs a knife in hand.

Labels are of the dataset's initial scene states. Variants randomise open states but spawn
every toggleable object off, so ``toggle_off`` never succeeds there and that channel is all
negative (its AP is undefined) until scenes with switched-on objects are labelled.

Reading the frame cache: this data layer must not import :mod:`affnav_sb3.envs`, so
:func:`load_scene_frames` replicates only the cache's path naming
(``DIR/frames/<scene>_<size>.{rgb,inst}.npy`` with a ``.sha256`` sidecar, written by
``affnav_sb3.dataset.frames.CacheBackend``) and memory-maps the files after checking their hashes.
"""

from __future__ import annotations

import hashlib
import logging
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import pybullet as pb

from affnav_sb3.dataset import store
from affnav_sb3.dataset.episodes import grid_for
from affnav_sb3.world import interactions as act
from affnav_sb3.world.build import build_scene
from affnav_sb3.world.catalog import get_type, pickupable_type_names
from affnav_sb3.world.scene import HORIZONS, ROTATIONS, Scene

log = logging.getLogger(__name__)

#: Output channels of the landscape, in the order of the original INTEXP code.
INTERACTIONS: tuple[str, ...] = ("take", "put", "open", "close", "toggle_on", "toggle_off", "slice")
#: The interaction function of :data:`affnav_sb3.world.interactions.ACTIONS` behind each channel.
ACTION_OF: dict[str, str] = {
    "take": "pickup",
    "put": "put",
    "open": "open",
    "close": "close",
    "toggle_on": "toggle_on",
    "toggle_off": "toggle_off",
    "slice": "slice",
}
SLICE_TOOL = "Knife"
FRAME_SIZE = 64
_STATES_PER_POSITION = len(ROTATIONS) * len(HORIZONS)


@cache
def put_probe_type(receptacle_type: str) -> str | None:
    """The object put into the hand to probe ``put`` on a receptacle type: the pickupable type
    it accepts with the smallest footprint (ties by name), or ``None`` for a non-receptacle.

    :param receptacle_type: a catalogue type name.
    """
    kind = get_type(receptacle_type)
    if kind.receptacle is None:
        return None
    options = [t for t in pickupable_type_names() if kind.can_contain(t)]
    if not options:
        return None
    return min(options, key=lambda t: (get_type(t).size[0] * get_type(t).size[1], t))


def world_digest(scene: Scene, n_objects: int | None = None) -> str:
    """SHA-256 of everything probing could change: the hand and, for the first ``n_objects``
    objects (default: all), type, pose, facing, parent, state and the body's pose in pybullet.

    :param scene: the scene to hash.
    :param n_objects: hash only these first objects, e.g. those that existed before probing
        (spares that ``give`` adds are parked out of the world afterwards).
    """
    h = hashlib.sha256(repr(scene.held).encode())
    for o in scene.objects[:n_objects]:
        pos, orn = pb.getBasePositionAndOrientation(o.body, physicsClientId=scene.client)
        row = (
            o.id,
            o.type,
            tuple(round(v, 6) for v in o.position),
            o.facing,
            o.parent,
            o.state,
            tuple(round(v, 5) for v in pos),
            tuple(round(v, 5) for v in orn),
        )
        h.update(repr(row).encode())
    return h.hexdigest()


class InteractionProber:
    """Probes the 7 interactions of objects from agent positions, leaving the scene as it was.

    :param scene: a freshly built ``build_scene(floorplan, variant)`` (its current state is the one
        probed and restored after every probe).
    :param visible: optional O(p) of the scene's grid positions, as mined (``scene.json``'s
        ``visible``, parallel to ``positions``). Mining computed exactly
        ``scene.visible_objects(x, z, static=True)`` on the same initial world, so seeding the
        scene's static visibility cache with it saves 12 renders per position without changing
        any outcome (a test checks the equality).
    :param positions: the grid positions ``visible`` belongs to, ``(N, 2)`` as ``(x, z)``.
    """

    def __init__(
        self,
        scene: Scene,
        visible: Sequence[Sequence[int]] | None = None,
        positions: np.ndarray | None = None,
    ) -> None:
        self.scene = scene
        self._snapshot = scene.snapshot()
        self._facings = [o.facing for o in scene.objects]
        self._cache: dict[tuple[float, float], dict[int, int]] = {}
        self.probes = 0  # interaction calls made (cache misses x 7)
        if visible is not None:
            if positions is None or len(positions) != len(visible):
                raise ValueError("visible needs the positions it was computed at, one per row")
            # Scene offers no public setter for this cache; the key format is its own
            # ``(round(x, 3), round(z, 3))``.
            for (x, z), seen in zip(np.asarray(positions, dtype=float), visible):
                key = (round(float(x), 3), round(float(z), 3))
                scene._static_visible.setdefault(key, frozenset(int(i) for i in seen))

    # ---------------------------------------------------------------- state handling
    def _restore(self) -> None:
        scene = self.scene
        scene.restore(self._snapshot)
        for obj, facing in zip(scene.objects, self._facings):
            if obj.facing != facing:
                obj.facing = facing
                scene._sync_pose(obj)  # the same pose mirror interactions.find_spot uses

    def _give(self, type_name: str) -> None:
        oid = act.give(self.scene, type_name)
        if oid >= len(self._facings):  # a new spare body: remember its facing as well
            self._facings.append(self.scene.objects[oid].facing)

    # ---------------------------------------------------------------- probing
    def probe(self, obj_id: int, here: tuple[float, float]) -> int:
        """Run all 7 interactions on one object from ``here``; return a bitmask over
        :data:`INTERACTIONS` (bit ``c`` set = channel ``c`` succeeded). Not cached.

        :param obj_id: the object's id (its instance value).
        :param here: the agent's floor position ``(x, z)``.
        """
        scene = self.scene
        obj = scene.objects[obj_id]
        bits = 0
        for c, name in enumerate(INTERACTIONS):
            fn = act.ACTIONS[ACTION_OF[name]]
            dirty = False
            if name == "put":
                probe_type = put_probe_type(obj.type)
                if probe_type is None:
                    continue  # not a receptacle: put fails before anything else
                self._give(probe_type)
                dirty = True
            elif name == "slice":
                if obj.kind.slices_into is None:
                    continue  # cannot be sliced whatever the hand holds
                self._give(SLICE_TOOL)
                dirty = True
            self.probes += 1
            ok = bool(fn(scene, obj_id, here))
            if ok:
                bits |= 1 << c
            if ok or dirty:
                self._restore()
        return bits

    def outcomes(self, here: tuple[float, float], obj_ids: Iterable[int]) -> dict[int, int]:
        """Bitmasks of the given objects from one position, cached per ``(position, object)``.

        :param here: the agent's floor position ``(x, z)``.
        :param obj_ids: object ids in view.
        """
        key = (round(float(here[0]), 3), round(float(here[1]), 3))
        done = self._cache.setdefault(key, {})
        for i in obj_ids:
            i = int(i)
            if i not in done:
                done[i] = self.probe(i, (float(here[0]), float(here[1])))
        return {int(i): done[int(i)] for i in obj_ids}


def label_frame(instance: np.ndarray, outcomes: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Paint per-object outcome bitmasks onto an instance map.

    :param instance: ``(H, W)`` object ids, ``-1`` for floor and walls.
    :param outcomes: object id -> bitmask over :data:`INTERACTIONS` (from
        :meth:`InteractionProber.outcomes`); every id >= 0 in ``instance`` must be present.
    :return: ``(labels (7, H, W) uint8 in {0, 1}, valid (H, W) bool)``.
    """
    inst = np.asarray(instance).astype(np.int64)
    valid = inst >= 0
    top = int(inst.max()) + 1 if valid.any() else 1
    lut = np.zeros(top, dtype=np.int64)
    for i, b in outcomes.items():
        if 0 <= i < top:
            lut[i] = b
    bits = np.where(valid, lut[np.clip(inst, 0, top - 1)], 0)
    labels = ((bits[None] >> np.arange(len(INTERACTIONS))[:, None, None]) & 1).astype(np.uint8)
    return labels, valid


# -------------------------------------------------------------------------------- frame cache
def load_scene_frames(
    dataset: Path, scene: str, size: int = FRAME_SIZE, verify: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Memory-map one scene's cached frames: ``rgb (S, 3, H, W) uint8`` and
    ``instance (S, H, W) int16`` over all agent states of the scene.

    :param verify: check both files against the cache's SHA-256 sidecar first.
    :raises store.DatasetError: when the cache is missing or does not match its hashes.
    """
    p_rgb, p_inst, _, p_sha = store.frame_paths(dataset, scene, size)
    if not p_sha.is_file():
        raise store.DatasetError(
            f"frame cache {p_rgb} is missing; render it with: python -m affnav_sb3.collect "
            f"--out {dataset} --resume --frames {size} (or let the env build it lazily)"
        )
    if verify:
        want = p_sha.read_text().split()[:2]
        if want != [store.sha256_file(p) for p in (p_rgb, p_inst)]:
            raise store.DatasetError(
                f"frame cache {p_rgb} does not match {p_sha.name}; delete "
                f"{p_rgb.parent} and rerun (frames are rebuilt lazily)"
            )
    return np.load(p_rgb, mmap_mode="r"), np.load(p_inst, mmap_mode="r")


# -------------------------------------------------------------------------------- data sets
@dataclass
class LandscapeSet:
    """Frames with per-pixel interaction labels.

    ``frames (N, 3, H, W) uint8``, ``labels (N, 7, H, W) uint8`` in {0, 1}, ``valid (N, H, W)``
    bool (object pixels), and for each frame its ``scenes`` name and grid ``states`` id.
    """

    frames: np.ndarray
    labels: np.ndarray
    valid: np.ndarray
    scenes: list[str] = field(default_factory=list)
    states: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    probes: int = 0  # interaction calls made to build it

    def __len__(self) -> int:
        return len(self.frames)

    def stats(self) -> dict[str, object]:
        """Label statistics: per channel the positive share of object pixels, of all pixels
        and the share of frames with a positive pixel; the object-pixel share overall."""
        n_valid = int(self.valid.sum())
        pos = self.labels.sum(axis=(0, 2, 3), dtype=np.int64)
        any_frame = (self.labels.reshape(len(self), len(INTERACTIONS), -1).max(-1) > 0).mean(0)
        total = max(self.valid.size, 1)
        return {
            "frames": len(self),
            "object_pixel_share": n_valid / total,
            "positive_share_of_object_pixels": {
                k: float(p) / max(n_valid, 1) for k, p in zip(INTERACTIONS, pos)
            },
            "positive_share_of_all_pixels": {
                k: float(p) / total for k, p in zip(INTERACTIONS, pos)
            },
            "frames_with_positive": {
                k: float(v) for k, v in zip(INTERACTIONS, np.atleast_1d(any_frame))
            }
            if len(self)
            else {k: 0.0 for k in INTERACTIONS},
        }


def _split_quota(total: int, n: int) -> list[int]:
    base, extra = divmod(total, n)
    return [base + (1 if k < extra else 0) for k in range(n)]


def scene_records(dataset: Path, split: str) -> list[dict]:
    """The ``scene.json`` records of one split, in manifest order.

    :param dataset: dataset folder (its manifest is checked, file hashes included).
    :param split: ``"train"``, ``"val"`` or ``"test"``.
    """
    manifest = store.load_manifest(Path(dataset))
    recs = [store.read_json(dataset, f"scenes/{n}/scene.json") for n in manifest["scenes"]]
    return [r for r in recs if r["split"] == split]


def label_scene(
    dataset: Path,
    record: dict,
    n_frames: int,
    seed: int = 0,
    size: int = FRAME_SIZE,
    source: str = "cache",
) -> LandscapeSet:
    """Sample ``n_frames`` agent states of one scene (uniformly, without replacement, seeded by
    ``seed`` and the scene name) and label them.

    :param dataset: dataset folder (with the frame cache at ``size`` for ``source="cache"``).
    :param record: the scene's ``scene.json`` record.
    :param n_frames: frames to draw (capped at the scene's number of states).
    :param seed: sampling seed.
    :param size: image side.
    :param source: ``"cache"`` reads frames and instance maps from the frame cache; ``"live"``
        renders just the sampled states with the probing scene (the same pixels; cheaper when
        the scene's cache has not been rendered, e.g. in tests).
    """
    if source not in ("cache", "live"):
        raise ValueError(f"source must be 'cache' or 'live', got {source!r}")
    grid = grid_for(record["floorplan"])
    rng = np.random.default_rng([seed, zlib.crc32(record["scene"].encode())])
    states = np.sort(rng.choice(grid.n_states, size=min(n_frames, grid.n_states), replace=False))
    if source == "cache":
        rgb, inst = load_scene_frames(dataset, record["scene"], size)
        frames, insts = np.asarray(rgb[states]), np.asarray(inst[states])
    scene = build_scene(record["floorplan"], record["variant"])
    try:
        if source == "live":
            views = [scene.render(grid.agent_state(int(s)), size) for s in states]
            frames = np.stack([v.rgb.transpose(2, 0, 1) for v in views]).astype(np.uint8)
            insts = np.stack([v.instance for v in views]).astype(np.int16)
        prober = InteractionProber(scene, record.get("visible"), np.asarray(record["positions"]))
        labels = np.zeros((len(states), len(INTERACTIONS), size, size), dtype=np.uint8)
        valid = np.zeros((len(states), size, size), dtype=bool)
        for k, s in enumerate(states):
            pos = int(s) // _STATES_PER_POSITION
            here = tuple(float(v) for v in grid.positions[pos])
            ids = [int(i) for i in np.unique(insts[k]) if i >= 0]
            labels[k], valid[k] = label_frame(insts[k], prober.outcomes(here, ids))
    finally:
        scene.close()
    return LandscapeSet(
        np.ascontiguousarray(frames),
        labels,
        valid,
        [record["scene"]] * len(states),
        states,
        prober.probes,
    )


def sample_landscape(
    dataset: Path,
    split: str,
    n_frames: int,
    seed: int = 0,
    size: int = FRAME_SIZE,
    progress: bool = True,
    scenes: Sequence[str] | None = None,
    source: str = "cache",
) -> LandscapeSet:
    """Labelled frames of one split: ``n_frames`` spread evenly over its scenes.

    Deterministic given ``(dataset, split, n_frames, seed)``: each scene's draw is seeded by
    ``seed`` and its name, and outcomes do not depend on probing order.

    :param dataset: dataset folder (with its frame cache rendered at ``size``).
    :param split: ``"train"``, ``"val"`` or ``"test"``.
    :param n_frames: total frames (>= 1).
    :param seed: sampling seed.
    :param size: image side.
    :param progress: show a tqdm bar over scenes.
    :param scenes: only these scene names of the split (default: all).
    :param source: where frames come from, see :func:`label_scene`.
    """
    from tqdm.auto import tqdm

    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    recs = scene_records(Path(dataset), split)
    if scenes is not None:
        unknown = set(scenes) - {r["scene"] for r in recs}
        if unknown:
            raise ValueError(f"not {split} scenes of {dataset}: {', '.join(sorted(unknown))}")
        recs = [r for r in recs if r["scene"] in set(scenes)]
    if not recs:
        raise store.DatasetError(f"{dataset} has no {split} scenes")
    parts = []
    quota = _split_quota(n_frames, len(recs))
    for rec, q in zip(
        tqdm(recs, desc=f"landscape labels ({split})", unit="scene", disable=not progress), quota
    ):
        if q:
            parts.append(label_scene(Path(dataset), rec, q, seed, size, source))
    out = LandscapeSet(
        np.concatenate([p.frames for p in parts]),
        np.concatenate([p.labels for p in parts]),
        np.concatenate([p.valid for p in parts]),
        [s for p in parts for s in p.scenes],
        np.concatenate([p.states for p in parts]),
        sum(p.probes for p in parts),
    )
    log.info("%s: %d frames, %d interaction probes", split, len(out), out.probes)
    return out

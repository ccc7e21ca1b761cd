"""The prior object-relation graph of the OBJNAVIGATION baseline, from the training scenes.

OBJNAVIGATION (Yang et al. 2018, "Visual Semantic Navigation using Scene Priors"; reference code
``models/gcn.py`` of allenai/savn) runs a GCN over a knowledge graph of object types whose
edges are relations mined from Visual Genome, i.e. from which objects people see *together in
one image*. Visual Genome is not available here and describes other rooms than ours, so the
same kind of relation is mined from our own training scenes:

**Rule.** Types ``i`` and ``j`` (``i != j``) are linked when they are *co-visible* in at least
:data:`MIN_SHARE` (40 %) of the views in which the rarer of the two is visible, and in at least
:data:`MIN_VIEWS` (3) views overall::

    edge(i, j)  <=>  co(i, j) >= MIN_VIEWS  and  co(i, j) >= MIN_SHARE * min(n_i, n_j)

where ``n_i`` is the number of views of type ``i`` and ``co(i, j)`` the number of views of both.
A view is one agent state (position, rotation, horizon) of a *training* scene, read from the
frame cache's instance maps ``DATASET/frames/<scene>_<size>.inst.npy``, and a type is visible in
a view when one of its instances covers at least :data:`MIN_PIXELS` (4) pixels of the 64-pixel
frame: the rule by which the generic encoder's object-type labels are made
(``perception.train_manipulation.MIN_OBJECT_PIXELS``; repeated here because the data layer may
not import perception).

Why these choices:

- *one view*, not one place: Visual Genome's relations hold between objects in one image, and
  the encoder whose scores feed the graph sees one view too. (The scenes' ``visible`` lists,
  O(p) over all 12 orientations of a place within 1.5 m, would link objects that are never in
  sight together.)
- *share of the rarer type*: a bare count favours big, always-visible furniture (CounterTop is
  in view with almost everything), and a share of the commoner type would never link a small
  object to it. Normalising by the rarer one asks "when you see the toaster, how often is the
  counter in view too?", the usual overlap coefficient.
- *40 %*: our rooms are small, so most pairs of a room's types are in view together now and
  then (at 10 % the mean degree on the ``small`` preset is 24 of 85 types, and CounterTop is
  linked to nearly every kitchen object). Measured on ``small``'s 24 training scenes (64 px),
  the mean degree is 11.0 at 30 %, 6.9 at 40 % and 4.8 at 50 %, and 40 % is the largest share
  at which every type seen in training keeps an edge (at 50 %, 12 types are isolated): the
  sparsest graph that leaves no seen type out, as Visual Genome's relations are specific.
- *3 views*: a floor, so that one chance glimpse in a small scene makes no edge (Yang et al.
  likewise keep only relations that recur in Visual Genome).
- *training scenes only*: the prior is knowledge the agent brings, so the val and test scenes
  must not shape it.
- *binary*: SAVN's adjacency is a 0/1 matrix before its normalisation. The extractor adds the
  self-loops and normalises ``D^-1/2 (A + I) D^-1/2``; this module returns ``A`` with a zero
  diagonal.

The result depends only on the dataset's files and the arguments (no randomness, no order
effects), so it is deterministic. AI2-THOR's scene JSON has no "on/in receptacle" relation
here (objects carry only a type and a box), so co-visibility is the only relation used.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from affnav_sb3.dataset.store import DatasetError, frame_paths, read_json, sha256_file

__all__ = ["MIN_PIXELS", "MIN_SHARE", "MIN_VIEWS", "covisibility_counts", "object_prior"]

MIN_PIXELS = 4  # = perception.train_manipulation.MIN_OBJECT_PIXELS at 64 px
MIN_SHARE = 0.4
MIN_VIEWS = 3
_CHUNK = 512  # views per bincount: bounds the temporary index arrays to ~17 MB at 64 px


def _train_scenes(root: Path) -> list[str]:
    manifest = read_json(root, "manifest.json")
    scenes = manifest["scenes"]
    return [n for n in scenes if read_json(root, f"scenes/{n}/scene.json")["split"] == "train"]


def _instance_maps(root: Path, scene: str, size: int) -> np.ndarray:
    """The scene's instance maps ``(n_states, size, size)``, checked against the frame cache's
    SHA-256 sidecar (rgb, inst, det hashes in that order)."""
    _, path, _, sidecar = frame_paths(root, scene, size)
    if not path.is_file() or not sidecar.is_file():
        raise DatasetError(
            f"no frame cache for scene {scene} at {path}; render it first with python -m "
            f"affnav_sb3.collect --out {root} --resume --frames {size} (or any env run on it)"
        )
    hashes = sidecar.read_text().split()
    if len(hashes) != 3 or hashes[1] != sha256_file(path):
        raise DatasetError(
            f"frame cache {path} does not match {sidecar.name}; delete {root / 'frames'} and "
            "rerun (frames are rebuilt lazily)"
        )
    inst = np.load(path, mmap_mode="r")
    if inst.ndim != 3 or inst.shape[1:] != (size, size):
        raise DatasetError(f"{path} has shape {inst.shape}, expected (n_states, {size}, {size})")
    return inst


def covisibility_counts(
    dataset: str | Path,
    types: Sequence[str],
    scenes: Sequence[str] | None = None,
    size: int = 64,
    min_pixels: int = MIN_PIXELS,
) -> np.ndarray:
    """``(n, n)`` int64: ``[i, j]`` = views in which types ``i`` and ``j`` are both visible; the
    diagonal is the number of views of each type.

    :param dataset: dataset folder (with the frame cache of ``scenes`` at ``size``).
    :param types: object type names, in node order.
    :param scenes: scene names; by default every training scene of the manifest.
    :param size: frame size of the cache.
    :param min_pixels: pixels an instance needs to count as visible.
    """
    root = Path(dataset)
    types = [str(t) for t in types]
    if len(set(types)) != len(types):
        raise ValueError(f"object types contain duplicates: {types}")
    column = {t: k for k, t in enumerate(types)}
    n = len(types)
    counts = np.zeros((n, n), dtype=np.int64)
    for scene in _train_scenes(root) if scenes is None else list(scenes):
        record = read_json(root, f"scenes/{scene}/scene.json")
        n_ids = max((int(o["id"]) for o in record["objects"]), default=-1) + 1
        if n_ids == 0:
            continue
        # id -> type one-hot; types outside ``types`` map to no column.
        onehot = np.zeros((n_ids, n), dtype=np.int64)
        for o in record["objects"]:
            if o["type"] in column:
                onehot[int(o["id"]), column[o["type"]]] = 1
        inst = _instance_maps(root, scene, size)
        for start in range(0, len(inst), _CHUNK):
            block = np.asarray(inst[start : start + _CHUNK]).reshape(-1, size * size)
            views = np.repeat(np.arange(len(block)), size * size).reshape(block.shape)
            ok = (block >= 0) & (block < n_ids)  # -1 is background
            pix = np.bincount(views[ok] * n_ids + block[ok], minlength=len(block) * n_ids).reshape(
                len(block), n_ids
            )
            seen = ((pix >= min_pixels).astype(np.int64) @ onehot) > 0  # (views, n) per type
            s = seen.astype(np.int64)
            counts += s.T @ s
    return counts


def object_prior(
    dataset: str | Path,
    types: Sequence[str],
    scenes: Sequence[str] | None = None,
    size: int = 64,
    min_share: float = MIN_SHARE,
    min_views: int = MIN_VIEWS,
    min_pixels: int = MIN_PIXELS,
) -> np.ndarray:
    """The binary prior adjacency ``(n, n)`` float32 over ``types`` (see the module docstring):
    symmetric, zero diagonal, 1 where two types are co-visible often enough.

    :param dataset: dataset folder; its training scenes' frame cache must be rendered.
    :param types: object type names in node order, e.g. the generic encoder's outputs
        (its checkpoint's ``manipulations`` field).
    :param scenes: scene names to mine; by default every training scene.
    :param size: frame size of the cache (64).
    :param min_share: least co-visible share of the rarer type's views (0-1].
    :param min_views: least number of co-visible views.
    :param min_pixels: pixels an instance needs to count as visible.
    """
    if not 0.0 < float(min_share) <= 1.0:
        raise ValueError(f"min_share must be in (0, 1], got {min_share}")
    if int(min_views) < 1:
        raise ValueError(f"min_views must be >= 1, got {min_views}")
    co = covisibility_counts(dataset, types, scenes, size, min_pixels)
    seen = np.diag(co)
    rarer = np.minimum(seen[:, None], seen[None, :])
    adj = (co >= int(min_views)) & (co >= float(min_share) * rarer)
    np.fill_diagonal(adj, False)
    return adj.astype(np.float32)

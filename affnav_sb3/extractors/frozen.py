"""The frozen part of an extractor: networks whose outputs never change during training.

Three pieces:

- :class:`FrozenModule` holds a loaded network so that nothing in SB3 can change it;
- :func:`frozen_network` rebuilds a network from a *spec*: plain data (architecture, the
  checkpoint's path and SHA-256) that SB3 can pickle into ``model.zip``. The weights travel in
  the zip's ``state_dict``, so a saved model loads after its checkpoint file has moved;
- :class:`FrozenFeatures`, a mixin that lets an extractor read its frozen outputs from offline
  *feature tables* (one row per cached frame and frozen network, written by ``python -m
  affnav_sb3.features``) instead of computing them, as SAVN reads its pre-extracted ResNet
  features. A table is data keyed by :meth:`FrozenFeatures.network_key`, a hash of the
  network's weights, its output layout and the frame size, so a table of another network is
  refused, and extractors that use the same network share its table.

The route (why it is built this way): the AffNav env adds a ``frame_index`` entry to every
observation, the frame's row in the dataset's frame order. An extractor with an attached table
gathers those rows; without a table, or on any env without ``frame_index``, it computes the
same outputs from the RGB frame (memoised by :class:`FrozenOutputCache`). So the env stays
model-agnostic, the observation space is the same on both routes, and one saved model works on
both.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from torch import nn

from affnav_sb3.perception.manipulation import (
    CPU_WIDTH,
    ManipulationClassifier,
    checkpoint_sha256,
    load_checkpoint,
    load_classifier,
    random_classifier,
)

FRAME_KEY = "frame_index"


class FrozenModule(nn.Module):
    """Holds a module whose weights must never change inside a trainable model.

    - its parameters get ``requires_grad=False`` and it runs under ``no_grad``;
    - :meth:`train` always sets eval mode, so BatchNorm statistics stay as loaded even when SB3
      calls ``policy.set_training_mode(True)``;
    - :meth:`apply` does not descend into it, so SB3's ``ortho_init`` (which re-initialises
      through ``module.apply``) leaves the loaded weights alone. ``.to()`` and ``state_dict``
      work as usual, so the weights still travel in ``model.zip``.
    """

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module
        self.module.requires_grad_(False)
        self.module.eval()

    def train(self, mode: bool = True) -> FrozenModule:
        return super().train(False)

    def apply(self, fn: Callable[[nn.Module], None]) -> FrozenModule:
        return self

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        with th.no_grad():
            return self.module(*args, **kwargs)


class FrozenOutputCache:
    """An exact memo of a frozen image model's outputs, keyed by the image's bytes.

    On-policy training evaluates every observation at least twice: once while collecting the
    rollout and again in the update (and SB3's bootstrap value of the last observation is the
    first observation of the next rollout). The classifier is frozen and deterministic, so its
    outputs for a frame already seen are looked up instead of recomputed. The key is the whole
    frame, so a hit is exact, never an approximation. Outputs live in preallocated ring
    buffers of ``capacity`` rows (oldest entry overwritten first), so a lookup is one
    ``index_select`` per output. CPU tensors only: on an accelerator the host copy of every
    frame would cost more than it saves, so there the cache is bypassed.

    :param capacity: most frames kept; 0 disables the cache. Each costs its key (the frame's
        float32 bytes, 48 kB at 64x64) plus the outputs (about 11 kB for the CPU classifier).
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = max(0, int(capacity))
        self._slot_of: dict[bytes, int] = {}
        self._key_in: list[bytes | None] = [None] * self.capacity
        self._buffers: list[th.Tensor] = []
        self._next = 0
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._slot_of)

    def clear(self) -> None:
        """Forget every entry and reset the hit/miss counts (the buffers are kept)."""
        self._slot_of.clear()
        self._key_in = [None] * self.capacity
        self._next = 0
        self.hits = self.misses = 0

    @staticmethod
    def _keys(images: th.Tensor) -> list[bytes]:
        # The raw float bytes: exact for any input, and cheaper than quantising to uint8 first
        # (a copy per frame, no arithmetic), at 4x the key memory.
        return [row.tobytes() for row in images.flatten(1).numpy()]

    def _store(self, keys: list[bytes], outputs: Sequence[th.Tensor]) -> None:
        if not self._buffers:
            self._buffers = [o.new_empty((self.capacity, *o.shape[1:])) for o in outputs]
        slots = []
        for k in keys:
            slot = self._next
            self._next = (self._next + 1) % self.capacity
            old = self._key_in[slot]
            if old is not None and self._slot_of.get(old) == slot:
                del self._slot_of[old]
            self._key_in[slot] = k
            self._slot_of[k] = slot
            slots.append(slot)
        index = th.as_tensor(slots)
        for buf, o in zip(self._buffers, outputs, strict=True):
            buf.index_copy_(0, index, o.detach())

    def __call__(
        self, images: th.Tensor, compute: Callable[[th.Tensor], Sequence[th.Tensor]]
    ) -> list[th.Tensor]:
        """``compute(images)`` (outputs batched along dim 0), reusing cached rows.

        :param images: ``(B, C, H, W)`` frames.
        """
        if len(images) > self.capacity or images.device.type != "cpu":
            return list(compute(images))
        keys = self._keys(images.detach())
        slots = [self._slot_of.get(k, -1) for k in keys]
        missing = [i for i, slot in enumerate(slots) if slot < 0]
        self.hits += len(keys) - len(missing)
        self.misses += len(missing)
        if len(missing) == len(keys):
            outputs = list(compute(images))
            self._store(keys, outputs)
            return outputs
        if not missing:
            index = th.as_tensor(slots)
            return [buf.index_select(0, index) for buf in self._buffers]
        # Read the hits before storing the new rows: the ring may overwrite their slots.
        hit_pos = th.as_tensor([i for i, slot in enumerate(slots) if slot >= 0])
        hit_slots = th.as_tensor([slot for slot in slots if slot >= 0])
        miss_pos = th.as_tensor(missing)
        new = list(compute(images[miss_pos]))
        outputs = []
        for buf, fresh in zip(self._buffers, new, strict=True):
            out = buf.new_empty((len(keys), *buf.shape[1:]))
            out[hit_pos] = buf.index_select(0, hit_slots)
            out[miss_pos] = fresh
            outputs.append(out)
        self._store([keys[i] for i in missing], new)
        return outputs


def network_spec(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The plain-data spec of a checkpoint: its architecture, absolute path and SHA-256.

    :param path: a :func:`~affnav_sb3.perception.manipulation.save_classifier` checkpoint.
    """
    payload = load_checkpoint(path)
    return {
        "path": os.path.abspath(path),
        "sha256": checkpoint_sha256(path),
        "width": float(payload["width"]),
        "labels": list(payload.get("manipulations") or []) or None,
        "n_outputs": int(payload["n_manipulations"]),
        "task": payload.get("task", "manipulation"),
    }


def frozen_network(
    spec: str | os.PathLike[str] | Mapping[str, Any] | None,
    n_outputs: int,
    width: float = CPU_WIDTH,
    seed: int = 0,
) -> tuple[ManipulationClassifier, bool]:
    """Build a frozen network for an extractor.

    :param spec: None (an untrained, seeded network: random features, for toy envs and
        ablations), a checkpoint path (must exist), or a :func:`network_spec` dict (loads the
        checkpoint when it is still there with the same SHA-256; otherwise builds the
        architecture only, and the weights must come from a saved model's ``state_dict``).
    :param n_outputs: outputs of the untrained network (when ``spec`` is None).
    :return: ``(network in eval mode, weights_pending)``.
    """
    if spec is None:
        return random_classifier(n_outputs, width=width, seed=seed), False
    if not isinstance(spec, Mapping):
        if not os.path.isfile(spec):
            raise FileNotFoundError(
                f"frozen network checkpoint not found: {spec}; train it with python -m "
                "affnav_sb3.perception.train_manipulation (or train_encoder), or pass None"
            )
        return load_classifier(spec), False
    path = spec.get("path")
    if path and os.path.isfile(path) and checkpoint_sha256(path) == spec.get("sha256"):
        return load_classifier(path), False
    model = ManipulationClassifier(
        int(spec["n_outputs"]),
        width=float(spec["width"]),
        manipulations=spec.get("labels"),
        task=spec.get("task", "manipulation"),
    )
    return model.eval(), True


def _flat(t: th.Tensor) -> th.Tensor:
    return t.reshape(t.shape[0], -1)


def resnet_outputs(net: ManipulationClassifier, rgb: th.Tensor, stage: int) -> dict[str, th.Tensor]:
    """The outputs of a frozen multi-label ResNet that extractors read, one fixed set per
    network, so that every extractor using the same network shares one feature table:
    ``map`` (last stage), ``stage_map`` (stage ``stage``, for RoI pooling), ``a_hat``
    (penultimate features) and ``logits``."""
    maps, a_hat, logits = net.forward_maps(rgb)
    return {"map": maps[-1], "stage_map": maps[stage - 1], "a_hat": a_hat, "logits": logits}


class FrozenFeatures:
    """Mixin for an extractor whose frozen networks can be read from offline tables.

    The extractor implements :meth:`network_outputs` (network name, frames -> that network's
    named outputs) and calls :meth:`_init_frozen` once its frozen networks exist. Each network
    has its own table, keyed by :meth:`network_key` (its weights, its output layout, the frame
    shape), so extractors that share a network share its table. :meth:`frozen_outputs` returns
    ``{network: {output: tensor}}`` from the tables (``frame_index`` in the observation and a
    table attached) or from the frame.
    """

    frozen_networks: dict[str, FrozenModule]
    frozen_layouts: dict[str, dict[str, tuple[int, ...]]]
    #: Whether the extractor reads the frame only through its frozen networks: then, once every
    #: network reads a table, the frame is unread (:meth:`unread_keys`).
    frame_only_through_frozen: bool = False

    def _init_frozen(
        self, networks: dict[str, FrozenModule], image_shape: Sequence[int], cache_size: int
    ) -> None:
        self.frozen_networks = networks
        self._caches = {name: FrozenOutputCache(cache_size) for name in networks}
        self._image_shape = tuple(int(s) for s in image_shape)
        self._tables: dict[str, Any] = {}
        self._keys: dict[str, str] = {}
        with th.no_grad():
            x = th.zeros(1, *self._image_shape)
            self.frozen_layouts = {
                name: {k: tuple(v.shape[1:]) for k, v in self.network_outputs(name, x).items()}
                for name in networks
            }
        self._weights_pending = False

    def network_outputs(self, name: str, rgb: th.Tensor) -> dict[str, th.Tensor]:
        """Named outputs ``{output: (B, ...)}`` of frozen network ``name`` on frames in [0, 1]."""
        raise NotImplementedError

    def network_config(self, name: str) -> Any:
        """Settings other than weights that change a network's outputs (hashed into its key)."""
        return None

    def network_dim(self, name: str) -> int:
        """Width of one table row of network ``name``: its outputs flattened and concatenated."""
        return int(sum(int(np.prod(s)) for s in self.frozen_layouts[name].values()))

    def network_key(self, name: str) -> str:
        """SHA-256 of network ``name``'s weights, output layout, settings and the frame shape."""
        if name not in self._keys:
            h = hashlib.sha256()
            layout = sorted(self.frozen_layouts[name].items())
            h.update(repr((name, self._image_shape, layout, self.network_config(name))).encode())
            for k, v in sorted(self.frozen_networks[name].state_dict().items()):
                h.update(k.encode())
                h.update(v.detach().cpu().contiguous().numpy().tobytes())
            self._keys[name] = h.hexdigest()
        return self._keys[name]

    def attach_feature_table(self, name: str, table: Any, key: str | None = None) -> None:
        """Read network ``name``'s outputs from ``table`` (``(n_frames, network_dim)`` rows,
        e.g. a :class:`~affnav_sb3.features.FeatureTable`) for observations with
        ``frame_index``; None detaches it.

        :param key: the table's :meth:`network_key`; a different one is refused.
        """
        if table is not None:
            if key != self.network_key(name):
                raise ValueError(
                    f"feature table of {name!r} was computed by other frozen networks (key "
                    f"{str(key)[:12]}, this extractor's {self.network_key(name)[:12]}); rebuild "
                    "it with python -m affnav_sb3.features"
                )
            if table.ndim != 2 or table.shape[1] != self.network_dim(name):
                raise ValueError(
                    f"feature table of {name!r} has shape {table.shape}, expected "
                    f"(n, {self.network_dim(name)})"
                )
            self._tables[name] = table
        else:
            self._tables.pop(name, None)

    def unread_keys(self) -> tuple[str, ...]:
        """Observation keys that ``forward`` does not read as things stand: the frame, when it is
        read only through frozen networks and every one of them reads a table. A policy may
        leave these keys out before ``preprocess_obs`` (:class:`affnav_sb3.policies.AffNavPolicy`
        does), which spares the uint8-to-float conversion of every frame."""
        if not self.frame_only_through_frozen or set(self.frozen_layouts) - set(self._tables):
            return ()
        return (getattr(self, "rgb_key", "rgb"),)

    def _weights_loaded(self, module: nn.Module, incompatible: Any) -> None:
        self._weights_pending = False
        self._keys.clear()

    def frozen_outputs(
        self, obs: Mapping[str, th.Tensor], rgb_key: str
    ) -> dict[str, dict[str, th.Tensor]]:
        """Every frozen network's named outputs for a batch, from its table or the frame."""
        if self._weights_pending:
            raise RuntimeError(
                "the frozen networks have no weights: their checkpoint is gone and no saved "
                "model was loaded; load the model.zip, or pass existing checkpoint paths"
            )
        out = {}
        index = None
        for name, layout in self.frozen_layouts.items():
            table = self._tables.get(name)
            if table is not None and FRAME_KEY in obs:
                if index is None:
                    index = obs[FRAME_KEY].reshape(-1).to(th.int64).cpu().numpy()
                rows = th.from_numpy(np.asarray(table[index], dtype=np.float32))
                rows = rows.to(obs[FRAME_KEY].device)  # the frame may be left out
                parts, start = {}, 0
                for key, shape in layout.items():
                    n = int(np.prod(shape))
                    parts[key] = rows[:, start : start + n].reshape(-1, *shape)
                    start += n
                out[name] = parts
            else:
                # Frozen networks run in float32 even under a bf16 autocast: their outputs are
                # the same as the tables' rows, and the memo stores float32.
                with th.autocast(obs[rgb_key].device.type, enabled=False):
                    values = self._caches[name](
                        obs[rgb_key],
                        lambda x, n=name: [
                            v.contiguous().float() for v in self.network_outputs(n, x).values()
                        ],
                    )
                out[name] = dict(zip(layout, values, strict=True))
        return out

    @th.no_grad()
    def network_rows(self, name: str, rgb: th.Tensor) -> th.Tensor:
        """Table rows ``(B, network_dim)`` of network ``name`` (what a table stores)."""
        return th.cat([_flat(v) for v in self.network_outputs(name, rgb).values()], dim=1)

    def clear_frozen_caches(self) -> None:
        for cache in self._caches.values():
            cache.clear()

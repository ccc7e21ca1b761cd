"""The frozen part of an extractor: networks whose outputs never change during training.

Three pieces:

- :class:`FrozenModule` holds a loaded network so that nothing in SB3 can change it;
- :func:`frozen_network` rebuilds a network from a *spec*: plain data (architecture, the
  checkpoint's path and SHA-256) that SB3 can pickle into ``model.zip``. The weights travel in
  the zip's ``state_dict``, so a saved model loads after its checkpoint file has moved;
- :class:`FrozenFeatures`, a mixin that lets an extractor read its frozen outputs from an
  offline *feature table* (one row per cached frame, written by ``python -m
  affnav_sb3.features``) instead of computing them, as SAVN reads its pre-extracted ResNet
  features. The table is data keyed by :attr:`FrozenFeatures.frozen_key`, a hash of the frozen
  weights, the output layout and the frame size, so a table of another network is refused.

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


class FrozenFeatures:
    """Mixin for an extractor whose frozen networks can be read from an offline table.

    The class implements :meth:`compute_frozen` (frame -> named frozen outputs) and calls
    :meth:`_init_frozen` once its frozen networks exist. :meth:`frozen_outputs` then returns
    the same dict from the table (``frame_index`` in the observation and a table attached) or
    from the frame.
    """

    frozen_networks: dict[str, FrozenModule]
    frozen_layout: dict[str, tuple[int, ...]]

    def _init_frozen(
        self, networks: dict[str, FrozenModule], image_shape: Sequence[int], cache_size: int
    ) -> None:
        self.frozen_networks = networks
        self.frozen_cache = FrozenOutputCache(cache_size)
        self._image_shape = tuple(int(s) for s in image_shape)
        self._table: np.ndarray | None = None
        self._frozen_key: str | None = None
        with th.no_grad():
            sample = self.compute_frozen(th.zeros(1, *self._image_shape))
        self.frozen_layout = {k: tuple(v.shape[1:]) for k, v in sample.items()}
        self._weights_pending = False

    def compute_frozen(self, rgb: th.Tensor) -> dict[str, th.Tensor]:
        """Named frozen outputs ``{name: (B, ...)}`` of ``(B, 3, H, W)`` frames in [0, 1]."""
        raise NotImplementedError

    @property
    def frozen_dim(self) -> int:
        """Width of one table row: every frozen output, flattened and concatenated."""
        return int(sum(int(np.prod(s)) for s in self.frozen_layout.values()))

    @property
    def frozen_key(self) -> str:
        """SHA-256 of the frozen weights, the output layout and the frame shape."""
        if self._frozen_key is None:
            h = hashlib.sha256()
            h.update(repr((self._image_shape, sorted(self.frozen_layout.items()))).encode())
            h.update(repr(self.frozen_config()).encode())
            for name in sorted(self.frozen_networks):
                for k, v in sorted(self.frozen_networks[name].state_dict().items()):
                    h.update(f"{name}.{k}".encode())
                    h.update(v.detach().cpu().contiguous().numpy().tobytes())
            self._frozen_key = h.hexdigest()
        return self._frozen_key

    def frozen_config(self) -> dict[str, Any]:
        """Settings other than weights that change the frozen outputs (hashed into the key)."""
        return {}

    def attach_feature_table(self, table: np.ndarray | None, key: str | None = None) -> None:
        """Read frozen outputs from ``table`` (``(n_frames, frozen_dim)`` float32, e.g. a
        memmap) for observations with ``frame_index``; None detaches it.

        :param key: the table's :attr:`frozen_key`; a different one is refused.
        """
        if table is not None:
            if key != self.frozen_key:
                raise ValueError(
                    f"feature table was computed by other frozen networks (key {str(key)[:12]}, "
                    f"this extractor's {self.frozen_key[:12]}); rebuild it with python -m "
                    "affnav_sb3.features"
                )
            if table.ndim != 2 or table.shape[1] != self.frozen_dim:
                raise ValueError(
                    f"feature table has shape {table.shape}, expected (n, {self.frozen_dim})"
                )
        self._table = table

    @property
    def feature_table(self) -> np.ndarray | None:
        return self._table

    def _weights_loaded(self, module: nn.Module, incompatible: Any) -> None:
        self._weights_pending = False
        self._frozen_key = None

    def frozen_outputs(self, obs: Mapping[str, th.Tensor], rgb_key: str) -> dict[str, th.Tensor]:
        """The named frozen outputs of a batch of observations, from the table or the frame."""
        if self._weights_pending:
            raise RuntimeError(
                "the frozen networks have no weights: their checkpoint is gone and no saved "
                "model was loaded; load the model.zip, or pass existing checkpoint paths"
            )
        if self._table is not None and FRAME_KEY in obs:
            index = obs[FRAME_KEY].reshape(-1).to(th.int64).cpu().numpy()
            rows = th.from_numpy(np.asarray(self._table[index], dtype=np.float32))
            rows = rows.to(obs[rgb_key].device)
            out, start = {}, 0
            for name, shape in self.frozen_layout.items():
                n = int(np.prod(shape))
                out[name] = rows[:, start : start + n].reshape(-1, *shape)
                start += n
            return out
        names = list(self.frozen_layout)
        values = self.frozen_cache(
            obs[rgb_key], lambda x: [v.contiguous() for v in self.compute_frozen(x).values()]
        )
        return dict(zip(names, values, strict=True))

    @th.no_grad()
    def frozen_rows(self, rgb: th.Tensor) -> th.Tensor:
        """Table rows ``(B, frozen_dim)`` of frames (what the table builder stores)."""
        return th.cat([_flat(v) for v in self.compute_frozen(rgb).values()], dim=1)

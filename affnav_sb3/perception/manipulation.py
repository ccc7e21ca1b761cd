"""The manipulation classifier F_Mani (paper §3.1 (2), "Manipulation node").

A ResNet-18 maps an RGB frame to N_d logits, one per manipulation (Heat, Cool, Wash, Put, Store).
It is multi-label: a view can afford several manipulations at once (a counter by a sink affords
Put and Wash), so each logit gets its own sigmoid and the loss is binary cross-entropy. Its
penultimate features ``A_hat`` and probabilities ``P = sigmoid(logits)`` initialise the
manipulation nodes of the graph: node ``i`` gets ``A_hat * P_i``.

Training frames come from the dataset's navigation views, labelled with the manipulations whose
target places are near (that labelling lives with the dataset code). This module only holds the
model, its checkpoint format and a generic trainer :func:`train_classifier`.

The same multi-label ResNet, with ``task="object_types"``, is the *generic frozen visual encoder*
of every method's RGB branch: the stand-in for the paper's ImageNet ResNet-18, trained to say
which object types are in view and nothing about affordances
(:mod:`affnav_sb3.perception.train_encoder`). Its outputs are then object types, although the
attribute keeps the name ``n_manipulations``.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from affnav_sb3.atomic import atomic_path
from affnav_sb3.perception.resnet import ResNet18
from affnav_sb3.progress_log import ProgressLog

CHECKPOINT_FORMAT = "affnav_sb3.manipulation_classifier"
CHECKPOINT_VERSION = 1
#: What a checkpoint's outputs mean: manipulations (F_Mani) or object types (the generic encoder).
TASKS = ("manipulation", "object_types")

#: Width used on CPU machines (16/32/64/128 channels); the paper's network is width 1.0.
CPU_WIDTH = 0.25

ArrayLike = np.ndarray | th.Tensor


class ManipulationClassifier(nn.Module):
    """ResNet-18 + one linear layer, multi-label over ``n_manipulations``.

    Input: ``(B, 3, H, W)`` float in [0, 1] (what SB3 hands an extractor after dividing images by
    255), or uint8 in [0, 255], which is converted. Per-channel normalisation is part of the
    model (buffers ``mean``/``std``, set from the training frames), so callers never repeat it.

    :param n_manipulations: N_d, the number of outputs.
    :param width: ResNet channel multiplier (1.0 = standard ResNet-18, 0.25 = CPU size).
    :param manipulations: optional names of the outputs, kept in the checkpoint.
    :param zero_init_residual: see :class:`~affnav_sb3.perception.resnet.ResNet18`.
    :param task: one of :data:`TASKS`, what the outputs mean.
    """

    def __init__(
        self,
        n_manipulations: int,
        width: float = CPU_WIDTH,
        manipulations: Sequence[str] | None = None,
        zero_init_residual: bool = True,
        task: str = "manipulation",
    ) -> None:
        super().__init__()
        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
        self.task = task
        if n_manipulations < 1:
            raise ValueError(f"n_manipulations must be >= 1, got {n_manipulations}")
        if manipulations is not None and len(manipulations) != n_manipulations:
            raise ValueError(
                f"{len(manipulations)} manipulation names for {n_manipulations} outputs"
            )
        self.n_manipulations = int(n_manipulations)
        self.width = float(width)
        self.manipulations = list(manipulations) if manipulations is not None else None
        self.backbone = ResNet18(width=width, zero_init_residual=zero_init_residual)
        self.fc = nn.Linear(self.backbone.out_features, n_manipulations)
        self.register_buffer("mean", th.full((3,), 0.5))
        self.register_buffer("std", th.full((3,), 0.25))
        self.channels_last = False

    @property
    def feature_dim(self) -> int:
        """Width of ``A_hat``, the input of the last classification layer."""
        return self.backbone.out_features

    def map_channels(self, stage: int) -> int:
        """Channels of the feature map of ``stage`` (1-4) returned by :meth:`forward_maps`."""
        return self.backbone.channels[stage - 1]

    def _normalise(self, x: th.Tensor) -> th.Tensor:
        if x.dtype == th.uint8:
            x = x.float() / 255.0
        # Normalise in the input's (contiguous) layout, then switch: broadcasting over a
        # channels-last tensor is several times slower.
        x = (x - self.mean[:, None, None]) / self.std[:, None, None]
        return x.contiguous(memory_format=th.channels_last) if self.channels_last else x

    def for_inference(self) -> ManipulationClassifier:
        """Make this (frozen) model fast on CPU, in place: BatchNorm folded into the convs and
        channels-last convolutions. Same function, about 2x faster for small batches; it can
        no longer be trained or loaded from a checkpoint's unfolded ``state_dict``."""
        self.eval()
        self.backbone.fold_batchnorm()
        self.to(memory_format=th.channels_last)  # type: ignore[call-overload]
        self.channels_last = True
        return self

    def forward(self, x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:return: ``(features A_hat (B, feature_dim), logits (B, n_manipulations))``."""
        features = self.backbone(self._normalise(x))
        return features, self.fc(features)

    def forward_maps(self, x: th.Tensor) -> tuple[list[th.Tensor], th.Tensor, th.Tensor]:
        """One pass that also returns the four stage feature maps (strides 4, 8, 16, 32), for
        RoI pooling and spatial features.

        :return: ``(maps, A_hat (B, feature_dim), logits (B, n_manipulations))``.
        """
        maps = self.backbone.forward_maps(self._normalise(x))
        features = self.backbone.pool(maps[-1]).flatten(1)
        return maps, features, self.fc(features)

    def predict_proba(self, x: th.Tensor) -> th.Tensor:
        return th.sigmoid(self.forward(x)[1])


def random_classifier(
    n_manipulations: int, width: float = CPU_WIDTH, seed: int = 0
) -> ManipulationClassifier:
    """An untrained classifier that is still a usable fixed random-feature encoder.

    Seeded apart from the global torch RNG, so it is the same network every time and building it
    does not shift anyone else's random stream. Its BatchNorm statistics are set from seeded
    noise images (a data-free calibration), so activations stay of order one through the depth
    instead of growing with every residual block.
    """
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        model = ManipulationClassifier(n_manipulations, width=width, zero_init_residual=False)
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.momentum = None  # cumulative average over the calibration batches
        model.train()
        with th.no_grad():
            for _ in range(4):
                model(th.rand(32, 3, 64, 64))
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.momentum = 0.1
    return model.eval()


# --------------------------------------------------------------------------------- checkpoints
def save_classifier(
    model: ManipulationClassifier,
    path: str | os.PathLike[str],
    metrics: dict[str, Any] | None = None,
) -> Path:
    """Save architecture, weights and (optionally) metrics; written atomically."""
    if model.channels_last:
        raise ValueError("save the classifier before for_inference(): its BatchNorm is folded")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "n_manipulations": model.n_manipulations,
        "width": model.width,
        "manipulations": model.manipulations,
        "task": model.task,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "metrics": _plain(metrics or {}),
    }
    return save_atomic(payload, path)


#: Metrics that time a training. Its JSON report keeps them; its checkpoint leaves them out, so
#: that a network trained again with the same seed, data and thread count has the same bytes,
#: and so the same SHA-256 (which run configs, feature tables and detector rows are keyed by).
CLOCK_KEYS = frozenset({"seconds", "label_seconds", "wall_seconds"})


def canonical(value: Any) -> Any:
    """``value`` without the :data:`CLOCK_KEYS` entries of its nested dicts, and with its strings
    interned: pickle refers back to a string object it has written, so two payloads with equal
    values but differently shared strings (one resumed from a checkpoint) had other bytes."""
    if isinstance(value, dict):
        return {canonical(k): canonical(v) for k, v in value.items() if k not in CLOCK_KEYS}
    if type(value) in (list, tuple):
        return type(value)(canonical(v) for v in value)
    if isinstance(value, str):
        return sys.intern(value)
    return value


def save_atomic(payload: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """``torch.save`` through a temporary file in the same folder, so ``path`` is whole or
    absent (a killed training never leaves half a checkpoint); the bytes depend only on the
    payload's values (:func:`canonical`).

    :param payload: plain data and tensors (loadable with ``weights_only=True``).
    """
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        # Through a file object, torch names the zip's folder "archive"; given a path it uses
        # the (random) temporary file's name, and no two saves had the same bytes.
        th.save(canonical(payload), f)
    # Its SHA-256 record (sha256sum format), which reusers check (affnav_sb3.resolve): a file
    # corrupted later fails the check instead of loading as other weights.
    with atomic_path(path.with_name(path.name + ".sha256")) as tmp:
        tmp.write_text(f"{checkpoint_sha256(path)}  {path.name}\n")
    return path


def checkpoint_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a checkpoint file: what run configs and feature tables record."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_checkpoint(path: str | os.PathLike[str], fmt: str, version: int, what: str) -> dict:
    """A checkpoint dict of one format, with weights-only unpickling (a checkpoint cannot run
    code); what every network's loader here uses.

    :param fmt: the expected ``format`` entry; ``version``: the newest this code reads.
    :param what: the network's name for the error, e.g. ``"tool-detector"``.
    :raises ValueError: another file type or a newer version.
    """
    payload = th.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != fmt:
        raise ValueError(f"{path} is not a{'n' * (what[0] in 'aeiou')} {what} checkpoint")
    if int(payload.get("version", 0)) > version:
        raise ValueError(f"{path}: checkpoint version {payload['version']} is newer than this code")
    return payload


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a manipulation-classifier (or generic encoder) checkpoint dict."""
    return read_checkpoint(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "manipulation-classifier")


def load_classifier(path: str | os.PathLike[str]) -> ManipulationClassifier:
    """Rebuild a :class:`ManipulationClassifier` from :func:`save_classifier` output, in eval
    mode."""
    payload = load_checkpoint(path)
    model = ManipulationClassifier(
        int(payload["n_manipulations"]),
        width=float(payload["width"]),
        manipulations=payload.get("manipulations"),
        task=payload.get("task", "manipulation"),
    )
    model.load_state_dict(payload["state_dict"])
    return model.eval()


def _plain(obj: Any) -> Any:
    """Metrics as builtins only, so ``weights_only`` loading accepts them."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.generic, th.Tensor)):
        return obj.item() if obj.ndim == 0 else _plain(obj.tolist())
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    return obj


# ------------------------------------------------------------------------------------ metrics
def average_precision(scores: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Per-class average precision (area under the precision-recall step curve, as
    scikit-learn's ``average_precision_score``; ties are broken by order).

    :param scores: ``(N, C)`` scores, higher = more positive.
    :param labels: ``(N, C)`` binary labels.
    :return: ``(C,)``; NaN for a class with no positive example.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels) > 0.5
    ap = np.full(scores.shape[1], np.nan)
    for c in range(scores.shape[1]):
        n_pos = int(labels[:, c].sum())
        if n_pos == 0:
            continue
        order = np.argsort(-scores[:, c], kind="stable")
        hits = labels[order, c]
        precision_at_k = np.cumsum(hits) / np.arange(1, len(hits) + 1)
        ap[c] = float(precision_at_k[hits].sum() / n_pos)
    return ap


def mean_average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Mean of :func:`average_precision` over the classes that have a positive example."""
    ap = average_precision(scores, labels)
    return float(np.nanmean(ap)) if np.any(~np.isnan(ap)) else float("nan")


# ----------------------------------------------------------------------------------- training
def _as_tensor(x: ArrayLike, dtype: th.dtype) -> th.Tensor:
    t = th.as_tensor(x)
    return t if t.dtype == dtype else t.to(dtype)


@th.no_grad()
def predict_scores(
    model: ManipulationClassifier, frames: ArrayLike, batch_size: int = 256, device: str = "cpu"
) -> np.ndarray:
    """Sigmoid probabilities ``(N, N_d)`` for uint8 frames ``(N, 3, H, W)``."""
    was_training = model.training
    model.eval()
    frames_t = _as_tensor(frames, th.uint8)
    out = [
        model.predict_proba(frames_t[i : i + batch_size].to(device)).cpu()
        for i in range(0, len(frames_t), batch_size)
    ]
    model.train(was_training)
    return th.cat(out).numpy() if out else np.zeros((0, model.n_manipulations), np.float32)


def train_classifier(
    frames: ArrayLike,
    labels: ArrayLike,
    val_frames: ArrayLike,
    val_labels: ArrayLike,
    epochs: int = 10,
    batch_size: int = 64,
    lr: float = 1e-3,
    weight_decay: float = 1e-4,
    width: float = CPU_WIDTH,
    manipulations: Sequence[str] | None = None,
    task: str = "manipulation",
    pos_weight: Sequence[float] | None = None,
    augment: bool = True,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = True,
) -> tuple[ManipulationClassifier, dict[str, Any]]:
    """Train a :class:`ManipulationClassifier` from scratch; keep the epoch with the best val mAP.

    :param frames: ``(N, 3, H, W)`` uint8 training frames.
    :param labels: ``(N, N_d)`` multi-hot float labels (a frame may have none or several).
    :param val_frames: ``(M, 3, H, W)`` uint8 validation frames.
    :param val_labels: ``(M, N_d)`` multi-hot validation labels.
    :param epochs: passes over the training frames.
    :param lr: AdamW peak learning rate, decayed with a cosine schedule to 0.
    :param pos_weight: optional per-class weight of positives in the BCE loss, for rare
        manipulations. Off by default, because the probabilities re-weight the graph's
        manipulation nodes and should stay calibrated.
    :param augment: random horizontal flips (a mirrored view affords the same manipulations).
    :param progress: show a tqdm bar.
    :return: ``(model in eval mode, metrics)`` where metrics has ``val_map`` (best),
        ``val_ap`` (per class, NaN where val has no positive), ``best_epoch``, ``history``
        (per-epoch ``train_loss``, ``val_loss``, ``val_map``), sizes and ``seconds``.
    """
    from tqdm.auto import tqdm

    x = _as_tensor(frames, th.uint8)
    y = _as_tensor(labels, th.float32)
    vx = _as_tensor(val_frames, th.uint8)
    vy = _as_tensor(val_labels, th.float32)
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"frames must be (N, 3, H, W) uint8, got {tuple(x.shape)}")
    if y.ndim != 2 or y.shape[0] != x.shape[0]:
        raise ValueError(f"labels must be (N={x.shape[0]}, N_d), got {tuple(y.shape)}")
    if vx.shape[1:] != x.shape[1:] or vy.shape[1:] != y.shape[1:] or len(vx) != len(vy):
        raise ValueError(
            f"val shapes {tuple(vx.shape)}, {tuple(vy.shape)} do not match train "
            f"{tuple(x.shape)}, {tuple(y.shape)}"
        )
    if len(x) == 0:
        raise ValueError("no training frames")
    n_d = int(y.shape[1])

    gen = th.Generator().manual_seed(seed)
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        model = ManipulationClassifier(n_d, width=width, manipulations=manipulations, task=task)
    # Normalisation statistics from the training frames (sub-sampled: a mean needs few).
    sample = x[th.randperm(len(x), generator=gen)[:2048]].float() / 255.0
    model.mean.copy_(sample.mean(dim=(0, 2, 3)))
    model.std.copy_(sample.std(dim=(0, 2, 3)).clamp(min=1e-3))
    model.to(device)

    opt = th.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    steps_per_epoch = math.ceil(len(x) / batch_size)
    total_steps = max(1, epochs * steps_per_epoch)
    sched = th.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1.0 + math.cos(math.pi * min(s, total_steps) / total_steps))
    )
    pw = th.as_tensor(pos_weight, dtype=th.float32, device=device) if pos_weight else None

    history: list[dict[str, float]] = []
    best_map, best_epoch, best_state = -math.inf, -1, None
    best_ap = np.full(n_d, np.nan)
    start = time.perf_counter()
    what = "manipulation classifier" if task == "manipulation" else "generic encoder"
    bar = tqdm(total=total_steps, desc=what, disable=not progress)
    # Without a terminal the bar is unseen: one line per epoch with the time left instead.
    stages = ProgressLog(what, epochs, logging.getLogger(__name__))
    for epoch in range(epochs):
        model.train()
        order = th.randperm(len(x), generator=gen)
        loss_sum, seen = 0.0, 0
        for i in range(0, len(x), batch_size):
            idx = order[i : i + batch_size]
            xb = x[idx].to(device)
            yb = y[idx].to(device)
            if augment:
                flip = th.rand(len(idx), generator=gen) < 0.5
                xb = th.where(flip.to(device)[:, None, None, None], xb.flip(-1), xb)
            _, logits = model(xb)
            loss = F.binary_cross_entropy_with_logits(logits, yb, pos_weight=pw)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            loss_sum += loss.item() * len(idx)
            seen += len(idx)
            bar.update(1)
            bar.set_postfix(
                epoch=epoch + 1, loss=f"{loss_sum / seen:.4f}", best_map=f"{best_map:.3f}"
            )

        scores = predict_scores(model, vx, device=device) if len(vx) else np.zeros((0, n_d))
        ap = average_precision(scores, vy.numpy())
        val_map = float(np.nanmean(ap)) if np.any(~np.isnan(ap)) else float("nan")
        val_loss = (
            float(F.binary_cross_entropy(th.as_tensor(scores).clamp(1e-7, 1 - 1e-7), vy))
            if len(vx)
            else float("nan")
        )
        history.append({"train_loss": loss_sum / seen, "val_loss": val_loss, "val_map": val_map})
        # With no usable validation (NaN mAP) the last epoch is kept.
        score = val_map if not math.isnan(val_map) else -math.inf
        if score >= best_map or best_state is None:
            best_map, best_epoch, best_ap = score, epoch, ap
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bar.set_postfix(epoch=epoch + 1, loss=f"{loss_sum / seen:.4f}", best_map=f"{best_map:.3f}")
        stages.step(f"train loss {loss_sum / seen:.4f}, val mAP {val_map:.3f}")
    bar.close()

    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    metrics: dict[str, Any] = {
        "val_map": best_map if best_map != -math.inf else float("nan"),
        "val_ap": [float(a) for a in best_ap],
        "best_epoch": best_epoch,
        "history": history,
        "n_train": len(x),
        "n_val": len(vx),
        "epochs": epochs,
        "width": width,
        "seconds": time.perf_counter() - start,
    }
    return model, metrics

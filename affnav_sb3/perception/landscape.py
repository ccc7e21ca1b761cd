"""The INTEXP interaction landscape (Nagarajan & Grauman 2020), in plain torch.

A segmentation network predicts, per pixel, which interactions would succeed on the object
there; the channels are :data:`INTERACTIONS` (take, put, open, close, toggle_on, toggle_off,
slice), each a sigmoid (several can hold at once: an open, empty Microwave affords put, close
and toggle_on). The original (facebookresearch/interaction-exploration) is a UNet on a frozen
ImageNet ResNet-18 with 80x80 inputs. Here:

- the input is the env's frame, ``(B, 3, 64, 64)`` uint8 or float in [0, 1]; per-channel
  normalisation is part of the model (``mean``/``std`` buffers);
- the encoder is :class:`~affnav_sb3.perception.resnet.ResNet18` at
  :data:`~affnav_sb3.perception.manipulation.CPU_WIDTH` (0.25). No ImageNet weights can be
  downloaded here (nothing is fetched at run time, and our rendered rooms are far from
  ImageNet anyway), so by default encoder and decoder are trained together from scratch on our
  frames. Alternatively :func:`train_landscape` takes ``encoder=PATH``: the ``backbone`` of a
  :class:`~affnav_sb3.perception.manipulation.ManipulationClassifier` checkpoint, kept frozen as
  INTEXP keeps its ImageNet encoder (with that classifier's normalisation);
- the decoder follows the ResNet-UNet of the original: skips from the stem (stride 2), the four
  stage maps of :meth:`ResNet18.forward_maps` (strides 4-32) and a full-resolution conv branch on
  the input, bilinear up-sampling and conv-BN-ReLU after each concatenation, 7 logits at full
  input resolution.

Labels come from the data layer (``affnav_sb3.dataset.landscape_labels``, probed in the
simulator); pixels of floor and walls carry no label and are ignored by the loss.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from affnav_sb3.perception.manipulation import (
    CPU_WIDTH,
    _plain,
    average_precision,
    checkpoint_sha256,
    read_checkpoint,
    save_atomic,
)
from affnav_sb3.perception.resnet import ResNet18
from affnav_sb3.progress_log import ProgressLog

CHECKPOINT_FORMAT = "affnav_sb3.interaction_landscape"
CHECKPOINT_VERSION = 1
#: Output channels (the same order as ``affnav_sb3.dataset.landscape_labels.INTERACTIONS``;
#: perception may not import the data layer, so the names are repeated and a test ties them).
INTERACTIONS: tuple[str, ...] = ("take", "put", "open", "close", "toggle_on", "toggle_off", "slice")
#: Decoder widths from the deepest up-sampling step to the full-resolution one.
DECODER_CHANNELS: tuple[int, int, int, int, int] = (64, 48, 32, 24, 16)
_FULLRES_CHANNELS = 16

ArrayLike = np.ndarray | th.Tensor


def _cbr(cin: int, cout: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, padding=k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class LandscapeUNet(nn.Module):
    """ResNet-18 UNet: ``(B, 3, H, W)`` frames -> ``(B, n_outputs, H, W)`` logits.

    :param n_outputs: output channels (7 interactions).
    :param width: ResNet channel multiplier of the encoder.
    :param interactions: names of the outputs, kept in the checkpoint.
    :param decoder_channels: widths of the five decoder steps (deepest first).
    :param frozen_encoder: keep the encoder fixed (no gradients, BatchNorm in eval mode).
    """

    def __init__(
        self,
        n_outputs: int = len(INTERACTIONS),
        width: float = CPU_WIDTH,
        interactions: Sequence[str] | None = INTERACTIONS,
        decoder_channels: Sequence[int] = DECODER_CHANNELS,
        frozen_encoder: bool = False,
    ) -> None:
        super().__init__()
        if n_outputs < 1:
            raise ValueError(f"n_outputs must be >= 1, got {n_outputs}")
        if interactions is not None and len(interactions) != n_outputs:
            raise ValueError(f"{len(interactions)} interaction names for {n_outputs} outputs")
        if len(decoder_channels) != 5:
            raise ValueError(f"decoder_channels needs 5 widths, got {len(decoder_channels)}")
        self.n_outputs = int(n_outputs)
        self.width = float(width)
        self.interactions = list(interactions) if interactions is not None else None
        self.decoder_channels = tuple(int(c) for c in decoder_channels)
        self.encoder = ResNet18(width=width)
        c = self.encoder.channels
        d = self.decoder_channels
        self.fullres = nn.Sequential(_cbr(3, _FULLRES_CHANNELS), _cbr(_FULLRES_CHANNELS, 16))
        self.bottleneck = _cbr(c[3], d[0], 1)
        self.up = nn.ModuleList(
            [
                _cbr(d[0] + c[2], d[0]),  # stride 16
                _cbr(d[0] + c[1], d[1]),  # stride 8
                _cbr(d[1] + c[0], d[2]),  # stride 4
                _cbr(d[2] + c[0], d[3]),  # stride 2 (stem, before its max-pool)
                _cbr(d[3] + 16, d[4]),  # stride 1 (full-resolution branch)
            ]
        )
        self.head = nn.Conv2d(d[4], n_outputs, 1)
        self.register_buffer("mean", th.full((3,), 0.5))
        self.register_buffer("std", th.full((3,), 0.25))
        self.frozen_encoder = False
        if frozen_encoder:
            self.freeze_encoder()

    # ------------------------------------------------------------------ encoder handling
    def freeze_encoder(self) -> None:
        """Stop training the encoder: no gradients, BatchNorm statistics fixed."""
        self.frozen_encoder = True
        for p in self.encoder.parameters():
            p.requires_grad_(False)
        self.encoder.eval()

    def load_encoder(self, backbone: ResNet18, freeze: bool = True) -> None:
        """Copy a trained :class:`ResNet18` of the same width into the encoder.

        :param backbone: e.g. ``load_classifier(path).backbone``.
        :param freeze: keep it fixed while the decoder trains (INTEXP's setting).
        """
        if backbone.channels != self.encoder.channels:
            raise ValueError(
                f"encoder channels {backbone.channels} do not match the model's "
                f"{self.encoder.channels} (width {self.width})"
            )
        self.encoder.load_state_dict(backbone.state_dict())
        if freeze:
            self.freeze_encoder()

    def train(self, mode: bool = True) -> LandscapeUNet:
        super().train(mode)
        if self.frozen_encoder:
            self.encoder.eval()  # a frozen encoder keeps its BatchNorm statistics
        return self

    # ------------------------------------------------------------------ forward
    def _normalise(self, x: th.Tensor) -> th.Tensor:
        if x.dtype == th.uint8:
            x = x.float() / 255.0
        return (x - self.mean[:, None, None]) / self.std[:, None, None]

    def _encode(self, x: th.Tensor) -> list[th.Tensor]:
        stem = self.encoder.stem
        s2 = stem[2](stem[1](stem[0](x)))  # conv-BN-ReLU, before the max-pool
        h = stem[3](s2)
        maps = [s2]
        for stage in self.encoder.stages:
            h = stage(h)
            maps.append(h)
        return maps

    def forward_maps(self, x: th.Tensor) -> tuple[list[th.Tensor], th.Tensor]:
        """One pass that also returns the encoder's four stage maps (strides 4, 8, 16, 32).

        :param x: ``(B, 3, H, W)`` uint8 or float in [0, 1].
        :return: ``(stage maps, logits (B, n_outputs, H, W))``.
        """
        z = self._normalise(x)
        s2, e1, e2, e3, e4 = self._encode(z)
        skips = [e3, e2, e1, s2, self.fullres(z)]
        h = self.bottleneck(e4)
        for block, skip in zip(self.up, skips):
            h = F.interpolate(h, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            h = block(th.cat([h, skip], dim=1))
        return [e1, e2, e3, e4], self.head(h)

    def forward(self, x: th.Tensor) -> th.Tensor:
        """:return: logits ``(B, n_outputs, H, W)``."""
        return self.forward_maps(x)[1]

    def landscape(self, x: th.Tensor) -> th.Tensor:
        """Per-pixel success probabilities ``(B, n_outputs, H, W)`` (sigmoid of the logits)."""
        return th.sigmoid(self.forward(x))


# --------------------------------------------------------------------------------- checkpoints
def save_landscape(
    model: LandscapeUNet, path: str | os.PathLike[str], metrics: dict[str, Any] | None = None
) -> Path:
    """Save architecture, weights and (optionally) metrics; written atomically.

    :param model: the network.
    :param path: output file (``.pt``).
    :param metrics: JSON-like metrics, stored as builtins.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "n_outputs": model.n_outputs,
        "width": model.width,
        "interactions": model.interactions,
        "decoder_channels": list(model.decoder_channels),
        "frozen_encoder": model.frozen_encoder,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "metrics": _plain(metrics or {}),
    }
    return save_atomic(payload, path)


def load_landscape_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a landscape checkpoint dict (weights-only unpickling).

    :raises ValueError: for another file type or a newer version.
    """
    return read_checkpoint(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "interaction-landscape")


def load_landscape(path: str | os.PathLike[str]) -> LandscapeUNet:
    """Rebuild a :class:`LandscapeUNet` from :func:`save_landscape` output, in eval mode."""
    payload = load_landscape_checkpoint(path)
    model = LandscapeUNet(
        int(payload["n_outputs"]),
        width=float(payload["width"]),
        interactions=payload.get("interactions"),
        decoder_channels=payload.get("decoder_channels", DECODER_CHANNELS),
        frozen_encoder=bool(payload.get("frozen_encoder", False)),
    )
    model.load_state_dict(payload["state_dict"])
    return model.eval()


# ------------------------------------------------------------------------------------ metrics
def _as_tensor(x: ArrayLike, dtype: th.dtype) -> th.Tensor:
    t = th.as_tensor(np.asarray(x) if not isinstance(x, th.Tensor) else x)
    return t if t.dtype == dtype else t.to(dtype)


def masked_bce(logits: th.Tensor, labels: th.Tensor, valid: th.Tensor) -> th.Tensor:
    """Per-pixel binary cross-entropy averaged over valid pixels and channels.

    :param logits: ``(B, C, H, W)``.
    :param labels: ``(B, C, H, W)`` in {0, 1}.
    :param valid: ``(B, H, W)`` bool; other pixels (floor, walls) do not count.
    """
    loss = F.binary_cross_entropy_with_logits(logits, labels.float(), reduction="none")
    w = valid[:, None].to(loss.dtype)
    return (loss * w).sum() / (w.sum() * logits.shape[1]).clamp(min=1.0)


@th.no_grad()
def predict_landscape(
    model: LandscapeUNet, frames: ArrayLike, batch_size: int = 64, device: str = "cpu"
) -> th.Tensor:
    """Probabilities ``(N, C, H, W)`` (float32, on CPU) for uint8 frames ``(N, 3, H, W)``."""
    was_training = model.training
    model.eval()
    x = _as_tensor(frames, th.uint8)
    out = [
        model.landscape(x[i : i + batch_size].to(device)).cpu()
        for i in range(0, len(x), batch_size)
    ]
    model.train(was_training)
    return th.cat(out) if out else th.zeros((0, model.n_outputs, *x.shape[-2:]))


def _set_loss(model: LandscapeUNet, x: th.Tensor, y: th.Tensor, m: th.Tensor, device: str) -> float:
    probs = predict_landscape(model, x, device=device)
    return float(masked_bce(th.logit(probs.clamp(1e-6, 1 - 1e-6)), y, m))


def pixel_average_precision(
    probs: ArrayLike, labels: ArrayLike, valid: ArrayLike, max_pixels: int = 2_000_000
) -> np.ndarray:
    """Per-channel average precision over the valid pixels of a set of frames.

    :param probs: ``(N, C, H, W)`` scores.
    :param labels: ``(N, C, H, W)`` binary labels.
    :param valid: ``(N, H, W)`` pixels that count.
    :param max_pixels: above this many valid pixels, an evenly strided subset is scored
        (deterministic; sorting millions of pixels per channel dominates otherwise).
    :return: ``(C,)``; NaN for a channel without a positive pixel.
    """
    p = _as_tensor(probs, th.float32)
    y = _as_tensor(labels, th.uint8)
    m = _as_tensor(valid, th.bool)
    c = p.shape[1]
    scores = p.permute(0, 2, 3, 1)[m].numpy()
    truth = y.permute(0, 2, 3, 1)[m].numpy()
    if len(scores) > max_pixels:
        step = math.ceil(len(scores) / max_pixels)
        scores, truth = scores[::step], truth[::step]
    if len(scores) == 0:
        return np.full(c, np.nan)
    return average_precision(scores, truth)


# ----------------------------------------------------------------------------------- training
def train_landscape(
    frames: ArrayLike,
    labels: ArrayLike,
    valid: ArrayLike,
    val_frames: ArrayLike,
    val_labels: ArrayLike,
    val_valid: ArrayLike,
    epochs: int = 5,
    batch_size: int = 32,
    lr: float = 2e-3,
    weight_decay: float = 1e-4,
    width: float = CPU_WIDTH,
    interactions: Sequence[str] | None = INTERACTIONS,
    encoder: str | os.PathLike[str] | None = None,
    augment: bool = True,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = True,
) -> tuple[LandscapeUNet, dict[str, Any]]:
    """Train a :class:`LandscapeUNet`; keep the epoch with the best val mean pixel AP.

    :param frames: ``(N, 3, H, W)`` uint8 training frames.
    :param labels: ``(N, C, H, W)`` {0, 1} per-pixel interaction labels.
    :param valid: ``(N, H, W)`` bool, the labelled (object) pixels; the rest is ignored.
    :param val_frames: validation frames, labels and valid masks likewise.
    :param epochs: passes over the training frames (>= 1).
    :param lr: AdamW peak learning rate, cosine-decayed to 0.
    :param encoder: ``None`` trains encoder and decoder from scratch (no ImageNet weights can be
        fetched here); a path to a ``ManipulationClassifier`` checkpoint (same ``width``) uses
        its ResNet-18 ``backbone`` as a frozen encoder, as INTEXP freezes its pretrained one,
        with the classifier's input normalisation.
    :param augment: random horizontal flips of frame and labels together.
    :param progress: show a tqdm bar.
    :return: ``(model in eval mode, metrics)``; metrics has ``val_ap`` (per interaction name),
        ``val_map``, ``best_epoch``, ``history`` (per epoch ``train_loss``, ``val_loss``,
        ``val_map``), ``step_losses``, ``train_loss_before``/``train_loss_after`` (eval-mode loss
        on up to 256 fixed training frames), ``train_positive_share``, sizes and ``seconds``.
    """
    from tqdm.auto import tqdm

    x = _as_tensor(frames, th.uint8)
    y = _as_tensor(labels, th.uint8)
    m = _as_tensor(valid, th.bool)
    vx = _as_tensor(val_frames, th.uint8)
    vy = _as_tensor(val_labels, th.uint8)
    vm = _as_tensor(val_valid, th.bool)
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"frames must be (N, 3, H, W) uint8, got {tuple(x.shape)}")
    if y.ndim != 4 or y.shape[0] != x.shape[0] or y.shape[-2:] != x.shape[-2:]:
        raise ValueError(f"labels must be (N={len(x)}, C, {x.shape[2]}, {x.shape[3]})")
    if m.shape != (x.shape[0], *x.shape[-2:]):
        raise ValueError(f"valid must be (N, H, W) = {(len(x), *x.shape[-2:])}")
    if vx.shape[1:] != x.shape[1:] or vy.shape[1:] != y.shape[1:] or vm.shape[1:] != m.shape[1:]:
        raise ValueError("val arrays do not match the training arrays' shapes")
    if len(x) == 0:
        raise ValueError("no training frames")
    if epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs}")
    n_out = int(y.shape[1])
    names = list(interactions) if interactions is not None else [str(c) for c in range(n_out)]

    gen = th.Generator().manual_seed(seed)
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        model = LandscapeUNet(n_out, width=width, interactions=interactions)
    if encoder is not None:
        from affnav_sb3.perception.manipulation import load_classifier

        clf = load_classifier(encoder)
        model.load_encoder(clf.backbone, freeze=True)
        model.mean.copy_(clf.mean)
        model.std.copy_(clf.std)
    else:
        sample = x[th.randperm(len(x), generator=gen)[:2048]].float() / 255.0
        model.mean.copy_(sample.mean(dim=(0, 2, 3)))
        model.std.copy_(sample.std(dim=(0, 2, 3)).clamp(min=1e-3))
    # Start each output at its prior (Lin et al. 2017): positives are a few percent of object
    # pixels, and a zero bias would spend the first hundreds of steps only learning that.
    n_valid = m.sum().clamp(min=1)
    prior = (y * m[:, None]).sum(dim=(0, 2, 3)).double() / n_valid
    with th.no_grad():
        model.head.bias.copy_(th.logit(prior.clamp(1e-3, 0.5)).float())
    model.to(device)

    # A fixed subset of training frames, scored in eval mode before and after training: the
    # per-step losses are of different batches and too noisy to show progress on their own.
    probe_idx = th.randperm(len(x), generator=gen)[:256]
    loss_before = _set_loss(model, x[probe_idx], y[probe_idx], m[probe_idx], device)

    params = [p for p in model.parameters() if p.requires_grad]
    opt = th.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    steps_per_epoch = math.ceil(len(x) / batch_size)
    total = epochs * steps_per_epoch
    sched = th.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1.0 + math.cos(math.pi * min(s, total) / total))
    )

    history: list[dict[str, float]] = []
    step_losses: list[float] = []
    best_map, best_epoch, best_state = -math.inf, -1, None
    best_ap = np.full(n_out, np.nan)
    start = time.perf_counter()
    bar = tqdm(
        total=total, desc="interaction landscape", unit="step", disable=not progress, mininterval=1
    )
    # Without a terminal the bar is unseen: one line per epoch with the time left instead.
    stages = ProgressLog("interaction landscape", epochs, logging.getLogger(__name__))
    for epoch in range(epochs):
        model.train()
        order = th.randperm(len(x), generator=gen)
        loss_sum, seen = 0.0, 0
        for i in range(0, len(x), batch_size):
            idx = order[i : i + batch_size]
            xb, yb, mb = x[idx], y[idx], m[idx]
            if augment:
                flip = th.rand(len(idx), generator=gen) < 0.5
                xb = th.where(flip[:, None, None, None], xb.flip(-1), xb)
                yb = th.where(flip[:, None, None, None], yb.flip(-1), yb)
                mb = th.where(flip[:, None, None], mb.flip(-1), mb)
            loss = masked_bce(model(xb.to(device)), yb.to(device), mb.to(device))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step_losses.append(loss.item())
            loss_sum += loss.item() * len(idx)
            seen += len(idx)
            bar.update(1)
            bar.set_postfix(
                epoch=epoch + 1, loss=f"{loss_sum / seen:.4f}", best_map=f"{best_map:.3f}"
            )

        if len(vx):
            probs = predict_landscape(model, vx, device=device)
            ap = pixel_average_precision(probs, vy, vm)
            logit = th.logit(probs.clamp(1e-6, 1 - 1e-6))
            val_loss = float(masked_bce(logit, vy, vm))
        else:
            ap, val_loss = np.full(n_out, np.nan), float("nan")
        val_map = float(np.nanmean(ap)) if np.any(~np.isnan(ap)) else float("nan")
        history.append({"train_loss": loss_sum / seen, "val_loss": val_loss, "val_map": val_map})
        score = val_map if not math.isnan(val_map) else -math.inf  # no val: keep the last
        if score >= best_map or best_state is None:
            best_map, best_epoch, best_ap = score, epoch, ap
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bar.set_postfix(epoch=epoch + 1, loss=f"{loss_sum / seen:.4f}", best_map=f"{best_map:.3f}")
        stages.step(f"train loss {loss_sum / seen:.4f}, val mAP {val_map:.3f}")
    bar.close()

    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    loss_after = _set_loss(model, x[probe_idx], y[probe_idx], m[probe_idx], device)
    metrics: dict[str, Any] = {
        "val_ap": {n: float(a) for n, a in zip(names, best_ap)},
        "val_map": best_map if best_map != -math.inf else float("nan"),
        "best_epoch": best_epoch,
        "history": history,
        "step_losses": step_losses,
        "train_loss_before": loss_before,
        "train_loss_after": loss_after,
        "train_positive_share": {n: float(p) for n, p in zip(names, prior)},
        "n_train": len(x),
        "n_val": len(vx),
        "epochs": epochs,
        "width": width,
        # The encoder by content (its SHA-256), not path, so the bytes are machine-independent.
        "encoder": checkpoint_sha256(encoder) if encoder is not None else "scratch",
        "frozen_encoder": model.frozen_encoder,
        "seconds": time.perf_counter() - start,
    }
    return model, metrics

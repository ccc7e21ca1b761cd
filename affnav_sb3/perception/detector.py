"""The tool detector: the paper's Faster R-CNN (§4.1), rebuilt for a 2-core CPU in plain torch.

The OMG reads one row per tool type: the highest-confidence box of that type and its
confidence (the paper's rule for several instances). So the detector is a CenterNet
(Zhou et al. 2019, "Objects as Points"): a per-type centre heat map and a box regression at each
cell. Its answer per type is one arg-max over the heat map, with no proposals, no RoI stage and no
NMS. Those are the parts of Faster R-CNN that cost the most on a CPU, and at 64×64 pixels there are
only a few instances per type to separate. For the COCO-style metrics it also gives the top-k
local maxima, CenterNet's NMS-free rule.

- **Backbone:** :class:`~affnav_sb3.perception.resnet.ResNet18` at
  :data:`~affnav_sb3.perception.manipulation.CPU_WIDTH`. The paper pre-trains on COCO and then
  fine-tunes on AI2-THOR frames. COCO cannot be downloaded here, so the stand-in is the generic
  visual encoder's backbone (object-type presence on train scenes, the BASELINE's ImageNet
  stand-in), which ``--backbone`` loads before fine-tuning.
- **Neck:** an FPN-style top-down path (1×1 laterals, nearest up-sampling, sums) from stride 32 to
  stride 4. A 64×64 frame gives a 16×16 output grid.
- **Heads:** a heat map with one sigmoid per tool type. Its bias starts at −2.19, the prior 0.1
  of CenterNet and RetinaNet. A class-agnostic box head gives the centre offset within the cell
  (a sigmoid) and the log width and height in cells.
- **Loss:** CenterNet's penalty-reduced focal loss (α=2, β=4) on Gaussian-splatted centres, with
  the radius of its ``gaussian_radius`` at IoU 0.7, plus an L1 loss on the box at each centre.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from affnav_sb3.perception.manipulation import CPU_WIDTH, _plain, read_checkpoint, save_atomic
from affnav_sb3.perception.resnet import ResNet18

CHECKPOINT_FORMAT = "affnav_sb3.tool_detector"
CHECKPOINT_VERSION = 1
#: Per-type rows below this confidence are reported as absent (all zeros), as torchvision's
#: Faster R-CNN drops boxes below ``box_score_thresh=0.05``.
SCORE_THRESHOLD = 0.05
#: Local maxima per image for the COCO-style metrics (CenterNet's top-k, at our frame size).
TOP_K = 30
IOU_THRESHOLDS = np.round(np.arange(0.5, 0.951, 0.05), 2)


def _cbr(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class ToolDetector(nn.Module):
    """CenterNet over the tool types: ``(B, 3, H, W)`` frames -> heat-map logits
    ``(B, T, H/4, W/4)`` and boxes ``(B, 4, H/4, W/4)``.

    :param tools: the tool-type names, in the env's detection-row order.
    :param width: ResNet channel multiplier.
    :param neck: channels of the FPN path and the heads.
    :param manifest_sha256: the dataset version it is trained on (kept in the checkpoint).
    """

    stride = 4

    def __init__(
        self,
        tools: Sequence[str],
        width: float = CPU_WIDTH,
        neck: int = 48,
        manifest_sha256: str | None = None,
    ) -> None:
        super().__init__()
        if not tools:
            raise ValueError("a detector needs at least one tool type")
        self.tools = list(tools)
        self.width, self.neck = float(width), int(neck)
        self.manifest_sha256 = manifest_sha256
        self.backbone = ResNet18(width=width)
        self.lateral = nn.ModuleList(nn.Conv2d(c, neck, 1) for c in self.backbone.channels)
        self.smooth = _cbr(neck, neck)
        self.heat = nn.Sequential(_cbr(neck, neck), nn.Conv2d(neck, len(self.tools), 1))
        self.box = nn.Sequential(_cbr(neck, neck), nn.Conv2d(neck, 4, 1))
        nn.init.constant_(self.heat[-1].bias, -2.19)
        self.register_buffer("mean", th.full((3,), 0.5))
        self.register_buffer("std", th.full((3,), 0.25))

    def load_backbone(self, backbone: ResNet18, mean: th.Tensor, std: th.Tensor) -> None:
        """Start from a trained backbone of the same width (the COCO pre-training stand-in)."""
        if backbone.channels != self.backbone.channels:
            raise ValueError(
                f"backbone channels {backbone.channels} do not match {self.backbone.channels}"
            )
        self.backbone.load_state_dict(backbone.state_dict())
        self.mean.copy_(mean)
        self.std.copy_(std)

    def forward(self, x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:param x: ``(B, 3, H, W)`` uint8, or float in [0, 1].
        :return: ``(heat logits (B, T, h, w), boxes (B, 4, h, w))``."""
        if x.dtype == th.uint8:
            x = x.float() / 255.0
        x = (x - self.mean[:, None, None]) / self.std[:, None, None]
        maps = self.backbone.forward_maps(x)
        p = self.lateral[-1](maps[-1])
        for lat, m in zip(self.lateral[-2::-1], maps[-2::-1]):
            p = lat(m) + F.interpolate(p, size=m.shape[-2:], mode="nearest")
        p = self.smooth(p)
        return self.heat(p), self.box(p)

    # ------------------------------------------------------------------ decoding
    def _boxes_at(self, box: th.Tensor, cell: th.Tensor, shape: tuple[int, int]) -> th.Tensor:
        """Normalised ``(x1, y1, x2, y2)`` of the box head at flat cells ``(B, K)``."""
        h, w = shape
        b = box.flatten(2).gather(2, cell[:, None, :].expand(-1, 4, -1))  # (B, 4, K)
        cx = (cell % w).float() + th.sigmoid(b[:, 0])
        cy = (cell // w).float() + th.sigmoid(b[:, 1])
        bw, bh = b[:, 2].clamp(max=6).exp(), b[:, 3].clamp(max=6).exp()
        out = th.stack([(cx - bw / 2) / w, (cy - bh / 2) / h, (cx + bw / 2) / w, (cy + bh / 2) / h])
        return out.permute(1, 2, 0).clamp(0.0, 1.0)  # (B, K, 4)

    @th.no_grad()
    def rows(self, x: th.Tensor, score_threshold: float = SCORE_THRESHOLD) -> th.Tensor:
        """The env's detection rows ``(B, T, 5)`` of frames ``x``: see :meth:`decode_rows`."""
        return self.decode_rows(*self(x), score_threshold)

    @th.no_grad()
    def detections(self, x: th.Tensor, k: int = TOP_K) -> list[tuple[np.ndarray, ...]]:
        """The top-``k`` detections of frames ``x``: see :meth:`decode_detections`."""
        return self.decode_detections(*self(x), k)

    def decode_rows(
        self, heat: th.Tensor, box: th.Tensor, score_threshold: float = SCORE_THRESHOLD
    ) -> th.Tensor:
        """Per type the highest-confidence box ``[confidence, x1, y1, x2, y2]`` (normalised),
        zeros below ``score_threshold``: ``(B, T, 5)`` from the outputs of :meth:`forward`."""
        conf, cell = th.sigmoid(heat).flatten(2).max(-1)  # (B, T)
        rows = th.cat([conf[..., None], self._boxes_at(box, cell, heat.shape[-2:])], -1)
        return rows * (conf >= score_threshold)[..., None]

    def decode_detections(
        self, heat: th.Tensor, box: th.Tensor, k: int = TOP_K
    ) -> list[tuple[np.ndarray, ...]]:
        """Per image the top-``k`` local maxima of the heat maps (3×3), CenterNet's NMS-free
        decoding: ``(type rows (k,), scores (k,), normalised boxes (k, 4))``."""
        p = th.sigmoid(heat)
        p = p * (F.max_pool2d(p, 3, 1, 1) == p)
        bsz, t, h, w = p.shape
        scores, idx = p.flatten(1).topk(min(k, t * h * w))
        boxes = self._boxes_at(box, idx % (h * w), (h, w))
        kinds = idx // (h * w)
        return [(kinds[i].numpy(), scores[i].numpy(), boxes[i].numpy()) for i in range(bsz)]


# ------------------------------------------------------------------------------------ training
def gaussian_radius(h: th.Tensor, w: th.Tensor, min_overlap: float = 0.7) -> th.Tensor:
    """CenterNet's radius (in cells) within which a shifted box keeps IoU >= ``min_overlap``."""
    b1 = h + w
    r1 = (b1 + th.sqrt(b1**2 - 4 * w * h * (1 - min_overlap) / (1 + min_overlap))) / 2
    b2 = 2 * (h + w)
    r2 = (b2 + th.sqrt(b2**2 - 16 * (1 - min_overlap) * w * h)) / 2
    a3, b3 = 4 * min_overlap, -2 * min_overlap * (h + w)
    r3 = (b3 + th.sqrt(b3**2 - 4 * a3 * (min_overlap - 1) * w * h)) / 2
    return th.minimum(th.minimum(r1, r2), r3).clamp(min=0).floor()


def detector_loss(
    heat: th.Tensor, box: th.Tensor, frame: th.Tensor, kind: th.Tensor, boxes: th.Tensor, size: int
) -> tuple[th.Tensor, th.Tensor]:
    """CenterNet's losses for one batch.

    :param heat: ``(B, T, h, w)`` logits; ``box``: ``(B, 4, h, w)``.
    :param frame: ``(m,)`` batch index of each ground-truth instance; ``kind``: its type row.
    :param boxes: ``(m, 4)`` pixel boxes ``x1, y1, x2, y2`` in a ``size``-pixel frame.
    :return: ``(focal loss, box L1 loss)``.
    """
    bsz, t, h, w = heat.shape
    s = size / w
    cx, cy = (boxes[:, 0] + boxes[:, 2]) / (2 * s), (boxes[:, 1] + boxes[:, 3]) / (2 * s)
    bw, bh = (boxes[:, 2] - boxes[:, 0]) / s, (boxes[:, 3] - boxes[:, 1]) / s
    ix, iy = cx.floor().clamp(0, w - 1), cy.floor().clamp(0, h - 1)
    sigma = (2 * gaussian_radius(bh, bw) + 1) / 6
    gx, gy = th.arange(w, dtype=th.float32), th.arange(h, dtype=th.float32)
    d2 = (gx[None, None, :] - ix[:, None, None]) ** 2 + (gy[None, :, None] - iy[:, None, None]) ** 2
    g = th.exp(-d2 / (2 * sigma[:, None, None] ** 2))
    # Overlapping Gaussians of one type keep their maximum (CenterNet's draw_gaussian).
    target = th.zeros(bsz * t, h * w)
    target.scatter_reduce_(0, (frame * t + kind)[:, None].expand(-1, h * w), g.flatten(1), "amax")
    target = target.view(bsz, t, h, w)
    pos = target == 1
    log_p, log_q = F.logsigmoid(heat), F.logsigmoid(-heat)
    p = th.sigmoid(heat)
    focal = -(
        (pos * (1 - p) ** 2 * log_p).sum() + (~pos * (1 - target) ** 4 * p**2 * log_q).sum()
    ) / pos.sum().clamp(min=1)
    if len(frame) == 0:
        return focal, heat.sum() * 0
    cell = (iy * w + ix).long()
    pred = box.flatten(2)[frame, :, cell]  # (m, 4)
    want = th.stack([cx - ix, cy - iy, bw.clamp(min=1 / s).log(), bh.clamp(min=1 / s).log()], 1)
    got = th.cat([th.sigmoid(pred[:, :2]), pred[:, 2:]], 1)
    return focal, F.l1_loss(got, want)


# ------------------------------------------------------------------------------------ metrics
def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix ``(len(a), len(b))`` of ``x1, y1, x2, y2`` boxes."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    return inter / np.maximum(area(a)[:, None] + area(b)[None, :] - inter, 1e-9)


def _ap101(tp: np.ndarray, n_gt: int) -> float:
    """COCO's 101-point interpolated AP of detections in score order."""
    if n_gt == 0:
        return float("nan")
    if len(tp) == 0:
        return 0.0
    ctp = np.cumsum(tp)
    recall = ctp / n_gt
    precision = ctp / np.arange(1, len(tp) + 1)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    at = np.searchsorted(recall, np.linspace(0, 1, 101), side="left")
    return float(np.where(at < len(precision), precision[np.minimum(at, len(tp) - 1)], 0).mean())


def coco_metrics(
    dets: list[tuple[np.ndarray, ...]], gts: list[tuple[np.ndarray, np.ndarray]], n_types: int
) -> dict[str, np.ndarray]:
    """COCO-style AP per type at each IoU threshold of :data:`IOU_THRESHOLDS`, and the recall
    at IoU 0.5 with every detection kept (COCO's AR at ``TOP_K`` detections per image).

    Greedy matching in score order, each ground truth matched once, as pycocotools does.

    :param dets: per image ``(type rows, scores, boxes)`` (normalised boxes).
    :param gts: per image ``(type rows, boxes)``, in the same units.
    :return: ``ap`` ``(n_types, n_thresholds)`` (NaN for a type without ground truth),
        ``recall50`` ``(n_types,)`` and ``n_gt`` ``(n_types,)``.
    """
    ap = np.full((n_types, len(IOU_THRESHOLDS)), np.nan)
    recall = np.full(n_types, np.nan)
    n_gt = np.zeros(n_types, dtype=np.int64)
    for c in range(n_types):
        items, total = [], 0
        for i, ((dk, ds, db), (gk, gb)) in enumerate(zip(dets, gts, strict=True)):
            g = gb[gk == c]
            total += len(g)
            sel = dk == c
            if sel.any():
                iou = box_iou(db[sel], g) if len(g) else np.zeros((sel.sum(), 0))
                items.extend((float(s), i, k, iou) for k, s in enumerate(ds[sel]))
        n_gt[c] = total
        if total == 0:
            continue
        items.sort(key=lambda it: -it[0])
        for j, thr in enumerate(IOU_THRESHOLDS):
            used: dict[int, np.ndarray] = {}
            tp = np.zeros(len(items))
            for n, (_, i, k, iou) in enumerate(items):
                if iou.shape[1] == 0:
                    continue
                free = used.setdefault(i, np.ones(iou.shape[1], bool))
                cand = np.where(free, iou[k], -1.0)
                best = int(np.argmax(cand))
                if cand[best] >= thr:
                    free[best] = False
                    tp[n] = 1
            ap[c, j] = _ap101(tp, total)
            if j == 0:
                recall[c] = tp.sum() / total
    return {"ap": ap, "recall50": recall, "n_gt": n_gt}


def row_metrics(pred: np.ndarray, truth: np.ndarray) -> dict[str, np.ndarray]:
    """How the env's rows compare with the ground-truth detector's rows (largest instance per
    type), per type: what the agent actually reads.

    :param pred: ``(N, T, 5)`` learned rows; ``truth``: ``(N, T, 5)`` ground-truth rows.
    :return: ``recall50`` (present and reported with IoU >= 0.5), ``reported`` (present and
        reported at all), ``false_positive`` (absent but reported), ``corner_error_sd`` (std of
        the corner error of reported present rows, image fractions), per type.
    """
    present, said = truth[..., 0] > 0, pred[..., 0] > 0
    inter = np.clip(
        np.minimum(pred[..., 3:], truth[..., 3:]) - np.maximum(pred[..., 1:3], truth[..., 1:3]),
        0,
        None,
    ).prod(-1)
    area = lambda r: (r[..., 3] - r[..., 1]) * (r[..., 4] - r[..., 2])  # noqa: E731
    iou = inter / np.maximum(area(pred) + area(truth) - inter, 1e-9)
    hit = present & said
    n_present, n_absent = present.sum(0), (~present).sum(0)
    sq = ((pred[..., 1:] - truth[..., 1:]) ** 2 * hit[..., None]).sum((0, 2))
    with np.errstate(invalid="ignore", divide="ignore"):  # NaN for a type never seen
        return {
            "recall50": (hit & (iou >= 0.5)).sum(0) / n_present,
            "reported": hit.sum(0) / n_present,
            "false_positive": (~present & said).sum(0) / n_absent,
            "corner_error_sd": np.sqrt(sq / (4 * hit.sum(0))),
            "n_present": n_present,
            "n_absent": n_absent,
            "hits": hit.sum(0),
            "false_positives": (~present & said).sum(0),
            "squared_corner_error": sq,
        }


# --------------------------------------------------------------------------------- checkpoints
def save_detector(
    model: ToolDetector, path: str | os.PathLike[str], metrics: dict[str, Any] | None = None
) -> Path:
    """Architecture, tools, dataset version, weights and metrics; written atomically."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "tools": model.tools,
        "width": model.width,
        "neck": model.neck,
        "manifest_sha256": model.manifest_sha256,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "metrics": _plain(metrics or {}),
    }
    return save_atomic(payload, Path(path))


def load_detector_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The checkpoint dict (weights-only unpickling).

    :raises FileNotFoundError: no such file. :raises ValueError: another file type or version.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"no detector checkpoint {path}")
    return read_checkpoint(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "tool-detector")


def load_detector(path: str | os.PathLike[str]) -> ToolDetector:
    """Rebuild a :class:`ToolDetector` from :func:`save_detector` output, in eval mode."""
    payload = load_detector_checkpoint(path)
    model = ToolDetector(
        payload["tools"], payload["width"], payload["neck"], payload.get("manifest_sha256")
    )
    model.load_state_dict(payload["state_dict"])
    return model.eval()

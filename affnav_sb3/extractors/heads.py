"""Small trainable heads shared by the extractors: RoI pooling, a Nature-DQN CNN, and the
BASELINE embedding of a frozen conv map (paper §4.2)."""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from torch import nn


def roi_average_pool(feature_map: th.Tensor, boxes: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Average a feature map over boxes, exactly, for a batch of images and boxes.

    Each cell is weighted by the fraction of its area inside the box, so a box smaller than a
    cell still gets that cell's features (a centre-in-box mask would give nothing) and the
    result is the true mean of the piecewise-constant map over the box.

    :param feature_map: ``(B, C, h, w)``.
    :param boxes: ``(B, T, 4)`` as ``x1, y1, x2, y2`` normalised to [0, 1].
    :return: ``(pooled (B, T, C), valid (B, T) bool)``; pooled is 0 where the box is empty.
    """
    _, _, h, w = feature_map.shape
    x1, y1, x2, y2 = boxes.clamp(0.0, 1.0).unbind(-1)
    gx = th.arange(w + 1, device=boxes.device, dtype=boxes.dtype) / w
    gy = th.arange(h + 1, device=boxes.device, dtype=boxes.dtype) / h
    ox = (th.minimum(x2[..., None], gx[1:]) - th.maximum(x1[..., None], gx[:-1])).clamp(min=0)
    oy = (th.minimum(y2[..., None], gy[1:]) - th.maximum(y1[..., None], gy[:-1])).clamp(min=0)
    weight = (oy[..., :, None] * ox[..., None, :]).flatten(2)  # (B, T, h*w)
    area = weight.sum(-1)  # (B, T)
    weight = weight / area.clamp(min=1e-12)[..., None]
    pooled = weight @ feature_map.flatten(2).transpose(1, 2)  # (B, T, hw) @ (B, hw, C)
    return pooled, area > 0


class NatureCNN(nn.Module):
    """A small trainable CNN (Nature-DQN layout) for the frame -> ``out_dim``."""

    def __init__(self, image_shape: Sequence[int], out_dim: int) -> None:
        super().__init__()
        self.cnn = nn.Sequential(
            nn.Conv2d(int(image_shape[0]), 32, 8, 4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, 1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with th.no_grad():
            n_flat = self.cnn(th.zeros(1, *image_shape)).shape[1]
        self.fc = nn.Sequential(nn.Linear(n_flat, out_dim), nn.ReLU())

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.fc(self.cnn(x))


class ConvMapHead(nn.Module):
    """The BASELINE embedding of a frozen conv map: two 1x1 convs and an FC (paper §4.2)."""

    def __init__(self, map_shape: Sequence[int], out_dim: int, channels: Sequence[int] = (64, 32)):
        super().__init__()
        c, h, w = (int(s) for s in map_shape)
        self.convs = nn.Sequential(
            nn.Conv2d(c, channels[0], 1),
            nn.ReLU(),
            nn.Conv2d(channels[0], channels[1], 1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.fc = nn.Sequential(nn.Linear(channels[1] * h * w, out_dim), nn.ReLU())

    def forward(self, feature_map: th.Tensor) -> th.Tensor:
        return self.fc(self.convs(feature_map))

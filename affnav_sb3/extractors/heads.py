"""Small trainable heads shared by the extractors: RoI pooling, a Nature-DQN CNN, and the
BASELINE embedding of a frozen conv map (paper §4.2)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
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


def add_semantic_branch(
    module: nn.Module, graph: Any, phrase_vectors: Any, out_dim: int
) -> th.Tensor:
    """Give ``module`` the semantic branch shared by OMG and the baselines: the buffers
    ``manipulation_vectors``, ``target_vectors`` and ``phrase_vectors`` (None unless given) and
    ``semantic`` = FC + ReLU to ``out_dim``. Read it with :func:`semantic_input`.

    :param graph: an :class:`~affnav_sb3.graph.omg.OMGraph` (node vectors and sizes).
    :param phrase_vectors: optional ``(n_manipulations, n_targets, d)`` whole-phrase vectors.
    :return: the graph's node vectors as a tensor.
    """
    g = graph
    vectors = th.as_tensor(g.node_vectors)
    module.register_buffer("manipulation_vectors", vectors[: g.n_manipulations].clone())
    module.register_buffer("target_vectors", vectors[g.target_slice].clone())
    if phrase_vectors is not None:
        pv = th.as_tensor(np.asarray(phrase_vectors, dtype=np.float32))
        if pv.ndim != 3 or tuple(pv.shape[:2]) != (g.n_manipulations, g.n_targets):
            raise ValueError(
                f"phrase_vectors has shape {tuple(pv.shape)}, expected "
                f"({g.n_manipulations}, {g.n_targets}, d)"
            )
        module.register_buffer("phrase_vectors", pv)
        semantic_in = int(pv.shape[2])
    else:
        module.phrase_vectors = None
        semantic_in = 2 * g.word_dim
    module.semantic = nn.Sequential(nn.Linear(semantic_in, out_dim), nn.ReLU())
    return vectors


def semantic_input(module: nn.Module, manip_oh: th.Tensor, target_oh: th.Tensor) -> th.Tensor:
    """The semantic branch's input ``(B, d)`` from the affordance's two one-hots."""
    if module.phrase_vectors is not None:
        # (B, M) x (M, G, d) x (B, G) -> (B, d): a batched two-index gather by one-hots.
        return th.einsum("bm,mgd,bg->bd", manip_oh, module.phrase_vectors, target_oh)
    return th.cat([manip_oh @ module.manipulation_vectors, target_oh @ module.target_vectors], 1)

"""A batched graph convolution network in plain torch (paper Eq. 1, Kipf & Welling).

    H^{l+1} = ReLU(B_hat H^l W^l)

The normalised adjacency ``B_hat`` is constant per dataset, so it is a registered buffer: it moves
with ``.to(device)``, is saved in ``state_dict`` (loading weights trained on another graph fails
loudly) and gets no gradient. A batch of node features ``(B, |V|, F)`` is multiplied by ``B_hat``
with one broadcast matmul: no loop over the batch or the nodes, no torch-geometric.

Why the weights are bare ``nn.Parameter`` and not ``nn.Linear``: Stable-Baselines3's
``ActorCriticPolicy(ortho_init=True)`` (the A2C/PPO default) walks the features extractor with
``module.apply`` and re-initialises every ``nn.Linear``/``nn.Conv2d`` it finds. Parameters held
directly by :class:`GraphConvolution` are not touched, so the GCN keeps its own Xavier init
whatever ``ortho_init`` says.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch as th
from torch import nn

#: Hidden/output widths of the three GCN layers. ``paper`` is §3.1 (3). ``cpu`` was chosen with
#: ``benchmarks/bench_extractor.py`` (A2C, 12 DummyVecEnv envs of a free fake env, 2 torch
#: threads, graph of 97 nodes, 64x64 frames, CPU classifier): median env steps/s were
#: 1124 for (64, 64, 32), 1059 for (96, 96, 48) and 979 for (128, 128, 64), against a target of
#: >= 1,000 with a real env's own cost still to come, so the widest setting with a margin won.
GCN_PRESETS: dict[str, tuple[int, int, int]] = {
    "paper": (1024, 1024, 512),
    "cpu": (64, 64, 32),
}


class GraphConvolution(nn.Module):
    """One layer ``act(B_hat X W + b)`` over a batch of graphs that share ``B_hat``.

    :param in_features: node feature width in.
    :param out_features: node feature width out.
    :param static_features: width of an optional per-node input that is the same for every
        sample (e.g. word vectors). It is concatenated to the per-sample features, but its product
        with the weights is computed once per call instead of once per sample.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        static_features: int = 0,
        bias: bool = True,
        activation: bool = True,
    ) -> None:
        super().__init__()
        self.in_features = in_features
        self.static_features = static_features
        self.out_features = out_features
        self.activation = activation
        self.weight = nn.Parameter(th.empty(in_features + static_features, out_features))
        self.bias = nn.Parameter(th.empty(out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # Xavier/Glorot uniform, as in Kipf & Welling's GCN (and SAVN's scene-priors GCN).
        bound = math.sqrt(6.0 / (self.weight.shape[0] + self.weight.shape[1]))
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def project(self, x: th.Tensor, static: th.Tensor | None = None) -> th.Tensor:
        """``X W`` for ``X = [x || static]``: ``(B, |V|, in) -> (B, |V|, out)``.

        :param x: ``(B, |V|, in_features)`` per-sample features.
        :param static: ``(|V|, static_features)`` features shared by all samples, or None.
        """
        if self.in_features:
            h = x @ self.weight[: self.in_features]
        else:
            h = x.new_zeros((*x.shape[:-1], self.out_features))
        if self.static_features:
            if static is None:
                raise ValueError("this layer was built with static_features but got none")
            # (|V|, out) broadcasts over the batch: X W = X_dyn W_dyn + X_static W_static.
            h = h + static @ self.weight[self.in_features :]
        return h

    def propagate(self, h: th.Tensor, adjacency: th.Tensor) -> th.Tensor:
        """``act(B_hat h + b)`` for already projected ``h`` ``(B, |V|, out)``."""
        # (|V|, |V|) @ (B, |V|, F): one broadcast matmul for the whole batch.
        return self.activate(adjacency @ h)

    def activate(self, z: th.Tensor) -> th.Tensor:
        """``act(z + b)`` for already propagated ``z = B_hat X W``."""
        if self.bias is not None:
            z = z + self.bias
        return th.relu(z) if self.activation else z

    def forward(
        self, x: th.Tensor, adjacency: th.Tensor, static: th.Tensor | None = None
    ) -> th.Tensor:
        """:param x: ``(B, |V|, in_features)``.
        :param adjacency: ``(|V|, |V|)`` normalised adjacency.
        :param static: ``(|V|, static_features)`` or None.
        :return: ``(B, |V|, out_features)``.
        """
        # Projecting before propagating is cheaper when out_features < in_features, and the
        # product is associative, so the result is the same B_hat X W.
        return self.propagate(self.project(x, static), adjacency)

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, static_features={self.static_features}, "
            f"out_features={self.out_features}, activation={self.activation}"
        )


class GCN(nn.Module):
    """A stack of :class:`GraphConvolution` layers on one fixed graph, ReLU after every layer
    (Eq. 1 applies ``f = ReLU`` at each layer, the last included).

    :param adjacency: ``(|V|, |V|)`` *normalised* adjacency, e.g.
        :meth:`affnav_sb3.graph.omg.OMGraph.normalized_adjacency`.
    :param in_features: per-sample node feature width.
    :param widths: output width of each layer; three layers in the paper.
    :param static_features: width of the constant per-node features (see
        :class:`GraphConvolution`); only the first layer takes them.
    """

    def __init__(
        self,
        adjacency: np.ndarray | th.Tensor,
        in_features: int,
        widths: Sequence[int] = GCN_PRESETS["cpu"],
        static_features: int = 0,
    ) -> None:
        super().__init__()
        adj = th.as_tensor(np.asarray(adjacency, dtype=np.float32))
        if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
            raise ValueError(f"adjacency must be square, got shape {tuple(adj.shape)}")
        if not widths:
            raise ValueError("GCN needs at least one layer width")
        self.register_buffer("adjacency", adj)
        dims = [in_features, *widths]
        self.layers = nn.ModuleList(
            GraphConvolution(dims[i], dims[i + 1], static_features if i == 0 else 0)
            for i in range(len(widths))
        )

    @property
    def n_nodes(self) -> int:
        return int(self.adjacency.shape[0])

    @property
    def out_features(self) -> int:
        return self.layers[-1].out_features

    def forward(self, x: th.Tensor, static: th.Tensor | None = None) -> th.Tensor:
        """:param x: ``(B, |V|, in_features)`` per-sample node features.
        :param static: ``(|V|, static_features)`` node features shared by every sample.
        :return: ``(B, |V|, widths[-1])``.
        """
        if x.ndim != 3 or x.shape[1] != self.n_nodes:
            raise ValueError(f"expected (B, {self.n_nodes}, F) node features, got {tuple(x.shape)}")
        return self.forward_projected(self.layers[0].project(x, static))

    def forward_projected(self, h0: th.Tensor) -> th.Tensor:
        """Run the network from the first layer's projection ``X W^0`` ``(B, |V|, widths[0])``.

        For callers whose node features have structure that makes ``X W^0`` cheaper to build
        directly (zero rows, rank-one rows) than by a dense product; the result is identical.
        """
        return self.forward_propagated(self.adjacency @ h0)

    def forward_propagated(self, z0: th.Tensor) -> th.Tensor:
        """Run the network from the first layer's propagated product ``B_hat X W^0`` ``(B, |V|,
        widths[0])``, before its bias and activation: for callers that can build it from the
        structure of ``X`` (see :meth:`forward_projected`)."""
        h = self.layers[0].activate(z0)
        for layer in self.layers[1:]:
            h = layer(h, self.adjacency)
        return h

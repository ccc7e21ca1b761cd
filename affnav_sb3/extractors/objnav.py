"""The OBJNAVIGATION baseline (paper §4.2) as a Stable-Baselines3 features extractor.

OBJNAVIGATION is Yang et al. 2018, "Visual Semantic Navigation using Scene Priors": a GCN over
a prior knowledge graph of object types, whose output joins the navigation policy's image and
target embeddings. The reference implementation is ``models/gcn.py`` of allenai/savn; this
module follows it, with our paper's change ("we augment this baseline by replacing target
information and supervision reward"): the target is the affordance phrase, through the same
semantic branch as BASELINE and OMG.

Per observation:

1. BASELINE (:class:`BaselineFeatures`, shared with :mod:`~affnav_sb3.extractors.intexp`): the
   generic frozen encoder's last conv map through :class:`~affnav_sb3.extractors.heads.ConvMapHead`
   (two 1x1 convs, FC), and the semantic branch (the affordance's word vectors, FC 512), exactly
   as :class:`~affnav_sb3.extractors.omg.OMGExtractor` builds them.
2. The scene-prior graph:

   - nodes: one per object type that the generic encoder outputs (its checkpoint's
     ``manipulations`` field names them). SAVN's nodes are 83 AI2-THOR types that its
     ImageNet ResNet does not output, so SAVN feeds every node the whole 1000-class score
     vector; our encoder is trained on exactly the node types, so each node can read its own
     score;
   - adjacency: the prior relation graph ``A`` (built from the training scenes by
     :func:`affnav_sb3.dataset.object_prior.object_prior`, standing in for SAVN's Visual
     Genome matrix), normalised ``D^-1/2 (A + I) D^-1/2`` (Kipf & Welling). It is a constant
     buffer, not a parameter: SAVN wraps it in ``nn.Parameter``, but Yang et al. describe a fixed
     prior, and a trainable dense ``A`` would be a different model;
   - node features: ``[score_v -> Linear(1 -> 512) || word_v -> Linear(d -> 512)]``, where
     ``score_v = sigmoid(logit_v)`` is the encoder's score for type ``v`` in this frame (SAVN:
     ``sigmoid`` of the ResNet's 1000 class scores, ``Linear(1000 -> 512)``).
     ``score_input="all"`` gives SAVN's literal wiring instead: the whole score vector through
     ``Linear(|V| -> 512)``, the same visual part for every node;
   - three GCN layers ``H <- ReLU(B_hat H W)``, widths 1024 -> 1024 -> 1 (SAVN's ``W0``-``W2``),
     with :class:`~affnav_sb3.graph.gcn.GCN` (its layers add a bias after propagation, which
     SAVN's do not; nothing else differs). These are the ``paper`` preset; the default ``cpu``
     preset keeps the shape at 32 + 32 -> 64 -> 64 -> 1 (see :data:`OBJNAV_PRESETS`), as OMG
     defaults to its ``cpu`` GCN;
   - the ``|V|`` final values through ``Linear(|V| -> 512)`` (SAVN's ``final_mapping``).

3. ``[rgb || semantic || graph]`` -> the shared FC 512 + ReLU (the A3C hidden layer, as in
   OMG; train with ``net_arch=[]``, see :func:`objnav_policy_kwargs`).

The first GCN layer is built from its structure, as OMG does: the per-sample part of every
node's input is one number, so ``H^0 W^0 = s (x) (w W_top) + [b W_top + E W_bot]``, a rank-one
update of a per-call constant, instead of a ``(B, |V|, 1024) x (1024, 1024)`` product.

The encoder's outputs are the fixed set of :func:`~affnav_sb3.extractors.frozen.resnet_outputs`
(with OMG's RoI stage 2), so ObjNav, INTEXP, BASELINE and OMG all read one feature table for a
given encoder checkpoint.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from affnav_sb3.extractors.frozen import (
    FrozenFeatures,
    FrozenModule,
    frozen_network,
    network_spec,
    resnet_outputs,
)
from affnav_sb3.extractors.heads import ConvMapHead, add_semantic_branch, semantic_input
from affnav_sb3.extractors.omg import _check_graph_matches, _check_space
from affnav_sb3.graph.gcn import GCN
from affnav_sb3.graph.omg import OMGraph
from affnav_sb3.perception.manipulation import CPU_WIDTH

__all__ = [
    "ENCODER_STAGE",
    "OBJNAV_PRESETS",
    "SCORE_INPUTS",
    "BaselineFeatures",
    "ObjNavExtractor",
    "normalized_prior",
    "objnav_policy_kwargs",
]

#: The ResNet stage of the encoder's ``stage_map`` output: OMG's default ``appearance_stage``.
#: Unused here, but part of the encoder's output set, so the table key matches OMG's.
ENCODER_STAGE = 2
#: ``paper``: SAVN's widths (node features 512 + 512, GCN 1024 -> 1024 -> 1). ``cpu`` (the
#: default, as OMG's ``gcn_preset``): the same shape at the width of OMG's ``cpu`` GCN preset
#: (64, 64, ...). Measured on this project's 2-core machine, 1 torch thread, 85 object types,
#: a batch of 60: ``paper`` takes 0.33 s per forward pass with the frozen outputs given
#: (5 ms per observation, most of it the 1024 x 1024 layer on 85 nodes), ``cpu`` 0.014 s.
OBJNAV_PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(node_dim=512, gcn_widths=(1024, 1024, 1)),
    "cpu": dict(node_dim=32, gcn_widths=(64, 64, 1)),
}
#: ``type``: each node reads its own type's score through ``Linear(1 -> node_dim)``;
#: ``all``: every node reads the whole score vector through ``Linear(|V| -> node_dim)`` (SAVN).
SCORE_INPUTS = ("type", "all")


def normalized_prior(prior: np.ndarray | Sequence[Sequence[float]], n: int) -> np.ndarray:
    """``D^-1/2 (A + I) D^-1/2`` of a prior adjacency ``A`` ``(n, n)`` (its diagonal ignored).

    :param prior: symmetric, finite, non-negative ``(n, n)`` relation weights.
    :param n: the number of object types (nodes) it must cover.
    """
    a = np.array(prior, dtype=np.float64)
    if a.shape != (n, n):
        raise ValueError(f"prior has shape {a.shape}, expected ({n}, {n}) for {n} object types")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError("prior must be finite and non-negative")
    if not np.allclose(a, a.T):
        raise ValueError("prior must be symmetric (a relation between two object types)")
    np.fill_diagonal(a, 0.0)  # the self-loops are the I below, whatever the input's diagonal
    a += np.eye(n)
    d = 1.0 / np.sqrt(a.sum(1))  # >= 1 thanks to the self-loop: never a division by zero
    return (a * d[:, None] * d[None, :]).astype(np.float32)


class BaselineFeatures(FrozenFeatures, BaseFeaturesExtractor):
    """The paper's BASELINE parts (generic frozen encoder -> ConvMapHead, semantic branch, shared
    FC), for extractors that add a stream to them. Subclasses build their own parts between
    :meth:`_init_baseline` and :meth:`_init_frozen`/:meth:`_finish`, and return them from
    :meth:`extra_parts`. The semantic branch and the RGB head are built as in
    :class:`~affnav_sb3.extractors.omg.OMGExtractor`, so BASELINE means one thing everywhere."""

    frame_only_through_frozen = True  # every stream reads frozen outputs, none the frame

    def _init_baseline(
        self,
        observation_space: spaces.Dict,
        graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
        rgb_key: str,
        affordance_key: str,
        detections_key: str,
        phrase_vectors: np.ndarray | Sequence[Any] | None,
        semantic_dim: int,
    ) -> OMGraph:
        """Check the space against the graph and build the semantic branch; return the graph."""
        if not isinstance(observation_space, spaces.Dict):
            raise ValueError(
                f"{type(self).__name__} needs a Dict observation space, got "
                f"{type(observation_space).__name__}"
            )
        _check_space(observation_space, rgb_key, affordance_key, detections_key)
        g = OMGraph.coerce(graph)
        _check_graph_matches(g, observation_space, affordance_key, detections_key)
        self.rgb_key, self.affordance_key, self.detections_key = (
            rgb_key,
            affordance_key,
            detections_key,
        )
        self.n_manipulations, self.n_targets = g.n_manipulations, g.n_targets
        self.graph_sha256 = g.sha256
        self.image_shape = tuple(int(s) for s in observation_space[rgb_key].shape)
        add_semantic_branch(self, g, phrase_vectors, semantic_dim)
        return g

    @staticmethod
    def _frozen_encoder(
        spec: str | os.PathLike[str] | Mapping[str, Any] | None,
        n_outputs: int,
        width: float,
        seed: int,
    ) -> tuple[FrozenModule, bool]:
        """The generic encoder, built as OMG builds it (BN folded, so the weights and hence the
        table key are the same)."""
        encoder, pending = frozen_network(spec, n_outputs, width, seed)
        return FrozenModule(encoder.for_inference()), pending

    def _finish(self, observation_space: spaces.Dict, rgb_dim: int, hidden_dim: int | None) -> None:
        """Build the RGB head and the shared FC; sizes come from one forward pass."""
        self.rgb = ConvMapHead(self.frozen_layouts["encoder"]["map"], rgb_dim)
        self.register_load_state_dict_post_hook(self._weights_loaded)
        with th.no_grad():
            sample = {
                k: th.as_tensor(np.asarray(v))[None] for k, v in observation_space.sample().items()
            }
            was_pending, self._weights_pending = self._weights_pending, False
            fused = self.fuse(preprocess_obs(sample, observation_space))  # type: ignore[arg-type]
            self._weights_pending = was_pending
        self.clear_frozen_caches()  # the random sample is no observation
        self.fused_dim = int(fused.shape[1])
        if hidden_dim:
            self.hidden: nn.Module = nn.Sequential(nn.Linear(self.fused_dim, hidden_dim), nn.ReLU())
            self._features_dim = int(hidden_dim)
        else:
            self.hidden = nn.Identity()
            self._features_dim = self.fused_dim

    # ------------------------------------------------------------------------------ parts
    def network_outputs(self, name: str, rgb: th.Tensor) -> dict[str, th.Tensor]:
        """The encoder's :func:`~affnav_sb3.extractors.frozen.resnet_outputs` on frames
        ``(B, 3, H, W)`` in [0, 1]: the RGB head reads ``map``, ObjNav's graph ``logits``."""
        if name != "encoder":
            raise KeyError(f"no frozen network {name!r}")
        with th.no_grad():
            out = resnet_outputs(self.frozen_networks[name].module, rgb, ENCODER_STAGE)
        # Contiguous NCHW, so table rows, cached rows and fresh rows all give the same results.
        return {k: v.contiguous() for k, v in out.items()}

    def network_config(self, name: str) -> Any:
        # OMG's config of the same network: equal keys, so the encoder table is shared.
        return {"stage": ENCODER_STAGE} if name == "encoder" else None

    def phrase(self, obs: Mapping[str, th.Tensor]) -> th.Tensor:
        """The semantic branch's input ``(B, d)`` from the affordance one-hots (as OMG)."""
        aff = obs[self.affordance_key]
        return semantic_input(self, aff[:, : self.n_manipulations], aff[:, self.n_manipulations :])

    def extra_parts(
        self, obs: Mapping[str, th.Tensor], frozen: dict[str, dict[str, th.Tensor]]
    ) -> list[th.Tensor]:
        """The subclass's own outputs ``[(B, d_k), ...]``, concatenated after BASELINE's."""
        return []

    def fuse(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """The concatenated branch outputs before the shared hidden layer ``(B, fused_dim)``."""
        frozen = self.frozen_outputs(obs, self.rgb_key)
        parts = [self.rgb(frozen["encoder"]["map"]), self.semantic(self.phrase(obs))]
        return th.cat(parts + self.extra_parts(obs, frozen), dim=1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return self.hidden(self.fuse(observations))


class ObjNavExtractor(BaselineFeatures):
    """OBJNAVIGATION features (see the module docstring). All arguments are plain data, because
    SB3 pickles ``policy_kwargs`` into ``model.zip`` and calls this constructor again on load.

    :param observation_space: the AffNav Dict space (``rgb``, ``affordance``, ``detections``,
        optionally ``frame_index``), as for :class:`~affnav_sb3.extractors.omg.OMGExtractor`.
    :param graph: the OMG graph (an ``OMGraph``, its dict or its JSON path): only its node word
        vectors are read, for the semantic branch, and its sizes are checked against the space.
    :param encoder_path: the generic frozen encoder (object types; ``train_encoder``): a path, a
        :func:`~affnav_sb3.extractors.frozen.network_spec` dict, or None (untrained, seeded,
        with ``len(object_types)`` outputs).
    :param prior: the ``(n, n)`` prior relation matrix over the object types (nested list or
        array; :func:`affnav_sb3.dataset.object_prior.object_prior`). Required.
    :param object_types: the node names; default the encoder's output names. Required for an
        untrained encoder; when both are given they must agree.
    :param word_vectors: ``(n, d)`` word vector of every object type, in node order (e.g.
        ``load_word_vectors().phrases(object_types)``). Required: the extractor reads no files.
    :param preset: key of :data:`OBJNAV_PRESETS`: ``cpu`` (default, as OMG) or ``paper`` (SAVN's
        widths).
    :param node_dim: width of each half of a node's input (512 in SAVN); overrides the preset.
    :param gcn_widths: the GCN's layer widths (1024, 1024, 1 in SAVN); overrides the preset. The
        last width is the per-node output; the readout reads ``|V| * gcn_widths[-1]`` values.
    :param score_input: one of :data:`SCORE_INPUTS`.
    :param graph_dim: output of the readout ``Linear(|V| -> graph_dim)`` (512 in SAVN).
    :param semantic_dim: output of the semantic branch (512).
    :param rgb_dim: output of the RGB head (512).
    :param hidden_dim: the shared FC + ReLU (512); None leaves it out.
    :param phrase_vectors: optional ``(n_manipulations, n_targets, d)`` whole-phrase vectors of the
        semantic branch (as OMG).
    :param encoder_width: width of the untrained encoder.
    :param encoder_seed: its seed (1: OMG's default untrained encoder seed, ``classifier_seed+1``).
    :param cache_size: frames whose frozen outputs are memoised when computed from frames.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
        encoder_path: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        prior: np.ndarray | Sequence[Sequence[float]] | None = None,
        object_types: Sequence[str] | None = None,
        word_vectors: np.ndarray | Sequence[Sequence[float]] | None = None,
        preset: str = "cpu",
        node_dim: int | None = None,
        gcn_widths: Sequence[int] | None = None,
        score_input: str = "type",
        graph_dim: int = 512,
        rgb_key: str = "rgb",
        affordance_key: str = "affordance",
        detections_key: str = "detections",
        semantic_dim: int = 512,
        rgb_dim: int = 512,
        hidden_dim: int | None = 512,
        phrase_vectors: np.ndarray | Sequence[Any] | None = None,
        encoder_width: float = CPU_WIDTH,
        encoder_seed: int = 1,
        cache_size: int = 1024,
    ) -> None:
        super().__init__(observation_space, features_dim=1)  # the real size is set below
        self._init_baseline(
            observation_space,
            graph,
            rgb_key,
            affordance_key,
            detections_key,
            phrase_vectors,
            semantic_dim,
        )
        if preset not in OBJNAV_PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose from {list(OBJNAV_PRESETS)}")
        if score_input not in SCORE_INPUTS:
            raise ValueError(f"score_input must be one of {SCORE_INPUTS}, got {score_input!r}")
        node_dim = int(node_dim or OBJNAV_PRESETS[preset]["node_dim"])
        widths = tuple(int(w) for w in (gcn_widths or OBJNAV_PRESETS[preset]["gcn_widths"]))
        if node_dim < 1 or not widths or min(widths) < 1:
            raise ValueError(f"node_dim and gcn_widths must be positive, got {node_dim}, {widths}")
        self.score_input = score_input

        # --- the nodes: the encoder's object types ---------------------------------------
        types = self._object_types(encoder_path, object_types)
        self.object_types = types
        n = len(types)
        if prior is None:
            raise ValueError(
                "ObjNavExtractor needs prior=(n, n) object relations, e.g. "
                "affnav_sb3.dataset.object_prior.object_prior(dataset, object_types)"
            )
        adjacency = normalized_prior(prior, n)
        if word_vectors is None:
            raise ValueError(
                "ObjNavExtractor needs word_vectors=(n, d), e.g. "
                "load_word_vectors().phrases(object_types)"
            )
        wv = th.as_tensor(np.asarray(word_vectors, dtype=np.float32))
        if wv.ndim != 2 or wv.shape[0] != n:
            raise ValueError(
                f"word_vectors has shape {tuple(wv.shape)}, expected ({n}, d) for {n} object types"
            )
        if not th.isfinite(wv).all():
            raise ValueError("word_vectors must be finite")
        self.register_buffer("type_vectors", wv)

        # --- the frozen encoder ------------------------------------------------------------
        encoder, pending = self._frozen_encoder(encoder_path, n, encoder_width, encoder_seed)
        if encoder.module.n_manipulations != n:
            raise ValueError(
                f"{n} object types but the encoder has {encoder.module.n_manipulations} outputs"
            )
        self.encoder = encoder
        self._init_frozen({"encoder": encoder}, self.image_shape, cache_size)
        self._weights_pending = pending

        # --- the scene-prior GCN ----------------------------------------------------------
        score_in = 1 if score_input == "type" else n
        self.score_embed = nn.Linear(score_in, node_dim)  # SAVN's get_class_embed
        self.word_embed = nn.Linear(int(wv.shape[1]), node_dim)  # SAVN's get_word_embed
        self.gcn = GCN(adjacency, in_features=node_dim, widths=widths, static_features=node_dim)
        self.readout = nn.Linear(n * widths[-1], graph_dim)  # SAVN's final_mapping
        self._finish(observation_space, rgb_dim, hidden_dim)

    @staticmethod
    def _object_types(
        encoder_path: str | os.PathLike[str] | Mapping[str, Any] | None,
        object_types: Sequence[str] | None,
    ) -> list[str]:
        spec: Mapping[str, Any] | None = None
        if isinstance(encoder_path, Mapping):
            spec = encoder_path
        elif encoder_path is not None:
            if not os.path.isfile(encoder_path):
                raise FileNotFoundError(
                    f"frozen network checkpoint not found: {encoder_path}; train it with python "
                    "-m affnav_sb3.perception.train_encoder, or pass None"
                )
            spec = network_spec(encoder_path)
        labels = None if spec is None else spec.get("labels")
        if spec is not None and spec.get("task", "object_types") != "object_types":
            raise ValueError(
                f"encoder_path is a {spec.get('task')!r} network; ObjNav's nodes are the generic "
                "encoder's object types (python -m affnav_sb3.perception.train_encoder)"
            )
        if object_types is not None:
            types = [str(t) for t in object_types]
            if labels is not None and list(labels) != types:
                raise ValueError(
                    f"object_types ({len(types)}) do not match the encoder's {len(labels)} "
                    "output names; leave object_types out to use the encoder's"
                )
        elif labels is not None:
            types = [str(t) for t in labels]
        else:
            raise ValueError(
                "ObjNavExtractor needs object_types=[...] when the encoder has no output names "
                "(an untrained encoder)"
            )
        if not types or len(set(types)) != len(types):
            raise ValueError(f"object_types must be non-empty and unique, got {types}")
        return types

    @property
    def n_nodes(self) -> int:
        return len(self.object_types)

    def gcn_output(self, logits: th.Tensor) -> th.Tensor:
        """Final node values ``(B, |V|, gcn_widths[-1])`` from the encoder's logits ``(B, |V|)``.

        Equal to ``self.gcn(score_embed(s), static=word_embed(E))`` with ``s`` the scores laid
        out per node, built from the structure of the first layer's input (module docstring).
        """
        scores = th.sigmoid(logits)
        w0 = self.gcn.layers[0].weight
        node_dim = self.score_embed.out_features
        w_top, w_bot = w0[:node_dim], w0[node_dim:]
        word = self.word_embed(self.type_vectors) @ w_bot  # (|V|, F1), same for every sample
        if self.score_input == "type":
            # (s_v w + b) W_top = s_v (w W_top) + b W_top: per node, one number times one row.
            u = self.score_embed.weight[:, 0] @ w_top  # (F1,)
            static = word + self.score_embed.bias @ w_top
            h0 = scores[:, :, None] * u + static
        else:
            # SAVN: one visual vector for every node.
            h0 = (self.score_embed(scores) @ w_top)[:, None, :] + word
        return self.gcn.forward_projected(h0)

    def extra_parts(
        self, obs: Mapping[str, th.Tensor], frozen: dict[str, dict[str, th.Tensor]]
    ) -> list[th.Tensor]:
        h = self.gcn_output(frozen["encoder"]["logits"])
        return [self.readout(h.flatten(1))]


def objnav_policy_kwargs(
    graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
    encoder_path: str | os.PathLike[str] | None,
    prior: np.ndarray | Sequence[Sequence[float]],
    object_types: Sequence[str] | None = None,
    word_vectors: np.ndarray | Sequence[Sequence[float]] | None = None,
    preset: str = "cpu",
    ortho_init: bool = False,
    **extractor_kwargs: Any,
) -> dict[str, Any]:
    """``policy_kwargs`` for A2C/PPO ``"MultiInputPolicy"`` with OBJNAVIGATION, set up as
    :func:`~affnav_sb3.extractors.omg.omg_policy_kwargs` (``net_arch=[]``: the extractor ends
    in the shared FC 512; one shared extractor; ``ortho_init=False``; the encoder as a
    ``network_spec`` so that the saved model records its SHA-256 and loads without the file).

    :param graph: the dataset's OMG graph (semantic branch, sizes).
    :param encoder_path: the generic encoder's checkpoint (None: untrained; then
        ``object_types`` is required).
    :param prior: ``(n, n)`` relations, e.g. ``object_prior(dataset, object_types)``.
    :param object_types: node names; default the encoder checkpoint's output names.
    :param word_vectors: ``(n, d)``; default the shipped table's ``phrases(object_types)``.
    :param preset: key of :data:`OBJNAV_PRESETS`.
    :param extractor_kwargs: any other :class:`ObjNavExtractor` argument.
    """
    spec = None if encoder_path is None else network_spec(encoder_path)
    types = ObjNavExtractor._object_types(spec, object_types)
    if word_vectors is None:
        from affnav_sb3.perception.embeddings import load_word_vectors

        word_vectors = load_word_vectors().phrases(types)
    kwargs: dict[str, Any] = dict(
        graph=OMGraph.coerce(graph),
        encoder_path=spec,
        prior=np.asarray(prior, dtype=np.float32),
        object_types=types,
        word_vectors=np.asarray(word_vectors, dtype=np.float32),
        preset=preset,
    )
    kwargs.update(extractor_kwargs)
    return dict(
        features_extractor_class=ObjNavExtractor,
        features_extractor_kwargs=kwargs,
        net_arch=[],
        share_features_extractor=True,
        ortho_init=ortho_init,
    )

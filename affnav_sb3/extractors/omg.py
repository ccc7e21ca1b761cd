"""The Object-to-Manipulation Graph as a Stable-Baselines3 features extractor (paper §3.1-3.2).

Per observation:

1. Two *frozen* networks, as in the paper: the manipulation classifier F_Mani (ResNet-18) gives
   its penultimate features ``A_hat``, the probabilities ``P = sigmoid(logits)`` and its stage
   feature maps; the generic visual encoder (the paper's ImageNet ResNet-18, here trained on
   object types only) gives the RGB branch's conv map. Their outputs are read from an offline
   feature table when one is attached, else computed (:mod:`affnav_sb3.extractors.frozen`).
2. Node features (§3.1 (2)), zero-padded to one width so that all nodes share ``W^0``:

   - manipulation node ``i``: ``A_hat * P_i``  || word vector;
   - tool node ``t``: detection row (conf, x1, y1, x2, y2) || appearance || word vector, where
     the appearance is a stage-2 feature map average-pooled over the detected box (RoI
     pooling), put through a learned linear map; all zeros when the tool is not detected;
   - target node: zeros || word vector (targets are never detected, to avoid the bias the
     paper describes).

3. Three GCN layers ``H^{l+1} = ReLU(B_hat H^l W^l)`` on the constant graph (§3.1 (3)).
4. Outputs, concatenated:

   - RGB branch (always): by default the paper's BASELINE encoder, i.e. the generic frozen
     encoder's last conv map -> two 1x1 convs -> FC (§4.2; "Ours (RGB) ... is the same as
     BASELINE"); ``rgb_branch="classifier"`` reads the manipulation classifier's map instead,
     ``"cnn"`` a small trainable CNN;
   - semantic branch (always): the affordance phrase's word vectors -> FC -> 512;
   - graph embedding (``use_graph``): every node's final vector reduced to one number by a
     learned linear map -> ``|V|`` values;
   - affordance embedding (``use_affordance``): the final vectors of the affordance's
     manipulation node and target node.

   With ``branch_norm`` each of these parts is LayerNorm-ed before the concatenation (an
   ablation: the frozen inputs are not normalised, and at initialisation the RGB branch
   carries most of the fused layer's input variance).

5. One shared FC 512 + ReLU: the hidden layer of the paper's A3C (§4.1). It lives here, at the
   end of the extractor, because SB3's ``ActorCriticPolicy`` shares only the extractor between
   actor and critic: ``net_arch=[512]`` would give the policy and the value *separate* 512-unit
   layers, unlike the paper. Train with ``net_arch=[]`` (see :func:`omg_policy_kwargs`), which
   puts the action and value heads straight on this shared layer.

The graph is constant: only node features change per observation. Everything is batched; there
is no Python loop over the batch or the nodes. Frozen outputs computed from frames are memoised
per frame (:class:`FrozenOutputCache`), because on-policy algorithms evaluate every observation
again in their update; with a feature table nothing frozen runs at all.

Robust to ``ortho_init=True``: SB3 then re-initialises every ``nn.Linear``/``nn.Conv2d`` in the
extractor. The GCN holds bare parameters (untouched), and the frozen classifier sits in a
:class:`FrozenModule`, which ``apply`` does not enter and which stays in eval mode, so its
weights and BatchNorm statistics never change. :func:`omg_policy_kwargs` still defaults to
``ortho_init=False`` so that the trainable layers keep this module's own initialisation.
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
from torch.nn import functional as F

from affnav_sb3.extractors.frozen import (
    FrozenFeatures,
    FrozenModule,
    FrozenOutputCache,
    frozen_network,
    network_spec,
    resnet_outputs,
)
from affnav_sb3.extractors.heads import (
    ConvMapHead,
    NatureCNN,
    add_semantic_branch,
    roi_average_pool,
    semantic_input,
)
from affnav_sb3.graph.gcn import GCN, GCN_PRESETS
from affnav_sb3.graph.omg import OMGraph
from affnav_sb3.perception.manipulation import CPU_WIDTH

__all__ = [
    "ABLATIONS",
    "ADJACENCIES",
    "RGB_BRANCHES",
    "ConvMapHead",
    "FrozenModule",
    "FrozenOutputCache",
    "NatureCNN",
    "OMGExtractor",
    "omg_policy_kwargs",
    "roi_average_pool",
]

#: The paper's ablations (§4.3, Table 3) as extractor kwargs. The RGB and semantic branches are
#: always on, so ``rgb`` is the BASELINE architecture.
ABLATIONS: dict[str, dict[str, bool]] = {
    "rgb": dict(use_graph=False, use_affordance=False),
    "graph": dict(use_graph=True, use_affordance=False),
    "affor": dict(use_graph=False, use_affordance=True),
    "all": dict(use_graph=True, use_affordance=True),
}

DETECTION_WIDTH = 5  # confidence, x1, y1, x2, y2
#: ``encoder``: the generic frozen encoder's last conv map (the paper's BASELINE, its ImageNet
#: ResNet-18); ``classifier``: the manipulation classifier's map instead (the wiring before the
#: generic encoder existed, kept to measure the difference); ``cnn``: a trainable Nature CNN.
RGB_BRANCHES = ("encoder", "classifier", "cnn")
#: The GCN's ``B`` (§3.1-3.2): ``binary`` is Eq. (1)'s "binary adjacency matrix B" (the
#: default); ``cooccurrence`` puts §3.1's normalised co-occurrence counts on the
#: manipulation--tool edges instead (target--tool edges stay 0/1, as the paper defines them).
ADJACENCIES = ("binary", "cooccurrence")


def _check_space(
    observation_space: spaces.Space, rgb_key: str, affordance_key: str, detections_key: str
) -> None:
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"OMGExtractor needs a Dict observation space, got {type(observation_space).__name__}"
        )
    for key in (rgb_key, affordance_key, detections_key):
        if key not in observation_space.spaces:
            raise ValueError(
                f"observation space has no {key!r} entry (keys: {list(observation_space.spaces)})"
            )
    rgb = observation_space[rgb_key]
    if not isinstance(rgb, spaces.Box) or len(rgb.shape) != 3 or rgb.shape[0] != 3:
        raise ValueError(f"{rgb_key!r} must be a (3, H, W) Box, got {rgb}")
    if not isinstance(observation_space[affordance_key], spaces.MultiDiscrete):
        raise ValueError(f"{affordance_key!r} must be MultiDiscrete([n_manipulations, n_targets])")


def _check_graph_matches(
    g: OMGraph, observation_space: spaces.Dict, affordance_key: str, detections_key: str
) -> None:
    nvec = np.asarray(observation_space[affordance_key].nvec).reshape(-1)
    if nvec.shape[0] != 2:
        raise ValueError(f"{affordance_key!r} must have 2 entries, got nvec {nvec.tolist()}")
    if int(nvec[0]) != g.n_manipulations:
        raise ValueError(
            f"graph has {g.n_manipulations} manipulations but {affordance_key!r} has "
            f"{int(nvec[0])} manipulation values"
        )
    if int(nvec[1]) != g.n_targets:
        raise ValueError(
            f"graph has {g.n_targets} targets but {affordance_key!r} has {int(nvec[1])} "
            "target values"
        )
    shape = tuple(observation_space[detections_key].shape)
    if shape != (g.n_tools, DETECTION_WIDTH):
        rows = shape[0] if shape else 0
        raise ValueError(
            f"graph has {g.n_tools} tools but {detections_key!r} has {rows} rows "
            f"(shape {shape}, expected ({g.n_tools}, {DETECTION_WIDTH}))"
        )


class OMGExtractor(FrozenFeatures, BaseFeaturesExtractor):
    """Object-to-Manipulation Graph features for SB3 policies (see the module docstring).

    All constructor arguments are plain data, because SB3 pickles ``policy_kwargs`` into
    ``model.zip`` and calls this constructor again on load.

    :param observation_space: Dict with ``rgb`` (Box uint8 (3, H, W)), ``affordance``
        (MultiDiscrete([n_manipulations, n_targets])) and ``detections`` (Box float32
        (n_tools, 5)); the key names are arguments below.
    :param graph: an :class:`~affnav_sb3.graph.omg.OMGraph`, its ``to_dict()`` form, or a path to
        its JSON file. Node order must match the observation: manipulations = affordance index 0,
        targets = affordance index 1, tools = detection rows.
    :param classifier_path: the manipulation classifier F_Mani, frozen: a checkpoint path, or
        its :func:`~affnav_sb3.extractors.frozen.network_spec` (what
        :func:`omg_policy_kwargs` passes, so that a saved model loads without the file: the
        weights travel in the zip). If None, an untrained classifier (seeded by
        ``classifier_seed``, width ``classifier_width``) is frozen instead: a fixed
        random-feature network for toy envs and the ``--classifier none`` ablation.
    :param encoder_path: the generic frozen visual encoder of the RGB branch (the paper's
        ImageNet ResNet-18; here trained on object types, see
        :mod:`affnav_sb3.perception.train_encoder`), as a path, a spec or None (untrained).
    :param gcn_preset: key of :data:`~affnav_sb3.graph.gcn.GCN_PRESETS` (``"cpu"``/``"paper"``).
    :param gcn_widths: explicit GCN layer widths, overriding ``gcn_preset``.
    :param use_graph: include the ``|V|``-dim graph embedding.
    :param use_affordance: include the affordance embedding (manipulation + target node).
    :param rgb_branch: one of :data:`RGB_BRANCHES`: the BASELINE head on the generic encoder's
        map (``encoder``, the paper's), on the manipulation classifier's map (``classifier``),
        or a trainable CNN (``cnn``).
    :param appearance_dim: width of the learned projection of a tool's RoI-pooled features.
    :param appearance_stage: ResNet stage (1-4) whose feature map is RoI-pooled.
    :param semantic_dim: output of the semantic branch (512 in the paper).
    :param rgb_dim: output of the RGB branch.
    :param hidden_dim: the shared FC + ReLU at the end (512 in the paper); None leaves it out and
        makes ``features_dim`` the raw concatenation.
    :param phrase_vectors: optional ``(n_manipulations, n_targets, d)`` table of whole-phrase
        vectors ("heat bread") for the semantic branch; by default the branch reads the
        manipulation's and the target's node word vectors, concatenated.
    :param classifier_width: width of the untrained networks used when no checkpoint is given.
    :param classifier_seed: their seed (the encoder's is this + 1).
    :param classifier_cache_size: frames whose frozen outputs are memoised when they are
        computed from frames (see :class:`FrozenOutputCache`); 0 turns the cache off. With a
        feature table attached (:meth:`attach_feature_table`) nothing is computed.
    :param adjacency: one of :data:`ADJACENCIES`, the GCN's ``B``.
    :param branch_norm: LayerNorm each fused part (an ablation; off in the paper).
    :param calibration: ``{"scale": [...], "bias": [...]}``, one entry per manipulation: the
        manipulation nodes read ``P = sigmoid(scale * logit + bias)`` (Platt scaling fitted on
        val frames, :mod:`affnav_sb3.perception.calibration`); None: the classifier's raw P.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
        classifier_path: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        encoder_path: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        gcn_preset: str = "cpu",
        gcn_widths: Sequence[int] | None = None,
        use_graph: bool = True,
        use_affordance: bool = True,
        rgb_key: str = "rgb",
        affordance_key: str = "affordance",
        detections_key: str = "detections",
        rgb_branch: str = "encoder",
        appearance_dim: int = 64,
        appearance_stage: int = 2,
        semantic_dim: int = 512,
        rgb_dim: int = 512,
        hidden_dim: int | None = 512,
        phrase_vectors: np.ndarray | Sequence[Any] | None = None,
        classifier_width: float = CPU_WIDTH,
        classifier_seed: int = 0,
        classifier_cache_size: int = 1024,
        adjacency: str = "binary",
        branch_norm: bool = False,
        calibration: Mapping[str, Sequence[float]] | None = None,
    ) -> None:
        super().__init__(observation_space, features_dim=1)  # the real size is set below
        _check_space(observation_space, rgb_key, affordance_key, detections_key)
        g = OMGraph.coerce(graph)
        _check_graph_matches(g, observation_space, affordance_key, detections_key)
        if rgb_branch not in RGB_BRANCHES:
            raise ValueError(f"rgb_branch must be one of {RGB_BRANCHES}, got {rgb_branch!r}")
        if adjacency not in ADJACENCIES:
            raise ValueError(f"adjacency must be one of {ADJACENCIES}, got {adjacency!r}")
        self.adjacency = adjacency
        if gcn_widths is None:
            if gcn_preset not in GCN_PRESETS:
                raise ValueError(
                    f"unknown gcn_preset {gcn_preset!r}; choose from {list(GCN_PRESETS)}"
                )
            gcn_widths = GCN_PRESETS[gcn_preset]
        self.rgb_key, self.affordance_key, self.detections_key = (
            rgb_key,
            affordance_key,
            detections_key,
        )
        self.use_graph, self.use_affordance = bool(use_graph), bool(use_affordance)
        self.uses_gcn = self.use_graph or self.use_affordance
        self.rgb_branch = rgb_branch
        self.frame_only_through_frozen = rgb_branch != "cnn"
        if not 1 <= int(appearance_stage) <= 4:
            raise ValueError(f"appearance_stage must be 1-4, got {appearance_stage}")
        self.appearance_stage = int(appearance_stage)
        self.n_manipulations, self.n_tools, self.n_targets = (
            g.n_manipulations,
            g.n_tools,
            g.n_targets,
        )
        self.node_names = g.node_names
        self.graph_sha256 = g.sha256
        image_shape = tuple(int(s) for s in observation_space[rgb_key].shape)

        # --- semantic branch -------------------------------------------------------------
        vectors = add_semantic_branch(self, g, phrase_vectors, semantic_dim)

        # --- the frozen networks (only those a branch reads) -------------------------------
        networks: dict[str, FrozenModule] = {}
        pending = False
        if self.uses_gcn or rgb_branch == "classifier":
            classifier, waiting = frozen_network(
                classifier_path, g.n_manipulations, classifier_width, classifier_seed
            )
            if classifier.n_manipulations != g.n_manipulations:
                raise ValueError(
                    f"graph has {g.n_manipulations} manipulations but the classifier has "
                    f"{classifier.n_manipulations} outputs"
                )
            if classifier.task != "manipulation":
                raise ValueError(
                    f"classifier_path is a {classifier.task!r} network; the manipulation "
                    "classifier comes from python -m affnav_sb3.perception.train_manipulation"
                )
            # Frozen forever: fold BatchNorm into the convs and use channels-last convs.
            networks["classifier"] = FrozenModule(classifier.for_inference())
            pending |= waiting
        if rgb_branch == "encoder":
            encoder, waiting = frozen_network(
                encoder_path, 1, classifier_width, classifier_seed + 1
            )
            networks["encoder"] = FrozenModule(encoder.for_inference())
            pending |= waiting
        self.classifier: FrozenModule | None = networks.get("classifier")
        self.encoder: FrozenModule | None = networks.get("encoder")
        self._init_frozen(networks, image_shape, classifier_cache_size)
        self._weights_pending = pending
        self.register_load_state_dict_post_hook(self._weights_loaded)

        # --- RGB branch ------------------------------------------------------------------
        if rgb_branch == "cnn":
            self.rgb: nn.Module = NatureCNN(image_shape, rgb_dim)
        else:
            self.rgb = ConvMapHead(self.frozen_layouts[rgb_branch]["map"], rgb_dim)

        # --- the graph (only built when an ablation reads it) ------------------------------
        if self.uses_gcn:
            assert self.classifier is not None
            cls = self.classifier.module
            self.appearance = nn.Linear(cls.map_channels(appearance_stage), appearance_dim)
            self.manip_visual_dim = cls.feature_dim
            self.tool_visual_dim = DETECTION_WIDTH + appearance_dim
            # One padded visual width for all node kinds, so that every node shares W^0.
            self.visual_dim = max(self.manip_visual_dim, self.tool_visual_dim)
            self.register_buffer("node_vectors", vectors.clone())
            self.gcn = GCN(
                g.normalized_adjacency(weighted=adjacency == "cooccurrence"),
                in_features=self.visual_dim,
                widths=tuple(int(w) for w in gcn_widths),
                static_features=g.word_dim,
            )
            self.readout = nn.Linear(self.gcn.out_features, 1) if self.use_graph else None
        scale, bias = np.ones(g.n_manipulations), np.zeros(g.n_manipulations)
        if calibration is not None:
            scale = np.asarray(calibration["scale"], np.float32)
            bias = np.asarray(calibration["bias"], np.float32)
            if scale.shape != (g.n_manipulations,) or bias.shape != (g.n_manipulations,):
                raise ValueError(
                    f"calibration needs {g.n_manipulations} scales and biases, got "
                    f"{scale.shape} and {bias.shape}"
                )
        # Not in the state dict: the calibration travels in the kwargs, and models saved before
        # this option still load.
        self.register_buffer("logit_scale", th.as_tensor(scale, dtype=th.float32), persistent=False)
        self.register_buffer("logit_bias", th.as_tensor(bias, dtype=th.float32), persistent=False)
        self.branch_norms: nn.ModuleList | None = None

        # --- sizes from one forward pass, not by hand ------------------------------------
        with th.no_grad():
            sample = {
                k: th.as_tensor(np.asarray(v))[None] for k, v in observation_space.sample().items()
            }
            was_pending, self._weights_pending = self._weights_pending, False
            parts = self.parts(preprocess_obs(sample, observation_space))  # type: ignore[arg-type]
            self._weights_pending = was_pending
        if branch_norm:
            self.branch_norms = nn.ModuleList(nn.LayerNorm(int(p.shape[1])) for p in parts)
        fused = th.cat(parts, dim=1)
        self.clear_frozen_caches()  # the random sample is no observation
        self.fused_dim = int(fused.shape[1])
        if hidden_dim:
            self.hidden: nn.Module = nn.Sequential(nn.Linear(self.fused_dim, hidden_dim), nn.ReLU())
            self._features_dim = int(hidden_dim)
        else:
            self.hidden = nn.Identity()
            self._features_dim = self.fused_dim

    @property
    def classifier_cache(self) -> FrozenOutputCache:
        """The memo of the classifier's outputs computed from frames."""
        return self._caches["classifier"]

    # ------------------------------------------------------------------------------ parts
    def network_outputs(self, name: str, rgb: th.Tensor) -> dict[str, th.Tensor]:
        """A frozen network's outputs on frames ``(B, 3, H, W)`` in [0, 1] (see
        :func:`~affnav_sb3.extractors.frozen.resnet_outputs`): the RGB branch reads ``map``,
        the graph reads the classifier's ``stage_map`` (RoI-pooled), ``a_hat`` and ``logits``."""
        with th.no_grad():
            out = resnet_outputs(self.frozen_networks[name].module, rgb, self.appearance_stage)
        # Contiguous NCHW, so table rows, cached rows and fresh rows all give the same results.
        return {k: v.contiguous() for k, v in out.items()}

    def network_config(self, name: str) -> Any:
        return {"stage": self.appearance_stage}

    def classify(self, rgb: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """The classifier's frozen outputs for frames, computed (memoised).

        :return: ``(stage map (B, C, h, w), last map, A_hat, logits)``.
        """
        f = self.frozen_outputs({self.rgb_key: rgb}, self.rgb_key)["classifier"]
        return f["stage_map"], f["map"], f["a_hat"], f["logits"]

    def probabilities(self, logits: th.Tensor) -> th.Tensor:
        """The manipulation probabilities ``P`` ``(B, N_d)`` of the classifier's logits, calibrated
        when a calibration was given (identity scale and zero bias otherwise)."""
        return th.sigmoid(logits * self.logit_scale + self.logit_bias)

    def tool_features(self, feature_map: th.Tensor, detections: th.Tensor) -> th.Tensor:
        """Tool-node visual features ``(B, T, 5 + appearance_dim)``: detection || projected
        RoI appearance, zero where the tool is not detected."""
        pooled, valid = roi_average_pool(feature_map, detections[..., 1:5])
        detected = (valid & (detections[..., 0] > 0)).to(pooled.dtype)[..., None]
        return th.cat([detections, self.appearance(pooled)], dim=-1) * detected

    def node_features(self, rgb: th.Tensor, detections: th.Tensor) -> th.Tensor:
        """The zero-padded per-sample visual node features ``X_vis`` ``(B, |V|, visual_dim)``, in
        graph order; the full ``H^0`` is ``[X_vis || node word vectors]``. :meth:`fuse` never
        builds this tensor (see :meth:`gcn_output`); it is the reference definition."""
        fmap, _, a_hat, logits = self.classify(rgb)
        manip = self.probabilities(logits)[:, :, None] * a_hat[:, None, :]  # A_hat * P_i
        tool = self.tool_features(fmap, detections)
        pad = self.visual_dim
        target = manip.new_zeros((manip.shape[0], self.n_targets, pad))
        return th.cat(
            [
                F.pad(manip, (0, pad - manip.shape[-1])),
                F.pad(tool, (0, pad - tool.shape[-1])),
                target,
            ],
            dim=1,
        )

    def gcn_output(
        self,
        a_hat: th.Tensor,
        logits: th.Tensor,
        feature_map: th.Tensor,
        detections: th.Tensor,
    ) -> th.Tensor:
        """Final node vectors ``H^L`` ``(B, |V|, F_out)``.

        Equal to ``self.gcn(self.node_features(...), static=self.node_vectors)``, but builds the
        first layer's ``B_hat H^0 W^0`` from the structure of ``H^0`` instead of two dense
        per-sample products, which were most of the model's time. Only the manipulation and
        tool rows of ``H^0`` vary per sample; the word-vector part is the same for every
        sample, so its product is computed once per call; and manipulation rows are rank one,
        ``(A_hat * P_i) W = P_i (A_hat W)``, so their propagation is an outer product.
        """
        gcn = self.gcn
        w0 = gcn.layers[0].weight
        w_visual, w_word = w0[: self.visual_dim], w0[self.visual_dim :]
        adj = gcn.adjacency
        m, t0 = self.n_manipulations, self.n_manipulations + self.n_tools
        static = adj @ (self.node_vectors @ w_word)  # (|V|, F1), same for every sample
        # sum_i B_hat[:, i] P_i (A_hat W): (B, |V|) coefficients times (B, F1) rows.
        coef = self.probabilities(logits) @ adj[:, :m].T
        manip = coef[:, :, None] * (a_hat @ w_visual[: self.manip_visual_dim])[:, None]
        tool = self.tool_features(feature_map, detections) @ w_visual[: self.tool_visual_dim]
        return gcn.forward_propagated(static + manip + adj[:, m:t0] @ tool)

    def parts(self, obs: dict[str, th.Tensor]) -> list[th.Tensor]:
        """The branch outputs, in fusion order: RGB, semantic, then the graph embedding and the
        affordance's two node vectors where the ablation reads them."""
        aff = obs[self.affordance_key]
        manip_oh = aff[:, : self.n_manipulations]
        target_oh = aff[:, self.n_manipulations :]
        phrase = semantic_input(self, manip_oh, target_oh)
        frozen = self.frozen_outputs(obs, self.rgb_key) if self.frozen_networks else {}
        rgb_in = obs[self.rgb_key] if self.rgb_branch == "cnn" else frozen[self.rgb_branch]["map"]
        parts = [self.rgb(rgb_in), self.semantic(phrase)]
        if self.uses_gcn:
            f = frozen["classifier"]
            h = self.gcn_output(f["a_hat"], f["logits"], f["stage_map"], obs[self.detections_key])
            if self.readout is not None:
                parts.append(self.readout(h).squeeze(-1))  # graph embedding (B, |V|)
            if self.use_affordance:
                m, t0 = self.n_manipulations, self.n_manipulations + self.n_tools
                # Gather the affordance's two nodes by their one-hots, batched.
                parts.append(th.einsum("bm,bmf->bf", manip_oh, h[:, :m]))
                parts.append(th.einsum("bg,bgf->bf", target_oh, h[:, t0:]))
        return parts

    def fuse(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """The concatenated branch outputs before the shared hidden layer ``(B, fused_dim)``."""
        parts = self.parts(obs)
        if self.branch_norms is not None:
            parts = [norm(p) for norm, p in zip(self.branch_norms, parts, strict=True)]
        return th.cat(parts, dim=1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return self.hidden(self.fuse(observations))


def omg_policy_kwargs(
    graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
    classifier_path: str | os.PathLike[str] | None = None,
    ablation: str = "all",
    gcn_preset: str = "cpu",
    ortho_init: bool = False,
    encoder_path: str | os.PathLike[str] | None = None,
    **extractor_kwargs: Any,
) -> dict[str, Any]:
    """``policy_kwargs`` for A2C/PPO ``"MultiInputPolicy"`` with the paper's architecture.

    - ``net_arch=[]``: the extractor already ends in the A3C's shared FC 512 + ReLU, so the
      action and value heads sit directly on it (``net_arch=[512]`` would instead give the
      actor and the critic separate hidden layers).
    - ``share_features_extractor=True``: one extractor for actor and critic, as in A3C.
    - ``ortho_init=False``: keep this extractor's own initialisation (Xavier GCN, PyTorch
      defaults elsewhere). The extractor is also safe with True; see the module docstring.
    - checkpoints become :func:`~affnav_sb3.extractors.frozen.network_spec` dicts, so the saved
      model records their SHA-256 and loads without them (the weights are in the zip).
    - the graph is passed as an :class:`OMGraph`, whose ``repr`` is one line (rl_zoo3 prints
      its hyperparameters).

    :param ablation: a key of :data:`ABLATIONS` (``rgb``, ``graph``, ``affor``, ``all``).
    :param classifier_path: the manipulation classifier's checkpoint (None: untrained).
    :param encoder_path: the generic encoder's checkpoint (None: untrained).
    :param extractor_kwargs: any other :class:`OMGExtractor` argument.
    """
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; choose from {list(ABLATIONS)}")
    kwargs: dict[str, Any] = dict(
        graph=OMGraph.coerce(graph),
        classifier_path=None if classifier_path is None else network_spec(classifier_path),
        encoder_path=None if encoder_path is None else network_spec(encoder_path),
        gcn_preset=gcn_preset,
        **ABLATIONS[ablation],
    )
    kwargs.update(extractor_kwargs)
    return dict(
        features_extractor_class=OMGExtractor,
        features_extractor_kwargs=kwargs,
        net_arch=[],
        share_features_extractor=True,
        ortho_init=ortho_init,
    )

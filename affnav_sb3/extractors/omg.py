"""The Object-to-Manipulation Graph as a Stable-Baselines3 features extractor (paper §3.1-3.2).

Per observation:

1. A *frozen* manipulation classifier (ResNet-18) gives the penultimate features ``A_hat``, the
   probabilities ``P = sigmoid(logits)`` and a stride-8 feature map.
2. Node features (§3.1 (2)), zero-padded to one width so that all nodes share ``W^0``:

   - manipulation node ``i``: ``A_hat * P_i``  || word vector;
   - tool node ``t``:  detection row (conf, x1, y1, x2, y2) || appearance || word vector, where
     the appearance is the feature map average-pooled over the detected box (RoI pooling), put
     through a learned linear map; all zeros when the tool is not detected;
   - target node: zeros || word vector (targets are never detected, to avoid the bias the paper
     describes).

3. Three GCN layers ``H^{l+1} = ReLU(B_hat H^l W^l)`` on the constant graph (§3.1 (3)).
4. Outputs, concatenated:

   - RGB branch: a small trainable CNN of the frame (always);
   - semantic branch: the affordance phrase's word vectors -> FC -> 512 (always);
   - graph embedding: every node's final vector reduced to one number -> ``|V|`` values
     (``use_graph``);
   - affordance embedding: the final vectors of the affordance's manipulation node and target
     node (``use_affordance``).

5. One shared FC 512 + ReLU, the hidden layer of the paper's A3C (§4.1). It lives here, at the
   end of the extractor, because SB3's ``ActorCriticPolicy`` shares only the extractor between
   actor and critic: ``net_arch=[512]`` would give the policy and the value *separate* 512-unit
   layers, unlike the paper. So train with ``net_arch=[]`` (see :func:`omg_policy_kwargs`), which
   puts the action and value heads straight on this shared layer.

The graph is constant: only node features change per observation. Everything is batched, with
no Python loop over the batch or the nodes.

Robust to ``ortho_init=True``: SB3 re-initialises every ``nn.Linear``/``nn.Conv2d`` in the
extractor. The GCN holds bare parameters (untouched), and the frozen classifier sits inside
:class:`FrozenModule`, which ``apply`` does not enter and which stays in eval mode, so its weights
and BatchNorm statistics never change. :func:`omg_policy_kwargs` still defaults to
``ortho_init=False`` so the trainable layers keep this module's own initialisation.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from affnav_sb3.graph.gcn import GCN, GCN_PRESETS
from affnav_sb3.graph.omg import OMGraph
from affnav_sb3.perception.manipulation import (
    CPU_WIDTH,
    ManipulationClassifier,
    load_classifier,
)

#: The paper's ablations (§4.3, Table 3) as extractor kwargs. RGB and the semantic branch are
#: always on; ``rgb`` is the BASELINE architecture.
ABLATIONS: dict[str, dict[str, bool]] = {
    "rgb": dict(use_graph=False, use_affordance=False),
    "graph": dict(use_graph=True, use_affordance=False),
    "affor": dict(use_graph=False, use_affordance=True),
    "all": dict(use_graph=True, use_affordance=True),
}

DETECTION_WIDTH = 5  # confidence, x1, y1, x2, y2


class FrozenModule(nn.Module):
    """Wraps a module whose weights must never change inside a trainable model.

    - parameters get ``requires_grad=False``;
    - :meth:`train` always sets eval mode, so BatchNorm running statistics stay as loaded even
      when SB3 calls ``policy.set_training_mode(True)``;
    - :meth:`apply` does not descend into it, so SB3's ``ortho_init`` (which re-initialises
      through ``module.apply``) leaves the loaded weights alone. ``.to()``/``state_dict`` work
      as usual, so the weights still travel in ``model.zip``.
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


def roi_average_pool(feature_map: th.Tensor, boxes: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """Average a feature map over boxes, exactly, for a batch of images and boxes.

    Each cell's weight is the fraction of its area the box covers, so a box smaller than one
    cell still gets that cell's features (a centre-in-box mask would give nothing) and the result
    is the true mean of the piecewise-constant map over the box.

    :param feature_map: ``(B, C, h, w)``.
    :param boxes: ``(B, T, 4)`` as ``x1, y1, x2, y2`` normalised to [0, 1].
    :return: ``(pooled (B, T, C), valid (B, T) bool)``; pooled is 0 where the box is empty.
    """
    b, c, h, w = feature_map.shape
    x1, y1, x2, y2 = boxes.clamp(0.0, 1.0).unbind(-1)
    gx = th.arange(w + 1, device=boxes.device, dtype=boxes.dtype) / w
    gy = th.arange(h + 1, device=boxes.device, dtype=boxes.dtype) / h
    ox = (th.minimum(x2[..., None], gx[1:]) - th.maximum(x1[..., None], gx[:-1])).clamp(min=0)
    oy = (th.minimum(y2[..., None], gy[1:]) - th.maximum(y1[..., None], gy[:-1])).clamp(min=0)
    weight = (oy[..., :, None] * ox[..., None, :]).flatten(2)  # (B, T, h*w)
    area = weight.sum(-1)  # (B, T)
    valid = area > 0
    weight = weight / area.clamp(min=1e-12)[..., None]
    pooled = weight @ feature_map.flatten(2).transpose(1, 2)  # (B, T, h*w) @ (B, h*w, C)
    return pooled, valid


class RGBEncoder(nn.Module):
    """A small trainable CNN (Nature-DQN layout) for the egocentric frame -> ``out_dim``."""

    def __init__(self, image_shape: Sequence[int], out_dim: int) -> None:
        super().__init__()
        c = int(image_shape[0])
        self.cnn = nn.Sequential(
            nn.Conv2d(c, 32, 8, 4),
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


class OMGExtractor(BaseFeaturesExtractor):
    """Object-to-Manipulation Graph features for SB3 policies (see the module docstring).

    All constructor arguments are plain data, because SB3 pickles ``policy_kwargs`` into
    ``model.zip`` and calls this constructor again on load.

    :param observation_space: Dict with ``rgb`` (Box uint8 (3, H, W)), ``affordance``
        (MultiDiscrete([n_manipulations, n_targets])) and ``detections`` (Box float32
        (n_tools, 5)); key names are set below.
    :param graph: an :class:`~affnav_sb3.graph.omg.OMGraph`, its ``to_dict()`` form, or a path to
        its JSON file. Node order must match the observation: manipulations = affordance index 0,
        targets = affordance index 1, tools = detection rows.
    :param classifier_path: checkpoint of a trained ``ManipulationClassifier``; it is frozen.
        If None, a randomly initialised classifier (seeded by ``classifier_seed``, width
        ``classifier_width``) is frozen instead: a fixed random-feature encoder, useful for
        toy envs and tests, not a substitute for a trained one. The path must exist when the
        model is built, also when a saved model is loaded (its weights then come from the zip).
    :param gcn_preset: key of :data:`~affnav_sb3.graph.gcn.GCN_PRESETS` (``"cpu"``/``"paper"``).
    :param gcn_widths: explicit widths of the GCN layers, overriding ``gcn_preset``.
    :param use_graph: include the ``|V|``-dim graph embedding.
    :param use_affordance: include the affordance embedding (manipulation + target node).
    :param appearance_dim: width of the learned projection of a tool's RoI-pooled features.
    :param appearance_stage: ResNet stage (1-4) whose feature map is RoI-pooled.
    :param semantic_dim: output of the semantic branch (512 in the paper).
    :param rgb_dim: output of the RGB branch.
    :param hidden_dim: the shared FC + ReLU at the end (512 in the paper); None leaves it out
        and makes ``features_dim`` the raw concatenation.
    :param phrase_vectors: optional ``(n_manipulations, n_targets, d)`` table of whole-phrase
        vectors ("heat bread") for the semantic branch; by default the branch reads the
        manipulation's and the target's node word vectors, concatenated.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
        classifier_path: str | os.PathLike[str] | None = None,
        gcn_preset: str = "cpu",
        gcn_widths: Sequence[int] | None = None,
        use_graph: bool = True,
        use_affordance: bool = True,
        rgb_key: str = "rgb",
        affordance_key: str = "affordance",
        detections_key: str = "detections",
        appearance_dim: int = 64,
        appearance_stage: int = 2,
        semantic_dim: int = 512,
        rgb_dim: int = 512,
        hidden_dim: int | None = 512,
        phrase_vectors: np.ndarray | Sequence[Any] | None = None,
        classifier_width: float = CPU_WIDTH,
        classifier_seed: int = 0,
    ) -> None:
        super().__init__(observation_space, features_dim=1)  # set for real below
        _check_space(observation_space, rgb_key, affordance_key, detections_key)
        g = OMGraph.coerce(graph)
        self.rgb_key, self.affordance_key, self.detections_key = (
            rgb_key,
            affordance_key,
            detections_key,
        )
        self.use_graph, self.use_affordance = bool(use_graph), bool(use_affordance)
        self.n_manipulations, self.n_tools, self.n_targets = g.n_manipulations, g.n_tools, g.n_targets
        self.node_names = g.node_names

        # --- the graph must describe this observation space -------------------------------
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
        det_shape = tuple(observation_space[detections_key].shape)
        if det_shape != (g.n_tools, DETECTION_WIDTH):
            rows = det_shape[0] if det_shape else 0
            raise ValueError(
                f"graph has {g.n_tools} tools but {detections_key!r} has {rows} rows "
                f"(shape {det_shape}, expected ({g.n_tools}, {DETECTION_WIDTH}))"
            )

        # --- semantic branch ----------------------------------------------------------------
        vectors = th.as_tensor(g.node_vectors)
        self.register_buffer("manipulation_vectors", vectors[: g.n_manipulations].clone())
        self.register_buffer("target_vectors", vectors[g.target_slice].clone())
        if phrase_vectors is not None:
            pv = th.as_tensor(np.asarray(phrase_vectors, dtype=np.float32))
            if pv.ndim != 3 or pv.shape[:2] != (g.n_manipulations, g.n_targets):
                raise ValueError(
                    f"phrase_vectors has shape {tuple(pv.shape)}, expected "
                    f"({g.n_manipulations}, {g.n_targets}, d)"
                )
            self.register_buffer("phrase_vectors", pv)
            semantic_in = int(pv.shape[2])
        else:
            self.phrase_vectors: th.Tensor | None = None
            semantic_in = 2 * g.word_dim
        self.semantic = nn.Sequential(nn.Linear(semantic_in, semantic_dim), nn.ReLU())
        self.rgb = RGBEncoder(observation_space[rgb_key].shape, rgb_dim)

        # --- the graph (only built when an ablation reads it) ------------------------------
        self.uses_gcn = self.use_graph or self.use_affordance
        if self.uses_gcn:
            classifier = self._make_classifier(
                classifier_path, g.n_manipulations, classifier_width, classifier_seed
            )
            if classifier.n_manipulations != g.n_manipulations:
                raise ValueError(
                    f"graph has {g.n_manipulations} manipulations but the classifier has "
                    f"{classifier.n_manipulations} outputs"
                )
            self.classifier = FrozenModule(classifier)
            self.appearance_stage = int(appearance_stage)
            self.appearance = nn.Linear(classifier.map_channels(appearance_stage), appearance_dim)
            # One padded visual width for all node kinds, so every node shares W^0.
            self.visual_dim = max(classifier.feature_dim, DETECTION_WIDTH + appearance_dim)
            if gcn_widths is None:
                if gcn_preset not in GCN_PRESETS:
                    raise ValueError(
                        f"unknown gcn_preset {gcn_preset!r}; choose from {list(GCN_PRESETS)}"
                    )
                gcn_widths = GCN_PRESETS[gcn_preset]
            self.register_buffer("node_vectors", vectors.clone())
            self.gcn = GCN(
                g.normalized_adjacency(),
                in_features=self.visual_dim,
                widths=tuple(int(w) for w in gcn_widths),
                static_features=g.word_dim,
            )
            self.readout = nn.Linear(self.gcn.out_features, 1) if self.use_graph else None

        # --- sizes from one forward pass, not by hand ---------------------------------------
        with th.no_grad():
            sample = {
                k: th.as_tensor(np.asarray(v))[None] for k, v in observation_space.sample().items()
            }
            fused = self._fuse(preprocess_obs(sample, observation_space))  # type: ignore[arg-type]
        self.fused_dim = int(fused.shape[1])
        if hidden_dim:
            self.hidden: nn.Module = nn.Sequential(nn.Linear(self.fused_dim, hidden_dim), nn.ReLU())
            self._features_dim = int(hidden_dim)
        else:
            self.hidden = nn.Identity()
            self._features_dim = self.fused_dim

    @staticmethod
    def _make_classifier(
        path: str | os.PathLike[str] | None, n_manipulations: int, width: float, seed: int
    ) -> ManipulationClassifier:
        if path is not None:
            if not os.path.isfile(path):
                raise FileNotFoundError(
                    f"manipulation classifier checkpoint not found: {path}. It is needed to "
                    "build the extractor, also when loading a saved model; pass "
                    "custom_objects={'policy_kwargs': ...} to load() to point elsewhere."
                )
            return load_classifier(path)
        # Seeded apart from the global RNG: the same random encoder every time, and building it
        # does not shift the random stream the rest of the policy is initialised from.
        with th.random.fork_rng(devices=[]):
            th.manual_seed(seed)
            return ManipulationClassifier(n_manipulations, width=width).eval()

    # ---------------------------------------------------------------------------- forward
    def node_features(self, rgb: th.Tensor, detections: th.Tensor) -> th.Tensor:
        """Per-sample visual node features ``(B, |V|, visual_dim)``; the word-vector half of
        each node is added inside the GCN's first layer as constant features."""
        return self._assemble(*self._classify(rgb), detections)

    def _classify(self, rgb: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        with th.no_grad():
            return self.classifier.module.forward_with_map(rgb, self.appearance_stage)

    def _assemble(
        self, fmap: th.Tensor, a_hat: th.Tensor, logits: th.Tensor, detections: th.Tensor
    ) -> th.Tensor:
        b = a_hat.shape[0]
        # Manipulation nodes: the shared feature A_hat re-weighted by each P_i.
        manip = th.sigmoid(logits)[:, :, None] * a_hat[:, None, :]  # (B, M, Fa)
        # Tool nodes: detection || projected RoI appearance, zero where not detected.
        pooled, valid = roi_average_pool(fmap, detections[..., 1:5])
        detected = (valid & (detections[..., 0] > 0)).to(pooled.dtype)[..., None]
        tool = th.cat([detections, self.appearance(pooled)], dim=-1) * detected  # (B, T, 5+A)
        pad = self.visual_dim
        manip = nn.functional.pad(manip, (0, pad - manip.shape[-1]))
        tool = nn.functional.pad(tool, (0, pad - tool.shape[-1]))
        target = manip.new_zeros((b, self.n_targets, pad))
        return th.cat([manip, tool, target], dim=1)

    def _fuse(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        rgb = obs[self.rgb_key]
        aff = obs[self.affordance_key]
        manip_oh = aff[:, : self.n_manipulations]
        target_oh = aff[:, self.n_manipulations :]
        if self.phrase_vectors is not None:
            # (B, M) x (M, G, d) x (B, G) -> (B, d): a batched two-index gather by one-hots.
            phrase = th.einsum("bm,mgd,bg->bd", manip_oh, self.phrase_vectors, target_oh)
        else:
            phrase = th.cat(
                [manip_oh @ self.manipulation_vectors, target_oh @ self.target_vectors], dim=1
            )
        parts = [self.rgb(rgb), self.semantic(phrase)]
        if self.uses_gcn:
            fmap, a_hat, logits = self._classify(rgb)
            x = self._assemble(fmap, a_hat, logits, obs[self.detections_key])
            h = self.gcn(x, static=self.node_vectors)  # (B, |V|, F_out)
            if self.use_graph:
                assert self.readout is not None
                parts.append(self.readout(h).squeeze(-1))  # (B, |V|)
            if self.use_affordance:
                m = self.n_manipulations
                t0 = m + self.n_tools
                parts.append(th.einsum("bm,bmf->bf", manip_oh, h[:, :m]))
                parts.append(th.einsum("bg,bgf->bf", target_oh, h[:, t0:]))
        return th.cat(parts, dim=1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return self.hidden(self._fuse(observations))


def omg_policy_kwargs(
    graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
    classifier_path: str | os.PathLike[str] | None = None,
    ablation: str = "all",
    gcn_preset: str = "cpu",
    ortho_init: bool = False,
    **extractor_kwargs: Any,
) -> dict[str, Any]:
    """``policy_kwargs`` for A2C/PPO (``MultiInputPolicy``) with the paper's architecture.

    - ``net_arch=[]``: the extractor already ends in the A3C's shared FC 512 + ReLU, so the
      action and value heads sit directly on it (``net_arch=[512]`` would instead give the
      actor and the critic separate hidden layers).
    - ``share_features_extractor=True``: one extractor for actor and critic, as in A3C.
    - ``ortho_init=False``: keep this extractor's initialisation (Xavier GCN, PyTorch defaults
      elsewhere). The extractor is safe with True as well; see the module docstring.

    :param ablation: a key of :data:`ABLATIONS` (``rgb``, ``graph``, ``affor``, ``all``).
    :param extractor_kwargs: any other :class:`OMGExtractor` argument.
    """
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; choose from {list(ABLATIONS)}")
    g = OMGraph.coerce(graph)
    kwargs: dict[str, Any] = dict(
        graph=g.to_dict(),
        classifier_path=None if classifier_path is None else os.fspath(classifier_path),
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

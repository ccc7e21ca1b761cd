"""The Object-to-Manipulation Graph as a Stable-Baselines3 features extractor (paper §3.1-3.2).

Per observation:

1. A *frozen* manipulation classifier (ResNet-18) gives its penultimate features ``A_hat``, the
   probabilities ``P = sigmoid(logits)`` and its stage feature maps, in one pass.
2. Node features (§3.1 (2)), zero-padded to one width so that all nodes share ``W^0``:

   - manipulation node ``i``: ``A_hat * P_i``  || word vector;
   - tool node ``t``: detection row (conf, x1, y1, x2, y2) || appearance || word vector, where
     the appearance is a stage-2 feature map average-pooled over the detected box (RoI
     pooling), put through a learned linear map; all zeros when the tool is not detected;
   - target node: zeros || word vector (targets are never detected, to avoid the bias the
     paper describes).

3. Three GCN layers ``H^{l+1} = ReLU(B_hat H^l W^l)`` on the constant graph (§3.1 (3)).
4. Outputs, concatenated:

   - RGB branch (always): by default the paper's BASELINE encoder, i.e. the frozen ResNet's last
     conv map -> two 1x1 convs -> FC (§4.2; "Ours (RGB) ... is the same as BASELINE");
     ``rgb_branch="cnn"`` swaps in a small trainable CNN instead;
   - semantic branch (always): the affordance phrase's word vectors -> FC -> 512;
   - graph embedding (``use_graph``): every node's final vector reduced to one number by a
     learned linear map -> ``|V|`` values;
   - affordance embedding (``use_affordance``): the final vectors of the affordance's
     manipulation node and target node.

5. One shared FC 512 + ReLU: the hidden layer of the paper's A3C (§4.1). It lives here, at the
   end of the extractor, because SB3's ``ActorCriticPolicy`` shares only the extractor between
   actor and critic: ``net_arch=[512]`` would give the policy and the value *separate* 512-unit
   layers, unlike the paper. Train with ``net_arch=[]`` (see :func:`omg_policy_kwargs`), which
   puts the action and value heads straight on this shared layer.

The graph is constant: only node features change per observation. Everything is batched; there
is no Python loop over the batch or the nodes. The frozen classifier's outputs are memoised per
frame (:class:`FrozenOutputCache`), because on-policy algorithms evaluate every observation
again in their update; that halves the classifier's share of the training time.

Robust to ``ortho_init=True``: SB3 then re-initialises every ``nn.Linear``/``nn.Conv2d`` in the
extractor. The GCN holds bare parameters (untouched), and the frozen classifier sits in a
:class:`FrozenModule`, which ``apply`` does not enter and which stays in eval mode, so its
weights and BatchNorm statistics never change. :func:`omg_policy_kwargs` still defaults to
``ortho_init=False`` so that the trainable layers keep this module's own initialisation.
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
from torch.nn import functional as F

from affnav_sb3.graph.gcn import GCN, GCN_PRESETS
from affnav_sb3.graph.omg import OMGraph
from affnav_sb3.perception.manipulation import (
    CPU_WIDTH,
    ManipulationClassifier,
    load_classifier,
    random_classifier,
)

#: The paper's ablations (§4.3, Table 3) as extractor kwargs. The RGB and semantic branches are
#: always on, so ``rgb`` is the BASELINE architecture.
ABLATIONS: dict[str, dict[str, bool]] = {
    "rgb": dict(use_graph=False, use_affordance=False),
    "graph": dict(use_graph=True, use_affordance=False),
    "affor": dict(use_graph=False, use_affordance=True),
    "all": dict(use_graph=True, use_affordance=True),
}

DETECTION_WIDTH = 5  # confidence, x1, y1, x2, y2
RGB_BRANCHES = ("frozen", "cnn")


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


class OMGExtractor(BaseFeaturesExtractor):
    """Object-to-Manipulation Graph features for SB3 policies (see the module docstring).

    All constructor arguments are plain data, because SB3 pickles ``policy_kwargs`` into
    ``model.zip`` and calls this constructor again on load.

    :param observation_space: Dict with ``rgb`` (Box uint8 (3, H, W)), ``affordance``
        (MultiDiscrete([n_manipulations, n_targets])) and ``detections`` (Box float32
        (n_tools, 5)); the key names are arguments below.
    :param graph: an :class:`~affnav_sb3.graph.omg.OMGraph`, its ``to_dict()`` form, or a path to
        its JSON file. Node order must match the observation: manipulations = affordance index 0,
        targets = affordance index 1, tools = detection rows.
    :param classifier_path: checkpoint of a trained ``ManipulationClassifier``; it is frozen.
        If None, an untrained classifier (seeded by ``classifier_seed``, width
        ``classifier_width``, see :func:`~affnav_sb3.perception.manipulation.random_classifier`)
        is frozen instead: a fixed random-feature encoder for toy envs and tests, no substitute
        for a trained one. A given path must exist whenever the model is built, also when a
        saved model is loaded (the weights then come from the zip).
    :param gcn_preset: key of :data:`~affnav_sb3.graph.gcn.GCN_PRESETS` (``"cpu"``/``"paper"``).
    :param gcn_widths: explicit GCN layer widths, overriding ``gcn_preset``.
    :param use_graph: include the ``|V|``-dim graph embedding.
    :param use_affordance: include the affordance embedding (manipulation + target node).
    :param rgb_branch: ``"frozen"`` (paper's BASELINE encoder on the frozen ResNet) or ``"cnn"``
        (a trainable Nature-DQN CNN).
    :param appearance_dim: width of the learned projection of a tool's RoI-pooled features.
    :param appearance_stage: ResNet stage (1-4) whose feature map is RoI-pooled.
    :param semantic_dim: output of the semantic branch (512 in the paper).
    :param rgb_dim: output of the RGB branch.
    :param hidden_dim: the shared FC + ReLU at the end (512 in the paper); None leaves it out and
        makes ``features_dim`` the raw concatenation.
    :param phrase_vectors: optional ``(n_manipulations, n_targets, d)`` table of whole-phrase
        vectors ("heat bread") for the semantic branch; by default the branch reads the
        manipulation's and the target's node word vectors, concatenated.
    :param classifier_width: width of the untrained classifier used when no checkpoint is given.
    :param classifier_seed: its seed.
    :param classifier_cache_size: frames whose frozen-classifier outputs are memoised (see
        :class:`FrozenOutputCache`); 0 turns the cache off. 1024 is 85 A2C rollouts of 12 envs
        and about 60 MB when full with 64x64 frames; for PPO, size it to n_envs x n_steps.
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
        rgb_branch: str = "frozen",
        appearance_dim: int = 64,
        appearance_stage: int = 2,
        semantic_dim: int = 512,
        rgb_dim: int = 512,
        hidden_dim: int | None = 512,
        phrase_vectors: np.ndarray | Sequence[Any] | None = None,
        classifier_width: float = CPU_WIDTH,
        classifier_seed: int = 0,
        classifier_cache_size: int = 1024,
    ) -> None:
        super().__init__(observation_space, features_dim=1)  # the real size is set below
        _check_space(observation_space, rgb_key, affordance_key, detections_key)
        g = OMGraph.coerce(graph)
        _check_graph_matches(g, observation_space, affordance_key, detections_key)
        if rgb_branch not in RGB_BRANCHES:
            raise ValueError(f"rgb_branch must be one of {RGB_BRANCHES}, got {rgb_branch!r}")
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
        if not 1 <= int(appearance_stage) <= 4:
            raise ValueError(f"appearance_stage must be 1-4, got {appearance_stage}")
        self.appearance_stage = int(appearance_stage)
        self.n_manipulations, self.n_tools, self.n_targets = (
            g.n_manipulations,
            g.n_tools,
            g.n_targets,
        )
        self.node_names = g.node_names
        image_shape = tuple(int(s) for s in observation_space[rgb_key].shape)

        # --- semantic branch -------------------------------------------------------------
        vectors = th.as_tensor(g.node_vectors)
        self.register_buffer("manipulation_vectors", vectors[: g.n_manipulations].clone())
        self.register_buffer("target_vectors", vectors[g.target_slice].clone())
        self.phrase_vectors: th.Tensor | None
        if phrase_vectors is not None:
            pv = th.as_tensor(np.asarray(phrase_vectors, dtype=np.float32))
            if pv.ndim != 3 or tuple(pv.shape[:2]) != (g.n_manipulations, g.n_targets):
                raise ValueError(
                    f"phrase_vectors has shape {tuple(pv.shape)}, expected "
                    f"({g.n_manipulations}, {g.n_targets}, d)"
                )
            self.register_buffer("phrase_vectors", pv)
            semantic_in = int(pv.shape[2])
        else:
            self.phrase_vectors = None
            semantic_in = 2 * g.word_dim
        self.semantic = nn.Sequential(nn.Linear(semantic_in, semantic_dim), nn.ReLU())

        # --- the frozen classifier (only when a branch reads it) ---------------------------
        self.classifier: FrozenModule | None = None
        if self.uses_gcn or rgb_branch == "frozen":
            classifier = self._make_classifier(
                classifier_path, g.n_manipulations, classifier_width, classifier_seed
            )
            if classifier.n_manipulations != g.n_manipulations:
                raise ValueError(
                    f"graph has {g.n_manipulations} manipulations but the classifier has "
                    f"{classifier.n_manipulations} outputs"
                )
            # Frozen forever: fold BatchNorm into the convs and use channels-last convs.
            self.classifier = FrozenModule(classifier.for_inference())
            with th.no_grad():
                maps, _, _ = classifier.forward_maps(th.zeros(1, *image_shape))
        self.classifier_cache = FrozenOutputCache(classifier_cache_size)

        # --- RGB branch ------------------------------------------------------------------
        if rgb_branch == "frozen":
            self.rgb: nn.Module = ConvMapHead(tuple(maps[-1].shape[1:]), rgb_dim)
        else:
            self.rgb = NatureCNN(image_shape, rgb_dim)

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
                g.normalized_adjacency(),
                in_features=self.visual_dim,
                widths=tuple(int(w) for w in gcn_widths),
                static_features=g.word_dim,
            )
            self.readout = nn.Linear(self.gcn.out_features, 1) if self.use_graph else None

        # --- sizes from one forward pass, not by hand ------------------------------------
        with th.no_grad():
            sample = {
                k: th.as_tensor(np.asarray(v))[None] for k, v in observation_space.sample().items()
            }
            fused = self.fuse(preprocess_obs(sample, observation_space))  # type: ignore[arg-type]
        self.classifier_cache.clear()  # the random sample is no observation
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
        if path is None:
            return random_classifier(n_manipulations, width=width, seed=seed)
        if not os.path.isfile(path):
            raise FileNotFoundError(
                f"manipulation classifier checkpoint not found: {path}. It is needed to build "
                "the extractor, also when loading a saved model; pass "
                "custom_objects={'policy_kwargs': ...} to load() to point elsewhere."
            )
        return load_classifier(path)

    # ------------------------------------------------------------------------------ parts
    def classify(self, rgb: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
        """Frozen classifier pass, no gradient, memoised by :class:`FrozenOutputCache`.

        :return: ``(appearance map (B, C, h, w) of stage appearance_stage, last-stage map,
            A_hat (B, feature_dim), logits (B, n_manipulations))``.
        """
        assert self.classifier is not None
        classifier = self.classifier.module
        stage = self.appearance_stage

        def compute(x: th.Tensor) -> tuple[th.Tensor, ...]:
            with th.no_grad():
                maps, a_hat, logits = classifier.forward_maps(x)
            # Contiguous NCHW, so cached and fresh rows give bit-identical downstream results.
            return maps[stage - 1].contiguous(), maps[-1].contiguous(), a_hat, logits

        fmap, last, a_hat, logits = self.classifier_cache(rgb, compute)
        return fmap, last, a_hat, logits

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
        manip = th.sigmoid(logits)[:, :, None] * a_hat[:, None, :]  # A_hat * P_i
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
        first layer's product ``H^0 W^0`` from its structure instead of a dense matmul: padding
        rows multiply nothing, target rows have no per-sample part, and manipulation rows are
        rank one, ``(A_hat * P_i) W = P_i (A_hat W)``. With 60 target nodes and 5 manipulations
        out of ~100 nodes this removes most of the first layer's cost.
        """
        w0 = self.gcn.layers[0].weight
        w_visual, w_word = w0[: self.visual_dim], w0[self.visual_dim :]
        static = self.node_vectors @ w_word  # (|V|, F1), same for every sample
        m, t0 = self.n_manipulations, self.n_manipulations + self.n_tools
        manip = (
            th.sigmoid(logits)[:, :, None] * (a_hat @ w_visual[: self.manip_visual_dim])[:, None]
        )
        tool = self.tool_features(feature_map, detections) @ w_visual[: self.tool_visual_dim]
        h0 = th.cat(
            [
                manip + static[:m],
                tool + static[m:t0],
                static[t0:].expand(a_hat.shape[0], -1, -1),
            ],
            dim=1,
        )
        return self.gcn.forward_projected(h0)

    def fuse(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        """The concatenated branch outputs before the shared hidden layer ``(B, fused_dim)``."""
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
        parts = [self.semantic(phrase)]
        if self.classifier is not None:
            fmap, last, a_hat, logits = self.classify(rgb)
        parts.insert(0, self.rgb(last if self.rgb_branch == "frozen" else rgb))
        if self.uses_gcn:
            h = self.gcn_output(a_hat, logits, fmap, obs[self.detections_key])
            if self.readout is not None:
                parts.append(self.readout(h).squeeze(-1))  # graph embedding (B, |V|)
            if self.use_affordance:
                m, t0 = self.n_manipulations, self.n_manipulations + self.n_tools
                # Gather the affordance's two nodes by their one-hots, batched.
                parts.append(th.einsum("bm,bmf->bf", manip_oh, h[:, :m]))
                parts.append(th.einsum("bg,bgf->bf", target_oh, h[:, t0:]))
        return th.cat(parts, dim=1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return self.hidden(self.fuse(observations))


def omg_policy_kwargs(
    graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
    classifier_path: str | os.PathLike[str] | None = None,
    ablation: str = "all",
    gcn_preset: str = "cpu",
    ortho_init: bool = False,
    **extractor_kwargs: Any,
) -> dict[str, Any]:
    """``policy_kwargs`` for A2C/PPO ``"MultiInputPolicy"`` with the paper's architecture.

    - ``net_arch=[]``: the extractor already ends in the A3C's shared FC 512 + ReLU, so the
      action and value heads sit directly on it (``net_arch=[512]`` would instead give the
      actor and the critic separate hidden layers).
    - ``share_features_extractor=True``: one extractor for actor and critic, as in A3C.
    - ``ortho_init=False``: keep this extractor's own initialisation (Xavier GCN, PyTorch
      defaults elsewhere). The extractor is also safe with True; see the module docstring.

    :param ablation: a key of :data:`ABLATIONS` (``rgb``, ``graph``, ``affor``, ``all``).
    :param extractor_kwargs: any other :class:`OMGExtractor` argument.
    """
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; choose from {list(ABLATIONS)}")
    kwargs: dict[str, Any] = dict(
        graph=OMGraph.coerce(graph).to_dict(),
        # Absolute, because the path is stored in model.zip and read again wherever it is loaded.
        classifier_path=None if classifier_path is None else os.path.abspath(classifier_path),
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

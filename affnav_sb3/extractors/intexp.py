"""The INTEXP baseline (paper §4.2) as a Stable-Baselines3 features extractor.

INTEXP is Nagarajan & Grauman 2020, "Learning Affordance Landscapes for Interaction
Exploration in 3D Environments" (code: facebookresearch/interaction-exploration). A
segmentation network predicts, per pixel, which interactions would succeed there (the
*interaction landscape*), and the policy sees it beside the RGB frame: its
``RGBAffordanceTwoStream`` encodes the frame and the 7-channel landscape with two CNN streams
and merges them. Our paper uses it so: "the segmentation network [generates the] affordance
landscape as complementary to the image embedding of BASELINE". Per observation:

1. BASELINE (:class:`~affnav_sb3.extractors.objnav.BaselineFeatures`): the generic frozen
   encoder's last conv map through ``ConvMapHead``, and the semantic branch on the
   affordance's word vectors, exactly as in OMG and OBJNAVIGATION.
2. The landscape stream: the frozen :class:`~affnav_sb3.perception.landscape.LandscapeUNet`'s
   per-pixel probabilities ``(7, H, W)``, average-pooled to a ``grid x grid`` map (16 x 16 by
   default; at 64 px that is exact 4 x 4 average pooling), then a small trainable CNN
   (:class:`LandscapeCNN`).
3. ``[rgb || semantic || landscape]`` -> the shared FC 512 + ReLU. INTEXP merges its two streams
   with ``Linear(2 * 512 -> 512)`` + ELU; here the shared FC is that merge (it sees both streams
   and the semantic branch), so the landscape is merged "by concatenation before the shared FC",
   and the architecture differs from BASELINE only by the added stream.

Why the pooling: the landscape UNet is a frozen network, so its outputs are precomputed per
cached frame into an offline feature table (:mod:`affnav_sb3.features`), like the encoder's. A
full-resolution row would be 7 x 64 x 64 = 28,672 floats (115 kB) per frame; pooled to 16 x 16
it is 1,792 (7 kB), the size of the encoder's rows. It also plays the part of the first,
stride-4 layer of INTEXP's ``SimpleCNN`` (an 8 x 8 conv, stride 4), which cannot run on a 16 x 16
map; the rest of the stream mirrors ``SimpleCNN``'s remaining layers.

The frozen-network plumbing for the UNet mirrors
:func:`~affnav_sb3.extractors.frozen.frozen_network`, which only rebuilds the ResNet
classifiers: :func:`landscape_spec` turns a checkpoint into plain data (path, SHA-256,
architecture) that SB3 can pickle into ``model.zip``, and :func:`frozen_landscape` loads it when
the file is still there with that hash, or else builds
the architecture only; the weights then come from the saved model's ``state_dict``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

from affnav_sb3.extractors.frozen import FrozenModule, network_spec
from affnav_sb3.extractors.objnav import BaselineFeatures
from affnav_sb3.graph.omg import OMGraph
from affnav_sb3.perception.landscape import (
    DECODER_CHANNELS,
    INTERACTIONS,
    LandscapeUNet,
    load_landscape,
    load_landscape_checkpoint,
)
from affnav_sb3.perception.manipulation import CPU_WIDTH, checkpoint_sha256

__all__ = [
    "LANDSCAPE_GRID",
    "IntExpExtractor",
    "LandscapeCNN",
    "frozen_landscape",
    "intexp_policy_kwargs",
    "landscape_for_inference",
    "landscape_spec",
    "random_landscape",
]

#: Side of the pooled landscape map that the feature table stores and the stream reads.
LANDSCAPE_GRID = 16


def landscape_spec(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The plain-data spec of a landscape checkpoint: absolute path, SHA-256, architecture.

    :param path: a :func:`~affnav_sb3.perception.landscape.save_landscape` checkpoint.
    """
    payload = load_landscape_checkpoint(path)
    return {
        "path": os.path.abspath(path),
        "sha256": checkpoint_sha256(path),
        "n_outputs": int(payload["n_outputs"]),
        "width": float(payload["width"]),
        "interactions": list(payload.get("interactions") or []) or None,
        "decoder_channels": [int(c) for c in payload.get("decoder_channels", DECODER_CHANNELS)],
    }


def random_landscape(width: float = CPU_WIDTH, seed: int = 2) -> LandscapeUNet:
    """An untrained, seeded UNet: a fixed random-feature landscape for toy envs and ablations.

    As :func:`~affnav_sb3.perception.manipulation.random_classifier`: seeded apart from the
    global RNG, BatchNorm statistics calibrated on seeded noise images so that activations stay
    of order one.
    """
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        model = LandscapeUNet(len(INTERACTIONS), width=width)
        bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
        for m in bns:
            m.momentum = None  # cumulative average over the calibration batches
        model.train()
        with th.no_grad():
            for _ in range(4):
                model(th.rand(16, 3, 64, 64))
    for m in bns:
        m.momentum = 0.1
    return model.eval()


def landscape_for_inference(model: LandscapeUNet) -> LandscapeUNet:
    """Fold every BatchNorm of a frozen UNet into the conv before it, in place (eval-mode
    statistics): the same function with about half the layers, as
    ``ManipulationClassifier.for_inference`` does for the encoder. It can no longer be trained
    or loaded from an unfolded ``state_dict``, so :func:`frozen_landscape` folds both the
    loaded and the architecture-only network, and a saved model's weights fit either."""
    model.eval()
    model.encoder.fold_batchnorm()
    for m in model.modules():  # the decoder's conv-BN-ReLU blocks
        if (
            isinstance(m, nn.Sequential)
            and len(m) >= 2
            and isinstance(m[0], nn.Conv2d)
            and isinstance(m[1], nn.BatchNorm2d)
        ):
            m[0] = fuse_conv_bn_eval(m[0], m[1])
            m[1] = nn.Identity()
    return model


def frozen_landscape(
    spec: str | os.PathLike[str] | Mapping[str, Any] | None,
    width: float = CPU_WIDTH,
    seed: int = 2,
) -> tuple[LandscapeUNet, bool]:
    """Build the frozen landscape UNet of an extractor (the analogue of
    :func:`~affnav_sb3.extractors.frozen.frozen_network`).

    :param spec: None (:func:`random_landscape`), a checkpoint path (must exist), or a
        :func:`landscape_spec` dict (loads the checkpoint when it is still there with the same
        SHA-256; otherwise builds the architecture only, and the weights must come from a saved
        model's ``state_dict``).
    :param width: encoder width of the untrained UNet.
    :param seed: its seed.
    :return: ``(network in eval mode, BatchNorm folded, weights_pending)``.
    """
    if spec is None:
        return landscape_for_inference(random_landscape(width, seed)), False
    if not isinstance(spec, Mapping):
        if not os.path.isfile(spec):
            raise FileNotFoundError(
                f"landscape checkpoint not found: {spec}; train it with python -m "
                "affnav_sb3.perception.train_landscape, or pass None"
            )
        return landscape_for_inference(load_landscape(spec)), False
    path = spec.get("path")
    if path and os.path.isfile(path) and checkpoint_sha256(path) == spec.get("sha256"):
        return landscape_for_inference(load_landscape(path)), False
    model = LandscapeUNet(
        int(spec["n_outputs"]),
        width=float(spec["width"]),
        interactions=spec.get("interactions"),
        decoder_channels=spec.get("decoder_channels", DECODER_CHANNELS),
    )
    return landscape_for_inference(model), True


class LandscapeCNN(nn.Module):
    """The trainable landscape stream: INTEXP's ``SimpleCNN`` after its first layer.

    ``SimpleCNN`` is conv 8x8/4 (32) -> ReLU -> conv 4x4/2 (64) -> ReLU -> conv 3x3/1 (32) ->
    FC 512, on the 80 x 80 landscape. The 4 x 4 average pooling of the table stands in for the
    first layer's stride 4, so a 3x3/1 conv (32) maps the pooled channels instead; the next two
    convs are ``SimpleCNN``'s (padding 1 on the 4x4 one gives its 6 x 6 map from a 16 x 16
    input). As in ``TwoStreamNetwork``, the stream ends in the linear layer without ReLU: the
    merge layer (here the shared FC) applies the nonlinearity. ``SimpleCNN`` has no ReLU after
    its last conv either; that is kept.

    :param in_shape: ``(channels, grid, grid)`` of the pooled landscape.
    :param out_dim: output width (INTEXP's hidden size, 512).
    """

    def __init__(self, in_shape: Sequence[int], out_dim: int = 512) -> None:
        super().__init__()
        c, h, w = (int(s) for s in in_shape)
        if min(h, w) < 6:
            raise ValueError(f"the landscape grid must be at least 6 x 6, got {h} x {w}")
        self.cnn = nn.Sequential(
            nn.Conv2d(c, 32, 3, 1, 1),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(64, 32, 3, 1),
            nn.Flatten(),
        )
        with th.no_grad():
            n_flat = self.cnn(th.zeros(1, c, h, w)).shape[1]
        self.fc = nn.Linear(n_flat, out_dim)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return self.fc(self.cnn(x))


class IntExpExtractor(BaselineFeatures):
    """INTEXP features: BASELINE plus a landscape stream (see the module docstring). All
    arguments are plain data, because SB3 pickles ``policy_kwargs`` into ``model.zip`` and
    calls this constructor again on load.

    :param observation_space: the AffNav Dict space (``rgb``, ``affordance``, ``detections``,
        optionally ``frame_index``), as for :class:`~affnav_sb3.extractors.omg.OMGExtractor`.
    :param graph: the OMG graph (an ``OMGraph``, its dict or its JSON path): its node word vectors
        feed the semantic branch; its sizes are checked against the space.
    :param encoder_path: the generic frozen encoder: a path, a
        :func:`~affnav_sb3.extractors.frozen.network_spec` dict, or None (untrained, seeded: the
        same network as OMG's untrained encoder, so they share a table).
    :param landscape_path: the interaction-landscape UNet
        (``python -m affnav_sb3.perception.train_landscape``): a path, a :func:`landscape_spec`
        dict, or None (:func:`random_landscape`).
    :param landscape_grid: side of the pooled landscape (:data:`LANDSCAPE_GRID`).
    :param landscape_dim: output of the landscape stream (512, INTEXP's hidden size).
    :param semantic_dim: output of the semantic branch (512).
    :param rgb_dim: output of the RGB head (512).
    :param hidden_dim: the shared FC + ReLU (512); None leaves it out.
    :param phrase_vectors: optional ``(n_manipulations, n_targets, d)`` whole-phrase vectors.
    :param encoder_width: width of the untrained encoder.
    :param encoder_seed: its seed (1, as OMG's untrained encoder).
    :param landscape_width: encoder width of the untrained UNet.
    :param landscape_seed: its seed.
    :param cache_size: frames whose frozen outputs are memoised when computed from frames.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
        encoder_path: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        landscape_path: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        landscape_grid: int = LANDSCAPE_GRID,
        landscape_dim: int = 512,
        rgb_key: str = "rgb",
        affordance_key: str = "affordance",
        detections_key: str = "detections",
        semantic_dim: int = 512,
        rgb_dim: int = 512,
        hidden_dim: int | None = 512,
        phrase_vectors: np.ndarray | Sequence[Any] | None = None,
        encoder_width: float = CPU_WIDTH,
        encoder_seed: int = 1,
        landscape_width: float = CPU_WIDTH,
        landscape_seed: int = 2,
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
        grid = int(landscape_grid)
        if grid < 6 or grid > min(self.image_shape[1:]):
            raise ValueError(
                f"landscape_grid must be between 6 and the frame size {min(self.image_shape[1:])}"
                f", got {landscape_grid}"
            )
        self.landscape_grid = grid
        encoder, pending = self._frozen_encoder(encoder_path, 1, encoder_width, encoder_seed)
        unet, waiting = frozen_landscape(landscape_path, landscape_width, landscape_seed)
        self.encoder = encoder
        self.landscape = FrozenModule(unet)
        self._init_frozen(
            {"encoder": encoder, "landscape": self.landscape}, self.image_shape, cache_size
        )
        self._weights_pending = pending or waiting
        self.landscape_stream = LandscapeCNN(
            self.frozen_layouts["landscape"]["landscape"], landscape_dim
        )
        self._finish(observation_space, rgb_dim, hidden_dim)

    def network_outputs(self, name: str, rgb: th.Tensor) -> dict[str, th.Tensor]:
        """Frozen outputs on frames ``(B, 3, H, W)`` in [0, 1]: the encoder's (as in
        :class:`~affnav_sb3.extractors.objnav.BaselineFeatures`), and the landscape UNet's
        ``landscape``: per-pixel probabilities average-pooled to ``(7, grid, grid)``."""
        if name != "landscape":
            return super().network_outputs(name, rgb)
        with th.no_grad():
            probs = self.frozen_networks[name].module.landscape(rgb)
            pooled = F.adaptive_avg_pool2d(probs, self.landscape_grid)
        return {"landscape": pooled.contiguous()}

    def network_config(self, name: str) -> Any:
        if name == "landscape":
            return {"grid": self.landscape_grid, "pool": "average"}
        return super().network_config(name)

    def extra_parts(
        self, obs: Mapping[str, th.Tensor], frozen: dict[str, dict[str, th.Tensor]]
    ) -> list[th.Tensor]:
        return [self.landscape_stream(frozen["landscape"]["landscape"])]


def intexp_policy_kwargs(
    graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str],
    encoder_path: str | os.PathLike[str] | None = None,
    landscape_path: str | os.PathLike[str] | None = None,
    ortho_init: bool = False,
    **extractor_kwargs: Any,
) -> dict[str, Any]:
    """``policy_kwargs`` for A2C/PPO ``"MultiInputPolicy"`` with INTEXP, set up as
    :func:`~affnav_sb3.extractors.omg.omg_policy_kwargs`: ``net_arch=[]`` (the extractor ends in
    the shared FC 512), one shared extractor, ``ortho_init=False``, and both checkpoints as
    specs (path, SHA-256, architecture) so that a saved model loads without them.

    :param graph: the dataset's OMG graph (semantic branch, sizes).
    :param encoder_path: the generic encoder's checkpoint (None: untrained).
    :param landscape_path: the landscape UNet's checkpoint (None: untrained).
    :param extractor_kwargs: any other :class:`IntExpExtractor` argument.
    """
    kwargs: dict[str, Any] = dict(
        graph=OMGraph.coerce(graph),
        encoder_path=None if encoder_path is None else network_spec(encoder_path),
        landscape_path=None if landscape_path is None else landscape_spec(landscape_path),
    )
    kwargs.update(extractor_kwargs)
    return dict(
        features_extractor_class=IntExpExtractor,
        features_extractor_kwargs=kwargs,
        net_arch=[],
        share_features_extractor=True,
        ortho_init=ortho_init,
    )

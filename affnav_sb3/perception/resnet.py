"""A ResNet-18-style CNN in plain torch (He et al. 2016), with a width multiplier.

The paper's manipulation classifier is a ResNet-18 (§3.1 (2)). torchvision is not a dependency
here, and nothing is downloaded, so the network is defined in this file and trained on our own
frames (``affnav_sb3.perception.manipulation.train_classifier``). ``width=1.0`` is the standard
64/128/256/512-channel network (11.2 M parameters); ``width=0.25`` (16/32/64/128 channels,
0.7 M parameters) is the CPU size, about 16x cheaper per frame.
"""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

#: Stage channels of ResNet-18 at width 1.0 and its blocks per stage.
RESNET18_CHANNELS: tuple[int, int, int, int] = (64, 128, 256, 512)
RESNET18_BLOCKS: tuple[int, int, int, int] = (2, 2, 2, 2)


class BasicBlock(nn.Module):
    """Two 3x3 conv-BN layers with an identity (or 1x1 projection) shortcut."""

    expansion = 1

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )

    def fold_batchnorm(self) -> None:
        """Fold each BatchNorm into the conv before it (eval-mode statistics); inference only."""
        self.conv1, self.bn1 = fuse_conv_bn_eval(self.conv1, self.bn1), nn.Identity()
        self.conv2, self.bn2 = fuse_conv_bn_eval(self.conv2, self.bn2), nn.Identity()
        if isinstance(self.downsample, nn.Sequential):
            conv, bn = self.downsample[0], self.downsample[1]
            self.downsample = nn.Sequential(fuse_conv_bn_eval(conv, bn), nn.Identity())

    def forward(self, x: th.Tensor) -> th.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.downsample(x))


class ResNet18(nn.Module):
    """ResNet-18 trunk without the classification layer.

    :param width: channel multiplier applied to every stage (1.0 = the standard network).
    :param in_channels: image channels.
    :param zero_init_residual: start each residual branch at zero (good for training from
        scratch; leave it off for a network used untrained, e.g. as random features).
    """

    def __init__(
        self, width: float = 1.0, in_channels: int = 3, zero_init_residual: bool = True
    ) -> None:
        super().__init__()
        if width <= 0:
            raise ValueError(f"width must be positive, got {width}")
        self.width = float(width)
        channels = [max(4, int(round(c * width))) for c in RESNET18_CHANNELS]
        self.channels: tuple[int, ...] = tuple(channels)
        stem = channels[0]
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, stem, 7, 2, 3, bias=False),
            nn.BatchNorm2d(stem),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2, 1),
        )
        stages = []
        prev = stem
        for i, (c, n) in enumerate(zip(channels, RESNET18_BLOCKS, strict=True)):
            stride = 1 if i == 0 else 2
            blocks = [BasicBlock(prev, c, stride)] + [BasicBlock(c, c) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            prev = c
        self.stages = nn.ModuleList(stages)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.zero_init_residual = zero_init_residual
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        # Zero-init the last BN of each residual branch so every block starts as the identity
        # (Goyal et al. 2017): trains faster from scratch, which is the only way we train it.
        if self.zero_init_residual:
            for m in self.modules():
                if isinstance(m, BasicBlock):
                    nn.init.zeros_(m.bn2.weight)

    @property
    def out_features(self) -> int:
        return self.channels[-1]

    def fold_batchnorm(self) -> ResNet18:
        """Fold every BatchNorm into its conv, in place, using the running statistics.

        The result computes the same function as the eval-mode network with half the layers,
        which roughly halves CPU time for small batches; it can no longer be trained. Used for
        the frozen classifier inside the RL extractor.
        """
        self.eval()
        self.stem[0] = fuse_conv_bn_eval(self.stem[0], self.stem[1])
        self.stem[1] = nn.Identity()
        for m in self.modules():
            if isinstance(m, BasicBlock):
                m.fold_batchnorm()
        return self

    def forward_maps(self, x: th.Tensor) -> list[th.Tensor]:
        """The output of each of the four stages (strides 4, 8, 16, 32 of the input)."""
        h = self.stem(x)
        maps = []
        for stage in self.stages:
            h = stage(h)
            maps.append(h)
        return maps

    def forward(self, x: th.Tensor) -> th.Tensor:
        """:return: ``(B, out_features)`` globally average-pooled last-stage features."""
        return self.pool(self.forward_maps(x)[-1]).flatten(1)

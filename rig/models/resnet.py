"""ResNet-18/34 written in the project with torchvision's parameter names.

Why: torchvision from PyPI does not import beside our CPU torch wheel and no model hub is reachable, yet users
hold torchvision `resnet18`/`resnet34` ImageNet state-dict files. Naming every parameter and buffer exactly as
torchvision does (conv1, bn1, layer1..layer4 of BasicBlocks with conv1/bn1/conv2/bn2/downsample.0/.1, fc) lets
such a file load with `load_state_dict(strict=True)` and reproduce torchvision's outputs bit for bit.

The architecture follows He et al. 2016 as torchvision implements it (v1.5 is irrelevant here: BasicBlock has
its stride on the first 3x3 conv): 7x7/2 stem conv, BN, ReLU, 3x3/2 max-pool, four stages of BasicBlocks with
64/128/256/512 channels (stride 2 from stage 2 on, 1x1-conv + BN shortcut where shape changes), global
average pool, fc to 1000 ImageNet classes.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["BasicBlock", "ResNet", "resnet18", "resnet34", "STAGE_CHANNELS"]

STAGE_CHANNELS = (64, 128, 256, 512)


def _conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convs with BN and an identity (or 1x1-conv + BN `downsample`) shortcut."""

    expansion = 1

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = _conv3x3(in_ch, out_ch, stride)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(out_ch, out_ch)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, kernel_size=1, stride=stride, bias=False),
                nn.BatchNorm2d(out_ch),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """A BasicBlock ResNet; `blocks` gives the number of blocks per stage ([2,2,2,2] = 18, [3,4,6,3] = 34)."""

    def __init__(self, blocks: tuple[int, int, int, int], num_classes: int = 1000) -> None:
        super().__init__()
        if len(blocks) != 4 or any(int(b) < 1 for b in blocks):
            raise ValueError(f"ResNet needs 4 stages of >= 1 block each, got {blocks!r}")
        self.blocks = tuple(int(b) for b in blocks)
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        in_ch = 64
        for i, (n, ch) in enumerate(zip(self.blocks, STAGE_CHANNELS)):
            stride = 1 if i == 0 else 2
            stage = [BasicBlock(in_ch, ch, stride)] + [BasicBlock(ch, ch) for _ in range(n - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*stage))
            in_ch = ch
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512, num_classes)
        self.feature_dim = 512
        self._init_weights()

    def _init_weights(self) -> None:
        # Same scheme as torchvision (He init for convs, unit BN), so a random model behaves like theirs.
        if self.conv1.weight.is_meta:  # built on the meta device to receive a state dict: nothing to init
            return
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) normalised images -> (N, 512) globally average-pooled layer4 features."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return torch.flatten(self.avgpool(x), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) -> (N, num_classes) logits, as torchvision's forward."""
        return self.fc(self.features(x))


def resnet18(num_classes: int = 1000) -> ResNet:
    """ResNet-18 (11,689,512 parameters with the 1000-class fc, as torchvision)."""
    return ResNet((2, 2, 2, 2), num_classes)


def resnet34(num_classes: int = 1000) -> ResNet:
    """ResNet-34 (21,797,672 parameters with the 1000-class fc, as torchvision)."""
    return ResNet((3, 4, 6, 3), num_classes)

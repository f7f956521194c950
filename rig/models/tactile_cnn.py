"""The paper's tactile CNN: one XELA uSkin 4x4 reading, seen as a 3-channel image (X, Y, Z), -> 32 features.

Why a CNN on 16 taxels: neighbouring taxels move together under shear, and the small convs see that pattern
wherever it lies on the pad. Layers (paper, padding 1 so the sizes work out): conv3x3 -> 8, ReLU, maxpool 2
(4x4 -> 2x2); conv3x3 -> 16, ReLU, maxpool 2 (2x2 -> 1x1); conv1x1 -> 32, ReLU. Input scaling (baseline
subtraction, fixed range) is the dataset's job; this module expects (..., 3, 4, 4) floats.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["TactileCNN", "TactileEncoder", "TACTILE_FEATURES"]

TACTILE_FEATURES = 32


class TactileCNN(nn.Module):
    """(N, 3, 4, 4) one sensor -> (N, 32)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, 8, kernel_size=3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(8, 16, kernel_size=3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(16, TACTILE_FEATURES, kernel_size=1), nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or tuple(x.shape[1:]) != (3, 4, 4):
            raise ValueError(f"TactileCNN wants (N, 3, 4, 4) readings, got {tuple(x.shape)}")
        return torch.flatten(self.net(x), 1)


class TactileEncoder(nn.Module):
    """(N, S, 3, 4, 4) S sensors -> (N, 32*S): one shared CNN per sensor, features concatenated in sensor order.

    Shared weights because both fingers carry the same sensor model and see mirrored versions of one contact;
    it halves the parameters and doubles the training signal per weight.
    """

    def __init__(self, n_sensors: int = 2) -> None:
        super().__init__()
        if int(n_sensors) < 1:
            raise ValueError(f"n_sensors must be >= 1, got {n_sensors}")
        self.n_sensors = int(n_sensors)
        self.cnn = TactileCNN()
        self.out_dim = TACTILE_FEATURES * self.n_sensors

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 5 or tuple(x.shape[1:]) != (self.n_sensors, 3, 4, 4):
            raise ValueError(f"tactile input must be (N, {self.n_sensors}, 3, 4, 4), got {tuple(x.shape)}")
        n = x.shape[0]
        return self.cnn(x.reshape(n * self.n_sensors, 3, 4, 4)).reshape(n, self.out_dim)

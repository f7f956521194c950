"""The fusion LSTM baseline of Li et al. 2018 (slip detection with a wrist camera and GelSight).

Their network concatenates per-frame visual and tactile CNN features and feeds the sequence to an LSTM whose
last state is classified. Here the per-frame features are the same 64-d embeddings the TCN models get, so the
comparison isolates the temporal model. One layer of 64 hidden units: with ~8k training windows of 13 steps a
deeper LSTM adds parameters without adding context (every window is already shorter than what one layer holds).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["FusionLSTM"]


class FusionLSTM(nn.Module):
    """(B, T, in_dim) -> (B, n_classes) logits from the last time step's hidden state."""

    def __init__(self, in_dim: int, hidden: int = 64, layers: int = 1, n_classes: int = 2,
                 dropout: float = 0.0) -> None:
        super().__init__()
        self.in_dim = int(in_dim)
        self.lstm = nn.LSTM(self.in_dim, int(hidden), num_layers=int(layers), batch_first=True,
                            dropout=dropout if layers > 1 else 0.0)
        self.fc = nn.Linear(int(hidden), int(n_classes))

    def sequence(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, in_dim) -> (B, T, hidden) hidden states (causal by construction)."""
        if x.dim() != 3 or x.shape[2] != self.in_dim:
            raise ValueError(f"FusionLSTM wants (B, T, {self.in_dim}), got {tuple(x.shape)}")
        out, _ = self.lstm(x)
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.sequence(x)[:, -1])

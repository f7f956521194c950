"""Causal temporal convolution networks: the (multi-scale) TCN of the CNN-MSTCN paper.

Why causal: the live monitor classifies each new frame from the past only, so output step t may depend on
inputs <= t and nothing later (tests check this). Block layout follows Bai et al. 2018 and the authors' code:
weight-normed Conv1d, causal padding ((k-1)*d zeros on the left, the same as their pad-both-then-trim-right),
ReLU, dropout, twice per block, a 1x1 residual conv when the widths differ, ReLU(out + residual), dilation
2**level. No batch norm (as the authors).

Multi-scale: each conv of a block is split into one branch per kernel size, each branch producing
channels/len(kernels) channels, concatenated. With equal kernels (the authors' (5, 5)) this is numerically a
plain TCN of that kernel; different kernels ((3, 5) with 64 channels, (3, 5, 7) with 63, as Martinez et al.
2020) give a true multi-scale block.

Receptive field of `layers` blocks with largest kernel k: 1 + 2*(k-1)*(2**layers - 1) steps
(kernel 5, 2 layers: 25; kernel 3, 3 layers: 29). Shorter inputs are zero-padded on the left, so any T >= 1 works.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn.utils.parametrizations import weight_norm

__all__ = ["CausalConv1d", "MultiBranchConv", "TemporalBlock", "MultiScaleTCN", "TCN", "receptive_field"]


def receptive_field(kernels: Sequence[int], layers: int) -> int:
    """Number of input steps that can influence one output step of a (MS-)TCN."""
    return 1 + 2 * (max(kernels) - 1) * (2 ** layers - 1)


class CausalConv1d(nn.Module):
    """Weight-normed Conv1d whose output at t sees inputs t-(k-1)*d .. t only; keeps the length T."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, dilation: int = 1) -> None:
        super().__init__()
        self.left_pad = (kernel - 1) * dilation
        # PyTorch's default init: the N(0, 0.01) of Bai et al.'s code never took effect under weight norm.
        self.conv = weight_norm(nn.Conv1d(in_ch, out_ch, kernel, dilation=dilation))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(nn.functional.pad(x, (self.left_pad, 0)))


def _check_kernels(channels: int, kernels: Sequence[int]) -> tuple[int, ...]:
    ks = tuple(int(k) for k in kernels)
    if not ks or any(k < 1 for k in ks):
        raise ValueError(f"kernels must be a non-empty tuple of sizes >= 1, got {tuple(kernels)!r}")
    if channels < 1 or channels % len(ks):
        raise ValueError(f"channels={channels} cannot be split evenly between {len(ks)} branches "
                         f"(kernels {ks}); use a multiple of {len(ks)}, e.g. {len(ks) * max(1, channels // len(ks))}")
    return ks


class MultiBranchConv(nn.Module):
    """One causal conv per kernel, each out_ch/len(kernels) wide, outputs concatenated on channels."""

    def __init__(self, in_ch: int, out_ch: int, kernels: Sequence[int], dilation: int) -> None:
        super().__init__()
        ks = _check_kernels(out_ch, kernels)
        self.kernels = ks
        self.dilation = int(dilation)
        self.branches = nn.ModuleList(CausalConv1d(in_ch, out_ch // len(ks), k, dilation) for k in ks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if len(self.branches) == 1:
            return self.branches[0](x)
        # One conv call instead of one per branch (~25 % faster on CPU, same numbers): each branch's kernel is
        # zero-padded on its left (oldest) side to the largest kernel, which leaves its causal window unchanged.
        kmax = max(self.kernels)
        weight = torch.cat([nn.functional.pad(b.conv.weight, (kmax - k, 0))
                            for b, k in zip(self.branches, self.kernels)])
        bias = torch.cat([b.conv.bias for b in self.branches])
        return nn.functional.conv1d(nn.functional.pad(x, ((kmax - 1) * self.dilation, 0)), weight, bias,
                                    dilation=self.dilation)

    def per_branch(self, x: torch.Tensor) -> torch.Tensor:
        """Reference path: each branch on its own, outputs concatenated (what forward computes in one call)."""
        return torch.cat([b(x) for b in self.branches], dim=1)


class TemporalBlock(nn.Module):
    """conv -> ReLU -> dropout, twice, plus a (1x1 when widths differ) residual; ReLU of the sum."""

    def __init__(self, in_ch: int, out_ch: int, kernels: Sequence[int], dilation: int, dropout: float) -> None:
        super().__init__()
        self.conv1 = MultiBranchConv(in_ch, out_ch, kernels, dilation)
        self.conv2 = MultiBranchConv(out_ch, out_ch, kernels, dilation)
        self.relu = nn.ReLU()
        self.dropout = nn.Dropout(dropout)
        self.downsample = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.dropout(self.relu(self.conv1(x)))
        out = self.dropout(self.relu(self.conv2(out)))
        res = x if self.downsample is None else self.downsample(x)
        return self.relu(out + res)


class MultiScaleTCN(nn.Module):
    """(B, in_ch, T) -> (B, channels, T); `layers` blocks with dilation 2**level, one branch per kernel."""

    def __init__(self, in_ch: int, channels: int = 64, layers: int = 2, kernels: Sequence[int] = (5, 5),
                 dropout: float = 0.2) -> None:
        super().__init__()
        if int(layers) < 1:
            raise ValueError(f"a TCN needs layers >= 1, got {layers}")
        self.kernels = _check_kernels(int(channels), kernels)
        self.in_ch, self.channels, self.layers = int(in_ch), int(channels), int(layers)
        self.blocks = nn.Sequential(*(
            TemporalBlock(self.in_ch if i == 0 else self.channels, self.channels, self.kernels, 2 ** i, dropout)
            for i in range(self.layers)))

    @property
    def receptive_field(self) -> int:
        return receptive_field(self.kernels, self.layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 3 or x.shape[1] != self.in_ch:
            raise ValueError(f"TCN wants (B, {self.in_ch}, T), got {tuple(x.shape)}")
        return self.blocks(x)


class TCN(MultiScaleTCN):
    """Single-branch TCN (the cnn-tcn baseline): MultiScaleTCN with kernels=(kernel,)."""

    def __init__(self, in_ch: int, channels: int = 64, layers: int = 2, kernel: int = 5,
                 dropout: float = 0.2) -> None:
        super().__init__(in_ch, channels, layers, (kernel,), dropout)

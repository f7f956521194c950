"""The machine's arithmetic floor for a backbone: its fp32 multiply-add work per frame divided by the fp32 GEMM
rate this CPU reaches at that moment, so that every speed figure carries the limit measured in the same run.

Why a floor and not milliseconds alone: the build machines change from day to day (Zen 1 and Zen 3 EPYCs have
both been seen, and the same ResNet18 at 224x224 took 80 and 45 ms on one core of each), and on a CPU shared
with other work the rate of the moment moves too. A backbone's time over its floor says how far an engine is
from what the arithmetic allows, whatever the machine.

- GEMM rate: large square fp32 matrix products through torch.matmul (MKL on x86 builds), on 1 thread and on
  N threads, for a fixed time; the best product counts, since the peak is what the cores can do and a shared
  machine only ever lowers it. Sizes 1024 and 2048 both reach the BLAS's peak on AVX2 machines.
- Work per frame: torch.utils.flop_counter over one forward pass (2 FLOP per multiply-add of the convolutions
  and matrix products; the pointwise operators are a few percent and not counted).
"""
from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass

import torch
from torch.utils.flop_counter import FlopCounterMode

GEMM_SIZES = (1024, 2048)


@dataclass(frozen=True)
class GemmRate:
    threads: int
    gflops: float               # best fp32 GEMM rate seen, GFLOP/s
    products: int               # matrix products timed

    def floor_ms(self, gflop: float) -> float:
        """Milliseconds for `gflop` of work at this rate."""
        return gflop / self.gflops * 1e3 if self.gflops > 0 else float("nan")


def gemm_rate(threads: int, seconds: float = 2.0, sizes=GEMM_SIZES) -> GemmRate:
    """The best fp32 GEMM rate on `threads` torch threads over about `seconds` (the thread count is restored)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    best, count = 0.0, 0
    try:
        gen = torch.Generator().manual_seed(0)
        mats = [(torch.randn(n, n, generator=gen), torch.randn(n, n, generator=gen)) for n in sizes]
        for a, b in mats:
            torch.matmul(a, b)                  # warm the BLAS's buffers and threads
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline or count < 2 * len(mats):
            for a, b in mats:
                t0 = time.perf_counter()
                torch.matmul(a, b)
                dt = time.perf_counter() - t0
                best = max(best, 2.0 * a.shape[0] ** 3 / dt / 1e9)
                count += 1
    finally:
        torch.set_num_threads(prev)
    return GemmRate(int(threads), best, count)


@functools.lru_cache(maxsize=len(GEMM_SIZES))
def _matrices(n: int) -> tuple:
    gen = torch.Generator().manual_seed(0)
    return torch.randn(n, n, generator=gen), torch.randn(n, n, generator=gen)


def gemm_once(n: int = GEMM_SIZES[0]) -> float:
    """GFLOP/s of one n x n fp32 product on torch's current threads (a probe between other timings)."""
    a, b = _matrices(n)
    t0 = time.perf_counter()
    torch.matmul(a, b)
    return 2.0 * n ** 3 / (time.perf_counter() - t0) / 1e9


def backbone_gflop(backbone: torch.nn.Module, width: int, height: int) -> float:
    """GFLOP (2 per multiply-add) of one frame through `backbone` at width x height."""
    x = torch.zeros(1, 3, int(height), int(width))
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        backbone(x)
    return counter.get_total_flops() / 1e9


def load_average() -> str:
    """`uptime`'s three load averages, for the figures' context on a shared machine."""
    try:
        return " / ".join(f"{v:.2f}" for v in os.getloadavg())
    except (AttributeError, OSError):
        return "n/a"

"""The backbone engines side by side, against the machine's floor: part of `rig bench monitor`.

For each backbone and input size, every engine variant that is installed (eager PyTorch, channels_last +
jit-frozen, ONNX Runtime at each graph optimisation level and with its idle workers spinning or sleeping,
OpenVINO's CPU plugin with the LATENCY or THROUGHPUT hint and with or without thread pinning, torch.compile's
inductor with freezing) runs one frame at a time on 1 thread and on N threads. The variants take turns frame
by frame, so on a shared machine every variant sees the same load, and each turn starts with one fp32 GEMM
(rig.bench.machine_floor) that measures the rate of that moment. Reported: median and best milliseconds; the floor
(the frame's GFLOP at the best GEMM rate of the turns); the median over the turns of time / that turn's floor,
which pairs each time with the load it met (a floor measured once at start is only as good as that moment: on
a machine at load 16 it came out at a sixth of the quiet rate); the largest feature difference from eager fp32
on a fresh random input; and the set-up time (export, read, compile). No simulator runs beside it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from rig.bench.machine_floor import backbone_gflop, gemm_once
from rig.models.inductor_backend import inductor_runner
from rig.models.onnx_backend import OPT_LEVELS, export_onnx, onnx_runner
from rig.models.openvino_backend import openvino_runner
from rig.monitor.streaming import channels_last_copy

ENGINES = ("torch", "onnxruntime", "openvino", "inductor")   # the side-by-side table's, in its order


@dataclass
class EngineRow:
    config: str                 # backbone@WxH
    engine: str
    options: str
    threads: int
    gflop: float
    floor_ms: float
    setup_s: float
    max_diff: float = float("nan")
    times_ms: list | None = None
    ratios: list | None = None  # per turn: time / the floor at that turn's GEMM rate
    export_s: float = 0.0       # the ONNX export that ONNX Runtime and OpenVINO read, made once per backbone

    @property
    def median_ms(self) -> float:
        return float(np.median(self.times_ms)) if self.times_ms else float("nan")

    @property
    def best_ms(self) -> float:
        return float(min(self.times_ms)) if self.times_ms else float("nan")

    @property
    def ratio(self) -> float:
        return float(np.median(self.ratios)) if self.ratios else float("nan")


def _variants(backbone, example: torch.Tensor, threads: int, engines,
              graph: bytes | None) -> list[tuple[str, str, Callable, float]]:
    """(engine, options, fn, set-up seconds) for every variant of `engines` that builds here; `graph`: the
    backbone's ONNX export, which ONNX Runtime and OpenVINO both read."""
    out = []

    def add(engine, options, make):
        t0 = time.perf_counter()
        fn = make()
        if fn is not None:
            out.append((engine, options, fn, time.perf_counter() - t0))

    if "torch" in engines:
        add("torch eager", "fp32", lambda: (lambda x: backbone(x).float()))

        def frozen():
            clm = channels_last_copy(backbone)
            xs = example.contiguous(memory_format=torch.channels_last)
            with torch.no_grad():
                f = torch.jit.freeze(torch.jit.trace(clm, xs, check_trace=False))
            return lambda x: f(x.contiguous(memory_format=torch.channels_last)).float()
        add("torch jit", "channels_last, frozen", frozen)
    if "onnxruntime" in engines and graph is not None:
        for level in OPT_LEVELS:
            add("onnxruntime", f"opt {level}, workers sleep", lambda level=level: onnx_runner(
                backbone, example, threads=threads, level=level, graph=graph))
        add("onnxruntime", "opt all, workers spin", lambda: onnx_runner(backbone, example, threads=threads,
                                                                         spinning=True, graph=graph))
    if "openvino" in engines and graph is not None:
        for hint, pin in (("LATENCY", False), ("LATENCY", True), ("THROUGHPUT", False)):
            add("openvino", f"{hint.lower()}, {'pinned' if pin else 'not pinned'}",
                lambda hint=hint, pin=pin: openvino_runner(backbone, example, threads=threads, hint=hint,
                                                           pinning=pin, graph=graph))
    if "inductor" in engines and threads == 1:      # compiled per thread count: once, for the 1-thread floor
        add("torch inductor", "freezing", lambda: inductor_runner(backbone, example))
    return out


def measure_engines(label: str, backbone, width: int, height: int, threads_list=(1,), reps: int = 15,
                    engines=ENGINES, out=None) -> list[EngineRow]:
    """Rows for one backbone at width x height, for each thread count of `threads_list`."""
    backbone = backbone.eval()
    gflop = backbone_gflop(backbone, width, height)
    gen = torch.Generator().manual_seed(0)
    example = torch.randn(1, 3, height, width, generator=gen)
    probe = torch.randn(1, 3, height, width, generator=gen)
    with torch.no_grad():
        ref = backbone(probe).float()
    graph, export_s = None, float("nan")
    if "onnxruntime" in engines or "openvino" in engines:
        t0 = time.perf_counter()
        graph = export_onnx(backbone, example)
        export_s = time.perf_counter() - t0
    rows: list[EngineRow] = []
    prev = torch.get_num_threads()
    try:
        for threads in threads_list:
            torch.set_num_threads(int(threads))
            if out is not None:
                print(f"bench monitor: engines for {label} on {threads} thread(s) ...", file=out, flush=True)
            mine = []
            with torch.no_grad():
                for engine, options, fn, setup_s in _variants(backbone, example, int(threads), engines, graph):
                    row = EngineRow(label, engine, options, int(threads), gflop, float("nan"), setup_s,
                                    float((fn(probe) - ref).abs().max()), [], [],
                                    export_s if engine in ("onnxruntime", "openvino") else 0.0)
                    for _ in range(2):
                        fn(example)
                    mine.append((row, fn))
                gemm_once()
                best_rate = 0.0
                for _ in range(reps):                   # the variants take turns: the same load for each
                    rate = gemm_once()                  # GFLOP/s of this turn
                    best_rate = max(best_rate, rate)
                    for row, fn in mine:
                        t0 = time.perf_counter()
                        fn(example)
                        ms = (time.perf_counter() - t0) * 1e3
                        row.times_ms.append(ms)
                        row.ratios.append(ms / (gflop / rate * 1e3))
                for row, _ in mine:
                    row.floor_ms = gflop / best_rate * 1e3
            rows += [row for row, _ in mine]
    finally:
        torch.set_num_threads(prev)
    return rows


def format_engine_table(rows: list[EngineRow]) -> list[str]:
    lines = ["| backbone @ input | GFLOP | engine | options | threads | median ms | best ms | floor ms | "
             "best / floor | median of time / floor per turn | max abs diff vs eager | set-up s (+ ONNX export) |",
             "|" + "---|" * 12]
    for r in rows:
        lines.append(f"| {r.config} | {r.gflop:.2f} | {r.engine} | {r.options} | {r.threads} | {r.median_ms:.1f} | "
                     f"{r.best_ms:.1f} | {r.floor_ms:.1f} | {r.best_ms / r.floor_ms:.2f} | {r.ratio:.2f} | "
                     f"{r.max_diff:.1e} | "
                     f"{r.setup_s:.1f}{f' (+ {r.export_s:.1f})' if r.export_s else ''} |")
    return lines


def winners(rows: list[EngineRow]) -> list[str]:
    """One line per backbone@input and thread count: the fastest variant, and each other engine's best against
    it."""
    lines = []
    keys = sorted({(r.config, r.threads) for r in rows}, key=lambda k: (k[0], k[1]))
    for config, threads in keys:
        mine = [r for r in rows if r.config == config and r.threads == threads]
        best = min(mine, key=lambda r: r.ratio)
        others = {}
        for r in mine:
            if r.engine != best.engine and (r.engine not in others or r.ratio < others[r.engine].ratio):
                others[r.engine] = r
        rest = ", ".join(f"{e} ({r.options}) {r.ratio:.2f} x (x{r.ratio / best.ratio:.2f})"
                         for e, r in sorted(others.items(), key=lambda kv: kv[1].ratio))
        lines.append(f"- {config}, {threads} thread(s): fastest {best.engine} ({best.options}), {best.ratio:.2f} x its "
                     f"floor per turn (best {best.best_ms:.1f} ms against a floor of {best.floor_ms:.1f} ms); then "
                     f"{rest or 'nothing else'}")
    return lines

"""The frozen backbone compiled by torch.compile's inductor with freezing (weights folded into the graph as
constants, convolutions prepacked for oneDNN), fp32: measured by `rig bench monitor` beside ONNX Runtime and
OpenVINO. Not a candidate of the monitor's "fastest" mode: compiling takes tens of seconds on a 2-core CPU
(docs/BENCHMARKS.md), paid at every monitor start, and needs a C++ compiler on the robot PC."""
from __future__ import annotations

import warnings
from typing import Callable

import torch

from rig.models.onnx_backend import agrees_with_eager


def inductor_runner(backbone: torch.nn.Module, example: torch.Tensor) -> Callable | None:
    """fn(x: (N,3,H,W) float tensor) -> (N, D) float32 tensor compiled for the example's shape and the torch
    thread count of the moment, or None when compiling fails or the result disagrees with eager PyTorch."""
    import torch._inductor.config as inductor_config
    try:
        with torch.no_grad(), inductor_config.patch(freezing=True), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            compiled = torch.compile(backbone.eval(), dynamic=False)
            got = compiled(example).float()
    except Exception as err:           # no compiler, or an operator inductor cannot lower
        first = str(err).strip().splitlines()[0][:200] if str(err).strip() else ""
        warnings.warn(f"torch.compile of the backbone failed ({type(err).__name__}: {first}); not using it",
                      RuntimeWarning, stacklevel=2)
        return None
    if not agrees_with_eager("inductor", got, backbone, example):
        return None

    def run(x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return compiled(x).float()
    return run

"""Every backbone engine the monitor or its benchmark runs gives eager fp32's features within 1e-4, on a small
input and from one ONNX export (ONNX Runtime at each optimisation level, OpenVINO with each hint), and the
jit-frozen variant too. torch.compile/inductor is left out here: it is no candidate of the
fastest mode and its compile alone takes ~30 s on this CPU; `rig bench monitor` prints its difference beside
its time. That the fastest mode offers each installed engine is tested in test_onnx_backend.py."""
import importlib.util

import numpy as np
import pytest
import torch

from rig.models.backbones import build_backbone, image_preprocess
from rig.models.onnx_backend import OPT_LEVELS, export_onnx, onnx_runner
from rig.models.openvino_backend import HINTS, openvino_runner
from rig.monitor.streaming import _runner_candidates

SIZE = (64, 48)
HAS_OPENVINO = importlib.util.find_spec("openvino") is not None


@pytest.fixture(scope="module")
def setup():
    bb = build_backbone("resnet18", None)
    preprocess = image_preprocess(SIZE)[0]
    example = preprocess(np.zeros((1, 240, 320, 3), dtype=np.uint8))
    frames = preprocess((np.random.default_rng(1).random((2, 480, 640, 3)) * 255).astype(np.uint8))
    with torch.no_grad():
        ref = bb(frames)
    graph = export_onnx(bb, example)
    assert graph is not None
    return bb, example, frames, ref, graph


def _max_diff(run, frames, ref) -> float:
    assert run is not None
    out = run(frames)                       # a batch of 2: another shape than the example's
    assert out.shape == ref.shape == (2, 512) and out.dtype == torch.float32
    return float((out - ref).abs().max())


def test_onnx_runtime_at_every_optimisation_level_matches_eager(setup):
    bb, example, frames, ref, graph = setup
    for level in OPT_LEVELS:
        assert _max_diff(onnx_runner(bb, example, threads=1, level=level, graph=graph), frames, ref) <= 1e-4


@pytest.mark.skipif(not HAS_OPENVINO, reason="openvino is not installed (pip install '.[engines]')")
def test_openvino_with_each_hint_matches_eager(setup):
    bb, example, frames, ref, graph = setup
    for hint in HINTS:                      # pinning places threads, it computes nothing else: not repeated here
        run = openvino_runner(bb, example, threads=1, hint=hint, pinning=hint == "LATENCY", graph=graph)
        assert _max_diff(run, frames, ref) <= 1e-4
    with pytest.raises(ValueError, match="hint"):
        openvino_runner(bb, example, hint="FAST", graph=graph)


def test_the_jit_frozen_variant_matches_eager(setup, monkeypatch):
    bb, example, frames, ref, _ = setup
    monkeypatch.setattr("rig.monitor.streaming.export_onnx", lambda *a: None)   # torch's variants only
    cands = dict(_runner_candidates(bb, example, "fastest"))
    assert sorted(cands) == ["channels_last fp32", "channels_last+jit-frozen fp32", "eager fp32"]
    assert _max_diff(cands["channels_last+jit-frozen fp32"], frames, ref) <= 1e-4

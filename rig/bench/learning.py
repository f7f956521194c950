"""`rig bench learning`: one training epoch's time with the feature cache and an estimate without it (every
window decoding its JPEGs and running the backbone), printed and written to its section of docs/BENCHMARKS.md."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from protocols.trial_files import read_trial
from rig.bench.doc import machine_line, write_section
from rig.learning.backbone_setup import load_backbone, prepare_features, resolve_backbone
from rig.learning.datasets import load_dataset
from rig.learning.distributed import Dist
from rig.learning.features import auto_threads, default_preprocess
from rig.learning.train import DEFAULT_LR, seed_all
from rig.learning.window_bank import WindowBank
from rig.models import build_model, model_spec

LEARN_START, LEARN_END = "<!-- bench:learning -->", "<!-- /bench:learning -->"


def bench_epoch_times(dataset: str | Path, backbone_name: str | None = None, backbone_weights: str | None = None,
                      model: str = "cnn-mstcn", modality: str = "both", batch_size: int = 8,
                      uncached_windows: int = 16, backbone=None, preprocess=None, preprocess_id=None,
                      seed: int = 0) -> dict:
    """Time one training epoch over the train split with the feature cache, and estimate it without.

    With the cache: a real epoch (gathers from the in-memory feature table + forward/backward). Without: the
    same steps where every window first decodes its seq_len JPEGs and runs the backbone on them (what a
    pipeline without the cache does), measured on `uncached_windows` windows and scaled to the epoch.
    Returns seconds and counts; `format_bench` prints them."""

    ds = load_dataset(dataset)
    ctx = Dist()
    if backbone is None:
        name, weights, _ = resolve_backbone(backbone_name, backbone_weights)
        backbone = load_backbone(name, weights)
    if preprocess is None:
        preprocess, preprocess_id = default_preprocess()
    t0 = time.perf_counter()
    cache = prepare_features(ds, backbone, ctx, progress=False, preprocess=preprocess,
                             preprocess_id=preprocess_id, splits=("train",))
    cache_s = time.perf_counter() - t0
    bank = WindowBank(ds, "train", cache, modality != "visual")
    seed_all(seed)
    net = build_model(model_spec(arch=model, modality=modality, visual_dim=int(backbone.feature_dim),
                                 n_sensors=len(ds.sensors)))
    opt = torch.optim.Adam(net.parameters(), lr=DEFAULT_LR)
    net.train()

    def step(v, t, y):
        loss = nn.functional.cross_entropy(net(v, t), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    order = torch.randperm(len(bank))
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(1)            # as rig.learning.train does for the heads
    try:
        t0 = time.perf_counter()
        for i in range(0, len(order), batch_size):
            step(*bank.batch(order[i:i + batch_size], ctx.device))
        cached_s = time.perf_counter() - t0
    finally:
        torch.set_num_threads(prev_threads)

    n = min(uncached_windows, len(bank))
    trials = {}
    torch.set_num_threads(auto_threads())   # as the cache build does, so both sides run the backbone alike
    t0 = time.perf_counter()
    for i in range(0, n, batch_size):
        ids = order[i:min(i + batch_size, n)]
        feats = []
        for j in ids.tolist():
            rel, start = bank.trials[j], bank.starts[j]
            trial = trials.setdefault(rel, read_trial(ds.data_dir / rel))
            imgs = np.stack([trial.image(f) for f in range(start, start + ds.seq_len)])
            with torch.no_grad():
                feats.append(backbone(preprocess(imgs)))
        _, t, y = bank.batch(ids, ctx.device)
        step(torch.stack(feats), t, y)
    uncached_s = (time.perf_counter() - t0) / n * len(bank)
    torch.set_num_threads(prev_threads)
    return {"dataset": str(ds.root), "backbone": backbone.name, "windows": len(bank), "batch_size": batch_size,
            "cache_build_s": cache_s, "epoch_cached_s": cached_s, "epoch_uncached_s": uncached_s,
            "uncached_measured_windows": n, "speedup": uncached_s / max(cached_s, 1e-9)}


def format_bench(r: dict) -> str:
    return (f"epoch over {r['windows']} train windows (batch {r['batch_size']}, backbone {r['backbone']}): "
            f"with feature cache {r['epoch_cached_s']:.2f} s, without {r['epoch_uncached_s']:.1f} s "
            f"(measured on {r['uncached_measured_windows']} windows) -> {r['speedup']:.0f}x; "
            f"cache build {r['cache_build_s']:.1f} s")


def bench_learning(dataset: str | Path, backbone: str = "resnet18", weights: str | None = "random", out=print) -> dict:
    result = bench_epoch_times(dataset, backbone_name=backbone, backbone_weights=weights)
    out(format_bench(result))
    return result


def learning_handler(args) -> int:
    r = bench_learning(args.dataset, args.backbone, args.backbone_weights)
    if not args.no_doc:
        lines = ["### `rig bench learning`", "",
                 f"Machine: {machine_line()}. Command: `rig bench learning --dataset DATASET "
                 f"--backbone {args.backbone}`.", "", "```", format_bench(r), "```"]
        print(f"wrote {write_section(LEARN_START, LEARN_END, lines)}")
    return 0


def add_bench_arguments(p) -> None:
    """The options of `rig bench learning` (rig/commands/bench.py builds its parser when it runs)."""
    p.add_argument("--dataset", required=True)
    p.add_argument("--backbone", default="resnet18")
    p.add_argument("--backbone-weights", default="random")
    p.add_argument("--no-doc", action="store_true")
    p.set_defaults(handler=learning_handler)

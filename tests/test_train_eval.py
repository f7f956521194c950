"""Training and evaluation: learning, cache use, best-on-validation, resume, DDP, metrics, refusals, CLI."""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from rig.learning.datasets import build_dataset, load_dataset
from rig.errors import UserError
from rig.learning.evaluate import compare_runs, compute_metrics, evaluate_run, format_table
from rig.bench.learning import bench_epoch_times
from rig.learning.backbone_setup import resolve_backbone
from rig.learning.train import TrainConfig, read_curve, train
from tests.conftest_learning import TinyBackbone, make_data, run_cli, tiny_preprocess

ROOT = Path(__file__).resolve().parents[1]
TINY = {"preprocess": tiny_preprocess, "preprocess_id": "tiny"}


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    base = tmp_path_factory.mktemp("learn")
    data = make_data(base / "data", trials_per_label=2, n_valid=9)
    return build_dataset(data, base / "ds", seq_len=5, test_objects="cube_a,ball_a", val_objects="can_a")


def _train(ds, out, **kw):
    bb = kw.pop("backbone", None) or TinyBackbone()
    after_epoch = kw.pop("after_epoch", None)
    cfg = TrainConfig(dataset=str(ds.root), out=str(out), progress=False, **{"epochs": 4, **kw})
    return train(cfg, backbone=bb, after_epoch=after_epoch, **TINY), bb


def test_learns_and_keeps_best_validation_checkpoint(ds, tmp_path):
    summary, bb = _train(ds, tmp_path / "run", epochs=5, lr=3e-3)
    # the backbone ran once per valid frame of the train and val trials, never again during the 5 epochs
    assert bb.frames_seen == len(ds.trials("train") + ds.trials("val")) * 9
    curve = read_curve(tmp_path / "run" / "curve.csv")
    assert [r["epoch"] for r in curve] == list(range(1, 6))
    best = max(curve, key=lambda r: (r["val_acc"], -r["val_loss"]))
    ckpt = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert ckpt["extra"]["epoch"] == best["epoch"] == summary["best"]["epoch"]
    assert best["val_acc"] >= 0.85 and curve[-1]["train_loss"] < curve[0]["train_loss"]
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["spec"]["arch"] == "cnn-mstcn" and config["args"]["lr"] == 3e-3
    assert config["dataset"]["objects"]["cube_a"] == "test"
    assert (tmp_path / "run" / "curve.png").stat().st_size > 1000

    m = evaluate_run(tmp_path / "run", ds.root, backbone=bb, progress=False, **TINY)
    assert m["accuracy"] >= 0.85 and m["n"] == len(ds.windows("test"))
    assert set(m["per_object"]) == {"cube_a", "ball_a"} and set(m["per_category"]) == {"prism", "sphere"}
    assert sum(map(sum, m["confusion"])) == m["n"]
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["accuracy"] == m["accuracy"] and (tmp_path / "run" / "confusion.png").exists()


def _weights_sum(model) -> float:
    return float(sum(p.detach().double().sum() for p in model.state_dict().values()))


def test_resume_continues_to_the_same_result(ds, tmp_path):
    seen = {"full": [], "part": []}                  # after_epoch's calls: (epoch, the model's weights)
    _train(ds, tmp_path / "full", epochs=3, model="cnn-tcn",
           after_epoch=lambda e, m: seen["full"].append((e, _weights_sum(m))))
    _train(ds, tmp_path / "part", epochs=1, model="cnn-tcn",
           after_epoch=lambda e, m: seen["part"].append((e, _weights_sum(m))))
    with pytest.raises(UserError, match="already holds a run"):
        _train(ds, tmp_path / "part", epochs=3, model="cnn-tcn")
    with pytest.raises(UserError, match="another model"):
        _train(ds, tmp_path / "part", epochs=3, model="cnn-lstm", resume=True)
    _train(ds, tmp_path / "part", epochs=3, model="cnn-tcn", resume=True,
           after_epoch=lambda e, m: seen["part"].append((e, _weights_sum(m))))
    # once per epoch, the resumed run only for the epochs it trains, each time with the model that epoch saved
    assert [e for e, _ in seen["part"]] == [e for e, _ in seen["full"]] == [1, 2, 3]
    assert [w for _, w in seen["part"]] == pytest.approx([w for _, w in seen["full"]], rel=1e-6)
    last = torch.load(tmp_path / "part" / "last.pt", weights_only=True)["model"]
    assert float(sum(v.double().sum() for v in last.values())) == pytest.approx(seen["part"][-1][1], rel=1e-9)
    full = read_curve(tmp_path / "full" / "curve.csv")
    part = read_curve(tmp_path / "part" / "curve.csv")
    assert [r["epoch"] for r in part] == [1, 2, 3]
    for a, b in zip(full, part):
        assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-5)
        assert a["val_acc"] == b["val_acc"]


def test_checkpoint_of_another_architecture_is_refused(ds, tmp_path):
    _train(ds, tmp_path / "a", epochs=1, model="cnn-lstm", modality="tactile")
    _train(ds, tmp_path / "b", epochs=1, model="cnn-mstcn", modality="tactile")
    shutil.copy(tmp_path / "a" / "checkpoint.pt", tmp_path / "b" / "checkpoint.pt")
    with pytest.raises(UserError, match="another architecture"):
        evaluate_run(tmp_path / "b", ds.root, progress=False)
    with pytest.raises(UserError, match="no run"):
        evaluate_run(tmp_path / "nothing", ds.root)


def test_metrics_positive_class_is_stable():
    m = compute_metrics([1, 1, 1, 0, 0], [1, 1, 0, 0, 1])
    assert m["confusion"] == [[1, 1], [1, 2]]
    assert m["accuracy"] == pytest.approx(0.6)
    assert m["precision"] == pytest.approx(2 / 3) and m["recall"] == pytest.approx(2 / 3)
    assert m["per_class"]["slip"]["recall"] == pytest.approx(0.5)
    assert m["per_class"]["slip"]["precision"] == pytest.approx(0.5)
    m = compute_metrics([1, 1, 0, 0], [1, 1, 1, 1])
    assert m["recall"] == 1.0 and m["precision"] == 0.5 and m["f1"] == pytest.approx(2 / 3)
    assert m["per_class"]["slip"]["f1"] == 0.0


def test_backbone_resolution():
    name, weights, note = resolve_backbone(None, None)
    assert (name, weights) == ("efficientnet_lite0", "package") and "offline" in note
    assert resolve_backbone("resnet18", "random")[:2] == ("resnet18", None)
    with pytest.raises(UserError, match="not found"):
        resolve_backbone(None, "/no/such/resnet34.pth")
    with pytest.raises(UserError, match="needs --backbone-weights"):
        resolve_backbone("resnet34", None)


def test_bench_epoch_times_with_and_without_cache(ds):
    r = bench_epoch_times(ds.root, backbone=TinyBackbone(), uncached_windows=8, **TINY)
    assert r["windows"] == len(ds.windows("train"))
    # Which is faster is the benchmark's figure (make bench), not a test's: with a tiny backbone the two
    # differ by milliseconds and the order flipped on a busy machine.
    assert r["epoch_cached_s"] > 0 and r["epoch_uncached_s"] > 0


def test_cli_end_to_end_640x480_and_compare(tmp_path, capsys, monkeypatch):
    """The real CLI on full-size frames: build, train two runs (resnet18, random weights), evaluate, compare."""
    data = make_data(tmp_path / "data", objects={"p": "prism", "q": "prism", "s": "sphere"},
                     trials_per_label=1, n_valid=5, pre=1, post=0, size=(640, 480))
    assert run_cli(["dataset", "build", "--data", str(data), "--out", str(tmp_path / "ds"), "--seq-len", "5",
                    "--test-objects", "p", "--val-objects", "q"], monkeypatch) == 0
    common = ["--dataset", str(tmp_path / "ds"), "--epochs", "2", "--no-progress"]
    assert run_cli(["train", *common, "--out", str(tmp_path / "r1"), "--backbone", "resnet18",
                    "--backbone-weights", "random", "--modality", "both", "--image-size", "128x96"],
                   monkeypatch) == 0
    # the input size is the run's: recorded, in the cache key, used by evaluate and by the live monitor
    info = json.loads((tmp_path / "r1" / "config.json").read_text())["backbone"]
    assert info["image_size"] == [128, 96] and "128x96" in info["preprocess_id"]
    caches = sorted(d.name for d in (tmp_path / "ds" / "cache").iterdir())
    assert len(caches) == 1 and "area128x96" in caches[0]
    from rig.monitor.streaming import StreamingMonitor
    mon = StreamingMonitor(tmp_path / "r1")
    assert mon.image_size == (128, 96) and "at 128x96" in mon.description
    assert run_cli(["train", *common, "--out", str(tmp_path / "r2"), "--model", "cnn-lstm",
                    "--modality", "tactile"], monkeypatch) == 0
    for run in ("r1", "r2"):
        assert run_cli(["evaluate", "--run", str(tmp_path / run), "--dataset", str(tmp_path / "ds"),
                        "--no-progress"], monkeypatch) == 0
    assert len(list((tmp_path / "ds" / "cache").iterdir())) == 1     # evaluate reused the run's 128x96 cache
    capsys.readouterr()
    assert run_cli(["train", *common, "--out", str(tmp_path / "r1"), "--backbone", "resnet18",
                    "--backbone-weights", "random", "--modality", "both", "--resume"], monkeypatch) == 2
    assert "--image-size 128x96" in capsys.readouterr().err
    assert run_cli(["train", *common, "--out", str(tmp_path / "r5"), "--image-size", "128by96"], monkeypatch) == 2
    assert "--image-size" in capsys.readouterr().err and not (tmp_path / "r5").exists()
    assert run_cli(["evaluate", "--compare", str(tmp_path / "r1"), str(tmp_path / "r2")], monkeypatch) == 0
    table = capsys.readouterr().out
    assert "r1" in table and "cnn-lstm" in table and "resnet18 @128x96 (random)" in table and "(paper)" in table
    rows = compare_runs([tmp_path / "r1", tmp_path / "r2"])
    assert f"{100 * rows[0]['accuracy']:.2f}" in format_table(rows)
    # bad input: one line on stderr, exit 2
    assert run_cli(["train", *common, "--out", str(tmp_path / "r3"), "--backbone-weights", "/no/file.pth"],
                   monkeypatch) == 2
    assert "not found" in capsys.readouterr().err
    assert run_cli(["train", "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "r4")], monkeypatch) == 2
    assert "not found" in capsys.readouterr().err
    assert run_cli(["evaluate", "--compare", str(tmp_path / "r4")], monkeypatch) == 2


def test_torchrun_two_cpu_processes(tmp_path):
    """DDP with gloo: 2 ranks share cache building and epochs; only rank 0 writes the run folder."""
    data = make_data(tmp_path / "data", objects={"p": "prism", "q": "prism", "s": "sphere", "t": "sphere"},
                     trials_per_label=1, n_valid=6, pre=1, post=0)
    ds = build_dataset(data, tmp_path / "ds", seq_len=5, test_objects="p", val_objects="q")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "rig.cli", "train", "--dataset", str(ds.root), "--out", str(out), "--epochs", "2",
           "--backbone", "resnet18", "--backbone-weights", "random", "--device", "cpu", "--no-progress"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.count("trained cnn-mstcn/both") == 1
    config = json.loads((out / "config.json").read_text())
    assert config["world_size"] == 2
    with open(out / "curve.csv") as f:
        assert [r["epoch"] for r in csv.DictReader(f)] == ["1", "2"]
    cache = next((ds.root / "cache").glob("resnet18__random__*"))
    assert len(list(cache.glob("*.npz"))) == len(ds.trials("train") + ds.trials("val"))
    from rig.models.checkpoint import load_checkpoint
    model, spec, extra = load_checkpoint(out / "checkpoint.pt")
    assert spec["visual_dim"] == 512 and extra["epoch"] in (1, 2)


def test_lead_in_dataset_trains_and_times_decisions_over_every_lift_window(tmp_path, monkeypatch):
    """Training leaves out slip windows from before the slip shows; the decision timing still scores them."""
    track = [0.0, 0.0, 1.5] + [3.0] * 10
    data = make_data(tmp_path / "data", trials_per_label=1, n_valid=13, pre=12, post=0,
                     extra_meta={"evidence": {"label": 0, "image_track_mm": track, "image_reliable": True}})
    assert run_cli(["dataset", "build", "--data", str(data), "--out", str(tmp_path / "ds"), "--lead-in", "12",
                    "--test-objects", "cube_a,ball_a", "--val-objects", "can_a"], monkeypatch) == 0
    ds = load_dataset(tmp_path / "ds")
    first_valid, seq_len = 12, 13
    slip_lift_frames = {w["start"] + seq_len - 1 - first_valid for w in ds.windows("test") if w["label"] == 0}
    assert min(slip_lift_frames) == 2                           # lift frames 0 and 1 left out of the data
    assert run_cli(["train", "--dataset", str(tmp_path / "ds"), "--out", str(tmp_path / "run"), "--epochs", "2",
                    "--modality", "tactile", "--no-progress"], monkeypatch) == 0
    m = evaluate_run(tmp_path / "run", tmp_path / "ds", progress=False)
    t = m["decision_timing"]
    assert t["slip_trials"] == 2 and t["stable_trials"] == 2
    assert all(e["first_window_end"] == 0 for e in t["trials"])  # every trial scored from its first lift frame
    assert m["n"] == len(ds.windows("test"))                    # the metrics stay on the dataset's windows
    # one load serves both window sets: the selected bank is what a bank built over every lift window holds
    from rig.learning.evaluate import every_lift_window
    from rig.learning.window_bank import WindowBank
    bank = WindowBank(ds, "test", None, True)
    every = every_lift_window(ds)
    sel, built = bank.select(every.windows("test")), WindowBank(every, "test", None, True)
    ids = torch.arange(len(built))
    assert len(sel) == len(built) > len(bank) and sel.tactile is bank.tactile
    assert all(torch.equal(a, b) for a, b in zip(sel.batch(ids, "cpu")[1:], built.batch(ids, "cpu")[1:]))
    assert sel.trials == built.trials and sel.starts == built.starts
    with pytest.raises(ValueError, match="not loaded"):
        bank.select(every.windows("train"))
    # The rule chosen on validation is recorded in the run and used by the next evaluation.
    assert run_cli(["evaluate", "--run", str(tmp_path / "run"), "--dataset", str(tmp_path / "ds"), "--split", "val",
                    "--choose-rule", "--no-progress"], monkeypatch) == 0
    rule = json.loads((tmp_path / "run" / "config.json").read_text())["decision"]
    assert rule["chosen_on"] == "val" and rule["objects"] == ["can_a"] and len(rule["candidates"]) == 24
    t2 = evaluate_run(tmp_path / "run", tmp_path / "ds", progress=False)["decision_timing"]
    assert (t2["threshold"], t2["confirm"]) == (rule["threshold"], rule["confirm"])


def test_visual_dropout_zeroes_whole_windows_at_its_rate():
    from rig.learning.train import drop_windows
    torch.manual_seed(0)
    x = torch.rand(4000, 5, 3) + 0.1
    out = drop_windows(x, 0.25)
    zeroed = (out == 0).flatten(1).all(1)
    kept = (out == x).flatten(1).all(1)
    assert bool((zeroed | kept).all())                     # a window is dropped whole or kept as it was
    assert 0.22 < float(zeroed.float().mean()) < 0.28
    assert torch.equal(drop_windows(x, 0.0), x)

"""`rig experiment li2018` on a tiny synthetic optical dataset: folds, no leakage, table/JSON, resume, refusals."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import rig.cli
import rig.train
from protocols.trial_files import TrialWriter, trial_name
from rig.errors import UserError
from rig.experiment import ExperimentConfig, fold_plan, run_experiment, t_interval
from tests.conftest_learning import TinyBackbone, tiny_preprocess

TINY = {"preprocess": tiny_preprocess, "preprocess_id": "tiny"}
OBJECTS = ("bottle", "cup", "mug")
CONFIGS = ["cnn-mstcn/both", "cnn-mstcn/tactile"]
N_FRAMES = 10


def _optical_trial(data: Path, obj: str, index: int, label: int, shade: int) -> None:
    """A grasp with a learnable signature: on slip the object drifts down the camera image and the gel's contact
    blob fades; stable grasps hold both still."""
    rng = np.random.default_rng(index * 31 + label + shade)
    w = TrialWriter(data / obj / trial_name(index))
    rows = []
    for i in range(N_FRAMES):
        phase = i / (N_FRAMES - 1)
        cam = np.full((24, 32, 3), 80, np.uint8)
        top = 6 + (int(10 * phase) if label == 0 else 0)
        cam[top:top + 8, 10:22] = (shade, 60, 200)
        gel = np.full((24, 32, 3), 40, np.uint8)
        gel[8:16, 12:20] = int(220 * (1 - 0.8 * phase)) if label == 0 else 220
        w.add_frame(i, np.clip(cam + rng.integers(0, 5, cam.shape), 0, 255).astype(np.uint8))
        w.add_tactile_frame(i, np.clip(gel + rng.integers(0, 5, gel.shape), 0, 255).astype(np.uint8))
        rows.append({"frame": i, "t": i / 30.0, "cam_seq": i, "phase": "lift"})
    w.write_frames(rows)
    w.commit({"object": obj, "trial": index, "backend": "synthetic", "label": label, "category": "li2018",
              "valid_frames": [0, N_FRAMES - 1]})


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("optical_data")
    for k, obj in enumerate(OBJECTS):
        for j in range(4):
            _optical_trial(root, obj, j, j % 2, 60 + 60 * k)
    return root


def _cfg(data, out, **kw):
    return ExperimentConfig(data=str(data), out=str(out), **{"epochs": 2, "seq_len": 4, "progress": False,
                                                             "configs": list(CONFIGS), **kw})


@pytest.fixture(scope="module")
def finished(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("exp") / "li"
    bb, log = TinyBackbone(), []
    report = run_experiment(_cfg(data, out), backbone=bb, log=log.append, **TINY)
    return out, report, bb, log


def test_fold_plan_holds_each_object_out_once_and_validates_on_another():
    objects = [f"o{i}" for i in range(8)]
    folds = fold_plan(list(reversed(objects)))
    assert [f["test"] for f in folds] == objects
    assert sorted(f["val"] for f in folds) == objects                 # every object validates exactly once
    for f in folds:
        assert f["val"] != f["test"] and len(f["train"]) == 6
        assert set(f["train"]) | {f["val"], f["test"]} == set(objects)
    with pytest.raises(UserError, match="at least 3 objects"):
        fold_plan(["a", "b"])


def test_t_interval_matches_the_formula():
    ci = t_interval([0.5, 0.7, 0.9])
    half = 4.303 * 0.2 / math.sqrt(3)                                  # t(0.975, 2) = 4.303, s = 0.2
    assert ci["mean"] == pytest.approx(0.7) and ci["sd"] == pytest.approx(0.2)
    assert (ci["low"], ci["high"]) == (pytest.approx(0.7 - half), pytest.approx(0.7 + half))
    assert math.isnan(t_interval([0.8])["low"])


def test_no_leakage_of_the_held_out_object(finished):
    out, report, _, _ = finished
    folds = report["settings"]["folds"]
    assert [f["test"] for f in folds] == list(OBJECTS)
    for f in folds:
        manifest = json.loads((out / "folds" / f["test"] / "manifest.json").read_text())
        split_of = {o: v["split"] for o, v in manifest["objects"].items()}
        assert split_of[f["test"]] == "test" and split_of[f["val"]] == "val"
        assert all(w["object"] != f["test"] for w in manifest["windows"] if w["split"] != "test")
        for cfg in CONFIGS:
            run = out / "runs" / cfg.replace("/", "_") / f["test"]
            trained_on = json.loads((run / "config.json").read_text())["dataset"]["objects"]
            assert [o for o, s in trained_on.items() if s == "test"] == [f["test"]]
            result = json.loads((run / "result.json").read_text())
            tested = {t.split("/")[0] for t in result["windows"]["trial"]}
            assert tested == {f["test"]}
            assert len(result["windows"]["y_true"]) == 4 * (N_FRAMES - 4 + 1)   # 4 grasps x 7 windows


def test_table_and_json_are_written_with_the_papers_numbers(finished):
    out, report, _, _ = finished
    md = (out / "results.md").read_text()
    saved = json.loads((out / "results.json").read_text())
    assert [r["config"] for r in saved["rows"]] == CONFIGS
    assert "79.28" in md and "73.09" in md and "| cnn-mstcn | tactile |" in md and "95 % CI" in md
    for row in saved["rows"]:
        assert set(row["fold_accuracy"]) == set(OBJECTS)
        results = [json.loads((out / "runs" / row["config"].replace("/", "_") / o / "result.json").read_text())
                   for o in OBJECTS]
        assert row["fold_accuracy"] == {r["test"]: r["metrics"]["accuracy"] for r in results}
        y_true = sum((r["windows"]["y_true"] for r in results), [])
        y_pred = sum((r["windows"]["y_pred"] for r in results), [])
        assert row["pooled"]["n"] == len(y_true) == 3 * 28
        assert row["pooled"]["accuracy"] == pytest.approx(np.mean(np.array(y_true) == np.array(y_pred)))
        assert f"{100 * row['pooled']['accuracy']:.2f}" in md
    assert saved["stable_fraction"] == pytest.approx(0.5)


def test_the_cache_is_built_once_for_all_folds_and_models(finished):
    out, _, bb, _ = finished
    assert bb.frames_seen == 2 * len(OBJECTS) * 4 * N_FRAMES          # camera + gel, every frame exactly once
    assert sorted(p.name for p in (out / "cache").iterdir()) == ["tiny__fixed__tiny",
                                                                 "tiny__fixed__tiny__tactile_color"]


def test_rerun_skips_finished_folds_and_redoes_only_the_missing_one(finished, data):
    out, first, _, _ = finished
    redo = out / "runs" / "cnn-mstcn_tactile" / "cup"
    kept = out / "runs" / "cnn-mstcn_both" / "mug" / "result.json"
    kept_mtime = kept.stat().st_mtime_ns
    (redo / "result.json").unlink()
    bb, log = TinyBackbone(), []
    again = run_experiment(_cfg(data, out), backbone=bb, log=log.append, **TINY)
    assert bb.frames_seen == 0                                        # the shared cache was complete
    assert sum("skipped" in line for line in log) == 2 * len(OBJECTS) - 1
    assert any(line.startswith("cnn-mstcn/tactile fold cup: test accuracy") for line in log)
    assert kept.stat().st_mtime_ns == kept_mtime and (redo / "result.json").exists()
    # the redone fold resumed from its finished last.pt: same checkpoint, same predictions
    assert again["rows"][1]["fold_accuracy"] == first["rows"][1]["fold_accuracy"]


def test_other_settings_into_the_same_folder_are_refused(finished, data):
    out = finished[0]
    with pytest.raises(UserError, match="other settings .*epochs"):
        run_experiment(_cfg(data, out, epochs=3), backbone=TinyBackbone(), **TINY)


def test_array_tactile_data_is_refused(tmp_path):
    from tests.conftest_learning import make_data
    data = make_data(tmp_path / "data", trials_per_label=1, n_valid=5, size=(16, 12))
    with pytest.raises(UserError, match="optical"):
        run_experiment(_cfg(data, tmp_path / "out"), backbone=TinyBackbone(), **TINY)


def test_cli_runs_and_prints_the_table(data, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(rig.cli, "COMMAND_MODULES", ["rig.commands.experiment"])
    monkeypatch.setattr(rig.train, "load_backbone", lambda name, weights: TinyBackbone())
    code = rig.cli.main(["experiment", "li2018", "--data", str(data), "--out", str(tmp_path / "e"), "--epochs", "1",
                         "--seq-len", "4", "--configs", "cnn-lstm/both", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0 and "| cnn-lstm | both |" in out and "79.28" in out
    assert (tmp_path / "e" / "results.md").exists()
    assert rig.cli.main(["experiment", "li2018", "--data", str(tmp_path / "nope"), "--out",
                         str(tmp_path / "e2"), "--no-progress"]) == 2
    assert "not found" in capsys.readouterr().err

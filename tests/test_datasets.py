"""Dataset building: windows, object splits, refusals, tactile encoding, `rig dataset` CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from protocols.trial_files import read_trial
from rig.learning import tactile_encoding
from rig.learning.datasets import build_dataset, load_dataset, split_objects, trial_windows
from rig.errors import UserError
from tests.conftest_learning import make_data, make_trial, run_cli


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_data(tmp_path_factory.mktemp("data"))


def test_windows_stride_one_over_valid_frames():
    assert len(trial_windows(3, 23, 13)) == 9            # 21 valid frames -> 9 windows, as in the paper
    assert trial_windows(3, 23, 13)[0] == 3 and trial_windows(3, 23, 13)[-1] == 11
    assert trial_windows(0, 4, 13) == []


def test_build_splits_by_object_and_records_windows(data, tmp_path):
    ds = build_dataset(data, tmp_path / "ds", seq_len=13, test_objects="cube_a,ball_a", val_objects="can_a")
    m = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert m["objects"]["cube_a"]["split"] == "test" and m["objects"]["can_a"]["split"] == "val"
    assert {o for o, v in m["objects"].items() if v["split"] == "train"} == {"cube_b", "ball_b", "can_b"}
    # 6 objects x 4 trials x 9 windows; every window's split is its object's
    assert len(m["windows"]) == 6 * 4 * 9
    for w in m["windows"]:
        assert w["split"] == m["objects"][w["object"]]["split"]
        assert not w["trial"].startswith("/") and w["trial"].startswith(w["object"] + "/")
        assert 3 <= w["start"] <= 23 - 13 + 1
    assert m["tactile"]["scale"] == list(tactile_encoding.SCALE)
    train_objects = set(ds.objects("train"))
    assert not train_objects & set(ds.objects("test")) and not train_objects & set(ds.objects("val"))
    assert load_dataset(tmp_path / "ds").summary()["splits"]["test"]["windows"] == 2 * 4 * 9


def test_fraction_split_is_seeded_and_stratified():
    cats = {f"{c}{i}": c for c in ("prism", "sphere", "cylinder", "composite") for i in range(3)}
    a = split_objects(cats, test_frac=0.25, val_frac=0.15, seed=3)
    assert a == split_objects(cats, test_frac=0.25, val_frac=0.15, seed=3)
    assert list(a.values()).count("test") == 3 and list(a.values()).count("val") == 2
    # stratified: the 3 test objects come from 3 different categories
    assert len({cats[o] for o, s in a.items() if s == "test"}) == 3
    others = [split_objects(cats, test_frac=0.25, val_frac=0.15, seed=s) for s in range(8)]
    assert len({tuple(sorted(o for o, v in b.items() if v == "test")) for b in others}) > 1


def test_refuses_leaking_unknown_and_empty_splits(data, tmp_path):
    with pytest.raises(UserError, match="leaking"):
        build_dataset(data, tmp_path / "x", test_objects="cube_a", val_objects="cube_a,can_a")
    with pytest.raises(UserError, match="not in the data"):
        build_dataset(data, tmp_path / "x", test_objects="nothing_here")
    with pytest.raises(UserError, match="val split is empty"):
        build_dataset(data, tmp_path / "x", test_objects="cube_a", val_frac=0.0)
    assert not (tmp_path / "x" / "manifest.json").exists()


def test_refuses_one_label_and_manifest_tampered_into_leak(tmp_path):
    for k, obj in enumerate(("a", "b", "c")):
        for j in range(2):
            make_trial(tmp_path / "one", obj, j, 1, seed=k)
    with pytest.raises(UserError, match="one label only"):
        build_dataset(tmp_path / "one", tmp_path / "ds1", test_objects="a", val_objects="b")
    # train with one label only (the slip trials all belong to test and val objects)
    for j, (obj, lab) in enumerate((("a", 0), ("b", 0))):
        make_trial(tmp_path / "one", obj, 5 + j, lab, seed=9)
    with pytest.raises(UserError, match="train split holds only stable"):
        build_dataset(tmp_path / "one", tmp_path / "ds1", test_objects="a", val_objects="b")

    good = make_data(tmp_path / "good", objects={"p": "prism", "q": "prism", "r": "sphere"}, trials_per_label=1)
    build_dataset(good, tmp_path / "ds2", test_objects="p", val_objects="q")
    path = tmp_path / "ds2" / "manifest.json"
    m = json.loads(path.read_text())
    m["windows"][0]["split"] = "train" if m["windows"][0]["split"] != "train" else "test"
    path.write_text(json.dumps(m))
    with pytest.raises(UserError, match="leaking"):
        load_dataset(tmp_path / "ds2")
    with pytest.raises(UserError, match="not found"):
        load_dataset(tmp_path / "nowhere")


def test_label_sources_flags_and_short_trials(tmp_path):
    data = tmp_path / "d"
    for k, obj in enumerate(("a", "b", "c")):
        make_trial(data, obj, 0, 1, seed=k)
        make_trial(data, obj, 1, 0, seed=k, evidence_label=1)            # evidence disagrees with schedule
        make_trial(data, obj, 2, 0, seed=k, flags=["dropped_frames"])
        make_trial(data, obj, 3, 1, seed=k, n_valid=8)                    # too short for seq_len 13
        make_trial(data, obj, 4, 0, seed=k)
    ds = build_dataset(data, tmp_path / "s", test_objects="a", val_objects="b")
    assert len(ds.trials()) == 12 and ds.manifest["skipped"] == {"fewer than 13 valid frames": 3}
    assert {t["path"]: t["label"] for t in ds.trials()}["a/trial_001"] == 0
    ev = build_dataset(data, tmp_path / "e", test_objects="a", val_objects="b", label="evidence",
                       drop_flagged=True)
    labels = {t["path"]: t["label"] for t in ev.trials()}
    assert len(labels) == 9 and labels["a/trial_001"] == 1 and "a/trial_002" not in labels
    assert ev.manifest["skipped"]["flagged"] == 3
    assert all(w["label"] == labels[w["trial"]] for w in ev.windows())


def test_tactile_encoding_is_baseline_subtracted_fixed_range_and_invertible(tmp_path):
    trial = read_trial(make_trial(tmp_path, "a", 0, 0, seed=1))
    raw, base = trial.tactile(), trial.tactile_baseline()
    enc = tactile_encoding.encode_array(raw, base)
    assert enc.dtype == np.float32 and enc.shape == (raw.shape[0], 2, 3, 4, 4)
    assert np.abs(enc).max() <= tactile_encoding.CLIP
    # before contact the reading is the baseline (noise of a few counts)
    assert np.abs(enc[0]).max() < 10 / 2000
    # Z channel after contact: ~4000 counts / 8000
    assert enc[3, :, 2].mean() == pytest.approx(4000 / 8000, abs=0.01)   # first valid frame
    assert np.array_equal(tactile_encoding.decode_array(enc, base), raw.astype(np.int64))
    one = tactile_encoding.encode_array(raw, base, sensors=[0])
    assert one.shape[1] == 1 and np.array_equal(one[:, 0], enc[:, 0])
    with pytest.raises(ValueError):
        tactile_encoding.check_params({**tactile_encoding.encoding_params(), "scale": [1, 1, 1]})


def test_cli_build_and_info(data, tmp_path, capsys, monkeypatch):
    rc = run_cli(["dataset", "build", "--data", str(data), "--out", str(tmp_path / "ds"), "--seq-len", "5",
               "--test-frac", "0.34", "--val-frac", "0.17", "--seed", "1", "--sensors", "1"], monkeypatch)
    assert rc == 0
    out = capsys.readouterr().out
    assert "windows" in out
    ds = load_dataset(tmp_path / "ds")
    assert ds.seq_len == 5 and ds.sensors == [0] and len(ds.windows()) == 6 * 4 * 17
    assert run_cli(["dataset", "info", "--dataset", str(tmp_path / "ds")], monkeypatch) == 0
    out = capsys.readouterr().out
    for word in ("train", "val", "test", "cube_a", "sphere", "stable"):
        assert word in out
    assert run_cli(["dataset", "info", "--dataset", str(tmp_path / "missing")], monkeypatch) == 2
    assert "not found" in capsys.readouterr().err


def test_lead_in_windows_reach_back_before_the_lift(data, tmp_path):
    plain = build_dataset(data, tmp_path / "plain", seq_len=13, test_objects="cube_a,ball_a", val_objects="can_a")
    lead = build_dataset(data, tmp_path / "lead", seq_len=13, test_objects="cube_a,ball_a", val_objects="can_a",
                         lead_in=12)
    # 21 valid frames (3..23) behind only 3 pre-lift frames: a lead-in of 12 is cut at frame 0, so windows start
    # at 0..11 (3 more per trial than the paper's 3..11) and the first ends at frame 12 (lift frame 9).
    starts = sorted({w["start"] for w in lead.windows() if w["trial"] == "cube_a/trial_000"})
    assert starts == list(range(0, 23 - 13 + 2))
    assert len(lead.windows()) == len(plain.windows()) + 6 * 4 * 3
    row = next(t for t in lead.trials() if t["path"] == "cube_a/trial_000")
    assert row["valid_frames"] == [3, 23] and row["frames"] == [0, 23]
    assert lead.manifest["lead_in"] == 12 and plain.manifest["lead_in"] == 0
    assert "frames" not in plain.trials()[0]
    from rig.learning.features import window_needs
    assert window_needs(lead)["cube_a/trial_000"] == list(range(0, 24))
    assert window_needs(plain)["cube_a/trial_000"] == list(range(3, 24))
    with pytest.raises(UserError, match="--lead-in"):
        build_dataset(data, tmp_path / "bad", seq_len=13, lead_in=13)


def test_lead_in_leaves_out_slip_windows_from_before_the_recording_shows_the_slip(tmp_path):
    data = tmp_path / "data"
    track = [0.0, 0.0, 0.5, 1.2] + [2.0] * 17              # image track from the first lift frame (frame 12)
    for obj, cat in (("cube", "prism"), ("ball", "sphere"), ("can", "cylinder")):
        make_trial(data, obj, 0, 0, pre=12, category=cat,
                   extra_meta={"evidence": {"label": 0, "image_track_mm": track, "image_reliable": True}})
        make_trial(data, obj, 1, 1, pre=12, category=cat)
        make_trial(data, obj, 2, 0, pre=12, category=cat)  # no track: keeps every window
    ds = build_dataset(data, tmp_path / "ds", seq_len=13, test_objects="cube", val_objects="ball", lead_in=12)
    ends = lambda rel: sorted(w["start"] + 12 for w in ds.windows() if w["trial"] == rel)  # noqa: E731
    assert ends("cube/trial_000") == list(range(15, 33))    # 1.2 mm at lift frame 3 = frame 15
    assert ends("cube/trial_001") == ends("cube/trial_002") == list(range(12, 33))
    rows = {t["path"]: t for t in ds.trials()}
    assert rows["cube/trial_000"]["slip_visible_frame"] == 15 and rows["cube/trial_002"]["slip_visible_frame"] is None
    strict = build_dataset(data, tmp_path / "ds2", seq_len=13, test_objects="cube", val_objects="ball", lead_in=12,
                           slip_visible_mm=0.4)
    assert min(w["start"] + 12 for w in strict.windows() if w["trial"] == "cube/trial_000") == 14

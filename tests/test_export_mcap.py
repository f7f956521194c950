"""`rig export mcap` on a simulated collection, read back with the mcap reader: one camera message per frame
(the JPEG bytes as recorded), log times equal to the capture times, the tactile reading equal to tactile.npy,
the native-rate stream and the monitor's p(slip) where a trial has a monitor.csv."""
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from protocols.trial_files import list_trials
from rig.cli import main
from rig.exports.foxglove_messages import (TOPIC_CAMERA, TOPIC_MONITOR, TOPIC_STATE, TOPIC_TACTILE_NATIVE,
                                           TOPIC_TACTILE_READING, TOPIC_TRIAL, seconds_to_ns, tactile_map_topic)


def rig(*args) -> int:
    return main([str(a) for a in args])


class JsonDecoderFactory(DecoderFactory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def read_mcap(path: Path) -> dict[str, list]:
    """topic -> [(log_time, schema name, decoded message)] in file order: protobuf messages through the schema
    the file carries, JSON messages as dicts."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        for schema, channel, msg, decoded in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg.log_time, schema.name, decoded))
    return out


@pytest.fixture(scope="module")
def data_export(sim_collection, tmp_path_factory):
    digest = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in sim_collection.rglob("*") if p.is_file()}
    out = tmp_path_factory.mktemp("mcap") / "all.mcap"
    assert rig("export", "mcap", sim_collection, "--out", out, "--quiet") == 0
    assert digest == {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in sim_collection.rglob("*") if p.is_file()}
    return read_mcap(out), list_trials(sim_collection)


def test_one_image_per_frame_at_the_capture_times(data_export):
    topics, trials = data_export
    frames = [(seconds_to_ns(r["t"]), t, i) for t in trials for i, r in enumerate(t.frames)]
    images = topics[TOPIC_CAMERA]
    assert len(images) == len(frames) == sum(t.n_frames for t in trials)
    for (log_time, schema, img), (ns, trial, i) in zip(images, frames):
        assert schema == "foxglove.CompressedImage" and log_time == ns
        assert img.format == "jpeg" and img.data == trial.image_path(i).read_bytes()
        assert img.timestamp.seconds * 10**9 + img.timestamp.nanos == ns
    assert [m[0] for m in topics[TOPIC_STATE]] == [f[0] for f in frames]
    assert [m[2]["object"] for m in topics[TOPIC_TRIAL]] == [t.object for t in trials]


def test_tactile_payload_equals_tactile_npy(data_export):
    topics, trials = data_export
    readings = [m[2] for m in topics[TOPIC_TACTILE_READING]]
    expected = np.concatenate([t.tactile() for t in trials])
    assert np.array_equal(np.array([r["raw"] for r in readings], dtype=np.uint16), expected)
    assert [m[0] for m in topics[TOPIC_TACTILE_READING]] == [seconds_to_ns(r["t"]) for t in trials for r in t.frames]
    # the maps: counts above the baseline, one 4x4 float image per sensor and axis
    first = trials[0]
    z_left = topics[tactile_map_topic(0, "z")][0][2]
    assert (z_left.width, z_left.height, z_left.encoding) == (4, 4, "32FC1")
    plane = np.frombuffer(z_left.data, dtype="<f4").reshape(4, 4)
    want = first.tactile()[0, 0, :, :, 2].astype(np.float32) - first.tactile_baseline()[0, :, :, 2].astype(np.float32)
    assert np.allclose(plane, want, atol=1e-3)
    native = topics[TOPIC_TACTILE_NATIVE]
    raws = [t.tactile_raw() for t in trials]
    assert len(native) == sum(len(r["t"]) for r in raws)
    first_native = [m[2] for m in native[:len(raws[0]["t"])]]
    assert np.array_equal(np.array([m["raw"] for m in first_native], dtype=np.uint16), raws[0]["xyz"])
    assert [m[0] for m in native[:len(raws[0]["t"])]] == [seconds_to_ns(t) for t in raws[0]["t"]]


def test_one_trial_with_a_monitor_log(sim_collection, tmp_path):
    """A trial folder exports alone; its monitor.csv becomes /monitor/slip at the frames' capture times."""
    trial = list_trials(sim_collection)[-1]
    copy = tmp_path / trial.object / trial.path.name
    shutil.copytree(trial.path, copy)
    rows = ["frame,t_capture,t_decision,latency_ms,compute_ms,p_slip,slip,skipped_before,phase,handoff_ms"]
    for i in range(0, trial.n_frames, 3):
        t = trial.frames[i]["t"]
        p = "" if i < 12 else f"{i / trial.n_frames:.6f}"
        slip = "" if i < 12 else str(int(i > trial.n_frames // 2))
        rows.append(f"{i},{t:.6f},{t + 0.02:.6f},20.000,15.000,{p},{slip},0,{trial.frames[i]['phase']},1.000")
    (copy / "monitor.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "one.mcap"
    assert rig("export", "mcap", copy, "--out", out, "--quiet") == 0
    topics = read_mcap(out)
    assert len(topics[TOPIC_CAMERA]) == trial.n_frames
    mon = [(m[0], m[2]) for m in topics[TOPIC_MONITOR]]
    assert len(mon) == len(rows) - 1
    for log_time, m in mon:
        assert log_time == seconds_to_ns(trial.frames[m["frame"]]["t"])
        if m["frame"] < 12:
            assert m["p_slip"] is None and m["slip"] is None
        else:
            assert m["p_slip"] == pytest.approx(m["frame"] / trial.n_frames, abs=1e-6)
            assert m["slip"] == (m["frame"] > trial.n_frames // 2)


def test_bad_source_and_existing_output(sim_collection, tmp_path, capsys):
    assert rig("export", "mcap", tmp_path / "nothing", "--out", tmp_path / "x.mcap") == 2
    assert capsys.readouterr().err.startswith("rig: error:")
    existing = tmp_path / "y.mcap"
    existing.write_bytes(b"keep")
    assert rig("export", "mcap", sim_collection, "--out", existing, "--quiet") == 2
    assert "already exists" in capsys.readouterr().err and existing.read_bytes() == b"keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["y.mcap"]

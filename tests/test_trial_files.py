"""The trial format: array and optical tactile kinds, reading version 1, the atomic commit, error messages."""
from __future__ import annotations

import json

import numpy as np
import pytest

from protocols import trial_files as tf
from protocols.trial_files import TrialFormatError, TrialWriter, list_trials, read_trial


def _image(seed: int, h: int = 48, w: int = 64) -> np.ndarray:
    """A smooth image (JPEG keeps it close) that differs per seed."""
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([(x * 4 + seed * 20) % 256, (y * 5) % 256, np.full_like(x, 40 + seed * 10)], axis=-1)
    return img.astype(np.uint8)


def _rows(n: int) -> list[dict]:
    return [{"frame": i, "t": i / 30.0, "cam_seq": 100 + i, "phase": "lift"} for i in range(n)]


def _meta(obj: str, trial: int, **extra) -> dict:
    return {"object": obj, "trial": trial, "backend": "test", "label": 1, "valid_frames": [0, 2], **extra}


def _write_array_trial(path, n: int = 3, sensors: int = 2):
    w = TrialWriter(path)
    for i in range(n):
        w.add_frame(i, _image(i))
    w.write_frames(_rows(n))
    tactile = (np.arange(n * sensors * 48, dtype=np.uint16) + 32000).reshape(n, sensors, 4, 4, 3)
    w.write_tactile(tactile)
    return w, tactile


def test_array_trial_round_trip_declares_its_kind(tmp_path):
    w, tactile = _write_array_trial(tmp_path / "cup" / "trial_000")
    final = w.commit(_meta("cup", 0))
    meta = json.loads((final / "meta.json").read_text())
    assert meta["format_version"] == tf.FORMAT_VERSION == 2
    assert meta["tactile"] == {"kind": "array", "sensors": 2, "shape": [4, 4, 3]}
    tr = read_trial(final)
    assert tr.tactile_kind == "array"
    np.testing.assert_array_equal(tr.tactile(), tactile)
    assert tr.n_frames == 3 and list(tr.column("cam_seq")) == [100, 101, 102]
    assert np.abs(tr.image(1).astype(int) - _image(1).astype(int)).mean() < 3
    assert list(tr.valid_indices()) == [0, 1, 2]
    with pytest.raises(TrialFormatError, match="meta.json.*tactile\\(\\)"):
        tr.tactile_image(0)


def test_optical_trial_round_trip_keeps_jpeg_bytes(tmp_path):
    final_dir = tmp_path / "mug" / "trial_004"
    w = TrialWriter(final_dir)
    given = []
    for i in range(3):
        w.add_frame(i, _image(i))
        jpeg = tf.encode_jpeg(_image(i + 5))
        given.append(jpeg)
        w.add_tactile_frame(i, jpeg=jpeg)
    w.write_frames(_rows(3))
    final = w.commit(_meta("mug", 4, tactile={"kind": "optical", "source": "gelsight"}))
    tr = read_trial(final)
    assert tr.tactile_kind == "optical"
    assert tr.meta["tactile"] == {"kind": "optical", "source": "gelsight", "size": [64, 48]}
    for i in range(3):
        assert tr.tactile_image_path(i).read_bytes() == given[i]
    img = tr.tactile_image(2)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    assert np.abs(img.astype(int) - _image(7).astype(int)).mean() < 3
    with pytest.raises(TrialFormatError, match="meta.json.*tactile_image"):
        tr.tactile()
    assert not (final / "tactile.npy").exists()


def test_optical_frames_from_rgb_and_inferred_kind(tmp_path):
    w = TrialWriter(tmp_path / "o" / "trial_000")
    w.add_frame(0, _image(0))
    w.add_tactile_frame(0, image_rgb=_image(3, h=30, w=40))
    w.write_frames(_rows(1))
    tr = read_trial(w.commit(_meta("o", 0, valid_frames=[0, 0])))
    assert tr.meta["tactile"] == {"kind": "optical", "size": [40, 30]}
    assert tr.tactile_image(0).shape == (30, 40, 3)


def test_a_trial_holds_one_tactile_kind(tmp_path):
    w, _ = _write_array_trial(tmp_path / "a" / "trial_000")
    with pytest.raises(ValueError, match="one tactile kind"):
        w.add_tactile_frame(0, jpeg=tf.encode_jpeg(_image(0)))
    with pytest.raises(ValueError, match="declares optical"):
        w.commit(_meta("a", 0, tactile={"kind": "optical", "size": [64, 48]}))
    w2 = TrialWriter(tmp_path / "a" / "trial_001")
    w2.add_tactile_frame(0, jpeg=tf.encode_jpeg(_image(0)))
    with pytest.raises(ValueError, match="one tactile kind"):
        w2.write_tactile(np.zeros((1, 2, 4, 4, 3), np.uint16))
    with pytest.raises(ValueError, match="size"):
        w2.commit(_meta("a", 1, tactile={"kind": "optical", "size": [640, 480]}))
    with pytest.raises(ValueError, match="earlier frames"):
        w2.add_tactile_frame(1, jpeg=tf.encode_jpeg(_image(0, h=10, w=10)))
    with pytest.raises(ValueError, match="not a JPEG"):
        w2.add_tactile_frame(1, jpeg=b"\x89PNG....")
    assert list_trials(tmp_path) == []          # nothing was committed


def test_reads_a_version_1_trial(tmp_path):
    """A v1 trial as the v1 writer left it: no "tactile" key, tactile.npy beside the frames."""
    d = tmp_path / "box" / "trial_000"
    (d / "color").mkdir(parents=True)
    (d / "color" / "000000.jpg").write_bytes(tf.encode_jpeg(_image(0)))
    (d / "frames.csv").write_text(",".join(tf.FRAME_COLUMNS) + "\n0,0,7,1.5,close,40,200,2.5,3\n")
    tactile = np.full((1, 2, 4, 4, 3), 33000, np.uint16)
    np.save(d / "tactile.npy", tactile)
    (d / "meta.json").write_text(json.dumps({"format_version": 1, "object": "box", "trial": 0, "label": 0,
                                             "valid_frames": [0, 0]}))
    [tr] = list_trials(tmp_path)
    assert tr.meta["format_version"] == 1 and tr.tactile_kind == "array"
    assert tr.tactile_info["kind"] == "array"
    np.testing.assert_array_equal(tr.tactile(), tactile)
    assert tr.frames[0]["cam_seq"] == 7 and tr.frames[0]["phase"] == "close"


def test_partial_is_never_listed_and_commit_renames(tmp_path):
    final_dir = tmp_path / "cup" / "trial_000"
    w, _ = _write_array_trial(final_dir)
    assert w.partial_dir.is_dir() and not final_dir.exists()
    (w.partial_dir / "meta.json").write_text(json.dumps(_meta("cup", 0)))   # even a complete-looking one
    assert list_trials(tmp_path) == []
    with pytest.raises(TrialFormatError, match=r"trial_000\.partial.*interrupted"):
        read_trial(w.partial_dir)
    w.commit(_meta("cup", 0))
    assert final_dir.is_dir() and not w.partial_dir.exists()
    assert [t.path for t in list_trials(tmp_path)] == [final_dir]


def test_completed_trial_is_never_overwritten(tmp_path):
    final_dir = tmp_path / "cup" / "trial_000"
    w, _ = _write_array_trial(final_dir)
    w.commit(_meta("cup", 0))
    before = (final_dir / "meta.json").read_bytes()
    with pytest.raises(FileExistsError, match="never overwritten"):
        TrialWriter(final_dir)
    # A folder of that name appearing while the trial is written (even an empty one, which rename would
    # silently replace) stops the commit and leaves the partial work in place.
    other = tmp_path / "cup" / "trial_001"
    w2, _ = _write_array_trial(other)
    other.mkdir()
    with pytest.raises(FileExistsError, match="never overwritten"):
        w2.commit(_meta("cup", 1))
    assert w2.partial_dir.is_dir() and list(other.iterdir()) == []
    assert (final_dir / "meta.json").read_bytes() == before


def test_interrupted_partial_is_replaced_by_a_new_writer(tmp_path):
    final_dir = tmp_path / "cup" / "trial_000"
    w, _ = _write_array_trial(final_dir)
    w.abort("power cut")
    assert (w.partial_dir / "INCOMPLETE").read_text() == "power cut\n"
    w2 = TrialWriter(final_dir)
    assert not (w2.partial_dir / "INCOMPLETE").exists()
    with pytest.raises(FileExistsError):
        TrialWriter(final_dir, overwrite_partial=False)


@pytest.mark.parametrize("meta, message", [
    ("{not json", r"meta\.json: not valid JSON"),
    ({"format_version": 9, "object": "o", "trial": 0, "label": 1, "valid_frames": [0, 0]},
     r"meta\.json: format_version 9 is not one this rig reads \(1, 2\)"),
    ({"format_version": 2, "object": "o", "trial": 0, "valid_frames": [0, 0]}, r"meta\.json: missing key 'label'"),
    ({"format_version": 2, "object": "o", "trial": 0, "label": 1, "valid_frames": [0, 0],
      "tactile": {"kind": "sonar"}}, r"meta\.json: tactile kind 'sonar'"),
    ({"format_version": 2, "object": "o", "trial": 0, "label": 1, "valid_frames": [0, 0],
      "tactile": {"kind": "optical"}}, r"meta\.json: optical tactile 'size'"),
])
def test_bad_meta_errors_name_the_file(tmp_path, meta, message):
    d = tmp_path / "o" / "trial_000"
    d.mkdir(parents=True)
    (d / "meta.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
    with pytest.raises(TrialFormatError, match=message) as info:
        read_trial(d)
    assert str(d / "meta.json") in str(info.value)


def test_missing_pieces_errors_name_the_file(tmp_path):
    with pytest.raises(TrialFormatError, match=r"meta\.json: missing \(not a trial folder\)"):
        read_trial(tmp_path)
    d = tmp_path / "o" / "trial_000"
    d.mkdir(parents=True)
    (d / "meta.json").write_text(json.dumps({"format_version": 2, "object": "o", "trial": 0, "label": 1,
                                             "valid_frames": [0, 0], "tactile": {"kind": "optical",
                                                                                 "size": [4, 4]}}))
    tr = read_trial(d)
    with pytest.raises(TrialFormatError, match=str(d / "frames.csv")):
        tr.frames
    with pytest.raises(TrialFormatError, match=str(d / "tactile_color" / "000003.jpg")):
        tr.tactile_image(3)
    with pytest.raises(TrialFormatError, match=str(d / "color" / "000000.jpg")):
        tr.image(0)


def test_jpeg_size_reads_the_header_only():
    assert tf.jpeg_size(tf.encode_jpeg(_image(0, h=33, w=71))) == (71, 33)
    with pytest.raises(ValueError, match="not a JPEG"):
        tf.jpeg_size(b"GIF89a")
    with pytest.raises(ValueError, match="no frame header"):
        tf.jpeg_size(b"\xff\xd8\xff\xd9")

"""`rig show` and `rig report`: valid PNG and HTML made from trial files, every trial named, every picture
there, nothing written into a trial folder, bad targets refused in one line."""
from __future__ import annotations

import hashlib
import os
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from protocols.registry import ObjectInfo, save_registry
from protocols.trial_files import TrialWriter, list_trials, read_trial
from rig.cli import main
from tests.conftest_learning import make_trial

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CONFIG = {"evidence": {"slip_displacement_mm": 4.0}, "recording": {"max_tactile_age_p95_ms": 10.0}}


def _sync(n: int, verdict: str = "ok", age: float = 4.0) -> dict:
    return {"fps": 30.0, "frames_expected": n, "frames_received": n, "dropped": 0, "duplicates": 0,
            "tactile_age_ms_p95": age, "verdict": verdict, "subscriber_drops": 0}


def _trial(data: Path, obj: str, index: int, label: int, width: float, critical: float, **kw) -> Path:
    n_valid, pre, post = 21, 3, 2
    n = n_valid + pre + post
    track = [0.0 if label else round(0.5 * k, 2) for k in range(n_valid + post)]
    evidence = {"label": label, "image_track_mm": track, "image_displacement_mm": track[-1]}
    extra = {"commanded_width_mm": width, "critical_width_mm": critical, "config": CONFIG, "evidence": evidence,
             "sync": _sync(n, **kw.pop("sync", {})), "label_source": "width-schedule",
             **kw.pop("extra_meta", {})}
    path = make_trial(data, obj, index, label, size=(64, 48), extra_meta=extra, **kw)
    meta = read_trial(path).meta
    assert meta["evidence"]["label"] in (0, 1)
    return path


def _data(tmp_path: Path) -> Path:
    """Two objects: "cup" with two calibration attempts, three trials (one flagged, one with monitor.csv);
    "box" with one trial and no calibration."""
    data = tmp_path / "data"
    crit = 50.0
    for k, (w, label) in enumerate([(40.0, 1), (55.0, 0)]):
        src = _trial(tmp_path / "staging", "cup", k, label, w, None,
                     extra_meta={"trial": f"calibration/attempt_{k:02d}", "label_source": "evidence",
                                 "calibration": {"attempt": k, "bracket_before": [0.0, 60.0], "tolerance": 0.5}})
        dest = data / "cup" / "calibration" / f"attempt_{k:02d}"
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.rename(src, dest)
    for k, (w, label) in enumerate([(48.0, 1), (52.0, 0), (49.0, 1)]):
        flagged = k == 2
        path = _trial(data, "cup", k, label, w, crit, seed=k,
                      flags=["sync: tactile age p95 28.0 ms (limit 10.0 ms)"] if flagged else None,
                      sync={"verdict": "out_of_limits", "age": 28.0} if flagged else {})
        if k == 1:       # a monitored trial: its monitor.csv as the reflex writes it (built here, as test data)
            rows = ["frame,t_capture,t_decision,latency_ms,compute_ms,p_slip,slip,skipped_before,phase,handoff_ms"]
            rows += [f"{i},{i / 30:.6f},{i / 30 + 0.02:.6f},20.0,5.0,{'' if i < 3 else min(1.0, 0.04 * i):}"
                     f",{'' if i < 3 else int(0.04 * i >= 0.5)},0,lift,1.0" for i in range(26)]
            (path / "monitor.csv").write_text("\n".join(rows) + "\n")
    _trial(data, "box", 0, 1, 60.0, 61.0, seed=10)
    save_registry(data, {"cup": ObjectInfo("cup", "cylinder", 70.0, 200.0, crit, "2026-01-01T00:00:00+00:00",
                                           {"method": "bisection/auto", "bracket": [49.5, 50.5], "attempts": 2,
                                            "tolerance": 0.5, "converged": True}),
                         "box": ObjectInfo("box", "prism", 65.0, 300.0, 61.0)})
    return data


def test_show_draws_an_imported_optical_trial_without_phases_or_arm_state(tmp_path):
    """A GelSight trial as `rig import li2018` writes one: optical tactile frames, no phases, no gripper or z."""
    writer = TrialWriter(tmp_path / "data" / "li" / "trial_000")
    rows = []
    for i in range(12):
        writer.add_frame(i, np.full((48, 64, 3), 20 * i, np.uint8))
        writer.add_tactile_frame(i, np.full((40, 40, 3), 200 - 10 * i, np.uint8))
        rows.append({"frame": i, "t": i / 30, "cam_seq": i, "cam_t_device_ms": i * 33.3, "phase": "",
                     "gripper_mm": float("nan"), "z_mm": float("nan")})
    writer.write_frames(rows)
    trial = writer.commit({"object": "li", "trial": 0, "label": 1, "valid_frames": [0, 11], "backend": "li2018",
                           "tactile": {"kind": "optical", "size": [40, 40]}})
    assert main(["show", str(trial), "--out", str(tmp_path / "li.png")]) == 0
    _valid_png(tmp_path / "li.png")


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _valid_png(path: Path) -> np.ndarray:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert image is not None, path
    return image


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return _data(tmp_path_factory.mktemp("show_report"))


def test_show_draws_a_trial_sheet_and_refuses_to_write_into_a_trial(data, tmp_path, capsys):
    trial = data / "cup" / "trial_001"               # the monitored one: p(slip) is drawn
    before = _digest(data)
    out = tmp_path / "sheets" / "cup_001.png"
    assert main(["show", str(trial), "--out", str(out)]) == 0
    image = _valid_png(out)
    assert image.shape[0] > 800 and image.shape[1] > 1000        # a sheet, not a thumbnail
    assert "sheet" in capsys.readouterr().out
    assert not list(out.parent.glob("*.tmp*"))                    # written through a rename, nothing left over
    for bad in (trial / "sheet.png", trial / "color" / "sheet.png"):
        assert main(["show", str(trial), "--out", str(bad)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("rig: error:") and "trial" in err[0]
    assert main(["show", str(data / "cup"), "--out", str(tmp_path / "x.png")]) == 2   # not a trial folder
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert _digest(data) == before


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.images: list[str] = []
        self.links: list[str] = []
        self.text: list[str] = []
        self.stack: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a["src"])
        elif tag == "a" and "href" in a:
            self.links.append(a["href"])
        if tag not in ("img", "meta", "br"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, (tag, self.stack[-3:])
        self.stack.pop()

    def handle_data(self, d):
        self.text.append(d)


def _parse(index: Path) -> _Page:
    page = _Page()
    page.feed(index.read_text(encoding="utf-8"))
    page.close()
    assert not page.stack                                        # every element closed
    return page


def test_report_is_a_static_page_naming_every_trial_with_every_picture_there(data, tmp_path):
    before = _digest(data)
    out = tmp_path / "report"
    assert main(["report", str(data), "--out", str(out), "--quiet"]) == 0
    page = _parse(out / "index.html")
    text = " ".join(page.text)
    trials = list_trials(data, include_calibration=True)
    assert len(trials) == 6
    for t in trials:
        name = t.meta["trial"] if isinstance(t.meta["trial"], str) else t.path.name
        assert name in text, name
    assert page.images and all(not src.startswith(("/", "http")) for src in page.images + page.links)
    for src in set(page.images) | {href for href in page.links if not href.startswith("#")}:
        _valid_png(out / src)                                    # relative, present, a real PNG
    assert any("calibration" in src for src in page.images) and any("labels" in src for src in page.images)
    assert any("cup__trial_002__sheet" in src for src in page.images)      # the flagged trial's sheet
    assert "tactile age p95 28.0 ms" in text
    assert not any("box__trial_000__sheet" in src for src in page.images)  # unflagged trials: no sheet
    assert _digest(data) == before                               # the data were only read


def test_report_of_one_object_and_its_refusals(data, tmp_path, capsys):
    out = tmp_path / "cup-only"
    assert main(["report", str(data), "--object", "box", "--out", str(out), "--quiet"]) == 0
    text = " ".join(_parse(out / "index.html").text)
    assert "box" in text and "cup" not in text
    assert main(["report", str(data), "--object", "nope", "--out", str(tmp_path / "r2"), "--quiet"]) == 2
    assert main(["report", str(data), "--out", str(data / "cup" / "trial_000" / "rep"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("rig: error:") for e in err)
    assert not (tmp_path / "r2").exists() and not (data / "cup" / "trial_000" / "rep").exists()

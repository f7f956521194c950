"""Critical-width bisection (with fake judges, and end to end on the fake rig with the evidence judge) and
the object registry it writes."""
from __future__ import annotations

import json

import pytest

from protocols.calibration import _NeverStable, bisect_critical, calibrate
from protocols.hooks import ProtocolError
from protocols.registry import ObjectInfo, get_object, load_registry, registry_path, upsert_object
from tests.fakes import fast_config, make_rig


@pytest.mark.parametrize("pc", [0.7, 12.3, 33.3, 59.9])
def test_bisection_converges_within_tolerance(pc):
    calls = []

    def judge(w):
        calls.append(w)
        return w <= pc
    lo, hi = bisect_critical(judge, 0.0, 66.0, 0.5, 12)
    assert lo <= pc < hi and hi - lo < 0.5
    assert abs((lo + hi) / 2 - pc) <= 0.25 and len(calls) <= 8


def test_bisection_stops_at_max_attempts():
    lo, hi = bisect_critical(lambda w: w <= 20.0, 0.0, 66.0, 0.5, 3)
    assert hi - lo == pytest.approx(66.0 / 8)


def test_an_object_that_always_slips_is_reported():
    calls = []
    with pytest.raises(_NeverStable):
        bisect_critical(lambda w: calls.append(w) or False, 0.0, 66.0, 0.5, 12)
    assert calls[-1] == 0.0                     # the stable end was checked once


def test_registry_round_trip_keeps_calibration(tmp_path):
    upsert_object(tmp_path, ObjectInfo("mug", "cylinder", 70.0, 300.0, notes="blue"))
    reg = load_registry(tmp_path)
    assert reg["mug"].critical_width_mm is None and reg["mug"].notes == "blue"
    registry_path(tmp_path).write_text("[broken\n")
    with pytest.raises(ProtocolError, match="not valid TOML"):
        load_registry(tmp_path)


def test_calibrate_end_to_end_with_the_evidence_judge(tmp_path):
    devices, scene = make_rig(width_mm=60.0, critical_mm=47.3)
    cfg = fast_config()
    info = ObjectInfo("box", "prism", 60.0, 200.0)
    seen = []
    res = calibrate(devices, cfg, tmp_path, info, judge="auto", tolerance=0.5, max_attempts=12,
                    stable_mm=40.0, slip_mm=60.0, progress=lambda p: seen.append(p.kind))
    assert res.converged and res.bracket[1] - res.bracket[0] < 0.5
    assert abs(res.critical_width_mm - 47.3) <= 0.5 and res.attempts <= 12
    attempts = sorted(p.name for p in (tmp_path / "box" / "calibration").iterdir())
    assert attempts == [f"attempt_{i:02d}" for i in range(res.attempts)]
    stored = get_object(tmp_path, "box")
    assert stored.critical_width_mm == pytest.approx(res.critical_width_mm)
    assert stored.calibration["bracket"] == res.bracket and stored.calibration["method"] == "bisection/auto"
    assert stored.calibrated_at
    assert seen.count("trial_start") == res.attempts and "phase" in seen
    # Each attempt records the bracket it bisected: the width tried is its midpoint, and the next attempt's
    # bracket is this one narrowed by the label.
    metas = [json.loads((tmp_path / "box" / "calibration" / a / "meta.json").read_text()) for a in attempts]
    bracket = [40.0, 60.0]
    for meta in metas:
        assert meta["calibration"]["bracket_before"] == pytest.approx(bracket, abs=1e-4)
        assert meta["commanded_width_mm"] == pytest.approx(sum(bracket) / 2, abs=1e-3)
        bracket[0 if meta["label"] == 1 else 1] = meta["commanded_width_mm"]


def test_calibrate_ask_judge_and_bad_input(tmp_path):
    devices, _ = make_rig(width_mm=60.0, critical_mm=50.0)
    cfg = fast_config()
    info = ObjectInfo("box", "prism", 60.0, 200.0)
    asked = []

    def ask(i):
        asked.append(i["width_mm"])
        return i["width_mm"] <= 52.0              # the operator's view, not the fake physics'
    res = calibrate(devices, cfg, tmp_path, info, judge="ask", ask=ask, tolerance=5.0, stable_mm=44.0,
                    slip_mm=60.0)
    assert res.bracket[0] <= 52.0 < res.bracket[1] and len(asked) == res.attempts == 2
    with pytest.raises(ProtocolError, match="judge"):
        calibrate(devices, cfg, tmp_path, info, judge="maybe")
    with pytest.raises(ProtocolError, match="wider than"):
        calibrate(devices, cfg, tmp_path, ObjectInfo("huge", "prism", 90.0, 1.0))

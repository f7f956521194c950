"""Width schedule: balance, distance from the critical width, range, contact, override parsing."""
from __future__ import annotations

import pytest

from protocols.hooks import ProtocolError
from protocols.widths import label_for, parse_widths, schedule, split_counts


@pytest.mark.parametrize("pc,w", [(50.0, 58.0), (60.2, 66.0), (8.0, 15.0), (40.0, 41.0)])
def test_default_schedule_is_balanced_and_keeps_away_from_the_critical_width(pc, w):
    tol = 0.5
    ws = schedule(pc, 10, 10, tol, 77.0, object_width_mm=w)
    assert len(ws) == 20 and len(set(ws)) == 20
    assert sum(label_for(x, pc) for x in ws) == 10
    assert all(abs(x - pc) >= 2 * tol - 1e-9 for x in ws)
    assert all(0.0 <= x <= 77.0 for x in ws)
    slip = [x for x in ws if x > pc]
    if w - 0.5 - pc >= 2 * tol:           # room below the object width: every slip width still touches it
        assert all(x <= w - 0.5 for x in slip)
    else:
        assert max(slip) > w


def test_offsets_grow_linearly_to_the_spread():
    ws = schedule(50.0, 5, 5, 0.5, 77.0, object_width_mm=70.0, spread_mm=5.0)
    assert ws[:5] == [49.0, 48.0, 47.0, 46.0, 45.0]
    assert ws[5:] == [51.0, 52.0, 53.0, 54.0, 55.0]


def test_stable_widths_near_the_closed_end_stay_in_range():
    ws = schedule(2.0, 10, 10, 0.5, 77.0, object_width_mm=20.0)
    stable = [x for x in ws if x <= 2.0]
    assert len(stable) == 10 and min(stable) >= 0.0 and len(set(stable)) == 10 and max(stable) <= 1.0


def test_no_room_for_slip_widths_is_an_error():
    with pytest.raises(ProtocolError, match="no room"):
        schedule(76.8, 10, 10, 0.5, 77.0)


def test_parse_widths_override():
    assert parse_widths("30, 31.5,40", 77.0) == [30.0, 31.5, 40.0]
    with pytest.raises(ValueError, match=r"width 90 mm is out of range: the gripper opens 0-77 mm"):
        parse_widths("30,90", 77.0)
    with pytest.raises(ValueError, match="not a number"):
        parse_widths("30,abc", 77.0)
    with pytest.raises(ValueError, match="no widths"):
        parse_widths(" , ", 77.0)


def test_label_rule_and_split():
    assert label_for(50.0, 50.0) == 1 and label_for(50.01, 50.0) == 0
    assert split_counts(20, 20, 10) == (10, 10)
    assert split_counts(7, 20, 10) == (4, 3) or split_counts(7, 20, 10) == (3, 4)

"""Offline first-slip-decision timing: the decision rule over a trial's windows, and the delay from the
simulator's slip onset (truth written beside the data, used only to measure)."""
from __future__ import annotations

import math

import pytest

from rig.learning.datasets import build_dataset
from rig.learning.decision_timing import decision_timing, first_decision, format_timing, lift_frame_at
from tests.conftest_learning import make_trial


def test_first_decision_counts_lift_windows_consecutive_frames_and_gaps():
    ends = list(range(10, 20))
    p = [0.9, 0.9, 0.1, 0.2, 0.7, 0.3, 0.8, 0.9, 0.95, 0.1]
    assert first_decision(ends, p, first_valid=10, threshold=0.5) == 10
    assert first_decision(ends, p, first_valid=12, threshold=0.5) == 14       # windows before the lift ignored
    assert first_decision(ends, p, first_valid=12, threshold=0.5, confirm=2) == 17
    assert first_decision(ends, p, first_valid=12, threshold=0.96) is None
    # A missing window breaks a run of confirmations.
    assert first_decision([14, 16, 17], [0.9, 0.9, 0.9], first_valid=0, threshold=0.5, confirm=2) == 17


def test_timing_reports_delay_from_sim_onset_and_false_decisions(tmp_path):
    data = tmp_path / "data"
    # pre=12 frames before the 21 valid ones (12..32), frames at t = i / 30 s; the slip starts at lift frame 2.
    make_trial(data, "cube", 0, 0, pre=12, extra_meta={"sim": {"grasp": {"slip_onset_t": 14 / 30.0}}})
    make_trial(data, "cube", 1, 1, pre=12)
    make_trial(data, "ball", 0, 0, pre=12, category="sphere")
    make_trial(data, "ball", 1, 1, pre=12, category="sphere")
    make_trial(data, "can", 0, 0, pre=12, category="cylinder")
    make_trial(data, "can", 1, 1, pre=12, category="cylinder")
    ds = build_dataset(data, tmp_path / "ds", seq_len=13, test_objects="cube", val_objects="ball", lead_in=12)
    wins = ds.windows("test")
    assert min(w["start"] for w in wins) == 0                   # the first window ends at the lift's first frame

    def p_of(w):
        end = w["start"] + 12
        if w["trial"] == "cube/trial_000":
            return 0.8 if end >= 17 else 0.1                    # decides at frame 17 = 3 frames after the onset
        return 0.6 if end == 20 else 0.2                        # one false window on the stable trial
    t = decision_timing(ds.data_dir, ds.trials("test"), [w["trial"] for w in wins], [w["start"] for w in wins],
                        [p_of(w) for w in wins], ds.seq_len)
    assert t["slip_trials"] == 1 and t["missed_slips"] == 0
    assert t["delays_from_onset_frames"] == [pytest.approx(3.0, abs=1e-3)]
    assert t["median_decision_lift_frame"] == 5                 # frame 17, lift from frame 12
    assert t["stable_trials"] == 1 and t["false_slip_trials"] == 1
    assert t["false_slip_window_rate"] == pytest.approx(1 / 21)
    assert t["earliest_window_lift_frame"] == 0
    # the reference: deciding at lift frames 0, 1, 2 in every slipping trial (onset at lift frame 2)
    assert t["median_delay_if_decided_at_lift_frame"] == pytest.approx({0: -2.0, 1: -1.0, 2: 0.0}, abs=1e-3)
    assert "a decision at lift frame 0/1/2 in every slipping trial would be -2.00/-1.00/0.00 frames" in \
        format_timing(t)
    from protocols.trial_files import read_trial
    slipping = read_trial(data / "cube" / "trial_000")       # frames at i / 30 s, the lift from frame 12
    assert lift_frame_at(slipping, 17 / 30.0) == 5 and lift_frame_at(slipping, 17.5 / 30.0) == 5
    assert lift_frame_at(slipping, 11 / 30.0) is None          # before the lift


def _rows_and_windows(tmp_path):
    """A validation-like split: two slipping trials (onset at lift frame 0) and two stable ones, windows ending
    at every lift frame (12..32)."""
    data = tmp_path / "data"
    for obj, cat in (("cube", "box"), ("ball", "sphere"), ("can", "cylinder")):
        for k in (0, 1):
            make_trial(data, obj, 2 * k, 0, pre=12, category=cat,
                       extra_meta={"sim": {"grasp": {"slip_onset_t": 12 / 30.0}}})
            make_trial(data, obj, 2 * k + 1, 1, pre=12, category=cat)
    ds = build_dataset(data, tmp_path / "ds", seq_len=13, test_objects="cube", val_objects="ball", lead_in=12)
    from rig.learning.evaluate import every_lift_window
    return ds, every_lift_window(ds).windows("val")


def test_choose_rule_takes_the_widest_stable_margin_that_keeps_the_delay_target(tmp_path):
    from rig.learning.decision_timing import choose_rule, confirmed_peak
    ds, wins = _rows_and_windows(tmp_path)

    def p_of(w):
        lift_frame = w["start"] + 12 - 12           # the window's last frame, counted from the lift's first (12)
        if w["label"] == 0:                     # slipping: 0.93 at the onset frame, then sure
            return 0.93 if lift_frame == 0 else 0.999
        return 0.75 if lift_frame == 3 else 0.05   # stable: one lone window at 0.75
    p = [p_of(w) for w in wins]
    args = (ds.data_dir, ds.trials("val"), [w["trial"] for w in wins], [w["start"] for w in wins], p, ds.seq_len)
    r = choose_rule(*args, thresholds=(0.5, 0.7, 0.8, 0.9, 0.95), confirms=(1, 2))
    # 0.5 and 0.7 x1 decide both stable trials; the rest are clean here. Within a 1-frame median delay the
    # widest margin is 0.9 x 2 (0.95 x 1 also meets the target, with the lone 0.75 window closer to it; 0.95 x 2
    # decides 2 frames after the onset).
    by = {(c["threshold"], c["confirm"]): c for c in r["candidates"]}
    assert by[(0.7, 1)]["false_slip_trials"] == 2 and by[(0.8, 1)]["false_slip_trials"] == 0
    assert by[(0.5, 2)]["false_slip_trials"] == 0          # one lone window is not two consecutive ones
    assert (r["threshold"], r["confirm"]) == (0.9, 2) and r["met"]
    assert r["validation"]["median_delay_from_onset_frames"] == pytest.approx(1.0, abs=1e-3)
    assert r["margin_logit"] == pytest.approx(math.log(0.9 / 0.1) - math.log(0.05 / 0.95), abs=1e-3)
    assert confirmed_peak([12, 13, 14, 16], [0.9, 0.6, 0.8, 0.99], 12, 2) == pytest.approx(0.6)
    # A target no rule meets: the fewest errors, then the shortest delay, and "met" says so.
    r0 = choose_rule(*args, target_delay=-1.0, thresholds=(0.5, 0.8), confirms=(1,))
    assert (r0["threshold"], r0["confirm"], r0["met"]) == (0.8, 1, False)


def test_evaluate_refuses_to_choose_the_rule_on_the_test_split(tmp_path):
    from rig.errors import UserError
    from rig.learning.evaluate import evaluate_run
    with pytest.raises(UserError, match="never on the test objects"):
        evaluate_run(tmp_path / "run", tmp_path / "ds", split="test", choose=True)

"""Offline first-slip-decision timing: the decision rule over a trial's windows, and the delay from the
simulator's slip onset (truth written beside the data, used only to measure)."""
from __future__ import annotations

import pytest

from rig.learning.datasets import build_dataset
from rig.learning.decision_timing import decision_timing, first_decision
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

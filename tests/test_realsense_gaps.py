"""Drop counting that trusts the camera's frame numbers (drivers/frame_gaps.py): exact with jittered or stepped
timestamps and contiguous numbers, exact with real gaps, time only where the numbers reset or are missing, and
the same counts in the sync report (the same through the real pipeline: tests/test_realsense_driver.py)."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.frame_gaps import GapCounter, count_gaps
from drivers.types import StreamStats
from protocols.settings import RecordingSettings
from protocols.sync_report import trial_report

FPS = 30.0
P = 1000.0 / FPS


def _series(n, drop_at=(), jitter_ms=0.0, step_at=None, step_ms=0.0, seed=0):
    """Frame numbers and device timestamps of a 30 Hz stream: numbers in `drop_at` never arrive."""
    rng = np.random.default_rng(seed)
    nums, ts = [], []
    for k in range(1, n + 1):
        if k in drop_at:
            continue
        t = k * P + (rng.uniform(-jitter_ms, jitter_ms) if jitter_ms else 0.0)
        if step_at is not None and k >= step_at:
            t += step_ms
        nums.append(k)
        ts.append(t)
    return nums, ts


@pytest.mark.parametrize("jitter_ms,step_ms", [(20.0, 0.0), (0.0, 250.0), (0.0, -400.0), (25.0, 120.0)])
def test_contiguous_numbers_never_count_a_drop(jitter_ms, step_ms):
    nums, ts = _series(300, jitter_ms=jitter_ms, step_at=150, step_ms=step_ms)
    stats = StreamStats()
    gc = GapCounter(FPS, stats)
    assert all(gc.update(n, t) for n, t in zip(nums, ts))
    assert stats.dropped == 0 and gc.counts.dropped == 0 and gc.by_number == 0
    if jitter_ms or step_ms > 0:                             # what a time-based count got wrong
        assert gc.by_time > 0 and gc.counts.jitter > 0
    assert stats.duplicates == 0


@pytest.mark.parametrize("jitter_ms", [0.0, 20.0])
def test_real_gaps_are_counted_exactly(jitter_ms):
    drop_at = {10, 11, 12, 100, 250, 251}
    nums, ts = _series(300, drop_at=drop_at, jitter_ms=jitter_ms, step_at=200, step_ms=300.0)
    counts = count_gaps(nums, ts, FPS)
    assert counts.dropped == counts.by_number == len(drop_at)
    assert counts.time_fallback == 0


def test_time_decides_only_where_numbers_reset_or_are_missing():
    stats = StreamStats()
    gc = GapCounter(FPS, stats)
    for k in range(1, 11):                                   # numbered 1..10
        gc.update(k, k * P)
    gc.update(1, 14 * P)                                     # reset: 3 frames of time missing (11, 12, 13)
    for k in range(2, 6):
        gc.update(k, (k + 13) * P)
    assert gc.counts.resets == 1 and gc.counts.time_fallback == 3 and stats.dropped == 3
    for k in (21, 22, 25, 26):                               # no device counter: time decides
        gc.update(None, k * P)
    assert gc.counts.time_fallback == 3 + 2 + 2              # 19, 20 (from 18 to 21), then 23, 24
    assert gc.counts.by_number == 0


def test_duplicates_by_number_and_without_numbers_by_time():
    stats = StreamStats()
    gc = GapCounter(FPS, stats)
    assert gc.update(1, 0.0) and not gc.update(1, 5.0)       # same number, another timestamp
    assert gc.update(2, 33.0) and gc.update(3, 33.0)         # same (quantised) timestamp, new number: not one
    assert gc.update(None, 100.0) and not gc.update(None, 100.0)
    assert stats.duplicates == 2


def test_sync_report_gives_both_counts():
    nums, ts = _series(90, drop_at={40, 41}, jitter_ms=20.0, seed=3)
    n = len(nums)
    rep = trial_report(fps=FPS, cam_seq=nums, cam_t_device_ms=ts, cam_t_host=[t / 1000 for t in ts],
                       driver_dropped=2, driver_overflowed=0, duplicates=0,
                       tactile_age_ms=np.full((n, 2), 1.0), n_sensors=2, tactile_readings=[300, 300],
                       missing_taxels=0, limits=RecordingSettings(max_dropped_frames=0, max_tactile_age_p95_ms=10.0,
                                                                  max_missing_taxel_frac=0.02))
    assert rep["dropped"] == 2 and rep["dropped_by_number"] == 2
    assert rep["dropped_by_time"] > 2                        # jitter alone would have been counted

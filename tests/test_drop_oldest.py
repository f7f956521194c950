"""drivers.drop_oldest.DropOldestQueue: order, drop counting (with the owner's callback), bounded waits in wall
time and on a simulated clock, a stalled clock, wake-up on put and on close."""
from __future__ import annotations

import threading
import time

import pytest

from drivers.drop_oldest import ClockStalled, DropOldestQueue
from mock.simclock import SimClock


def test_full_queue_drops_the_oldest_counts_it_and_keeps_order():
    seen = []
    q = DropOldestQueue(3, on_drop=seen.append)
    assert [q.put(i) for i in range(5)] == [False, False, False, True, True]
    assert q.dropped == 2 and q.put_count == 5 and len(q) == 3 and seen == [0, 1]
    assert [q.get(0.0) for _ in range(3)] == [2, 3, 4]
    assert q.get(0.0) is None


def test_drain_and_clear_empty_the_queue():
    q = DropOldestQueue(4)
    for i in range(3):
        q.put(i)
    assert q.drain() == [0, 1, 2] and len(q) == 0
    q.put(7)
    q.clear()
    assert len(q) == 0 and q.dropped == 0


def test_size_below_one_is_refused():
    with pytest.raises(ValueError):
        DropOldestQueue(0)


def test_get_times_out_in_wall_time():
    q = DropOldestQueue(2)
    t0 = time.monotonic()
    assert q.get(0.05) is None
    assert 0.05 <= time.monotonic() - t0 < 1.0


def _put_later(q, item, after_s):
    th = threading.Thread(target=lambda: (time.sleep(after_s), q.put(item)), daemon=True)
    th.start()
    return th


def test_a_waiting_get_wakes_on_put():
    q = DropOldestQueue(2)
    _put_later(q, "x", 0.05)
    t0 = time.monotonic()
    assert q.get(5.0) == "x"
    assert time.monotonic() - t0 < 2.0                 # woken by the put, not by the timeout


def test_close_wakes_a_waiting_get_leaves_the_queued_items_and_reopen_undoes_it():
    q = DropOldestQueue(2)
    q.put(1)
    q.close()
    assert not q.put(2) and q.get(5.0) == 1            # closed: puts ignored, what is queued still comes out
    t0 = time.monotonic()
    assert q.get(5.0) is None and time.monotonic() - t0 < 1.0
    q.reopen()
    th = threading.Thread(target=lambda: (time.sleep(0.05), q.close()), daemon=True)
    th.start()
    t0 = time.monotonic()
    assert q.get(5.0) is None and time.monotonic() - t0 < 2.0      # a waiter is woken by close()
    q.reopen()
    q.put(3)
    assert q.get(0.0) == 3


def test_get_waits_on_a_simulated_clock():
    clock = SimClock(speed=0.5)                        # simulated time runs at half the wall's pace
    clock.every(0.01, lambda t: None, name="tick")     # (it advances from event to event)
    clock.start()
    try:
        q = DropOldestQueue(2, clock=clock)
        t0, w0 = clock.now(), time.monotonic()
        assert q.get(0.1) is None
        assert clock.now() - t0 >= 0.1                 # 0.1 s of simulated time passed...
        assert time.monotonic() - w0 >= 0.15           # ...which took about 0.2 s of wall time
        _put_later(q, "y", 0.05)
        assert q.get(10.0) == "y"
    finally:
        clock.stop()


def test_get_raises_when_the_simulated_clock_stops():
    clock = SimClock(speed=1.0)                        # never started: its time stands still
    q = DropOldestQueue(2, clock=clock, stall_s=0.1)
    t0 = time.monotonic()
    with pytest.raises(ClockStalled) as err:
        q.get(10.0)
    assert time.monotonic() - t0 < 2.0 and err.value.at == clock.now()

import math
import time

import pytest

from mock.simclock import SimClock, SimStalled


def test_periodic_tasks_run_in_simulated_time_order():
    clock = SimClock(speed=math.inf)
    seen = []
    clock.every(0.1, lambda t: seen.append(("a", round(t, 6))), name="a")
    clock.every(0.25, lambda t: seen.append(("b", round(t, 6))), name="b", phase_s=0.05)
    clock.start()
    try:
        clock.wait_until(1.0)
    finally:
        clock.stop()
    times = [t for _, t in seen]
    assert times == sorted(times)
    assert [t for n, t in seen if n == "a"][:4] == [0.0, 0.1, 0.2, 0.3]
    assert [t for n, t in seen if n == "b"][:3] == [0.05, 0.3, 0.55]


def test_real_time_pacing_follows_speed_factor():
    clock = SimClock(speed=4.0)
    clock.every(0.01, lambda t: None, name="tick")
    clock.start()
    try:
        w0 = time.monotonic()
        clock.wait_until(clock.now() + 1.0)
        wall = time.monotonic() - w0
    finally:
        clock.stop()
    assert 0.2 < wall < 0.45


def test_time_waits_for_a_slow_consumer():
    clock = SimClock(speed=math.inf, max_lead_s=0.1)
    clock.every(0.01, lambda t: None, name="tick")
    consumed = {"t": 0.0}
    clock.add_consumer("slow", lambda: consumed["t"])
    clock.start()
    try:
        time.sleep(0.2)
        assert clock.now() <= 0.1 + 0.011       # held back by the consumer
        consumed["t"] = 0.5
        clock.wait_until(0.55)
        assert clock.now() <= 0.6 + 0.011
        clock.remove_consumer("slow")
        clock.wait_until(5.0)
    finally:
        clock.stop()


def test_each_consumer_can_have_its_own_lead():
    clock = SimClock(speed=math.inf, max_lead_s=1.0)
    clock.every(0.005, lambda t: None, name="tick")
    consumed = {"loose": 0.0, "tight": 0.0}
    clock.add_consumer("loose", lambda: consumed["loose"])
    clock.add_consumer("tight", lambda: consumed["tight"], max_lead_s=0.02)
    clock.start()
    try:
        time.sleep(0.2)
        assert clock.now() <= 0.02 + 0.006          # the tight one holds it, far inside the clock's 1 s
        consumed["tight"] = 10.0
        time.sleep(0.2)
        assert 0.9 <= clock.now() <= 1.0 + 0.006    # now only the loose one, at the clock's default lead
    finally:
        clock.stop()


def test_sleep_raises_when_simulated_time_stops():
    clock = SimClock(speed=math.inf, stall_timeout_s=0.3)
    t0 = time.monotonic()
    with pytest.raises(SimStalled):
        clock.sleep(1.0)
    assert time.monotonic() - t0 < 1.5


def test_wait_until_predicate_returns_early():
    clock = SimClock(speed=10.0)
    clock.every(0.01, lambda t: None, name="tick")
    clock.start()
    try:
        assert clock.wait_until(100.0, predicate=lambda: clock.now() >= 0.5) is True
        assert clock.now() < 5.0
    finally:
        clock.stop()

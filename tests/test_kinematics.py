"""The simulated arm's motion profiles: where a commanded move is at any time, within its speed and accel limits."""
import math

import numpy as np
import pytest

from mock.kinematics import Trapezoid, hold


def _samples(tr: Trapezoid, n: int = 2001):
    ts = np.linspace(tr.t0 - 0.1, tr.t_end + 0.1, n)
    return ts, [tr.at(t) for t in ts]


@pytest.mark.parametrize("distance, v_max, a_max, triangular", [(30.0, 20.0, 200.0, False),
                                                                (1.0, 50.0, 100.0, True)])
def test_profile_starts_ends_and_respects_its_limits(distance, v_max, a_max, triangular):
    start, end = np.array([100.0, -20.0, 300.0]), np.array([100.0, -20.0, 300.0 + distance])
    tr = Trapezoid(start, end, 2.0, v_max, a_max)
    ts, states = _samples(tr)
    pos = np.array([p for p, _, _ in states])
    speed = np.array([np.linalg.norm(v) for _, v, _ in states])
    np.testing.assert_allclose(pos[0], start)
    np.testing.assert_allclose(pos[-1], end)
    assert np.all(np.diff(pos[:, 2]) >= -1e-12)                   # never moves backwards
    assert speed.max() <= v_max + 1e-9
    peak = math.sqrt(distance * a_max) if triangular else v_max
    assert speed.max() == pytest.approx(peak, rel=0.02)
    # The speed is the derivative of the position, and the duration is what the limits allow.
    np.testing.assert_allclose(np.gradient(pos[:, 2], ts)[5:-5], speed[5:-5], atol=a_max * (ts[1] - ts[0]) * 2)
    expected = 2 * math.sqrt(distance / a_max) if triangular else distance / v_max + v_max / a_max
    assert tr.duration == pytest.approx(expected)


def test_motion_follows_the_straight_line_between_its_ends():
    start, end = np.array([0.0, 0.0, 0.0]), np.array([3.0, 4.0, 0.0])
    tr = Trapezoid(start, end, 0.0, 10.0, 100.0)
    for t in np.linspace(0.0, tr.t_end, 7):
        p, v, a = tr.at(t)
        assert np.cross(p - start, end - start) == pytest.approx(np.zeros(3), abs=1e-9)
        assert np.cross(v, end - start) == pytest.approx(np.zeros(3), abs=1e-9)
    assert tr.length == pytest.approx(5.0)


def test_hold_stays_put_and_returns_copies():
    h = hold([1.0, 2.0, 3.0], 5.0)
    p, v, a = h.at(7.0)
    assert h.duration == 0.0 and h.t_end == 5.0
    np.testing.assert_array_equal(p, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(v, 0.0)
    p[0] = 99.0
    assert h.at(7.0)[0][0] == 1.0

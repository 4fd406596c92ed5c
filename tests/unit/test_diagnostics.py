"""Diagnostics shared by the backends: front position, front speed, time to rest."""

import numpy as np
import pytest

from femgran.diagnostics import front_position, front_speed_max, time_to_rest


def bins(n=100, length=1.0):
    dx = length / n
    return (np.arange(n) + 0.5) * dx, dx


def test_front_of_a_sharp_edge_is_within_half_a_bin():
    x, dx = bins()
    h = np.where(x < 0.3, 0.2, 0.0)
    xf = front_position(x, h, 0.002)
    assert 0.3 <= xf <= 0.3 + dx / 2
    assert xf == pytest.approx(x[29] + dx * (0.2 - 0.002) / 0.2)


def test_front_of_a_linear_tongue_is_the_threshold_crossing():
    x, _ = bins()
    h = np.clip(0.1 * (0.6 - x), 0, None)  # h = 0.002 at x = 0.58
    assert front_position(x, h, 0.002) == pytest.approx(0.58, abs=1e-12)


def test_front_moves_continuously_and_forward_as_a_tongue_fills():
    x, dx = bins()
    positions = []
    for fill in np.linspace(0.0, 1.0, 11):
        h = np.clip(0.1 * (0.6 - x), 0, None) * (0.5 + 0.5 * fill)
        positions.append(front_position(x, h, 0.002))
    steps = np.diff(positions)
    assert np.all(steps > 0) and steps.max() < dx


def test_front_of_nothing_and_of_a_full_channel():
    x, _ = bins()
    assert front_position(x, np.zeros_like(x), 0.002) == x[0]
    assert front_position(x, np.full_like(x, 0.1), 0.002) == pytest.approx(x[-1])


def test_front_speed_is_the_largest_forward_rate():
    t = np.linspace(0, 1, 11)
    xf = 0.1 + np.minimum(t, 0.5) * 1.2
    assert front_speed_max(t, xf) == pytest.approx(1.2)
    assert front_speed_max(t[:1], xf[:1]) == 0.0
    assert front_speed_max(t, xf[::-1]) == 0.0


def test_time_to_rest():
    t = np.linspace(0, 1, 11)
    speed = np.array([0, 0.5, 1, 0.8, 0.3, 0.0005, 0.0002, 0, 0, 0, 0])
    assert time_to_rest(t, speed, 1e-3) == pytest.approx(0.5)
    assert time_to_rest(t, np.ones(11), 1e-3) is None

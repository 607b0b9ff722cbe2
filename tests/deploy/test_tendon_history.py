"""Live tendon history: the lengths one control step before the newest reading, at any reading rate."""

from __future__ import annotations

import numpy as np

from swim_deploy.policy_server import CONTROL_STEP_S, TendonHistory


def test_previous_is_one_control_step_back_whatever_the_reading_rate():
    for rate_hz in (10.0, 20.0, 50.0):
        h = TendonHistory()
        assert h.previous() is None and h.newest is None
        speed = np.array([0.02, -0.01])  # m/s, constant
        for k in range(4):
            t = k / rate_hz
            h.add(int(t * 1e9), 0.4 + speed * t)
        assert h.previous() is not None
        np.testing.assert_allclose(h.newest - h.previous(), speed * CONTROL_STEP_S, rtol=1e-6)


def test_readings_out_of_order_or_at_one_instant_give_no_previous():
    h = TendonHistory()
    h.add(1_000_000_000, [0.40, 0.40])
    h.add(1_000_000_000, [0.41, 0.40])
    assert h.previous() is None
    h.add(900_000_000, [0.42, 0.40])
    assert h.previous() is None

"""Live policy inputs: the lengths one control step before the newest reading (at any reading
rate), the episode clock (commands played since the first chunk went out) and the last torques sent."""

from __future__ import annotations

import numpy as np

from swim_deploy.policy_server import CONTROL_STEP_S, EpisodeClock, LastCommand, TendonHistory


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


def test_the_episode_clock_counts_control_steps_since_the_first_chunk():
    clock = EpisodeClock()
    t0 = 5_000_000_000
    assert clock.steps_at(t0) == 0 and clock.steps_at(None) == 0  # no chunk sent yet: the start
    clock.started(t0)
    clock.started(t0 + 3 * 10**9)  # only the first chunk starts the clock
    step_ns = int(CONTROL_STEP_S * 1e9)
    assert clock.steps_at(t0 + 8 * step_ns) == 8
    assert clock.steps_at(t0 + 8 * step_ns + step_ns // 3) == 8  # to the nearest command
    assert clock.steps_at(t0 + 12 * step_ns - step_ns // 3) == 12
    assert clock.steps_at(t0 - step_ns) == 0  # a frame from before the first chunk


def test_the_last_command_is_zero_until_sent_and_a_query_waits_for_its_tick():
    last = LastCommand()
    np.testing.assert_array_equal(last.value, [0.0, 0.0])
    assert last.current_at(None)  # the first query, on the first frames: nothing sent, nothing to wait for
    step_ns = int(CONTROL_STEP_S * 1e9)
    tick = 7_000_000_000
    assert not last.current_at(tick)  # no torques in yet
    last.add(tick - step_ns, [0.05, 0.0])  # the tick before the one that played the chunk's last row
    assert not last.current_at(tick)  # "played" of tick came first: wait for its executed
    last.add(tick - 1000, [0.06, 0.0])  # that tick's torques (sent just before its "played")
    assert last.current_at(tick)
    np.testing.assert_array_equal(last.value, np.float32([0.06, 0.0]))
    last.add(tick + step_ns, [0.06, 0.0])  # held while the policy thinks
    assert last.current_at(tick)

"""StreamClock: on-clock pass-through, re-timing of senders off their LSL clock, jumps, drops, rate."""

import numpy as np

from tracking.sources.settings import NetworkSettings
from tracking.sources.timing import StreamClock

RATE = 30.0


def feed(clock, sent, arrival_delay=0.002, offset=0.0, rng=None):
    """Push one sample per chunk; true capture = arrival − delay; sent = capture + offset (sender's wrong clock)."""
    out = []
    for t in sent:
        delay = arrival_delay + (rng.exponential(0.002) if rng is not None else 0.0)
        out.append(clock.stamp(np.array([t + offset]), t + delay)[0])
    return np.array(out)


def test_on_clock_sender_passes_through():
    clock = StreamClock(RATE)
    t = 100.0 + np.arange(60) / RATE
    out = feed(clock, t)
    np.testing.assert_array_equal(out, t)
    assert not clock.retimed and clock.dropped == 0
    median, _ = clock.latency()
    assert abs(median - 0.002) < 1e-9
    assert abs(clock.rate(t[-1] + 0.01) - RATE) < 0.5


def test_relative_timestamps_are_restamped_on_arrival(rng):
    # LSL-KinectV2 stamps local_clock() − broadcast start: 700 s behind the LSL clock here.
    settings = NetworkSettings(transport_delay=0.001)
    clock = StreamClock(15.0, settings)
    t = 700.0 + np.arange(90) / 15.0
    out = feed(clock, t, arrival_delay=0.001, offset=-700.0, rng=rng)
    assert clock.retimed
    assert abs(clock.offset - 700.0) < 0.01
    # after the first window the capture times agree with the truth to the minimum queueing delay
    err = np.abs(out[30:] - t[30:])
    assert err.max() < 3e-3
    assert np.all(np.diff(out[30:]) > 0)


def test_clock_ahead_is_detected_even_when_small():
    clock = StreamClock(RATE)
    t = 50.0 + np.arange(30) / RATE
    out = feed(clock, t, offset=0.25)  # timestamps in the future: impossible on a shared clock
    assert clock.retimed
    np.testing.assert_allclose(out[-10:], t[-10:], atol=2e-3)


def test_backlog_after_network_drop_is_not_retimed():
    clock = StreamClock(RATE)
    t = 10.0 + np.arange(30) / RATE
    feed(clock, t[:10])
    # 20 samples delivered at once, 0.66 s late for the oldest, fresh for the newest
    out = clock.stamp(t[10:], t[-1] + 0.002)
    np.testing.assert_array_equal(out, t[10:])
    assert not clock.retimed


def test_backwards_jump_switches_to_retiming_and_stays_monotonic():
    clock = StreamClock(RATE)
    t = 20.0 + np.arange(60) / RATE
    sent = t.copy()
    sent[30:] -= 2.0  # the node's clock jumps back 2 s
    out = np.array([clock.stamp(np.array([s]), a + 0.002)[0] for s, a in zip(sent, t)])
    assert clock.backward_jumps == 1 and clock.retimed
    assert any("backwards by 1.96" in e for e in clock.events)
    assert np.all(np.diff(out[31:]) > 0)
    np.testing.assert_allclose(out[35:], t[35:], atol=3e-3)


def test_sender_restart_of_relative_clock_is_followed():
    clock = StreamClock(15.0)
    t = 300.0 + np.arange(60) / 15.0
    sent = t - 290.0
    sent[30:] = np.arange(30) / 15.0  # client restarted its broadcast: relative time restarts at 0
    out = np.array([clock.stamp(np.array([s]), a + 0.001)[0] for s, a in zip(sent, t)])
    np.testing.assert_allclose(out[40:], t[40:], atol=3e-3)


def test_dropped_frames_and_flood_rate():
    clock = StreamClock(RATE)
    t = 5.0 + np.arange(40) / RATE
    keep = np.ones(40, bool)
    keep[[10, 11, 12, 25]] = False
    feed(clock, t[keep])
    assert clock.dropped == 4
    flood = StreamClock(RATE)
    t = 5.0 + np.arange(200) / 300.0
    feed(flood, t)
    assert flood.rate(t[-1]) > 250

"""The IMU filter attached to the device: reports fused as they are read (reader thread, or ``pump`` without one)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from calibration.files import HeadsetCalibration
from tracking.errors import DeviceError
from tracking.headset import packet as pk
from tracking.headset.device import HeadsetDevice
from tracking.headset.headpose import HeadPoseEstimator
from tracking.headset.orientation import ImuOrientation
from tracking.headset.sim import SimulatedHeadset, synthetic_trajectory


class ManualClock:
    def __init__(self, t=300.0):
        self.t = t

    def __call__(self):
        return self.t


def pair(seed=4, **kw):
    """Two identical simulated headsets on one manual clock, each behind its own device (no reader thread)."""
    clock = ManualClock()
    traj = synthetic_trajectory(10.0)
    out = []
    for _ in range(2):
        sim = SimulatedHeadset(traj, clock, seed=seed, counter_start_us=pk.TIMESTAMP_MODULUS - 500_000, **kw)
        out.append((sim, HeadsetDevice(sim.open, clock, simulated=True, keepalive_ms=1000),
                    HeadPoseEstimator(HeadsetCalibration(yaw_offset=sim.true_yaw_offset))))
    return clock, out


@pytest.mark.parametrize("frame_s", [1 / 75, 0.004])   # ~13 reports a frame (batch path), or a few (one by one)
def test_pump_without_reader_thread_is_the_poll_batch_path(frame_s):
    clock, [(_, dev_a, est_a), (_, dev_b, est_b)] = pair()
    dev_b.attach(est_b)
    for _ in range(int(2.0 / frame_s)):
        clock.t += frame_s
        for part in dev_a.poll_batch():
            est_a.add_batch(part.batch, part.host_times, part.connection)
        dev_b.pump()
    a, b = est_a.orientation, est_b.orientation
    assert dev_b.reports == dev_a.reports > 1000 and (b.samples, b.lost_samples) == (a.samples, a.lost_samples)
    assert np.array_equal(b.latest.rotation, a.latest.rotation)    # VQF per sample either way
    assert np.allclose(b.latest.gyro, a.latest.gyro) and b.latest.time == pytest.approx(a.latest.time, abs=1e-9)
    assert np.allclose(est_b.rotation(clock.t + 0.013)[0], est_a.rotation(clock.t + 0.013)[0], atol=1e-12)


def test_pump_needs_a_consumer_and_a_failing_consumer_does_not_stop_the_device():
    clock, [(_, dev, _est), _] = pair()
    with pytest.raises(DeviceError, match="attach"):
        dev.pump()

    class Broken:
        def add_report(self, *a, **k):
            raise ValueError("boom")

        def add_batch(self, *a, **k):
            raise ValueError("boom")

    dev.attach(Broken())
    for _ in range(10):
        clock.t += 0.003
        dev.pump()
    assert dev.consumer_errors >= 9 and dev.connected


def test_unpublished_reports_feed_the_filter_and_leave_the_newest_sample():
    clock, [(sim, dev, _), _] = pair()
    raw = []
    dev.poll()
    for _ in range(200):
        clock.t += 0.001
        raw += dev.poll()
    every, last_only = ImuOrientation(), ImuOrientation()
    for i, r in enumerate(raw):
        ref = every.update(r.report, r.host_time)
        got = last_only.update(r.report, r.host_time, publish=i == len(raw) - 1)
        if i < len(raw) - 1:
            assert got is None and last_only.latest is None
    assert np.array_equal(got.rotation, ref.rotation) and got.time == ref.time and last_only.samples == every.samples


def test_reader_thread_fuses_without_the_loop_and_follows_a_replug():
    import pylsl

    sim = SimulatedHeadset(synthetic_trajectory(20.0, rest_s=0.0), pylsl.local_clock, seed=5)
    dev = HeadsetDevice(sim.open, pylsl.local_clock, simulated=True, reader_thread=True)
    est = HeadPoseEstimator(HeadsetCalibration())
    dev.attach(est)
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and est.orientation.samples < 200:
            time.sleep(0.02)                     # nobody polls: the reader thread feeds the filter
        assert est.orientation.samples >= 200 and est.orientation.latest is not None
        assert pylsl.local_clock() - est.orientation.latest.time < 0.1
        assert dev.pump() >= 0 and dev.consumer_errors == 0
        sim.unplug()
        while time.monotonic() < deadline and dev.connected:
            time.sleep(0.02)
        assert not dev.connected and dev.pump() == 0
        sim.replug()
        while time.monotonic() < deadline + 5.0 and not est.needs_yaw_calibration:
            time.sleep(0.02)
        assert est.needs_yaw_calibration and dev.status().reconnects == 1    # a new connection restarted the clock mapping
        before = est.orientation.samples
        while time.monotonic() < deadline + 5.0 and est.orientation.samples < before + 100:
            time.sleep(0.02)
        assert est.orientation.samples >= before + 100
    finally:
        dev.close()
    assert not dev.connected


def test_filter_sample_is_immutable_and_computed_once():
    from tracking.headset.orientation import DK2_TO_VQF, OrientationSample, quat_to_matrix

    q, g, b = np.array([0.9, 0.1, -0.3, 0.2]), np.array([0.1, -0.2, 0.3]), np.array([0.01, 0.02, -0.03])
    q /= np.linalg.norm(q)
    s = OrientationSample.from_filter(12.5, q, g, b, True)
    assert np.array_equal(s.rotation, quat_to_matrix(q) @ DK2_TO_VQF) and not s.rotation.flags.writeable
    assert np.array_equal(s.bias, DK2_TO_VQF.T @ b) and np.array_equal(s.gyro, g - DK2_TO_VQF.T @ b)
    assert s.rotation is s.rotation and s.time == 12.5 and s.at_rest
    with pytest.raises(AttributeError):
        s.time = 0.0

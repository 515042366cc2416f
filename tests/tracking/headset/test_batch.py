"""Batch decoding of DK2/DK1 reports and batch IMU fusion agree with the per-report reference path."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tracking.headset import packet as pk
from tracking.headset.batch import decode_sensor_batch, unpack_triplets
from tracking.headset.device import HeadsetDevice
from tracking.headset.orientation import DeviceClock, ImuOrientation
from tracking.headset.sim import SimulatedHeadset, synthetic_trajectory

GRAVITY_COUNTS = 98066   # 9.8066 m/s² in 1e-4 m/s² counts


def dk2_stream(rng: np.random.Generator, n: int, start_us: int = 2**32 - 150_000):
    """n DK2 reports (bytes) with one or two slots, some squeezed (num_samples > slots), a few sample-count gaps,
    a µs counter that wraps, and their host arrival times (s)."""
    reports, hosts, count = [], [], 0
    for i in range(n):
        k = 1 + (i % 7 == 0)
        acc = rng.integers(-3000, 3000, (k, 3)) + np.array([0, GRAVITY_COUNTS, 0])
        gyr = rng.integers(-800, 800, (k, 3))
        num = k + (3 if i % 11 == 0 else 0)
        if i % 37 == 5:
            count += 4                           # samples lost on the wire
        reports.append(pk.encode_dk2_sensor_report(acc, gyr, num_samples=num, sample_count=count % 65536,
                                                   timestamp_us=(start_us + count * 1000) % 2**32, temperature_centi_c=3000 + i,
                                                   raw_mag=(i, -2 * i, 300)))
        hosts.append(20.0 + count * 1e-3 + rng.uniform(0.0, 2e-3))
        count += num
    return reports, np.array(hosts)


def test_unpack_triplets_matches_reference(rng):
    values = rng.integers(pk.PACKED_MIN, pk.PACKED_MAX + 1, (200, 3))
    values[:3] = [[pk.PACKED_MIN, pk.PACKED_MAX, 0], [-1, 1, 0], [0, 0, 0]]
    packed = np.frombuffer(b"".join(pk.pack_triplet(v) for v in values), dtype=np.uint8).reshape(-1, 8)
    assert np.array_equal(unpack_triplets(packed), values)


def test_batch_decoder_matches_reference_report_for_report(rng):
    reports, _ = dk2_stream(rng, 60)
    reports.insert(4, pk.encode_dk1_sensor_report(rng.integers(-900, 900, (3, 3)), rng.integers(-900, 900, (3, 3)), counter=7,
                                                  raw_mag=(1, 2, 3)))
    reports.insert(9, b"\x0b" + bytes(20))                                  # truncated
    reports.insert(15, bytes([pk.DK2_SENSOR_REPORT_ID]) + bytes(63))       # num_samples 0
    batch = decode_sensor_batch(reports)
    assert len(batch) == len(reports) - 2 and len(batch.errors) == 2
    assert "expected 64" in batch.errors[0] and "num_samples is 0" in batch.errors[1]
    assert batch.kept is not None and not batch.kept[9] and not batch.kept[15] and batch.kept.sum() == len(batch)
    good = [r for r, keep in zip(reports, batch.kept) if keep]
    for i, raw in enumerate(good):
        ref, got = pk.decode_input_report(raw), batch.report(i)
        assert (got.report_id, got.num_samples, got.sample_count, got.timestamp_us, got.raw_mag) == \
            (ref.report_id, ref.num_samples, ref.sample_count, ref.timestamp_us, ref.raw_mag)
        assert np.array_equal(got.raw_accel, ref.raw_accel) and np.array_equal(got.raw_gyro, ref.raw_gyro)
        assert got.temperature_c == pytest.approx(ref.temperature_c)
        assert got.timestamp_wrap_us == ref.timestamp_wrap_us == batch.timestamp_wrap_us[i]


def test_empty_batch():
    assert len(decode_sensor_batch([])) == 0


def test_batch_fusion_is_the_per_report_fusion(rng):
    reports, hosts = dk2_stream(rng, 500)
    one, many = ImuOrientation(), ImuOrientation()
    for raw, host in zip(reports, hosts):
        ref = one.update(pk.decode_input_report(raw), host)
    for lo in range(0, len(reports), 13):
        got = many.update_batch(decode_sensor_batch(reports[lo:lo + 13]), hosts[lo:lo + 13])
    assert (many.samples, many.lost_samples) == (one.samples, one.lost_samples)
    assert one.lost_samples > 0
    assert np.array_equal(got.rotation, ref.rotation)      # VQF's batch update is its per-sample update in C
    assert np.allclose(got.gyro, ref.gyro) and np.allclose(got.bias, ref.bias)
    assert got.time == pytest.approx(ref.time, abs=1e-9) and got.at_rest == ref.at_rest


def test_batch_clock_is_the_per_report_clock(rng):
    device = 100.0 + np.cumsum(rng.uniform(0.9e-3, 1.1e-3, 3000))
    host = device * (1 + 40e-6) + 7.0 + rng.exponential(0.4e-3, device.shape)
    one, many = DeviceClock(), DeviceClock()
    for d, h in zip(device, host):
        one.observe(d, h)
    for lo in range(0, len(device), 17):
        many.observe_batch(device[lo:lo + 17], host[lo:lo + 17])
    probe = device[-1] + 0.5
    assert many.to_host(probe) == pytest.approx(one.to_host(probe), abs=1e-9)
    assert many.drift == pytest.approx(one.drift, abs=1e-9)
    # a restarted device counter is learnt again, in a batch as report by report
    restarted = np.arange(1, 40) * 1e-3
    one_r, many_r = one, many
    for d, h in zip(restarted, host[-1] + restarted):
        one_r.observe(d, h)
    many_r.observe_batch(restarted, host[-1] + restarted)
    assert many_r.to_host(0.05) == pytest.approx(one_r.to_host(0.05), abs=1e-9)


def test_batch_unwrap_is_the_per_report_unwrap():
    ts = (np.arange(0, 3_000_000_000 * 3, 250_000_000, dtype=np.int64) % 2**32)
    one, many = DeviceClock(), DeviceClock()
    seq = np.array([one.unwrap(int(t), 2**32) for t in ts])
    got = np.concatenate([many.unwrap_batch(ts[lo:lo + 5], 2**32) for lo in range(0, len(ts), 5)])
    assert np.allclose(got, seq) and np.all(np.diff(got) > 0)


def test_reader_thread_streams_and_follows_a_replug():
    import pylsl

    sim = SimulatedHeadset(synthetic_trajectory(20.0, rest_s=0.0), pylsl.local_clock, seed=3)
    dev = HeadsetDevice(sim.open, pylsl.local_clock, simulated=True, reader_thread=True)
    try:
        deadline = time.monotonic() + 10.0
        got = []
        while time.monotonic() < deadline and sum(len(p.batch) for p in got) < 100:
            got += dev.poll_batch()
            time.sleep(0.02)
        assert sum(len(p.batch) for p in got) >= 100 and {p.connection for p in got} == {1}
        times = np.concatenate([p.host_times for p in got])
        assert np.all(np.diff(times) >= 0)
        sim.unplug()
        while time.monotonic() < deadline and dev.connected:
            dev.poll_batch()
            time.sleep(0.02)
        assert not dev.status().connected and "disconnected" in dev.status().message
        sim.replug()
        later = []
        while time.monotonic() < deadline + 5.0 and not any(p.connection == 2 for p in later):
            later += dev.poll_batch()
            time.sleep(0.02)
        assert any(p.connection == 2 for p in later) and dev.status().reconnects == 1
    finally:
        dev.close()
    assert not dev.connected


def test_predict_rotation_matches_scipy(rng):
    from scipy.spatial.transform import Rotation

    from tracking.headset.orientation import predict_rotation

    for _ in range(50):
        R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
        w, dt = rng.normal(0.0, 3.0, 3), float(rng.uniform(0.0, 0.05))
        assert np.allclose(predict_rotation(R, w, dt), R @ Rotation.from_rotvec(w * dt).as_matrix(), atol=1e-12)
    assert np.array_equal(predict_rotation(np.eye(3), np.zeros(3), 0.01), np.eye(3))

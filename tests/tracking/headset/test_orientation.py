"""VQF orientation on DK2 axes, gap bridging, yaw offset θ0 and the device → LSL clock mapping."""

import math

import numpy as np
import pytest

from tracking.headset import packet as pk
from tracking.headset.orientation import (
    DK2_TO_VQF,
    DeviceClock,
    ImuOrientation,
    earth_to_world,
    estimate_yaw_offset,
    heading,
    predict_rotation,
    yaw_rotation,
)

G = 9.80665


def reports(n, accel, gyro, start_count=0, start_us=0, per_report=1):
    """n DK2 reports of constant raw samples (head frame SI in → counts)."""
    a = np.round(np.asarray(accel) / pk.ACCEL_SCALE_M_S2).astype(int)
    g = np.round(np.asarray(gyro) / pk.GYRO_SCALE_RAD_S).astype(int)
    out = []
    for i in range(n):
        count = start_count + i * per_report
        out.append(pk.decode_sensor_report(pk.encode_dk2_sensor_report([a] * per_report, [g] * per_report, sample_count=count,
                                                                        timestamp_us=start_us + (count + per_report - 1) * 1000)))
    return out


def test_axis_map_is_a_proper_rotation_to_z_up():
    assert np.allclose(DK2_TO_VQF @ DK2_TO_VQF.T, np.eye(3)) and np.linalg.det(DK2_TO_VQF) == pytest.approx(1.0)
    assert np.allclose(DK2_TO_VQF @ [0, 1, 0], [0, 0, 1])      # DK2 up → VQF up
    assert np.allclose(DK2_TO_VQF @ [0, 0, -1], [1, 0, 0])     # DK2 forward → VQF x


def test_level_headset_at_rest_estimates_gyro_bias_and_keeps_heading():
    imu = ImuOrientation()
    bias = np.array([0.004, -0.003, 0.002])
    for i, rep in enumerate(reports(4000, [0, G, 0], bias)):
        out = imu.update(rep, 10.0 + i * 1e-3)
    R = out.rotation
    assert np.allclose(R[:, 1], [0, 0, 1], atol=5e-3)           # y_H up
    assert abs(heading(R)) < math.radians(0.5)                  # bias mostly removed, little yaw drift
    assert out.at_rest
    assert np.allclose(out.bias, bias, atol=0.0015)
    assert np.linalg.norm(out.gyro) < 0.0015


def test_pitched_headset_tilt_comes_from_gravity():
    pitch = math.radians(20)      # looking down: gravity seen tilted toward −z_H... rotate the reaction about x_H
    up_in_head = np.array([0.0, math.cos(pitch), -math.sin(pitch)])
    imu = ImuOrientation()
    for i, rep in enumerate(reports(3000, G * up_in_head, [0, 0, 0])):
        out = imu.update(rep, i * 1e-3)
    up_world_in_head = out.rotation.T @ [0, 0, 1]
    assert np.allclose(up_world_in_head, up_in_head, atol=0.01)


def test_yaw_rate_integrates_and_gap_is_bridged():
    imu = ImuOrientation()
    rate = math.radians(90)
    for i, rep in enumerate(reports(200, [0, G, 0], [0, 0, 0])):
        imu.update(rep, i * 1e-3)
    # 0.5 s turning left about y_H at 90°/s, with reports 2 samples each and a 10-sample hole in the middle
    reps = reports(125, [0, G, 0], [0, rate, 0], start_count=200, per_report=2)
    reps += reports(120, [0, G, 0], [0, rate, 0], start_count=200 + 250 + 10, per_report=2)
    for i, rep in enumerate(reps):
        out = imu.update(rep, 0.2 + i * 2e-3)
    assert imu.lost_samples == 10
    turned = math.degrees(heading(out.rotation))
    assert turned == pytest.approx(90 * 0.5, abs=1.0)


def test_averaged_slot_counts_for_its_samples():
    imu = ImuOrientation(rest_bias=False, motion_bias=False)
    rate = math.radians(60)
    a = [0, round(G / pk.ACCEL_SCALE_M_S2), 0]
    g = [0, round(rate / pk.GYRO_SCALE_RAD_S), 0]
    count = 0
    for i in range(100):   # 100 reports × 5 samples = 0.5 s
        rep = pk.decode_sensor_report(pk.encode_dk2_sensor_report([a, a], [g, g], num_samples=5, sample_count=count))
        count += 5
        out = imu.update(rep, i * 5e-3)
    assert math.degrees(heading(out.rotation)) == pytest.approx(30.0, abs=0.5)


def test_yaw_offset_procedure():
    R_earth = yaw_rotation(0.7) @ DK2_TO_VQF    # a level head facing heading 0.7 rad
    theta0 = estimate_yaw_offset(R_earth)
    assert theta0 == pytest.approx(0.7)
    assert heading(earth_to_world(R_earth, theta0)) == pytest.approx(0.0, abs=1e-12)
    assert estimate_yaw_offset(R_earth, true_heading=math.pi / 2) == pytest.approx(0.7 - math.pi / 2)


def test_prediction_from_gyro():
    R = np.eye(3)
    out = predict_rotation(R, np.array([0.0, 1.0, 0.0]), 0.1)
    assert np.allclose(out, [[math.cos(0.1), 0, math.sin(0.1)], [0, 1, 0], [-math.sin(0.1), 0, math.cos(0.1)]])


def test_device_clock_unwraps_and_tracks_drift(rng):
    clock = DeviceClock(window_s=20.0, bin_s=0.5)
    offset, drift = 1234.5, 60e-6
    start_us = pk.TIMESTAMP_MODULUS - 5_000_000       # wraps 5 s in
    errs = []
    for k in range(0, 40_000, 4):                     # 40 s of 250 Hz observations
        true_device_s = k * 1e-3
        raw = (start_us + k * 1000) % pk.TIMESTAMP_MODULUS
        d = clock.unwrap(raw, pk.TIMESTAMP_MODULUS)
        host_true = offset + true_device_s * (1 + drift)
        clock.observe(d, host_true + rng.exponential(0.002))     # USB/OS delay ≥ 0
        if k > 10_000:
            errs.append(clock.to_host(d) - host_true)
    assert d == pytest.approx(start_us * 1e-6 + 39.996, abs=1e-6)   # continuous across the wrap
    assert clock.drift == pytest.approx(drift, abs=20e-6)
    assert np.max(np.abs(errs)) < 0.5e-3


def test_clock_before_data_is_nan():
    assert math.isnan(DeviceClock().to_host(1.0))


def test_quaternion_to_matrix_matches_scipy():
    from scipy.spatial.transform import Rotation

    from tracking.headset.orientation import quat_to_matrix

    rng = np.random.default_rng(7)
    for q in rng.normal(size=(20, 4)):
        q /= np.linalg.norm(q)
        expected = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        np.testing.assert_allclose(quat_to_matrix(q), expected, atol=1e-12)


def test_device_clock_ignores_a_backlog_read_late_at_start(rng):
    """Reports of the first seconds read late in bursts (the reader held back while shaders compiled) must not tilt
    the offset fit: the mapping stays on the lower envelope and maps the newest report to its true time."""
    clock = DeviceClock()
    d = np.arange(0.0, 30.0, 0.001)
    late = np.clip(1.8 - 0.6 * d, 0.0, None) + rng.exponential(0.0005, len(d))   # a 1.8 s backlog draining over 3 s
    host = 500.0 + d * (1.0 + 40e-6) + late
    for lo in range(0, len(d), 13):
        clock.observe_batch(d[lo:lo + 13], host[lo:lo + 13])
    assert abs(clock.to_host(d[-1]) - (500.0 + d[-1] * (1.0 + 40e-6))) < 2e-3
    assert abs(clock.drift - 40e-6) < 2e-5

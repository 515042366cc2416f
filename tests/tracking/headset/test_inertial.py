"""The headset accelerometer's share of the Head joint's display-time prediction (tracking/headset/inertial.py)."""

from __future__ import annotations

import math

import numpy as np

from tracking.fusion.prediction import DisplayPredictor
from tracking.headset import packet as pk
from tracking.headset.headpose import HeadPoseEstimator
from tracking.headset.inertial import GRAVITY_M_S2, InertialAid
from tracking.headset.sim import HeadTrajectory, ImuNoise, synthesize_imu

A, W = 0.10, 2 * math.pi * 1.0   # a head swaying 10 cm at 1 Hz along x


def _x(t):
    return A * math.sin(W * t)


def _v(t):
    return A * W * math.cos(W * t)


def test_the_double_integral_since_the_line_instant_closes_most_of_the_line_error():
    aid = InertialAid()
    errors_line, errors_aided = [], []
    for k, t in enumerate(np.arange(0.0, 12.0, 0.001)):
        aid.add(float(t), np.array([-A * W * W * math.sin(W * t), 0.0, GRAVITY_M_S2]), np.eye(3))
        if t > 8.0 and k % 37 == 0:
            t_d = t + 0.015                                   # a display frame ahead of the newest sample
            t_c = t_d - 0.19                                  # the ~0.2 s the cameras' line has to bridge
            line = _x(t_c) + _v(t_c) * (t_d - t_c)
            errors_line.append(abs(line - _x(t_d)))
            errors_aided.append(abs(line + aid.displacement(t_c, t_d)[0] - _x(t_d)))
    assert np.mean(errors_line) > 0.03                          # the line alone: centimetres off
    assert np.mean(errors_aided) < 0.15 * np.mean(errors_line), (np.mean(errors_aided), np.mean(errors_line))


def test_a_constant_bias_and_leftover_gravity_are_not_integrated():
    aid = InertialAid()
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(0.02), -math.sin(0.02)], [0.0, math.sin(0.02), math.cos(0.02)]])
    for t in np.arange(0.0, 30.0, 0.002):                    # a still head, 0.1 m/s² of bias, 1.1° of tilt error
        aid.add(float(t), tilt @ np.array([0.1, 0.0, GRAVITY_M_S2]), np.eye(3))
    assert np.linalg.norm(aid.displacement(29.8, 30.0)) < 0.001
    # a stale or empty aid adds nothing and says so
    assert not aid.ok(31.0) and not InertialAid().ok(1.0)
    assert np.array_equal(InertialAid().displacement(1.0, 1.2), np.zeros(3))


def test_the_line_anchor_reproduces_the_predictor():
    pred = DisplayPredictor(window_s=0.2)
    for k in range(30):
        t = 10.0 + k / 75.0
        pos = np.zeros((25, 3))
        pos[:, 0] = 0.3 * t + 0.2 * t * t
        pred.add(t, t - 0.07, pos)
    p_c, v, t_c, t_max = pred.anchor(3)
    for t_d in (pred.newest_time + 0.01, pred.newest_time + 0.3):
        assert np.allclose(p_c + v * (min(t_d, t_max) - t_c), pred.predict(t_d, 3), atol=1e-12)


def test_estimator_fed_dk2_report_bytes_predicts_the_swaying_head():
    """Real DK2 report bytes from the headset simulator (1 kHz, its noise and gyro bias), decoded and fused by the
    estimator; the Head's line anchored 0.15 s back plus the estimator's inertial share lands within a few mm."""
    t = np.arange(0.0, 8.0, 0.005)
    level = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # a level head facing +x
    traj = HeadTrajectory(t, np.stack([A * np.sin(W * t), 0 * t, 1.6 + 0 * t], axis=1), np.repeat(level[None], t.size, 0))
    raw_a, raw_g = synthesize_imu(traj, 0.0, 7900, ImuNoise(), np.random.default_rng(3))
    est = HeadPoseEstimator()
    est.set_yaw_offset(0.0)
    aided, line_only = [], []
    for k in range(7900):
        when = k / pk.IMU_RATE_HZ
        est.add_report(pk.decode_sensor_report(pk.encode_dk2_sensor_report(raw_a[k:k + 1], raw_g[k:k + 1], sample_count=k,
                                                                           timestamp_us=int(when * 1e6))), when + 0.002)
        if k > 3000 and k % 97 == 0:
            # the Earth frame's yaw is the filter's own: align it once with the truth, as the headset step does
            if not aided:
                M = level @ est.earth_rotation().T
                est.set_yaw_offset(-math.atan2(M[1, 0], M[0, 0]))   # (empties the aid: its samples had the old yaw)
                aided.append(None)
                continue
            t_d = when + 0.015
            t_c = t_d - 0.15
            line = (np.array([_x(t_c), 0.0, 1.6]), np.array([_v(t_c), 0.0, 0.0]), t_c, t_d + 1.0)
            got = est.inertial_head(t_d, line)
            if got is not None:
                aided.append(abs(got[0] - _x(t_d)))
                line_only.append(abs(line[0][0] + line[1][0] * 0.15 - _x(t_d)))
    aided = [e for e in aided if e is not None]
    assert len(aided) > 20
    assert np.mean(line_only) > 0.02 and np.mean(aided) < 0.3 * np.mean(line_only), (np.mean(aided), np.mean(line_only))


def test_a_new_yaw_offset_empties_the_aid_and_the_same_one_keeps_it():
    """Accelerations stored under one θ0 point the wrong way under another: a new θ0 starts the aid afresh."""
    est = HeadPoseEstimator()
    est.set_yaw_offset(0.3)
    for k in range(50):
        est.inertial.add(k * 0.001, np.array([0.5, 0.0, GRAVITY_M_S2]), np.eye(3))
    assert est.inertial.ok(0.05)
    est.set_yaw_offset(0.3)
    assert est.inertial.ok(0.05)
    est.set_yaw_offset(0.4)
    assert not est.inertial.ok(0.05) and math.isnan(est.inertial.newest_time)


def test_a_head_turning_in_place_stays_in_place_with_the_lever_correction():
    """The IMU sits on the headset, off the Head joint: a head turning about a vertical axis through the joint swings
    the IMU on a circle.  The accelerometer's share alone moves the predicted joint by centimetres; with the lever
    term (rigid-body kinematics, inertial.py) the joint stays where it is."""
    w = 6.0                                                            # rad/s about world z
    R0 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])                # head (x right, y up, z back) → world (z up)
    r = np.array([0.0, 0.03, -0.08])                                   # the IMU from the joint, head frame

    def rot(s):
        a = w * max(s - 1.0, 0.0)                                      # still for a second, then turning
        c, sn = math.cos(a), math.sin(a)
        return np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]]) @ R0

    aid = InertialAid()
    for s in np.arange(0.0, 8.0, 0.001):
        R = rot(s)
        p = R @ r
        turning = s > 1.0
        a_imu = -w * w * np.array([p[0], p[1], 0.0]) * turning         # centripetal, toward the vertical axis
        aid.add(float(s), R.T @ (a_imu + [0, 0, GRAVITY_M_S2]), R, np.array([0.0, w * turning, 0.0]))
    t_c, t_d = 7.80, 7.95
    shown = aid.displacement(t_c, t_d)
    fixed = shown + aid.lever(t_c, t_d, rot(t_d), r)
    assert np.linalg.norm(shown) > 0.01                                 # the IMU's swing, taken for the joint's
    assert np.linalg.norm(fixed) < 0.003, fixed


def test_a_longer_position_window_keeps_the_aid():
    """The loop asks for the Head ``position_lag_s`` past the display time; the IMU's freshness is judged at the display
    time, so a position window of 0.1 s (0.05 s ahead) keeps the accelerometer's share instead of dropping it."""
    from tracking.headset.settings import HeadsetSettings

    est = HeadPoseEstimator(settings=HeadsetSettings(position_window_s=0.1))
    est.set_yaw_offset(0.0)
    now = 2.0
    for k in range(2000):                                          # 1 kHz up to now
        est.inertial.add(k * 0.001, np.array([0.0, 0.0, GRAVITY_M_S2]), np.eye(3))
    for k in range(40):                                            # the loop's averaged Head, 75 Hz up to now
        est.update_head(now - 0.5 + k / 75.0, np.array([0.0, 0.0, 1.6]))
    lag = est.position_lag_s
    assert 0.04 < lag < 0.06
    display = now + 1 / 75.0
    line = (np.array([0.0, 0.0, 1.6]), np.zeros(3), display - 0.15, display + 1.0)
    assert est.inertial_head(display + lag, line) is not None
    assert est.inertial_head(display + 0.2, line) is None            # an IMU that stopped 0.2 s ago does not help

"""CorrectionBlend: the cameras' line-to-line jumps blended into the viewpoint, the motion between lines shown at once."""

import numpy as np
import pytest

from tracking.headset.blend import CorrectionBlend, line_at

DT = 1 / 75


def _lines(n: int, speed: float, noise: np.ndarray, lag_s: float = 0.0, gain: float = 1.0):
    """A head moving at ``speed`` m/s along x; frame k's line passes ``noise[k]`` m off the truth (and ``lag_s``
    behind it) with ``gain`` times its velocity, a new line every frame."""
    for k in range(n):
        t = k * DT
        p = np.array([speed * (t - lag_s) + noise[k], 0.0, 1.6])
        yield t, (p, np.array([gain * speed, 0.0, 0.0]), t, t + 0.2)


def _run(blend: CorrectionBlend, n: int, speed: float, noise: np.ndarray, lag_s: float = 0.0, gain: float = 1.0) -> np.ndarray:
    return np.array([blend.update(t, line, lambda ln, t=t: line_at(ln, t))[0] - speed * t
                     for t, line in _lines(n, speed, noise, lag_s, gain)])


def test_noisy_lines_are_smoothed_and_a_steady_motion_is_not_delayed():
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.005, 600)
    raw = _run(CorrectionBlend(tau_s=0.0), 600, 1.0, noise)          # the error of each frame's head, m
    blended = _run(CorrectionBlend(tau_s=0.2, rate_tau_s=0.5), 600, 1.0, noise)
    np.testing.assert_allclose(raw, noise, atol=1e-12)                # tau 0: the newest line as it is
    swim_raw, swim = np.abs(np.diff(raw)).mean(), np.abs(np.diff(blended[150:])).mean()
    assert swim < 0.3 * swim_raw, (swim, swim_raw)                    # the viewpoint's excess motion per frame
    assert abs(blended[150:].mean()) < 0.002                          # no lag on the steady motion (1 m/s: 2 mm = 2 ms)
    assert blended[150:].std() < noise.std()


def test_a_line_that_lags_steadily_adds_no_lag_with_the_rate_term():
    """Lines 30 ms behind a 1 m/s walk whose velocity reads 20 % low: each new line is ahead of the last one's
    extrapolation, so the jumps all point forward; without the mean rate added back the offset would stand at
    −rate·τ (a further 40 mm behind here)."""
    noise = np.zeros(600)
    kw = {"lag_s": 0.03, "gain": 0.8}
    with_rate = _run(CorrectionBlend(tau_s=0.2, rate_tau_s=0.5), 600, 1.0, noise, **kw)
    without = _run(CorrectionBlend(tau_s=0.2, rate_tau_s=0.0), 600, 1.0, noise, **kw)
    line_alone = _run(CorrectionBlend(tau_s=0.0), 600, 1.0, noise, **kw)
    assert line_alone[300:].mean() == pytest.approx(-0.03)
    assert abs(with_rate[300:].mean() - line_alone[300:].mean()) < 0.001
    assert without[300:].mean() < line_alone[300:].mean() - 0.03      # the lag the rate term removes, shown to exist


def test_a_large_jump_is_taken_at_once_and_no_line_gives_none():
    blend = CorrectionBlend(tau_s=0.2, rate_tau_s=0.5, max_jump_m=0.05)
    first = (np.array([0.0, 0.0, 1.6]), np.zeros(3), 0.0, 1.0)
    small = (np.array([0.01, 0.0, 1.6]), np.zeros(3), DT, 1.0)
    far = (np.array([0.5, 0.0, 1.6]), np.zeros(3), 2 * DT, 1.0)
    assert blend.update(0.0, None, lambda ln: line_at(ln, 0.0)) is None
    np.testing.assert_allclose(blend.update(0.0, first, lambda ln: line_at(ln, 0.0)), first[0])
    shown = blend.update(DT, small, lambda ln: line_at(ln, DT))
    assert 0.0 < shown[0] < 0.01                                     # a small jump: blended in
    np.testing.assert_allclose(blend.update(2 * DT, far, lambda ln: line_at(ln, 2 * DT)), far[0])   # a re-acquired head
    np.testing.assert_allclose(blend.offset, 0.0)
    blend.reset()
    np.testing.assert_allclose(blend.update(3 * DT, small, lambda ln: line_at(ln, 3 * DT)), small[0])


def test_the_estimator_blends_with_the_imu_and_shows_the_line_as_it_is_without():
    from tracking.headset.headpose import HeadPoseEstimator
    from tracking.headset.inertial import GRAVITY_M_S2
    from tracking.headset.settings import HeadsetSettings

    a = (np.array([1.0, 2.0, 1.6]), np.array([0.5, 0.0, 0.0]), 10.0, 10.3)
    b = (line_at(a, 10.01) + [0.004, 0.0, 0.0], a[1], 10.01, 10.31)        # 4 mm ahead of a
    cameras = HeadPoseEstimator()                                        # no IMU report: the line alone, as it is
    np.testing.assert_allclose(cameras.display_head(10.1, a), line_at(a, 10.1))
    np.testing.assert_allclose(cameras.display_head(10.1 + DT, b), line_at(b, 10.1 + DT))
    assert cameras.display_head(10.1, None) is None

    def with_imu(settings=None):
        est = HeadPoseEstimator(settings=settings)
        est.set_yaw_offset(0.0)
        for k in range(1000):                                            # a still IMU, 1 kHz up to the display
            est.inertial.add(9.2 + k * 0.001, np.array([0.0, 0.0, GRAVITY_M_S2]), np.eye(3))
        return est

    est = with_imu()
    np.testing.assert_allclose(est.display_head(10.1, a), line_at(a, 10.1), atol=1e-6)
    got = est.display_head(10.1 + DT, b)
    assert 0.0 < got[0] - line_at(a, 10.1 + DT)[0] < 0.002             # most of the 4 mm jump held back on its first frame
    off = with_imu(HeadsetSettings(correction_tau_s=0.0))
    off.display_head(10.1, a)
    np.testing.assert_allclose(off.display_head(10.1 + DT, b), line_at(b, 10.1 + DT), atol=1e-6)
    with pytest.raises(ValueError, match="correction_tau_s"):
        HeadsetSettings(correction_tau_s=-1.0)

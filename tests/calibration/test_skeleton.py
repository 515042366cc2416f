"""Skeleton-based sensor pose: robust fit, block-jackknife uncertainty, refusal of a window that cannot constrain it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration.frames import make_pose, transform_points
from calibration.rigid import pose_difference
from calibration.skeleton import (correction_parameters, fit_sensor_pose, leave_one_out_consensus, move_as_pose, relative_pose,
                                  robust_rigid)
from tracking.errors import CalibrationError

RATE = 30.0


def _walk(rng, seconds: float, spread_m: float) -> np.ndarray:
    """(T, 25, 3) a body-sized cloud of 25 joints whose centre wanders over ``spread_m`` of floor (world, m)."""
    n = int(seconds * RATE)
    body = np.column_stack([rng.uniform(-0.25, 0.25, 25), rng.uniform(-0.15, 0.15, 25), np.linspace(0.05, 1.7, 25)])
    phase = np.linspace(0, 2 * np.pi * seconds / 8.0, n)
    centre = np.column_stack([spread_m * np.cos(phase), spread_m * np.sin(2 * phase) / 2, np.zeros(n)])
    yaw = phase / 2
    rot = Rotation.from_euler("z", yaw[:, None]).as_matrix()            # the body turns as it walks
    return np.einsum("tij,kj->tki", rot, body) + centre[:, None, :]


def _sensors(truth: np.ndarray, rng, noise: float, moved: int | None = None, delta: np.ndarray | None = None, bias=None):
    """(K=4, T, 25, 3) what four sensors report in the world frame (with their old poses) and qualities."""
    obs = truth[None].repeat(4, axis=0) + rng.normal(0, noise, (4,) + truth.shape)
    if bias is not None:
        obs += bias[:, None, None, :]
    if moved is not None:
        # a sensor that moved by delta reports the world as if moved by delta⁻¹ (its old pose is wrong by delta)
        obs[moved] = transform_points(np.linalg.inv(delta), obs[moved].reshape(-1, 3)).reshape(obs[moved].shape)
    return obs, np.ones(obs.shape[:3])


POSE = make_pose(Rotation.from_euler("xyz", [100, 0, 30], degrees=True).as_matrix(), [2.0, -1.5, 1.6])


def test_a_moved_sensor_is_found_and_corrected(rng):
    truth = _walk(rng, 20.0, 0.8)
    delta = move_as_pose(np.array([0.5, -0.4, 2.0, 0.02, -0.02, -0.01]), POSE[:3, 3])
    obs, q = _sensors(truth, rng, 0.01, moved=1, delta=delta)
    times = np.arange(truth.shape[0]) / RATE
    fit = fit_sensor_pose(POSE, obs, q, times, 1)
    dm, ddeg = pose_difference(fit.T_world_camera, delta @ POSE)
    assert dm < 0.005 and ddeg < 0.1 and fit.constrained, fit.problems
    expected = correction_parameters(delta, POSE[:3, 3])
    np.testing.assert_allclose(fit.move[:3], expected[:3], atol=0.05)
    np.testing.assert_allclose(fit.move[3:], expected[3:], atol=0.004)
    # its reported 1σ is of the size of the error actually made (not 10 × smaller)
    assert 0.2 * dm < fit.translation_sigma_m * 3 and fit.rotation_sigma_deg < 0.1
    still = fit_sensor_pose(POSE, obs, q, times, 0)   # judged against a consensus that includes the moved sensor
    assert still.translation_m < 0.01 and still.rotation_deg < 0.2


def test_standing_still_is_refused_with_the_movement_to_ask_for(rng):
    truth = _walk(rng, 20.0, 0.0)
    obs, q = _sensors(truth, rng, 0.01)
    fit = fit_sensor_pose(POSE, obs, q, np.arange(truth.shape[0]) / RATE, 2)
    assert not fit.constrained
    assert any("rotation about the vertical" in p and "walk across the room" in p for p in fit.problems)


def test_relative_fit_cancels_a_lasting_bias(rng):
    bias = np.array([[0.0, 0, 0], [0.03, -0.02, 0.01], [0, 0, 0], [0, 0, 0]])   # sensor 1 always sees the body 3.7 cm off
    delta = move_as_pose(np.array([0.0, 0.0, 1.5, 0.015, 0.0, 0.0]), POSE[:3, 3])
    before, q = _sensors(_walk(rng, 15.0, 0.8), rng, 0.01, bias=bias)
    after, _ = _sensors(_walk(rng, 15.0, 0.8), rng, 0.01, moved=1, delta=delta, bias=bias)
    t = np.arange(before.shape[1]) / RATE
    fb, fa = fit_sensor_pose(POSE, before, q, t, 1), fit_sensor_pose(POSE, after, q, t, 1)
    absolute = pose_difference(fa.T_world_camera, delta @ POSE)
    relative = pose_difference(relative_pose(POSE, fa.correction, fb.correction), delta @ POSE)
    assert relative[0] < 0.006 and relative[1] < 0.1
    assert absolute[0] > 3 * relative[0]


def test_robust_fit_shrugs_off_outliers(rng):
    a = rng.uniform(-1, 1, (2000, 3))
    pose = make_pose(Rotation.from_rotvec([0.02, -0.01, 0.03]).as_matrix(), [0.05, -0.02, 0.01])
    b = transform_points(pose, a) + rng.normal(0, 0.005, a.shape)
    b[:200] += rng.normal(0, 0.4, (200, 3))   # 10 % wild joints (mirror swaps, outliers)
    fit = robust_rigid(a, b)
    dm, ddeg = pose_difference(fit.pose, pose)
    assert dm < 0.003 and ddeg < 0.1
    assert fit.weights[:200].mean() < 0.3 * fit.weights[200:].mean()


def test_consensus_needs_two_others_and_leaves_the_sensor_out(rng):
    obs = rng.normal(0, 1, (4, 5, 25, 3))
    q = np.ones((4, 5, 25))
    q[2:, :, 0] = 0.0                       # joint 0 seen by sensors 0 and 1 only
    cons, w = leave_one_out_consensus(obs, q, 0)
    assert np.isnan(cons[:, 0]).all() and (w[:, 0] == 0).all()
    np.testing.assert_allclose(cons[:, 1], np.median(obs[1:, :, 1], axis=0))
    cons_x, _ = leave_one_out_consensus(obs, q, 0, exclude=(3,))
    np.testing.assert_allclose(cons_x[:, 1], obs[1:3, :, 1].mean(axis=0))


def test_too_little_data_is_a_calibration_error(rng):
    truth = _walk(rng, 2.0, 0.8)
    obs, q = _sensors(truth, rng, 0.01)
    with pytest.raises(CalibrationError, match="usable joints"):
        fit_sensor_pose(POSE, obs, q, np.arange(truth.shape[0]) / RATE, 1)
    q[:] = 0
    with pytest.raises(CalibrationError, match="joint samples"):
        fit_sensor_pose(POSE, obs, q, np.arange(truth.shape[0]) / RATE, 1)


def test_the_95_percent_bound_uses_students_factor_for_few_blocks():
    from scipy.stats import t

    from calibration.skeleton import bound_factor

    one = np.full(6, 0.01)
    assert bound_factor([one], [10]) == pytest.approx(t.ppf(0.975, 9))           # 2.26, not 1.96, from ten blocks
    assert bound_factor([one], [100000]) == pytest.approx(1.96, abs=0.01)
    # two independent estimates of equal σ from 10 and 15 blocks: Welch–Satterthwaite ν = 4 / (1/9 + 1/14) ≈ 21.9
    assert bound_factor([one, one], [10, 15]) == pytest.approx(t.ppf(0.975, 4 / (1 / 9 + 1 / 14)))
    # a known-size term (n → ∞) adds no uncertainty about the uncertainty
    assert bound_factor([one, one], [10, 10 ** 9]) < bound_factor([one], [10])


def test_a_systematic_term_widens_the_steps_bound_and_can_refuse_it(rng):
    from calibration.files import Calibration
    from calibration.skeleton import run_skeleton
    from tracking.sim.layout import default_layout

    layout = default_layout()
    names = tuple(c.name for c in layout.cameras)
    truth = _walk(rng, 20.0, 0.9)
    before, q = _sensors(truth, rng, 0.01)
    after, _ = _sensors(_walk(rng, 20.0, 0.9), rng, 0.01)
    t = np.arange(truth.shape[0]) / RATE
    calib = Calibration(layout.cameras)
    plain = run_skeleton(calib, names, t, after, q, names[1], (t, before, q))
    wide = run_skeleton(calib, names, t, after, q, names[1], (t, before, q), systematic=np.array([0.3, 0.3, 0.3, 0.01, 0.01, 0.01]))
    assert plain.passed, [(c.label, c.value) for c in plain.checks]
    assert wide.values["bound_m"] > plain.values["bound_m"] + 0.02 and wide.values["bound_deg"] > 1.0
    assert not wide.passed and any("too uncertain" in p for p in wide.values["problems"])


def test_the_step_takes_joints_of_quality_0_4_which_a_plain_fit_leaves_out(rng):
    from calibration.files import Calibration
    from calibration.skeleton import MIN_QUALITY, STEP_MIN_QUALITY, run_skeleton
    from tracking.sim.layout import default_layout

    layout = default_layout()
    names = tuple(c.name for c in layout.cameras)
    before, q = _sensors(_walk(rng, 20.0, 0.9), rng, 0.01)
    after, _ = _sensors(_walk(rng, 20.0, 0.9), rng, 0.01)
    t = np.arange(before.shape[1]) / RATE
    q = np.full(q.shape, 0.5 * (STEP_MIN_QUALITY + MIN_QUALITY))   # every joint between the two thresholds
    with pytest.raises(CalibrationError, match="joint samples"):
        fit_sensor_pose(POSE, after, q, t, 1)
    report = run_skeleton(Calibration(layout.cameras), names, t, after, q, names[1], (t, before, q))
    assert report.passed, [(c.label, c.value) for c in report.checks]

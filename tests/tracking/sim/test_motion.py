"""The exercise library: exact bone lengths, feet on the floor, foot raises, crate handling, parameters."""

import numpy as np
import pytest

from tests.tolerances import TOL
from tracking import lab
from tracking.errors import ConfigError
from tracking.sim import body
from tracking.sim.exercises import DEPOSIT, LIFTS
from tracking.sim.motion import EXERCISES, make_motion
from tracking.skeleton import Joint as J
from tracking.skeleton import bone_lengths


def knee_angle(p, side="Left"):
    a = p[:, J["Hip" + side]] - p[:, J["Knee" + side]]
    b = p[:, J["Ankle" + side]] - p[:, J["Knee" + side]]
    cos = (a * b).sum(-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.mark.parametrize("exercise", EXERCISES)
def test_every_exercise_is_anatomical_and_starts_with_three_foot_raises(exercise):
    m = make_motion(exercise, rate=30.0)
    assert m.positions.shape == (m.times.size, 25, 3) and np.isfinite(m.positions).all()
    lengths = bone_lengths(m.positions)
    assert np.ptp(lengths, axis=0).max() < TOL.exact * 1e3
    # the supporting foot stays on the floor
    ankles = m.positions[:, [J.AnkleLeft, J.AnkleRight], 2].min(axis=1)
    assert np.abs(ankles - body.ANKLE_HEIGHT * 1.75).max() < 0.01
    # three raises of the right foot in the first seconds
    early = m.times < 6.5
    lift = m.positions[early, J.AnkleRight, 2] - m.positions[early, J.AnkleLeft, 2]
    above = lift > 0.08
    assert np.count_nonzero(np.diff(above.astype(int)) == 1) == 3


def test_segments_scale_with_height():
    short, tall = make_motion("fixed_pose", height=1.5, duration=2, rate=30), make_motion("fixed_pose", height=2.0, duration=2, rate=30)
    np.testing.assert_allclose(bone_lengths(tall.positions[0]) / bone_lengths(short.positions[0]), 2.0 / 1.5, rtol=1e-9)
    assert abs(short.positions[0, J.Head, 2] / 1.5 - body.HEAD_HEIGHT) < 0.02


@pytest.mark.parametrize("exercise", ["lifting", "lifting_floor", "rotation_right", "rotation_left"])
def test_lifting_hands_hold_the_crate_handles_and_it_rests_on_the_lab_furniture(exercise):
    m = make_motion(exercise, rate=30.0)
    crate, held = m.extras["crate"], m.extras["crate_held"]
    assert held.any() and (~held).any()
    hands = m.positions[:, [J.HandLeft, J.HandRight]]
    mid = hands.mean(axis=1)
    assert np.linalg.norm(mid - crate, axis=1)[held].max() < 0.01
    np.testing.assert_allclose(np.linalg.norm(hands[:, 0] - hands[:, 1], axis=1)[held], 2 * lab.HANDLE_HALF_SPACING, atol=0.01)
    # resting places: handle midpoint = surface height + handle height, inside the footprint (tracking.lab)
    low, shelf = lab.CRATE_SPOTS[LIFTS[exercise].spot], lab.CRATE_SPOTS[DEPOSIT]
    np.testing.assert_allclose(crate[0], low.handle_point, atol=1e-9)
    on_shelf = np.linalg.norm(crate - shelf.handle_point, axis=1) < 1e-6
    assert on_shelf.any()
    assert abs(crate[:, 2].min() - (low.height + lab.HANDLE_HEIGHT)) < 1e-6
    # the crate does not move unless it is held
    speed = np.linalg.norm(np.diff(crate, axis=0), axis=1)
    assert speed[~held[1:] & ~held[:-1]].max() < 1e-9
    # it never passes through the shelf board: over the board's footprint its bottom is above the board
    bottom = crate[:, 2] - lab.HANDLE_HEIGHT
    over = np.array([lab.SHELF.contains(lab.crate_corners(x, y, np.degrees(a))).any()
                     for (x, y, _), a in zip(crate, m.extras["crate_yaw"])])
    assert (bottom[over] >= lab.SHELF_HEIGHT - 1e-6).all()


@pytest.mark.parametrize("exercise", ["lifting", "lifting_floor", "rotation_right", "rotation_left"])
def test_lifting_body_passes_beside_the_furniture(exercise):
    m = make_motion(exercise, rate=15.0)
    joints = [J.Head, J.Neck, J.SpineShoulder, J.SpineMid, J.ShoulderLeft, J.ShoulderRight, J.ElbowLeft, J.ElbowRight]
    for s in lab.SUPPORTS:  # joint centres stay ≥ 2 cm from every table top and the shelf board
        lo, hi = np.array([s.x_min, s.y_min, s.height - lab.BOARD_THICKNESS]), np.array([s.x_max, s.y_max, s.height])
        p = m.positions[:, joints]
        d = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
        assert d.min() > 0.02, s.name


def test_rotation_tasks_twist_toward_their_side():
    right, left = make_motion("rotation_right", rate=30.0), make_motion("rotation_left", rate=30.0)
    assert right.extras["crate"][:, 1].min() < -0.3 and left.extras["crate"][:, 1].max() > 0.3


def test_squat_depths_and_knee_flexion():
    squat, deep = make_motion("squat", rate=30.0), make_motion("deep_squat", rate=30.0)
    k_squat = 180 - knee_angle(squat.positions).min()
    k_deep = 180 - knee_angle(deep.positions).min()
    assert k_squat > 50 and k_deep > 1.5 * k_squat


def test_walking_circles_the_centre_and_marching_stays_put():
    walk = make_motion("walking", rate=30.0)
    r = np.linalg.norm(walk.positions[:, J.SpineBase, :2], axis=1)
    assert abs(np.median(r) - 0.8) < 0.1
    assert np.ptp(np.unwrap(np.arctan2(walk.positions[:, J.SpineBase, 1], walk.positions[:, J.SpineBase, 0]))) > 1.8 * np.pi
    march = make_motion("marching", rate=30.0)
    assert np.ptp(march.positions[:, J.SpineBase, :2], axis=0).max() < 0.1
    assert (180 - knee_angle(march.positions, "Right")).max() > 60


def test_duration_repetitions_speed_and_placement():
    m = make_motion("lifting", duration=12.0, rate=60.0)
    assert abs(m.duration - 12.0) < 1e-9 and m.rate == 60.0
    slow, fast = make_motion("marching", repetitions=1, rate=30), make_motion("marching", repetitions=1, speed=2.0, rate=30)
    assert fast.duration < slow.duration
    moved = make_motion("fixed_pose", duration=2, rate=30, position=(1.0, -0.5), facing=np.pi / 2)
    base = make_motion("fixed_pose", duration=2, rate=30)
    assert np.allclose(moved.positions[:, J.SpineBase, :2].mean(0), [1.0, -0.5], atol=0.02)
    # facing +Y: the left hip is toward −X
    assert moved.positions[0, J.HipLeft, 0] < moved.positions[0, J.HipRight, 0]
    assert base.positions[0, J.HipLeft, 1] > base.positions[0, J.HipRight, 1]


def test_bad_parameters_raise_config_errors():
    with pytest.raises(ConfigError, match="unknown exercise"):
        make_motion("yoga")
    with pytest.raises(ConfigError):
        make_motion("squat", height=0.1)


def test_motion_resamples_with_cubic_splines():
    m = make_motion("marching", duration=4, rate=120)
    t = np.array([1.0 / 240, 2.0])
    p = m.at(t)
    assert np.allclose(p[1], m.positions[240], atol=1e-9)
    assert np.isnan(m.at(np.array([10.0]))).all()

"""Each sensor-model effect is visible when switched on and absent when off."""

import numpy as np
import pytest

from calibration.files import Calibration
from tests.tolerances import TOL
from tracking.sim.effects import SWITCHES, SensorEffects
from tracking.sim.kinect import KinectModel
from tracking.sim.layout import default_layout, make_camera
from tracking.sim.motion import make_motion
from tracking.sim.session import simulate_session
from tracking.skeleton import INFERRED, MIRROR, TRACKED
from tracking.skeleton import Joint as J

LAYOUT = default_layout()
STILL = make_motion("fixed_pose", duration=4.0, rate=60.0)


def observe(effects, motion=STILL, camera=None, seed=1, passerby=None):
    cam = camera or LAYOUT.cameras[0]
    return KinectModel(cam, effects).observe(motion, np.random.default_rng(seed), passerby)


def residual(track, motion=STILL, camera=None):
    """Reported minus true joint positions, world metres, (N, 25, 3)."""
    cam = camera or LAYOUT.cameras[0]
    world = cam.kinect_to_world(track.positions[:, 0])
    return world - motion.at(track.capture_times)


def test_ideal_sensor_reports_the_truth_on_a_30_hz_grid():
    tr = observe(SensorEffects.ideal())
    assert np.abs(residual(tr)).max() < TOL.exact
    assert (tr.states == TRACKED).all() and (tr.body_ids >= 0).all()
    np.testing.assert_allclose(np.diff(tr.times), 1 / 30, atol=TOL.exact)
    assert tr.positions.shape[1] == 1


def test_every_effect_is_a_documented_switch():
    fx = SensorEffects()
    assert set(fx.enabled()) == set(SWITCHES)
    assert SensorEffects.ideal().enabled() == ()
    assert SensorEffects.only("mirror").enabled() == ("mirror",)
    with pytest.raises(ValueError):
        SensorEffects.only("gravity")


def test_timing_phase_and_jitter():
    on = [observe(SensorEffects.only("timing"), seed=s) for s in (1, 2)]
    assert abs(on[0].times[0] - on[1].times[0]) > 1e-4
    jitter = np.diff(on[0].times) - 1 / 30
    assert 5e-4 < jitter.std() < 5e-3
    np.testing.assert_allclose(np.diff(on[0].capture_times), 1 / 30, atol=TOL.exact)


def test_dropped_frames():
    on, off = observe(SensorEffects.only("drops", drop_prob=0.2)), observe(SensorEffects.ideal())
    assert on.times.size < 0.9 * off.times.size
    assert np.diff(on.capture_times).max() > 1.5 / 30


def test_joint_definition_bias_is_fixed_in_the_segment_frame():
    res = residual(observe(SensorEffects.only("joint_bias")))
    # hips reported ~6 cm above the anatomical centres, constant while standing
    assert 0.05 < res[:, J.HipLeft, 2].mean() < 0.07
    assert res[:, J.HipLeft, 2].std() < 0.005
    assert np.abs(res[:, J.Neck]).max() < TOL.exact


def test_noise_grows_with_depth():
    near_cam = make_camera("near", np.array([1.2, 0.0, 1.85]))
    far_cam = make_camera("far", np.array([4.0, 0.0, 1.85]))
    fx = SensorEffects.only("noise")
    near = residual(observe(fx, camera=near_cam), camera=near_cam)[:, J.SpineMid]
    far = residual(observe(fx, camera=far_cam), camera=far_cam)[:, J.SpineMid]
    assert far.std() > 1.5 * near.std() > 0


def test_wobble_is_slow():
    res = residual(observe(SensorEffects.only("wobble")))[:, :, 0]
    lag = 5  # 1/6 s at 30 Hz, well inside τ = 1.5 s
    r = np.corrcoef(res[:-lag].ravel(), res[lag:].ravel())[0, 1]
    assert np.abs(res).max() > 0.002 and r > 0.8


def test_self_occlusion_infers_the_far_arm_with_larger_errors():
    side = make_camera("side", np.array([0.0, 2.5, 1.85]))  # on the subject's left
    on = observe(SensorEffects.only("occlusion"), camera=side)
    right_arm = [J.ElbowRight, J.WristRight, J.HandRight]
    assert (on.states[:, 0, right_arm] == INFERRED).mean() > 0.8
    assert (on.states[:, 0, [J.ElbowLeft, J.HandLeft]] == TRACKED).all()
    res = residual(on, camera=side)
    assert np.linalg.norm(res[:, right_arm], axis=-1).mean() > 0.03
    off = observe(SensorEffects.ideal(), camera=side)
    assert (off.states == TRACKED).all()


def test_mirror_only_for_sensors_behind_the_subject():
    fx = SensorEffects.only("mirror")
    truth = STILL.at(observe(fx).capture_times)
    for cam in LAYOUT.cameras:
        tr = observe(fx, camera=cam)
        world = cam.kinect_to_world(tr.positions[:, 0])
        behind = cam.position[0] < 0  # the subject faces +X: kinect_2 and kinect_3 see his back
        expected = truth[:, MIRROR] if behind else truth
        assert np.abs(world - expected).max() < 1e-6, cam.name
        assert tr.mirrored.all() == behind
    off = observe(SensorEffects.ideal(), camera=LAYOUT.cameras[1])
    assert not off.mirrored.any()


def test_gross_outliers_are_rare_big_and_still_tracked():
    on = observe(SensorEffects.only("outliers", outlier_prob=0.01))
    err = np.linalg.norm(residual(on), axis=-1)
    big = err > 0.15
    assert 0.002 < big.mean() < 0.03
    assert (on.states[:, 0][big] == TRACKED).all()
    assert np.abs(residual(observe(SensorEffects.ideal()))).max() < TOL.exact


def test_lower_legs_are_lost_near_the_bottom_edge():
    close = make_camera("close", np.array([0.9, 0.0, 1.85]))
    on = observe(SensorEffects.only("bottom_edge"), camera=close)
    feet = [J.AnkleLeft, J.AnkleRight, J.FootLeft, J.FootRight]
    assert (on.states[:, 0, feet] < TRACKED).all()
    assert (on.states[:, 0, [J.SpineMid, J.Head]] == TRACKED).all()
    res = residual(on, camera=close)
    assert (res[:, J.AnkleLeft, 2] > 0.05).all()  # pulled up to the edge of the view
    assert (observe(SensorEffects.ideal(), camera=close).states == TRACKED).all()


def test_field_of_view_and_depth_range():
    far = make_camera("far", np.array([5.5, 0.0, 1.85]))
    on = observe(SensorEffects.only("field_of_view"), camera=far)
    assert (on.body_ids < 0).all() and np.isnan(on.positions).all()
    high = make_camera("high", np.array([2.0, 0.0, 1.85]), target=(0.0, 0.0, 1.85), pitch=0.0)  # level: feet below the view
    part = observe(SensorEffects.only("field_of_view"), camera=high)
    assert (part.states[:, 0, J.FootLeft] == INFERRED).all() and (part.states[:, 0, J.Head] == TRACKED).all()
    assert (observe(SensorEffects.ideal(), camera=far).body_ids >= 0).all()


def test_whole_body_dropouts():
    on = observe(SensorEffects.only("dropouts", dropout_rate_hz=1.0, dropout_mean_s=0.3))
    lost = on.body_ids[:, 0] < 0
    assert 0.02 < lost.mean() < 0.8
    assert np.isnan(on.positions[lost]).all()
    # a body re-acquired after a dropout gets a new tracking id
    assert np.unique(on.body_ids[~lost, 0]).size > 1


def test_second_person_crossing():
    fx = SensorEffects.only("crossing", "field_of_view", crossing_at=0.5, crossing_speed=2.0)
    s = simulate_session("fixed_pose", duration=6.0, effects=fx, seed=3)
    assert s.passerby is not None
    seen = [(st.body_ids[:, 1] >= 0).mean() for st in s.sensor_tracks]
    assert max(seen) > 0.05 and all(v < 0.8 for v in seen)
    assert all(st.positions.shape[1] == 2 for st in s.sensor_tracks)
    # the passer-by has another tracking id than the patient
    st = s.sensor_tracks[0]
    both = (st.body_ids >= 0).all(axis=1)
    assert (st.body_ids[both, 0] != st.body_ids[both, 1]).all()
    off = simulate_session("fixed_pose", duration=6.0, effects=SensorEffects.only("field_of_view"), seed=3)
    assert off.passerby is None and all(st.positions.shape[1] == 1 for st in off.sensor_tracks)


def test_realistic_defaults_and_layout_from_any_calibration():
    custom = Calibration(cameras=(make_camera("a", np.array([2.0, 0.0, 1.5])), make_camera("b", np.array([0.0, 2.0, 1.5]))))
    s = simulate_session("marching", duration=5.0, layout=custom, seed=2)
    assert [t.name for t in s.tracks] == ["a", "b"]
    for t in s.tracks:
        assert 0.3 < (t.states == TRACKED).mean() < 1.0
        assert t.layout == "A" and t.space == "kinect"


def test_pose_dependent_bias_grows_with_knee_flexion():
    squat = make_motion("squat", duration=14.0, rate=60.0)
    cam = LAYOUT.cameras[0]
    on = observe(SensorEffects.only("pose_bias"), motion=squat)
    res = np.linalg.norm(residual(on, motion=squat), axis=-1)[:, J.KneeLeft]
    from tracking.analysis.angles import knee_flexion

    flex = knee_flexion(squat.at(on.capture_times), "Left")
    assert res[flex < 3].max() < 0.003 and res[flex > 60].min() > 0.02
    assert np.abs(residual(observe(SensorEffects.ideal(), motion=squat), motion=squat)).max() < TOL.exact
    assert cam.name == "kinect_1"


def test_legs_swap_only_where_the_knees_overlap_in_the_image():
    march = make_motion("marching", duration=20.0, rate=60.0)
    side = make_camera("side", np.array([0.0, 2.5, 1.85]))  # knees one behind the other in this view
    front = make_camera("front", np.array([2.5, 0.0, 1.85]))
    fx = SensorEffects.only("leg_swap", leg_swap_rate_hz=2.0)
    truth = march.at(observe(fx, motion=march, camera=side).capture_times)
    world = side.kinect_to_world(observe(fx, motion=march, camera=side).positions[:, 0])
    swapped = np.abs(world[:, J.KneeLeft] - truth[:, J.KneeRight]).max(axis=1) < 1e-9
    assert 0.05 < swapped.mean() < 0.9
    assert (np.abs(world[swapped][:, J.HandLeft] - truth[swapped][:, J.HandLeft]).max() < 1e-9)  # arms keep their labels
    world_f = front.kinect_to_world(observe(fx, motion=march, camera=front).positions[:, 0])
    assert np.abs(world_f - march.at(observe(fx, motion=march, camera=front).capture_times)).max() < 1e-9

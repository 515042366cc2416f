"""`calibrate skeleton --all` (#18): a first calibration of every sensor from a simulated walk, no calibration needed;
a still subject refused with the movement to ask for; a sensor that never sees the subject named; chaining through
another sensor when one shares nothing with the reference."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.skeletoncal import all_sensor_views
from calibration.files import Calibration
from calibration.rigid import pose_difference
from calibration.skeleton import MIN_SAMPLES
from tracking.fusion.skeletonall import convention_world, fit_all_sensors, invariant_points, run_all
from tracking.errors import CalibrationError
from tracking.sim.effects import SensorEffects
from tracking.sim.session import simulate_session
from tracking.skeleton import MIRROR

#: The sensor effects a skeleton-only calibration must see through: mirroring from behind, leg swaps, occlusion,
#: noise, the field of view, dropped frames and outliers (the view-dependent biases are the benchmark's business).
EFFECTS = SensorEffects.only("noise", "mirror", "leg_swap", "occlusion", "field_of_view", "timing", "drops", "outliers", "dropouts")


@pytest.fixture(scope="module")
def walk():
    session = simulate_session("walking", duration=40.0, seed=5, effects=EFFECTS, subject=5, bias_seed=5)
    views, calib = all_sensor_views(session.tracks, Calibration())
    return session, views, calib


def test_mirror_invariant_points_do_not_change_when_the_labels_swap():
    rng = np.random.default_rng(1)
    joints, states = rng.normal(size=(4, 25, 3)), np.ones((4, 25))
    assert np.allclose(invariant_points(joints, states), invariant_points(joints[:, MIRROR], states[:, MIRROR]))
    states[0, 3] = 0.5                       # an inferred joint is not confident
    assert np.isnan(invariant_points(joints, states)[0]).any()


def test_a_simulated_walk_places_every_sensor_against_the_truth(walk):
    session, views, calib = walk
    report = run_all(calib, views, "kinect_2")
    assert report.passed, [c.label for c in report.failures] + list(report.notes)
    conv = convention_world(session.calibration.camera("kinect_2").T_world_camera)
    truth = {c.name: conv @ session.calibration.camera(c.name).T_world_camera for c in report.calibration.cameras}
    assert set(truth) == {"kinect_1", "kinect_2", "kinect_3", "kinect_4"}
    # the floor's height comes from the ankle joint's height in stance, a constant for a real Kinect's ankle (higher
    # than these bias-free simulated ankles): the heights share that offset, everything else must be close
    dz = report.calibration.camera("kinect_2").T_world_camera[2, 3] - truth["kinect_2"][2, 3]
    assert abs(dz) < 0.04
    for cam in report.calibration.cameras:
        est = cam.T_world_camera.copy()
        est[2, 3] -= dz
        m, deg = pose_difference(est, truth[cam.name])
        assert m < 0.02 and deg < 0.5, (cam.name, m, deg)
    # every sensor's reported bound is finite and the table names the reference
    assert all(np.isfinite(v) for v in report.values["bound_m"].values())
    assert any("kinect_2 (reference)" in c.label for c in report.checks)


def test_a_sensor_sharing_nothing_with_the_reference_is_placed_through_another(walk):
    session, views, _ = walk
    ref, k = views.index("kinect_1"), views.index("kinect_3")
    points = views.points.copy()
    both = np.isfinite(points[ref]).all(axis=-1) & np.isfinite(points[k]).all(axis=-1)
    points[k][both] = np.nan                 # kinect_3 never sees a point at an instant kinect_1 sees it
    fit = fit_all_sensors(replace(views, points=points), "kinect_1")
    # (the lag's resampling may join a sample or two at the gaps' edges: still far too few to pair the two directly)
    assert fit.overlap[ref, k] < MIN_SAMPLES and fit.chained[k] in ("kinect_2", "kinect_4")
    m, deg = pose_difference(fit.T_world[k], convention_world(session.calibration.camera("kinect_1").T_world_camera)
                             @ session.calibration.camera("kinect_3").T_world_camera)
    assert m < 0.03 and deg < 1.0, (m, deg)


def test_a_still_subject_is_refused_with_the_movement_to_ask_for():
    session = simulate_session("fixed_pose", duration=25.0, seed=6, effects=EFFECTS, subject=6, bias_seed=6)
    views, calib = all_sensor_views(session.tracks, Calibration())
    report = run_all(calib, views, "kinect_1")
    assert not report.passed
    assert any("walk" in p for p in report.values["problems"]), report.values["problems"]


def test_a_sensor_that_never_sees_the_subject_is_named(walk):
    session, _, _ = walk
    tracks = [replace(t, positions=np.full_like(t.positions, np.nan), states=np.zeros_like(t.states),
                      body_ids=np.full_like(t.body_ids, -1)) if t.sensor == "kinect_4" else t for t in session.tracks]
    views, calib = all_sensor_views(tracks, Calibration())
    with pytest.raises(CalibrationError, match="kinect_4 never saw the subject"):
        run_all(calib, views, "kinect_1")
    with pytest.raises(CalibrationError, match="no sensor 'kinect_9'"):
        run_all(calib, views, "kinect_9")


@pytest.mark.slow
def test_calibrate_skeleton_all_from_a_recording(tmp_path, capsys):
    """`rehabvr simulate` → `rehabvr calibrate skeleton --all` with no calibration: the table names every sensor, and a
    written calibration holds every sensor near the truth in the documented world convention."""
    from app.cli import main
    from calibration.files import load_calibration

    take = tmp_path / "walk"
    assert main(["simulate", "--exercise", "walking", "--duration", "45", "--seed", "9", "--without", "crossing",
                 "--output", str(take)]) == 0
    out_path = tmp_path / "all.toml"
    rc = main(["calibrate", "skeleton", str(take / "session.xdf"), "--all", "--reference-sensor", "kinect_3",
               "--output", str(out_path)])
    out = " ".join(capsys.readouterr().out.split())
    assert "kinect_3 (reference)" in out and all(f"kinect_{i} position uncertainty" in out for i in (1, 2, 4))
    if rc == 0:
        written = load_calibration(out_path)
        truth = load_calibration(take / "calibration.toml")   # without --calibration-error: the true poses
        conv = convention_world(truth.camera("kinect_3").T_world_camera)
        for cam in written.cameras:
            m, deg = pose_difference(cam.T_world_camera, conv @ truth.camera(cam.name).T_world_camera)
            assert m < 0.06 and deg < 2.5, (cam.name, m, deg)
        assert written.metadata["skeleton_all"]["reference"] == "kinect_3"
    else:
        assert "REFUSED" in out and not out_path.exists()
    assert main(["calibrate", "skeleton", str(take / "session.xdf"), "--output", str(tmp_path / "x.toml")]) != 0
    captured = capsys.readouterr()
    assert "give --calibration" in " ".join((captured.out + captured.err).split())


def test_options_of_the_one_sensor_step_are_refused_with_all(tmp_path, capsys):
    from app.cli import main

    rc = main(["calibrate", "skeleton", str(tmp_path / "none.xdf"), "--all", "--sensor", "kinect_1", "--output", str(tmp_path / "o.toml")])
    captured = capsys.readouterr()
    assert rc != 0 and "--sensor and the baseline options go without --all" in " ".join((captured.out + captured.err).split())


def test_a_sensor_stamping_late_is_found_and_its_lag_removed():
    """kinect_3 stamps its frames 30 ms later than the others: the lag is measured from the heights' motion (which a
    turn about the vertical does not change) and removed, and kinect_3 is placed as well as without the lag."""
    session = simulate_session("walking", duration=40.0, seed=6, effects=EFFECTS, subject=6, bias_seed=6)
    late = [replace(t, times=t.times + 0.03) if t.sensor == "kinect_3" else t for t in session.tracks]
    views, _ = all_sensor_views(late, Calibration())
    fit = fit_all_sensors(views, "kinect_1")
    k = views.index("kinect_3")
    lags = fit.lags - fit.lags[[i for i in range(len(views.names)) if i != k]].mean()
    assert abs(lags[k] - 0.03) < 0.006, fit.lags
    truth = convention_world(session.calibration.camera("kinect_1").T_world_camera) @ session.calibration.camera("kinect_3").T_world_camera
    m, deg = pose_difference(fit.T_world[k], truth)
    blind = fit_all_sensors(views, "kinect_1", lag=False)
    m0, deg0 = pose_difference(blind.T_world[k], truth)
    assert m < 0.03 and deg < 1.0 and deg < deg0, (m, deg, m0, deg0)

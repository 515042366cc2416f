from dataclasses import replace

import numpy as np
import pytest

from calibration import synth
from calibration.extrinsics import coarse_extrinsics, locate_sphere, sphere_residuals, world_from_positions
from calibration.frames import invert_pose, transform_points
from calibration.rigid import pose_difference
from calibration.uncertainty import LENS_RESPONSE, RAY_COVARIANCE, pose_covariance
from tracking.errors import CalibrationError

HEIGHT = 1.0


@pytest.fixture(scope="module")
def lab():
    rng = np.random.default_rng(7)
    return synth.lab_cameras(rng, 3), synth.sphere_positions(HEIGHT, 4)


def _centres(cams, positions, rng, noise=0.0):
    return {c.name: c.world_to_camera(positions) + rng.normal(scale=noise, size=positions.shape) for c in cams}


def test_world_frame_has_floor_origin_x_to_position_2_and_z_up(rng):
    truth = synth.sphere_positions(HEIGHT, 3)
    t_frame_world = synth.look_at(np.array([2.0, 1.0, 1.5]), np.zeros(3))  # any frame
    seen = transform_points(invert_pose(t_frame_world), truth)
    t_world_frame = world_from_positions(seen, HEIGHT)
    assert np.allclose(transform_points(t_world_frame, seen), truth, atol=1e-9)


@pytest.mark.parametrize("bad, message", [
    (np.array([[0, 0, 1.0], [1, 0, 1], [2, 0.01, 1]]), "collinear"),
    (np.array([[0, 0, 1.0], [0.05, 0, 1], [0, 1, 1]]), "apart"),
    (np.array([[0, 0, 1.0], [1, 0, 1]]), "at least 3"),
])
def test_bad_frame_positions_are_clear_errors(bad, message):
    with pytest.raises(CalibrationError, match=message):
        world_from_positions(bad, HEIGHT)


def test_coarse_extrinsics_recover_every_camera(lab, rng):
    cams, positions = lab
    res = coarse_extrinsics(_centres(cams, positions, rng, noise=0.001), HEIGHT)
    for cam in cams:
        dm, ddeg = pose_difference(res.poses[cam.name], cam.T_world_camera)
        assert dm < 0.01 and ddeg < 0.5
        assert res.residuals[cam.name].max() < 0.004 and np.isfinite(res.loo[cam.name]).all()
    assert np.abs(res.world_positions - positions).max() < 0.004
    updated = res.camera(cams[0])
    assert np.allclose(updated.T_world_camera, res.poses[cams[0].name])


def test_leave_one_out_flags_a_bad_position(lab, rng):
    cams, positions = lab
    positions = np.vstack([positions, [[0.5, 0.5, HEIGHT]]])
    centres = _centres(cams, positions, rng)
    centres[cams[1].name][4] += [0.03, 0.0, 0.0]  # one camera mislocated the ball once
    res = coarse_extrinsics(centres, HEIGHT)
    assert np.argmax(res.loo[cams[1].name]) == 4 and res.loo[cams[1].name][4] > 0.015


def test_collinear_and_reflected_sphere_sets_are_rejected(lab, rng):
    cams, positions = lab
    line = np.column_stack([np.linspace(0, 1, 4), np.zeros(4), np.full(4, HEIGHT)])
    with pytest.raises(CalibrationError, match=f"camera '{cams[0].name}'.*collinear"):
        coarse_extrinsics(_centres(cams, line, rng), HEIGHT)
    centres = _centres(cams, positions, rng)
    centres[cams[2].name] = centres[cams[2].name] * [-1, 1, 1]  # a mirrored camera (e.g. flipped image axis)
    with pytest.raises(CalibrationError, match=f"camera '{cams[2].name}'.*reflection"):
        coarse_extrinsics(centres, HEIGHT)


def test_sphere_located_in_a_rendered_depth_image_and_check_residuals(lab):
    cams, positions = lab
    rng = np.random.default_rng(3)
    cam = cams[0]
    room = synth.room()
    background = synth.render_depth(cam, room, rng)
    image = synth.render_depth(cam, room + synth.sphere_on_stand(positions[1], 0.1), rng)
    fit = locate_sphere(cam, image, np.random.default_rng(0), 0.1, 0.008, background=background, what="kinect_1 position 2")
    assert np.linalg.norm(fit.centre - cam.world_to_camera(positions[1])) < 0.003
    assert abs(fit.free_radius - 0.1) < 0.01
    with pytest.raises(CalibrationError, match="kinect_1 position 2"):
        locate_sphere(cam, background, np.random.default_rng(0), 0.1, 0.008, background=background, what="kinect_1 position 2")
    mean, spread = sphere_residuals(cams, _centres(cams, positions, rng))
    assert np.allclose(mean, positions, atol=1e-9) and max(v.max() for v in spread.values()) < 1e-9


def test_bounds_cover_centre_errors_the_sphere_fits_do_not_see(rng):
    # Sphere fits report a fraction of a millimetre, sharp along the ray and loose across it; the centres are really off
    # by 2 mm in every direction (multipath, wiggle, the lens).  The bounds must cover the pose errors without being
    # several times too wide: scaling the fits' covariances up to the residuals stretches their loose axes by what
    # their sharp axes need (errors then a tenth of the bounds).
    cams = synth.lab_cameras(np.random.default_rng(3), 4)
    positions = np.vstack([synth.sphere_positions(HEIGHT, 4), [[-0.6, 0.5, 0.7], [0.4, -0.7, 1.3]]])
    ratios = []
    for trial in range(6):
        centres, covs = {}, {}
        for cam in cams:
            c = cam.world_to_camera(positions)
            centres[cam.name] = c + rng.normal(scale=0.002, size=c.shape)
            covs[cam.name] = []
            for p in c:
                ray = p / np.linalg.norm(p)
                covs[cam.name].append(0.0003**2 * (np.eye(3) - np.outer(ray, ray)) + 0.00003**2 * np.outer(ray, ray))
            covs[cam.name] = np.array(covs[cam.name])
        res = coarse_extrinsics(centres, HEIGHT, covs, rng=np.random.default_rng(trial))
        assert 0.001 < res.extra_sigma < 0.003
        for cam in cams:
            err_m, err_deg = pose_difference(res.poses[cam.name], cam.T_world_camera)
            bound_m, bound_deg = res.bounds[cam.name]
            ratios += [err_m / bound_m, err_deg / bound_deg]
    ratios = np.array(ratios)
    assert np.mean(ratios <= 1.0) >= 0.9
    assert np.median(ratios) > 0.3


def test_the_pose_covariance_splits_into_the_lens_response_and_the_rest(lab, rng):
    cams, positions = lab
    centres = _centres(cams, positions, rng, noise=0.0005)
    # a focal length known to 0.5 %: the balls' sideways positions are that uncertain, and the poses with them
    loose = [replace(c, extra={**c.extra, "intrinsics_std": [1.8, 1.8, 0.5, 0.5], "depth_offset_std": 0.0005}) for c in cams]
    res = coarse_extrinsics(centres, HEIGHT, cameras=loose, rng=np.random.default_rng(1))
    for cam in cams:
        full, rest = np.trace(res.covariances[cam.name][:3, :3]), np.trace(res.ray_covariances[cam.name][:3, :3])
        assert rest < 0.5 * full
        response = res.lens_responses[cam.name]
        assert response.shape == (6, 4) and np.abs(response[:3, :2]).max() > 0  # a focal error turns the camera
        placed = res.camera(cam)
        assert np.allclose(pose_covariance(placed, RAY_COVARIANCE), res.ray_covariances[cam.name])
        assert np.allclose(pose_covariance(placed, LENS_RESPONSE), response)
        assert np.allclose(pose_covariance(placed), res.covariances[cam.name])

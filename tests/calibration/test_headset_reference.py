import numpy as np
import pytest

from calibration.frames import make_pose, rodrigues_to_matrix, transform_points
from calibration.headset import calibrate_yaw, check_head_to_eye, quaternions_to_matrices
from calibration.reference import align_reference, sphere_from_markers
from calibration.rigid import pose_difference
from calibration.synth_captures import headset_samples
from tracking.errors import CalibrationError
from tracking.headset.orientation import earth_to_world, heading


@pytest.mark.parametrize("theta0", [0.0, 0.7, -2.9])
def test_yaw_offset_aligns_the_headset_with_world_x(rng, theta0):
    r = quaternions_to_matrices(headset_samples(rng, theta0, 40))
    res = calibrate_yaw(r)
    assert abs(np.angle(np.exp(1j * (res.yaw_offset - theta0)))) < np.radians(0.1)
    assert res.spread_deg < 0.5 and 0.5 < res.tilt_deg < 10
    # After removing θ0 the headset faces +X (heading 0) whatever its tilt.
    assert abs(heading(earth_to_world(r[0], res.yaw_offset))) < np.radians(1.0)


def test_headset_errors():
    with pytest.raises(CalibrationError, match="no orientation samples"):
        calibrate_yaw(np.zeros((0, 3, 3)))
    with pytest.raises(CalibrationError, match="unit quaternions"):
        quaternions_to_matrices(np.array([[2.0, 0, 0, 0]]))
    assert check_head_to_eye([0, 0.07, -0.09]) == (0.0, 0.07, -0.09)
    with pytest.raises(CalibrationError, match="longer than a head"):
        check_head_to_eye([0, 70, -90])


def test_reference_alignment_from_ball_markers(rng):
    truth = make_pose(rodrigues_to_matrix([0.02, -0.01, 1.1]), [1.2, -0.5, 0.0])
    world = rng.uniform([-0.5, -0.5, 0.6], [1.5, 1.5, 1.6], size=(5, 3))
    ref_centres = []
    for c in transform_points(np.linalg.inv(truth), world):
        d = rng.normal(size=(5, 3)) + [0, 0, 1.5]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        ref_centres.append(sphere_from_markers(c + 0.127 * d + rng.normal(scale=3e-4, size=(5, 3))))
    fit, loo = align_reference(world + rng.normal(scale=1e-3, size=world.shape), np.array(ref_centres))
    dm, ddeg = pose_difference(fit.pose, truth)
    assert dm < 0.01 and ddeg < 0.5 and np.isfinite(loo).all()
    with pytest.raises(CalibrationError, match="position 2: 3 markers"):
        sphere_from_markers(np.zeros((3, 3)), what="reference: position 2")
    c = sphere_from_markers(np.array([[0.1, 0, 0], [0, 0.1, 0], [-0.1, 0, 0]]) + [0, 0, 0.0], radius=0.1)
    assert np.linalg.norm(c) < 1e-6

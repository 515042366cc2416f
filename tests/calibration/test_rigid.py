import numpy as np
import pytest

from calibration.frames import make_pose, rodrigues_to_matrix, transform_points
from calibration.rigid import fit_rigid, leave_one_out, pose_difference
from tests.tolerances import TOL
from tracking.errors import CalibrationError


def _pose(rng):
    return make_pose(rodrigues_to_matrix(rng.normal(size=3)), rng.normal(size=3))


@pytest.mark.parametrize("n", [3, 4, 10])
@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_fit_recovers_the_pose(rng, n, noise):
    truth = _pose(rng)
    a = rng.uniform(-1, 1, size=(n, 3))
    b = transform_points(truth, a) + rng.normal(scale=noise, size=(n, 3))
    fit = fit_rigid(a, b)
    dt, dr = pose_difference(fit.pose, truth)
    assert dt < 3 * noise + TOL.exact * 10 and dr < 0.5 * (noise > 0) + 1e-6
    assert fit.rms <= 2 * noise + 1e-9 and fit.residuals.shape == (n,)


def test_reflection_is_rejected_and_can_be_allowed(rng):
    a = rng.uniform(-1, 1, size=(6, 3))
    b = a * [1, 1, -1]  # a mirror image
    with pytest.raises(CalibrationError, match="reflection"):
        fit_rigid(a, b, what="camera kinect_2 extrinsics")
    assert np.linalg.det(fit_rigid(a, b, allow_reflection=True).pose[:3, :3]) < 0


def test_collinear_and_too_few_points_are_rejected():
    line = np.outer(np.arange(4.0), [1, 2, 3])
    with pytest.raises(CalibrationError, match="collinear"):
        fit_rigid(line, line + 1)
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_rigid(line[:2], line[:2])


def test_umeyama_scale_and_leave_one_out(rng):
    truth = _pose(rng)
    a = rng.uniform(-1, 1, size=(8, 3))
    b = transform_points(truth, 1.5 * a)
    assert fit_rigid(a, b, with_scale=True).scale == pytest.approx(1.5)
    b = transform_points(truth, a)
    b[3] += [0.05, 0, 0]  # one bad correspondence stands out in leave-one-out
    loo = leave_one_out(a, b)
    assert np.argmax(loo) == 3 and loo[3] > 0.04

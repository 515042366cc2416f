import numpy as np
import pytest

from calibration.sphere import crop_box, ransac_sphere, sphere_from_four
from tracking.errors import CalibrationError


def cap(rng, centre, radius, fraction, n, noise, view=(0.0, 0.0, -1.0)):
    """Points on a spherical cap covering ``fraction`` of the sphere, facing ``view``."""
    view = np.asarray(view) / np.linalg.norm(view)
    cos_max = 1.0 - 2.0 * fraction
    d = rng.normal(size=(n * 6, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d @ view > cos_max][:n]
    return centre + d * radius + rng.normal(scale=noise, size=d.shape)


def test_four_point_solver_is_exact(rng):
    c, r = np.array([0.3, -0.2, 2.0]), 0.1
    d = rng.normal(size=(10, 4, 3))
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    centres, radii = sphere_from_four(c + r * d)
    assert np.allclose(centres, c, atol=1e-9) and np.allclose(radii, r, atol=1e-9)
    flat = np.zeros((1, 4, 3))
    flat[0, :, :2] = rng.normal(size=(4, 2))
    assert np.isnan(sphere_from_four(flat)[1]).all()


@pytest.mark.parametrize("known", [True, False])
def test_ransac_finds_a_cap_among_outliers(rng, known):
    c, r = np.array([0.2, 0.1, 2.2]), 0.1
    pts = cap(rng, c, r, 0.3, 800, 0.0015)
    outliers = rng.uniform(c - 0.3, c + 0.3, size=(400, 3))
    fit = ransac_sphere(np.vstack([pts, outliers]), np.random.default_rng(0), band=0.006, radius=r if known else None)
    assert np.linalg.norm(fit.centre - c) < (0.003 if known else 0.01)
    assert abs(fit.free_radius - r) < 0.01 and fit.inliers >= 700
    assert fit.iterations < 2000  # the adaptive count stopped early


def test_ransac_is_reproducible_with_a_seed(rng):
    pts = cap(rng, np.array([0, 0, 2.0]), 0.1, 0.3, 300, 0.002)
    a = ransac_sphere(pts, np.random.default_rng(7), band=0.006, radius=0.1)
    b = ransac_sphere(pts, np.random.default_rng(7), band=0.006, radius=0.1)
    assert np.array_equal(a.centre, b.centre)


def test_no_sphere_is_a_clear_error(rng):
    plane = np.column_stack([rng.uniform(-1, 1, size=(500, 2)), np.full(500, 2.0)])
    with pytest.raises(CalibrationError, match="kinect_3.*no sphere"):
        ransac_sphere(plane, np.random.default_rng(0), band=0.004, radius=0.1, min_inliers=100, what="kinect_3 position 2")
    with pytest.raises(CalibrationError, match="only 3 points"):
        ransac_sphere(plane[:3], np.random.default_rng(0), band=0.004)


def test_crop_box_drops_nan_and_outside():
    pts = np.array([[0, 0, 1.0], [5, 0, 1], [np.nan, 0, 1]])
    assert crop_box(pts, [-1, -1, 0], [1, 1, 2]).shape == (1, 3)

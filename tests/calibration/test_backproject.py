import cv2
import numpy as np
import pytest

from calibration.backproject import backproject, depth_to_cloud, depth_to_points_image, undistort_normalized
from tests.calibration.helpers import kinect
from tests.tolerances import TOL
from tracking.errors import CalibrationError


def _project(cam, pts):
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.matrix, cam.distortions)
    return uv.reshape(-1, 2)


def test_backproject_inverts_projection_up_to_the_image_corners(rng):
    cam = kinect()
    # Points whose projections reach the very corners of the 512x424 image.
    xy = np.array([[-0.72, -0.6], [0.72, 0.6], [-0.72, 0.6], [0.72, -0.6], [0.0, 0.0]])
    xy = np.vstack([xy, rng.uniform([-0.7, -0.58], [0.7, 0.58], size=(200, 2))])
    z = rng.uniform(0.8, 4.0, size=len(xy))
    pts = np.column_stack([xy * z[:, None], z])
    uv = _project(cam, pts)
    assert uv[:4, 0].min() < 15 and uv[:4, 0].max() > 495  # really at the border
    back = backproject(cam, uv, z)
    assert np.abs(back - pts).max() < 1e-5  # 10 µm even at the corners
    assert np.abs(undistort_normalized(cam, uv) - xy).max() < 1e-7


def test_default_undistort_is_not_enough_at_the_border():
    cam = kinect()
    pts = np.array([[-0.72 * 2, -0.6 * 2, 2.0]])
    uv = _project(cam, pts)
    rough = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.matrix, cam.distortions).reshape(-1, 2)
    assert np.abs(rough - [-0.72, -0.6]).max() > 1e-4  # why we iterate further
    assert np.abs(undistort_normalized(cam, uv) - [-0.72, -0.6]).max() < 1e-7


def test_depth_offset_moves_points_along_the_ray():
    cam0, cam = kinect(), kinect(depth_offset=0.025)
    uv = np.array([[100.0, 80.0], [256.0, 212.0]])
    z = np.array([2.0, 1.5])
    p0, p = backproject(cam0, uv, z), backproject(cam, uv, z)
    # Same ray, range shorter by the offset.
    assert np.allclose(np.cross(p0, p), 0, atol=1e-9)
    assert np.allclose(np.linalg.norm(p0, axis=1) - np.linalg.norm(p, axis=1), 0.025, atol=TOL.exact)


def test_depth_image_to_cloud_matches_per_pixel_backprojection(rng):
    cam = kinect(depth_offset=0.01)
    depth = rng.integers(500, 4500, size=(424, 512)).astype(np.uint16)
    depth[::7, ::5] = 0  # holes
    cloud = depth_to_cloud(cam, depth)
    v, u = np.nonzero(depth)
    ref = backproject(cam, np.column_stack([u, v]).astype(float), depth[v, u] / 1000.0)
    assert cloud.shape == ref.shape
    assert np.abs(cloud - ref).max() < 1e-9
    organised = depth_to_points_image(cam, depth)
    assert np.isnan(organised[0, 0]).all() and np.allclose(organised[v[0], u[0]], ref[0])
    mask = np.zeros_like(depth, dtype=bool)
    mask[100:110, 200:220] = True
    assert len(depth_to_cloud(cam, depth, mask)) == np.count_nonzero(depth[100:110, 200:220])


def test_bad_shapes_are_clear_errors():
    cam = kinect()
    with pytest.raises(CalibrationError, match="kinect_1.*424"):
        depth_to_cloud(cam, np.zeros((100, 100), dtype=np.uint16))
    with pytest.raises(CalibrationError, match="2 pixels but 3 depths"):
        backproject(cam, np.zeros((2, 2)), np.ones(3))
    assert np.isnan(backproject(cam, np.array([[10.0, 10.0]]), np.array([0.0]))).all()

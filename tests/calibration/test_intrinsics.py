import numpy as np
import pytest

from calibration import synth
from calibration.intrinsics import PlateGeometry, calibrate_intrinsics, centre_bias, detect_plate, offset_from_views, order_grid
from tracking.errors import CalibrationError

PLATE = PlateGeometry(7, 5, 0.1, 0.025, 0.006)
CELLS = [(a, b) for b in (0.3, 0.5, 0.7) for a in (0.25, 0.5, 0.75)]


@pytest.fixture(scope="module")
def views():
    rng = np.random.default_rng(101)
    cam = synth.kinect_camera("kinect_1", rng, depth_offset=0.025)
    images, poses = [], []
    for i in range(12):
        pose = synth.plate_pose_in_view(cam, rng, PLATE.cols, PLATE.rows, PLATE.spacing, cell=CELLS[i % 9])
        poses.append(pose)
        images.append(synth.render_depth(cam, synth.plate_scene(cam, pose, 7, 5, 0.1, 0.025, 0.006), rng))
    return cam, images, poses


def test_calibration_recovers_intrinsics_and_depth_offset(views):
    truth, images, _ = views
    start = synth.kinect_camera("kinect_1", np.random.default_rng(5))  # a different camera's intrinsics as the start
    res = calibrate_intrinsics(start, images, PLATE, min_views=8)
    k, kt = res.camera.matrix, truth.matrix
    assert abs(k[0, 0] / kt[0, 0] - 1) < 0.008 and abs(k[1, 1] / kt[1, 1] - 1) < 0.008
    assert np.hypot(*(k[:2, 2] - kt[:2, 2])) < 3.0
    assert res.rms_px < 0.3 and res.per_view_px.shape == (len(res.used),)
    assert abs(res.camera.depth_offset - truth.depth_offset) < 0.004
    assert res.std_intrinsics.shape == (9,) and (res.std_intrinsics[:4] > 0).all()


def test_detection_orders_holes_like_the_plate(views):
    cam, images, poses = views
    det = detect_plate(images[0], PLATE)
    assert det is not None
    obj = PLATE.object_points().astype(float)
    pose = poses[0]
    uv = cam.project(cam.camera_to_world(obj @ pose[:3, :3].T + pose[:3, 3]))
    # Either the true labelling or the 180° one (a symmetric grid); never a mirror.
    err = min(np.abs(det.centres - uv).max(), np.abs(det.centres[::-1] - uv).max())
    assert err < 1.0


def test_order_grid_rejects_wrong_counts_and_shuffles_back(rng):
    gx, gy = np.meshgrid(np.arange(7), np.arange(5))
    pts = np.column_stack([gx.ravel(), gy.ravel()]) * 20.0 + [100, 80]
    shuffled = pts[rng.permutation(len(pts))]
    ordered = order_grid(shuffled, 7, 5)
    assert ordered is not None and (np.allclose(ordered, pts) or np.allclose(ordered, pts[::-1]))
    assert order_grid(shuffled[:-1], 7, 5) is None


def test_too_few_views_and_missing_plate_name_the_camera(views):
    cam, images, _ = views
    blank = np.full((424, 512), 3000, dtype=np.uint16)
    with pytest.raises(CalibrationError, match=r"camera 'kinect_1'.*only 2 of 4 views"):
        calibrate_intrinsics(cam, images[:2] + [blank, np.zeros((10, 10), np.uint16)], PLATE, min_views=3)


def test_offset_is_separated_from_a_scale_error(rng):
    ranges = rng.uniform(0.8, 1.8, size=20)
    offsets = 0.025 + 0.003 * ranges + rng.normal(scale=2e-4, size=20)
    b, c = offset_from_views(offsets, ranges)
    assert abs(b - 0.025) < 0.001 and abs(c - 0.003) < 0.001
    assert offset_from_views(offsets[:3], ranges[:3])[1] == 0.0


def test_perspective_bias_is_small_but_nonzero(views):
    cam, _, poses = views
    import cv2

    r = cv2.Rodrigues(poses[0][:3, :3])[0]
    bias = centre_bias(cam.matrix, cam.distortions, r, poses[0][:3, 3], PLATE)
    assert bias.shape == (35, 2) and 1e-4 < np.abs(bias).max() < 0.5

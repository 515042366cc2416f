from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative

from calibration import platefit, synth
from calibration.intrinsics import calibrate_intrinsics, corner_ray_error_px, offset_from_views
from calibration.plate import PlateGeometry, centre_bias, detect_plate, label_holes, plate_surface
from tracking.errors import CalibrationError

PLATE = PlateGeometry(7, 5, 0.1, 0.025, 0.006)
CELLS = [(a, b) for b in (0.3, 0.5, 0.7) for a in (0.25, 0.5, 0.75)]
CORNERS = [(0.1, 0.1), (0.9, 0.1), (0.9, 0.9), (0.1, 0.9)]


@pytest.fixture(scope="module")
def views():
    """14 views of one camera: 10 whole plates, 4 partly out of the image toward the corners, two with a hand on a corner."""
    rng = np.random.default_rng(101)
    cam = synth.kinect_camera("kinect_1", rng, depth_offset=0.025)
    images, poses = [], []
    for i in range(14):
        if i >= 10:
            pose = synth.plate_pose_in_view(cam, rng, 7, 5, 0.1, cell=CORNERS[i - 10], min_inside=0.45)
        else:
            pose = synth.plate_pose_in_view(cam, rng, 7, 5, 0.1, cell=CELLS[i % 9])
        scene = synth.plate_scene(cam, pose, 7, 5, 0.1, 0.025, 0.006)
        if i in (3, 7):
            scene.append(synth.hand(cam, pose, 7, 5, 0.1, corner=i % 4))
        poses.append(pose)
        images.append(synth.render_depth(cam, scene, rng))
    return cam, images, poses


def test_calibration_recovers_intrinsics_and_depth_offset_from_whole_and_partial_plates(views):
    truth, images, _ = views
    start = synth.kinect_camera("kinect_1", np.random.default_rng(5))  # a different camera's intrinsics as the start
    res = calibrate_intrinsics(start, images, PLATE, min_views=8)
    k, kt = res.camera.matrix, truth.matrix
    focal = max(abs(k[0, 0] / kt[0, 0] - 1), abs(k[1, 1] / kt[1, 1] - 1)) * 100
    assert focal < 0.3 and np.hypot(*(k[:2, 2] - kt[:2, 2])) < 1.5
    assert abs(res.camera.depth_offset - truth.depth_offset) < 0.002
    assert res.rms_px < 0.3 and res.per_view_px.shape == (len(res.used),)
    # the partial views are used with the holes they show, not thrown away
    assert len(res.used) >= 12 and (res.holes < 35).sum() >= 3 and res.corners_covered == 4
    assert corner_ray_error_px(res.camera, truth) < 1.5
    # the bounds are finite and of the size of the errors
    assert 0 < res.focal_bound_pct < 1.0 and 0 < res.principal_bound_px < 3.0 and 0 < res.offset_bound_m < 0.005
    assert 0 < res.corner_bound_px < 3.0 and res.std_intrinsics.shape == (9,)


def test_a_few_holes_off_their_view_go_the_view_stays(views, monkeypatch):
    """Two holes of one whole-plate view moved 3 px (a hole cut by a dropout, merged with the stand): those holes are
    dropped, the view is used with the others, and the lens is as good as without them."""
    import calibration.intrinsics as intr

    truth, images, _ = views
    real = intr.detect_plate

    def two_off(img, plate, min_holes):
        det = real(img, plate, min_holes)
        if img is images[0]:
            c = det.centres.copy()
            c[[5, 17]] += [3.0, -2.0]
            det = replace(det, centres=c)
        return det

    monkeypatch.setattr(intr, "detect_plate", two_off)
    res = calibrate_intrinsics(truth, images, PLATE, min_views=8)
    # (a hole that is off by itself in these synthetic views may go too)
    assert 0 in res.used and res.holes_dropped.get(0, 0) >= 2 and 30 <= res.holes[res.used.index(0)] <= 33
    assert sum(res.holes_dropped.values()) <= 5
    k, kt = res.camera.matrix, truth.matrix
    assert max(abs(k[0, 0] / kt[0, 0] - 1), abs(k[1, 1] / kt[1, 1] - 1)) * 100 < 0.3 and res.rms_px < 0.3


def test_the_plate_is_found_beyond_a_board_standing_nearer_the_camera(views, monkeypatch):
    """A board 0.7 m from the camera beside a plate 1.6 m away puts most of the plate beyond the first depth band:
    the next band holds it (with the first band alone, the view loses most of its holes or the plate)."""
    import calibration.plate as plate_mod
    from calibration.frames import make_pose
    from calibration.raycast import Box

    cam, _, poses = views
    j = min(range(10), key=lambda i: abs(poses[i][2, 3] - 1.6))
    t_wc = cam.T_world_camera
    # a 0.4 x 0.8 m board 0.7 m ahead, on the image's other side from the plate
    side = -0.3 if poses[j][0, 3] >= 0 else 0.3
    board = Box(make_pose(t_wc[:3, :3], (t_wc @ np.array([side, 0.0, 0.7, 1.0]))[:3]), np.array([0.2, 0.4, 0.01]))
    image = synth.render_depth(cam, synth.plate_scene(cam, poses[j], 7, 5, 0.1, 0.025, 0.006) + [board], np.random.default_rng(4))
    det = detect_plate(image, PLATE)
    assert det is not None and len(det.centres) >= 30
    monkeypatch.setattr(plate_mod, "PLATE_LAYERS", 1)
    one = detect_plate(image, PLATE)
    assert one is None or len(one.centres) < len(det.centres)


def test_whole_plate_labels_are_the_plate_s_or_its_half_turn_never_a_mirror(views):
    cam, images, poses = views
    det = detect_plate(images[0], PLATE)
    assert det is not None and len(det.centres) == 35
    true_uv = cam.project(cam.camera_to_world(PLATE.grid_points(det.indices).astype(float) @ poses[0][:3, :3].T + poses[0][:3, 3]))
    half = PLATE.grid_points(np.array([6, 4]) - det.indices).astype(float)
    turned_uv = cam.project(cam.camera_to_world(half @ poses[0][:3, :3].T + poses[0][:3, 3]))
    assert min(np.abs(det.centres - true_uv).max(), np.abs(det.centres - turned_uv).max()) < 1.0


def test_partial_plate_holes_get_metric_lattice_indices(views):
    cam, images, poses = views
    for img in images[10:]:
        det = detect_plate(img, PLATE)
        assert det is not None and 12 <= len(det.centres) < 35
        # the labels are the plate's own lattice: once the lens distortion is taken out, one homography plate → image
        # explains every hole to a pixel
        flat = cv2.undistortPoints(det.centres.reshape(-1, 1, 2), cam.matrix, cam.distortions, P=cam.matrix).reshape(-1, 2)
        grid = PLATE.grid_points(det.indices)[:, :2].astype(np.float64)
        h, _ = cv2.findHomography(grid, flat, 0)
        assert np.abs(cv2.perspectiveTransform(grid.reshape(-1, 1, 2), h).reshape(-1, 2) - flat).max() < 1.0
        assert PLATE.fits(tuple(det.indices.max(axis=0) + 1))


def test_labelling_ignores_strays_and_a_shear_that_makes_a_diagonal_shortest(rng):
    gx, gy = np.meshgrid(np.arange(7), np.arange(5))
    grid = np.column_stack([gx.ravel(), gy.ravel()]).astype(float)
    # a strongly sheared view: the (1, −1) diagonal is shorter than the j axis
    shear = np.array([[20.0, 0.0], [17.0, 12.0]])
    pts = grid @ shear.T + [100, 80]
    strays = rng.uniform([60, 40], [300, 200], size=(4, 2))
    shuffled = np.vstack([pts, strays])[rng.permutation(39)]
    idx, which = label_holes(shuffled, PLATE, min_holes=12)
    assert len(idx) == 35 and set(which.tolist()) <= set(np.nonzero(np.isin(shuffled, pts).all(axis=1))[0].tolist())
    assert tuple(idx.max(axis=0) + 1) in ((7, 5), (5, 7))
    assert label_holes(shuffled[:8], PLATE, min_holes=12) is None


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
    r = cv2.Rodrigues(poses[0][:3, :3])[0]
    bias = centre_bias(cam.matrix, cam.distortions, r, poses[0][:3, 3], PLATE)
    assert bias.shape == (35, 2) and 1e-4 < np.abs(bias).max() < 0.5
    some = centre_bias(cam.matrix, cam.distortions, r, poses[0][:3, 3], PLATE, PLATE.object_points()[:5])
    assert np.allclose(some, bias[:5])


def test_corner_ray_error_between_lens_models(views):
    cam = views[0]
    assert corner_ray_error_px(cam, cam) == pytest.approx(0.0, abs=1e-6)
    other = replace(cam, distortions=cam.distortions + [0.01, 0, 0, 0, 0])
    assert corner_ray_error_px(cam, other) > 1.0


def test_joint_plate_fit_jacobian_matches_finite_differences(rng):
    k = np.array([[365.0, 0, 256], [0, 364, 210], [0, 0, 1]])
    d = np.array([0.09, -0.27, 0.001, -0.0005, 0.09])
    obj = [np.column_stack([rng.uniform(0, 0.6, 20), rng.uniform(0, 0.4, 20), np.zeros(20)]).astype(np.float32) for _ in range(2)]
    poses = [np.array([0.2, -0.3, 0.1, -0.3, -0.2, 1.3]), np.array([-0.4, 0.1, -0.2, -0.1, -0.1, 1.0])]
    img, pix, zs = [], [], []
    for o, p in zip(obj, poses):
        uv, _ = cv2.projectPoints(o.astype(float), p[:3], p[3:], k, d)
        img.append(uv.reshape(-1, 2) + rng.normal(scale=0.1, size=(20, 2)))
        pix.append(np.column_stack([rng.uniform(100, 400, 30), rng.uniform(80, 330, 30)]))
        zs.append(rng.uniform(1.0, 1.5, 30))
    x = np.concatenate([[365, 364, 256, 210], d, [0.02], *poses])
    args = (obj, img, pix, zs, 0.006, 0.15, 0.002)
    analytic = platefit._jacobian(x, *args)
    numeric = approx_derivative(lambda xx: platefit._residuals(xx, *args), x, method="3-point")
    assert np.abs(analytic - numeric).max() < 1e-4 * np.abs(numeric).max()


def test_the_plate_is_found_beside_a_larger_board_at_its_depth(views):
    """A door-sized board beside the plate, as near as the plate: the largest surface is not the plate, its holes tell."""
    from calibration.frames import make_pose
    from calibration.raycast import Box

    cam, _, poses = views
    pose = poses[0]
    t_wc = cam.T_world_camera
    centre = t_wc @ pose @ np.array([0.3, 0.2, 0.0, 1.0])
    side = t_wc[:3, :3] @ np.array([1.0, 0.0, 0.0])  # toward the image's right
    board = Box(make_pose(t_wc[:3, :3] @ pose[:3, :3], centre[:3] + 0.95 * side), np.array([0.5, 0.7, 0.01]))
    scene = synth.plate_scene(cam, pose, 7, 5, 0.1, 0.025, 0.006) + [board]
    image = synth.render_depth(cam, scene, np.random.default_rng(3))
    from calibration.backproject import depth_to_metres
    from calibration.plate import segment_plate

    largest = segment_plate(depth_to_metres(image))
    det = detect_plate(image, PLATE, 12)
    assert det is not None and len(det.centres) >= 30
    assert largest.sum() > det.plate_mask.sum() and not (largest & det.plate_mask).any()  # the board is the larger surface


def test_plate_surface_keeps_the_plate_and_drops_a_stand_touching_it(views):
    """The depth band's surface holds what touches the plate at its depth (a stand); the lattice outline does not."""
    _, images, _ = views
    det = detect_plate(images[0], PLATE)
    img = images[0].copy()
    vs, us = np.nonzero(det.plate_mask)
    # a 12 px wide pole from the plate's lowest row down to the image bottom, 3 cm nearer than the plate there
    u0 = int(np.median(us[vs == vs.max()]))
    pole = np.zeros(img.shape, dtype=bool)
    pole[vs.max() - 2:, u0 - 6:u0 + 6] = True
    img[pole] = int(np.median(img[det.plate_mask])) - 30
    det2 = detect_plate(img, PLATE)
    surface = plate_surface(det2)
    assert (det2.plate_mask & pole).sum() > 100  # the pole is part of the depth band's surface
    assert not (surface & pole & ~det.plate_mask).any()  # but not of the plate's
    assert surface.sum() > 0.6 * det.plate_mask.sum()


def test_a_view_whose_plate_depth_disagrees_with_its_holes_is_dropped_with_its_reason(views):
    """Sunlight or an occluder can shift a view's plate depth by decimetres (the hard scene: an offset of -424 mm):
    that view goes, with a reason, and the offset comes from the others."""
    truth, images, _ = views
    bad = [im.copy() for im in images]
    det = detect_plate(bad[2], PLATE)
    plate_px = det.plate_mask & (bad[2] > 0)
    bad[2][plate_px] = bad[2][plate_px] - 400  # 40 cm nearer than its holes say
    res = calibrate_intrinsics(truth, bad, PLATE, min_views=8)
    assert 2 in res.rejected and "plate depth" in res.rejected[2] and 2 not in res.used
    assert abs(res.camera.depth_offset - truth.depth_offset) < 0.002

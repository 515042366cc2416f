import numpy as np
import pytest

from calibration import synth
from calibration.frames import make_pose, rodrigues_to_matrix, transform_points
from calibration.markers import MarkerBlob, background_mask, closest_points, detect_markers, identify_by_height, triangulate
from calibration.rigid import pose_difference
from calibration.robot import RobotView, calibrate_robot, markers_in_robot_frame
from calibration.settings import CalibrationSettings
from tracking.errors import CalibrationError

S = CalibrationSettings()
T_WORLD_ROBOT = make_pose(rodrigues_to_matrix([0, 0, 0.5]), [0.5, 0.4, 0.75])
T_ROBOT_EFFECTOR = make_pose(rodrigues_to_matrix([0, 0, 0.2]), [0.05, 0.0, 0.0])
MARKERS = np.asarray(S.marker_positions)


def _calibrate(cams, views):
    return calibrate_robot(cams, views, markers_in_robot_frame(MARKERS, T_ROBOT_EFFECTOR), S.ir_threshold, S.ir_open_kernel,
                           S.ir_mask_dilate, S.marker_radius, (S.marker_size_ratio_min, S.marker_size_ratio_max),
                           S.marker_min_elevation_gap_deg, S.triangulation_max_gap_mm / 1000)


@pytest.fixture(scope="module")
def capture():
    rng = np.random.default_rng(11)
    cams = synth.lab_cameras(rng, 4)
    spots = synth.bright_spots(np.array([[2.2, 2.0, 2.1], [-1.4, -1.1, 1.6]]))
    empty = synth.room() + spots
    scene = empty + synth.effector_scene(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS, S.marker_radius)
    views = [RobotView(c.name, (synth.render_ir(c, empty, rng),), synth.render_ir(c, scene, rng), synth.render_depth(c, scene, rng))
             for c in cams]
    return cams, views


def test_robot_frame_from_three_markers(capture):
    cams, views = capture
    res = _calibrate(cams, views)
    truth = transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS)
    assert np.linalg.norm(res.markers_world - truth, axis=1).max() < 0.005
    dm, ddeg = pose_difference(res.T_world_robot, T_WORLD_ROBOT)
    assert dm < 0.005 and ddeg < 0.5 and res.fit.rms < 0.005
    assert len(res.cameras_used) >= 2 and all(len(g) >= 1 for g in res.gaps)


def test_background_mask_hides_bright_spots_but_not_speckle():
    frame = np.full((40, 50), 1000, dtype=np.uint16)
    frame[10:16, 10:16] = 65535  # a lamp
    frame[30, 40] = 65535  # one noisy pixel
    mask = background_mask([frame, frame], 40000, open_kernel=3, dilate=1)
    assert mask[12, 12] and mask[9, 9] and not mask[30, 40]
    with pytest.raises(CalibrationError, match="marker-free"):
        background_mask([], 40000)


def test_hollow_markers_are_found_and_sized(capture):
    cams, views = capture
    view = views[0]
    blobs = detect_markers(cams[0], view.ir, background_mask(list(view.background_ir), S.ir_threshold), S.ir_threshold,
                           S.marker_radius, (S.marker_size_ratio_min, S.marker_size_ratio_max), view.depth)
    truth = cams[0].project(transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS))
    found = np.array([b.centre for b in blobs])
    for uv in truth:
        if np.linalg.norm(found - uv, axis=1).min() > 0.6:
            pytest.fail(f"marker at {uv} not found to 0.6 px: {found}")
    # The saturated ring has a dark centre, yet the outer contour gives one blob per marker.
    assert len(blobs) == 3


def test_missing_extra_and_ambiguous_markers_name_the_camera(capture):
    cams, _ = capture
    cam = cams[0]
    blob = [MarkerBlob((250.0, 100.0 + 30 * i), 3.0, 2.0) for i in range(4)]
    with pytest.raises(CalibrationError, match=r"'kinect_1' sees 2 marker"):
        identify_by_height(cam, blob[:2], 3, 1.0)
    with pytest.raises(CalibrationError, match="ambiguous"):
        identify_by_height(cam, blob, 3, 1.0)
    level = [MarkerBlob((200.0 + 30 * i, 150.0), 3.0, 2.0) for i in range(3)]
    with pytest.raises(CalibrationError, match="cannot tell them apart"):
        identify_by_height(cam, level, 3, 1.0)
    order = identify_by_height(cam, blob[:3], 3, 1.0)
    assert order[0][1] > order[2][1]  # lowest marker first = largest image v for an upright camera


def test_robot_needs_two_cameras(capture):
    cams, views = capture
    with pytest.raises(CalibrationError, match="fewer than two cameras"):
        _calibrate(cams, views[:1])
    blank = [RobotView(v.camera, v.background_ir, v.background_ir[0]) for v in views]
    with pytest.raises(CalibrationError, match="sees 0 marker"):
        _calibrate(cams, blank)


def test_closest_points_and_triangulation():
    mid, gap = closest_points(np.zeros(3), np.array([1.0, 0, 0]), np.array([1.0, -1, 0.1]), np.array([0, 1.0, 0]))
    assert np.allclose(mid, [1, 0, 0.05]) and gap == pytest.approx(0.1)
    assert closest_points(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0])) is None
    o = [np.array([0, -2.0, 0]), np.array([2.0, 0, 0]), np.array([0, 2.0, 0])]
    d = [np.array([0, 1.0, 0]), np.array([-1.0, 0, 0]), np.array([0.0, -1, 0.02])]  # the third ray is off by 4 cm
    tri = triangulate(o, d, max_gap=0.01)
    assert tri.pairs_used == 1 and tri.pairs_tried == 3 and np.allclose(tri.point, 0, atol=1e-9)
    with pytest.raises(CalibrationError, match="no pair"):
        triangulate(o[1:], d[1:], max_gap=0.001, what="robot marker M2")

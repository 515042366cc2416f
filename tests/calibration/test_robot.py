from dataclasses import replace

import numpy as np
import pytest

from calibration import synth
from calibration.frames import make_pose, rodrigues_to_matrix, transform_points
from calibration.markers import (MarkerBlob, background_mask, closest_points, detect_in_frames, detect_markers, nearest_point,
                                 ray_distances, triangulate)
from calibration.markerset import match_layout, triangulate_candidates
from calibration.rigid import pose_difference
from calibration.robot import MIN_PIXEL_SIGMA, RobotView, _blob_sigma, calibrate_robot, markers_in_robot_frame
from calibration.settings import CalibrationSettings
from calibration.uncertainty import LENS_RESPONSE, RAY_COVARIANCE, with_covariance
from tracking.errors import CalibrationError

S = CalibrationSettings()
T_WORLD_ROBOT = make_pose(rodrigues_to_matrix([0, 0, 0.5]), [0.5, 0.4, 0.75])
T_ROBOT_EFFECTOR = make_pose(rodrigues_to_matrix([0, 0, 0.2]), [0.05, 0.0, 0.0])
MARKERS = np.asarray(S.marker_positions)
#: Four markers within 3 cm of one height: the layout the old "one above another" labelling could not handle.
LEVEL = np.array([[0.17, -0.11, 0.05], [-0.15, -0.05, 0.07], [0.02, 0.15, 0.06], [-0.02, -0.02, 0.085]])


def _calibrate(cams, views, markers=MARKERS):
    return calibrate_robot(cams, views, markers_in_robot_frame(markers, T_ROBOT_EFFECTOR), S.ir_threshold, S.ir_open_kernel,
                           S.ir_mask_dilate, S.marker_radius, (S.marker_size_ratio_min, S.marker_size_ratio_max),
                           S.triangulation_max_gap_mm / 1000, S.marker_match_tolerance_mm / 1000, np.random.default_rng(0))


@pytest.fixture(scope="module")
def capture():
    rng = np.random.default_rng(11)
    cams = synth.lab_cameras(rng, 4)
    spots = synth.bright_spots(np.array([[2.2, 2.0, 2.1], [-1.4, -1.1, 1.6]]))
    empty = synth.room() + spots
    scene = empty + synth.effector_scene(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS, S.marker_radius)
    views = [RobotView(c.name, (synth.render_ir(c, empty, rng),), (synth.render_ir(c, scene, rng),), synth.render_depth(c, scene, rng))
             for c in cams]
    return cams, views


@pytest.fixture(scope="module")
def cluttered():
    """Markers at similar heights, no marker-free frames, two IR frames, the other cameras' emitters, a glint per camera
    that only it sees, and the fourth marker hidden from kinect_1 by a box."""
    rng = np.random.default_rng(12)
    cams = synth.lab_cameras(rng, 4)
    t_we = T_WORLD_ROBOT @ T_ROBOT_EFFECTOR
    world = transform_points(t_we, LEVEL)
    views = []
    for c in cams:
        scene = synth.room() + synth.effector_scene(t_we, LEVEL, S.marker_radius) + synth.emitters(cams, exclude=c.name)
        scene += synth.glints(t_we[:3, 3] + rng.normal(scale=[0.12, 0.08, 0.0], size=3) + [0, 0, 0.001])
        if c.name == "kinect_1":
            scene.append(synth.occluder(c, world[3]))
        views.append(RobotView(c.name, (), tuple(synth.render_ir(c, scene, rng) for _ in range(2)), None))
    return cams, views


def test_robot_frame_from_three_markers(capture):
    cams, views = capture
    res = _calibrate(cams, views)
    truth = transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS)
    assert np.linalg.norm(res.markers_world - truth, axis=1).max() < 0.005
    dm, ddeg = pose_difference(res.T_world_robot, T_WORLD_ROBOT)
    assert dm < 0.005 and ddeg < 0.5 and res.fit.rms < 0.005
    assert len(res.cameras_used) >= 2 and not res.missing
    # The bounds are finite, positive and of the size of the error (no stored camera covariance: blob noise only).
    assert 0 < res.bound_m < 0.01 and 0 < res.bound_deg < 1.0


def test_level_markers_with_glints_emitters_and_a_hidden_marker(cluttered):
    cams, views = cluttered
    res = _calibrate(cams, views, LEVEL)
    dm, ddeg = pose_difference(res.T_world_robot, T_WORLD_ROBOT)
    assert dm < 0.003 and ddeg < 0.3
    assert not res.missing
    # kinect_1 does not see M4 (the box hides it); every camera's own glint and the opposite camera's emitter
    # (each seen by that one camera only) are left out.
    assert "M4" not in {label for label, _ in res.used["kinect_1"]}
    assert all(res.ignored[c.name] >= 1 for c in cams) and sum(res.ignored.values()) >= 7
    truth = cams[1].project(transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, LEVEL))
    for label, uv in res.used["kinect_2"]:
        assert np.linalg.norm(truth[int(label[1:]) - 1] - uv) < 1.0


def test_any_order_of_the_drawing_gives_the_same_frame(cluttered):
    cams, views = cluttered
    a = _calibrate(cams, views, LEVEL)
    b = _calibrate(cams, views, LEVEL[[2, 0, 3, 1]])
    assert np.allclose(a.T_world_robot, b.T_world_robot, atol=1e-9)


def test_a_symmetric_drawing_is_refused():
    rng = np.random.default_rng(3)
    square = np.array([[0.1, 0.1, 0], [-0.1, 0.1, 0], [-0.1, -0.1, 0], [0.1, -0.1, 0]])
    seen = transform_points(T_WORLD_ROBOT, square) + rng.normal(scale=2e-4, size=(4, 3))
    with pytest.raises(CalibrationError, match="symmetric"):
        match_layout(square, seen, 0.01)


def test_layout_match_skips_extra_points_and_a_missing_marker():
    rng = np.random.default_rng(4)
    world = transform_points(T_WORLD_ROBOT, LEVEL)
    clutter = world.mean(axis=0) + rng.uniform(-0.3, 0.3, size=(5, 3))
    points = np.vstack([clutter[:2], world[[2, 0, 1]], clutter[2:]])  # M4 not seen, five stray points
    m = match_layout(LEVEL, points + rng.normal(scale=3e-4, size=points.shape), 0.01)
    assert m.assignment == {0: 3, 1: 4, 2: 2} and m.missing == (3,)
    dm, ddeg = pose_difference(m.fit.pose, T_WORLD_ROBOT)
    assert dm < 0.003 and ddeg < 0.3
    with pytest.raises(CalibrationError, match="drawing's shape"):
        match_layout(LEVEL * 1.3, points, 0.01)


def test_a_blob_seen_by_one_camera_only_is_not_a_candidate(capture):
    cams, _ = capture
    truth = transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS)
    blobs = {c.name: [MarkerBlob(tuple(uv), 3.0, np.nan) for uv in c.project(truth)] for c in cams}
    blobs["kinect_2"].append(MarkerBlob((100.0, 100.0), 3.0, np.nan))
    cand = triangulate_candidates(cams, blobs, 0.015)
    assert len(cand.candidates) == 3
    assert all(c.observations.get("kinect_2") != 3 for c in cand.candidates)
    assert all(len(c.observations) == 4 and c.rms_gap < 1e-6 for c in cand.candidates)


def test_an_emitter_seen_by_two_cameras_is_not_a_marker(capture):
    cams, _ = capture
    truth = transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS)
    blobs = {c.name: [MarkerBlob(tuple(uv), 3.0, np.nan) for uv in c.project(truth)] for c in cams}
    emitter = cams[0].position + 0.05 * cams[0].T_world_camera[:3, 2]
    for c in cams[1:3]:
        blobs[c.name].append(MarkerBlob(tuple(c.project(emitter[None])[0]), 3.0, np.nan))
    cand = triangulate_candidates(cams, blobs, 0.015)
    assert len(cand.candidates) == 3 and cand.emitters == ("kinect_1",)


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
    blobs = detect_markers(cams[0], view.ir[0], background_mask(list(view.background_ir), S.ir_threshold), S.ir_threshold,
                           S.marker_radius, (S.marker_size_ratio_min, S.marker_size_ratio_max), view.depth)
    truth = cams[0].project(transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS))
    found = np.array([b.centre for b in blobs])
    for uv in truth:
        if np.linalg.norm(found - uv, axis=1).min() > 0.6:
            pytest.fail(f"marker at {uv} not found to 0.6 px: {found}")
    # The saturated ring has a dark centre, yet the outer contour gives one blob per marker.
    assert len(blobs) == 3
    # The same blobs in two frames are merged into one each, seen twice.
    merged = detect_in_frames(cams[0], [view.ir[0], view.ir[0]], background_mask(list(view.background_ir), S.ir_threshold),
                              S.ir_threshold, S.marker_radius)
    assert len(merged) == 3 and all(b.frames == 2 for b in merged)


def test_robot_needs_two_cameras(capture):
    cams, views = capture
    with pytest.raises(CalibrationError, match="fewer than two cameras"):
        _calibrate(cams, views[:1])
    blank = [RobotView(v.camera, v.background_ir, v.background_ir) for v in views]
    with pytest.raises(CalibrationError, match="fewer than two cameras"):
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
    p = nearest_point(np.array(o[:2]), np.array(d[:2]))
    assert np.allclose(p, 0, atol=1e-12)
    assert np.allclose(ray_distances(np.array([0, 0, 0.1]), np.array(o[:2]), np.array(d[:2])), 0.1)
    assert np.isinf(ray_distances(np.array([0, -3.0, 0]), np.array(o[:1]), np.array(d[:1]))[0])  # behind the camera


def test_blob_noise_leaves_out_each_cameras_own_shift(rng):
    # A camera placed a little off shifts all its blobs together (its pose covariance carries that); the blob noise is
    # the scatter about that shift.  Counted as noise, the shifts would be drawn afresh for every blob in the bounds.
    shifts = {"a": [0.6, -0.4], "b": [-0.5, 0.3], "c": [0.2, 0.7], "d": [-0.3, -0.6]}
    residuals = {n: np.array(s) + rng.normal(scale=0.1, size=(4, 2)) for n, s in shifts.items()}
    assert 0.06 < _blob_sigma(residuals) < 0.15
    assert _blob_sigma({"a": np.array([[3.0, 1.0]]), "b": np.array([[-2.0, 0.5]])}) == MIN_PIXEL_SIGMA


def test_bounds_draw_the_lens_with_the_pose_it_made_up_for(capture):
    # A camera's pose covariance includes how it turned to make up for its lens error; the markers' rays go through
    # that same lens, so with the extrinsics step's split (the pose's response to its lens, the rest) each draw takes
    # a lens error, the pose's answer to it and the rest, instead of the whole covariance on a fixed lens.
    cams, views = capture
    loose = np.diag([np.radians(0.3)] * 3 + [0.006] * 3) ** 2
    tight = np.diag([np.radians(0.02)] * 3 + [0.0005] * 3) ** 2
    only_loose = _calibrate([with_covariance(c, loose) for c in cams], views)
    split = [with_covariance(with_covariance(with_covariance(c, loose), tight, RAY_COVARIANCE), np.zeros((6, 4)), LENS_RESPONSE)
             for c in cams]
    both = _calibrate(split, views)
    assert both.bound_m < 0.5 * only_loose.bound_m and both.bound_deg < 0.5 * only_loose.bound_deg
    assert np.allclose(both.T_world_robot, only_loose.T_world_robot)
    # a lens error that nothing makes up for widens the bounds again
    lens = [replace(c, extra={**c.extra, "intrinsics_std": [3.0, 3.0, 2.0, 2.0]}) for c in split]
    assert _calibrate(lens, views).bound_deg > 1.5 * both.bound_deg


def test_a_glint_and_a_merged_blob_that_take_a_markers_ray_do_not_hide_it(capture):
    """Two blobs of other cameras whose rays meet one marker's ray 14 mm off the marker (a glint, two merged markers)
    make a three-camera point that the greedy choice keeps first: it takes that ray, and the marker, seen by only one
    other camera besides, is lost. The drawing then chooses among every consistent point, each blob used once."""
    from calibration.markerset import match_candidates

    cams, _ = capture
    truth = transform_points(T_WORLD_ROBOT @ T_ROBOT_EFFECTOR, MARKERS)
    blobs = {c.name: [MarkerBlob(tuple(uv), 3.0, np.nan) for uv in c.project(truth)] for c in cams}
    a, b, c, d = (cam.name for cam in cams)
    along = truth[0] - cams[1].position
    decoy = truth[0] + 0.014 * along / np.linalg.norm(along)       # on kinect_2's ray of marker 1, 14 mm further
    for name, cam in ((a, cams[0]), (d, cams[3])):                 # kinect_1 and kinect_4 see the decoy, not marker 1
        blobs[name][0] = MarkerBlob(tuple(cam.project(decoy[None])[0]), 3.0, np.nan)
    cand = triangulate_candidates(cams, blobs, S.triangulation_max_gap_mm / 1000)
    kept = np.array([k.point for k in cand.candidates])
    assert np.linalg.norm(kept - decoy, axis=1).min() < 1e-6            # the decoy is kept ...
    assert np.linalg.norm(kept - truth[0], axis=1).min() > 0.01         # ... and marker 1 is not
    with pytest.raises(CalibrationError, match="drawing's shape"):
        match_layout(MARKERS, kept, S.marker_match_tolerance_mm / 1000)
    match, chosen = match_candidates(MARKERS, cand, S.marker_match_tolerance_mm / 1000)
    assert sorted(match.assignment) == [0, 1, 2]
    np.testing.assert_allclose([chosen[match.assignment[i]].point for i in range(3)], truth, atol=1e-6)
    assert set(chosen[match.assignment[0]].observations) == {b, c}

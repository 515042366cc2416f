"""The ball in clutter without a background: vote peaks, fit, silhouette verdicts (seen through, hidden)."""

import numpy as np
import pytest

from calibration import synth
from calibration.frames import make_pose, rodrigues_to_matrix
from calibration.raycast import Box
from calibration.spherefind import BallOccluded, find_sphere
from tracking.errors import CalibrationError

R = 0.1


@pytest.fixture(scope="module")
def room():
    rng = np.random.default_rng(5)
    cams = synth.lab_cameras(rng, 4)
    clutter = synth.room() + synth.furniture(rng) + synth.tripods(cams)
    return cams, clutter, synth.sphere_positions(1.0, 6)


def _find(cam, image, **kw):
    return find_sphere(cam, image, R, 0.008, np.random.default_rng(0), what=f"{cam.name} test", **kw)


@pytest.mark.parametrize("k", [0, 3, 4])
def test_ball_found_in_clutter_without_a_background(room, k):
    cams, clutter, positions = room
    rng = np.random.default_rng(k)
    for cam in cams:
        image = synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[k], R), rng)
        det = _find(cam, image)
        err = np.linalg.norm(det.centre - cam.world_to_camera(positions[k][None])[0])
        assert err < 0.002, (cam.name, err)
        sd = np.sqrt(np.trace(det.covariance))
        assert 0 < sd < 0.002 and det.agree > 0.9 and det.see_through < 0.05 and abs(det.free_radius - R) < 0.01


def test_a_board_hiding_most_of_the_ball_drops_it_with_the_reason(room):
    cams, clutter, positions = room
    cam = cams[1]
    scene = clutter + synth.sphere_on_stand(positions[2], R) + [synth.board(cam, positions[2], R, cover=0.6)]
    with pytest.raises(BallOccluded, match=r"kinect_2 test: the ball is \d+% hidden behind something nearer \(limit 30%\)"):
        _find(cam, synth.render_depth(cam, scene, np.random.default_rng(1)))
    # A lighter occlusion is fitted on what shows, not on the board.
    light = clutter + synth.sphere_on_stand(positions[2], R) + [synth.board(cam, positions[2], R, cover=0.15)]
    det = _find(cam, synth.render_depth(cam, light, np.random.default_rng(1)))
    assert np.linalg.norm(det.centre - cam.world_to_camera(positions[2][None])[0]) < 0.004 and det.occluded > 0.02


def test_no_ball_walls_poles_and_a_ball_of_another_size_are_not_found(room):
    cams, clutter, positions = room
    cam = cams[0]
    rng = np.random.default_rng(2)
    with pytest.raises(CalibrationError, match="kinect_1 test: no ball found"):
        _find(cam, synth.render_depth(cam, clutter, rng))
    pole = [synth.sphere_on_stand(positions[0], R)[1]]  # the stand without its ball
    with pytest.raises(CalibrationError, match="no ball found"):
        _find(cam, synth.render_depth(cam, clutter + pole, rng))
    big = synth.sphere_on_stand(positions[0], 0.16)
    with pytest.raises(CalibrationError, match="no ball found"):
        _find(cam, synth.render_depth(cam, clutter + big, rng))
    # A box corner close to the camera, in a corner of the image (dense votes), does not beat a far ball.
    ray = np.array([(70 - cam.matrix[0, 2]) / cam.matrix[0, 0], (340 - cam.matrix[1, 2]) / cam.matrix[1, 1], 1.0])
    near = cam.camera_to_world((1.1 * ray / np.linalg.norm(ray))[None])[0]
    corner = Box(make_pose(rodrigues_to_matrix([0.3, 0.5, 0.2]), near), np.array([0.12, 0.12, 0.12]))
    det = _find(cam, synth.render_depth(cam, clutter + [corner] + synth.sphere_on_stand(positions[3], R), rng))
    assert np.linalg.norm(det.centre - cam.world_to_camera(positions[3][None])[0]) < 0.003


def test_with_a_background_only_the_foreground_votes(room):
    cams, clutter, positions = room
    cam = cams[2]
    rng = np.random.default_rng(3)
    background = synth.render_depth(cam, clutter, rng)
    det = _find(cam, synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[1], R), rng), background=background)
    assert np.linalg.norm(det.centre - cam.world_to_camera(positions[1][None])[0]) < 0.002
    with pytest.raises(CalibrationError, match="only 0 points with depth in front of the background"):
        _find(cam, background, background=background)


def test_a_fit_whose_free_radius_is_off_the_known_one_is_not_used(room):
    """A 90 mm ball where a 100 mm one is expected: the loose shape test lets it through, max_radius_error does not."""
    cams, clutter, positions = room
    cam = cams[0]
    image = synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[0], 0.09), np.random.default_rng(8))
    assert abs(_find(cam, image).free_radius - 0.09) < 0.004
    with pytest.raises(CalibrationError, match="free-fit radius .* off the ball's"):
        _find(cam, image, max_radius_error=0.003)
    good = synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[0], R), np.random.default_rng(8))
    assert abs(_find(cam, good, max_radius_error=0.003).free_radius - R) < 0.003


def test_a_disturbed_fit_is_kept_only_when_asked_with_its_range_uncertain_by_the_radius_error(room):
    """The 90 mm ball again: with ``disturbed_ok`` it is returned, flagged, its covariance along the ray ≥ (10 mm)²."""
    cams, clutter, positions = room
    cam = cams[0]
    image = synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[0], 0.09), np.random.default_rng(8))
    det = _find(cam, image, max_radius_error=0.003, disturbed_ok=True)
    ray = det.centre / np.linalg.norm(det.centre)
    assert abs(det.disturbed - 0.01) < 0.004 and ray @ det.covariance @ ray >= (det.disturbed * 0.99) ** 2
    good = synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[0], R), np.random.default_rng(8))
    assert _find(cam, good, max_radius_error=0.003, disturbed_ok=True).disturbed == 0.0


def test_a_far_ball_s_few_votes_are_a_candidate_beside_the_sheets_of_a_large_noisy_surface():
    """60 votes of a far ball split over a few cells, beside 40 000 votes of a noisy wall whose every cell holds more:
    the seeds are the point-like neighbourhoods, so the ball is a candidate (ranked by raw cell counts it was not)."""
    from calibration.spherefind import vote_peaks

    rng = np.random.default_rng(3)
    centre = np.array([-0.4, -0.3, 3.4])
    d = rng.normal(size=(60, 3))
    d[:, 2] = -np.abs(d[:, 2]) - 1.5  # the cap facing the camera
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ball_pts = centre + R * d + rng.normal(scale=0.004, size=(60, 3))
    ball_normals = d
    # a wall 0.8 × 0.8 m at 2.2 m whose noise-curved normals throw its votes into a slab 10 cm thick
    wall = np.column_stack([rng.uniform(0.2, 1.0, 40000), rng.uniform(-0.4, 0.4, 40000), np.full(40000, 2.2)])
    tilt = rng.normal(scale=0.5, size=(40000, 3))
    tilt[:, 2] = -1.0
    wall_normals = tilt / np.linalg.norm(tilt, axis=1, keepdims=True)
    peaks = vote_peaks(np.vstack([ball_pts, wall]), np.vstack([ball_normals, wall_normals]), R)
    assert peaks and min(np.linalg.norm(c - centre) for c, _ in peaks) < 0.01


def _biased_from_below(cam, image, centre_world, bias_bottom):
    """The ball's range read long in proportion to how far down its surface faces (0 facing up, ``bias_bottom`` metres
    facing straight down), as multipath from the floor below does; the rest of the image unchanged."""
    from calibration.backproject import depth_to_points_image

    pts = depth_to_points_image(cam, image)
    c = cam.world_to_camera(centre_world[None])[0]
    on = np.isfinite(pts).all(axis=2) & (np.abs(np.linalg.norm(pts - c, axis=2) - R) < 0.02)
    n = (pts[on] - c) / np.linalg.norm(pts[on] - c, axis=1, keepdims=True)
    down = 0.5 * (1.0 - n @ cam.R_camera_world[:, 2])  # world z of the normal: 1 → 0, −1 → 1
    rng_m = np.linalg.norm(pts[on], axis=1)
    out = image.astype(np.float64)
    out[on] *= (rng_m + bias_bottom * down) / rng_m  # Z scales with the range along the ray
    return np.round(out).astype(np.uint16)


def _sideways(centre, truth):
    """Distance of ``centre`` from ``truth`` across the camera's ray to ``truth`` (both camera frame), metres."""
    u = truth / np.linalg.norm(truth)
    e = centre - truth
    return float(np.linalg.norm(e - (e @ u) * u))


def test_a_range_bias_growing_down_the_ball_does_not_move_its_centre_sideways(room, monkeypatch):
    """Multipath from the floor makes the ball's lower part read long; to the depth fit that is a centre moved up and
    back.  The outline in the image is not moved by range, so the centre keeps its true direction."""
    import calibration.spherefind as sf

    cams, clutter, positions = room
    rng = np.random.default_rng(7)
    for cam in cams[:2]:
        image = _biased_from_below(cam, synth.render_depth(cam, clutter + synth.sphere_on_stand(positions[4], R), rng), positions[4], 0.012)
        truth = cam.world_to_camera(positions[4][None])[0]
        det = _find(cam, image)
        with monkeypatch.context() as m:
            m.setattr(sf, "OUTLINE_MIN_SHIFT", np.inf)  # the depth fit alone
            depth_only = _find(cam, image)
        assert _sideways(depth_only.centre, truth) > 0.003, (cam.name, _sideways(depth_only.centre, truth))
        assert _sideways(det.centre, truth) < 0.0015 and det.outline_shift > 0.002, (cam.name, _sideways(det.centre, truth), det.outline_shift)

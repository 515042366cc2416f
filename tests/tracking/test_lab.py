"""tracking.lab: the crate rests on its supports, nothing taken from under the shelf, the robot and sim agree with it."""

import numpy as np
import pytest

from tracking import lab

GRID = np.linspace(0.0, 1.0, 21)


def _footprint_points(spot: lab.CrateSpot) -> np.ndarray:
    """(N, 2) points covering the crate body's footprint at ``spot``."""
    c = lab.crate_corners(spot.x, spot.y, spot.yaw_deg)
    return (c[0] + GRID[:, None, None] * (c[1] - c[0]) + GRID[None, :, None] * (c[3] - c[0])).reshape(-1, 2)


@pytest.mark.parametrize("name", list(lab.CRATE_SPOTS))
def test_every_crate_spot_rests_inside_its_support_and_under_no_other(name):
    spot = lab.CRATE_SPOTS[name]
    pts = _footprint_points(spot)
    for s in lab.SUPPORTS:
        inside = s.contains(pts)
        if s.name == spot.surface:
            assert inside.all(), f"{name} overhangs {s.name}"
        else:
            assert not inside.any(), f"{name} lies under or over {s.name}"
    # handle midpoint = surface height + handle height above the crate's bottom
    assert spot.handle_point[2] == pytest.approx(spot.height + lab.HANDLE_HEIGHT)
    # within reach of a subject standing at the start spot (shoulder-to-hand ≈ 0.6 m, bending reaches ≈ 0.65 m)
    assert np.hypot(spot.x - lab.SUBJECT_START[0], spot.y - lab.SUBJECT_START[1]) < 0.66


def test_supports_do_not_overlap_and_stand_inside_the_robot_frame():
    half = lab.ROBOT_FRAME_SIDE / 2
    for i, a in enumerate(lab.SUPPORTS):
        assert -half < a.x_min < a.x_max < half and -half < a.y_min < a.y_max < half
        for b in lab.SUPPORTS[i + 1:]:
            assert a.x_max <= b.x_min or b.x_max <= a.x_min or a.y_max <= b.y_min or b.y_max <= a.y_min
    assert {s.height for s in lab.TABLES} == {0.75} and lab.SHELF.height == 1.30   # thesis §3.3.1


def test_crate_geometry_and_helpers():
    assert lab.HANDLE_HALF_SPACING == pytest.approx(0.17)
    anchors = lab.crate_anchors()
    assert anchors[:, 2].min() == pytest.approx(-lab.HANDLE_HEIGHT) and anchors[:, 2].max() == pytest.approx(lab.CRATE_HANDLE_DROP)
    np.testing.assert_allclose(np.ptp(anchors, axis=0), lab.CRATE_SIZE)
    c = lab.crate_corners(0.0, 0.0, 90.0)  # a quarter turn swaps the footprint's extents
    np.testing.assert_allclose(np.ptp(c, axis=0), lab.CRATE_SIZE[1::-1], atol=1e-12)
    w = lab.winch_exits()
    assert w.shape == (8, 3) and np.abs(w[:, :2]).max() < lab.ROBOT_FRAME_SIDE / 2
    assert lab.support("shelf") is lab.SHELF
    with pytest.raises(KeyError):
        lab.support("sofa")

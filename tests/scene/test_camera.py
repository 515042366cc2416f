"""Camera maths: look-at poses, projections, frustum culling."""

from __future__ import annotations

import numpy as np

from scene.camera import View, aabb_outside, frustum_from_tangents, frustum_planes, look_at, perspective, project_points
from tests.tolerances import TOL


def test_look_at_is_a_rotation_looking_down_minus_z():
    T = look_at((3, -2, 1.5), (0, 0, 1))
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=TOL.exact)
    assert np.linalg.det(R) > 0
    forward = -R[:, 2]
    np.testing.assert_allclose(forward, np.array([-3, 2, -0.5]) / np.linalg.norm([3, 2, 0.5]), atol=TOL.exact)
    assert abs(R[2, 0]) < TOL.exact  # x axis stays level (Z-up world)


def test_projection_of_points_matches_tangents():
    tangents = (-1.1, 0.9, -1.3, 1.2)
    view = View.from_pose(np.eye(4), frustum_from_tangents(*tangents, 0.1, 10.0))
    w, h = 200, 240
    # a point at depth 2 m with tangents (0.3, -0.4) lands where the tangent range says
    px = project_points(view, np.array([0.6, -0.8, -2.0]), w, h)
    np.testing.assert_allclose(px[0], (0.3 - tangents[0]) / (tangents[1] - tangents[0]) * w, atol=1e-9)
    np.testing.assert_allclose(px[1], (tangents[3] - -0.4) / (tangents[3] - tangents[2]) * h, atol=1e-9)
    assert -1 < px[2] < 1


def test_frustum_culling_keeps_visible_boxes_and_drops_hidden_ones():
    view = View.from_pose(look_at((0, -5, 1), (0, 0, 1)), perspective(np.radians(60), 1.5, 0.1, 20))
    planes = frustum_planes(view.view_projection)
    assert not aabb_outside(planes, np.array([[-0.5, -0.5, 0.5], [0.5, 0.5, 1.5]]))
    assert aabb_outside(planes, np.array([[-0.5, -9.0, 0.5], [0.5, -8.0, 1.5]]))   # behind the camera
    assert aabb_outside(planes, np.array([[30.0, 0.0, 0.0], [31.0, 1.0, 1.0]]))    # far to the side
    assert aabb_outside(planes, np.array([[0.0, 40.0, 0.0], [1.0, 41.0, 1.0]]))    # beyond the far plane

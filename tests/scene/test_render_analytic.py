"""Analytic image checks: rendered pixels against geometry projected by hand."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as PolyPath
from scipy.spatial import ConvexHull

from headless_render.context import read_rgb
from scene.camera import View, look_at, perspective, project_points
from scene.components import Material
from scene.graph import Node, Scene
from scene.primitives import box, to_mesh
from scene.render import Renderer
from scene.settings import RenderSettings

W, H = 160, 120


@pytest.fixture(scope="module")
def flat_renderer(gl_context):
    r = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=0))
    yield r
    r.release()


def _target(ctx):
    color = ctx.texture((W, H), 4)
    depth = ctx.depth_renderbuffer((W, H))
    return ctx.framebuffer([color], depth)


@pytest.mark.requires_gl
def test_unit_cube_covers_exactly_its_projected_silhouette(gl_context, flat_renderer):
    scene = Scene(background=(0, 0, 0))
    pose = np.eye(4)
    c, s = np.cos(0.4), np.sin(0.4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = (0.2, -0.1, 0.5)
    scene.add(Node("cube", pose, mesh=to_mesh(box((1, 1, 1)), Material(base_color=(1, 1, 1, 1), unlit=True))))
    view = View.from_pose(look_at((3.0, -2.5, 2.0), (0.2, -0.1, 0.5)), perspective(np.radians(50), W / H, 0.1, 20))
    fbo = _target(gl_context)
    flat_renderer.render(scene, view, fbo)
    img = read_rgb(fbo)
    covered = img[..., 0] > 127

    corners = np.array([[x, y, z, 1.0] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)]) @ pose.T
    px = project_points(view, corners[:, :3], W, H)[:, :2]
    hull = PolyPath(px[ConvexHull(px).vertices])
    jj, ii = np.mgrid[0:H, 0:W]
    centres = np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=1)
    inside = hull.contains_points(centres, radius=0.0).reshape(H, W)
    # pixel centres further than 0.01 px from an edge are decided without ambiguity
    near_edge = hull.contains_points(centres, radius=0.02).reshape(H, W) != hull.contains_points(centres, radius=-0.02).reshape(H, W)
    decided = ~near_edge
    assert inside.sum() > 1000
    assert np.array_equal(covered[decided], inside[decided])

"""Renderer features: shadows darken what they should, MSAA smooths edges, culling skips what is out of view,
shared GPU resources between renderers, skinned and instanced drawing."""

from __future__ import annotations

import numpy as np
import pytest

from headless_render.context import read_rgb
from scene.camera import View, look_at, perspective
from scene.components import Light, Material
from scene.graph import Node, Scene
from scene.primitives import box, plane, to_mesh
from scene.render import Renderer
from scene.settings import RenderSettings

W, H = 96, 72


def _fbo(ctx):
    return ctx.framebuffer([ctx.texture((W, H), 4)], ctx.depth_renderbuffer((W, H)))


def _scene():
    s = Scene(ambient=(0.3, 0.3, 0.3), background=(0, 0, 0))
    s.add(Node("floor", mesh=to_mesh(plane((6, 6)), Material(base_color=(0.8, 0.8, 0.8, 1)))))
    cube = np.eye(4)
    cube[:3, 3] = (0, 0, 0.6)
    s.add(Node("cube", cube, mesh=to_mesh(box((0.4, 0.4, 0.4)), Material(base_color=(0.8, 0.2, 0.2, 1)))))
    s.add(Node("sun", look_at((0.0, 0.0, 5.0), (0, 0, 0), (0, 1, 0)), light=Light(intensity=1.0, shadow_extent=3.0)))
    return s


VIEW = View.from_pose(look_at((2.5, -2.5, 2.5), (0, 0, 0.3)), perspective(np.radians(50), W / H, 0.1, 20))


@pytest.mark.requires_gl
def test_the_cube_casts_a_shadow_straight_down_on_the_floor(gl_context):
    from scene.camera import project_points

    fbo = _fbo(gl_context)
    lit = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=512))
    lit.render(_scene(), VIEW, fbo)
    with_shadow = read_rgb(fbo).astype(int)
    lit.render(_scene(), VIEW, fbo, shadows=False)
    without = read_rgb(fbo).astype(int)
    # a floor point under the cube (the sun is overhead) but visible beside it from the camera
    x, y = project_points(VIEW, np.array([0.15, 0.19, 0.0]), W, H)[:2].astype(int)
    assert with_shadow[y, x].sum() < 0.7 * without[y, x].sum()
    far = project_points(VIEW, np.array([-1.5, 1.5, 0.0]), W, H)[:2].astype(int)
    assert abs(with_shadow[far[1], far[0]].sum() - without[far[1], far[0]].sum()) <= 6
    lit.release()


@pytest.mark.requires_gl
def test_msaa_produces_intermediate_edge_values(gl_context):
    fbo = _fbo(gl_context)
    scene = Scene(background=(0, 0, 0))
    scene.add(Node("cube", mesh=to_mesh(box((1, 1, 1)), Material(base_color=(1, 1, 1, 1), unlit=True))))
    view = View.from_pose(look_at((2.2, -1.7, 1.4), (0, 0, 0)), perspective(np.radians(50), W / H, 0.1, 20))
    levels = []
    for samples in (0, 4):
        r = Renderer(gl_context, RenderSettings(msaa=samples, shadow_map_size=0))
        r.render(scene, view, fbo)
        img = read_rgb(fbo)[..., 0]
        levels.append(((img > 10) & (img < 245)).sum())
        r.release()
    assert levels[0] == 0 and levels[1] > 20


@pytest.mark.requires_gl
def test_culling_skips_meshes_outside_the_frustum(gl_context):
    fbo = _fbo(gl_context)
    scene = _scene()
    behind = np.eye(4)
    behind[:3, 3] = (6, -6, 6)  # behind the camera
    scene.add(Node("behind", behind, mesh=to_mesh(box((0.3, 0.3, 0.3)))))
    r = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=0))
    r.render(scene, VIEW, fbo)
    assert r.last_culled == 1 and r.last_draw_count == 2
    r.release()


@pytest.mark.requires_gl
def test_renderers_sharing_resources_draw_the_same_image_with_their_own_vertex_arrays(gl_context):
    fbo = _fbo(gl_context)
    scene = _scene()
    a = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=256))
    b = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=256), resources=a.resources)
    a.render(scene, VIEW, fbo)
    img_a = read_rgb(fbo)
    b.render(scene, VIEW, fbo)
    img_b = read_rgb(fbo)
    assert np.array_equal(img_a, img_b)
    assert b.resources is a.resources and a._vaos and b._vaos
    assert not {id(v) for v in a._vaos.values()} & {id(v) for v in b._vaos.values()}  # VAOs are per renderer
    assert len(a.resources._meshes) == 2  # each mesh uploaded once
    b.release()
    a.release()


@pytest.mark.requires_gl
def test_instanced_overlay_and_skinned_avatar_draw(gl_context):
    from scene.lab import build_default_scene

    lab = build_default_scene()
    lab.set_effector_pose(None)
    rest = lab.avatar.rig.rest
    lab.set_skeleton(rest + [2.0, 0, 0])  # the whole avatar moved 2 m along x by its skinning matrices
    lab.operator_mode()
    r = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=256))
    fbo = _fbo(gl_context)
    view = View.from_pose(look_at((2.0, -3.0, 1.0), (2.0, 0.0, 1.0)), perspective(np.radians(60), W / H, 0.1, 20))
    r.render(lab.scene, view, fbo)
    img = read_rgb(fbo).astype(int)
    centre = img[H // 4: 3 * H // 4, W // 2 - 4: W // 2 + 4]
    # the shirt/trousers colours (dark blue-green) fill the centre, not the grey wall behind
    assert (centre[..., 2] > centre[..., 0]).mean() > 0.5
    r.release()


def test_a_walking_avatar_is_not_culled_by_its_rest_box():
    from scene.lab import build_default_scene

    lab = build_default_scene()
    rest = lab.avatar.rig.rest
    lab.set_skeleton(rest + [2.8, 2.5, 0])  # walked 3.7 m from where the mesh rests
    lo, hi = lab.avatar.mesh.world_bounds(lab.avatar.node.world_pose)
    head = lab.avatar.pose.joints[3]
    assert (lo <= head).all() and (head <= hi).all() and lo[0] > 1.5  # follows the pose, not the rest spot at the origin

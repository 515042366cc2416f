"""Draw submission: skeleton overlays batched into a fixed number of draws, uniform blocks written only on change,
node lists cached per visibility set."""

from __future__ import annotations

import numpy as np
import pytest

from headless_render.context import read_rgb
from scene.camera import View, look_at, perspective
from scene.lab import build_default_scene
from scene.overlay import SkeletonBatch
from scene.render import Renderer
from scene.settings import RenderSettings
from tracking.skeleton import BONES

W, H = 64, 48


def _renderer_and_target(gl_context):
    """A small renderer (no MSAA, 256² shadow map) and a W × H colour + depth framebuffer to draw into."""
    r = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=256))
    return r, gl_context.framebuffer([gl_context.texture((W, H), 4)], gl_context.depth_renderbuffer((W, H)))


def _operator_view(fov_deg: float = 55.0) -> View:
    """The operator camera's view of the lab for a W × H target."""
    return View.from_pose(look_at((2.6, -2.9, 2.1), (0.0, 0.2, 0.9)), perspective(np.radians(fov_deg), W / H, 0.05, 50))


def _standing_lab(headset: bool = True):
    """The default lab with the avatar in its rest pose (headset mode: no operator overlays)."""
    lab = build_default_scene()
    lab.set_skeleton(lab.avatar.rig.rest)
    if headset:
        lab.headset_mode()
    return lab


def _rest_skeletons(lab, n: int) -> dict[str, np.ndarray]:
    rest = lab.avatar.rig.rest
    return {f"kinect_{k}": rest + [0.3 * k, 0.0, 0.0] for k in range(n)}


def test_a_batch_holds_every_skeleton_in_two_instanced_meshes_with_one_colour_each():
    lab = build_default_scene()
    batch = SkeletonBatch("test_batch")
    skeletons = _rest_skeletons(lab, 3)
    broken = skeletons["kinect_2"].copy()
    broken[4] = np.nan  # ShoulderLeft missing: its joint and the two bones touching it are left out
    skeletons["kinect_2"] = broken
    colors = [(1.0, 0.0, 0.0, 1.0), (0.0, 1.0, 0.0, 1.0), (0.0, 0.0, 1.0, 1.0)]
    for (name, pos), color in zip(skeletons.items(), colors):
        batch.set(name, pos, color)
    assert batch.joints.mesh.instances is not None and batch.empty  # nothing built before refresh
    batch.refresh()
    joints, bones = batch.joints.mesh, batch.bones.mesh
    assert len(joints.instances) == 25 + 25 + 24
    assert len(bones.instances) == 3 * len(BONES) - 2
    np.testing.assert_array_equal(joints.instance_colors[:25], np.tile(colors[0], (25, 1)))
    np.testing.assert_array_equal(joints.instance_colors[-24:], np.tile(colors[2], (24, 1)))
    np.testing.assert_allclose(joints.instances[25:50, :3, 3], skeletons["kinect_1"], atol=1e-6)
    version = joints.instance_version
    batch.refresh()
    assert joints.instance_version == version  # unchanged: not rebuilt
    batch.remove("kinect_0")
    batch.refresh()
    assert len(joints.instances) == 25 + 24 and batch.names == ["kinect_1", "kinect_2"]


def test_a_sensor_that_stops_sending_disappears_from_the_operator_view():
    lab = build_default_scene()
    lab.set_raw_skeletons(_rest_skeletons(lab, 2))
    lab.operator_mode(raw=True)
    assert lab.raw_overlay.group.visible and len(lab.raw_overlay.joints.mesh.instances) == 50
    lab.set_raw_skeletons({"kinect_1": lab.avatar.rig.rest})
    lab.operator_mode(raw=True)
    assert len(lab.raw_overlay.joints.mesh.instances) == 25
    assert lab.raw_color("kinect_0") != lab.raw_color("kinect_1")  # colours stay with their sensor
    lab.set_raw_skeletons({})
    lab.operator_mode(raw=True)
    assert not lab.raw_overlay.group.visible
    lab.headset_mode()
    assert not lab.raw_overlay.group.visible and not lab.fused_overlay.group.visible


def test_node_lists_follow_visibility_changes_through_the_cache():
    lab = build_default_scene()
    lab.set_skeleton(lab.avatar.rig.rest)
    scene = lab.scene
    lab.headset_mode()
    headset = scene.mesh_nodes()
    lab.operator_mode()
    operator = scene.mesh_nodes()
    assert lab.fused_overlay.joints in operator and lab.fused_overlay.joints not in headset
    lab.headset_mode()
    assert scene.mesh_nodes() == headset
    lab.avatar.node.visible = False
    assert lab.avatar.mesh not in [n.mesh for n in scene.mesh_nodes()]
    lab.avatar.node.visible = True
    assert scene.mesh_nodes() == headset


@pytest.mark.requires_gl
def test_operator_view_draw_count_does_not_grow_with_the_number_of_sensors(gl_context):
    lab = _standing_lab(headset=False)
    r, fbo = _renderer_and_target(gl_context)
    view = _operator_view()
    counts, images = [], []
    for n in (0, 1, 4):
        lab.set_raw_skeletons(_rest_skeletons(lab, n))
        lab.operator_mode(raw=True)
        r.render(lab.scene, view, fbo)
        counts.append(r.last_draw_count + r.last_culled)
        images.append(read_rgb(fbo))
    assert counts[1] == counts[0] + 2 and counts[2] == counts[1]  # all raw joints in one draw, all raw bones in another
    assert not np.array_equal(images[1], images[2])  # the extra skeletons are drawn
    fbo.release()
    r.release()


@pytest.mark.requires_gl
def test_static_nodes_write_their_uniform_block_once(gl_context, monkeypatch):
    import scene.render.renderer as renderer_module

    lab = _standing_lab()
    r, fbo = _renderer_and_target(gl_context)
    view = _operator_view()
    r.render(lab.scene, view, fbo)
    written = []
    original = renderer_module.object_block
    monkeypatch.setattr(renderer_module, "object_block", lambda world, material: written.append(material.name) or original(world, material))
    r.render(lab.scene, view, fbo)
    assert written == []  # nothing moved
    T = np.eye(4)
    T[:3, 3] = (0.2, 0.1, 0.9)
    lab.set_effector_pose(T)
    r.render(lab.scene, view, fbo)
    assert written and all(not name.startswith(("wall", "floor", "metal")) for name in written)
    fbo.release()
    r.release()


@pytest.mark.requires_gl
def test_the_vertex_shader_skins_like_the_cpu_reference(gl_context):
    """GPU linear blend skinning (the surface shader, bones from the uniform block) against ``skin_vertices``."""
    import moderngl

    from scene.render.blocks import BONES_BINDING, FRAME_BINDING, OBJECT_BINDING, frame_block, object_block
    from scene.render.shaders import MAX_BONES, SURFACE_VERTEX, program_source
    from scene.skinning import skin_vertices
    from tracking.skeleton import Joint

    lab = build_default_scene()
    avatar = lab.avatar
    pos = avatar.rig.rest.copy()
    elbow = int(Joint.ElbowRight)
    for j in (int(Joint.WristRight), int(Joint.HandRight), int(Joint.HandTipRight), int(Joint.ThumbRight)):
        d = pos[j] - pos[elbow]
        pos[j] = pos[elbow] + np.array([-d[1], d[0], d[2]])  # forearm turned 90° about the vertical
    pos += [0.4, -0.2, 0.05]
    avatar.update(pos)
    mesh = avatar.mesh
    ctx = gl_context
    prog = ctx.program(vertex_shader=program_source(SURFACE_VERTEX, ("SKINNED",)), varyings=["v_world"])
    buffers = {}
    bones = np.zeros((MAX_BONES, 4, 4), "f4")  # the block's full size (a smaller buffer makes the draw fail)
    bones[:len(mesh.skin.matrices)] = mesh.skin.matrices.transpose(0, 2, 1)
    for block, binding, data in (("Bones", BONES_BINDING, bones.tobytes()),
                                 ("Frame", FRAME_BINDING, frame_block(np.eye(4), np.eye(4), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), False, 0)),
                                 ("Object", OBJECT_BINDING, object_block(avatar.node.world_pose, mesh.material))):
        buffers[block] = ctx.buffer(data)
        if block in prog:
            prog[block].binding = binding
            buffers[block].bind_to_uniform_block(binding)

    def fmt(parts):
        return (" ".join(s if n in prog else f"{4 * int(s[:-1])}x" for n, s in parts), *[n for n, _ in parts if n in prog])

    vbo = ctx.buffer(np.hstack([mesh.positions, mesh.normals, mesh.uvs]).astype("f4").tobytes())
    skin = ctx.buffer(np.hstack([mesh.joints, mesh.weights]).astype("f4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, *fmt([("in_position", "3f"), ("in_normal", "3f"), ("in_uv", "2f")])),
                                  (skin, *fmt([("in_joints", "4f"), ("in_weights", "4f")]))])
    out = ctx.buffer(reserve=len(mesh.positions) * 12)
    fbo = ctx.simple_framebuffer((4, 4))  # a complete framebuffer must be bound even though nothing is rasterised
    fbo.use()
    vao.transform(out, moderngl.POINTS, vertices=len(mesh.positions))
    gpu = np.frombuffer(out.read(), dtype="f4").reshape(-1, 3)
    cpu = skin_vertices(mesh.skin.matrices.astype(np.float64), mesh.positions.astype(np.float64), mesh.joints, mesh.weights)
    assert np.abs(cpu - mesh.positions).max() > 0.2  # the pose really moves the mesh
    np.testing.assert_allclose(gpu, cpu, atol=2e-5)
    for obj in (vao, out, fbo, skin, vbo, prog, *buffers.values()):
        obj.release()


@pytest.mark.requires_gl
def test_a_same_scene_block_reuses_the_first_passs_node_lookups_with_the_same_image(gl_context, monkeypatch):
    lab = _standing_lab()
    r, fbo = _renderer_and_target(gl_context)
    views = [View.from_pose(look_at((x, -2.9, 2.1), (0.0, 0.2, 0.9)), perspective(np.radians(55), W / H, 0.05, 50)) for x in (2.6, 2.5)]
    r.render(lab.scene, views[0], fbo)
    r.render(lab.scene, views[1], fbo, reuse_shadows=True)
    plain = read_rgb(fbo)
    lookups = []
    original = Renderer._node_cache
    monkeypatch.setattr(Renderer, "_node_cache", lambda self, node: lookups.append(node) or original(self, node))
    with r.same_scene():
        r.render(lab.scene, views[0], fbo)
        first = len(lookups)
        r.render(lab.scene, views[1], fbo, reuse_shadows=True)
    assert first > 0 and len(lookups) == first  # the second pass looked up no node
    np.testing.assert_array_equal(read_rgb(fbo), plain)
    r.render(lab.scene, views[1], fbo, reuse_shadows=True)
    assert len(lookups) > first  # outside the block every pass checks its nodes again
    fbo.release()
    r.release()


@pytest.mark.requires_gl
def test_the_light_frustum_follows_the_casters_only_when_their_box_moves_beyond_the_slack(gl_context):
    lab = build_default_scene()
    rest = lab.avatar.rig.rest
    lab.set_skeleton(rest)
    lab.headset_mode()
    r, _ = _renderer_and_target(gl_context)
    r.update_shadows(lab.scene)
    first = r._light_vp
    lab.set_skeleton(rest + [0.0, 0.0, -0.03])   # the avatar's padded box sets the casters' bottom: 3 cm lower
    r.update_shadows(lab.scene)
    assert r._light_vp is first                   # within the slack (2 % of the 4.5 m half-size): the same projection
    lab.set_skeleton(rest + [0.0, 0.0, -0.5])
    r.update_shadows(lab.scene)
    assert r._light_vp is not first
    fresh, _ = _renderer_and_target(gl_context)   # a refit is the exact fit a new renderer makes of the same scene
    fresh.update_shadows(lab.scene)
    np.testing.assert_array_equal(r._light_vp, fresh._light_vp)
    r.release()
    fresh.release()


@pytest.mark.requires_gl
def test_views_announced_to_a_same_scene_block_are_culled_together_with_the_same_draws_and_image(gl_context, monkeypatch):
    lab = _standing_lab()
    r, fbo = _renderer_and_target(gl_context)
    # a wide and a narrow view: the narrow one culls more of the room
    views = [_operator_view(fov) for fov in (55, 12)]
    alone = []
    for view in views:
        r.render(lab.scene, view, fbo)
        alone.append((r.last_draw_count, r.last_culled, read_rgb(fbo)))
    assert alone[1][1] > alone[0][1]
    calls = []
    original = Renderer._cull
    monkeypatch.setattr(Renderer, "_cull", lambda self, *a, **k: calls.append(k.get("many", False)) or original(self, *a, **k))
    with r.same_scene(tuple(v.view_projection for v in views)):
        together = []
        for view in views:
            r.render(lab.scene, view, fbo, reuse_shadows=True)
            together.append((r.last_draw_count, r.last_culled, read_rgb(fbo)))
    assert calls == [True]  # one culling pass for both views
    for (d0, c0, img0), (d1, c1, img1) in zip(alone, together):
        assert (d0, c0) == (d1, c1)
        np.testing.assert_array_equal(img0, img1)
    fbo.release()
    r.release()


def test_the_plain_float_cull_keeps_exactly_the_nodes_the_numpy_cull_keeps(rng):
    from scene.camera import frustum_planes
    from scene.render.renderer import _cull_few

    r = Renderer.__new__(Renderer)  # only the culling helpers: no GL objects
    r._planes = []
    kept = 0
    for _ in range(200):
        lo = rng.normal(0.0, 3.0, (15, 3))
        boxes = np.stack([lo, lo + rng.uniform(0.0, 2.0, (15, 3))], axis=1)
        view = View.from_pose(look_at(rng.normal(0.0, 2.0, 3), rng.normal(0.0, 1.0, 3)), perspective(np.radians(rng.uniform(20, 90)), 1.3, 0.05, 20.0))
        nodes, entries = list(range(15)), [(b, None) for b in boxes]
        (numpy_kept,) = r._cull(nodes, entries, boxes, view.view_projection, many=True)
        assert _cull_few(nodes, entries, boxes, frustum_planes(view.view_projection)) == numpy_kept
        assert r._cull(nodes, entries, boxes, view.view_projection) == numpy_kept
        kept += len(numpy_kept)
    assert 0 < kept < 200 * 15  # some boxes in view, some out

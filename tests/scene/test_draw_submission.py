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
    lab = build_default_scene()
    lab.set_skeleton(lab.avatar.rig.rest)
    r = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=256))
    fbo = gl_context.framebuffer([gl_context.texture((W, H), 4)], gl_context.depth_renderbuffer((W, H)))
    view = View.from_pose(look_at((2.6, -2.9, 2.1), (0.0, 0.2, 0.9)), perspective(np.radians(55), W / H, 0.05, 50))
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

    lab = build_default_scene()
    lab.set_skeleton(lab.avatar.rig.rest)
    lab.headset_mode()
    r = Renderer(gl_context, RenderSettings(msaa=0, shadow_map_size=256))
    fbo = gl_context.framebuffer([gl_context.texture((W, H), 4)], gl_context.depth_renderbuffer((W, H)))
    view = View.from_pose(look_at((2.6, -2.9, 2.1), (0.0, 0.2, 0.9)), perspective(np.radians(55), W / H, 0.05, 50))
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

"""Assets and their loaders: the glTF files, the avatar's skin, the lab layout, scene description files."""

from __future__ import annotations

import numpy as np
import pytest

from assets.models import SENSOR_HEIGHT, SENSOR_SQUARE, SHELF_HEIGHTS, avatar_rest
from scene.description import DEFAULT_SCENE_FILE, load_description
from scene.gltf import load_gltf
from scene.lab import build_default_scene
from tracking import lab as layout
from tracking.errors import FormatError
from tracking.skeleton import BONES

ASSETS = DEFAULT_SCENE_FILE.parent.parent


def _meshes(root):
    return {n.name.split("/")[-1]: n for n in root.walk() if n.mesh is not None}


def test_avatar_gltf_has_a_kinect_v2_skin_with_bind_matrices_and_four_weights():
    asset = load_gltf(ASSETS / "models" / "avatar.glb")
    assert asset.rig is not None and asset.skinned_mesh is not None
    np.testing.assert_allclose(asset.rig.rest, avatar_rest(), atol=1e-6)  # rest pose from the inverse bind matrices
    mesh = asset.skinned_mesh
    assert mesh.joints.shape[1] == 4 and mesh.weights.shape[1] == 4
    np.testing.assert_allclose(mesh.weights.sum(axis=1), 1.0, atol=1e-5)
    assert mesh.joints.min() >= 0 and mesh.joints.max() < 25
    used = np.unique(mesh.joints[mesh.weights > 0.01])
    assert len(used) >= 18  # every segment of the body deforms
    assert mesh.material.texture is not None and mesh.material.texture.shape[0] >= 64


def test_lab_layout_sensors_shelf_and_textures():
    lab = load_gltf(ASSETS / "models" / "lab.glb")
    meshes = _meshes(lab.root)
    world = {k: n.mesh.positions @ n.world_pose[:3, :3].T + n.world_pose[:3, 3] for k, n in meshes.items()}
    dark = world["lab_dark"]
    for x in (-1, 1):
        for y in (-1, 1):
            corner = np.array([x, y]) * SENSOR_SQUARE / 2
            near = dark[np.linalg.norm(dark[:, :2] - corner, axis=1) < 0.2]
            assert near.size and abs(near[:, 2].max() - (SENSOR_HEIGHT + 0.0225)) < 0.01  # sensor body top at 1.85 m + half its height
    wood = world["lab_wood"]
    for h in SHELF_HEIGHTS:
        assert np.isclose(wood[:, 2], h, atol=1e-4).sum() >= 4  # a board's top face at each exercise height
    for s in layout.SUPPORTS:  # each table top / shelf board spans its tracking.lab footprint at its height
        top = wood[np.isclose(wood[:, 2], s.height, atol=1e-4) & s.contains(wood[:, :2], -1e-4)]
        np.testing.assert_allclose([top[:, 0].min(), top[:, 0].max(), top[:, 1].min(), top[:, 1].max()],
                                   [s.x_min, s.x_max, s.y_min, s.y_max], atol=1e-4)
    textured = [k for k, n in meshes.items() if n.mesh.material.texture is not None]
    assert {"lab_floor", "lab_wall", "lab_wood", "lab_metal"} <= set(textured)
    assert not meshes["lab_wall"].mesh.material.casts_shadow
    assert meshes["lab_glass"].mesh.material.base_color[3] < 1.0


def test_default_scene_has_lab_crate_avatar_light_and_operator_camera():
    lab = build_default_scene()
    assert lab.effector is not None and lab.avatar is not None
    assert lab.scene.lights() and "operator" in lab.cameras
    T = np.eye(4)
    T[:3, 3] = (0.1, 0.2, 1.0)
    lab.set_effector_pose(T)
    np.testing.assert_allclose(lab.effector.world_pose, T)
    cables = lab.cables.mesh.instances
    assert len(cables) == 8
    ends = cables[:, :3, 3] + cables[:, :3, 2]  # each cable runs from its winch to its anchor on the crate
    anchors = np.asarray(lab.description.effector.anchors) + T[:3, 3]
    np.testing.assert_allclose(ends, anchors, atol=1e-5)
    lab.set_effector_pose(None)
    assert not lab.effector.visible and not lab.cables.visible
    lab.set_skeleton(lab.avatar.rig.rest)
    np.testing.assert_allclose(lab.avatar.mesh.skin.matrices, np.tile(np.eye(4), (25, 1, 1)), atol=1e-6)
    lab.operator_mode()
    assert lab.fused_overlay.group.visible and len(lab.fused_overlay.bones.mesh.instances) == len(BONES)
    lab.headset_mode()
    assert not lab.fused_overlay.group.visible and lab.avatar.node.visible
    lab.set_raw_skeletons({"kinect_1": lab.avatar.rig.rest})
    assert lab.raw_color("kinect_1") != lab.raw_color("fused")


def test_scene_description_errors_name_the_file_and_key(tmp_path):
    good = DEFAULT_SCENE_FILE.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(good.replace("[scene]", "[scene]\ncolour = 1"))
    with pytest.raises(FormatError, match="colour"):
        load_description(bad)
    bad.write_text("[[model]]\nname = 'x'\nfile = 'missing.glb'\n")
    with pytest.raises(FormatError, match="does not exist"):
        load_description(bad)
    bad.write_text(good.replace('radius = 0.003', 'radius = 0.003\nwinches = [[0, 0]]').replace('winches = [[-1.066', 'old_winches = [[-1.066', 1))
    with pytest.raises(FormatError):
        load_description(bad)
    bad.write_text("not toml [")
    with pytest.raises(FormatError, match="not valid TOML"):
        load_description(bad)
    with pytest.raises(FormatError):
        load_gltf(tmp_path / "nothing.glb")
    junk = tmp_path / "junk.glb"
    junk.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(FormatError):
        load_gltf(junk)


def test_a_clinic_can_swap_the_environment_with_a_description_file(tmp_path):
    models = (ASSETS / "models").resolve()
    alt = tmp_path / "workplace.toml"
    alt.write_text(f"""
[scene]
name = "workplace"
[[light]]
direction = [0.0, 0.5, -1.0]
[[model]]
name = "room"
file = "{models / 'lab.glb'}"
yaw_deg = 90.0
[effector]
name = "box"
file = "{models / 'crate.glb'}"
""")
    lab = build_default_scene(alt)
    assert lab.scene.name == "workplace" and lab.avatar is None
    room = lab.scene["room"]
    np.testing.assert_allclose(room.world_pose[:3, 0], [0, 1, 0], atol=1e-12)


def test_avatar_joint_nodes_follow_the_kinect_parent_tree():
    import pygltflib

    from tracking.skeleton import JOINT_NAMES, PARENT

    doc = pygltflib.GLTF2().load(str(ASSETS / "models" / "avatar.glb"))
    parent_of = {c: doc.nodes[i].name for i, n in enumerate(doc.nodes) for c in (doc.nodes[k].name for k in n.children or [])}
    for j, name in enumerate(JOINT_NAMES):
        expected = JOINT_NAMES[PARENT[j]] if PARENT[j] >= 0 else "lab_to_gltf_axes"
        assert parent_of[name] == expected
    skin = doc.skins[0]
    assert sorted(doc.nodes[k].name for k in skin.joints) == sorted(JOINT_NAMES)


def test_default_scene_description_agrees_with_tracking_lab():
    d = load_description(DEFAULT_SCENE_FILE)
    spot = layout.CRATE_SPOTS["table_front"]
    np.testing.assert_allclose(d.effector.position, spot.handle_point, atol=1e-6)   # resting on the table
    assert d.effector.yaw_deg == pytest.approx(spot.yaw_deg)
    np.testing.assert_allclose(sorted(map(tuple, d.effector.anchors)), sorted(map(tuple, layout.crate_anchors())), atol=1e-6)
    np.testing.assert_allclose(sorted(map(tuple, d.cables.winches)), sorted(map(tuple, layout.winch_exits())), atol=1e-3)


def test_crate_handles_are_on_its_y_axis_at_the_origin_height():
    crate = load_gltf(ASSETS / "models" / "crate.glb")
    meshes = _meshes(crate.root)
    handle = meshes["crate_handle"]
    p = handle.mesh.positions @ handle.world_pose[:3, :3].T + handle.world_pose[:3, 3]
    assert abs(np.abs(p[:, 1]).max() - (layout.HANDLE_HALF_SPACING + 0.014)) < 2e-3   # bars (radius 14 mm) at y = ±0.17 m
    assert abs(p[:, 2].mean()) < 0.005
    body = meshes["crate_crate"]
    b = body.mesh.positions @ body.world_pose[:3, :3].T + body.world_pose[:3, 3]
    assert b[:, 2].min() == pytest.approx(-layout.HANDLE_HEIGHT, abs=1e-4)   # the bottom is HANDLE_HEIGHT below the handles

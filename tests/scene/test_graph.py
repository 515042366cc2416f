"""Scene graph: cached world poses, invalidation through the public setter, named lookup, tree edits."""

from __future__ import annotations

import numpy as np
import pytest

from scene.components import Material, Mesh
from scene.graph import Node, Scene
from scene.primitives import box, to_mesh
from tests.tolerances import TOL
from tracking.errors import FormatError


def _pose(t, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    p = np.eye(4)
    p[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    p[:3, 3] = t
    return p


def test_world_pose_composes_parents_and_updates_after_set_pose():
    scene = Scene()
    a = scene.add(Node("a", _pose((1, 0, 0), np.pi / 2)))
    b = a.add(Node("b", _pose((1, 0, 0))))
    c = b.add(Node("c", _pose((0, 0, 2))))
    np.testing.assert_allclose(c.world_pose[:3, 3], [1, 1, 2], atol=TOL.exact)
    cached = c.world_pose
    assert c.world_pose is cached  # cached until something above changes
    a.set_pose(_pose((0, 0, 1)))
    assert c.world_pose is not cached
    np.testing.assert_allclose(c.world_pose[:3, 3], [1, 0, 3], atol=TOL.exact)
    b.set_translation((0, 5, 0))
    np.testing.assert_allclose(c.world_pose[:3, 3], [0, 5, 3], atol=TOL.exact)


def test_pose_is_read_only_so_changes_go_through_set_pose():
    n = Node("n")
    with pytest.raises(ValueError):
        n.pose[0, 3] = 1.0
    with pytest.raises(ValueError):
        n.world_pose[0, 3] = 1.0


def test_named_lookup_duplicates_cycles_and_removal():
    scene = Scene()
    g = scene.add(Node("group"))
    g.add(Node("leaf"))
    assert scene["leaf"].parent is g
    with pytest.raises(FormatError):
        scene.add(Node("leaf"))
    loose = Node("loose")
    child = loose.add(Node("child"))
    with pytest.raises(FormatError):
        child.add(loose)  # a node under its own descendant would make a cycle
    with pytest.raises(FormatError):
        g.add(scene["leaf"])  # already has a parent
    g.remove(scene["leaf"])
    assert "leaf" not in scene
    with pytest.raises(KeyError):
        scene["leaf"]


def test_bad_pose_and_mesh_inputs_raise_format_errors():
    with pytest.raises(FormatError):
        Node("x", np.eye(3))
    with pytest.raises(FormatError):
        Node("x", np.full((4, 4), np.nan))
    with pytest.raises(FormatError):
        Mesh(np.zeros((3, 3)), [[0, 1, 5]])
    with pytest.raises(FormatError):
        Material(texture=np.zeros((4, 4, 3), np.float32))


def test_bounds_follow_visibility_and_poses():
    scene = Scene()
    n = scene.add(Node("cube", _pose((2, 0, 0)), mesh=to_mesh(box((1, 1, 1)))))
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, [1.5, -0.5, -0.5])
    np.testing.assert_allclose(hi, [2.5, 0.5, 0.5])
    n.visible = False
    assert scene.mesh_nodes() == []

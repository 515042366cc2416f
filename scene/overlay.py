"""Skeletons drawn as joints and bones (operator view): instanced spheres and cylinders, one node pair per skeleton.

``SkeletonOverlay.update`` takes (25, 3) joint positions in lab world (Z up,
metres) and a validity mask and rewrites the instance matrices; missing
joints and the bones touching them are simply not drawn.  The fused skeleton
is drawn in one colour, each sensor's raw skeleton in its own.
"""

from __future__ import annotations

import numpy as np

from scene.components import Material
from scene.graph import Node, Scene
from scene.overlay_kernel import segments_kernel, skeleton_kernel
from scene.primitives import cylinder, sphere, to_mesh
from tracking.skeleton import BONE_CHILDREN, BONE_PARENTS, N_JOINTS

#: Colours (linear RGBA) given to raw per-sensor skeletons in order.
SENSOR_COLORS = ((0.95, 0.30, 0.25, 1.0), (0.25, 0.80, 0.30, 1.0), (0.25, 0.45, 0.95, 1.0), (0.95, 0.80, 0.20, 1.0),
                 (0.80, 0.35, 0.90, 1.0), (0.20, 0.85, 0.85, 1.0))
FUSED_COLOR = (1.0, 1.0, 1.0, 1.0)


_PARENTS, _CHILDREN = BONE_PARENTS, BONE_CHILDREN
_PARENTS_I, _CHILDREN_I = np.ascontiguousarray(BONE_PARENTS, dtype=np.int64), np.ascontiguousarray(BONE_CHILDREN, dtype=np.int64)


def segment_matrices(starts: np.ndarray, vectors: np.ndarray, lengths: np.ndarray, radius: float) -> np.ndarray:
    """(K, 4, 4) instance matrices mapping the unit cylinder (z from 0 to 1, radius 1) onto segments.

    starts, vectors : (K, 3) world m; lengths : (K,) m (the vectors' norms); radius : m.  The compiled kernel of
    ``scene.overlay_kernel`` when numba is present (same arithmetic), else ``segment_matrices_reference``.
    """
    if segments_kernel is None:  # pragma: no cover
        return segment_matrices_reference(starts, vectors, lengths, radius)
    return segments_kernel(np.ascontiguousarray(starts, dtype=np.float64), np.ascontiguousarray(vectors, dtype=np.float64),
                           np.ascontiguousarray(lengths, dtype=np.float64), float(radius))


def segment_matrices_reference(starts: np.ndarray, vectors: np.ndarray, lengths: np.ndarray, radius: float) -> np.ndarray:
    """``segment_matrices`` in numpy (the reference the compiled kernel is tested against)."""
    z = vectors / np.maximum(lengths, 1e-12)[:, None]
    helper = np.where((np.abs(z[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    x = _cross_rows(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = _cross_rows(z, x)
    m = np.zeros((len(z), 4, 4))
    m[:, :3, 0], m[:, :3, 1], m[:, :3, 2], m[:, :3, 3] = x * radius, y * radius, z * lengths[:, None], starts
    m[:, 3, 3] = 1.0
    return m


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (K, 3) arrays (np.cross's axis handling costs more than the maths here)."""
    out = np.zeros_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def skeleton_matrices(positions: np.ndarray, valid: np.ndarray | None, joint_radius: float, bone_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Instance matrices of one skeleton: (J, 4, 4) joint spheres and (K, 4, 4) bone cylinders.

    positions : (25, 3) world m (NaN rows and rows with ``valid`` False are left out, with the bones touching them)
    joint_radius, bone_radius : metres.  Compiled (``scene.overlay_kernel``) when numba is present, else
    ``skeleton_matrices_reference``; the two agree exactly (tests).
    """
    if skeleton_kernel is None:  # pragma: no cover
        return skeleton_matrices_reference(positions, valid, joint_radius, bone_radius)
    p = np.ascontiguousarray(positions, dtype=np.float64)
    ok = np.ones(len(p), bool) if valid is None else np.ascontiguousarray(valid, dtype=bool)
    return skeleton_kernel(p, ok, _PARENTS_I, _CHILDREN_I, float(joint_radius), float(bone_radius))


def skeleton_matrices_reference(positions: np.ndarray, valid: np.ndarray | None, joint_radius: float,
                                bone_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """``skeleton_matrices`` in numpy (the reference the compiled kernel is tested against)."""
    p = np.asarray(positions, dtype=np.float64)
    ok = np.isfinite(p).all(axis=1) if valid is None else (np.asarray(valid, bool) & np.isfinite(p).all(axis=1))
    j = np.flatnonzero(ok)
    m = np.tile(np.eye(4), (len(j), 1, 1))
    m[:, :3, :3] *= joint_radius
    m[:, :3, 3] = p[j]
    a, b = _PARENTS, _CHILDREN
    seg = p[b] - p[a]
    length = np.linalg.norm(seg, axis=1)
    keep = ok[a] & ok[b] & (length > 1e-6)
    return m, segment_matrices_reference(p[a][keep], seg[keep], length[keep], bone_radius)


def _overlay_nodes(name: str, color) -> tuple[Node, Node, Node]:
    """Group node with an instanced unit-sphere node (joints) and an instanced unit-cylinder node (bones)."""
    group = Node(name)
    joints = group.add(Node(f"{name}_joints", mesh=to_mesh(sphere(1.0, 8, 12), Material(f"{name}_joint", tuple(color), roughness=0.4))))
    bones = group.add(Node(f"{name}_bones", mesh=to_mesh(cylinder(1.0, 1.0, 10, caps=False), Material(f"{name}_bone", tuple(color), roughness=0.5))))
    return group, joints, bones


class SkeletonOverlay:
    """Two instanced nodes (``<name>_joints``, ``<name>_bones``) under a group node ``name``.

    joint_radius, bone_radius : metres
    """

    def __init__(self, name: str, color=FUSED_COLOR, joint_radius: float = 0.025, bone_radius: float = 0.012) -> None:
        self.name = name
        self.color = tuple(color)
        self.joint_radius, self.bone_radius = joint_radius, bone_radius
        self.group, self.joints, self.bones = _overlay_nodes(name, self.color)
        self.update(np.full((N_JOINTS, 3), np.nan))

    def attach(self, scene: Scene) -> SkeletonOverlay:
        scene.add(self.group)
        return self

    def update(self, positions: np.ndarray, valid: np.ndarray | None = None) -> None:
        """Place joints and bones at (25, 3) world positions, metres (NaN / invalid rows hidden)."""
        joints, bones = skeleton_matrices(positions, valid, self.joint_radius, self.bone_radius)
        self.joints.mesh.set_instances(joints)
        self.bones.mesh.set_instances(bones)
        self.group.visible = bool(len(joints))


class SkeletonBatch:
    """Any number of skeletons, each in its own colour, drawn as two instanced nodes: every joint of every
    skeleton in one draw call, every bone in another (the sensors' raw skeletons in the operator view).

    ``set`` and ``remove`` only record the skeletons; ``refresh`` rebuilds the instances (once per change), so a
    batch that is not drawn this frame costs nothing.  joint_radius, bone_radius : metres
    """

    def __init__(self, name: str, joint_radius: float = 0.018, bone_radius: float = 0.007) -> None:
        self.name = name
        self.joint_radius, self.bone_radius = joint_radius, bone_radius
        self.group, self.joints, self.bones = _overlay_nodes(name, FUSED_COLOR)
        self._skeletons: dict[str, tuple[tuple, np.ndarray, np.ndarray | None]] = {}
        self._dirty = True
        self.refresh()

    def attach(self, scene: Scene) -> SkeletonBatch:
        scene.add(self.group)
        return self

    def set(self, name: str, positions: np.ndarray, color, valid: np.ndarray | None = None) -> None:
        """Skeleton ``name`` at (25, 3) world positions, metres (NaN / invalid rows hidden), RGBA ``color``."""
        self._skeletons[name] = (tuple(color), np.array(positions, dtype=np.float64), None if valid is None else np.array(valid, bool))
        self._dirty = True

    def remove(self, name: str) -> None:
        if self._skeletons.pop(name, None) is not None:
            self._dirty = True

    @property
    def names(self) -> list[str]:
        return list(self._skeletons)

    @property
    def empty(self) -> bool:
        """No joint to draw (after ``refresh``)."""
        return self.joints.mesh.instances is None or not len(self.joints.mesh.instances)

    def refresh(self) -> None:
        """Rebuild the instance matrices and colours from the recorded skeletons (nothing to do when unchanged)."""
        if not self._dirty:
            return
        joint_parts, bone_parts, joint_colors, bone_colors = [np.zeros((0, 4, 4))], [np.zeros((0, 4, 4))], [np.zeros((0, 4))], [np.zeros((0, 4))]
        for color, positions, valid in self._skeletons.values():
            joints, bones = skeleton_matrices(positions, valid, self.joint_radius, self.bone_radius)
            joint_parts.append(joints)
            bone_parts.append(bones)
            joint_colors.append(np.tile(np.asarray(color, dtype=np.float32), (len(joints), 1)))
            bone_colors.append(np.tile(np.asarray(color, dtype=np.float32), (len(bones), 1)))
        self.joints.mesh.set_instances(np.concatenate(joint_parts), np.concatenate(joint_colors))
        self.bones.mesh.set_instances(np.concatenate(bone_parts), np.concatenate(bone_colors))
        self._dirty = False

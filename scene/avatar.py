"""The patient's avatar: a skinned mesh posed from the fused skeleton every frame (thesis §2.4.4).

``Avatar`` binds a ``Rig`` (rest skeleton of the glTF skin) to its skinned
mesh and turns fused joint positions (lab world W, Z up, metres) into the
skinning matrices the vertex shader blends (``scene.skinning``).  Bone
lengths come from the subject's calibration (``tracking.fusion.bones.BoneLengths``
or a plain (24,) array in ``BONES`` order); the rig's own lengths are used
until one is given.  When a joint goes missing its last rotation is held.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from scene.components import Mesh
from scene.graph import Node
from scene.skinning import Rig, SkeletonPose, rest_pose, solve_pose
from tracking.errors import FormatError
from tracking.skeleton import BONES


def as_bone_array(bones: Any) -> np.ndarray | None:
    """(24,) float metres from a BoneLengths (``.lengths``), an array, or None."""
    if bones is None:
        return None
    arr = np.asarray(getattr(bones, "lengths", bones), dtype=np.float64).reshape(-1)
    if arr.shape != (len(BONES),):
        raise FormatError(f"bone lengths must hold {len(BONES)} values in BONES order, got {arr.shape[0]}")
    return arr


class Avatar:
    """A skinned avatar in the scene.

    rig : Rig — rest skeleton (Kinect joint order)
    mesh : Mesh — its skinned mesh (``mesh.skin`` receives the matrices)
    node : Node — the scene node carrying the mesh (identity pose: skinning matrices place it in world)
    """

    def __init__(self, rig: Rig, mesh: Mesh, node: Node, bones: Any = None) -> None:
        if mesh.skin is None:
            raise FormatError(f"mesh {mesh.name!r} is not skinned")
        self.rig, self.mesh, self.node = rig, mesh, node
        self.bones = as_bone_array(bones)
        self.pose: SkeletonPose = rest_pose(rig)
        self._has_pose = False
        # one solve now, so the compiled kernel is loaded (or compiled, on a fresh clone) while the scene is built,
        # not during the first frame of a session
        solve_pose(rig, rig.rest)

    def set_bone_lengths(self, bones: Any) -> None:
        """Calibrated lengths (BoneLengths or (24,) metres, NaN = keep the rig's)."""
        self.bones = as_bone_array(bones)

    def update(self, positions: np.ndarray, valid: np.ndarray | None = None, coasting: np.ndarray | None = None) -> SkeletonPose:
        """Pose the avatar from (25, 3) fused joint positions, world m; missing joints hold their last rotation."""
        self.pose = solve_pose(self.rig, positions, valid, coasting=coasting, bone_lengths=self.bones,
                               previous=self.pose if self._has_pose else None)
        self._has_pose = True
        self.mesh.skin.set_matrices(self.pose.matrices, self._bounds(self.pose.joints))
        return self.pose

    #: The mesh reaches this far beyond its joints (head, hands, feet, flesh), metres.
    BOUNDS_MARGIN_M = 0.25

    def _bounds(self, joints: np.ndarray) -> np.ndarray:
        return np.stack([joints.min(axis=0) - self.BOUNDS_MARGIN_M, joints.max(axis=0) + self.BOUNDS_MARGIN_M])

    def update_from_fused(self, fused: Any) -> SkeletonPose:
        """Pose from a ``FusedSkeleton`` (``positions`` (25, 3), optional ``coasting`` (25,))."""
        return self.update(fused.positions, None, getattr(fused, "coasting", None))

    def reset(self) -> None:
        """Back to the rest pose (and forget the held rotations)."""
        self.pose = rest_pose(self.rig)
        self._has_pose = False
        self.mesh.skin.set_matrices(self.pose.matrices, self._bounds(self.rig.rest))

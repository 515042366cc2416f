"""Attachments carried by scene nodes: Mesh, Material, Light, Camera and Skin.

Pure numpy.  Mesh arrays are in the node's own frame (metres); directions of
lights and cameras come from their node's world pose.  Cameras follow the
OpenGL convention in their node frame: x right, y up, looking down −z.
Every attachment has a ``version`` counter the renderer compares against its
GPU copy, so changing data through the public setters re-uploads it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from tracking.errors import FormatError

_IDS = itertools.count(1)


@dataclass(eq=False)
class Material:
    """Surface appearance (Blinn-Phong driven by PBR-style parameters).

    base_color : (4,) float — linear RGBA 0–1, multiplied with the texture
    texture : (H, W, 3|4) uint8 or None — sRGB image, row 0 at the top (as PNG files store it)
    roughness : float 0–1 — 0 mirror-like, 1 matte (sets the specular exponent)
    metalness : float 0–1 — tints the highlight with the base colour
    emissive : (3,) float — added unlit, linear RGB
    double_sided : bool — no back-face culling
    unlit : bool — skip lighting (skeleton overlays, markers)
    casts_shadow : bool — drawn into the shadow map (off for walls and ceiling, so the sun reaches the room)
    """

    name: str = "material"
    base_color: tuple = (0.8, 0.8, 0.8, 1.0)
    texture: np.ndarray | None = None
    roughness: float = 0.6
    metalness: float = 0.0
    emissive: tuple = (0.0, 0.0, 0.0)
    double_sided: bool = False
    unlit: bool = False
    casts_shadow: bool = True
    uid: int = field(default_factory=lambda: next(_IDS))

    def __post_init__(self) -> None:
        if self.texture is not None:
            tex = np.asarray(self.texture)
            if tex.dtype != np.uint8 or tex.ndim != 3 or tex.shape[2] not in (3, 4):
                raise FormatError(f"texture of material {self.name!r} must be (H, W, 3|4) uint8, got {tex.dtype} {tex.shape}")
            self.texture = tex

    @property
    def shininess(self) -> float:
        """Blinn-Phong exponent from roughness: 2/α² − 2 with α = roughness² (clamped)."""
        alpha = max(self.roughness, 0.05) ** 2
        return float(min(2.0 / alpha**2 - 2.0, 512.0))


class Mesh:
    """Indexed triangle (or line) geometry with one material.

    positions : (N, 3) float — node frame, metres
    normals : (N, 3) float — unit; computed from faces when None
    uvs : (N, 2) float — texture coordinates, v up (glTF's v is flipped on load)
    indices : (M, 3) int triangles (or (M, 2) lines when ``mode == 'lines'``)
    joints : (N, 4) int and weights : (N, 4) float — skinning (≤ 4 influences, rows sum to 1)
    instances : (K, 4, 4) float or None — draw once per matrix (node frame ← instance frame)
    instance_colors : (K, 4) float or None — per-instance RGBA replacing the base colour
    """

    def __init__(self, positions, indices, normals=None, uvs=None, material: Material | None = None, *,
                 joints=None, weights=None, name: str = "mesh", mode: str = "triangles") -> None:
        self.name = name
        self.mode = mode
        self.uid = next(_IDS)
        self.version = 0
        self.instance_version = 0
        pos = np.ascontiguousarray(positions, dtype=np.float32)
        idx = np.ascontiguousarray(indices, dtype=np.uint32)
        width = 2 if mode == "lines" else 3
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise FormatError(f"mesh {name!r}: positions must be (N, 3), got {pos.shape}")
        if idx.ndim != 2 or idx.shape[1] != width:
            raise FormatError(f"mesh {name!r}: indices must be (M, {width}), got {idx.shape}")
        if idx.size and idx.max() >= len(pos):
            raise FormatError(f"mesh {name!r}: index {int(idx.max())} out of range for {len(pos)} vertices")
        self.positions = pos
        self.indices = idx
        self.normals = np.ascontiguousarray(normals, dtype=np.float32) if normals is not None else vertex_normals(pos, idx)
        self.uvs = np.ascontiguousarray(uvs, dtype=np.float32) if uvs is not None else np.zeros((len(pos), 2), np.float32)
        if self.normals.shape != pos.shape or self.uvs.shape != (len(pos), 2):
            raise FormatError(f"mesh {name!r}: normals/uvs do not match {len(pos)} vertices")
        self.joints = None if joints is None else np.ascontiguousarray(joints, dtype=np.float32)
        self.weights = None if weights is None else np.ascontiguousarray(weights, dtype=np.float32)
        if (self.joints is None) != (self.weights is None):
            raise FormatError(f"mesh {name!r}: joints and weights go together")
        if self.joints is not None and (self.joints.shape != (len(pos), 4) or self.weights.shape != (len(pos), 4)):
            raise FormatError(f"mesh {name!r}: joints/weights must be (N, 4)")
        self.material = material or Material()
        self.skin: Skin | None = None
        self.instances: np.ndarray | None = None
        self.instance_colors: np.ndarray | None = None
        self.bounds = np.stack([pos.min(axis=0), pos.max(axis=0)]).astype(np.float64) if len(pos) else np.zeros((2, 3))
        self._corners: np.ndarray | None = None  # the 8 corners of ``bounds``, for instanced boxes

    @property
    def skinned(self) -> bool:
        return self.skin is not None and self.joints is not None

    def set_instances(self, matrices: np.ndarray, colors: np.ndarray | None = None) -> None:
        """Draw the mesh once per (K, 4, 4) matrix (instance → node frame), optionally with (K, 4) colours."""
        m = np.ascontiguousarray(matrices, dtype=np.float32).reshape(-1, 4, 4)
        self.instances = m
        self.instance_colors = None if colors is None else np.ascontiguousarray(colors, dtype=np.float32).reshape(-1, 4)
        self.instance_version += 1

    def world_bounds(self, world_pose: np.ndarray) -> np.ndarray:
        """(2, 3) float — AABB in world of this mesh placed at ``world_pose`` (instances included)."""
        if self.instances is not None and not len(self.instances):
            return np.stack([world_pose[:3, 3], world_pose[:3, 3]])
        if self.skinned:
            if self.skin.bounds is not None:  # the posed skeleton's box (node frame), set with the matrices
                return moved_box(self.skin.bounds, world_pose)
            return moved_box(self.bounds, world_pose, self.skin.bound_padding)
        if self.instances is None:
            return moved_box(self.bounds, world_pose)
        if self._corners is None:
            self._corners = box_corners(*self.bounds)
        # every instance's box at once: (K, 8, 3); a node at the origin (cables, overlays) needs no product
        poses = self.instances.astype(np.float64)
        if world_pose.tobytes() != _IDENTITY_BYTES:
            poses = world_pose @ poses
        pts = (self._corners @ poses[:, :3, :3].transpose(0, 2, 1) + poses[:, None, :3, 3]).reshape(-1, 3)
        return np.array((pts.min(axis=0), pts.max(axis=0)))


def moved_box(box: np.ndarray, pose: np.ndarray, pad: float = 0.0) -> np.ndarray:
    """(2, 3) float AABB of the box ``box`` (2, 3: min, max; node frame) moved by ``pose`` (4, 4 ``T_world_node``), grown by ``pad``.

    Per world axis i: t_i + Σ_j min(R_ij·lo_j, R_ij·hi_j) (max for the top), the extreme of the eight moved
    corners without forming them; exact for axis-aligned poses.  Plain floats: a few dozen operations cost less
    than the numpy calls that would do them (this runs for every moving node, every frame).
    """
    (l0, l1, l2), (h0, h1, h2) = box.tolist()
    lo, hi = [], []
    for r0, r1, r2, t in pose[:3].tolist():
        a0, b0, a1, b1, a2, b2 = r0 * l0, r0 * h0, r1 * l1, r1 * h1, r2 * l2, r2 * h2
        if a0 > b0:
            a0, b0 = b0, a0
        if a1 > b1:
            a1, b1 = b1, a1
        if a2 > b2:
            a2, b2 = b2, a2
        lo.append(a0 + a1 + a2 + t - pad)
        hi.append(b0 + b1 + b2 + t + pad)
    return np.array((lo, hi))


_IDENTITY_BYTES = np.eye(4).tobytes()

#: Which of (min, max) each of a box's 8 corners takes per axis.
_CORNER_MAX = np.array([[x, y, z] for x in (False, True) for y in (False, True) for z in (False, True)])


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(8, 3) float corners of the axis-aligned box from ``lo`` to ``hi`` (3,)."""
    return np.where(_CORNER_MAX, np.asarray(hi, dtype=np.float64), np.asarray(lo, dtype=np.float64))


class Skin:
    """Skinning matrices of a skinned mesh, set each frame by ``scene.avatar``.

    matrices : (J, 4, 4) float — joint j maps rest-pose mesh coordinates to the posed mesh, node frame
    bounds : (2, 3) float or None — box of the posed mesh (node frame, metres) for culling
    bound_padding : float — metres added to the rest AABB for culling while ``bounds`` is unknown
    """

    def __init__(self, n_joints: int, bound_padding: float = 1.0) -> None:
        self.matrices = np.tile(np.eye(4, dtype=np.float32), (n_joints, 1, 1))
        self.version = 0
        self.bound_padding = bound_padding
        self.bounds: np.ndarray | None = None

    def set_matrices(self, matrices: np.ndarray, bounds: np.ndarray | None = None) -> None:
        """New skinning matrices (J, 4, 4) and, when known, the posed mesh's box (2, 3) node frame."""
        m = np.ascontiguousarray(matrices, dtype=np.float32)
        if m.shape != self.matrices.shape:
            raise FormatError(f"skin expects {self.matrices.shape} matrices, got {m.shape}")
        self.matrices = m
        self.bounds = None if bounds is None else np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        self.version += 1


@dataclass(eq=False)
class Light:
    """A directional light shining along its node's −z axis (the one that casts shadows).

    color : (3,) float — linear RGB; intensity multiplies it
    shadow_extent : float — half-size of the square the shadow map covers, metres (0 = fit the scene)
    """

    color: tuple = (1.0, 0.97, 0.92)
    intensity: float = 1.0
    cast_shadows: bool = True
    shadow_extent: float = 0.0


@dataclass(eq=False)
class Camera:
    """A perspective camera looking down its node's −z axis (x right, y up).

    yfov : float — vertical field of view, radians (used when ``tangents`` is None)
    tangents : (left, right, down, up) float or None — tan of the half-angles, for asymmetric frusta
    znear, zfar : float — clip distances, metres
    aspect : float or None — width/height; None takes the target's
    """

    yfov: float = np.radians(60.0)
    znear: float = 0.05
    zfar: float = 50.0
    aspect: float | None = None
    tangents: tuple | None = None


def vertex_normals(positions: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """(N, 3) float32 area-weighted vertex normals of a triangle mesh (zeros for line meshes)."""
    n = np.zeros_like(positions, dtype=np.float64)
    if indices.shape[1] != 3 or not len(indices):
        return n.astype(np.float32)
    p = positions.astype(np.float64)
    a, b, c = (p[indices[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    for k in range(3):
        np.add.at(n, indices[:, k], face)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(length > 0, length, 1.0)).astype(np.float32)

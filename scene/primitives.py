"""Mesh primitives with normals and texture coordinates: boxes, cylinders, spheres, planes.

Pure numpy; each returns a ``Geometry`` (positions, normals, uvs, indices) in
its own frame, metres.  Used by the asset builder, the skeleton overlay and
the tests.  trimesh has boxes and cylinders too, but without per-face UVs and
split normals, which textured flat-shaded boxes need.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Geometry:
    """Triangle geometry: positions (N, 3), normals (N, 3), uvs (N, 2), indices (M, 3) int."""

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    indices: np.ndarray

    def transformed(self, pose: np.ndarray) -> Geometry:
        """The geometry moved by a (4, 4) rigid pose (positions and normals)."""
        r, t = pose[:3, :3], pose[:3, 3]
        return Geometry(self.positions @ r.T + t, self.normals @ r.T, self.uvs, self.indices)


def merge(parts: list[Geometry]) -> Geometry:
    """One geometry holding every part (indices re-based)."""
    offsets = np.cumsum([0] + [len(p.positions) for p in parts[:-1]])
    return Geometry(np.concatenate([p.positions for p in parts]), np.concatenate([p.normals for p in parts]),
                    np.concatenate([p.uvs for p in parts]), np.concatenate([p.indices + o for p, o in zip(parts, offsets)]))


def box(size=(1.0, 1.0, 1.0), centre=(0.0, 0.0, 0.0), uv_scale: float | None = None) -> Geometry:
    """Axis-aligned box, 24 vertices (flat normals).

    uv_scale : texture repeats per metre (world-scaled UVs, so wood grain keeps its size); None → 0–1 per face
    """
    sx, sy, sz = (np.asarray(size, dtype=np.float64) / 2)
    c = np.asarray(centre, dtype=np.float64)
    pos, nrm, uvs, idx = [], [], [], []
    # (normal axis, sign, u axis, v axis)
    faces = [(0, 1, 1, 2), (0, -1, 1, 2), (1, 1, 0, 2), (1, -1, 0, 2), (2, 1, 0, 1), (2, -1, 0, 1)]
    half = np.array([sx, sy, sz])
    for axis, sign, ua, va in faces:
        n = np.zeros(3)
        n[axis] = sign
        base = len(pos)
        for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = np.zeros(3)
            p[axis] = sign * half[axis]
            p[ua] = du * half[ua] * (sign if axis != 1 else -sign)
            p[va] = dv * half[va]
            pos.append(p + c)
            nrm.append(n)
            if uv_scale is None:
                uvs.append(((du + 1) / 2, (dv + 1) / 2))
            else:
                uvs.append(((du * half[ua] + half[ua]) * uv_scale, (dv * half[va] + half[va]) * uv_scale))
        idx += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    g = Geometry(np.array(pos), np.array(nrm), np.array(uvs), np.array(idx))
    return _fix_winding(g)


def _fix_winding(g: Geometry) -> Geometry:
    """Flip triangles whose winding disagrees with their normals (counter-clockwise = front)."""
    p = g.positions
    a, b, c = (p[g.indices[:, k]] for k in range(3))
    face_n = np.cross(b - a, c - a)
    wrong = (face_n * g.normals[g.indices[:, 0]]).sum(axis=1) < 0
    idx = g.indices.copy()
    idx[wrong] = idx[wrong][:, [0, 2, 1]]
    return Geometry(g.positions, g.normals, g.uvs, idx)


def cylinder(radius: float, height: float, segments: int = 16, caps: bool = True, radius_top: float | None = None) -> Geometry:
    """Cylinder (or cone frustum) along +z from z = 0 to z = height; u around, v along."""
    rt = radius if radius_top is None else radius_top
    a = np.linspace(0, 2 * np.pi, segments + 1)
    ca, sa = np.cos(a), np.sin(a)
    slope = (radius - rt) / height
    n_side = np.stack([ca, sa, np.full_like(a, slope)], axis=1)
    n_side /= np.linalg.norm(n_side, axis=1, keepdims=True)
    bottom = np.stack([radius * ca, radius * sa, np.zeros_like(a)], axis=1)
    top = np.stack([rt * ca, rt * sa, np.full_like(a, height)], axis=1)
    pos = np.concatenate([bottom, top])
    nrm = np.concatenate([n_side, n_side])
    u = a / (2 * np.pi)
    uvs = np.concatenate([np.stack([u, np.zeros_like(u)], 1), np.stack([u, np.ones_like(u)], 1)])
    n = segments + 1
    i = np.arange(segments)
    idx = np.concatenate([np.stack([i, i + 1, i + n + 1], 1), np.stack([i, i + n + 1, i + n], 1)])
    parts = [Geometry(pos, nrm, uvs, idx)]
    if caps:
        for z, r, sign in ((0.0, radius, -1.0), (height, rt, 1.0)):
            ring = np.stack([r * ca[:-1], r * sa[:-1], np.full(segments, z)], 1)
            cp = np.concatenate([[[0, 0, z]], ring])
            cn = np.tile([0, 0, sign], (segments + 1, 1))
            cu = np.concatenate([[[0.5, 0.5]], np.stack([0.5 + 0.5 * ca[:-1], 0.5 + 0.5 * sa[:-1]], 1)])
            j = np.arange(segments)
            tri = np.stack([np.zeros(segments, int), 1 + j, 1 + (j + 1) % segments], 1)
            parts.append(Geometry(cp, cn.astype(float), cu, tri))
    return _fix_winding(merge(parts))


def sphere(radius: float, rings: int = 12, segments: int = 16) -> Geometry:
    """UV sphere centred at the origin."""
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    uv = np.stack([p / (2 * np.pi), 1 - t / np.pi], axis=-1).reshape(-1, 2)
    cols = segments + 1
    r, s = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = (r * cols + s).ravel()
    idx = np.concatenate([np.stack([a, a + cols, a + cols + 1], 1), np.stack([a, a + cols + 1, a + 1], 1)])
    # drop degenerate triangles at the poles
    pos = n * radius
    tri = pos[idx]
    keep = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 1e-12
    return _fix_winding(Geometry(pos, n, uv, idx[keep]))


def plane(size=(1.0, 1.0), uv_scale: float | None = None) -> Geometry:
    """Rectangle in z = 0 facing +z, centred on the origin."""
    sx, sy = size[0] / 2, size[1] / 2
    pos = np.array([[-sx, -sy, 0], [sx, -sy, 0], [sx, sy, 0], [-sx, sy, 0]], dtype=float)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    if uv_scale is not None:
        uv = uv * np.array([size[0], size[1]]) * uv_scale
    return Geometry(pos, np.tile([0.0, 0.0, 1.0], (4, 1)), uv, np.array([[0, 1, 2], [0, 2, 3]]))


def segment_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4, 4) pose whose +z runs from point a to point b (length not applied)."""
    a = np.asarray(a, dtype=np.float64)
    d = np.asarray(b, dtype=np.float64) - a
    z = d / max(np.linalg.norm(d), 1e-12)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, np.cross(z, x), z, a
    return pose


def to_mesh(g: Geometry, material=None, name: str = "mesh"):
    """A scene ``Mesh`` from a Geometry (float32 arrays)."""
    from scene.components import Mesh

    return Mesh(g.positions, g.indices, g.normals, g.uvs, material, name=name)

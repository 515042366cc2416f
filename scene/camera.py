"""Camera maths: view and projection matrices, look-at poses, frustum planes, projection of points.

Pure numpy.  Camera frames follow OpenGL: x right, y up, z backwards (the
camera looks down −z); clip space is OpenGL's (−1…1 in x, y and z).  World W
is Z up, metres.  A ``View`` is what the renderer needs to draw one image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from scene.components import Camera


@dataclass(frozen=True, eq=False)
class View:
    """One image's camera.

    view : (4, 4) float — ``T_camera_world`` (OpenGL camera axes), metres
    projection : (4, 4) float — camera → clip (OpenGL)
    position : (3,) float — camera centre in world, metres
    """

    view: np.ndarray
    projection: np.ndarray
    position: np.ndarray

    @cached_property
    def view_projection(self) -> np.ndarray:
        """(4, 4) projection @ view (computed once: a View's matrices are not changed after it is made)."""
        return self.projection @ self.view

    @classmethod
    def from_pose(cls, T_world_camera: np.ndarray, projection: np.ndarray) -> View:
        T = np.asarray(T_world_camera, dtype=np.float64)
        return cls(np.linalg.inv(T), np.asarray(projection, dtype=np.float64), T[:3, 3].copy())


def perspective(yfov: float, aspect: float, znear: float, zfar: float) -> np.ndarray:
    """(4, 4) symmetric OpenGL projection; yfov radians, aspect = width / height."""
    t = np.tan(yfov / 2.0)
    return frustum_from_tangents(-t * aspect, t * aspect, -t, t, znear, zfar)


def frustum_from_tangents(left: float, right: float, down: float, up: float, znear: float, zfar: float) -> np.ndarray:
    """(4, 4) OpenGL projection of an asymmetric frustum given by the tangents of its half-angles.

    left/down are signed (negative to the left/below the optical axis), as glFrustum's l/b divided by near.
    """
    lf, r, b, t = left * znear, right * znear, down * znear, up * znear
    m = np.zeros((4, 4))
    m[0, 0] = 2 * znear / (r - lf)
    m[0, 2] = (r + lf) / (r - lf)
    m[1, 1] = 2 * znear / (t - b)
    m[1, 2] = (t + b) / (t - b)
    m[2, 2] = -(zfar + znear) / (zfar - znear)
    m[2, 3] = -2 * zfar * znear / (zfar - znear)
    m[3, 2] = -1.0
    return m


def orthographic(half_width: float, half_height: float, znear: float, zfar: float) -> np.ndarray:
    """(4, 4) OpenGL orthographic projection centred on the axis."""
    m = np.eye(4)
    m[0, 0] = 1.0 / half_width
    m[1, 1] = 1.0 / half_height
    m[2, 2] = -2.0 / (zfar - znear)
    m[2, 3] = -(zfar + znear) / (zfar - znear)
    return m


def camera_projection(camera: Camera, aspect: float) -> np.ndarray:
    """Projection of a Camera attachment for a target of the given width/height ratio."""
    if camera.tangents is not None:
        return frustum_from_tangents(*camera.tangents, camera.znear, camera.zfar)
    return perspective(camera.yfov, camera.aspect or aspect, camera.znear, camera.zfar)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) ``T_world_camera`` of a camera at ``eye`` looking at ``target`` (world, metres), OpenGL axes."""
    eye = np.asarray(eye, dtype=np.float64)
    back = eye - np.asarray(target, dtype=np.float64)
    back /= np.linalg.norm(back)
    right = _cross(np.asarray(up, dtype=np.float64), back)
    if np.linalg.norm(right) < 1e-9:  # looking straight along up: pick any right
        right = _cross(np.array([0.0, 1.0, 0.0]), back)
    right /= np.linalg.norm(right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, _cross(back, right), back, eye
    return pose


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross's general axis handling costs more than the maths here)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def frustum_planes(view_projection: np.ndarray) -> np.ndarray:
    """(6, 4) float — planes (a, b, c, d) with a·x + b·y + c·z + d ≥ 0 inside (Gribb–Hartmann), world frame.

    Rows m3 ± m0, m3 ± m1, m3 ± m2 of the matrix, each divided by the norm of its normal; in plain floats (a few
    dozen operations: cheaper than the numpy calls, computed for each new eye view, twice a frame).
    """
    r0, r1, r2, r3 = np.asarray(view_projection, dtype=np.float64).tolist()
    planes = []
    for row in (r0, r1, r2):
        for plane in ([w + v for w, v in zip(r3, row)], [w - v for w, v in zip(r3, row)]):
            a, b, c, d = plane
            n = math.sqrt(a * a + b * b + c * c)
            planes.append((a / n, b / n, c / n, d / n))
    return np.array(planes)


def aabb_outside(planes: np.ndarray, bounds: np.ndarray) -> bool:
    """True when the world AABB ``bounds`` (2, 3) lies entirely outside one of the frustum planes."""
    lo, hi = bounds
    # the AABB corner furthest along each plane normal (the "positive vertex")
    pv = np.where(planes[:, :3] >= 0, hi, lo)
    return bool(((pv * planes[:, :3]).sum(axis=1) + planes[:, 3] < 0).any())


def project_points(view: View, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 3) world points → (..., 3) window coordinates (x px from left, y px from top, depth NDC).

    Pixel (i, j) covers x in [i, i+1): a point projecting onto a pixel centre gives i + 0.5.
    """
    p = np.asarray(points, dtype=np.float64)
    h = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1) @ view.view_projection.T
    ndc = h[..., :3] / h[..., 3:4]
    x = (ndc[..., 0] + 1.0) * 0.5 * width
    y = (1.0 - ndc[..., 1]) * 0.5 * height
    return np.stack([x, y, ndc[..., 2]], axis=-1)

"""Depth pixels → 3-D points in the OpenCV camera frame (thesis §2.2.1, eq. 2.3).

A Kinect v2 depth value is Z along the optical axis, in millimetres (uint16) or
metres (float).  A pixel (u, v) is first undistorted to normalised image
coordinates (x, y); the ray through it is (x, y, 1), so the measured point is
``Z · (x, y, 1)``.  The time-of-flight bias ``depth_offset`` is a length along
the ray: the true range is the measured range minus the offset.  Every array
returned here is in OpenCV camera axes (x right, y down, z forward), metres.
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.camera import CameraCalibration
from tracking.errors import CalibrationError

#: Kinect depth images store millimetres.
MM_PER_M = 1000.0
#: undistortPoints runs a fixed 5 iterations by default, which leaves pixel-level errors at a Kinect's
#: image corners; iterate to convergence instead (OpenCV 5 documents this criteria argument).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-8)

_RAY_CACHE: dict[tuple, np.ndarray] = {}


def undistort_normalized(camera: CameraCalibration, uv: np.ndarray) -> np.ndarray:
    """(N, 2) distorted pixel coordinates → (N, 2) undistorted normalised coordinates (x, y), float64."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros((0, 2))
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.matrix, camera.distortions, criteria=UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


def rays(camera: CameraCalibration, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixels → (N, 3) rays (x, y, 1) in OpenCV camera axes (not unit length)."""
    xy = undistort_normalized(camera, uv)
    return np.column_stack([xy, np.ones(len(xy))])


def apply_depth_offset(points: np.ndarray, depth_offset: float) -> np.ndarray:
    """Move (..., 3) measured camera points toward the camera by ``depth_offset`` metres along their rays."""
    if depth_offset == 0.0:
        return points
    rng_m = np.linalg.norm(points, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        # p_true = p_meas · (|p_meas| − offset) / |p_meas|   (offset along the ray)
        scale = np.where(rng_m > 0, (rng_m - depth_offset) / rng_m, np.nan)
    return points * scale


def backproject(camera: CameraCalibration, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Pixels plus Kinect depth → 3-D points.

    camera : the sensor's calibration (matrix, distortions, depth_offset)
    uv : (N, 2) float — distorted pixel coordinates (u right, v down), pixels
    depth : (N,) float — Z along the optical axis, metres; 0 or NaN means no depth
    returns : (N, 3) float64 — points in OpenCV camera axes, metres (NaN where depth is missing)
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    if len(z) != len(uv):
        raise CalibrationError(f"backproject on camera {camera.name!r}: {len(uv)} pixels but {len(z)} depths")
    z = np.where(z > 0, z, np.nan)
    # p = Z · (x, y, 1) with (x, y) = undistort(K⁻¹ (u, v, 1))   (thesis eq. 2.3)
    pts = rays(camera, uv) * z[:, None]
    return apply_depth_offset(pts, camera.depth_offset)


def pixel_rays(camera: CameraCalibration) -> np.ndarray:
    """(H, W, 3) undistorted rays (x, y, 1) of every pixel centre, cached per intrinsics."""
    key = (camera.size, camera.matrix.tobytes(), camera.distortions.tobytes())
    cached = _RAY_CACHE.get(key)
    if cached is None:
        w, h = camera.size
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        cached = rays(camera, np.column_stack([u.ravel(), v.ravel()])).reshape(h, w, 3)
        cached.setflags(write=False)
        if len(_RAY_CACHE) > 16:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = cached
    return cached


def depth_to_metres(depth_image: np.ndarray) -> np.ndarray:
    """A depth image in Kinect millimetres (integer) or metres (float) → float64 metres, NaN where 0."""
    d = np.asarray(depth_image)
    metres = d.astype(np.float64) / MM_PER_M if np.issubdtype(d.dtype, np.integer) else d.astype(np.float64)
    return np.where(metres > 0, metres, np.nan)


def _checked_depth(camera: CameraCalibration, depth_image: np.ndarray) -> np.ndarray:
    """Depth image in metres after checking it has the camera's size."""
    z = depth_to_metres(depth_image)
    w, h = camera.size
    if z.shape != (h, w):
        shape = "x".join(str(n) for n in z.shape[::-1])
        raise CalibrationError(f"camera {camera.name!r}: depth image is {shape} but its calibration says {w}x{h}")
    return z


def depth_to_cloud(camera: CameraCalibration, depth_image: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """A whole depth image → point cloud.

    depth_image : (H, W) — uint16 millimetres or float metres, Z along the optical axis; 0 = no depth
    mask : (H, W) bool or None — pixels to keep
    returns : (M, 3) float64 — valid points in OpenCV camera axes, metres, row-major pixel order
    """
    z = _checked_depth(camera, depth_image)
    keep = np.isfinite(z) if mask is None else np.isfinite(z) & np.asarray(mask, dtype=bool)
    pts = pixel_rays(camera)[keep] * z[keep][:, None]
    return apply_depth_offset(pts, camera.depth_offset)


def depth_to_points_image(camera: CameraCalibration, depth_image: np.ndarray) -> np.ndarray:
    """(H, W) depth image → (H, W, 3) organised point image, OpenCV camera metres, NaN where no depth."""
    z = _checked_depth(camera, depth_image)
    pts = pixel_rays(camera) * z[..., None]
    return apply_depth_offset(pts, camera.depth_offset)

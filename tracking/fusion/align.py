"""Sensor skeletons to the lab's world frame (thesis §2.3.1 "Alignement", eq. 2.3, 2.7–2.8).

Joints arrive in the sensor's Kinect camera space (metres), in OpenCV camera
axes, already in world, or in depth-image space ``(u px, v px, depth m)``;
everything leaves as world coordinates W (Z up, metres), all joints of a frame
— or all frames of a track — in one vectorised transform.
"""

from __future__ import annotations

import numpy as np

from calibration.backproject import backproject
from calibration.camera import CameraCalibration
from calibration.frames import K_TO_CV
from tracking.skeleton import SkeletonFrame


def backproject_depth(uvd: np.ndarray, camera: CameraCalibration) -> np.ndarray:
    """Depth-image joints to OpenCV camera points (undistortion + eq. 2.3 + depth offset, by ``calibration.backproject``).

    uvd : (..., 3) float — columns u px, v px (distorted pixels), depth m (along the optical axis)
    returns : (..., 3) float — OpenCV camera coordinates, metres; NaN where the input is NaN
    """
    pts = np.asarray(uvd, dtype=np.float64)
    flat = pts.reshape(-1, 3)
    out = np.full_like(flat, np.nan)
    ok = np.isfinite(flat).all(axis=1) & (flat[:, 2] > 0)
    if ok.any():
        out[ok] = backproject(camera, flat[ok, :2], flat[ok, 2])
    return out.reshape(pts.shape)


def points_to_world(points: np.ndarray, frame: str, camera: CameraCalibration) -> np.ndarray:
    """(..., 3) points of one sensor in ``frame`` → (..., 3) world points, metres; NaNs stay NaN."""
    if frame == "kinect":
        return camera.kinect_to_world(points)
    if frame == "camera":
        return camera.camera_to_world(points)
    if frame == "depth":
        return camera.camera_to_world(backproject_depth(points, camera))
    return np.asarray(points, dtype=np.float64)


class SensorToWorld:
    """``points_to_world`` for one camera with its rotation computed once (the real-time path aligns every
    arriving frame; ``CameraCalibration`` derives R from its Rodrigues vector on each call).  Same arithmetic,
    same results."""

    def __init__(self, camera: CameraCalibration):
        self.camera = camera
        self._r = camera.R_camera_world          # (3, 3) world → OpenCV camera
        self._t = np.asarray(camera.translation, dtype=np.float64)
        self._k = K_TO_CV.T

    def points(self, points: np.ndarray, frame: str) -> np.ndarray:
        """(..., 3) points in ``frame`` → (..., 3) world points, metres; NaNs stay NaN."""
        if frame == "kinect":
            # p_W = R^T (diag(-1,-1,1) p_K − t)   (thesis eq. 2.7–2.8), as CameraCalibration.kinect_to_world
            return (np.asarray(points, dtype=np.float64) @ self._k - self._t) @ self._r
        if frame == "camera":
            return (np.asarray(points, dtype=np.float64) - self._t) @ self._r
        return points_to_world(points, frame, self.camera)

    def frame(self, frame: SkeletonFrame) -> SkeletonFrame:
        """The same frame with its 25 joints in world coordinates (``frame.frame == "world"``)."""
        if frame.frame == "world":
            return frame
        return frame.with_positions(self.points(frame.positions, frame.frame), "world")


def frame_to_world(frame: SkeletonFrame, camera: CameraCalibration) -> SkeletonFrame:
    """The same frame with its 25 joints in world coordinates (``frame.frame == "world"``)."""
    if frame.frame == "world":
        return frame
    return frame.with_positions(points_to_world(frame.positions, frame.frame, camera), "world")

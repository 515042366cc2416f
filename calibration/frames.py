"""Rigid transforms and the fixed change of axes between Kinect and OpenCV cameras.

Kinect camera space K has x to the sensor's left, y up, z forward; OpenCV
camera axes C have x right, y down, z forward, so ``p_C = diag(-1, -1, 1) p_K``
(DESIGN.md).  Poses are 4×4 ``T_target_source`` matrices.
"""

from __future__ import annotations

import cv2
import numpy as np

from tracking.errors import CalibrationError

#: p_C = K_TO_CV @ p_K  (and its own inverse).
K_TO_CV = np.diag([-1.0, -1.0, 1.0])
K_TO_CV.setflags(write=False)

ORTHONORMAL_TOL = 1e-6


def rodrigues_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """(3,) Rodrigues vector, radians → (3, 3) rotation matrix."""
    rvec = np.asarray(rvec, dtype=np.float64).reshape(3)
    return cv2.Rodrigues(rvec)[0]


def matrix_to_rodrigues(rotation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix → (3,) Rodrigues vector, radians."""
    check_rotation(rotation)
    return cv2.Rodrigues(np.asarray(rotation, dtype=np.float64))[0].reshape(3)


def check_rotation(rotation: np.ndarray, what: str = "rotation") -> np.ndarray:
    """Return ``rotation`` as a (3, 3) array or raise if it is not a proper rotation."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise CalibrationError(f"{what} must be a finite 3x3 matrix, got shape {r.shape}")
    if np.abs(r @ r.T - np.eye(3)).max() > ORTHONORMAL_TOL * 1e3 or np.linalg.det(r) < 0:
        raise CalibrationError(f"{what} is not orthonormal with determinant +1")
    return r


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation → (4, 4) homogeneous transform."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return pose


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, without a general matrix inverse."""
    r, t = pose[:3, :3], pose[:3, 3]
    return make_pose(r.T, -r.T @ t)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) ``T_target_source`` to (..., 3) points in ``source``; NaNs stay NaN."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ pose[:3, :3].T + pose[:3, 3]


def check_pose(pose: np.ndarray, what: str = "pose") -> np.ndarray:
    """Return ``pose`` as a (4, 4) float array or raise if it is not a rigid transform."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.isfinite(p).all():
        raise CalibrationError(f"{what} must be a finite 4x4 matrix, got shape {p.shape}")
    if np.abs(p[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise CalibrationError(f"{what} must have a last row of 0 0 0 1")
    check_rotation(p[:3, :3], what)
    return p

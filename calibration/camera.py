"""One calibrated depth sensor: intrinsics, distortion, extrinsics and stream identity.

Extrinsics are stored world→camera (OpenCV axes) as a Rodrigues ``rotation``
and a ``translation`` in metres, the aniposelib/Pose2Sim convention.  Joint
positions from the sensor arrive in Kinect camera space and reach the world
frame by ``p_W = R^T (K_TO_CV p_K − t)`` (thesis eq. 2.7–2.8).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.frames import K_TO_CV, check_rotation, invert_pose, make_pose, rodrigues_to_matrix
from tracking.errors import CalibrationError


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Calibration of one sensor (one ``[cam_N]`` table of calibration.toml).

    name : str — sensor name, also the default stream name it matches
    size : (2,) int — image width, height in pixels (depth image)
    matrix : (3, 3) float — intrinsic matrix K, pixels
    distortions : (5,) float — OpenCV k1 k2 p1 p2 k3
    rotation : (3,) float — Rodrigues vector of R_camera_world (OpenCV camera axes), radians
    translation : (3,) float — t_camera_world, metres
    depth_offset : float — time-of-flight depth bias along the ray, metres (subtracted from measured range)
    source_id, hostname : str | None — optional LSL stream identity for matching
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    distortions: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    depth_offset: float = 0.0
    source_id: str | None = None
    hostname: str | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = np.asarray(self.matrix, dtype=np.float64)
        d = np.asarray(self.distortions, dtype=np.float64).reshape(-1)
        r = np.asarray(self.rotation, dtype=np.float64)
        r = r if r.shape == (3, 3) else r.reshape(-1)
        t = np.asarray(self.translation, dtype=np.float64).reshape(-1)
        where = f"camera {self.name!r}"
        if k.shape != (3, 3) or not np.isfinite(k).all() or abs(k[2, 2] - 1.0) > 1e-9 or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise CalibrationError(f"{where}: matrix must be a finite 3x3 intrinsic matrix with positive focal lengths and K[2,2] = 1")
        if d.shape not in ((4,), (5,), (8,)) or not np.isfinite(d).all():
            raise CalibrationError(f"{where}: distortions must hold 4, 5 or 8 finite coefficients, got {d.shape[0]}")
        if r.shape == (3, 3):
            r = rodrigues_from(r, where)
        if r.shape != (3,) or not np.isfinite(r).all():
            raise CalibrationError(f"{where}: rotation must be a Rodrigues 3-vector")
        if t.shape != (3,) or not np.isfinite(t).all():
            raise CalibrationError(f"{where}: translation must be a finite 3-vector in metres")
        size = tuple(int(v) for v in self.size)
        if len(size) != 2 or min(size) <= 0:
            raise CalibrationError(f"{where}: size must be [width, height] in pixels")
        if not np.isfinite(self.depth_offset) or abs(self.depth_offset) > 0.5:
            raise CalibrationError(f"{where}: depth_offset must be a finite offset under 0.5 m")
        for name, value in (("matrix", k), ("distortions", d), ("rotation", r), ("translation", t)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "depth_offset", float(self.depth_offset))

    @property
    def R_camera_world(self) -> np.ndarray:
        """(3, 3) rotation world → OpenCV camera axes."""
        return rodrigues_to_matrix(self.rotation)

    @property
    def T_camera_world(self) -> np.ndarray:
        """(4, 4) world → OpenCV camera, metres."""
        return make_pose(self.R_camera_world, self.translation)

    @property
    def T_world_camera(self) -> np.ndarray:
        """(4, 4) OpenCV camera → world, metres."""
        return invert_pose(self.T_camera_world)

    @property
    def T_world_kinect(self) -> np.ndarray:
        """(4, 4) Kinect camera space → world, metres."""
        t = self.T_world_camera.copy()
        t[:3, :3] = t[:3, :3] @ K_TO_CV
        return t

    @property
    def position(self) -> np.ndarray:
        """(3,) camera centre in world, metres."""
        return self.T_world_camera[:3, 3]

    def kinect_to_world(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) Kinect camera-space points, metres → (..., 3) world points; NaNs stay NaN."""
        # p_W = R^T (diag(-1,-1,1) p_K − t)   (thesis eq. 2.7–2.8)
        pts = np.asarray(points, dtype=np.float64)
        return (pts @ K_TO_CV.T - self.translation) @ self.R_camera_world

    def camera_to_world(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) OpenCV camera points → (..., 3) world points, metres."""
        return (np.asarray(points, dtype=np.float64) - self.translation) @ self.R_camera_world

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points → (..., 3) OpenCV camera points, metres."""
        return np.asarray(points, dtype=np.float64) @ self.R_camera_world.T + self.translation

    def world_to_kinect(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points → (..., 3) Kinect camera-space points, metres."""
        return self.world_to_camera(points) @ K_TO_CV.T

    def project(self, world_points: np.ndarray) -> np.ndarray:
        """(..., 3) world points → (..., 2) distorted pixel coordinates (u, v)."""
        import cv2

        pts = np.asarray(world_points, dtype=np.float64)
        flat = pts.reshape(-1, 3)
        uv, _ = cv2.projectPoints(flat, self.rotation, self.translation, self.matrix, self.distortions)
        return uv.reshape(pts.shape[:-1] + (2,))

    def matches(self, source_id: str | None, hostname: str | None, name: str | None) -> int:
        """How well a stream identity matches this camera: 3 by source_id, 2 by hostname, 1 by name, 0 not."""
        if self.source_id and source_id and self.source_id == source_id:
            return 3
        if self.hostname and hostname and self.hostname == hostname:
            return 2
        if name and name == self.name:
            return 1
        return 0


def rodrigues_from(rotation: np.ndarray, where: str) -> np.ndarray:
    """Accept a 3×3 rotation where a Rodrigues vector is expected, after checking it."""
    from calibration.frames import matrix_to_rodrigues

    check_rotation(rotation, f"{where}: rotation")
    return matrix_to_rodrigues(rotation)

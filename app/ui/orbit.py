"""The operator's third-person orbit camera and the small view/projection maths it needs.

World W is Z up, metres.  View matrices are ``T_camera_world`` in OpenGL
camera convention (x right, y up, looking along −z); projections are OpenGL
clip-space matrices.  Pure numpy, no GL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """(4, 4) view matrix T_camera_world of a camera at ``eye`` looking at ``target`` (world m)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    back /= max(np.linalg.norm(back), 1e-12)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:  # looking straight along up: pick any right
        right = np.cross(np.array([0.0, 1.0, 0.0]), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, true_up, back
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def perspective(fov_y_rad: float, aspect: float, near: float = 0.05, far: float = 50.0) -> np.ndarray:
    """(4, 4) OpenGL perspective projection; ``aspect`` = width / height."""
    f = 1.0 / math.tan(fov_y_rad / 2.0)
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = f / aspect, f
    proj[2, 2] = (far + near) / (near - far)
    proj[2, 3] = 2.0 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj


@dataclass
class OrbitCamera:
    """Orbit around ``target``: yaw about world Z, pitch above the floor, distance in metres."""

    target: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    yaw: float = math.radians(-60.0)
    pitch: float = math.radians(25.0)
    distance: float = 5.0
    fov_y: float = math.radians(50.0)

    def eye(self) -> np.ndarray:
        """(3,) camera position, world m."""
        c = math.cos(self.pitch)
        offset = np.array([c * math.cos(self.yaw), c * math.sin(self.yaw), math.sin(self.pitch)])
        return np.asarray(self.target, dtype=np.float64) + self.distance * offset

    def view(self) -> np.ndarray:
        """(4, 4) T_camera_world."""
        return look_at(self.eye(), self.target)

    def projection(self, aspect: float) -> np.ndarray:
        return perspective(self.fov_y, aspect)

    def orbit(self, d_yaw: float, d_pitch: float) -> None:
        """Turn by the given angles (radians); pitch stays between 2° and 89°."""
        self.yaw = (self.yaw + d_yaw) % (2 * math.pi)
        self.pitch = min(max(self.pitch + d_pitch, math.radians(2.0)), math.radians(89.0))

    def zoom(self, factor: float) -> None:
        """Multiply the distance by ``factor`` (kept between 0.5 and 20 m)."""
        self.distance = min(max(self.distance * factor, 0.5), 20.0)


def eye_views(position: np.ndarray, rotation: np.ndarray, ipd: float = 0.064) -> tuple[np.ndarray, np.ndarray]:
    """Left and right (4, 4) view matrices from a head pose.

    position : (3,) eye-centre position, world m
    rotation : (3, 3) R_world_head (head x right, y up, z toward the back — OpenGL camera axes)
    ipd : interpupillary distance, m
    """
    views = []
    for sign in (-1.0, 1.0):
        t_world_eye = np.eye(4)
        t_world_eye[:3, :3] = rotation
        t_world_eye[:3, 3] = np.asarray(position, dtype=np.float64) + sign * ipd / 2.0 * rotation[:, 0]
        views.append(np.linalg.inv(t_world_eye))
    return views[0], views[1]

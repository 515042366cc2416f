"""TEMPORARY stand-ins for the headset (IMU + head pose) and the cable robot until they land.

Both read the simulated patient's motion directly instead of speaking HID/UDP.
Head frame: x right, y up, z toward the back of the head (DK2 IMU axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.skeleton import JOINT_INDEX


@dataclass(frozen=True, eq=False)
class HeadPose:
    time: float
    position: np.ndarray
    rotation: np.ndarray


def head_rotation(joints: np.ndarray) -> np.ndarray:
    """R_world_head (3, 3) from the shoulders (yaw) and neck→head (pitch) of world joints (25, 3)."""
    j = JOINT_INDEX
    left = joints[j["ShoulderLeft"]] - joints[j["ShoulderRight"]]
    up = joints[j["Head"]] - joints[j["Neck"]]
    if not (np.isfinite(left).all() and np.isfinite(up).all()) or np.linalg.norm(up) < 1e-6:
        return np.eye(3)
    y = up / np.linalg.norm(up)
    x = -(left - (left @ y) * y)
    x /= max(np.linalg.norm(x), 1e-9)
    z = np.cross(x, y)
    return np.column_stack([x, y, z])


class SimHeadset:
    """Orientation straight from the motion truth; ``plugged`` False simulates an unplugged HID device."""

    def __init__(self, motion, t0: float) -> None:
        self.motion, self.t0, self.plugged = motion, t0, True
        self._last = np.eye(3)

    @property
    def status(self) -> str:
        return "simulated headset" if self.plugged else "simulated headset unplugged"

    def close(self) -> None:
        pass

    def orientation(self, t: float) -> np.ndarray | None:
        if not self.plugged:
            return None
        joints, _ = self.motion.at(t - self.t0)
        self._last = head_rotation(joints)
        return self._last


class HeadPoseEstimator:
    """Head position = fused Head joint + R · head_to_eye, lightly smoothed (moving average of 3)."""

    def __init__(self, head_to_eye=(0.0, 0.07, -0.09)) -> None:
        self.offset = np.asarray(head_to_eye, float)
        self._history: list[np.ndarray] = []

    def update(self, t: float, head_joint: np.ndarray, rotation: np.ndarray) -> HeadPose:
        if np.isfinite(head_joint).all():
            self._history = (self._history + [head_joint])[-3:]
        base = np.mean(self._history, axis=0) if self._history else np.array([0.0, 0.0, 1.6])
        return HeadPose(t, base + rotation @ self.offset, rotation)


class SimRobot:
    """Effector pose from the motion's crate; ``running`` False simulates a stopped robot (pose goes stale)."""

    def __init__(self, motion, t0: float) -> None:
        self.motion, self.t0, self.running = motion, t0, True
        self.haptics = {"mass": 0.0, "friction": 0.0}
        self.safe = False
        self._pose = np.eye(4)
        self._stale = True

    def poll(self, t: float) -> None:
        if self.running:
            _, crate = self.motion.at(t - self.t0)
            self._pose = np.eye(4)
            self._pose[:3, 3] = crate
            self._stale = False
        else:
            self._stale = True

    def effector_pose_world(self) -> tuple[np.ndarray, bool]:
        return self._pose.copy(), self._stale

    def send_haptics(self, mass: float, friction: float) -> None:
        self.haptics = {"mass": float(mass), "friction": float(friction)}

    def go_safe(self) -> None:
        self.safe = True

    def close(self) -> None:
        pass

"""TEMPORARY stand-in for tracking.sim (layout + motion) until the simulator lands.

World W: Z up, metres; the square of sensors is centred on the origin here.
The patient stands at the origin facing +X and lifts a crate from a 75 cm
table to a 1.30 m shelf (thesis §3.3.1 "Manutention"), with a crude kinematic
model — good enough to drive the loop, not to validate anything.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.camera import CameraCalibration
from calibration.files import Calibration
from calibration.frames import matrix_to_rodrigues
from tracking.skeleton import JOINT_INDEX, N_JOINTS

EXERCISES = ("fixed", "walking", "marching", "flexion", "lifting", "lifting_floor",
             "rotation_right", "rotation_left", "squat", "deep_squat")

SQUARE_HALF_M = 1.5
SENSOR_HEIGHT_M = 1.85
VERTICAL_FOV_RAD = np.deg2rad(60.0)


def default_layout() -> Calibration:
    """Four Kinect v2 on the corners of a 3 m square, 1.85 m high, pitched down by half the vertical FOV."""
    cams = []
    for i, (sx, sy) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1)), start=1):
        centre = np.array([sx * SQUARE_HALF_M, sy * SQUARE_HALF_M, SENSOR_HEIGHT_M])
        horiz = -centre[:2] / np.linalg.norm(centre[:2])
        pitch = VERTICAL_FOV_RAD / 2
        z = np.array([horiz[0] * np.cos(pitch), horiz[1] * np.cos(pitch), -np.sin(pitch)])
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r_world_camera = np.column_stack([x, y, z])
        r_camera_world = r_world_camera.T
        cams.append(CameraCalibration(
            name=f"kinect_{i}", size=(512, 424),
            matrix=np.array([[365.0, 0, 256.0], [0, 365.0, 212.0], [0, 0, 1]]),
            distortions=np.zeros(5), rotation=matrix_to_rodrigues(r_camera_world),
            translation=-r_camera_world @ centre, source_id=f"rehabvr-demo-kinect_{i}"))
    return Calibration(tuple(cams))


@dataclass(frozen=True, eq=False)
class Motion:
    """times (T,) s; positions (T, 25, 3) world m; extras['crate'] (T, 3) crate centre, m."""

    times: np.ndarray
    positions: np.ndarray
    extras: dict = field(default_factory=dict)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions (25, 3) and crate centre (3,) at time t (looped)."""
        period = self.times[-1]
        i = int(round((t % period) / (self.times[1] - self.times[0]))) % len(self.times)
        return self.positions[i], self.extras["crate"][i]


# Keyframes of one 8 s lift: time, trunk flexion rad, knee half-angle rad, hand target (forward, height) m, grasped.
_KEYS = np.array([
    [0.0, 0.00, 0.00, 0.10, 0.75, 0],
    [1.0, 0.00, 0.00, 0.10, 0.75, 0],
    [2.5, 0.70, 0.25, 0.45, 0.80, 0],
    [3.0, 0.70, 0.25, 0.45, 0.80, 1],
    [5.0, 0.05, 0.00, 0.45, 1.35, 1],
    [5.8, 0.05, 0.00, 0.45, 1.35, 0],
    [7.0, 0.00, 0.00, 0.10, 0.75, 0],
    [8.0, 0.00, 0.00, 0.10, 0.75, 0],
])


def _pose(phi: float, half_knee: float, target: np.ndarray, height: float) -> np.ndarray:
    s = height / 1.75
    f, left, up = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    thigh, shank = 0.43 * s, 0.42 * s
    hip_h = (thigh + shank) * np.cos(half_knee) + 0.08 * s
    p = np.zeros((N_JOINTS, 3))
    j = JOINT_INDEX
    base = up * hip_h
    d = np.cos(phi) * up + np.sin(phi) * f
    p[j["SpineBase"]] = base
    p[j["SpineMid"]] = base + 0.25 * s * d
    p[j["SpineShoulder"]] = base + 0.47 * s * d
    p[j["Neck"]] = base + 0.55 * s * d
    p[j["Head"]] = base + 0.67 * s * d
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        hip = base + sign * 0.09 * s * left
        knee = hip - thigh * np.cos(half_knee) * up + thigh * np.sin(half_knee) * f
        ankle = knee - shank * np.cos(half_knee) * up - shank * np.sin(half_knee) * f
        p[j["Hip" + side]], p[j["Knee" + side]], p[j["Ankle" + side]] = hip, knee, ankle
        p[j["Foot" + side]] = ankle + 0.13 * s * f - 0.05 * s * up
        shoulder = p[j["SpineShoulder"]] + sign * 0.19 * s * left
        hand = np.array([target[0], sign * 0.2 * s, target[1]])
        elbow = 0.5 * (shoulder + hand) - 0.08 * s * up + sign * 0.05 * s * left
        wrist = hand - 0.07 * s * (hand - elbow) / max(np.linalg.norm(hand - elbow), 1e-6)
        p[j["Shoulder" + side]], p[j["Elbow" + side]], p[j["Wrist" + side]], p[j["Hand" + side]] = shoulder, elbow, wrist, hand
        p[j["HandTip" + side]] = hand + 0.07 * s * f
        p[j["Thumb" + side]] = hand + 0.04 * s * f - sign * 0.03 * s * left
    return p


def make_motion(exercise: str = "lifting", height: float = 1.75, duration: float | None = None,
                rate: float = 120.0, seed: int = 0) -> Motion:
    """A looping motion; every exercise other than lifting is a fixed pose in this stand-in."""
    period = float(_KEYS[-1, 0])
    times = np.arange(0.0, period, 1.0 / rate)
    keys = _KEYS if exercise.startswith("lifting") else np.tile(_KEYS[0], (len(_KEYS), 1))
    keys[:, 0] = _KEYS[:, 0]
    cols = [np.interp(times, keys[:, 0], keys[:, c]) for c in range(1, 6)]
    positions = np.stack([_pose(cols[0][i], cols[1][i], np.array([cols[2][i], cols[3][i]]), height) for i in range(len(times))])
    crate = np.zeros((len(times), 3))
    resting = np.array([0.45, 0.0, 0.75 - 0.05])
    for i in range(len(times)):
        hands = 0.5 * (positions[i, JOINT_INDEX["HandLeft"]] + positions[i, JOINT_INDEX["HandRight"]])
        if exercise.startswith("lifting") and cols[4][i] > 0.5:
            resting = hands - [0, 0, 0.05]
        crate[i] = resting
    return Motion(times, positions, {"crate": crate})

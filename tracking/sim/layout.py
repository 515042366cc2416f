"""Sensor layouts of the simulated lab, as ``Calibration`` objects (world W, Z up, metres).

The thesis layout (§3.1, figures 3.1–3.2): four Kinect v2 sensors on the
corners of a 3 m square, 1.85 m above the floor, each facing the centre and
pitched down by half the vertical field of view, so the top of the view is
level with the floor.  The square is centred on the world origin, where the
simulated subject stands.
"""

from __future__ import annotations

import math

import numpy as np

from calibration.camera import CameraCalibration
from calibration.files import Calibration
from calibration.frames import matrix_to_rodrigues
from tracking import lab
from tracking.errors import ConfigError

#: Kinect v2 depth camera: image size, px, and field of view, degrees (70.6° × 60°).
DEPTH_SIZE = (512, 424)
FOV_H_DEG = 70.6
FOV_V_DEG = 60.0
#: Thesis layout: square side, m, and sensor height, m (``tracking.lab``).
SQUARE_SIDE = lab.SENSOR_SQUARE_SIDE
SENSOR_HEIGHT = lab.SENSOR_HEIGHT


def kinect_intrinsics() -> np.ndarray:
    """(3, 3) intrinsic matrix of the Kinect v2 depth camera with the nominal 70.6° × 60° field of view, px."""
    w, h = DEPTH_SIZE
    fx = (w / 2) / math.tan(math.radians(FOV_H_DEG / 2))
    fy = (h / 2) / math.tan(math.radians(FOV_V_DEG / 2))
    return np.array([[fx, 0.0, w / 2], [0.0, fy, h / 2], [0.0, 0.0, 1.0]])


def look_at_rotation(position: np.ndarray, target: np.ndarray, pitch: float | None = None) -> np.ndarray:
    """R_camera_world (OpenCV axes: x right, y down, z forward) of a level camera at ``position`` aimed at ``target``.

    position, target : (3,) world, metres
    pitch : float | None — downward pitch, radians; None aims straight at ``target``
    """
    d = np.asarray(target, float) - np.asarray(position, float)
    yaw = math.atan2(d[1], d[0])
    if pitch is None:
        pitch = math.atan2(-d[2], math.hypot(d[0], d[1]))
    h = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    forward = math.cos(pitch) * h + np.array([0.0, 0.0, -math.sin(pitch)])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    r_world_camera = np.stack([right, down, forward], axis=1)
    return r_world_camera.T


def make_camera(name: str, position: np.ndarray, target: np.ndarray = (0.0, 0.0, 0.0), pitch: float | None = None,
                source_id: str | None = None, hostname: str | None = None) -> CameraCalibration:
    """One simulated Kinect v2 at ``position`` looking toward ``target`` (world, metres; pitch radians down)."""
    target = np.array(target, dtype=float)
    position = np.asarray(position, dtype=float)
    if pitch is None:
        aim = target.copy()
        aim[2] = position[2]
        r = look_at_rotation(position, aim, math.radians(FOV_V_DEG / 2))
    else:
        r = look_at_rotation(position, target, pitch)
    t = -r @ position
    return CameraCalibration(name=name, size=DEPTH_SIZE, matrix=kinect_intrinsics(), distortions=np.zeros(5),
                             rotation=matrix_to_rodrigues(r), translation=t, source_id=source_id, hostname=hostname)


def sensor_names(count: int) -> tuple[str, ...]:
    """Default sensor names ``kinect_1`` … ``kinect_N``."""
    return tuple(f"kinect_{i}" for i in range(1, count + 1))


def default_layout(side: float = SQUARE_SIDE, height: float = SENSOR_HEIGHT) -> Calibration:
    """The thesis layout: four sensors on the corners of a ``side`` m square at ``height`` m, facing the centre.

    Each is pitched down by half the 60° vertical field of view, so the top of its view is level.
    Sensor ``kinect_1`` is at (+s/2, +s/2), then counter-clockwise seen from above.
    """
    half = side / 2
    corners = [(half, half), (-half, half), (-half, -half), (half, -half)]
    cams = tuple(make_camera(name, np.array([x, y, height]), source_id=f"sim-{name}", hostname=f"sim-node-{i}")
                 for i, (name, (x, y)) in enumerate(zip(sensor_names(4), corners), start=1))
    return Calibration(cameras=cams, metadata={"layout": "thesis: 4 sensors, corners of a 3 m square, 1.85 m high"})


def layout_from_positions(positions: list[tuple[float, float, float]], target: tuple[float, float, float] = (0.0, 0.0, 0.0),
                          pitch_deg: float | None = None) -> Calibration:
    """A layout of sensors at world ``positions`` (metres), all facing ``target``.

    pitch_deg : float | None — downward pitch in degrees; None pitches by half the vertical FOV (top of view level).
    """
    if not positions:
        raise ConfigError("a sensor layout needs at least one sensor position")
    pitch = None if pitch_deg is None else math.radians(pitch_deg)
    cams = []
    for name, pos in zip(sensor_names(len(positions)), positions):
        p = np.asarray(pos, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ConfigError(f"sensor position {pos!r} must be three numbers in metres")
        cams.append(make_camera(name, p, target, pitch, source_id=f"sim-{name}"))
    return Calibration(cameras=tuple(cams), metadata={"layout": "custom"})


def perturb_calibration(calib: Calibration, rng: np.random.Generator, rotation_deg: float = 0.5, translation_m: float = 0.01) -> Calibration:
    """A copy of ``calib`` with a realistic extrinsic error per camera.

    rotation_deg : float — standard deviation of the rotation error about a random axis, degrees
    translation_m : float — standard deviation of the camera-centre error per axis, metres
    """
    from calibration.frames import rodrigues_to_matrix

    out = calib
    for cam in calib.cameras:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        d_r = rodrigues_to_matrix(axis * math.radians(rng.normal(0.0, rotation_deg)))
        r_cw = d_r @ cam.R_camera_world
        centre = cam.position + rng.normal(0.0, translation_m, 3)
        moved = CameraCalibration(cam.name, cam.size, cam.matrix, cam.distortions, matrix_to_rodrigues(r_cw), -r_cw @ centre,
                                  cam.depth_offset, cam.source_id, cam.hostname, dict(cam.extra))
        out = out.with_camera(moved)
    from dataclasses import replace

    return replace(out, metadata={**calib.metadata, "simulated_error": {"rotation_deg": rotation_deg, "translation_m": translation_m}})

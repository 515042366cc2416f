"""Head pose for each display frame: position from the fused Head joint, orientation from the IMU (thesis §2.4.1).

    p_eyes(t) = smooth(p_Head) + R_world_head(t) · d_head→eyes        (thesis §2.4.1)
    R_world_head(t) = Rz(−θ0) · R_earth_head(t_imu) · exp([ω] (t − t_imu))   (θ0: §2.2.4)

World frame ``W`` (z up, metres); head frame = DK2 IMU frame (x right, y up,
z toward the back of the head).  The Head joint arrives at the fusion rate
(30 Hz of the sensors, stepped at the loop rate); it is smoothed by a moving
average over ``position_window_s`` (default 1/30 s, one sensor frame), whose
latency on a steady motion is half the window — under one sensor frame; the
main loop asks the fusion for the Head that much after the display time
(``position_lag_s``), so the average lands on it.  The
offset is rotated by the *current* IMU orientation, so turning the head moves
the eyes without waiting for the camera.  Orientation runs at the IMU rate and
can be predicted forward to the display time from the bias-corrected gyro.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from calibration.files import HeadsetCalibration
from tracking.headset.batch import SensorBatch
from tracking.headset.blend import CorrectionBlend, line_at
from tracking.headset.inertial import InertialAid
from tracking.headset.orientation import ImuOrientation, OrientationSample, predict_rotation, yaw_rotation
from tracking.headset.packet import ACCEL_SCALE_M_S2, SensorReport
from tracking.headset.settings import HeadsetSettings

#: The IMU is considered lost when its newest sample is older than this, s.
IMU_STALE_S = 0.1
#: The Head joint is considered lost when its newest update is older than this, s.
POSITION_STALE_S = 0.5


@dataclass(frozen=True, eq=False)
class HeadPose:
    """The eye-centre pose for one display frame.

    time : LSL s the pose is for; position : (3,) eye centre, world m; rotation : (3, 3) R_world_head;
    imu_time : LSL s of the newest IMU sample used; predicted_s : how far the rotation was extrapolated;
    imu_ok / position_ok : False while that input is stale (the last value is held).
    """

    time: float
    position: np.ndarray
    rotation: np.ndarray
    imu_time: float = math.nan
    predicted_s: float = 0.0
    imu_ok: bool = False
    position_ok: bool = False

    @property
    def T_world_head(self) -> np.ndarray:
        """(4, 4) pose of the eye centre, world ← head."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation
        pose[:3, 3] = self.position
        return pose


class MovingAverage3:
    """Time-window moving average of (3,) samples; latency = window / 2 on a steady motion."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._buf: deque[tuple[float, np.ndarray]] = deque()

    def add(self, t: float, value: np.ndarray) -> None:
        self._buf.append((t, np.asarray(value, dtype=np.float64)))
        while self._buf and self._buf[0][0] < t - self.window_s:
            self._buf.popleft()

    def reset(self) -> None:
        self._buf.clear()

    @property
    def last_time(self) -> float:
        return self._buf[-1][0] if self._buf else math.nan

    def lag(self) -> float:
        """How far the average lags the newest sample on a steady motion: newest time − mean time of the window, s."""
        if len(self._buf) < 2:
            return 0.0
        return self._buf[-1][0] - sum(t for t, _ in self._buf) / len(self._buf)

    def value(self) -> np.ndarray | None:
        if not self._buf:
            return None
        if len(self._buf) == 1:
            return self._buf[0][1].copy()
        # the mean in plain floats, summed in the order np.mean(axis=0) sums the rows (a few samples a window)
        sx = sy = sz = 0.0
        for _, (x, y, z) in self._buf:
            sx, sy, sz = sx + x, sy + y, sz + z
        n = len(self._buf)
        return np.array((sx / n, sy / n, sz / n))


class HeadPoseEstimator:
    """Combines the fused Head joint and the headset IMU into the eye pose for each display frame.

    Feed it ``add_report`` (each decoded IMU report with its LSL arrival time)
    and ``update_head`` (the fused Head joint each loop step); ask ``pose(t)``.
    """

    def __init__(self, calibration: HeadsetCalibration | None = None, settings: HeadsetSettings | None = None,
                 orientation: ImuOrientation | None = None):
        self.calibration = calibration or HeadsetCalibration()
        self.settings = settings or HeadsetSettings()
        self.orientation = orientation or ImuOrientation(tau_acc=self.settings.tau_acc, use_magnetometer=self.settings.use_magnetometer)
        self.yaw_offset = self.calibration.yaw_offset
        self.head_to_eye = np.asarray(self.calibration.head_to_eye, dtype=np.float64)
        self._position = MovingAverage3(self.settings.position_window_s)
        self._last_rotation = np.eye(3)
        self._rotation_cache: tuple | None = None
        self._yaw_matrix: tuple[float, np.ndarray] = (math.nan, np.eye(3))
        self._connection: int | None = None
        #: the IMU's world accelerations, for the Head joint's share after the cameras' line (``inertial_head``)
        self.inertial = InertialAid()
        #: the cameras' line-to-line jumps of the Head joint, blended into the viewpoint (``display_head``)
        self.blend = CorrectionBlend(self.settings.correction_tau_s, self.settings.correction_rate_s)
        #: True after a reconnection until ``set_yaw_offset`` runs again (the operator window shows it).
        self.needs_yaw_calibration = False

    # --- inputs -----------------------------------------------------------------------------
    def add_report(self, report: SensorReport, host_time: float, connection: int | None = None,
                   publish: bool = True) -> OrientationSample | None:
        """One decoded IMU report received at LSL ``host_time``; a new ``connection`` (after a replug) restarts the clock mapping.

        publish : False for a report followed at once by another (``ImuOrientation.update``: the newest orientation
            is then only computed for the last one)
        """
        if connection is not None and connection != self._connection:
            if self._connection is not None:
                self.restart_stream()
            self._connection = connection
        sample = self.orientation.update(report, host_time, publish)
        if sample is not None:
            self._add_inertial(sample.time, report.accel, sample.rotation, sample.gyro)
        return sample

    def add_batch(self, batch: SensorBatch, host_times: np.ndarray, connection: int | None = None) -> OrientationSample | None:
        """N decoded IMU reports (``batch.SensorBatch``) received at LSL times (N,), fed to the filter together."""
        if connection is not None and connection != self._connection:
            if self._connection is not None:
                self.restart_stream()
            self._connection = connection
        sample = self.orientation.update_batch(batch, host_times)
        if sample is not None and len(batch):
            acc, _gyr = batch.newest_raw
            self._add_inertial(sample.time, acc[-1:] * ACCEL_SCALE_M_S2, sample.rotation, sample.gyro)
        return sample

    def _add_inertial(self, time: float, accel_head: np.ndarray, rotation_earth_head: np.ndarray, gyro_head: np.ndarray) -> None:
        """A report's specific force (k, 3) m/s², head frame, with the orientation and angular rate then, to the
        inertial aid."""
        if not self.settings.inertial_position:
            return
        self.inertial.add(time, np.asarray(accel_head, dtype=np.float64).mean(axis=0), self._world_from_earth() @ rotation_earth_head,
                          gyro_head)

    def _world_from_earth(self) -> np.ndarray:
        """Rz(−θ0) (3, 3), rebuilt only when θ0 changes."""
        if self._yaw_matrix[0] != self.yaw_offset:
            self._yaw_matrix = (self.yaw_offset, yaw_rotation(-self.yaw_offset))
        return self._yaw_matrix[1]

    def inertial_head(self, display_time: float, line: tuple[np.ndarray, np.ndarray, float, float] | None) -> np.ndarray | None:
        """The Head joint (3,) world m at ``display_time`` from the cameras' line (p_c, v, t_c, t_max;
        ``RealtimeFusion.head_line``) plus what the accelerometer measured since t_c (``inertial.InertialAid``); None
        when it cannot help (no line, setting off, no recent IMU samples): the caller keeps the line alone.

        The caller asks ``position_lag_s`` past the frame's display time (the position average then lands on it), so
        the IMU's freshness is judged at the display time itself: judged at the asked time, a position window of
        0.1 s (lag 0.05 s) turned the aid off for good and left the head 54 ms late on the tuning takes."""
        fresh = self.inertial.ok(display_time - self.position_lag_s)
        if line is None or not self.settings.inertial_position or self.needs_yaw_calibration or not fresh:
            return None   # (after a reconnection the world yaw of the accelerations is unknown until the headset step)
        p_c, v, t_c, t_max = line
        t = min(display_time, t_max)
        # the IMU is on the headset, where the eyes are assumed (head_to_eye from the Head joint): its motion less the
        # turn of that lever is the joint's (inertial.py)
        lever = self.inertial.lever(t_c, t, self._world_rotation_at(t), self.head_to_eye)
        return p_c + v * (t - t_c) + self.inertial.displacement(t_c, t) + lever

    def display_head(self, display_time: float, line: tuple[np.ndarray, np.ndarray, float, float] | None) -> np.ndarray | None:
        """The Head joint (3,) world m at ``display_time`` for the viewpoint: along the cameras' line
        (``RealtimeFusion.head_line``) with the accelerometer's share (``inertial_head``), each new line's jump blended
        in over ``correction_tau_s`` (``blend.CorrectionBlend``); when the IMU cannot help, the line alone as it is
        (blending the cameras' jumps with no IMU to carry the fast motion delays it: on the tuning takes the head then
        lagged 25 ms more on lifting and squat); None without a line (the caller falls back to the fusion's own
        prediction)."""
        if line is None:
            return None
        head = self.inertial_head(display_time, line)
        if head is None:
            self.blend.reset()
            return line_at(line, display_time)
        return self.blend.update(display_time, line, lambda candidate: self.inertial_head(display_time, candidate), head)

    def _world_rotation_at(self, t: float) -> np.ndarray:
        """R_world_head (3, 3) at LSL time ``t``: the newest orientation carried by its angular rate (as ``rotation``,
        without touching its per-frame cache); the identity before any report."""
        latest = self.orientation.latest
        if latest is None:
            return np.eye(3)
        R = self._world_from_earth() @ latest.rotation
        dt = min(max(t - latest.time, 0.0), self.settings.max_prediction_s)
        return predict_rotation(R, latest.gyro, dt) if dt > 0 else R

    @property
    def position_lag_s(self) -> float:
        """The position smoothing's own lag on a steady motion, s (its window's mean age): a caller that can
        predict the Head joint asks for it this much after the display time, and the average lands on the display
        time (``app.loop`` with ``RealtimeFusion.head_at``)."""
        return float(self._position.lag())

    def update_head(self, time: float, head_position: np.ndarray) -> None:
        """The fused Head joint (3,), world m, at LSL ``time``; NaNs (joint lost) are ignored."""
        p = np.asarray(head_position, dtype=np.float64)
        if p.shape == (3,) and np.isfinite(p).all():
            self._position.add(time, p)

    def restart_stream(self) -> None:
        """After the headset reconnects: orientation is held, the device clock is re-learnt, and since the
        head may have turned while nothing was measured, yaw is flagged for re-alignment (thesis §2.2.4)."""
        self.orientation.restart_stream()
        self.inertial.reset()
        self.blend.reset()
        self.needs_yaw_calibration = True

    def earth_rotation(self) -> np.ndarray | None:
        """The newest R_earth_head (3, 3) of the IMU filter — no θ0, no prediction — or None before any report:
        the samples of the headset step (``calibration.livesteps.headset_step``, thesis §2.2.4)."""
        latest = self.orientation.latest
        return None if latest is None else latest.rotation

    def set_yaw_offset(self, yaw_offset: float) -> None:
        """Store θ0 (rad) from the headset step: R_world_head = Rz(−θ0) · R_earth_head from now on (thesis §2.2.4).

        A new θ0 also empties the inertial aid: its stored accelerations and running mean were turned to the world
        by the old yaw (turning them instead keeps the orientation filter's start-up tilt error in the mean for
        seconds: the tuning lifting take's head error grew from 5.0 to 7.9 cm that way)."""
        yaw_offset = float(yaw_offset)
        if yaw_offset != self.yaw_offset:
            self.inertial.reset()
        self.yaw_offset = yaw_offset
        self.needs_yaw_calibration = False

    # --- output -----------------------------------------------------------------------------
    def rotation(self, display_time: float | None = None) -> tuple[np.ndarray, float, float, bool]:
        """(R_world_head, imu_time, predicted_s, imu_ok) at ``display_time`` (None: the newest sample, no prediction)."""
        latest = self.orientation.latest
        if latest is None:
            return self._last_rotation, math.nan, 0.0, False
        cache = self._rotation_cache   # asked twice a frame (orientation, then pose): same sample, same time, same answer
        if cache is not None and cache[0] == display_time and cache[1] is latest and cache[2] == self.yaw_offset:
            return cache[3]
        R = self._world_from_earth() @ latest.rotation   # earth_to_world
        dt = 0.0
        ok = display_time is None or display_time - latest.time <= IMU_STALE_S
        if display_time is not None and self.settings.predict and ok:
            dt = min(max(display_time - latest.time, 0.0), self.settings.max_prediction_s)
            if dt > 0:
                R = predict_rotation(R, latest.gyro, dt)
        self._last_rotation = R
        self._rotation_cache = (display_time, latest, self.yaw_offset, (R, latest.time, dt, ok))
        return R, latest.time, dt, ok

    def pose(self, display_time: float) -> HeadPose:
        """The eye-centre pose for the frame shown at LSL ``display_time``."""
        R, imu_time, dt, imu_ok = self.rotation(display_time)
        head = self._position.value()
        position_ok = head is not None and display_time - self._position.last_time <= POSITION_STALE_S
        if head is None:
            head = np.full(3, np.nan)
        # p_eyes = p_Head + R_world_head · d   (thesis §2.4.1)
        eyes = head + R @ self.head_to_eye
        return HeadPose(display_time, eyes, R, imu_time, dt, imu_ok, bool(position_ok))

"""A simulated Rift DK2: a fake HID device that streams real DK2 report bytes from a head trajectory.

The trajectory is the Head joint (world ``W``, z up, metres) and a plausible
head orientation ``R_world_head`` (head frame = DK2 IMU frame: x right, y up,
z toward the wearer).  The IMU is synthesised at 1 kHz — gyro from successive
rotations, specific force from the head's acceleration and gravity, both in
the head frame, with seeded noise and a constant gyro bias — quantised to the
firmware's 1e-4 units and packed by ``packet.encode_dk2_sensor_report``, so
the same decoder and loop (``device.HeadsetDevice``) serve real and simulated
headsets.  The fake device behaves like the firmware where it matters: it
streams only while keep-alives arrive, its µs counter wraps and drifts, and
``unplug()``/``replug()`` make reads fail and the counter restart.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from tracking.headset import packet as pk
from tracking.headset.orientation import yaw_rotation

GRAVITY_M_S2 = 9.80665
SIM_CHUNK_S = 0.25           # IMU samples are synthesised in chunks of this length (short: the reader thread holds the GIL meanwhile)


@dataclass(frozen=True)
class ImuNoise:
    """Sensor imperfections, SI units; every one can be switched off by setting it to zero."""

    gyro_sigma: float = 0.004                    # rad/s per sample (white)
    accel_sigma: float = 0.02                    # m/s² per sample (white)
    gyro_bias: tuple[float, float, float] = (0.004, -0.003, 0.002)   # rad/s, head frame
    clock_drift: float = 40e-6                   # device oscillator rate error, s/s


class HeadTrajectory:
    """Head joint positions and head orientations as a function of time (clamped to its span, or periodic).

    times : (T,) s; positions : (T, 3) world m; rotations : (T, 3, 3) R_world_head.
    """

    def __init__(self, times: np.ndarray, positions: np.ndarray, rotations: np.ndarray, periodic: bool = False):
        self.times = np.asarray(times, dtype=np.float64)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.periodic = periodic
        self._pos = CubicSpline(self.times, self.positions, axis=0)
        self._rot = RotationSpline(self.times, Rotation.from_matrix(rotations))

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def _clamp(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        if self.periodic:
            return self.times[0] + np.mod(t - self.times[0], self.duration)
        return np.clip(t, self.times[0], self.times[-1])

    def position(self, t) -> np.ndarray:
        """(…, 3) Head joint, world m."""
        return self._pos(self._clamp(t))

    def rotation(self, t) -> np.ndarray:
        """(…, 3, 3) R_world_head."""
        return self._rot(self._clamp(t)).as_matrix()

    @property
    def initial_heading(self) -> float:
        """World heading of the forward axis (−z_H) at the start, rad."""
        fwd = -self.rotation(self.times[0])[:, 2]
        return math.atan2(fwd[1], fwd[0])


def head_rotation_from_joints(head: np.ndarray, neck: np.ndarray, shoulder_left: np.ndarray, shoulder_right: np.ndarray) -> np.ndarray:
    """A plausible R_world_head (T, 3, 3) from world joint tracks (T, 3): x from the shoulder line, y along neck→head.

    x_H = right (left→right shoulder, made orthogonal to y), y_H = up (neck→head), z_H = x_H × y_H (toward the back).
    """
    y = head - neck
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    x = shoulder_right - shoulder_left
    x -= np.sum(x * y, axis=-1, keepdims=True) * y
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def trajectory_from_motion(times: np.ndarray, positions: np.ndarray) -> HeadTrajectory:
    """From a simulator Motion's (T,) times and (T, 25, 3) world joint tracks (Kinect v2 joint order)."""
    from tracking.skeleton import Joint

    rot = head_rotation_from_joints(positions[:, Joint.Head], positions[:, Joint.Neck], positions[:, Joint.ShoulderLeft],
                                    positions[:, Joint.ShoulderRight])
    return HeadTrajectory(times, positions[:, Joint.Head], rot)


def synthetic_trajectory(duration: float = 20.0, heading: float = math.pi / 2, rest_s: float = 2.0,
                         head_height: float = 1.62, rate: float = 120.0) -> HeadTrajectory:
    """A standing patient: still and level for ``rest_s`` (facing ``heading``), then looking around, nodding and swaying.

    Periodic with period ``duration`` when ``rest_s`` is 0 (for an endless demo).
    """
    t = np.arange(0.0, duration + 0.5 / rate, 1.0 / rate)
    ramp = np.clip((t - rest_s) / 1.0, 0.0, 1.0)
    w = 2 * math.pi / duration
    yaw = heading + ramp * 0.7 * np.sin(3 * w * (t - rest_s))
    pitch = ramp * 0.25 * np.sin(5 * w * (t - rest_s))
    roll = ramp * 0.08 * np.sin(2 * w * (t - rest_s))
    pos = np.stack([0.03 * ramp * np.sin(2 * w * t), 0.02 * ramp * np.sin(4 * w * t), head_height + 0.01 * ramp * np.sin(6 * w * t)], axis=1)
    # R_world_head: forward (−z_H) along `yaw` in the horizontal plane, then pitch about x_H, roll about −z_H
    base = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])   # R_world_head of a level head facing +x_W
    rots = np.stack([yaw_rotation(a) @ base @ Rotation.from_euler("xz", [p, r]).as_matrix() for a, p, r in zip(yaw, pitch, roll)])
    return HeadTrajectory(t, pos, rots, periodic=rest_s == 0.0)


def synthesize_imu(traj: HeadTrajectory, t0: float, count: int, noise: ImuNoise, rng: np.random.Generator,
                   rate: float = pk.IMU_RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """``count`` raw (accel, gyro) counts (count, 3) int64 for the samples at t0 + k/rate, head frame.

    gyro_k = log(R_kᵀ R_{k+1}) / dt (body rate: integrating it reproduces R exactly);
    specific force f_H = R_kᵀ (a_W + g ẑ), a_W by central differences of the head position.
    """
    dt = 1.0 / rate
    ts = t0 + dt * np.arange(-1, count + 2)
    R = traj.rotation(ts)
    p = traj.position(ts)
    rel = Rotation.from_matrix(np.einsum("kji,kjl->kil", R[1:-2], R[2:-1]))
    gyro = rel.as_rotvec() / dt
    acc_w = (p[2:-1] - 2 * p[1:-2] + p[:-3]) / dt**2
    acc_w[:, 2] += GRAVITY_M_S2
    acc_h = np.einsum("kji,kj->ki", R[1:-2], acc_w)
    gyro = gyro + np.asarray(noise.gyro_bias) + rng.normal(0.0, noise.gyro_sigma, gyro.shape) if noise.gyro_sigma else gyro + noise.gyro_bias
    acc_h = acc_h + (rng.normal(0.0, noise.accel_sigma, acc_h.shape) if noise.accel_sigma else 0.0)
    raw_g = np.clip(np.round(gyro / pk.GYRO_SCALE_RAD_S), pk.PACKED_MIN, pk.PACKED_MAX).astype(np.int64)
    raw_a = np.clip(np.round(acc_h / pk.ACCEL_SCALE_M_S2), pk.PACKED_MIN, pk.PACKED_MAX).astype(np.int64)
    return raw_a, raw_g


class SimulatedHeadset:
    """The fake DK2 and its 'USB port'.  ``open()`` is the opener ``device.HeadsetDevice`` takes.

    clock : callable → host seconds (``pylsl.local_clock`` live, a manual clock in tests);
    trajectory time = clock() − start_time.  ``samples_per_report`` 1 or 2 (report rate 1000 or 500 Hz).
    """

    def __init__(self, trajectory: HeadTrajectory, clock: Callable[[], float], *, seed: int = 0, noise: ImuNoise = ImuNoise(),
                 samples_per_report: int = 1, start_time: float | None = None, counter_start_us: int | None = None,
                 temperature_centi_c: int = 3150):
        self.trajectory = trajectory
        self.clock = clock
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.samples_per_report = samples_per_report
        self.start_time = clock() if start_time is None else start_time
        self.temperature_centi_c = temperature_centi_c
        self.display_info = pk.DisplayInfo()
        self.lens = pk.LensDistortion()
        self.config = pk.SensorConfig(packet_interval=samples_per_report - 1)
        self.plugged = True
        self.opens = 0
        self._lock = threading.Lock()
        self._counter_start_us = counter_start_us
        self._power_on()

    # --- the 'USB port' ---------------------------------------------------------------------
    def _power_on(self) -> None:
        start = self._counter_start_us if self._counter_start_us is not None else int(self.rng.integers(0, pk.TIMESTAMP_MODULUS))
        self._counter_start_us = None
        self._power_time = self.clock()
        self._us0 = start
        self._next_sample = 0                 # index of the next IMU sample since power-on
        self._keepalive_until = -math.inf     # firmware streams only while a keep-alive is fresh
        self._dk1_format = False
        self._chunk: tuple[int, np.ndarray, np.ndarray] | None = None

    def unplug(self) -> None:
        """Pull the cable: the open handle fails from now on; opening fails until ``replug()``."""
        with self._lock:
            self.plugged = False

    def replug(self) -> None:
        """Plug it back: the firmware restarts (new µs counter, sample count 0, silent until a keep-alive)."""
        with self._lock:
            self.plugged = True
            self._power_on()

    def open(self) -> FakeHidDevice:
        with self._lock:
            if not self.plugged:
                raise OSError("open failed: no Rift DK2 connected")
            self.opens += 1
            return FakeHidDevice(self, self.opens)

    @property
    def true_yaw_offset(self) -> float:
        """θ0 the filter will need: its earth frame starts aligned with the initial heading, so θ0 = −heading₀."""
        return -self.trajectory.initial_heading

    # --- firmware ---------------------------------------------------------------------------
    def _samples(self, first: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        per_chunk = int(SIM_CHUNK_S * pk.IMU_RATE_HZ)
        acc = np.zeros((count, 3), dtype=np.int64)
        gyr = np.zeros((count, 3), dtype=np.int64)
        for i in range(count):
            k = first + i
            base = k - k % per_chunk
            if self._chunk is None or self._chunk[0] != base:
                t0 = self._power_time - self.start_time + base / pk.IMU_RATE_HZ
                self._chunk = (base, *synthesize_imu(self.trajectory, t0, per_chunk, self.noise, self.rng))
            acc[i] = self._chunk[1][k - base]
            gyr[i] = self._chunk[2][k - base]
        return acc, gyr

    def _next_report(self) -> bytes | None:
        now = self.clock()
        n = self.samples_per_report
        due = self._power_time + (self._next_sample + n) / pk.IMU_RATE_HZ
        if due > now:
            return None
        if due > self._keepalive_until:
            # not streaming: skip the samples that were never sent
            self._next_sample = int((now - self._power_time) * pk.IMU_RATE_HZ)
            return None
        first = self._next_sample
        acc, gyr = self._samples(first, n)
        self._next_sample += n
        if self._dk1_format:
            # a DK2 sent the DK1 keep-alive streams DK1 reports: a u16 ms counter instead of the µs clock
            return pk.encode_dk1_sensor_report(acc, gyr, counter=first, temperature_centi_c=self.temperature_centi_c,
                                               raw_mag=(2500, -1200, 3000))
        device_us = self._us0 + int(round((first + n - 1) / pk.IMU_RATE_HZ * (1.0 + self.noise.clock_drift) * 1e6))
        return pk.encode_dk2_sensor_report(acc, gyr, sample_count=first, timestamp_us=device_us, temperature_centi_c=self.temperature_centi_c,
                                           raw_mag=(2500, -1200, 3000))

    def _seconds_to_next(self) -> float:
        """Host seconds until the next report is due (it may still not be sent without a keep-alive)."""
        return self._power_time + (self._next_sample + self.samples_per_report) / pk.IMU_RATE_HZ - self.clock()

    def _feature(self, data: bytes) -> None:
        if data[:1] in (bytes([pk.DK2_KEEPALIVE_REPORT_ID]), bytes([pk.DK1_KEEPALIVE_REPORT_ID])):
            keep = pk.decode_keepalive(data)
            self._keepalive_until = self.clock() + keep.interval_ms / 1000.0
            self._dk1_format = keep.dk1
        elif data[:1] == bytes([pk.CONFIG_REPORT_ID]):
            self.config = pk.decode_config(data)

    def _get_feature(self, report_id: int) -> bytes:
        reports = {pk.CONFIG_REPORT_ID: lambda: pk.encode_config(self.config),
                   pk.RANGE_REPORT_ID: lambda: pk.encode_range(pk.SensorRange()),
                   pk.DISPLAY_INFO_REPORT_ID: lambda: pk.encode_display_info(self.display_info),
                   pk.LENS_DISTORTION_REPORT_ID: lambda: pk.encode_lens_distortion(self.lens)}
        if report_id not in reports:
            raise OSError(f"feature report 0x{report_id:02x} not supported")
        return reports[report_id]()


class FakeHidDevice:
    """The subset of ``hid.device`` that ``device.HeadsetDevice`` uses; fails like hidapi after an unplug."""

    def __init__(self, port: SimulatedHeadset, generation: int):
        self._port = port
        self._generation = generation
        self._closed = False

    def _alive(self) -> None:
        if self._closed:
            raise OSError("device closed")
        if not self._port.plugged or self._port.opens != self._generation:
            raise OSError("read error: device disconnected")

    def set_nonblocking(self, flag: int) -> int:
        return 0

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        """The next report, like hidapi: at once with ``timeout_ms`` 0, else waiting up to that long for one (−1: for ever)."""
        end = None if timeout_ms < 0 else time.monotonic() + timeout_ms / 1000.0
        while True:
            with self._port._lock:
                self._alive()
                data = self._port._next_report()
                wait = self._port._seconds_to_next()
            if data or timeout_ms == 0:
                return list(data[:max_length]) if data else []
            left = math.inf if end is None else end - time.monotonic()
            if left <= 0:
                return []
            time.sleep(min(max(wait, 1e-4), left, 0.05))

    def send_feature_report(self, data) -> int:
        with self._port._lock:
            self._alive()
            self._port._feature(bytes(data))
        return len(data)

    def get_feature_report(self, report_id: int, max_length: int) -> list[int]:
        with self._port._lock:
            self._alive()
            return list(self._port._get_feature(report_id)[:max_length])

    def close(self) -> None:
        self._closed = True

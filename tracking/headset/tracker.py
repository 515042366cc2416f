"""HeadsetTracker: the headset as the main loop sees it — device loop + IMU fusion + head pose in one object.

Chooses the device from ``[headset] device`` ("hid", "simulated" or "auto":
a real Rift when hidapi can open one, else the simulator), drains its reports
into a ``HeadPoseEstimator`` every frame and answers the two questions of the
loop: the head orientation ``R_world_head`` (world ``W``, head frame = DK2 IMU
axes) and the eye pose for a display time.  No maths here beyond wiring.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from calibration.files import HeadsetCalibration
from tracking.errors import ConfigError
from tracking.headset.device import HeadsetDevice, HeadsetStatus, hid_opener
from tracking.headset.headpose import HeadPose, HeadPoseEstimator
from tracking.headset.settings import HeadsetSettings
from tracking.headset.sim import HeadTrajectory, SimulatedHeadset, synthetic_trajectory


class HeadsetTracker:
    """Device + estimator.  ``simulated`` is the SimulatedHeadset in use (None for a real Rift)."""

    def __init__(self, device: HeadsetDevice, estimator: HeadPoseEstimator, simulated: SimulatedHeadset | None = None):
        self.device = device
        self.estimator = estimator
        self.simulated = simulated

    @classmethod
    def from_settings(cls, settings: HeadsetSettings, calibration: HeadsetCalibration, clock: Callable[[], float],
                      trajectory: HeadTrajectory | None = None, start_time: float | None = None) -> HeadsetTracker:
        """Open the configured headset; the simulator follows ``trajectory`` (a synthetic one when None)."""
        kind = settings.device
        if kind == "auto":
            try:
                hid_opener()().close()
                kind = "hid"
            except (OSError, ImportError):
                kind = "simulated"
        if kind == "hid":
            dev = HeadsetDevice(hid_opener(), clock, keepalive_ms=settings.keepalive_ms, reconnect_interval=settings.reconnect_interval)
            return cls(dev, HeadPoseEstimator(calibration, settings))
        if kind != "simulated":
            raise ConfigError(f"[headset] device must be auto, hid or simulated, got {kind!r}")
        sim = SimulatedHeadset(trajectory or synthetic_trajectory(20.0, rest_s=0.0), clock, seed=settings.sim_seed,
                               samples_per_report=settings.sim_samples_per_report, start_time=start_time)
        dev = HeadsetDevice(sim.open, clock, keepalive_ms=settings.keepalive_ms, reconnect_interval=settings.reconnect_interval,
                            simulated=True)
        return cls(dev, HeadPoseEstimator(calibration, settings), sim)

    def poll(self) -> int:
        """Drain the reports that arrived into the filter; returns how many."""
        n = 0
        for part in self.device.poll_batch():
            self.estimator.add_batch(part.batch, part.host_times, part.connection)
            n += len(part.batch)
        return n

    def orientation(self, t: float) -> np.ndarray | None:
        """R_world_head (3, 3) predicted to ``t``, or None while the IMU is unplugged or silent."""
        self.poll()
        R, _, _, ok = self.estimator.rotation(t)
        return R if ok and self.estimator.orientation.latest is not None else None

    def pose(self, t: float, head_joint: np.ndarray | None = None) -> HeadPose:
        """The eye pose for display time ``t``; pass the fused Head joint (3,), world m, when there is a new one."""
        self.poll()
        if head_joint is not None:
            self.estimator.update_head(t, head_joint)
        return self.estimator.pose(t)

    @property
    def status(self) -> HeadsetStatus:
        return self.device.status()

    def close(self) -> None:
        self.device.close()

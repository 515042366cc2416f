"""``[headset]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class HeadsetSettings:
    """The HMD: which device, its refresh rate, the IMU filter and head-pose smoothing."""

    #: "auto" uses a real DK2 when one is plugged in, else the simulator; "hid" or "simulated" force one.
    device: Literal["auto", "hid", "simulated"] = "auto"
    #: Display refresh, Hz (75 for a DK2).
    refresh_hz: float = 75.0
    #: Keep-alive interval asked of the headset, ms; it is re-sent 20 % before it expires.
    keepalive_ms: int = 10000
    #: Seconds between attempts to reopen an unplugged headset.
    reconnect_interval: float = 0.5
    #: Read the HID device on its own thread (open, keep-alive, reads, reconnects), so the loop never waits for it.
    reader_thread: bool = True
    #: Time constant of the accelerometer (tilt) correction of the VQF filter, s.
    tau_acc: float = 3.0
    #: Use the magnetometer for yaw (off: unreliable indoors, thesis §2.2.4).
    use_magnetometer: bool = False
    #: Moving-average window of the Head joint position, s (latency = half of it; 1/30 s = one sensor frame).
    position_window_s: float = 0.033
    #: Predict the orientation forward to the display time from the gyro.
    predict: bool = True
    #: Longest orientation prediction, s.
    max_prediction_s: float = 0.05
    #: Add the headset accelerometer's double integral since the cameras' line instant to the Head joint's display-time
    #: prediction (tracking/headset/inertial.py); off: the cameras' line alone.
    inertial_position: bool = True
    #: Time constant over which each new camera line's jump of the Head joint is blended into the viewpoint, s
    #: (tracking/headset/blend.py; 0: applied at once, as before 22 Dec 2026).
    correction_tau_s: float = 0.2
    #: Time constant of the mean jump rate added back so that a line lagging a steady motion adds no lag, s (0: none).
    correction_rate_s: float = 0.5
    #: Sample slots per report of the simulated headset (1: 1000 reports/s, 2: 500 reports/s).
    sim_samples_per_report: int = 1
    #: Seeds the simulated headset's sensor noise.
    sim_seed: int = 0

    def __post_init__(self) -> None:
        if self.position_window_s < 0 or self.max_prediction_s < 0 or self.reconnect_interval <= 0:
            raise ValueError("position_window_s and max_prediction_s must be >= 0, reconnect_interval > 0")
        if not (self.correction_tau_s >= 0 and self.correction_rate_s >= 0):
            raise ValueError("correction_tau_s and correction_rate_s must be >= 0 seconds")
        if self.sim_samples_per_report not in (1, 2):
            raise ValueError("sim_samples_per_report must be 1 or 2")
        if not 100 <= self.keepalive_ms <= 65535:
            raise ValueError("keepalive_ms must be between 100 and 65535")

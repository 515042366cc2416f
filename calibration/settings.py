"""``[calibration]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CalibrationSettings:
    """Where the lab calibration lives and the pass/fail thresholds of each step."""

    #: calibration.toml to use.
    file: str = "calibration.toml"
    #: Calibration sphere radius, metres.
    sphere_radius: float = 0.10

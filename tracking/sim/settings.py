"""``[simulation]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SimulationSettings:
    """The simulated patient and Kinect v2 sensors."""

    #: Exercise played by the simulated patient.
    exercise: str = "lifting"
    #: Subject height, metres.
    subject_height: float = 1.75
    #: Seeds every random effect of the sensor model.
    seed: int = 0

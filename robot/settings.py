"""``[robot]`` section of rehabvr.toml."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RobotSettings:
    """The cable robot link and the haptic parameters sent to it."""

    #: Robot controller address; loopback for the simulator.
    host: str = "127.0.0.1"
    #: UDP port of the robot controller.
    port: int = 47000
    #: Simulated weight of the crate, kg.
    mass: float = 5.0
    #: Viscous friction, N·s/m.
    friction: float = 2.0

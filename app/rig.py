"""The devices one session runs with, behind the small interfaces the main loop uses.

A ``Rig`` bundles the calibration, the live sensor ingest, the real-time
fusion, the headset (IMU orientation), the head-pose estimator and the robot
link, plus the clock (LSL seconds).  ``app.demo`` builds one from simulators,
``app.commands.run`` from real devices; the loop does not know which.

- ``ingest``: ``poll() -> list[SkeletonFrame]`` (non-blocking), ``stats()``, ``close()``
- ``fusion``: ``update(frame)``, ``step(t) -> FusedSkeleton``, ``diagnostics()``
- ``headset``: ``orientation(t) -> (3, 3) R_world_head | None`` (None: unplugged/silent), ``status``, ``close()``
- ``head_pose``: ``update(t, head_joint (3,), R_world_head) -> HeadPose``
- ``robot``: ``poll(t)``, ``effector_pose_world() -> ((4, 4) | None, stale)``, ``send_haptics(mass, friction)``, ``go_safe()``, ``close()``
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any
from collections.abc import Callable

log = logging.getLogger(__name__)


@dataclass
class Rig:
    """Everything the loop reads from; ``closers`` run in reverse order at the end of the session."""

    calibration: Any
    ingest: Any
    fusion: Any
    headset: Any
    head_pose: Any
    robot: Any
    clock: Callable[[], float]
    missing: list[str] = field(default_factory=list)
    closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        """Close every device, the last opened first; a failing close is logged, not raised."""
        for closer in reversed(self.closers):
            try:
                closer()
            except Exception as exc:  # closing must go on for the other devices
                log.warning("closing a device failed: %s", exc)
        self.closers.clear()

"""TEMPORARY stand-in for a simulated sensor node until tracking.sim can stream live.

Publishes the stand-in motion seen by one camera through the real
``tracking.sources.outlet.MocapOutlet`` (layout A, capture time on the LSL clock).
"""

from __future__ import annotations

import time
import numpy as np

from tracking.skeleton import N_JOINTS, SkeletonFrame


def node_main(camera_index: int, exercise: str, t0: float, duration: float, seed: int, stop) -> None:
    """A simulated sensor node process: 30 Hz skeletons of the stand-in motion seen by one camera."""
    from app import lslconfig

    lslconfig.use_loopback()
    import pylsl

    from app.standins.sim import default_layout, make_motion
    from tracking.sources.outlet import MocapOutlet

    cam = default_layout().cameras[camera_index]
    motion = make_motion(exercise)
    rng = np.random.default_rng(seed + camera_index)
    outlet = MocapOutlet(cam.name, cam.source_id or cam.name)
    period = 1.0 / 30.0
    next_t = pylsl.local_clock()
    while not stop.is_set() and pylsl.local_clock() - t0 < duration:
        now = pylsl.local_clock()
        if now < next_t:
            time.sleep(next_t - now)
            continue
        next_t += period
        world, _ = motion.at(now - t0)
        p_k = cam.world_to_kinect(world) + rng.normal(0.0, 0.01, (N_JOINTS, 3))
        outlet.push(SkeletonFrame(now, cam.name, 1, p_k, np.ones(N_JOINTS)), now)

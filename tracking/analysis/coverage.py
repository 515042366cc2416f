"""Coverage planner: how often each joint is tracked by at least two sensors, and where to move a sensor.

For a layout (``Calibration``, world frame, metres) and an exercise, the
simulator is run with only its geometric effects (field of view and depth
range, self-occlusion, bottom edge of the image) on a shared 30 Hz grid, so
the answer depends on where the sensors are, not on noise.  A joint counts as
covered in a frame when at least two sensors report it *tracked* (not
inferred).  ``suggest_move`` tries every sensor at candidate spots around the
work area and keeps the move that most improves the worst joint.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calibration.files import Calibration
from tracking.sim.effects import SensorEffects
from tracking.sim.kinect import KinectModel
from tracking.sim.layout import SENSOR_HEIGHT, SQUARE_SIDE, make_camera
from tracking.sim.motion import Motion, make_motion
from tracking.skeleton import N_JOINTS, TRACKED

#: Only the effects that depend on the sensors' placement.
GEOMETRIC = SensorEffects.only("field_of_view", "occlusion", "bottom_edge")


@dataclass(frozen=True, eq=False)
class Coverage:
    """Per-joint coverage of one layout on one motion.

    sensors : sensor names;  tracked : (S, T, 25) bool — sensor s tracks joint j in frame t
    at_least_two, at_least_one : (25,) share of frames, 0..1
    """

    sensors: tuple[str, ...]
    tracked: np.ndarray

    @property
    def counts(self) -> np.ndarray:
        return self.tracked.sum(axis=0)

    @property
    def at_least_two(self) -> np.ndarray:
        return (self.counts >= 2).mean(axis=0)

    @property
    def at_least_one(self) -> np.ndarray:
        return (self.counts >= 1).mean(axis=0)

    @property
    def per_sensor(self) -> np.ndarray:
        """(S, 25) share of frames each sensor tracks each joint."""
        return self.tracked.mean(axis=1)

    def worst_joint(self) -> int:
        return int(np.argmin(self.at_least_two))


def sensor_tracked(camera, motion: Motion, effects: SensorEffects = GEOMETRIC) -> np.ndarray:
    """(T, 25) bool — frames (30 Hz grid) in which ``camera`` reports each joint tracked."""
    fx = replace(effects, timing=False, drops=False, dropouts=False, crossing=False)
    tr = KinectModel(camera, fx).observe(motion, np.random.default_rng(0))
    return (tr.states[:, 0] == TRACKED) & (tr.body_ids[:, :1] >= 0)


def layout_coverage(layout: Calibration, motion: Motion, effects: SensorEffects = GEOMETRIC) -> Coverage:
    """Coverage of ``layout`` watching ``motion``."""
    per = [sensor_tracked(cam, motion, effects) for cam in layout.cameras]
    n = min(p.shape[0] for p in per)
    return Coverage(tuple(c.name for c in layout.cameras), np.stack([p[:n] for p in per]))


def candidate_spots(side: float = SQUARE_SIDE, heights: tuple[float, ...] = (1.2, SENSOR_HEIGHT)) -> list[np.ndarray]:
    """Corners and mid-sides of the work square (centred on the origin) at each height, world metres."""
    h = side / 2
    xy = [(h, h), (0, h), (-h, h), (-h, 0), (-h, -h), (0, -h), (h, -h), (h, 0)]
    return [np.array([x, y, z], dtype=float) for z in heights for x, y in xy]


@dataclass(frozen=True)
class Suggestion:
    """Move ``sensor`` from ``old`` to ``new`` (world m): ``joint`` goes from ``before`` to ``after`` (share ≥ 2 sensors)."""

    sensor: str
    old: tuple[float, float, float]
    new: tuple[float, float, float]
    joint: int
    before: float
    after: float
    mean_before: float
    mean_after: float


def suggest_move(layout: Calibration, motion: Motion, base: Coverage | None = None, effects: SensorEffects = GEOMETRIC,
                 spots: list[np.ndarray] | None = None) -> Suggestion | None:
    """The single sensor move that most raises the worst joint's ≥2-sensor share (ties: its ≥1 share, then the mean).

    Returns None when no candidate spot improves the worst joint.
    """
    base = base or layout_coverage(layout, motion, effects)
    worst = base.worst_joint()
    spots = spots if spots is not None else candidate_spots()
    taken = [c.position for c in layout.cameras]
    best: tuple[float, float, int, np.ndarray] | None = None
    for s, cam in enumerate(layout.cameras):
        for spot in spots:
            if min(np.linalg.norm(spot - p) for p in taken) < 0.3:
                continue
            moved = make_camera(cam.name, spot)
            tracked = base.tracked.copy()
            new = sensor_tracked(moved, motion, effects)
            n = min(new.shape[0], tracked.shape[1])
            tracked = tracked[:, :n]
            tracked[s] = new[:n]
            cov = Coverage(base.sensors, tracked)
            key = (float(cov.at_least_two[worst]), float(cov.at_least_one[worst]), float(cov.at_least_two.mean()))
            if best is None or key > best[:3]:
                best = (*key, s, spot)
    now = (float(base.at_least_two[worst]), float(base.at_least_one[worst]), float(base.at_least_two.mean()))
    if best is None or best[:3] <= tuple(v + 1e-9 for v in now):
        return None
    after_worst, _, after_mean, s, spot = best
    cam = layout.cameras[s]
    return Suggestion(cam.name, tuple(float(v) for v in cam.position), tuple(float(v) for v in spot), worst,
                      float(base.at_least_two[worst]), after_worst, float(base.at_least_two.mean()), after_mean)


def plan(layout: Calibration, exercise: str, duration: float | None = None, seed: int = 0, height: float = 1.75,
         suggest: bool = True) -> tuple[Coverage, Suggestion | None]:
    """Coverage of ``layout`` on ``exercise`` and, if asked, the best single sensor move."""
    motion = make_motion(exercise, height=height, duration=duration, seed=seed, rate=60.0)
    base = layout_coverage(layout, motion)
    return base, (suggest_move(layout, motion, base) if suggest else None)


__all__ = ["Coverage", "Suggestion", "layout_coverage", "suggest_move", "plan", "candidate_spots", "N_JOINTS"]

"""What a therapist counts: ranges of motion, repetitions and the phases of a lift.

Inputs are world-frame skeletons ``(T, 25, 3)`` (metres) on a uniform time
grid ``(T,)`` seconds, usually the fused trajectory; angles come from
``tracking.analysis.angles``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from tracking.analysis.angles import back_angle, hip_flexion, knee_flexion, trunk_flexion
from tracking.skeleton import Joint

J = Joint

#: Lift phases in the order they usually happen.
LIFT_PHASES = ("upright", "bending", "bent", "rising", "reaching up")
#: Trunk flexion thresholds of the lift phases, degrees.
BENT_DEG = 25.0
BENDING_DEG = 10.0
#: Hands count as raised when the wrists are less than this below the shoulders, metres.
RAISED_BELOW_SHOULDER_M = 0.25


@dataclass(frozen=True)
class Range:
    """min, max and range of an angle over a take, degrees (NaN when never measured)."""

    minimum: float
    maximum: float

    @property
    def span(self) -> float:
        return self.maximum - self.minimum


def angle_range(values: np.ndarray, percentile: float = 1.0) -> Range:
    """Robust range of an angle curve: the ``percentile``-th and (100 − ``percentile``)-th percentiles, degrees."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return Range(float("nan"), float("nan"))
    return Range(float(np.percentile(v, percentile)), float(np.percentile(v, 100 - percentile)))


def detect_repetitions(times: np.ndarray, values: np.ndarray, threshold: float, min_interval: float = 0.8) -> np.ndarray:
    """Times (s) of the peaks of ``values`` rising at least ``threshold`` above their surroundings (one per repetition)."""
    t = np.asarray(times, float)
    v = np.asarray(values, float)
    if t.size < 3 or not np.isfinite(v).any():
        return np.zeros(0)
    ok = np.isfinite(v)
    v = np.interp(t, t[ok], v[ok])
    dt = float(np.median(np.diff(t)))
    peaks, _ = find_peaks(v, prominence=threshold, distance=max(1, int(min_interval / dt)))
    return t[peaks]


def lift_phases(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(T,) index into ``LIFT_PHASES`` per sample, from trunk flexion, its rate and the hands' height."""
    t = np.asarray(times, float)
    flex = trunk_flexion(positions)
    ok = np.isfinite(flex)
    if ok.sum() >= 2:
        flex = np.interp(t, t[ok], flex[ok])
    rate = np.gradient(flex, t) if t.size > 1 else np.zeros_like(flex)
    hands = positions[:, [J.WristLeft, J.WristRight], 2]
    seen = np.isfinite(hands).sum(axis=1)
    # mean height of the wrists seen (NaN when neither is: such a sample is never "reaching up")
    wrists = np.where(seen > 0, np.where(np.isfinite(hands), hands, 0.0).sum(axis=1) / np.maximum(seen, 1), np.nan)
    shoulders = positions[:, J.SpineShoulder, 2]
    out = np.zeros(t.size, dtype=np.int64)
    mid = (flex >= BENDING_DEG) & (flex < BENT_DEG)
    out[mid & (rate >= 0)] = LIFT_PHASES.index("bending")
    out[mid & (rate < 0)] = LIFT_PHASES.index("rising")
    out[flex >= BENT_DEG] = LIFT_PHASES.index("bent")
    raised = (flex < BENDING_DEG) & (wrists > shoulders - RAISED_BELOW_SHOULDER_M)
    out[raised] = LIFT_PHASES.index("reaching up")
    return out


def phase_durations(times: np.ndarray, phases: np.ndarray) -> dict[str, float]:
    """Seconds spent in each of ``LIFT_PHASES``."""
    dt = np.diff(np.asarray(times, float), append=times[-1] if len(times) else 0.0)
    return {name: float(dt[phases == i].sum()) for i, name in enumerate(LIFT_PHASES)}


@dataclass(frozen=True)
class TakeSummary:
    """The numbers a therapist asks for, for one exercise take."""

    name: str
    duration: float
    ranges: dict[str, Range]
    repetitions: dict[str, int]
    phases: dict[str, float]


def summarize(name: str, times: np.ndarray, positions: np.ndarray, repetition_threshold: float = 20.0) -> TakeSummary:
    """Ranges (knee and hip flexion per side, back angle, trunk flexion), repetitions and lift phases of one take."""
    curves = {
        "knee flexion left": knee_flexion(positions, "Left"), "knee flexion right": knee_flexion(positions, "Right"),
        "hip flexion left": hip_flexion(positions, "Left"), "hip flexion right": hip_flexion(positions, "Right"),
        "back angle": back_angle(positions), "trunk flexion": trunk_flexion(positions),
    }
    ranges = {k: angle_range(v) for k, v in curves.items()}
    reps = {k: int(detect_repetitions(times, curves[k], repetition_threshold).size)
            for k in ("knee flexion left", "knee flexion right", "trunk flexion")}
    phases = phase_durations(times, lift_phases(times, positions))
    duration = float(times[-1] - times[0]) if len(times) > 1 else 0.0
    return TakeSummary(name, duration, ranges, reps, phases)

"""Bad input the fusion skips rather than crashes on: counted, logged, reported.

NaN or infinite coordinates, joints outside the room, clock jumps, duplicate
or out-of-order timestamps, sensors missing from the calibration and empty
tracks are dropped with a reason; ``SkipLog`` counts them per sensor and logs
the first occurrence of each.  Positions are world coordinates, metres.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from calibration.files import Calibration
from tracking.errors import RehabvrError
from tracking.fusion.kernels import HAVE_NUMBA, numba
from tracking.fusion.settings import FusionSettings
from tracking.skeleton import N_JOINTS, NOT_TRACKED

log = logging.getLogger(__name__)

#: Reason key → what it means, for reports.
REASONS: dict[str, str] = {
    "non_finite": "joint samples with NaN or infinite coordinates",
    "outside_room": "joint samples outside the room",
    "non_finite_time": "frames with a NaN or infinite timestamp",
    "clock_jump": "frames stamped far from the other sensors' clock",
    "duplicate": "frames repeating the previous timestamp",
    "out_of_order": "frames older than the previous one",
    "uncalibrated": "frames from a sensor missing from the calibration",
    "empty": "tracks without any sample",
    "bad_shape": "frames whose arrays have the wrong shape",
}


class FusionInputError(RehabvrError):
    """Nothing usable remains to fuse (every track empty, uncalibrated or invalid)."""


@dataclass
class SkipLog:
    """Counts of skipped input per (sensor, reason); logs each pair's first occurrence as a warning."""

    counts: Counter = field(default_factory=Counter)

    def skip(self, sensor: str, reason: str, n: int = 1, detail: str = "") -> None:
        """Record ``n`` skipped items of ``sensor`` for ``reason`` (a key of REASONS)."""
        if n <= 0:
            return
        first = (sensor, reason) not in self.counts
        self.counts[(sensor, reason)] += int(n)
        if first:
            log.warning("fusion: %s: skipping %s%s", sensor, REASONS.get(reason, reason), f" ({detail})" if detail else "")

    def by_sensor(self) -> dict[str, dict[str, int]]:
        """{sensor: {reason: count}}."""
        out: dict[str, dict[str, int]] = {}
        for (sensor, reason), n in sorted(self.counts.items()):
            out.setdefault(sensor, {})[reason] = n
        return out

    def total(self, reason: str | None = None) -> int:
        return sum(n for (_, r), n in self.counts.items() if reason is None or r == reason)

    def lines(self) -> list[str]:
        """One human-readable line per (sensor, reason)."""
        return [f"{sensor}: {n} {REASONS.get(reason, reason)}" for (sensor, reason), n in sorted(self.counts.items())]


@dataclass(frozen=True, eq=False)
class RoomBounds:
    """Axis-aligned box of plausible joint positions, world m: the cameras' horizontal extent plus a margin."""

    low: np.ndarray
    high: np.ndarray

    @classmethod
    def from_calibration(cls, calibration: Calibration, settings: FusionSettings) -> RoomBounds:
        if not calibration.cameras:
            return cls(np.full(3, -np.inf), np.full(3, np.inf))
        xy = np.array([cam.position[:2] for cam in calibration.cameras])
        low = np.r_[xy.min(axis=0) - settings.room_margin, settings.height_range[0]]
        high = np.r_[xy.max(axis=0) + settings.room_margin, settings.height_range[1]]
        return cls(low, high)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points → (...) bool (False for NaN)."""
        p = np.asarray(points)
        return ((p >= self.low) & (p <= self.high)).all(axis=-1)


def clean_joints(positions: np.ndarray, states: np.ndarray, bounds: RoomBounds, skips: SkipLog, sensor: str) -> tuple[np.ndarray, np.ndarray]:
    """Invalidate bad joint samples: NaN position and not-tracked state.

    positions : (..., 25, 3) world m;  states : (..., 25)
    A joint the sensor reported (state > 0) with a non-finite coordinate, or any infinite
    coordinate, counts as ``non_finite``; a finite joint outside ``bounds`` as ``outside_room``.
    Joints simply absent (NaN with state 0) are normal and not counted.
    returns : (positions, states) copies with the bad samples removed
    """
    pos = np.array(positions, dtype=np.float64)
    st = np.array(states, dtype=np.float64)
    if HAVE_NUMBA and pos.shape == (N_JOINTS, 3) and st.shape == (N_JOINTS,):   # one frame (the real-time path)
        counts = np.zeros(2, dtype=np.int64)
        _clean_frame(pos, st, bounds.low, bounds.high, counts)
        skips.skip(sensor, "non_finite", int(counts[0]))
        skips.skip(sensor, "outside_room", int(counts[1]))
        return pos, st
    if not np.isfinite(st).all():   # (nan_to_num is slow on one frame's 25 values: only when needed)
        st = np.nan_to_num(st, nan=NOT_TRACKED)
    elif bounds.inside(pos).all():   # the usual frame: every joint finite and in the room, nothing to drop or count
        return pos, st
    finite = np.isfinite(pos).all(axis=-1)
    bad_value = (~finite & (st > NOT_TRACKED)) | np.isinf(pos).any(axis=-1)
    outside = finite & ~bounds.inside(pos)
    skips.skip(sensor, "non_finite", int(bad_value.sum()))
    skips.skip(sensor, "outside_room", int(outside.sum()))
    drop = ~finite | outside
    pos[drop] = np.nan
    st[drop] = NOT_TRACKED
    return pos, st


def _clean_frame(pos, st, low, high, counts):
    """``clean_joints`` of one frame in place, as loops for numba (the same tests per joint): pos (25, 3), st (25,)
    float64; counts (2,) ← (non_finite, outside_room) joint samples."""
    big = np.finfo(np.float64).max
    for j in range(pos.shape[0]):
        s = st[j]
        if math.isnan(s):                      # np.nan_to_num(st, nan=NOT_TRACKED)
            s = float(NOT_TRACKED)
        elif math.isinf(s):
            s = big if s > 0 else -big
        st[j] = s
        x, y, z = pos[j, 0], pos[j, 1], pos[j, 2]
        finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
        if (not finite and s > NOT_TRACKED) or math.isinf(x) or math.isinf(y) or math.isinf(z):
            counts[0] += 1
        inside = low[0] <= x <= high[0] and low[1] <= y <= high[1] and low[2] <= z <= high[2]
        if finite and not inside:
            counts[1] += 1
        if not finite or not inside:
            pos[j, 0], pos[j, 1], pos[j, 2] = np.nan, np.nan, np.nan
            st[j] = float(NOT_TRACKED)


if HAVE_NUMBA:
    _clean_frame = numba.njit(cache=True, error_model="numpy")(_clean_frame)


def warm_up() -> None:
    """Load (or compile) the one-frame clean once with the real call's types (before the first frame)."""
    if HAVE_NUMBA:
        _clean_frame(np.zeros((N_JOINTS, 3)), np.zeros(N_JOINTS), np.zeros(3), np.ones(3), np.zeros(2, dtype=np.int64))


def clean_times(times: np.ndarray, skips: SkipLog, sensor: str, clock_jump: float) -> np.ndarray:
    """Indices of the samples to keep, in increasing time order.

    times : (N,) s.  Non-finite stamps are dropped; a backward step larger than ``clock_jump``
    splits the track into segments of which the longest is kept (the others are ``clock_jump``);
    within it, repeated stamps are ``duplicate`` and stamps not after the running maximum are
    ``out_of_order``.
    """
    t = np.asarray(times, dtype=np.float64)
    idx = np.flatnonzero(np.isfinite(t))
    skips.skip(sensor, "non_finite_time", len(t) - len(idx))
    if len(idx) == 0:
        return idx
    breaks = np.flatnonzero(np.diff(t[idx]) < -clock_jump) + 1
    segments = np.split(idx, breaks)
    keep = max(segments, key=len)
    skips.skip(sensor, "clock_jump", len(idx) - len(keep), "timestamps jump back")
    tk = t[keep]
    running = np.maximum.accumulate(tk)
    previous = np.r_[-np.inf, running[:-1]]
    duplicate = tk == previous
    late = tk < previous
    skips.skip(sensor, "duplicate", int(duplicate.sum()))
    skips.skip(sensor, "out_of_order", int(late.sum()))
    return keep[~(duplicate | late)]


def clip_to_common_span(spans: dict[str, tuple[float, float]], clock_jump: float) -> dict[str, tuple[float, float]]:
    """Time window each sensor's samples must fall in: the other sensors' span widened by ``clock_jump``.

    spans : {sensor: (first, last) s}.  A sensor alone keeps its own span.
    """
    out = {}
    for name, span in spans.items():
        others = [s for n, s in spans.items() if n != name]
        if not others:
            out[name] = span
            continue
        out[name] = (min(s[0] for s in others) - clock_jump, max(s[1] for s in others) + clock_jump)
    return out
